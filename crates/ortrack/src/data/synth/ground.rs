//! The ground seen from the UAV: a seamless (toroidal) world texture with
//! power-of-two sides, procedural (fields, roads, roofs, vegetation noise at
//! several scales) or made from a user image, and its fixed-point bilinear sampler.

use super::math::{hash2, SynthRng};
use crate::isa::{Isa, IsaLevel};
use image::RgbImage;

/// A world texture; texel `(x, y)` is `px[y * w + x]` packed as `0x00BBGGRR`.
pub(crate) struct Ground {
    pub(crate) w: u32,
    pub(crate) h: u32,
    pub(crate) px: Vec<u32>,
}

fn pack(c: [i32; 3]) -> u32 {
    let r = c[0].clamp(0, 255) as u32;
    let g = c[1].clamp(0, 255) as u32;
    let b = c[2].clamp(0, 255) as u32;
    r | (g << 8) | (b << 16)
}

fn unpack(p: u32) -> [i32; 3] {
    [
        (p & 255) as i32,
        ((p >> 8) & 255) as i32,
        ((p >> 16) & 255) as i32,
    ]
}

/// Periodic value noise on a `size`-square torus (size a power of two) with lattice
/// cells of `1 << cell_log2` pixels, as 0..=255 per pixel; smoothstep interpolation
/// in integers.
fn value_noise(size: u32, cell_log2: u32, seed: u32) -> Vec<u8> {
    let cell = 1u32 << cell_log2;
    let n = (size / cell).max(1);
    let lattice: Vec<u32> = (0..n * n)
        .map(|i| hash2(i % n, i / n, seed) >> 24)
        .collect();
    // Smoothstep weights of the 0..cell sub-positions, in 1/256.
    let wt: Vec<u32> = (0..cell)
        .map(|i| {
            let t = (i * 256 + cell / 2) / cell; // 0..256
            (t * t * (768 - 2 * t)) >> 16
        })
        .collect();
    let mut out = vec![0u8; (size * size) as usize];
    for y in 0..size {
        let cy = (y >> cell_log2) % n;
        let cy1 = (cy + 1) % n;
        let fy = wt[(y & (cell - 1)) as usize];
        let row = &mut out[(y * size) as usize..((y + 1) * size) as usize];
        for (x, o) in row.iter_mut().enumerate() {
            let x = x as u32;
            let cx = (x >> cell_log2) % n;
            let cx1 = (cx + 1) % n;
            let fx = wt[(x & (cell - 1)) as usize];
            let a = lattice[(cy * n + cx) as usize];
            let b = lattice[(cy * n + cx1) as usize];
            let c = lattice[(cy1 * n + cx) as usize];
            let d = lattice[(cy1 * n + cx1) as usize];
            let top = a * (256 - fx) + b * fx;
            let bot = c * (256 - fx) + d * fx;
            *o = ((top * (256 - fy) + bot * fy) >> 16) as u8;
        }
    }
    out
}

#[derive(Clone, Copy)]
enum Parcel {
    Field {
        base: [i32; 3],
        dir: (u32, u32),
        period_log2: u32,
    },
    Meadow {
        base: [i32; 3],
    },
    Forest,
    Soil {
        base: [i32; 3],
    },
    Urban {
        lot: u32,
        seed: u32,
    },
    Water,
}

const CROPS: [[i32; 3]; 7] = [
    [128, 146, 70],
    [170, 160, 90],
    [196, 178, 110],
    [110, 130, 60],
    [150, 120, 80],
    [95, 120, 55],
    [180, 170, 120],
];
const ROOFS: [[i32; 3]; 7] = [
    [160, 80, 60],
    [125, 125, 130],
    [85, 85, 92],
    [140, 95, 75],
    [195, 190, 180],
    [95, 115, 100],
    [170, 110, 90],
];

impl Ground {
    /// A procedural aerial scene on a `size`-square torus (size a power of two,
    /// at least 256); `unit` scales the features (1.0 for 640-pixel-wide frames).
    pub(crate) fn procedural(rng: &mut SynthRng, size: u32, unit: f32) -> Ground {
        debug_assert!(size.is_power_of_two() && size >= 256);
        let seed = rng.next_u32();
        let mut px = vec![0u32; (size * size) as usize];

        // 1. Parcels: a k-d split of the square, each leaf with its own land use.
        let min_side = (90.0 * unit).max(24.0) as u32;
        let mut stack = vec![(0u32, 0u32, size, size)];
        let mut leaves = Vec::new();
        while let Some((x, y, w, h)) = stack.pop() {
            let limit = min_side + rng.below(3 * min_side);
            if w.max(h) <= limit {
                leaves.push((x, y, w, h));
                continue;
            }
            let frac = rng.range(0.3, 0.7);
            if w >= h {
                let s = ((w as f32 * frac) as u32 / 4 * 4).clamp(8, w - 8);
                stack.push((x, y, s, h));
                stack.push((x + s, y, w - s, h));
            } else {
                let s = ((h as f32 * frac) as u32 / 4 * 4).clamp(8, h - 8);
                stack.push((x, y, w, s));
                stack.push((x, y + s, w, h - s));
            }
        }
        let urban_share = rng.range(0.05, 0.35);
        let forest_share = rng.range(0.05, 0.3);
        for &(x0, y0, w, h) in &leaves {
            let u = rng.unit();
            let kind = if u < urban_share {
                Parcel::Urban {
                    lot: ((rng.range(26.0, 50.0) * unit) as u32).max(10),
                    seed: rng.next_u32(),
                }
            } else if u < urban_share + forest_share {
                Parcel::Forest
            } else if u < urban_share + forest_share + 0.04 {
                Parcel::Water
            } else {
                let v = rng.unit();
                let base = *rng.pick(&CROPS);
                let jit = [rng.int(-12, 12), rng.int(-12, 12), rng.int(-8, 8)];
                let base = [base[0] + jit[0], base[1] + jit[1], base[2] + jit[2]];
                if v < 0.55 {
                    let dir = *rng.pick(&[(1, 0), (0, 1), (1, 1), (1, u32::MAX)]);
                    Parcel::Field {
                        base,
                        dir,
                        period_log2: rng.int(2, 4) as u32,
                    }
                } else if v < 0.85 {
                    Parcel::Meadow {
                        base: [base[0] - 20, base[1] + 5, base[2] - 15],
                    }
                } else {
                    Parcel::Soil {
                        base: [base[0] + 15, base[1] - 10, base[2] - 10],
                    }
                }
            };
            fill_parcel(&mut px, size, (x0, y0, w, h), kind, seed);
        }

        // 2. Roads crossing the whole torus (they wrap seamlessly).
        let roads = rng.int(2, 4);
        for _ in 0..roads {
            let horizontal = rng.chance(0.5);
            let pos = rng.below(size);
            let width = ((rng.range(10.0, 18.0) * unit) as u32).max(5);
            paint_road(&mut px, size, horizontal, pos, width);
        }

        // 3. Vegetation / terrain noise at three scales and per-pixel grain.
        let s = seed ^ 0x5bd1_e995;
        let coarse_log2 = ((64.0 * unit).max(8.0) as u32)
            .next_power_of_two()
            .trailing_zeros()
            .min(size.trailing_zeros() - 1);
        let n1 = value_noise(size, coarse_log2, s);
        let n2 = value_noise(
            size,
            coarse_log2.saturating_sub(2).max(1),
            s.wrapping_add(1),
        );
        let n3 = value_noise(size, 1, s.wrapping_add(2));
        for y in 0..size {
            for x in 0..size {
                let i = (y * size + x) as usize;
                let n = (n1[i] as i32 * 4 + n2[i] as i32 * 3 + n3[i] as i32) / 8; // 0..255
                let gain = 200 + n / 2; // 200..327, /256 => 0.78..1.28
                let grain = (hash2(x, y, seed) >> 29) as i32 - 4;
                let c = unpack(px[i]);
                px[i] = pack([
                    c[0] * gain / 256 + grain,
                    c[1] * gain / 256 + grain,
                    c[2] * gain / 256 + grain,
                ]);
            }
        }
        Ground {
            w: size,
            h: size,
            px,
        }
    }

    /// A texture from a user image: resized so that its sides are powers of two
    /// half the texture's (each side changes by at most a factor sqrt 2 in aspect)
    /// and at least `min_side`, then mirrored into a seamless 2x2 tile.
    pub(crate) fn from_image(img: &RgbImage, min_side: u32) -> Ground {
        fn pow2_near(v: f32) -> u32 {
            let lo = (v.max(1.0) as u32).next_power_of_two() / 2;
            let lo = lo.max(1);
            if v / lo as f32 > std::f32::consts::SQRT_2 {
                lo * 2
            } else {
                lo
            }
        }
        let (iw, ih) = img.dimensions();
        let scale = (min_side as f32 / iw.min(ih) as f32).max(1.0);
        let half_w = pow2_near(iw as f32 * scale).clamp(128, 2048);
        let half_h = pow2_near(ih as f32 * scale).clamp(128, 2048);
        let half =
            image::imageops::resize(img, half_w, half_h, image::imageops::FilterType::Triangle);
        let (w, h) = (half_w * 2, half_h * 2);
        let mut px = vec![0u32; (w * h) as usize];
        for y in 0..h {
            let sy = if y < half_h { y } else { h - 1 - y };
            for x in 0..w {
                let sx = if x < half_w { x } else { w - 1 - x };
                let p = half.get_pixel(sx, sy).0;
                px[(y * w + x) as usize] = pack([p[0] as i32, p[1] as i32, p[2] as i32]);
            }
        }
        Ground { w, h, px }
    }

    /// Mean colour of the texture around world point `(x, y)` (radius `r`), for
    /// choosing camouflaged target colours.
    pub(crate) fn mean_near(&self, x: f32, y: f32, r: i32) -> [i32; 3] {
        let (mx, my) = (self.w as i32 - 1, self.h as i32 - 1);
        let mut acc = [0i64; 3];
        let mut n = 0i64;
        for dy in (-r..=r).step_by(3) {
            for dx in (-r..=r).step_by(3) {
                let tx = (x as i32 + dx) & mx;
                let ty = (y as i32 + dy) & my;
                let c = unpack(self.px[(ty * self.w as i32 + tx) as usize]);
                for k in 0..3 {
                    acc[k] += c[k] as i64;
                }
                n += 1;
            }
        }
        [
            (acc[0] / n) as i32,
            (acc[1] / n) as i32,
            (acc[2] / n) as i32,
        ]
    }

    /// Renders the camera's view into `out` (RGB, `width` x `height`): image pixel
    /// centre `p` sees world point `origin + p.x * ax + p.y * ay` (world pixels),
    /// sampled bilinearly in 16.16 fixed point with wrap-around.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sample(
        &self,
        out: &mut [u8],
        lut: &[u8; 256],
        width: u32,
        height: u32,
        origin: (f64, f64),
        ax: (f64, f64),
        ay: (f64, f64),
    ) {
        const ONE: f64 = 65536.0;
        let (mx, my) = (self.w as i64 - 1, self.h as i64 - 1);
        // Reduce the origin modulo the torus so that fixed-point values stay small.
        let ox = origin.0 - (origin.0 / self.w as f64).floor() * self.w as f64;
        let oy = origin.1 - (origin.1 / self.h as f64).floor() * self.h as f64;
        let dux = (ax.0 * ONE).round() as i64;
        let dvx = (ax.1 * ONE).round() as i64;
        let duy = (ay.0 * ONE).round() as i64;
        let dvy = (ay.1 * ONE).round() as i64;
        // Texel centres sit at half-integers: subtract 0.5 before bilinear weights.
        let u0 = ((ox - 0.5) * ONE).round() as i64 + (dux + duy) / 2;
        let v0 = ((oy - 0.5) * ONE).round() as i64 + (dvx + dvy) / 2;
        let tw = self.w as i64;
        let isa = Isa::detect();
        for y in 0..height as i64 {
            // Keep u, v positive so that the shifts floor.
            let u = u0 + y * duy + (1 << 40) * tw;
            let v = v0 + y * dvy + (1 << 40) * self.h as i64;
            let row =
                &mut out[(y as usize) * width as usize * 3..(y as usize + 1) * width as usize * 3];
            let row_pixels = self.sample_row_simd(isa, row, lut, (u, v), (dux, dvx));
            let (u, v) = (u + row_pixels as i64 * dux, v + row_pixels as i64 * dvx);
            self.sample_row(
                &mut row[3 * row_pixels..],
                lut,
                (u, v),
                (dux, dvx),
                (mx, my),
            );
        }
    }

    /// The scalar sampler of [`Ground::sample`] over one run of pixels starting
    /// at fixed-point texture position `(u, v)` and stepping by `du`.
    #[inline]
    fn sample_row(
        &self,
        row: &mut [u8],
        lut: &[u8; 256],
        (mut u, mut v): (i64, i64),
        (dux, dvx): (i64, i64),
        (mx, my): (i64, i64),
    ) {
        let tex = &self.px;
        let tw = self.w as i64;
        for o in row.chunks_exact_mut(3) {
            let ix = (u >> 16) & mx;
            let iy = (v >> 16) & my;
            let ix1 = (ix + 1) & mx;
            let iy1 = (iy + 1) & my;
            let fx = ((u >> 8) & 255) as u32;
            let fy = ((v >> 8) & 255) as u32;
            let r0 = (iy * tw) as usize;
            let r1 = (iy1 * tw) as usize;
            let a = tex[r0 + ix as usize];
            let b = tex[r0 + ix1 as usize];
            let c = tex[r1 + ix as usize];
            let d = tex[r1 + ix1 as usize];
            let (gx, gy) = (256 - fx, 256 - fy);
            // Red and blue together (fields never overflow into each other).
            let rb_t = (((a & 0xFF00FF) * gx + (b & 0xFF00FF) * fx) >> 8) & 0xFF00FF;
            let rb_b = (((c & 0xFF00FF) * gx + (d & 0xFF00FF) * fx) >> 8) & 0xFF00FF;
            let rb = ((rb_t * gy + rb_b * fy) >> 8) & 0xFF00FF;
            let g_t = (((a >> 8) & 255) * gx + ((b >> 8) & 255) * fx) >> 8;
            let g_b = (((c >> 8) & 255) * gx + ((d >> 8) & 255) * fx) >> 8;
            let g = (g_t * gy + g_b * fy) >> 8;
            o[0] = lut[(rb & 255) as usize];
            o[1] = lut[g as usize];
            o[2] = lut[(rb >> 16) as usize];
            u += dux;
            v += dvx;
        }
    }

    /// The AVX2 sampler where `isa` allows it, else nothing done; returns the
    /// pixels done.
    fn sample_row_simd(
        &self,
        isa: Isa,
        row: &mut [u8],
        lut: &[u8; 256],
        uv: (i64, i64),
        duv: (i64, i64),
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        if isa.level() >= IsaLevel::Avx2 {
            // SAFETY: a token of level Avx2 or above exists only where the CPU has
            // AVX2 (the token's invariant).
            return unsafe { self.sample_row_avx2(row, lut, uv, duv) };
        }
        let _ = (isa, row, lut, uv, duv);
        0
    }

    /// [`Ground::sample_row`] eight pixels at a time with AVX2 gathers, on as
    /// many whole groups of eight as `row` holds; returns the pixels done. The
    /// same integer arithmetic on the low 32 bits of `u` and `v` (all the
    /// texture index and weight bits lie below bit 32, and wrapping addition keeps
    /// them exact), so the output is bit-identical to the scalar path's.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn sample_row_avx2(
        &self,
        row: &mut [u8],
        lut: &[u8; 256],
        (u, v): (i64, i64),
        (dux, dvx): (i64, i64),
    ) -> usize {
        use std::arch::x86_64::*;
        let groups = row.len() / 24;
        if groups == 0
            || !self.w.is_power_of_two()
            || !self.h.is_power_of_two()
            || self.w > 1 << 15
            || self.h > 1 << 15
            || self.px.len() != self.w as usize * self.h as usize
        {
            return 0;
        }
        let tex = self.px.as_ptr() as *const i32;
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let splat = |x: i64| _mm256_set1_epi32(x as i32);
        let mut uu = _mm256_add_epi32(splat(u), _mm256_mullo_epi32(lane, splat(dux)));
        let mut vv = _mm256_add_epi32(splat(v), _mm256_mullo_epi32(lane, splat(dvx)));
        let (su, sv) = (splat(dux.wrapping_mul(8)), splat(dvx.wrapping_mul(8)));
        let (mx, my) = (splat(self.w as i64 - 1), splat(self.h as i64 - 1));
        let shift = _mm_cvtsi32_si128(self.w.trailing_zeros() as i32);
        let (m8, mrb, one, full) = (splat(255), splat(0xFF00FF), splat(1), splat(256));
        let mut rb_out = [0u32; 8];
        let mut g_out = [0u32; 8];
        for gi in 0..groups {
            let ix = _mm256_and_si256(_mm256_srli_epi32(uu, 16), mx);
            let iy = _mm256_and_si256(_mm256_srli_epi32(vv, 16), my);
            let ix1 = _mm256_and_si256(_mm256_add_epi32(ix, one), mx);
            let iy1 = _mm256_and_si256(_mm256_add_epi32(iy, one), my);
            let fx = _mm256_and_si256(_mm256_srli_epi32(uu, 8), m8);
            let fy = _mm256_and_si256(_mm256_srli_epi32(vv, 8), m8);
            let gx = _mm256_sub_epi32(full, fx);
            let gy = _mm256_sub_epi32(full, fy);
            let r0 = _mm256_sll_epi32(iy, shift);
            let r1 = _mm256_sll_epi32(iy1, shift);
            // SAFETY: every lane's index is (iy << log2 w) + ix with ix < w and
            // iy < h (masked by w - 1, h - 1; both powers of two, checked above),
            // so below w * h = the texture's length.
            let (a, b, c, d) = unsafe {
                (
                    _mm256_i32gather_epi32::<4>(tex, _mm256_add_epi32(r0, ix)),
                    _mm256_i32gather_epi32::<4>(tex, _mm256_add_epi32(r0, ix1)),
                    _mm256_i32gather_epi32::<4>(tex, _mm256_add_epi32(r1, ix)),
                    _mm256_i32gather_epi32::<4>(tex, _mm256_add_epi32(r1, ix1)),
                )
            };
            let mul = _mm256_mullo_epi32;
            let lerp_rb = |p: __m256i, q: __m256i, wp: __m256i, wq: __m256i| {
                let s = _mm256_add_epi32(
                    mul(_mm256_and_si256(p, mrb), wp),
                    mul(_mm256_and_si256(q, mrb), wq),
                );
                _mm256_and_si256(_mm256_srli_epi32(s, 8), mrb)
            };
            let rb_t = lerp_rb(a, b, gx, fx);
            let rb_b = lerp_rb(c, d, gx, fx);
            let rb = lerp_rb(rb_t, rb_b, gy, fy);
            let green = |p: __m256i| _mm256_and_si256(_mm256_srli_epi32(p, 8), m8);
            let lerp_g = |p: __m256i, q: __m256i, wp: __m256i, wq: __m256i| {
                _mm256_srli_epi32(_mm256_add_epi32(mul(p, wp), mul(q, wq)), 8)
            };
            let g_t = lerp_g(green(a), green(b), gx, fx);
            let g_b = lerp_g(green(c), green(d), gx, fx);
            let g = lerp_g(g_t, g_b, gy, fy);
            // SAFETY: each array holds exactly 8 u32 = one 256-bit store.
            unsafe {
                _mm256_storeu_si256(rb_out.as_mut_ptr() as *mut __m256i, rb);
                _mm256_storeu_si256(g_out.as_mut_ptr() as *mut __m256i, g);
            }
            let o = &mut row[24 * gi..24 * gi + 24];
            for k in 0..8 {
                o[3 * k] = lut[(rb_out[k] & 255) as usize];
                o[3 * k + 1] = lut[g_out[k] as usize];
                o[3 * k + 2] = lut[(rb_out[k] >> 16) as usize];
            }
            uu = _mm256_add_epi32(uu, su);
            vv = _mm256_add_epi32(vv, sv);
        }
        8 * groups
    }
}

fn fill_parcel(
    px: &mut [u32],
    size: u32,
    (x0, y0, w, h): (u32, u32, u32, u32),
    kind: Parcel,
    seed: u32,
) {
    for y in y0..y0 + h {
        for x in x0..x0 + w {
            let (lx, ly) = (x - x0, y - y0);
            let c = match kind {
                Parcel::Field {
                    base,
                    dir,
                    period_log2,
                } => {
                    let t = x.wrapping_mul(dir.0).wrapping_add(y.wrapping_mul(dir.1))
                        & ((1 << period_log2) - 1);
                    let d = if t < (1 << (period_log2 - 1)) { 9 } else { -9 };
                    // A darker 2-pixel margin (hedge / track) around the field.
                    let edge = lx < 2 || ly < 2 || lx + 2 >= w || ly + 2 >= h;
                    if edge {
                        [base[0] - 45, base[1] - 30, base[2] - 35]
                    } else {
                        [base[0] + d, base[1] + d, base[2] + d / 2]
                    }
                }
                Parcel::Meadow { base } => base,
                Parcel::Soil { base } => base,
                Parcel::Forest => {
                    // Tree crowns: bright tops on a dark canopy, from a cell hash.
                    let h1 = hash2(x / 6, y / 6, seed ^ 0x0f0f);
                    let cx = (x % 6) as i32 - 3;
                    let cy = (y % 6) as i32 - 3;
                    let r = cx * cx + cy * cy;
                    let lum = if h1 & 3 != 0 && r < 7 {
                        20 - 2 * r
                    } else {
                        -15
                    };
                    [50 + lum, 78 + lum, 40 + lum / 2]
                }
                Parcel::Water => [52, 78, 88],
                Parcel::Urban { lot, seed: s } => urban_pixel(lx, ly, lot, s),
            };
            px[(y * size + x) as usize] = pack(c);
        }
    }
}

/// One pixel of an urban parcel: a grid of lots, each a building with a gabled
/// roof (two shades and a ridge line), its shadow and pavement around it.
fn urban_pixel(lx: u32, ly: u32, lot: u32, seed: u32) -> [i32; 3] {
    let (i, j) = (lx / lot, ly / lot);
    let (u, v) = ((lx % lot) as i32, (ly % lot) as i32);
    let h = hash2(i, j, seed);
    let pave = [128, 126, 120];
    if h & 7 == 0 {
        return [112, 130, 80]; // a garden lot
    }
    let m = 3 + (h >> 3 & 3) as i32;
    let (x1, y1) = (lot as i32 - m - 2, lot as i32 - m - 2);
    let roof = ROOFS[((h >> 5) % ROOFS.len() as u32) as usize];
    let inside = u >= m && u < x1 && v >= m && v < y1;
    if inside {
        let ridge_x = (x1 - m) > (y1 - m);
        let (a, mid) = if ridge_x {
            (v, (m + y1) / 2)
        } else {
            (u, (m + x1) / 2)
        };
        if a == mid {
            return [roof[0] - 40, roof[1] - 40, roof[2] - 40];
        }
        let d = if a < mid { 14 } else { -14 };
        return [roof[0] + d, roof[1] + d, roof[2] + d];
    }
    // Shadow cast towards +x, +y.
    let shadow = u >= m + 3 && u < x1 + 3 && v >= m + 3 && v < y1 + 3;
    if shadow {
        [pave[0] - 60, pave[1] - 60, pave[2] - 55]
    } else {
        pave
    }
}

fn paint_road(px: &mut [u32], size: u32, horizontal: bool, pos: u32, width: u32) {
    let mask = size - 1;
    for along in 0..size {
        for a in 0..width + 4 {
            let across = (pos + a) & mask;
            let (x, y) = if horizontal {
                (along, across)
            } else {
                (across, along)
            };
            let c = if a < 2 || a >= width + 2 {
                [150, 150, 144] // kerb / sidewalk
            } else {
                let k = a - 2;
                let centre = k == width / 2 && (along & 15) < 8;
                let edge_line = k == 1 || k + 2 == width;
                if centre {
                    [210, 200, 120]
                } else if edge_line {
                    [190, 190, 190]
                } else {
                    [72, 72, 75]
                }
            };
            px[(y * size + x) as usize] = pack(c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn procedural_ground_is_reproducible_and_textured() {
        let a = Ground::procedural(&mut SynthRng::new(3, 0), 256, 0.5);
        let b = Ground::procedural(&mut SynthRng::new(3, 0), 256, 0.5);
        assert_eq!(a.px, b.px);
        // Textured: many distinct colours, not a flat fill.
        let mut v = a.px.clone();
        v.sort_unstable();
        v.dedup();
        assert!(v.len() > 500, "{} distinct colours", v.len());
    }

    #[test]
    fn simd_sampler_is_bit_identical_to_the_scalar_one() {
        let isa = Isa::detect_hardware();
        if isa.level() < IsaLevel::Avx2 {
            eprintln!("no AVX2 on this CPU: only the scalar sampler runs, nothing to compare");
            return;
        }
        let g = Ground::procedural(&mut SynthRng::new(9, 0), 256, 0.5);
        let lut: [u8; 256] = std::array::from_fn(|i| (255 - i) as u8);
        let mx = (g.w as i64 - 1, g.h as i64 - 1);
        // Rotations, scales, negative steps, sub-pixel starts; 37 pixels = 4
        // groups of 8 and a scalar tail of 5.
        for (k, (du, dv)) in [
            (65536i64, 0i64),
            (48213, -30011),
            (-70001, 12345),
            (-3, 91234),
            (123457, 65536),
        ]
        .into_iter()
        .enumerate()
        {
            let start = (
                (1i64 << 40) * 256 + 7919 * k as i64,
                (1i64 << 40) * 256 - 104729,
            );
            let mut a = vec![0u8; 37 * 3];
            let mut b = vec![0u8; 37 * 3];
            g.sample_row(&mut a, &lut, start, (du, dv), mx);
            let done = g.sample_row_simd(isa, &mut b, &lut, start, (du, dv));
            assert_eq!(done, 32);
            let rest = (start.0 + 32 * du, start.1 + 32 * dv);
            g.sample_row(&mut b[96..], &lut, rest, (du, dv), mx);
            assert_eq!(a, b, "steps ({du}, {dv})");
        }
    }

    #[test]
    fn sampler_at_unit_scale_reproduces_texels() {
        let g = Ground::procedural(&mut SynthRng::new(4, 0), 256, 0.5);
        let mut out = vec![0u8; 16 * 8 * 3];
        // Pixel centre (x + 0.5) lands on texel centre 10 + x + 0.5: no blending.
        let identity: [u8; 256] = std::array::from_fn(|i| i as u8);
        g.sample(
            &mut out,
            &identity,
            16,
            8,
            (10.0, 20.0),
            (1.0, 0.0),
            (0.0, 1.0),
        );
        for y in 0..8u32 {
            for x in 0..16u32 {
                let t = unpack(g.px[((20 + y) * 256 + 10 + x) as usize]);
                let o = &out[((y * 16 + x) * 3) as usize..][..3];
                assert_eq!([o[0] as i32, o[1] as i32, o[2] as i32], t, "pixel {x},{y}");
            }
        }
    }
}
