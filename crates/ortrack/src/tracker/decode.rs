//! From head maps to a box in the frame: windowed argmax decode (float32, as
//! torch computes it), then `map_box_back` and `clip_box` (float64, as the
//! reference's Python does). Fixtures README section 8 and section 11 items 3-7.

use crate::network::{argmax_first, HeadMaps};

/// The box decoded from one set of head maps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded {
    /// Row-major index of the windowed score maximum (`row * feat_size + col`).
    pub cell: usize,
    /// The windowed score at that cell (`hann * score`): the confidence.
    pub score: f32,
    /// `(cx, cy, w, h)` normalised to the search crop, float32.
    pub box_cxcywh: [f32; 4],
}

/// `cal_bbox` on `window * score`: the first maximal cell of the windowed map
/// (row-major), the offset and size read at that cell.
///
/// `response` is scratch space for the windowed map (reused across frames).
/// The maps must hold `feat_size^2` (score) and `2 * feat_size^2` (size,
/// offset) values and `window` `feat_size^2`; callers check this.
pub fn decode_windowed(maps: &HeadMaps, window: &[f32], response: &mut Vec<f32>) -> Decoded {
    response.clear();
    response.extend(window.iter().zip(&maps.score).map(|(&w, &s)| w * s));
    let cell = argmax_first(response);
    Decoded {
        cell,
        score: response[cell],
        box_cxcywh: maps.box_at(cell),
    }
}

/// The decoded box in search-crop pixels: `box * search_size / resize_factor`,
/// in float32 (torch multiplies by the integer size, then divides by
/// `float32(resize_factor)`).
pub fn box_in_crop_pixels(
    box_cxcywh: [f32; 4],
    search_size: usize,
    resize_factor: f64,
) -> [f32; 4] {
    let s = search_size as f32;
    let r = resize_factor as f32;
    box_cxcywh.map(|v| v * s / r)
}

/// `map_box_back`: a `(cx, cy, w, h)` box in search-crop pixels (scaled to frame
/// units) back to a frame `[x, y, w, h]`, assuming the crop is centred on the
/// previous box's centre (the reference ignores the rounding of the crop origin).
pub fn map_box_back(
    pred_cxcywh: [f64; 4],
    prev_xywh: [f64; 4],
    search_size: usize,
    resize_factor: f64,
) -> [f64; 4] {
    let cx_prev = prev_xywh[0] + 0.5 * prev_xywh[2];
    let cy_prev = prev_xywh[1] + 0.5 * prev_xywh[3];
    let [cx, cy, w, h] = pred_cxcywh;
    let half_side = 0.5 * search_size as f64 / resize_factor;
    let cx_real = cx + (cx_prev - half_side);
    let cy_real = cy + (cy_prev - half_side);
    [cx_real - 0.5 * w, cy_real - 0.5 * h, w, h]
}

/// Python's `max(a, b)`: `b` only if `b > a`.
#[inline]
fn py_max(a: f64, b: f64) -> f64 {
    if b > a {
        b
    } else {
        a
    }
}

/// Python's `min(a, b)`: `b` only if `b < a`.
#[inline]
fn py_min(a: f64, b: f64) -> f64 {
    if b < a {
        b
    } else {
        a
    }
}

/// `clip_box(box, H, W, margin)`: keeps at least `margin` pixels of the box in
/// the frame and makes it at least `margin` wide and high. The width is
/// recomputed from the clamped corners (so it may change by an ulp even when
/// nothing is clipped), exactly as the reference.
pub fn clip_box(bbox: [f64; 4], frame_h: usize, frame_w: usize, margin: f64) -> [f64; 4] {
    let (fw, fh) = (frame_w as f64, frame_h as f64);
    let [x1, y1, w, h] = bbox;
    let (x2, y2) = (x1 + w, y1 + h);
    let x1 = py_min(py_max(0.0, x1), fw - margin);
    let x2 = py_min(py_max(margin, x2), fw);
    let y1 = py_min(py_max(0.0, y1), fh - margin);
    let y2 = py_min(py_max(margin, y2), fh);
    let w = py_max(margin, x2 - x1);
    let h = py_max(margin, y2 - y1);
    [x1, y1, w, h]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_takes_the_first_windowed_maximum() {
        let mut maps = HeadMaps::zeros(4);
        maps.score[5] = 0.5;
        maps.score[6] = 0.5;
        maps.score[15] = 0.9;
        maps.offset[5] = 0.25; // x
        maps.offset[16 + 5] = 0.75; // y
        maps.size[5] = 0.1;
        maps.size[16 + 5] = 0.2;
        // A window that suppresses the corner cell.
        let mut window = vec![1.0f32; 16];
        window[15] = 0.1;
        let d = decode_windowed(&maps, &window, &mut Vec::new());
        assert_eq!(d.cell, 5);
        assert_eq!(d.score, 0.5);
        assert_eq!(d.box_cxcywh, [1.25 / 4.0, 1.75 / 4.0, 0.1, 0.2]);
    }

    #[test]
    fn map_back_and_clip_follow_the_reference() {
        // Crop centred on (50, 40), resize factor 2: a prediction at the crop
        // centre maps back onto the previous centre.
        let b = map_box_back([64.0, 64.0, 10.0, 20.0], [45.0, 30.0, 10.0, 20.0], 256, 2.0);
        assert_eq!(b, [45.0, 30.0, 10.0, 20.0]);
        // Clipping: the box is pushed in to keep a 10 px margin, and a tiny
        // box grows to 10 px.
        assert_eq!(
            clip_box([-5.0, 95.0, 3.0, 2.0], 100, 200, 10.0),
            [0.0, 90.0, 10.0, 10.0]
        );
        assert_eq!(
            clip_box([195.0, 10.0, 30.0, 40.0], 100, 200, 10.0),
            [190.0, 10.0, 10.0, 40.0]
        );
        // NaN follows Python's max/min (which keep the first argument unless
        // the comparison holds): no panic, no NaN box.
        let c = clip_box([f64::NAN, 5.0, 20.0, 20.0], 100, 200, 10.0);
        assert_eq!(c[0], 0.0);
    }
}
