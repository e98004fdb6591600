//! YUV 4:2:0 to RGB8, as the stream declares it: BT.601 or BT.709 matrix,
//! limited ("TV", luma 16..235) or full ("PC", 0..255) range.
//!
//! When a stream declares nothing, the conversion is BT.601 limited range,
//! which is what FFmpeg's `swscale` does with an unspecified colour space (so
//! `ffmpeg -i video.mp4 %06d.png` and `ortrack track --video video.mp4` see the
//! same colours).
//!
//! Arithmetic: the conversion matrix in 14-bit fixed point, rounded to
//! nearest, clamped to 0..=255. Chroma is upsampled by replication (each chroma
//! sample covers its 2x2 block of luma samples), as `swscale`'s default
//! (unscaled) YUV->RGB path and libyuv do. Against the exact real-valued
//! matrix the result is off by at most one level (tested over a grid of all
//! YUV values below); against FFmpeg's PNGs, whose tables carry fewer bits, by
//! a few levels (see `tests/video.rs`).

/// The YUV->RGB matrix of a stream (H.264 `matrix_coefficients`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Matrix {
    /// ITU-R BT.601 (SD video; also BT.470BG / SMPTE 170M, H.264 codes 5 and 6).
    #[default]
    Bt601,
    /// ITU-R BT.709 (HD video, H.264 code 1).
    Bt709,
}

impl Matrix {
    /// The luma weights `(K_R, K_B)` of red and blue (`K_G = 1 - K_R - K_B`).
    fn kr_kb(self) -> (f64, f64) {
        match self {
            Matrix::Bt601 => (0.299, 0.114),
            Matrix::Bt709 => (0.2126, 0.0722),
        }
    }
}

/// The value range of a stream's samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Range {
    /// Luma 16..=235, chroma 16..=240 ("TV", "MPEG" range): the H.264 default.
    #[default]
    Limited,
    /// Luma and chroma 0..=255 ("PC", "JPEG" range).
    Full,
}

impl Range {
    /// `(luma span, luma offset, chroma span)`: luma black at the offset and
    /// white a span above it; chroma spans its range around 128.
    fn spans(self) -> (f64, f64, f64) {
        match self {
            Range::Limited => (219.0, 16.0, 224.0),
            Range::Full => (255.0, 0.0, 255.0),
        }
    }
}

/// How a stream's YUV samples map to RGB.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ColourSpec {
    /// The matrix.
    pub matrix: Matrix,
    /// The range.
    pub range: Range,
}

impl ColourSpec {
    /// The spec of an H.264 VUI (`matrix_coefficients`, `video_full_range_flag`),
    /// with FFmpeg's defaults for what is absent or unknown: codes 1 (BT.709)
    /// gives BT.709; every other code (5, 6: BT.601; 2: unspecified; the rest
    /// are matrices this converter does not have) gives BT.601.
    pub fn from_h264(matrix_coefficients: Option<u32>, full_range: bool) -> Self {
        Self {
            matrix: if matrix_coefficients == Some(1) {
                Matrix::Bt709
            } else {
                Matrix::Bt601
            },
            range: if full_range {
                Range::Full
            } else {
                Range::Limited
            },
        }
    }

    /// The real-valued coefficients `(y_scale, y_offset, c_scale, r_v, g_u, g_v, b_u)`:
    /// `R = y_scale (Y - y_offset) + r_v (V - 128) c_scale`, and so on.
    fn coefficients(&self) -> [f64; 7] {
        let (kr, kb) = self.matrix.kr_kb();
        let kg = 1.0 - kr - kb;
        let (luma, yo, chroma) = self.range.spans();
        let (ys, cs) = (255.0 / luma, 255.0 / chroma);
        [
            ys,
            yo,
            cs,
            2.0 * (1.0 - kr),
            2.0 * kb * (1.0 - kb) / kg,
            2.0 * kr * (1.0 - kr) / kg,
            2.0 * (1.0 - kb),
        ]
    }

    /// The exact real-valued RGB of one YUV sample (the test oracle and the
    /// documentation of what the fixed-point path computes).
    pub fn to_rgb_exact(&self, y: u8, u: u8, v: u8) -> [f64; 3] {
        let [ys, yo, cs, rv, gu, gv, bu] = self.coefficients();
        let l = ys * (f64::from(y) - yo);
        let (cb, cr) = (cs * (f64::from(u) - 128.0), cs * (f64::from(v) - 128.0));
        [l + rv * cr, l - gu * cb - gv * cr, l + bu * cb]
    }

    fn fixed(&self) -> Fixed {
        let [ys, yo, cs, rv, gu, gv, bu] = self.coefficients();
        let q = |x: f64| (x * f64::from(1 << SHIFT)).round() as i32;
        Fixed {
            ys: q(ys),
            yo: yo as i32,
            rv: q(rv * cs),
            gu: q(gu * cs),
            gv: q(gv * cs),
            bu: q(bu * cs),
        }
    }
}

use crate::isa::{Isa, IsaLevel};

const SHIFT: u32 = 14;

/// The matrix in `SHIFT`-bit fixed point.
#[derive(Clone, Copy)]
struct Fixed {
    ys: i32,
    yo: i32,
    rv: i32,
    gu: i32,
    gv: i32,
    bu: i32,
}

/// One 4:2:0 picture: three planes and their row strides. Chroma planes have
/// `ceil(width / 2) x ceil(height / 2)` samples.
#[derive(Debug, Clone, Copy)]
pub struct Yuv420<'a> {
    /// Luma plane.
    pub y: &'a [u8],
    /// Cb plane.
    pub u: &'a [u8],
    /// Cr plane.
    pub v: &'a [u8],
    /// Bytes from one luma row to the next.
    pub y_stride: usize,
    /// Bytes from one chroma row to the next (both chroma planes).
    pub uv_stride: usize,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
}

impl Yuv420<'_> {
    /// Whether the planes hold `width x height` pixels at their strides.
    pub fn is_consistent(&self) -> bool {
        let (w, h) = (self.width, self.height);
        let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
        let plane_ok = |p: &[u8], stride: usize, pw: usize, ph: usize| {
            pw <= stride && ph > 0 && p.len() >= stride * (ph - 1) + pw
        };
        w > 0
            && h > 0
            && plane_ok(self.y, self.y_stride, w, h)
            && plane_ok(self.u, self.uv_stride, cw, ch)
            && plane_ok(self.v, self.uv_stride, cw, ch)
    }
}

#[inline(always)]
fn clamp_u8(x: i32) -> u8 {
    x.clamp(0, 255) as u8
}

/// Converts `yuv` into packed RGB8 `out` (`3 * width * height` bytes), with the
/// crate's instruction set ([`Isa::detect`]).
/// Panics if the planes or `out` are too short for the geometry (callers
/// check with [`Yuv420::is_consistent`]; a decoder's planes always fit).
pub fn yuv420_to_rgb(yuv: &Yuv420<'_>, spec: ColourSpec, out: &mut [u8]) {
    yuv420_to_rgb_with(Isa::detect(), yuv, spec, out)
}

/// [`yuv420_to_rgb`] at instruction set `isa`. Every level computes the same
/// integers (the AVX2 rows run the scalar arithmetic 16 pixels at a time; the
/// saturating packs are the clamp), so the output does not depend on `isa`.
pub fn yuv420_to_rgb_with(isa: Isa, yuv: &Yuv420<'_>, spec: ColourSpec, out: &mut [u8]) {
    assert!(
        yuv.is_consistent(),
        "inconsistent YUV planes for {}x{}",
        yuv.width,
        yuv.height
    );
    let (w, h) = (yuv.width, yuv.height);
    assert!(out.len() >= 3 * w * h, "RGB buffer too short");
    let f = spec.fixed();
    let cw = w.div_ceil(2);
    for row in 0..h {
        let yr = &yuv.y[row * yuv.y_stride..row * yuv.y_stride + w];
        let c0 = (row / 2) * yuv.uv_stride;
        let ur = &yuv.u[c0..c0 + cw];
        let vr = &yuv.v[c0..c0 + cw];
        let o = &mut out[row * 3 * w..(row + 1) * 3 * w];
        let done = row_simd(isa, &f, yr, ur, vr, o);
        row_scalar(
            &f,
            &yr[done..],
            &ur[done / 2..],
            &vr[done / 2..],
            &mut o[3 * done..],
        );
    }
}

/// One row (`y.len()` pixels; `u`, `v`: its `ceil(len / 2)` chroma samples) in
/// scalar code.
fn row_scalar(f: &Fixed, yr: &[u8], ur: &[u8], vr: &[u8], o: &mut [u8]) {
    let round = 1 << (SHIFT - 1);
    let w = yr.len();
    let pairs = w / 2;
    for (((px, yy), &u), &v) in o
        .chunks_exact_mut(6)
        .zip(yr.chunks_exact(2))
        .zip(&ur[..pairs])
        .zip(&vr[..pairs])
    {
        let (cb, cr) = (i32::from(u) - 128, i32::from(v) - 128);
        let r = f.rv * cr + round;
        let g = round - f.gu * cb - f.gv * cr;
        let b = f.bu * cb + round;
        let l0 = f.ys * (i32::from(yy[0]) - f.yo);
        let l1 = f.ys * (i32::from(yy[1]) - f.yo);
        px[0] = clamp_u8((l0 + r) >> SHIFT);
        px[1] = clamp_u8((l0 + g) >> SHIFT);
        px[2] = clamp_u8((l0 + b) >> SHIFT);
        px[3] = clamp_u8((l1 + r) >> SHIFT);
        px[4] = clamp_u8((l1 + g) >> SHIFT);
        px[5] = clamp_u8((l1 + b) >> SHIFT);
    }
    if w % 2 == 1 {
        let (cb, cr) = (i32::from(ur[pairs]) - 128, i32::from(vr[pairs]) - 128);
        let l = f.ys * (i32::from(yr[w - 1]) - f.yo);
        let px = &mut o[3 * (w - 1)..];
        px[0] = clamp_u8((l + f.rv * cr + round) >> SHIFT);
        px[1] = clamp_u8((l + round - f.gu * cb - f.gv * cr) >> SHIFT);
        px[2] = clamp_u8((l + f.bu * cb + round) >> SHIFT);
    }
}

/// The AVX2 rows where `isa` allows it: converts the row's leading multiple of
/// 16 pixels and returns how many it did (0 elsewhere).
fn row_simd(isa: Isa, f: &Fixed, yr: &[u8], ur: &[u8], vr: &[u8], o: &mut [u8]) -> usize {
    #[cfg(target_arch = "x86_64")]
    if isa.level() >= IsaLevel::Avx2 {
        // SAFETY: a token of level Avx2 or above exists only where the CPU runs
        // AVX2 (the `Isa` invariant); the function checks its slices itself.
        return unsafe { row_avx2(f, yr, ur, vr, o) };
    }
    let _ = (isa, f, yr, ur, vr, o);
    0
}

/// The `pshufb` masks that interleave 16 R, 16 G and 16 B bytes into 48 RGB
/// bytes: `MASKS[k][c]` picks channel `c`'s bytes of output block `k` (16
/// bytes), 0x80 (zero) elsewhere.
#[cfg(target_arch = "x86_64")]
const MASKS: [[[u8; 16]; 3]; 3] = {
    let mut m = [[[0x80u8; 16]; 3]; 3];
    let mut j = 0;
    while j < 48 {
        m[j / 16][j % 3][j % 16] = (j / 3) as u8;
        j += 1;
    }
    m
};

/// [`row_scalar`] 16 pixels at a time on the row's leading `16 * floor(len / 16)`
/// pixels; returns that count. The same i32 arithmetic lane by lane: `vpmulld`
/// products, `vpsrad` for `>> SHIFT`, and `vpackssdw` + `vpackuswb` for the
/// clamp (the shifted values lie within -600..600, so the signed 16-bit pack
/// never saturates and the unsigned 8-bit pack is exactly `clamp(0, 255)`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn row_avx2(f: &Fixed, yr: &[u8], ur: &[u8], vr: &[u8], o: &mut [u8]) -> usize {
    use std::arch::x86_64::*;
    let groups = (yr.len() / 16)
        .min(ur.len() / 8)
        .min(vr.len() / 8)
        .min(o.len() / 48);
    let splat = _mm256_set1_epi32;
    let (ys, yo, rv, gu, gv, bu) = (
        splat(f.ys),
        splat(f.yo),
        splat(f.rv),
        splat(f.gu),
        splat(f.gv),
        splat(f.bu),
    );
    let (round, c128) = (splat(1 << (SHIFT - 1)), splat(128));
    let (dup_lo, dup_hi) = (
        _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3),
        _mm256_setr_epi32(4, 4, 5, 5, 6, 6, 7, 7),
    );
    let mask = |k: usize, c: usize| {
        // SAFETY: each mask is a 16-byte array; unaligned loads need no alignment.
        unsafe { _mm_loadu_si128(MASKS[k][c].as_ptr() as *const __m128i) }
    };
    let m = [
        [mask(0, 0), mask(0, 1), mask(0, 2)],
        [mask(1, 0), mask(1, 1), mask(1, 2)],
        [mask(2, 0), mask(2, 1), mask(2, 2)],
    ];
    // i16 pairs (lo half, hi half) of 8 lanes each -> 16 bytes in pixel order.
    let to_u8 = |lo: __m256i, hi: __m256i| {
        let w = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packs_epi32(lo, hi));
        _mm256_packus_epi16(w, w)
    };
    for i in 0..groups {
        // SAFETY: group `i < groups` reads bytes 16i..16i+16 of `yr` and 8i..8i+8 of
        // `ur` and `vr`, in bounds by the `min` that set `groups`.
        let (y16, u8v, v8v) = unsafe {
            (
                _mm_loadu_si128(yr.as_ptr().add(16 * i) as *const __m128i),
                _mm_loadl_epi64(ur.as_ptr().add(8 * i) as *const __m128i),
                _mm_loadl_epi64(vr.as_ptr().add(8 * i) as *const __m128i),
            )
        };
        let cb = _mm256_sub_epi32(_mm256_cvtepu8_epi32(u8v), c128);
        let cr = _mm256_sub_epi32(_mm256_cvtepu8_epi32(v8v), c128);
        let rc = _mm256_add_epi32(_mm256_mullo_epi32(rv, cr), round);
        let gc = _mm256_sub_epi32(
            _mm256_sub_epi32(round, _mm256_mullo_epi32(gu, cb)),
            _mm256_mullo_epi32(gv, cr),
        );
        let bc = _mm256_add_epi32(_mm256_mullo_epi32(bu, cb), round);
        let l_lo = _mm256_mullo_epi32(ys, _mm256_sub_epi32(_mm256_cvtepu8_epi32(y16), yo));
        let l_hi = _mm256_mullo_epi32(
            ys,
            _mm256_sub_epi32(_mm256_cvtepu8_epi32(_mm_srli_si128::<8>(y16)), yo),
        );
        let chan = |c: __m256i| {
            let lo = _mm256_srai_epi32::<{ SHIFT as i32 }>(_mm256_add_epi32(
                l_lo,
                _mm256_permutevar8x32_epi32(c, dup_lo),
            ));
            let hi = _mm256_srai_epi32::<{ SHIFT as i32 }>(_mm256_add_epi32(
                l_hi,
                _mm256_permutevar8x32_epi32(c, dup_hi),
            ));
            // Bytes 0..8 of each 128-bit lane hold the pixels: lane 0 pixels
            // 0..8, lane 1 pixels 8..16.
            let b = to_u8(lo, hi);
            _mm_unpacklo_epi64(_mm256_castsi256_si128(b), _mm256_extracti128_si256::<1>(b))
        };
        let (r, g, b) = (chan(rc), chan(gc), chan(bc));
        for (k, mk) in m.iter().enumerate() {
            let v = _mm_or_si128(
                _mm_or_si128(_mm_shuffle_epi8(r, mk[0]), _mm_shuffle_epi8(g, mk[1])),
                _mm_shuffle_epi8(b, mk[2]),
            );
            // SAFETY: bytes 48i + 16k..+16 of `o`, in bounds as 48 * groups <= o.len().
            unsafe { _mm_storeu_si128(o.as_mut_ptr().add(48 * i + 16 * k) as *mut __m128i, v) };
        }
    }
    16 * groups
}

/// The RGB -> YCbCr matrix of `spec` in real numbers: rows Y, Cb, Cr of
/// `(coefficients of R, G, B)` and the offsets `(y_offset, 128)`, range scaling
/// included.
fn forward_matrix(spec: ColourSpec) -> ([[f64; 3]; 3], f64) {
    let (kr, kb) = spec.matrix.kr_kb();
    let kg = 1.0 - kr - kb;
    let (luma, yo, chroma) = spec.range.spans();
    let (ys, cs) = (luma / 255.0, chroma / 255.0);
    let (sb, sr) = (cs / (2.0 * (1.0 - kb)), cs / (2.0 * (1.0 - kr)));
    (
        [
            [ys * kr, ys * kg, ys * kb],
            [-sb * kr, -sb * kg, sb * (1.0 - kb)],
            [sr * (1.0 - kr), -sr * kg, -sr * kb],
        ],
        yo,
    )
}

/// Fractional bits of the writer's fixed-point matrix.
const FWD_SHIFT: u32 = 14;

/// Converts packed RGB8 (`3 * width * height` bytes) to 4:2:0 planes in
/// `spec` (the inverse matrix; chroma is the mean of each 2x2 block), for the
/// video writer. `y` gets `width * height` bytes, `u` and `v`
/// `ceil(width / 2) * ceil(height / 2)` each, tightly packed.
///
/// Integer arithmetic: the matrix in 14-bit fixed point, luma rounded per
/// pixel, chroma from the block's sums of R, G and B, rounded once; within one
/// level of the real-valued matrix (tested).
pub fn rgb_to_yuv420(
    rgb: &[u8],
    width: usize,
    height: usize,
    spec: ColourSpec,
    y: &mut Vec<u8>,
    u: &mut Vec<u8>,
    v: &mut Vec<u8>,
) {
    let (m, yo) = forward_matrix(spec);
    let q = |x: f64| (x * f64::from(1 << FWD_SHIFT)).round() as i32;
    let [yr, yg, yb] = m[0].map(q);
    let [ur, ug, ub] = m[1].map(q);
    let [vr, vg, vb] = m[2].map(q);
    let one = 1i32 << FWD_SHIFT;
    let y_add = (yo as i32) * one + one / 2;
    let (cw, ch) = (width.div_ceil(2), height.div_ceil(2));
    y.clear();
    u.clear();
    v.clear();
    y.extend(rgb[..3 * width * height].chunks_exact(3).map(|p| {
        let (r, g, b) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
        ((yr * r + yg * g + yb * b + y_add) >> FWD_SHIFT).clamp(0, 255) as u8
    }));
    u.reserve(cw * ch);
    v.reserve(cw * ch);
    let mut push = |(sr, sg, sb): (i32, i32, i32), n: i32| {
        // Mean over the block's n samples, + 128, rounded: the numerator is
        // positive (|chroma - 128| < 128), so the division is a floor.
        let den = n * one;
        let chroma = |a: i32, b: i32, c: i32| {
            ((a * sr + b * sg + c * sb + 128 * den + den / 2) / den).clamp(0, 255) as u8
        };
        u.push(chroma(ur, ug, ub));
        v.push(chroma(vr, vg, vb));
    };
    let px = |i: usize| {
        (
            i32::from(rgb[i]),
            i32::from(rgb[i + 1]),
            i32::from(rgb[i + 2]),
        )
    };
    let add = |a: (i32, i32, i32), b: (i32, i32, i32)| (a.0 + b.0, a.1 + b.1, a.2 + b.2);
    for cr in 0..ch {
        let r0 = 2 * cr;
        let two_rows = r0 + 1 < height;
        for cx in 0..cw {
            let (x0, two_cols) = (2 * cx, 2 * cx + 1 < width);
            let i = 3 * (r0 * width + x0);
            let mut sum = px(i);
            let mut n = 1;
            if two_cols {
                sum = add(sum, px(i + 3));
                n += 1;
            }
            if two_rows {
                let j = i + 3 * width;
                sum = add(sum, px(j));
                n += 1;
                if two_cols {
                    sum = add(sum, px(j + 3));
                    n += 1;
                }
            }
            push(sum, n);
        }
    }
}

#[cfg(test)]
mod tests {
    //! Contract: the fixed-point conversion is within one level of the exact
    //! matrix for every YUV triple on a grid (the 14-bit coefficients carry
    //! an error below 0.02 levels; one level covers rounding at a .5 edge),
    //! and known colours come out as their RGB.
    use super::*;

    const SPECS: [ColourSpec; 4] = [
        ColourSpec {
            matrix: Matrix::Bt601,
            range: Range::Limited,
        },
        ColourSpec {
            matrix: Matrix::Bt601,
            range: Range::Full,
        },
        ColourSpec {
            matrix: Matrix::Bt709,
            range: Range::Limited,
        },
        ColourSpec {
            matrix: Matrix::Bt709,
            range: Range::Full,
        },
    ];

    fn convert_one(spec: ColourSpec, y: u8, u: u8, v: u8) -> [u8; 3] {
        let yp = [y];
        let (up, vp) = ([u], [v]);
        let img = Yuv420 {
            y: &yp,
            u: &up,
            v: &vp,
            y_stride: 1,
            uv_stride: 1,
            width: 1,
            height: 1,
        };
        let mut out = [0u8; 3];
        yuv420_to_rgb(&img, spec, &mut out);
        out
    }

    #[test]
    fn fixed_point_is_within_one_level_of_the_exact_matrix() {
        for spec in SPECS {
            let mut worst = 0.0f64;
            for y in (0..=255u8).step_by(3) {
                for u in (0..=255u8).step_by(5) {
                    for v in (0..=255u8).step_by(5) {
                        let got = convert_one(spec, y, u, v);
                        let want = spec.to_rgb_exact(y, u, v);
                        for c in 0..3 {
                            let d = (f64::from(got[c]) - want[c].clamp(0.0, 255.0)).abs();
                            worst = worst.max(d);
                        }
                    }
                }
            }
            assert!(worst < 1.0, "{spec:?}: {worst}");
        }
    }

    #[test]
    fn known_colours() {
        let lim601 = SPECS[0];
        assert_eq!(convert_one(lim601, 16, 128, 128), [0, 0, 0]);
        assert_eq!(convert_one(lim601, 235, 128, 128), [255, 255, 255]);
        assert_eq!(convert_one(lim601, 126, 128, 128), [128, 128, 128]);
        // 100% colour bars; their tabulated YUV values are rounded to 8 bits,
        // which moves the RGB by up to one level.
        let near = |got: [u8; 3], want: [u8; 3]| {
            assert!(
                got.iter().zip(want).all(|(a, b)| a.abs_diff(b) <= 1),
                "{got:?} vs {want:?}"
            )
        };
        near(convert_one(lim601, 81, 90, 240), [255, 0, 0]);
        near(convert_one(lim601, 145, 54, 34), [0, 255, 0]);
        near(convert_one(lim601, 41, 240, 110), [0, 0, 255]);
        // The same bars in BT.709 limited range.
        let lim709 = SPECS[2];
        near(convert_one(lim709, 63, 102, 240), [255, 0, 0]);
        near(convert_one(lim709, 173, 42, 26), [0, 255, 0]);
        near(convert_one(lim709, 32, 240, 118), [0, 0, 255]);
        // Swapping the matrix moves a saturated colour by far more.
        assert!(convert_one(lim601, 63, 102, 240)[0] < 240);
        // Full range: grey is the sample value.
        assert_eq!(convert_one(SPECS[1], 200, 128, 128), [200, 200, 200]);
        assert_eq!(convert_one(SPECS[3], 7, 128, 128), [7, 7, 7]);
        // Undeclared is BT.601 limited, as FFmpeg's default.
        assert_eq!(ColourSpec::from_h264(None, false), lim601);
        assert_eq!(ColourSpec::from_h264(Some(1), true), SPECS[3]);
    }

    #[test]
    fn odd_sizes_replicate_chroma_and_round_trip() {
        // 3x3 picture of known RGB colours, through the writer's matrix and back.
        let colours = [[255u8, 0, 0], [0, 255, 0], [0, 0, 255], [200, 200, 200]];
        for spec in SPECS {
            let (w, h) = (3, 3);
            // Blocks of one colour each, so 2x2 chroma averaging is lossless.
            let block = |x: usize, r: usize| colours[(x / 2) + 2 * (r / 2)];
            let rgb: Vec<u8> = (0..h)
                .flat_map(|r| (0..w).flat_map(move |x| block(x, r)))
                .collect();
            let (mut y, mut u, mut v) = (Vec::new(), Vec::new(), Vec::new());
            rgb_to_yuv420(&rgb, w, h, spec, &mut y, &mut u, &mut v);
            assert_eq!((y.len(), u.len(), v.len()), (9, 4, 4));
            let img = Yuv420 {
                y: &y,
                u: &u,
                v: &v,
                y_stride: w,
                uv_stride: 2,
                width: w,
                height: h,
            };
            let mut out = vec![0; 27];
            yuv420_to_rgb(&img, spec, &mut out);
            for (i, (a, b)) in out.iter().zip(&rgb).enumerate() {
                // 8-bit YUV quantisation: <= 2 levels after the matrix's gain (up to 1.9x).
                assert!(a.abs_diff(*b) <= 2, "{spec:?} byte {i}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn every_isa_gives_the_scalar_bytes() {
        // Random planes with padded strides; widths around the 16-pixel groups
        // of the AVX2 rows, odd and even heights; extreme samples included.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            match seed % 8 {
                0 => 0,
                1 => 255,
                _ => (seed >> 24) as u8,
            }
        };
        for (w, h) in [
            (1usize, 1usize),
            (15, 3),
            (16, 2),
            (17, 5),
            (31, 1),
            (32, 4),
            (47, 3),
            (130, 7),
        ] {
            let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
            let (ys, cs) = (w + 5, cw + 3);
            let y: Vec<u8> = (0..ys * h).map(|_| next()).collect();
            let u: Vec<u8> = (0..cs * ch).map(|_| next()).collect();
            let v: Vec<u8> = (0..cs * ch).map(|_| next()).collect();
            let img = Yuv420 {
                y: &y,
                u: &u,
                v: &v,
                y_stride: ys,
                uv_stride: cs,
                width: w,
                height: h,
            };
            for spec in SPECS {
                let mut want = vec![0u8; 3 * w * h];
                yuv420_to_rgb_with(Isa::scalar(), &img, spec, &mut want);
                for isa in Isa::all_supported() {
                    let mut got = vec![7u8; 3 * w * h];
                    yuv420_to_rgb_with(isa, &img, spec, &mut got);
                    assert_eq!(got, want, "{isa:?} {w}x{h} {spec:?}");
                }
            }
        }
    }

    #[test]
    fn the_writers_fixed_point_is_within_one_level_of_the_real_matrix() {
        let (w, h) = (37, 23);
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let rgb: Vec<u8> = (0..3 * w * h)
            .map(|_| {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                match (seed >> 60) % 4 {
                    0 => 0,
                    1 => 255,
                    _ => (seed >> 33) as u8,
                }
            })
            .collect();
        for spec in SPECS {
            let (mut y, mut u, mut v) = (Vec::new(), Vec::new(), Vec::new());
            rgb_to_yuv420(&rgb, w, h, spec, &mut y, &mut u, &mut v);
            let (m, yo) = forward_matrix(spec);
            let px = |x: usize, r: usize, c: usize| f64::from(rgb[3 * (r * w + x) + c]);
            let lin = |row: [f64; 3], x: usize, r: usize| {
                row[0] * px(x, r, 0) + row[1] * px(x, r, 1) + row[2] * px(x, r, 2)
            };
            for r in 0..h {
                for x in 0..w {
                    let want = (lin(m[0], x, r) + yo).clamp(0.0, 255.0);
                    let got = f64::from(y[r * w + x]);
                    assert!(
                        (got - want).abs() < 1.0,
                        "{spec:?} Y({x}, {r}) {got} vs {want}"
                    );
                }
            }
            let cw = w.div_ceil(2);
            for cr in 0..h.div_ceil(2) {
                for cx in 0..cw {
                    let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
                    for r in 2 * cr..(2 * cr + 2).min(h) {
                        for x in 2 * cx..(2 * cx + 2).min(w) {
                            su += lin(m[1], x, r);
                            sv += lin(m[2], x, r);
                            n += 1.0;
                        }
                    }
                    for (plane, sum) in [(&u, su), (&v, sv)] {
                        let want = (sum / n + 128.0).clamp(0.0, 255.0);
                        let got = f64::from(plane[cr * cw + cx]);
                        assert!(
                            (got - want).abs() < 1.0,
                            "{spec:?} C({cx}, {cr}) {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}
