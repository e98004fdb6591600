//! `sample_target`: the square, zero-padded crop around a box that both the
//! template and the search region are cut with (docs/spec.md, section 4, fixtures README
//! sections 7 and 11).
//!
//! The reference (OSTrack's `processing_utils.sample_target`) crops
//! `crop_sz = ceil(sqrt(w * h) * factor)` pixels around the box centre, pads
//! what falls outside the frame with zeros and resizes to `out_sz` with
//! `cv2.resize` (`INTER_LINEAR`). Reproduced exactly, quirks included:
//!
//! * the crop origin `x1 = round(x + 0.5 * w - 0.5 * crop_sz)` uses Python's
//!   round-half-to-even;
//! * the right/bottom pads are `max(x2 - W + 1, 0)`: a crop touching the right or
//!   bottom border never copies the frame's last column/row and pads one zero
//!   column/row instead;
//! * the padding mask is what `cv2.resize` of the float "1 = padding" array
//!   followed by a cast to bool gives: 1 wherever any padded source pixel has a
//!   non-zero bilinear weight.
//!
//! The padded `crop_sz x crop_sz` intermediate is never built: the resizer reads
//! frame rows directly and treats padding as zeros, so a search crop costs two
//! resize passes over at most `2 * out_sz` source rows.

use super::resize::{horizontal_taps, vertical_taps, LinearResizer, RowSource, Tap};
use crate::data::Frame;

/// Largest crop side accepted (pixels). Far beyond any tracking crop; it keeps
/// the arithmetic in range for absurd boxes.
pub const MAX_CROP_SIZE: usize = 1 << 20;

/// Where a crop lies in its frame (all in frame pixels; the window is
/// `[x1, x2) x [y1, y2)` and may extend past the frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CropGeometry {
    /// Side of the square crop window before resizing (`crop_sz`).
    pub crop_size: usize,
    /// Left edge of the window.
    pub x1: i64,
    /// Top edge of the window.
    pub y1: i64,
    /// Right edge (exclusive), `x1 + crop_size`.
    pub x2: i64,
    /// Bottom edge (exclusive), `y1 + crop_size`.
    pub y2: i64,
    /// Zero rows above the copied part.
    pub pad_top: usize,
    /// Zero rows below the copied part (with the reference's `+1`).
    pub pad_bottom: usize,
    /// Zero columns left of the copied part.
    pub pad_left: usize,
    /// Zero columns right of the copied part (with the reference's `+1`).
    pub pad_right: usize,
}

impl CropGeometry {
    /// Computes the crop window of `sample_target` for box `[x, y, w, h]` in a
    /// `frame_w x frame_h` frame.
    pub fn new(
        bbox: [f64; 4],
        factor: f64,
        frame_w: usize,
        frame_h: usize,
    ) -> Result<Self, CropError> {
        let [x, y, w, h] = bbox;
        if !bbox.iter().all(|v| v.is_finite()) {
            return Err(CropError::NonFiniteBox(bbox));
        }
        if w <= 0.0 || h <= 0.0 {
            return Err(CropError::EmptyBox(bbox));
        }
        if !(factor.is_finite() && factor > 0.0) {
            return Err(CropError::Factor(factor));
        }
        let side = ((w * h).sqrt() * factor).ceil();
        if side < 1.0 {
            return Err(CropError::TooSmall { bbox, factor });
        }
        if side > MAX_CROP_SIZE as f64 {
            return Err(CropError::TooLarge { bbox, factor });
        }
        let crop_size = side as usize;
        let half = crop_size as f64 * 0.5;
        let x1f = (x + 0.5 * w - half).round_ties_even();
        let y1f = (y + 0.5 * h - half).round_ties_even();
        // Far-away windows cannot overlap the frame; keep the integers small.
        let limit = 4.0 * MAX_CROP_SIZE as f64 + (frame_w.max(frame_h) as f64);
        if x1f.abs() > limit || y1f.abs() > limit {
            return Err(CropError::OutsideFrame {
                bbox,
                frame_w,
                frame_h,
            });
        }
        let (x1, y1) = (x1f as i64, y1f as i64);
        let (x2, y2) = (x1 + crop_size as i64, y1 + crop_size as i64);
        let (fw, fh) = (frame_w as i64, frame_h as i64);
        let pad_left = (-x1).max(0);
        let pad_right = (x2 - fw + 1).max(0);
        let pad_top = (-y1).max(0);
        let pad_bottom = (y2 - fh + 1).max(0);
        // The reference copies im[y1 + top : y2 - bottom, x1 + left : x2 - right];
        // an empty (or, with numpy's negative indices, wrapped) slice has no
        // meaning, so such windows are an error.
        if x1 + pad_left >= x2 - pad_right || y1 + pad_top >= y2 - pad_bottom {
            return Err(CropError::OutsideFrame {
                bbox,
                frame_w,
                frame_h,
            });
        }
        Ok(Self {
            crop_size,
            x1,
            y1,
            x2,
            y2,
            pad_top: pad_top as usize,
            pad_bottom: pad_bottom as usize,
            pad_left: pad_left as usize,
            pad_right: pad_right as usize,
        })
    }

    /// `out_size / crop_size` (float64), the factor from frame to crop pixels.
    pub fn resize_factor(&self, out_size: usize) -> f64 {
        out_size as f64 / self.crop_size as f64
    }

    /// Frame rows copied into the crop: `[y1 + pad_top, y2 - pad_bottom)`.
    pub fn image_rows(&self) -> std::ops::Range<usize> {
        (self.y1 + self.pad_top as i64) as usize..(self.y2 - self.pad_bottom as i64) as usize
    }

    /// Frame columns copied into the crop: `[x1 + pad_left, x2 - pad_right)`.
    pub fn image_cols(&self) -> std::ops::Range<usize> {
        (self.x1 + self.pad_left as i64) as usize..(self.x2 - self.pad_right as i64) as usize
    }
}

/// Why a crop cannot be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CropError {
    /// A coordinate is NaN or infinite.
    #[error("box {0:?} has a non-finite coordinate")]
    NonFiniteBox([f64; 4]),
    /// Width or height is zero or negative.
    #[error("box {0:?} has zero or negative width/height")]
    EmptyBox([f64; 4]),
    /// The area factor is not a positive number.
    #[error("search area factor {0} is not a positive number")]
    Factor(f64),
    /// `ceil(sqrt(w * h) * factor) < 1` (the reference's "Too small bounding box").
    #[error("too small bounding box: {bbox:?} with factor {factor} gives a crop under 1 px")]
    TooSmall {
        /// The box.
        bbox: [f64; 4],
        /// The area factor.
        factor: f64,
    },
    /// The crop would be larger than [`MAX_CROP_SIZE`].
    #[error("box {bbox:?} with factor {factor} gives a crop over {MAX_CROP_SIZE} px")]
    TooLarge {
        /// The box.
        bbox: [f64; 4],
        /// The area factor.
        factor: f64,
    },
    /// The crop window does not overlap the part of the frame the reference copies.
    #[error("the crop window of box {bbox:?} does not overlap the {frame_w}x{frame_h} frame")]
    OutsideFrame {
        /// The box.
        bbox: [f64; 4],
        /// Frame width.
        frame_w: usize,
        /// Frame height.
        frame_h: usize,
    },
    /// The output buffer has the wrong length.
    #[error("crop output buffer has {got} bytes, expected {expected}")]
    OutputSize {
        /// Bytes given.
        got: usize,
        /// Bytes expected (`3 * out_size^2`).
        expected: usize,
    },
}

/// One `sample_target` result.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    /// The resized crop, `size x size` RGB8, HWC.
    pub image: Vec<u8>,
    /// Padding mask, `size x size`, 1 = the pixel draws on padding (unused by
    /// the network, kept for parity and training).
    pub mask: Vec<u8>,
    /// Output side in pixels.
    pub size: usize,
    /// `size / crop_size`.
    pub resize_factor: f64,
    /// Where the crop window lies in the frame.
    pub geometry: CropGeometry,
}

/// `sample_target(frame, box_xywh, factor, out_size)` of the reference: the crop,
/// its padding mask, the resize factor and the window geometry.
pub fn sample_target(
    frame: &Frame<'_>,
    bbox: [f64; 4],
    factor: f64,
    out_size: usize,
) -> Result<Crop, CropError> {
    let mut sampler = CropSampler::new();
    let mut image = vec![0u8; 3 * out_size * out_size];
    let geometry = sampler.sample_into(frame, bbox, factor, out_size, &mut image)?;
    let mut mask = vec![0u8; out_size * out_size];
    padding_mask_into(&geometry, out_size, &mut mask, &mut sampler);
    Ok(Crop {
        image,
        mask,
        size: out_size,
        resize_factor: geometry.resize_factor(out_size),
        geometry,
    })
}

/// Rows of the virtual zero-padded crop, read straight from the frame.
struct PaddedRows<'f, 'b> {
    frame: &'f Frame<'f>,
    g: CropGeometry,
    /// `3 * crop_size` bytes; the pad columns stay zero.
    buf: &'b mut Vec<u8>,
    /// Whether columns need padding (else rows are sliced from the frame).
    padded: bool,
}

impl RowSource for PaddedRows<'_, '_> {
    #[inline]
    fn row(&mut self, r: usize) -> Option<&[u8]> {
        let g = &self.g;
        if r < g.pad_top || r >= g.crop_size - g.pad_bottom {
            return None;
        }
        let fy = (g.y1 + r as i64) as usize;
        let src = self.frame.row(fy);
        let cols = g.image_cols();
        if !self.padded {
            return Some(&src[3 * cols.start..3 * cols.end]);
        }
        let start = 3 * g.pad_left;
        self.buf[start..start + 3 * cols.len()].copy_from_slice(&src[3 * cols.start..3 * cols.end]);
        Some(&self.buf[..])
    }
}

/// A reusable `sample_target` for the tracking loop: keeps its tables and row
/// buffers, so steady-state cropping does not allocate, and computes the
/// padding mask only on request.
#[derive(Debug, Default)]
pub struct CropSampler {
    resizer: LinearResizer,
    row: Vec<u8>,
    taps: Vec<Tap>,
    inside: Vec<bool>,
}

impl CropSampler {
    /// An empty sampler.
    pub fn new() -> Self {
        Self::default()
    }

    /// Crops box `bbox` with area factor `factor` from `frame` and resizes it
    /// into `out` (`3 * out_size^2` bytes, HWC RGB), exactly as the reference.
    pub fn sample_into(
        &mut self,
        frame: &Frame<'_>,
        bbox: [f64; 4],
        factor: f64,
        out_size: usize,
        out: &mut [u8],
    ) -> Result<CropGeometry, CropError> {
        let g = CropGeometry::new(bbox, factor, frame.width(), frame.height())?;
        let expected = 3 * out_size * out_size;
        if out.len() != expected || out_size == 0 {
            return Err(CropError::OutputSize {
                got: out.len(),
                expected,
            });
        }
        let padded = g.pad_left > 0 || g.pad_right > 0;
        if padded {
            self.row.clear();
            self.row.resize(3 * g.crop_size, 0);
        }
        let mut rows = PaddedRows {
            frame,
            g,
            buf: &mut self.row,
            padded,
        };
        self.resizer
            .resize_rows::<3>(g.crop_size, g.crop_size, out_size, out_size, &mut rows, out);
        Ok(g)
    }
}

/// The reference's padding mask of a crop with geometry `g` resized to
/// `out_size`: `mask[y][x] = 1` iff some source pixel with a non-zero bilinear
/// weight (OpenCV's float path: a tap with fractional weight 0 does not count)
/// lies in the padding. Separable because the copied region is a rectangle.
fn padding_mask_into(g: &CropGeometry, out_size: usize, mask: &mut [u8], s: &mut CropSampler) {
    let inside_range = |lo: usize, hi: usize, t: &Tap| {
        let ok = |i: u32| (lo..hi).contains(&(i as usize));
        ok(t.s0) && (t.f == 0.0 || ok(t.s1))
    };
    vertical_taps(g.crop_size, out_size, &mut s.taps);
    let rows_inside: Vec<bool> = s
        .taps
        .iter()
        .map(|t| inside_range(g.pad_top, g.crop_size - g.pad_bottom, t))
        .collect();
    horizontal_taps(g.crop_size, out_size, &mut s.taps);
    s.inside.clear();
    s.inside.extend(
        s.taps
            .iter()
            .map(|t| inside_range(g.pad_left, g.crop_size - g.pad_right, t)),
    );
    for (row, &ri) in mask.chunks_exact_mut(out_size).zip(&rows_inside) {
        for (m, &ci) in row.iter_mut().zip(&s.inside) {
            *m = u8::from(!(ri && ci));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_buf(w: usize, h: usize) -> crate::data::FrameBuf {
        let data = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        crate::data::FrameBuf::from_raw(data, w, h).unwrap()
    }

    #[test]
    fn geometry_follows_the_reference_quirks() {
        // inside_tie template: round(128.5) = 128 (half to even).
        let g = CropGeometry::new([152.0, 87.0, 72.0, 49.0], 2.0, 640, 360).unwrap();
        assert_eq!(
            (g.crop_size, g.x1, g.y1, g.x2, g.y2),
            (119, 128, 52, 247, 171)
        );
        // border_br template: the crop ends exactly at W = 640, yet one column is padded.
        let g = CropGeometry::new([545.0, 297.0, 63.0, 63.0], 2.0, 640, 360).unwrap();
        assert_eq!(
            (g.pad_top, g.pad_bottom, g.pad_left, g.pad_right),
            (0, 33, 0, 1)
        );
        assert_eq!(g.image_cols(), 514..639);
        assert_eq!(g.image_rows(), 266..359);
    }

    #[test]
    fn bad_boxes_are_errors() {
        let f = frame_buf(40, 30);
        let v = f.view();
        let e = |b: [f64; 4]| sample_target(&v, b, 2.0, 16).unwrap_err();
        assert!(matches!(
            e([f64::NAN, 1.0, 2.0, 2.0]),
            CropError::NonFiniteBox(_)
        ));
        assert!(matches!(e([1.0, 1.0, 0.0, 2.0]), CropError::EmptyBox(_)));
        assert!(matches!(e([1.0, 1.0, -3.0, 2.0]), CropError::EmptyBox(_)));
        assert!(matches!(
            e([500.0, 1.0, 5.0, 5.0]),
            CropError::OutsideFrame { .. }
        ));
        assert!(matches!(
            e([-50.0, -50.0, 5.0, 5.0]),
            CropError::OutsideFrame { .. }
        ));
        assert!(matches!(
            e([1e300, 0.0, 5.0, 5.0]),
            CropError::OutsideFrame { .. }
        ));
        assert!(matches!(
            e([0.0, 0.0, 1e200, 1e200]),
            CropError::TooLarge { .. }
        ));
        assert!(matches!(
            sample_target(&v, [1.0, 1.0, 2.0, 2.0], 0.0, 16),
            Err(CropError::Factor(_))
        ));
        // A tiny box still gives a 1-pixel crop, as in the reference.
        let c = sample_target(&v, [10.0, 10.0, 1e-3, 1e-3], 2.0, 4).unwrap();
        assert_eq!(c.geometry.crop_size, 1);
        assert!(c.image.chunks(3).all(|p| p == v.pixel(10, 10)));
    }

    #[test]
    fn unpadded_crop_at_native_size_is_a_copy() {
        let f = frame_buf(50, 40);
        let v = f.view();
        // crop_sz = ceil(10 * 2) = 20, x1 = round(15 + 5 - 10) = 10.
        let c = sample_target(&v, [15.0, 12.0, 10.0, 10.0], 2.0, 20).unwrap();
        assert_eq!(c.resize_factor, 1.0);
        assert!(c.mask.iter().all(|&m| m == 0));
        for y in 0..20 {
            for x in 0..20 {
                let p = &c.image[(y * 20 + x) * 3..(y * 20 + x) * 3 + 3];
                assert_eq!(p, v.pixel(10 + x, 7 + y));
            }
        }
    }

    #[test]
    fn virtual_padding_equals_resizing_the_padded_crop() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let f = frame_buf(64, 48);
        let v = f.view();
        let mut sampler = CropSampler::new();
        for _ in 0..200 {
            let bbox = [
                rng.random_range(-30.0..80.0),
                rng.random_range(-30.0..60.0),
                rng.random_range(1.0..40.0),
                rng.random_range(1.0..40.0),
            ];
            let factor = [2.0, 4.0][rng.random_range(0..2)];
            let out = rng.random_range(1..70);
            let mut got = vec![0u8; 3 * out * out];
            let g = match sampler.sample_into(&v, bbox, factor, out, &mut got) {
                Ok(g) => g,
                Err(CropError::OutsideFrame { .. }) => continue,
                Err(e) => panic!("{e}"),
            };
            // Build the padded crop explicitly, as the reference does.
            let n = g.crop_size;
            let mut padded = vec![0u8; 3 * n * n];
            for fy in g.image_rows() {
                for fx in g.image_cols() {
                    let (r, c) = ((fy as i64 - g.y1) as usize, (fx as i64 - g.x1) as usize);
                    padded[(r * n + c) * 3..(r * n + c) * 3 + 3].copy_from_slice(&v.pixel(fx, fy));
                }
            }
            let want = super::super::resize::resize_linear_u8(&padded, n, n, 3, out, out).unwrap();
            assert_eq!(got, want, "{bbox:?} {factor} {out}");
        }
    }
}
