//! Bilinear resizing that is byte-exact with OpenCV's `cv2.resize(..., INTER_LINEAR)`
//! on `uint8` images.
//!
//! Why hand-written: the crops must be identical to the reference's to the last
//! level (fixtures README section 8: one level of difference in a crop flips the
//! score-map argmax on most frames and the trajectories diverge by hundreds of
//! pixels). The maintained crate that claims this contract, kornia-imgproc 0.2
//! (`resize_opencv_u8`), was measured exact on downscales but off by one level on
//! 2 to 202 bytes of every upscaling fixture crop (docs/spec.md, section 4), so it cannot be
//! used as released. The arithmetic below is OpenCV's fixed-point path as the
//! fixture README (section 7) states it:
//!
//! * `scale = 1 / (dst / src)` in f64; per output index `d`:
//!   `f = f32((d + 0.5) * scale - 0.5)`, `s = floor(f)`, `f -= s` (in f32);
//! * horizontally, `s < 0` becomes `s = 0, f = 0` and `s >= src - 1` becomes
//!   `s = src - 1, f = 0`; vertically the weights are kept and only the row
//!   indices `s, s + 1` are clamped to `[0, src - 1]`;
//! * coefficients `c0 = rint((1 - f) * 2048)`, `c1 = rint(f * 2048)` (f32
//!   products, round half to even, as i16);
//! * horizontal pass `h = p[s] * c0 + p[s + 1] * c1` (i32); vertical pass
//!   `out = ((r0 * (h0 >> 4)) >> 16) + ((r1 * (h1 >> 4)) >> 16) + 2) >> 2`,
//!   saturated to `0..=255` (OpenCV's SIMD path packs with saturation; the
//!   value never exceeds 255 anyway).
//!
//! OpenCV switches an exact 2x downscale in both axes (`src == 2 * dst`) from
//! `INTER_LINEAR` to its fast `INTER_AREA` path, which returns
//! `(a + b + c + d + 2) >> 2` over each 2x2 block. For that geometry every
//! fractional part above is exactly 0.5, so `c0 = c1 = r0 = r1 = 1024` and the
//! linear formula reduces to `(1024 * 64 * (a + b) >> 16 + ...) = (a + b + c + d + 2) >> 2`
//! exactly (the shifts drop nothing): the two paths give the same bytes, and
//! this module needs no separate branch (tested below).

/// Fixed-point precision of OpenCV's resize coefficients (`INTER_RESIZE_COEF_BITS`).
const COEF_BITS: u32 = 11;
/// `1 << COEF_BITS`.
const COEF_SCALE: f32 = (1 << COEF_BITS) as f32;

/// The two taps of one output index along one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Tap {
    /// First source index (already clamped).
    pub s0: u32,
    /// Second source index (already clamped; equals `s0` where it does not exist).
    pub s1: u32,
    /// Fixed-point weight of `s0`.
    pub c0: i16,
    /// Fixed-point weight of `s1`.
    pub c1: i16,
    /// Float weight of `s1` (what OpenCV's floating-point path uses); `0.0`
    /// means the second tap does not contribute.
    pub f: f32,
}

/// `f = f32((d + 0.5) * scale - 0.5)`, `s = floor(f)`, `f -= s`.
#[inline]
fn source_coordinate(d: usize, scale: f64) -> (i64, f32) {
    let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
    let s = f.floor();
    (s as i64, f - s)
}

#[inline]
fn fixed(w: f32) -> i16 {
    // saturate_cast<short>(float) rounds half to even (cvRound).
    (w * COEF_SCALE).round_ties_even() as i16
}

/// Taps along the horizontal axis: out-of-range positions are clamped with a
/// zero fractional part.
pub(crate) fn horizontal_taps(src: usize, dst: usize, taps: &mut Vec<Tap>) {
    taps.clear();
    let scale = 1.0 / (dst as f64 / src as f64);
    let last = src as i64 - 1;
    for d in 0..dst {
        let (mut s, mut f) = source_coordinate(d, scale);
        if s < 0 {
            s = 0;
            f = 0.0;
        }
        if s >= last {
            s = last;
            f = 0.0;
        }
        let s0 = s as u32;
        let s1 = (s + 1).min(last) as u32;
        taps.push(Tap {
            s0,
            s1,
            c0: fixed(1.0 - f),
            c1: fixed(f),
            f,
        });
    }
}

/// Taps along the vertical axis: the weights are kept, only the two row
/// indices are clamped to the image.
pub(crate) fn vertical_taps(src: usize, dst: usize, taps: &mut Vec<Tap>) {
    taps.clear();
    let scale = 1.0 / (dst as f64 / src as f64);
    let last = src as i64 - 1;
    for d in 0..dst {
        let (s, f) = source_coordinate(d, scale);
        taps.push(Tap {
            s0: s.clamp(0, last) as u32,
            s1: (s + 1).clamp(0, last) as u32,
            c0: fixed(1.0 - f),
            c1: fixed(f),
            f,
        });
    }
}

/// Source rows for the resizer: row `y` of the source as `width * channels`
/// bytes, or `None` for a row that is entirely zero (padding).
pub(crate) trait RowSource {
    fn row(&mut self, y: usize) -> Option<&[u8]>;
}

/// Rows of a plain strided buffer.
struct StridedRows<'a> {
    data: &'a [u8],
    row_len: usize,
    stride: usize,
}

impl RowSource for StridedRows<'_> {
    #[inline]
    fn row(&mut self, y: usize) -> Option<&[u8]> {
        let start = y * self.stride;
        Some(&self.data[start..start + self.row_len])
    }
}

/// Which horizontal-pass buffer holds a source row.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Slot {
    A,
    B,
    Zero,
}

/// A reusable OpenCV-exact bilinear resizer (`INTER_LINEAR`, uint8).
///
/// Keeps its coefficient tables and row buffers between calls, so resizing in
/// a loop does not allocate once the largest size has been seen.
#[derive(Default)]
pub struct LinearResizer {
    xt: Vec<Tap>,
    yt: Vec<Tap>,
    ha: Vec<i32>,
    hb: Vec<i32>,
    hz: Vec<i32>,
    tags: [Option<usize>; 2],
}

impl std::fmt::Debug for LinearResizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinearResizer").finish_non_exhaustive()
    }
}

/// Resizing arguments that do not describe a valid image.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ResizeError {
    /// A side is zero, the channel count is not 1..=4, or a buffer is too short.
    #[error("invalid resize: {0}")]
    Invalid(String),
}

impl LinearResizer {
    /// An empty resizer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Resizes `src` (`src_h` rows of `src_w * channels` bytes, rows `stride`
    /// bytes apart) into `dst` (packed `dst_w x dst_h x channels`), exactly
    /// as `cv2.resize(src, (dst_w, dst_h))` does.
    #[allow(clippy::too_many_arguments)]
    pub fn resize(
        &mut self,
        src: &[u8],
        src_w: usize,
        src_h: usize,
        stride: usize,
        channels: usize,
        dst: &mut [u8],
        dst_w: usize,
        dst_h: usize,
    ) -> Result<(), ResizeError> {
        if src_w == 0 || src_h == 0 || dst_w == 0 || dst_h == 0 {
            return Err(ResizeError::Invalid(format!(
                "{src_w}x{src_h} -> {dst_w}x{dst_h} has an empty side"
            )));
        }
        if !(1..=4).contains(&channels) {
            return Err(ResizeError::Invalid(format!(
                "{channels} channels (1 to 4 supported)"
            )));
        }
        let row_len = src_w * channels;
        if stride < row_len || src.len() < stride * (src_h - 1) + row_len {
            return Err(ResizeError::Invalid(format!(
                "source buffer of {} bytes with stride {stride} is too short for {src_w}x{src_h}x{channels}",
                src.len()
            )));
        }
        if dst.len() != dst_w * dst_h * channels {
            return Err(ResizeError::Invalid(format!(
                "destination buffer of {} bytes, expected {dst_w}x{dst_h}x{channels}",
                dst.len()
            )));
        }
        let mut rows = StridedRows {
            data: src,
            row_len,
            stride,
        };
        match channels {
            1 => self.resize_rows::<1>(src_w, src_h, dst_w, dst_h, &mut rows, dst),
            2 => self.resize_rows::<2>(src_w, src_h, dst_w, dst_h, &mut rows, dst),
            3 => self.resize_rows::<3>(src_w, src_h, dst_w, dst_h, &mut rows, dst),
            _ => self.resize_rows::<4>(src_w, src_h, dst_w, dst_h, &mut rows, dst),
        }
        Ok(())
    }

    /// The core: `dst` is packed `dst_w x dst_h x CN`; sides are non-zero and
    /// `rows` yields `src_w * CN` bytes per row.
    pub(crate) fn resize_rows<const CN: usize>(
        &mut self,
        src_w: usize,
        src_h: usize,
        dst_w: usize,
        dst_h: usize,
        rows: &mut impl RowSource,
        dst: &mut [u8],
    ) {
        debug_assert_eq!(dst.len(), dst_w * dst_h * CN);
        horizontal_taps(src_w, dst_w, &mut self.xt);
        vertical_taps(src_h, dst_h, &mut self.yt);
        let n = dst_w * CN;
        for buf in [&mut self.ha, &mut self.hb] {
            buf.clear();
            buf.resize(n, 0);
        }
        self.hz.clear();
        self.hz.resize(n, 0);
        self.tags = [None, None];

        for (dy, out) in dst.chunks_exact_mut(n).enumerate() {
            let t = self.yt[dy];
            let (r0, r1) = (t.s0 as usize, t.s1 as usize);
            let slot0 = self.ensure_row::<CN>(r0, Some(r1), rows);
            let slot1 = self.ensure_row::<CN>(r1, Some(r0), rows);
            let h0 = self.slot(slot0);
            let h1 = self.slot(slot1);
            vertical_pass(h0, h1, t.c0 as i32, t.c1 as i32, out);
        }
    }

    fn slot(&self, s: Slot) -> &[i32] {
        match s {
            Slot::A => &self.ha,
            Slot::B => &self.hb,
            Slot::Zero => &self.hz,
        }
    }

    /// Makes sure the horizontal pass of source row `r` is in a buffer,
    /// without evicting row `keep`.
    fn ensure_row<const CN: usize>(
        &mut self,
        r: usize,
        keep: Option<usize>,
        rows: &mut impl RowSource,
    ) -> Slot {
        if self.tags[0] == Some(r) {
            return Slot::A;
        }
        if self.tags[1] == Some(r) {
            return Slot::B;
        }
        let Some(src) = rows.row(r) else {
            return Slot::Zero;
        };
        let use_b = self.tags[0].is_some() && self.tags[0] == keep;
        let (buf, slot, tag) = if use_b {
            (&mut self.hb, Slot::B, 1)
        } else {
            (&mut self.ha, Slot::A, 0)
        };
        horizontal_pass::<CN>(src, &self.xt, buf);
        self.tags[tag] = Some(r);
        slot
    }
}

/// `h[d] = p[s0] * c0 + p[s1] * c1` per channel.
#[inline]
fn horizontal_pass<const CN: usize>(src: &[u8], xt: &[Tap], out: &mut [i32]) {
    for (t, o) in xt.iter().zip(out.chunks_exact_mut(CN)) {
        let a = &src[t.s0 as usize * CN..t.s0 as usize * CN + CN];
        let b = &src[t.s1 as usize * CN..t.s1 as usize * CN + CN];
        let (c0, c1) = (t.c0 as i32, t.c1 as i32);
        for k in 0..CN {
            o[k] = a[k] as i32 * c0 + b[k] as i32 * c1;
        }
    }
}

/// OpenCV's `VResizeLinear` for `uchar`: two 16-bit "multiply high" products,
/// then a rounding shift by 2.
#[inline]
fn vertical_pass(h0: &[i32], h1: &[i32], b0: i32, b1: i32, out: &mut [u8]) {
    for ((o, &a), &b) in out.iter_mut().zip(h0).zip(h1) {
        let v = (((b0 * (a >> 4)) >> 16) + ((b1 * (b >> 4)) >> 16) + 2) >> 2;
        *o = v.clamp(0, 255) as u8;
    }
}

/// Resizes a packed `src_w x src_h x channels` image to `dst_w x dst_h`,
/// byte-exact with `cv2.resize(src, (dst_w, dst_h))` (`INTER_LINEAR`).
pub fn resize_linear_u8(
    src: &[u8],
    src_w: usize,
    src_h: usize,
    channels: usize,
    dst_w: usize,
    dst_h: usize,
) -> Result<Vec<u8>, ResizeError> {
    let mut out = vec![0u8; dst_w * dst_h * channels];
    LinearResizer::new().resize(
        src,
        src_w,
        src_h,
        src_w * channels,
        channels,
        &mut out,
        dst_w,
        dst_h,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    //! Contract: byte-exact with `cv2.resize(INTER_LINEAR)` on uint8. Checked
    //! here against two independent per-pixel references on random sizes (the
    //! fixture crops check it against OpenCV itself, in `crop.rs`).
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Per-pixel emulation of the fixed-point formula, written from the
    /// README's description without the row caching or the tap tables.
    fn fixed_point_reference(
        src: &[u8],
        sw: usize,
        sh: usize,
        cn: usize,
        dw: usize,
        dh: usize,
    ) -> Vec<u8> {
        let sx = 1.0 / (dw as f64 / sw as f64);
        let sy = 1.0 / (dh as f64 / sh as f64);
        let mut out = vec![0u8; dw * dh * cn];
        for y in 0..dh {
            let fy = ((y as f64 + 0.5) * sy - 0.5) as f32;
            let ry = fy.floor();
            let wy = fy - ry;
            let ry = ry as i64;
            let rows = [
                ry.clamp(0, sh as i64 - 1) as usize,
                (ry + 1).clamp(0, sh as i64 - 1) as usize,
            ];
            let b = [
                ((1.0 - wy) * 2048.0).round_ties_even() as i32,
                (wy * 2048.0).round_ties_even() as i32,
            ];
            for x in 0..dw {
                let fx = ((x as f64 + 0.5) * sx - 0.5) as f32;
                let mut cx = fx.floor();
                let mut wx = fx - cx;
                if cx < 0.0 {
                    cx = 0.0;
                    wx = 0.0;
                }
                if cx >= (sw - 1) as f32 {
                    cx = (sw - 1) as f32;
                    wx = 0.0;
                }
                let c0 = cx as usize;
                let c1 = (c0 + 1).min(sw - 1);
                let a = [
                    ((1.0 - wx) * 2048.0).round_ties_even() as i32,
                    (wx * 2048.0).round_ties_even() as i32,
                ];
                for k in 0..cn {
                    let h: Vec<i32> = rows
                        .iter()
                        .map(|&r| {
                            src[(r * sw + c0) * cn + k] as i32 * a[0]
                                + src[(r * sw + c1) * cn + k] as i32 * a[1]
                        })
                        .collect();
                    let v = (((b[0] * (h[0] >> 4)) >> 16) + ((b[1] * (h[1] >> 4)) >> 16) + 2) >> 2;
                    out[(y * dw + x) * cn + k] = v.clamp(0, 255) as u8;
                }
            }
        }
        out
    }

    /// Plain float bilinear interpolation (half-pixel centres, edge clamp),
    /// no quantisation: OpenCV's fixed point may differ from it by one level.
    fn float_reference(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f64> {
        let mut out = vec![0.0; dw * dh];
        let coord = |d: usize, s: usize, dd: usize| {
            let f = ((d as f64 + 0.5) * (s as f64 / dd as f64) - 0.5).clamp(0.0, (s - 1) as f64);
            let i = (f.floor() as usize).min(s - 1);
            (i, (i + 1).min(s - 1), f - i as f64)
        };
        for y in 0..dh {
            let (y0, y1, wy) = coord(y, sh, dh);
            for x in 0..dw {
                let (x0, x1, wx) = coord(x, sw, dw);
                let p = |r: usize, c: usize| src[r * sw + c] as f64;
                out[y * dw + x] = (1.0 - wy) * ((1.0 - wx) * p(y0, x0) + wx * p(y0, x1))
                    + wy * ((1.0 - wx) * p(y1, x0) + wx * p(y1, x1));
            }
        }
        out
    }

    #[test]
    fn matches_the_per_pixel_fixed_point_formula_on_random_sizes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut resizer = LinearResizer::new();
        for case in 0..300 {
            let sw = rng.random_range(1..90);
            let sh = rng.random_range(1..90);
            let (dw, dh) = if case % 3 == 0 {
                (rng.random_range(1..40), rng.random_range(1..40))
            } else {
                (rng.random_range(1..130), rng.random_range(1..130))
            };
            let cn = [1, 3, 3, 4][case % 4];
            let src: Vec<u8> = (0..sw * sh * cn).map(|_| rng.random()).collect();
            let mut got = vec![0u8; dw * dh * cn];
            resizer
                .resize(&src, sw, sh, sw * cn, cn, &mut got, dw, dh)
                .unwrap();
            let want = fixed_point_reference(&src, sw, sh, cn, dw, dh);
            assert_eq!(got, want, "{sw}x{sh}x{cn} -> {dw}x{dh}");
        }
    }

    #[test]
    fn stays_within_one_level_of_exact_float_bilinear() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..200 {
            let (sw, sh) = (rng.random_range(2..70), rng.random_range(2..70));
            let (dw, dh) = (rng.random_range(1..140), rng.random_range(1..140));
            let src: Vec<u8> = (0..sw * sh).map(|_| rng.random()).collect();
            let got = resize_linear_u8(&src, sw, sh, 1, dw, dh).unwrap();
            let want = float_reference(&src, sw, sh, dw, dh);
            for (i, (&g, &w)) in got.iter().zip(&want).enumerate() {
                // 11-bit coefficients and two truncating shifts: at most one level
                // from the unquantised value (rounded to the nearest level).
                assert!(
                    (g as f64 - w).abs() <= 1.0 + 1e-9 && (g as f64 - w.round()).abs() <= 1.0,
                    "{sw}x{sh} -> {dw}x{dh} at {i}: {g} vs {w}"
                );
            }
        }
    }

    #[test]
    fn exact_2x_downscale_equals_opencv_area_average() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for (dw, dh) in [(1, 1), (5, 3), (64, 64), (128, 128)] {
            let (sw, sh) = (2 * dw, 2 * dh);
            let src: Vec<u8> = (0..sw * sh * 3).map(|_| rng.random()).collect();
            let got = resize_linear_u8(&src, sw, sh, 3, dw, dh).unwrap();
            for y in 0..dh {
                for x in 0..dw {
                    for k in 0..3 {
                        let p = |r: usize, c: usize| src[(r * sw + c) * 3 + k] as u32;
                        let area = (p(2 * y, 2 * x)
                            + p(2 * y, 2 * x + 1)
                            + p(2 * y + 1, 2 * x)
                            + p(2 * y + 1, 2 * x + 1)
                            + 2)
                            >> 2;
                        assert_eq!(got[(y * dw + x) * 3 + k] as u32, area);
                    }
                }
            }
        }
    }

    #[test]
    fn identity_and_constant_images_are_preserved() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let src: Vec<u8> = (0..17 * 9 * 3).map(|_| rng.random()).collect();
        assert_eq!(resize_linear_u8(&src, 17, 9, 3, 17, 9).unwrap(), src);
        for v in [0u8, 1, 128, 254, 255] {
            let src = vec![v; 13 * 7];
            let out = resize_linear_u8(&src, 13, 7, 1, 29, 3).unwrap();
            assert!(out.iter().all(|&o| o == v), "{v}");
        }
    }

    #[test]
    fn strided_source_and_bad_arguments() {
        // 2x2 source with one padding byte per row.
        let src = [10u8, 20, 99, 30, 40, 99];
        let mut out = [0u8; 4];
        LinearResizer::new()
            .resize(&src, 2, 2, 3, 1, &mut out, 2, 2)
            .unwrap();
        assert_eq!(out, [10, 20, 30, 40]);
        let mut r = LinearResizer::new();
        assert!(r.resize(&src, 2, 2, 1, 1, &mut out, 2, 2).is_err());
        assert!(r.resize(&src, 0, 2, 3, 1, &mut out, 2, 2).is_err());
        assert!(r.resize(&src, 2, 2, 3, 1, &mut out, 3, 2).is_err());
        assert!(r.resize(&src, 2, 2, 3, 5, &mut out, 2, 2).is_err());
    }
}
