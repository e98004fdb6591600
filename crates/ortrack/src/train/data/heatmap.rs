//! Gaussian heat-map targets of the center head, exactly as the reference's
//! `generate_heatmap` / `CenterNetHeatMap` builds them (fixture README quirk 12).
//!
//! For a normalised GT box (x, y, w, h) on an `F x F` map (`F = search_size / stride`):
//! the box is scaled by `F` (float32), the centre is `round_half_even(x + w/2)`
//! (likewise y), the radius is CornerNet's "bug-version" `min(r1, r2, r3)` with
//! minimum overlap 0.7, clamped at 0 and truncated to an integer, and a
//! `(2r+1) x (2r+1)` Gaussian with sigma `(2r + 1) / 6` (float64, values below
//! `eps * max` zeroed, then float32) is max-composited around the centre, clipped to
//! the map. A centre outside the map (e.g. column `F`) is not clipped: only the part
//! of the Gaussian that falls on the map is drawn, and the map has no 1.0 peak.

/// Minimum overlap of the CenterNet radius, as the reference passes it.
pub const MIN_OVERLAP: f64 = 0.7;

/// The CornerNet "bug-version" Gaussian radius of a `width x height` box (in map
/// cells), computed in float32 exactly as the reference's torch code: `min(r1, r2, r3)`
/// with every quadratic's root divided by 2 regardless of its leading coefficient.
pub fn gaussian_radius(width: f32, height: f32, min_overlap: f64) -> f32 {
    let (w, h) = (width, height);
    // Python scalars meet float32 tensors: they are rounded to f32 first.
    let k1 = (1.0 - min_overlap) as f32;
    let d1 = (1.0 + min_overlap) as f32;
    let b1 = h + w;
    let c1 = w * h * k1 / d1;
    let r1 = (b1 + (b1 * b1 - 4.0 * c1).sqrt()) / 2.0;

    let b2 = 2.0 * (h + w);
    let c2 = k1 * w * h;
    let r2 = (b2 + (b2 * b2 - 16.0 * c2).sqrt()) / 2.0;

    let a3x4 = (4.0 * (4.0 * min_overlap)) as f32;
    let b3 = (-2.0 * min_overlap) as f32 * (h + w);
    let c3 = (min_overlap - 1.0) as f32 * w * h;
    let r3 = (b3 + (b3 * b3 - a3x4 * c3).sqrt()) / 2.0;
    r1.min(r2.min(r3))
}

/// Integer radius used for drawing: `clamp_min(r, 0)` then truncation toward zero.
pub fn gaussian_radius_int(width: f32, height: f32) -> i32 {
    let r = gaussian_radius(width, height, MIN_OVERLAP).max(0.0);
    if r.is_nan() {
        0
    } else {
        r as i32
    }
}

/// The integer heat-map centre (column, row) of a normalised xywh box on an `F`-cell
/// map: `round_half_even(F*x + F*w/2)`, likewise for y, in float32.
pub fn heatmap_center(anno: [f32; 4], feat_size: usize) -> [f32; 2] {
    let f = feat_size as f32;
    let (x, y, w, h) = (anno[0] * f, anno[1] * f, anno[2] * f, anno[3] * f);
    [
        (x + w / 2.0).round_ties_even(),
        (y + h / 2.0).round_ties_even(),
    ]
}

/// The `(2r+1)^2` Gaussian kernel, float64 then float32 as the reference.
fn gaussian_kernel(radius: i32) -> Vec<f32> {
    let d = 2 * radius + 1;
    let sigma = d as f64 / 6.0;
    let mut g: Vec<f64> = Vec::with_capacity((d * d) as usize);
    for y in -radius..=radius {
        for x in -radius..=radius {
            let n = -((x * x + y * y) as f64);
            g.push((n / (2.0 * sigma * sigma)).exp());
        }
    }
    let max = g.iter().cloned().fold(f64::MIN, f64::max);
    g.into_iter()
        .map(|v| {
            if v < f64::EPSILON * max {
                0.0
            } else {
                v as f32
            }
        })
        .collect()
}

/// Draws the heat map of one normalised xywh box into `map` (`feat_size^2`, row-major,
/// max-composited onto what is there).
pub fn draw_heatmap(map: &mut [f32], anno: [f32; 4], feat_size: usize) {
    assert_eq!(map.len(), feat_size * feat_size, "heat-map buffer size");
    let f = feat_size as f32;
    let radius = gaussian_radius_int(anno[2] * f, anno[3] * f);
    let c = heatmap_center(anno, feat_size);
    if !(c[0].is_finite() && c[1].is_finite()) {
        return;
    }
    let (cx, cy) = (c[0] as i64, c[1] as i64);
    let kernel = gaussian_kernel(radius);
    let (r, d) = (radius as i64, 2 * radius as i64 + 1);
    let n = feat_size as i64;
    for dy in -r..=r {
        let y = cy + dy;
        if y < 0 || y >= n {
            continue;
        }
        for dx in -r..=r {
            let x = cx + dx;
            if x < 0 || x >= n {
                continue;
            }
            let k = kernel[((dy + r) * d + dx + r) as usize];
            let cell = &mut map[(y * n + x) as usize];
            *cell = cell.max(k);
        }
    }
}

/// The heat-map target of one normalised xywh search box: `feat_size^2` values.
pub fn generate_heatmap(anno: [f32; 4], feat_size: usize) -> Vec<f32> {
    let mut map = vec![0.0; feat_size * feat_size];
    draw_heatmap(&mut map, anno, feat_size);
    map
}

#[cfg(test)]
mod tests {
    //! Contract: heat maps, radii and centres bit-identical to the reference's
    //! `generate_heatmap(search_anno, 256, 16)` on `fixtures/losses` caseA and caseB
    //! (caseB holds the edge cases: half-way centres, a centre on column 16, radius 0).
    use super::*;

    fn tensor(st: &safetensors::SafeTensors, name: &str) -> Vec<f32> {
        let t = st.tensor(name).unwrap();
        t.data()
            .chunks_exact(4)
            .map(|b| match t.dtype() {
                safetensors::Dtype::I32 => i32::from_le_bytes(b.try_into().unwrap()) as f32,
                _ => f32::from_le_bytes(b.try_into().unwrap()),
            })
            .collect()
    }

    #[test]
    fn heatmaps_match_reference_exactly() {
        let dir = ortrack_testing::fixtures();
        let bytes = std::fs::read(dir.join("losses/losses.safetensors")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut saw_lost_peak = false;
        for case in ["caseA", "caseB"] {
            let anno = tensor(&st, &format!("{case}.search_anno"));
            let want_map = tensor(&st, &format!("{case}.heatmap"));
            let want_rf = tensor(&st, &format!("{case}.gaussian_radius_float"));
            let want_ri = tensor(&st, &format!("{case}.gaussian_radius_int"));
            let want_c = tensor(&st, &format!("{case}.centers_int"));
            for i in 0..4 {
                let a = [
                    anno[4 * i],
                    anno[4 * i + 1],
                    anno[4 * i + 2],
                    anno[4 * i + 3],
                ];
                let (w, h) = (a[2] * 16.0, a[3] * 16.0);
                assert_eq!(
                    gaussian_radius(w, h, MIN_OVERLAP).to_bits(),
                    want_rf[i].to_bits(),
                    "{case} radius {i}"
                );
                assert_eq!(
                    gaussian_radius_int(w, h) as f32,
                    want_ri[i],
                    "{case} radius int {i}"
                );
                assert_eq!(
                    heatmap_center(a, 16),
                    [want_c[2 * i], want_c[2 * i + 1]],
                    "{case} centre {i}"
                );
                let map = generate_heatmap(a, 16);
                let want = &want_map[i * 256..(i + 1) * 256];
                for (k, (g, e)) in map.iter().zip(want).enumerate() {
                    assert_eq!(
                        g.to_bits(),
                        e.to_bits(),
                        "{case} box {i} cell {k}: {g} vs {e}"
                    );
                }
                if !map.contains(&1.0) {
                    saw_lost_peak = true;
                }
            }
        }
        // caseB target 1 has its centre on column 16: drawn partially, no positive.
        assert!(saw_lost_peak);
    }

    #[test]
    fn far_outside_centre_draws_nothing() {
        let map = generate_heatmap([3.0, 3.0, 0.2, 0.2], 16);
        assert!(map.iter().all(|&v| v == 0.0));
        let map = generate_heatmap([0.4, 0.4, 0.2, 0.2], 8);
        assert_eq!(map.iter().filter(|&&v| v == 1.0).count(), 1);
    }
}
