//! Element-wise and row-wise kernels the GEMM has no room for: LayerNorm, GELU,
//! softmax, with vectorised polynomial `exp` and `erf`.
//!
//! Each kernel is one plain-Rust body, written so LLVM vectorises it (lane-wise
//! accumulators, branch-free polynomials), and compiled three times: for AVX-512,
//! for AVX2 + FMA and for the baseline target; [`Isa`] picks one at run time.
//! They are hand-written because neither `gemm` nor rayon provides them, and
//! because the standard library's `exp` / `erf`-free math would otherwise make
//! GELU and softmax scalar library calls (the issue measured candle's scalar GELU
//! as a bottleneck).

use crate::isa::{Isa, IsaLevel};

/// Lanes of the manual reduction accumulators (one zmm register of f32).
const LANES: usize = 16;

/// Defines `pub(crate) fn name(isa: Isa, args...)` dispatching to the body compiled
/// for AVX-512, AVX2 + FMA or the baseline.
macro_rules! multiversion {
    ($(#[$m:meta])* pub(crate) fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        pub(crate) fn $name(isa: Isa, $($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
            fn v512($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            fn v256($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            match isa.level() {
                // SAFETY: an `Isa` of this level exists only where the CPU has every
                // feature the body is compiled with (the token's invariant).
                #[cfg(target_arch = "x86_64")]
                IsaLevel::Avx512 => unsafe { v512($($arg),*) },
                // SAFETY: as above, AVX2 and FMA.
                #[cfg(target_arch = "x86_64")]
                IsaLevel::Avx2 => unsafe { v256($($arg),*) },
                _ => body($($arg),*),
            }
        }
    };
}

/// Cephes `expf`'s polynomial for `exp(r) - 1 - r = r^2 p(r)` on `|r| <= ln 2 / 2`,
/// highest degree first (Horner): the portable and AVX-512 exps' (AVX2 uses the
/// shorter [`EXP_Q`]).
const EXP_P: [f32; 6] = [
    1.987_569_1e-4,
    1.398_2e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    5e-1,
];
/// The AVX2 exps' polynomial: `exp(r) - 1 - r = r^2 q(r)` on `|r| <= ln 2 / 2` with `q`
/// cubic, lowest degree first; a minimax fit for relative error (1.05e-7 in exact
/// arithmetic, about 2e-7 evaluated in f32). Cephes' degree-7 [`EXP_P`] is a few times
/// more exact than f32 arithmetic lets the result be, at two more FMAs.
const EXP_Q: [f32; 4] = [0.499_992_3, 0.166_671_14, 0.041_890_096, 0.008_312_506];
/// `ln 2` split in two for an exact range reduction `r = x - n ln2_hi - n ln2_lo`.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// The rational erf (Eigen / XLA): numerator `x p(x^2)` and denominator `q(x^2)`,
/// highest degree first, shared by every ISA's GELU.
const ERF_P: [f32; 7] = [
    -2.726_142_3e-10,
    2.770_681_4e-8,
    -2.101_024e-6,
    -5.692_506_4e-5,
    -7.349_906_3e-4,
    -2.954_600_1e-3,
    -1.609_603_3e-2,
];
const ERF_Q: [f32; 5] = [
    -1.456_607_2e-5,
    -2.133_740_6e-4,
    -1.682_827e-3,
    -7.373_329e-3,
    -1.426_474e-2,
];

/// `round(y)` (ties to even) for `|y| <= 2^22`: adding 1.5 x 2^23 rounds in the FPU's
/// mode and leaves the integer in the low mantissa bits (`bits = 0x4B40_0000 +
/// round(y)`), so the rounding and the conversion are one add and one integer
/// subtract, which vectorise (`round_ties_even` and a saturating `as` did not: 1.2 ns
/// per value, as slow as GELU). The int8 quantisers' rounding.
#[inline(always)]
pub(crate) fn round_small(y: f32) -> i32 {
    (y + 12_582_912.0).to_bits() as i32 - 0x4B40_0000
}

/// `max |x_i|`, or NaN if any `x_i` is not finite, with `LANES` independent lanes
/// (vectorisable): the scale of a symmetric quantisation.
#[inline(always)]
pub(crate) fn abs_max(x: &[f32]) -> f32 {
    let mut m = [0f32; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for i in 0..LANES {
            let a = c[i].abs();
            m[i] = if a > m[i] { a } else { m[i] };
        }
    }
    let mut amax = 0f32;
    for &v in chunks.remainder().iter().chain(m.iter()) {
        let a = v.abs();
        amax = if a > amax { a } else { amax };
    }
    // NaN compares false above; x * 0 is NaN exactly for the non-finite values.
    if lane_sum(x, |v| v * 0.0) == 0.0 {
        amax
    } else {
        f32::NAN
    }
}

/// `x = exp(x - max x)` in place with `LANES` independent lanes; returns `(max, sum)`
/// of the exponentials: the shared part of the portable softmaxes.
#[inline(always)]
fn exp_shifted(x: &mut [f32]) -> (f32, f32) {
    let mut m = [f32::NEG_INFINITY; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for i in 0..LANES {
            m[i] = if c[i] > m[i] { c[i] } else { m[i] };
        }
    }
    let mut mx = f32::NEG_INFINITY;
    for &v in chunks.remainder().iter().chain(m.iter()) {
        mx = if v > mx { v } else { mx };
    }
    (mx, lane_sum_mut(x, |v| exp_approx(v - mx)))
}

/// `exp(x)` for `x` in about [-87, 88] (Cephes `expf`: range reduction by ln 2 and a
/// degree-5 polynomial; relative error ~2 ulp), branch-free so it vectorises.
#[inline(always)]
pub(crate) fn exp_approx(x: f32) -> f32 {
    // 1.5 * 2^23: adding it rounds to an integer held in the low mantissa bits,
    // so n = round(x log2 e) needs no float -> int conversion (which would stop
    // LLVM from vectorising).
    const MAGIC: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let y = x * std::f32::consts::LOG2_E + MAGIC;
    let fx = y - MAGIC;
    let n = y.to_bits().wrapping_sub(MAGIC.to_bits());
    let r = x - fx * LN2_HI - fx * LN2_LO;
    let mut p = EXP_P[0];
    for c in &EXP_P[1..] {
        p = p * r + c;
    }
    p = p * r * r + r + 1.0;
    p * f32::from_bits(n.wrapping_add(127) << 23)
}

/// `erf(x)`: the rational approximation used by Eigen and XLA (odd degree-13 over
/// even degree-8 polynomial on [-4, 4], saturating outside); max abs error 6e-8 in exact arithmetic, 4.5e-7 evaluated in f32.
#[inline(always)]
pub(crate) fn erf_approx(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = ERF_P[0];
    for c in &ERF_P[1..] {
        p = p * x2 + c;
    }
    p *= x;
    let mut q = ERF_Q[0];
    for c in &ERF_Q[1..] {
        q = q * x2 + c;
    }
    p / q
}

/// In place: `x = 0.5 x (1 + erf(x / sqrt 2))` (exact GELU, PyTorch's default).
pub(crate) fn gelu(isa: Isa, x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if isa.level() == IsaLevel::Avx512 {
        // SAFETY: an Avx512 token exists only where the CPU has AVX-512F (the
        // token's invariant).
        return unsafe { avx512::gelu(x) };
    }
    #[cfg(target_arch = "x86_64")]
    if isa.level() == IsaLevel::Avx2 {
        // SAFETY: an Avx2 token exists only where the CPU has AVX2 and FMA.
        return unsafe { avx2::gelu(x) };
    }
    gelu_portable(isa, x)
}

/// [`gelu`] on the first `w` values of `rows` rows at stride `ld` (a GEMM output
/// tile): one call per tile instead of per row, which at the MLP's 8 x 32 tiles
/// was as much dispatch and loop set-up as arithmetic.
///
/// # Safety
/// `c` is valid for reads and writes of `rows` rows of `w` values at stride `ld`.
pub(crate) unsafe fn gelu_rows(isa: Isa, c: *mut f32, rows: usize, ld: usize, w: usize) {
    #[cfg(target_arch = "x86_64")]
    if isa.level() == IsaLevel::Avx512 {
        // SAFETY: an Avx512 token exists only where the CPU has AVX-512F; the caller
        // vouches for the tile.
        return unsafe { avx512::gelu_rows(c, rows, ld, w) };
    }
    #[cfg(target_arch = "x86_64")]
    if isa.level() == IsaLevel::Avx2 {
        // SAFETY: an Avx2 token exists only where the CPU has AVX2 and FMA; the
        // caller vouches for the tile.
        return unsafe { avx2::gelu_rows(c, rows, ld, w) };
    }
    for i in 0..rows {
        // SAFETY: row `i` of the tile: `w` values at `c + i * ld`, valid and not
        // otherwise borrowed (the caller's contract).
        let row = unsafe { std::slice::from_raw_parts_mut(c.add(i * ld), w) };
        gelu_portable(isa, row);
    }
}

/// In place, one row: the softmax's numerator `x_j = exp(x_j - max x)` (each in
/// `(0, 1]`); returns its denominator `sum_j x_j` (NaN if any `x_j` was NaN). The
/// attention divides its `P V` rows by it instead of dividing `P`: a row of `P` has
/// as many values as there are tokens, a row of the output only the head's width.
pub(crate) fn softmax_numerator(isa: Isa, x: &mut [f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if isa.level() == IsaLevel::Avx512 {
        // SAFETY: as in `gelu`.
        return unsafe { avx512::softmax_numerator(x) };
    }
    #[cfg(target_arch = "x86_64")]
    if isa.level() == IsaLevel::Avx2 {
        // SAFETY: as in `gelu`.
        return unsafe { avx2::exp_shifted(x).1 };
    }
    softmax_numerator_portable(isa, x)
}

multiversion! {
    /// [`gelu`] in plain Rust (the AVX2 and baseline builds).
    pub(crate) fn gelu_portable(x: &mut [f32]) {
        for v in x.iter_mut() {
            let t = *v;
            *v = 0.5 * t * (1.0 + erf_approx(t * std::f32::consts::FRAC_1_SQRT_2));
        }
    }
}

/// SwiGLU on `rows` rows of a GEMM output tile at stride `ld`: for `w` columns,
/// `c[gate + j] = silu(c[gate + j]) * c[value + j]` with `silu(g) = g / (1 + exp(-g))`.
///
/// # Safety
/// `c` is valid for reads and writes of `rows` rows at stride `ld`, each with columns
/// `gate..gate + w` and `value..value + w`, and the two column ranges are disjoint.
pub(crate) unsafe fn swiglu_rows(
    isa: Isa,
    c: *mut f32,
    rows: usize,
    ld: usize,
    gate: usize,
    value: usize,
    w: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if isa.level() >= IsaLevel::Avx2 {
        // SAFETY: an Avx2 or Avx512 token proves AVX2 and FMA (`Isa`'s invariant); the
        // tile is the caller's contract.
        return unsafe { avx2::swiglu_rows(c, rows, ld, gate, value, w) };
    }
    for i in 0..rows {
        // SAFETY: row `i`'s two disjoint column ranges, valid by the caller's contract.
        let (g, v) = unsafe {
            (
                std::slice::from_raw_parts_mut(c.add(i * ld + gate), w),
                std::slice::from_raw_parts(c.add(i * ld + value), w),
            )
        };
        swiglu(isa, g, v);
    }
}

multiversion! {
    /// In place: `gate = silu(gate) * value`, lane-wise.
    pub(crate) fn swiglu(gate: &mut [f32], value: &[f32]) {
        for (g, &v) in gate.iter_mut().zip(value) {
            let x = *g;
            *g = x / (1.0 + exp_approx(-x)) * v;
        }
    }
}

multiversion! {
    /// [`softmax_numerator`] in plain Rust (the baseline build).
    pub(crate) fn softmax_numerator_portable(x: &mut [f32]) -> f32 {
        exp_shifted(x).1
    }
}

multiversion! {
    /// One row: `out = (x - mean) / sqrt(var + eps) * gamma + beta` (biased variance,
    /// as `torch.nn.LayerNorm`).
    pub(crate) fn layer_norm(x: &[f32], gamma: &[f32], beta: &[f32], eps: f32, out: &mut [f32]) {
        let d = x.len();
        let mean = lane_sum(x, |v| v) / d as f32;
        let var = lane_sum(x, |v| (v - mean) * (v - mean)) / d as f32;
        let rstd = 1.0 / (var + eps).sqrt();
        for (((o, &v), &g), &b) in out.iter_mut().zip(x).zip(gamma).zip(beta) {
            *o = (v - mean) * rstd * g + b;
        }
    }
}

/// Symmetric int8 quantisation of one row (see [`quantize_row_portable`]).
pub(crate) fn quantize_row(isa: Isa, x: &[f32], q: &mut [u8], scale: &mut f32) {
    #[cfg(target_arch = "x86_64")]
    if matches!(isa.level(), IsaLevel::Avx2 | IsaLevel::Avx512) {
        // SAFETY: an AVX2 or AVX-512 token exists only where the CPU has AVX2 and FMA.
        return unsafe { avx2::quantize_row(x, q, scale) };
    }
    quantize_row_portable(isa, x, q, scale)
}

multiversion! {
    /// Symmetric int8 quantisation of one row (the int8 engine's activations),
    /// stored with zero point 128: `scale = max |x| / 127`,
    /// `q[i] = 128 + round_ties_even(x[i] / scale)` in `[1, 255]`, and `q` past
    /// `x.len()` (depth padding) 128, i.e. zero. An all-zero row gets scale 0; a row
    /// with a non-finite value gets a NaN scale (its products are NaN, as in fp32)
    /// and zero values.
    pub(crate) fn quantize_row_portable(x: &[f32], q: &mut [u8], scale: &mut f32) {
        let amax = abs_max(x);
        q.fill(128);
        if amax.is_nan() {
            *scale = f32::NAN;
            return;
        }
        if amax == 0.0 {
            *scale = 0.0;
            return;
        }
        *scale = amax / 127.0;
        let inv = 127.0 / amax;
        for (o, &v) in q.iter_mut().zip(x) {
            *o = (round_small((v * inv).clamp(-127.0, 127.0)) + 128) as u8;
        }
    }
}

/// Softmax of the attention scores `x` quantised for the product with V (see
/// [`softmax_quantize_portable`] for the numbers).
pub(crate) fn softmax_quantize(isa: Isa, x: &mut [f32], q: &mut [u8], scale: &mut f32) {
    #[cfg(target_arch = "x86_64")]
    if matches!(isa.level(), IsaLevel::Avx2 | IsaLevel::Avx512) {
        // SAFETY: an AVX2 or AVX-512 token exists only where the CPU has AVX2 and FMA
        // (the token's invariant).
        return unsafe { avx2::softmax_quantize(x, q, scale) };
    }
    softmax_quantize_portable(isa, x, q, scale)
}

multiversion! {
    /// Softmax of the attention scores `x` quantised for the product with V: the
    /// unnormalised `e_j = exp(x_j - max)` (in `(0, 1]`) as unsigned bytes
    /// `u_j = round(255 e_j)` into `q[..x.len()]`, and `scale = 1 / (255 sum_j e_j)`,
    /// so `p_j ~ scale x u_j` (zero point 0: the largest probability gets all 255
    /// levels). `x` is overwritten with the `e_j`. A row with a non-finite score gets
    /// a NaN scale (its outputs are NaN, as in fp32) and zero bytes.
    pub(crate) fn softmax_quantize_portable(x: &mut [f32], q: &mut [u8], scale: &mut f32) {
        let q = &mut q[..x.len()];
        if lane_sum(x, |v| v * 0.0) != 0.0 {
            q.fill(0);
            *scale = f32::NAN;
            return;
        }
        let (mx, sum) = exp_shifted(x);
        if !mx.is_finite() {
            // An empty row.
            *scale = f32::NAN;
            return;
        }
        // e <= 1, so 255 e <= 255.
        for (o, &e) in q.iter_mut().zip(x.iter()) {
            *o = round_small(e * 255.0) as u8;
        }
        *scale = 1.0 / (255.0 * sum);
    }
}

/// `x_i = f(x_i)` in place, returning `sum x_i`, with `LANES` accumulators.
#[inline(always)]
fn lane_sum_mut(x: &mut [f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut s = [0f32; LANES];
    let mut chunks = x.chunks_exact_mut(LANES);
    for c in &mut chunks {
        for i in 0..LANES {
            let e = f(c[i]);
            c[i] = e;
            s[i] += e;
        }
    }
    let mut t = 0f32;
    for v in chunks.into_remainder() {
        let e = f(*v);
        *v = e;
        t += e;
    }
    t + s.iter().sum::<f32>()
}

/// `sum f(x_i)` with `LANES` independent accumulators (vectorisable).
#[inline(always)]
fn lane_sum(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut s = [0f32; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for i in 0..LANES {
            s[i] += f(c[i]);
        }
    }
    let mut t: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    t += s.iter().sum::<f32>();
    t
}

/// GELU and softmax written with AVX-512 intrinsics: the same polynomials as
/// [`erf_approx`] / [`exp_approx`], but with fused multiply-adds (plain Rust never
/// fuses), `rcp14` + one Newton step instead of the division of the rational erf
/// (a 512-bit division issues once per ~10 cycles, which bounded GELU), `scalef` for
/// the 2^n of exp, and masked tails. ~8% of a frame was in these two kernels.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// Rounding mode of `roundscale`: to nearest, no exceptions.
    const NEAREST: i32 = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn splat(v: f32) -> __m512 {
        _mm512_set1_ps(v)
    }

    /// `exp(x)` lane-wise (Cephes range reduction and polynomial, as `exp_approx`).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn exp(x: __m512) -> __m512 {
        // NaN passes the clamp (as in the AVX2 exp).
        let x = _mm512_min_ps(splat(88.0), _mm512_max_ps(splat(-87.0), x));
        let n = _mm512_roundscale_ps::<NEAREST>(_mm512_mul_ps(x, splat(std::f32::consts::LOG2_E)));
        let r = _mm512_fnmadd_ps(n, splat(super::LN2_HI), x);
        let r = _mm512_fnmadd_ps(n, splat(super::LN2_LO), r);
        let mut p = splat(super::EXP_P[0]);
        for &c in &super::EXP_P[1..] {
            p = _mm512_fmadd_ps(p, r, splat(c));
        }
        let p = _mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, splat(1.0)));
        _mm512_scalef_ps(p, n)
    }

    /// `0.5 x (1 + erf(x / sqrt 2))` lane-wise (the rational erf of `erf_approx`).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn gelu1(t: __m512) -> __m512 {
        let x = _mm512_mul_ps(t, splat(std::f32::consts::FRAC_1_SQRT_2));
        let x = _mm512_min_ps(_mm512_max_ps(x, splat(-4.0)), splat(4.0));
        let x2 = _mm512_mul_ps(x, x);
        let mut p = splat(super::ERF_P[0]);
        for &c in &super::ERF_P[1..] {
            p = _mm512_fmadd_ps(p, x2, splat(c));
        }
        let p = _mm512_mul_ps(p, x);
        let mut q = splat(super::ERF_Q[0]);
        for &c in &super::ERF_Q[1..] {
            q = _mm512_fmadd_ps(q, x2, splat(c));
        }
        // 1/q: 14-bit estimate, one Newton step (r (2 - q r)) to ~2^-28 relative.
        let r = _mm512_rcp14_ps(q);
        let r = _mm512_mul_ps(r, _mm512_fnmadd_ps(q, r, splat(2.0)));
        let erf = _mm512_mul_ps(p, r);
        let h = _mm512_mul_ps(t, splat(0.5));
        _mm512_fmadd_ps(h, erf, h)
    }

    /// Mask of the first `n < 16` lanes.
    #[inline]
    fn tail(n: usize) -> __mmask16 {
        ((1u32 << n) - 1) as __mmask16
    }

    /// See [`super::gelu`].
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn gelu(x: &mut [f32]) {
        let n = x.len();
        let p = x.as_mut_ptr();
        let mut i = 0;
        while i + 16 <= n {
            // SAFETY: i + 16 <= n: 16 values of `x` at i.
            unsafe { _mm512_storeu_ps(p.add(i), gelu1(_mm512_loadu_ps(p.add(i)))) };
            i += 16;
        }
        if i < n {
            let m = tail(n - i);
            // SAFETY: the mask covers the n - i < 16 values of `x` left at i; masked-off
            // lanes are neither read nor written.
            unsafe {
                let v = _mm512_maskz_loadu_ps(m, p.add(i));
                _mm512_mask_storeu_ps(p.add(i), m, gelu1(v));
            }
        }
    }

    /// See [`super::gelu_rows`].
    ///
    /// # Safety
    /// As [`super::gelu_rows`].
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn gelu_rows(c: *mut f32, rows: usize, ld: usize, w: usize) {
        for r in 0..rows {
            // SAFETY: row r of the tile the caller vouches for.
            gelu(unsafe { std::slice::from_raw_parts_mut(c.add(r * ld), w) });
        }
    }

    /// See [`super::softmax_numerator`].
    #[target_feature(enable = "avx512f")]
    pub(super) fn softmax_numerator(x: &mut [f32]) -> f32 {
        let n = x.len();
        let p = x.as_mut_ptr();
        let full = n / 16 * 16;
        let m = tail(n - full);
        // SAFETY: full-width accesses at i < full read and write 16 values of `x`
        // (i + 16 <= full <= n); the masked accesses at `full` touch only the
        // n - full lanes of `m`, which lie within `x`.
        unsafe {
            let mut mx = splat(f32::NEG_INFINITY);
            let mut i = 0;
            while i < full {
                mx = _mm512_max_ps(mx, _mm512_loadu_ps(p.add(i)));
                i += 16;
            }
            if full < n {
                mx = _mm512_mask_max_ps(mx, m, mx, _mm512_maskz_loadu_ps(m, p.add(full)));
            }
            let mx = splat(_mm512_reduce_max_ps(mx));
            let mut sum = _mm512_setzero_ps();
            i = 0;
            while i < full {
                let e = exp(_mm512_sub_ps(_mm512_loadu_ps(p.add(i)), mx));
                _mm512_storeu_ps(p.add(i), e);
                sum = _mm512_add_ps(sum, e);
                i += 16;
            }
            if full < n {
                let e = exp(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, p.add(full)), mx));
                _mm512_mask_storeu_ps(p.add(full), m, e);
                sum = _mm512_mask_add_ps(sum, m, sum, e);
            }
            _mm512_reduce_add_ps(sum)
        }
    }
}

/// GELU, softmax and the quantising softmax with AVX2 + FMA intrinsics: the
/// polynomials of [`erf_approx`] and of exp (the cubic [`EXP_Q`], not
/// [`exp_approx`]'s) with fused multiply-adds (plain Rust never fuses) evaluated by
/// Estrin's scheme, a true division for the rational erf and SwiGLU's sigmoid (the
/// divider is not on the FMA pipes), and exp's `2^n` from the bits of the rounding
/// FMA. Tails (fewer than 8 values) go through the scalar approximations.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn splat(v: f32) -> __m256 {
        _mm256_set1_ps(v)
    }

    /// `2^n p(r)` from `y` (the rounding FMA's result, `n + 127` in its low mantissa
    /// bits: shifted by 23 it is `2^n`) and `r = x - n ln 2`, with
    /// `p(r) = 1 + r + r^2 q(r)`, `q` the cubic [`super::EXP_Q`] by Estrin's scheme.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn exp_from_reduced(y: __m256, r: __m256) -> __m256 {
        let c = &super::EXP_Q;
        let r2 = _mm256_mul_ps(r, r);
        let lo = _mm256_fmadd_ps(splat(c[1]), r, splat(c[0]));
        let hi = _mm256_fmadd_ps(splat(c[3]), r, splat(c[2]));
        let q = _mm256_fmadd_ps(hi, r2, lo);
        let p = _mm256_fmadd_ps(q, r2, _mm256_add_ps(r, splat(1.0)));
        let e = _mm256_slli_epi32::<23>(_mm256_castps_si256(y));
        _mm256_mul_ps(p, _mm256_castsi256_ps(e))
    }

    /// 1.5 x 2^23 + 127: `fma(x, log2 e, EXP_MAGIC)` rounds `x log2 e` to an integer
    /// `n` and leaves `n + 127` (2^n's biased exponent) in the low mantissa bits.
    const EXP_MAGIC: f32 = 12_582_912.0 + 127.0;

    /// `exp(x)` lane-wise for any `x` (clamped to [-87, 88]; NaN stays NaN): Cody-Waite
    /// reduction by `ln 2` in two parts, then [`exp_from_reduced`]. Relative error
    /// 2.08e-7 at most on the vector-exp test's grid. SwiGLU's exp.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn exp(x: __m256) -> __m256 {
        // NaN passes the clamp: `max` / `min` return their second operand when either
        // is NaN.
        let x = _mm256_min_ps(splat(88.0), _mm256_max_ps(splat(-87.0), x));
        let y = _mm256_fmadd_ps(x, splat(std::f32::consts::LOG2_E), splat(EXP_MAGIC));
        let n = _mm256_sub_ps(y, splat(EXP_MAGIC));
        let r = _mm256_fnmadd_ps(n, splat(super::LN2_HI), x);
        let r = _mm256_fnmadd_ps(n, splat(super::LN2_LO), r);
        exp_from_reduced(y, r)
    }

    /// `exp(x)` lane-wise for `x <= 0` or NaN (the softmax's `x - max`): only the
    /// lower clamp, and `r = x - n ln 2` in one FMA with `ln 2` rounded to f32, whose
    /// error (1.9e-9) times `|n| <= 126` adds at most 2.4e-7 relative, and that only
    /// where the result is below 2^-100; 3.84e-7 at most on the vector-exp test's grid.
    /// Five operations fewer than Cephes' degree-7 polynomial with both clamps and the
    /// two-part reduction: the softmax numerator in L1 on a Zen 3 takes 2.1 ns per 8
    /// values instead of 3.5.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn exp_nonpositive(x: __m256) -> __m256 {
        let x = _mm256_max_ps(splat(-87.0), x);
        let y = _mm256_fmadd_ps(x, splat(std::f32::consts::LOG2_E), splat(EXP_MAGIC));
        let n = _mm256_sub_ps(y, splat(EXP_MAGIC));
        exp_from_reduced(y, _mm256_fnmadd_ps(n, splat(std::f32::consts::LN_2), x))
    }

    /// `0.5 x (1 + erf(x / sqrt 2))` lane-wise (the rational erf of `erf_approx`, its
    /// two polynomials in `y = x^2` by Estrin's scheme, as `exp`).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn gelu1(t: __m256) -> __m256 {
        let x = _mm256_mul_ps(t, splat(std::f32::consts::FRAC_1_SQRT_2));
        let x = _mm256_min_ps(_mm256_max_ps(x, splat(-4.0)), splat(4.0));
        let y = _mm256_mul_ps(x, x);
        let y2 = _mm256_mul_ps(y, y);
        let y3 = _mm256_mul_ps(y2, y);
        // Numerator p(y) = (P0 y^3 + P1 y^2 + P2 y + P3) y^3 + (P4 y^2 + P5 y + P6).
        let c = &super::ERF_P;
        let p01 = _mm256_fmadd_ps(splat(c[0]), y, splat(c[1]));
        let p23 = _mm256_fmadd_ps(splat(c[2]), y, splat(c[3]));
        let p45 = _mm256_fmadd_ps(splat(c[4]), y, splat(c[5]));
        let hi = _mm256_fmadd_ps(p01, y2, p23);
        let lo = _mm256_fmadd_ps(p45, y, splat(c[6]));
        let p = _mm256_mul_ps(_mm256_fmadd_ps(hi, y3, lo), x);
        // Denominator q(y) = ((Q0 y + Q1) y^2 + Q2 y + Q3) y + Q4.
        let d = &super::ERF_Q;
        let q01 = _mm256_fmadd_ps(splat(d[0]), y, splat(d[1]));
        let q23 = _mm256_fmadd_ps(splat(d[2]), y, splat(d[3]));
        let q = _mm256_fmadd_ps(_mm256_fmadd_ps(q01, y2, q23), y, splat(d[4]));
        // A true division, as in SwiGLU (the divider runs beside the FMA pipes).
        let erf = _mm256_div_ps(p, q);
        let h = _mm256_mul_ps(t, splat(0.5));
        _mm256_fmadd_ps(h, erf, h)
    }

    /// See [`super::gelu`].
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn gelu(x: &mut [f32]) {
        let mut chunks = x.chunks_exact_mut(8);
        for c in &mut chunks {
            // SAFETY: `c` is 8 values.
            unsafe { _mm256_storeu_ps(c.as_mut_ptr(), gelu1(_mm256_loadu_ps(c.as_ptr()))) };
        }
        for v in chunks.into_remainder() {
            let t = *v;
            *v = 0.5 * t * (1.0 + super::erf_approx(t * std::f32::consts::FRAC_1_SQRT_2));
        }
    }

    /// Walks the whole 8-lane vectors of a `rows x w` tile at row stride `ld` (vector
    /// `v` at offset `(v / (w / 8)) ld + 8 (v % (w / 8))`): four at a time through
    /// `four` (four independent polynomial chains in flight; one chain is ~50 cycles of
    /// dependent FMAs, and a 6 x 16 tile is 12 vectors), the rest through `one`. The
    /// last `w % 8` columns of each row are the caller's. Inlined into its
    /// `target_feature` callers, whose closures then compile with their features.
    #[inline(always)]
    fn tile_vectors(
        rows: usize,
        ld: usize,
        w: usize,
        mut four: impl FnMut([usize; 4]),
        mut one: impl FnMut(usize),
    ) {
        let full = w / 8;
        let n = rows * full;
        let at = |v: usize| (v / full) * ld + (v % full) * 8;
        let mut v = 0;
        while v + 4 <= n {
            four([at(v), at(v + 1), at(v + 2), at(v + 3)]);
            v += 4;
        }
        while v < n {
            one(at(v));
            v += 1;
        }
    }

    /// See [`super::gelu_rows`].
    ///
    /// # Safety
    /// As [`super::gelu_rows`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gelu_rows(c: *mut f32, rows: usize, ld: usize, w: usize) {
        // Every offset `tile_vectors` gives starts a whole 8-value run inside a row of
        // the tile the caller vouches for.
        tile_vectors(
            rows,
            ld,
            w,
            // SAFETY: runs of the tile, as above.
            |o| unsafe {
                let p = o.map(|o| c.add(o));
                let x = p.map(|p| _mm256_loadu_ps(p));
                let y = [gelu1(x[0]), gelu1(x[1]), gelu1(x[2]), gelu1(x[3])];
                for i in 0..4 {
                    _mm256_storeu_ps(p[i], y[i]);
                }
            },
            // SAFETY: runs of the tile, as above.
            |o| unsafe {
                let p = c.add(o);
                _mm256_storeu_ps(p, gelu1(_mm256_loadu_ps(p)));
            },
        );
        let tail = w / 8 * 8;
        if tail < w {
            for r in 0..rows {
                // SAFETY: the tail columns of row r of the tile the caller vouches for.
                gelu(unsafe { std::slice::from_raw_parts_mut(c.add(r * ld + tail), w - tail) });
            }
        }
    }

    /// `g v / (1 + exp(-g))` lane-wise (`silu(g) v`), with a true division: on the
    /// Zen 3 host 3.4 ns per 8 values in L1 against 4.1 for a 12-bit reciprocal
    /// estimate and a Newton step (the divider runs beside the FMA pipes, which the
    /// two extra multiplies occupied). For `g` below -88, `exp(-g)` is clamped at
    /// `e^88`: the result is `g v / e^88` (below 1e-35 for the network's values),
    /// where silu's limit is 0.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn swiglu1(g: __m256, v: __m256) -> __m256 {
        let d = _mm256_add_ps(exp(_mm256_sub_ps(_mm256_setzero_ps(), g)), splat(1.0));
        _mm256_div_ps(_mm256_mul_ps(g, v), d)
    }

    /// See [`super::swiglu_rows`]: the tile's vectors as in `gelu_rows`, then the tails.
    ///
    /// # Safety
    /// As [`super::swiglu_rows`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn swiglu_rows(
        c: *mut f32,
        rows: usize,
        ld: usize,
        gate: usize,
        value: usize,
        w: usize,
    ) {
        // Every offset `tile_vectors` gives starts a whole 8-value run of the gate and
        // of the value columns of a row of the tile the caller vouches for (disjoint
        // ranges).
        tile_vectors(
            rows,
            ld,
            w,
            // SAFETY: runs of the tile, as above.
            |o| unsafe {
                let g = o.map(|o| _mm256_loadu_ps(c.add(o + gate)));
                let x = o.map(|o| _mm256_loadu_ps(c.add(o + value)));
                let y = [
                    swiglu1(g[0], x[0]),
                    swiglu1(g[1], x[1]),
                    swiglu1(g[2], x[2]),
                    swiglu1(g[3], x[3]),
                ];
                for i in 0..4 {
                    _mm256_storeu_ps(c.add(o[i] + gate), y[i]);
                }
            },
            // SAFETY: runs of the tile, as above.
            |o| unsafe {
                let y = swiglu1(
                    _mm256_loadu_ps(c.add(o + gate)),
                    _mm256_loadu_ps(c.add(o + value)),
                );
                _mm256_storeu_ps(c.add(o + gate), y);
            },
        );
        for r in 0..rows {
            for j in w / 8 * 8..w {
                // SAFETY: the tail columns of row r, as the caller vouches.
                unsafe {
                    let g = c.add(r * ld + gate + j);
                    let x = *g;
                    *g = x / (1.0 + super::exp_approx(-x)) * *c.add(r * ld + value + j);
                }
            }
        }
    }

    /// The 32 bytes of two 32 -> 16 packs and one 16 -> 8 pack of four 8-lane vectors
    /// `a, b, c, d` (each pack works within 128-bit halves, leaving the 4-byte groups
    /// as `a0 b0 c0 d0 a1 b1 c1 d1`) put back in the order `a b c d`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn in_order(packed: __m256i) -> __m256i {
        _mm256_permutevar8x32_epi32(packed, _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7))
    }

    /// Horizontal max of 8 lanes.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn hmax(v: __m256) -> f32 {
        let m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
        let m = _mm_max_ss(m, _mm_shuffle_ps::<1>(m, m));
        _mm_cvtss_f32(m)
    }

    /// Horizontal sum of 8 lanes.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_shuffle_ps::<1>(s, s));
        _mm_cvtss_f32(s)
    }

    /// `x = exp(x - max x)` in place; returns `(max, sum)` (`max` NaN-propagating
    /// through the caller's finiteness check, not here).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn exp_shifted(x: &mut [f32]) -> (f32, f32) {
        let mut mv = splat(f32::NEG_INFINITY);
        let mut chunks = x.chunks_exact(8);
        for c in &mut chunks {
            // SAFETY: `c` is 8 values.
            mv = _mm256_max_ps(mv, unsafe { _mm256_loadu_ps(c.as_ptr()) });
        }
        let mut mx = hmax(mv);
        for &v in chunks.remainder() {
            mx = if v > mx { v } else { mx };
        }
        let m = splat(mx);
        let mut sv = _mm256_setzero_ps();
        let mut chunks = x.chunks_exact_mut(8);
        for c in &mut chunks {
            // SAFETY: `c` is 8 values.
            unsafe {
                let e = exp_nonpositive(_mm256_sub_ps(_mm256_loadu_ps(c.as_ptr()), m));
                _mm256_storeu_ps(c.as_mut_ptr(), e);
                sv = _mm256_add_ps(sv, e);
            }
        }
        let mut sum = hsum(sv);
        for v in chunks.into_remainder() {
            let e = super::exp_approx(*v - mx);
            *v = e;
            sum += e;
        }
        (mx, sum)
    }

    /// See [`super::quantize_row_portable`]: the same bytes (`cvtps2dq` rounds to
    /// nearest even, as the portable code's 1.5 x 2^23 addition does), in one pass
    /// for the maximum and the finiteness check and one for the bytes.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn quantize_row(x: &[f32], q: &mut [u8], scale: &mut f32) {
        let abs = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFF_FFFF));
        let (mut mv, mut z) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let mut chunks = x.chunks_exact(8);
        for c in &mut chunks {
            // SAFETY: `c` is 8 values.
            let v = unsafe { _mm256_loadu_ps(c.as_ptr()) };
            mv = _mm256_max_ps(mv, _mm256_and_ps(v, abs));
            // x * 0 is NaN exactly for the non-finite values (which max drops), else
            // +-0; OR-ing keeps each lane +-0 or NaN, without the latency of an add
            // chain (3 cycles per vector, which bounded this pass).
            z = _mm256_or_ps(z, _mm256_mul_ps(v, _mm256_setzero_ps()));
        }
        let (mut amax, mut zr) = (hmax(mv), hsum(z));
        for &v in chunks.remainder() {
            let a = v.abs();
            amax = if a > amax { a } else { amax };
            zr += v * 0.0;
        }
        q.fill(128);
        if zr != 0.0 {
            *scale = f32::NAN;
            return;
        }
        if amax == 0.0 {
            *scale = 0.0;
            return;
        }
        *scale = amax / 127.0;
        let inv = 127.0 / amax;
        let (iv, lo, hi) = (splat(inv), splat(-127.0), splat(127.0));
        let bias = _mm256_set1_epi8(-128);
        let mut xc = x.chunks_exact(32);
        let mut qc = q.chunks_exact_mut(32);
        for (c, o) in (&mut xc).zip(&mut qc) {
            // SAFETY: `c` is 32 values and `o` 32 bytes.
            unsafe {
                let p = c.as_ptr();
                let r = |i: usize| {
                    let y = _mm256_mul_ps(_mm256_loadu_ps(p.add(i)), iv);
                    _mm256_cvtps_epi32(_mm256_min_ps(_mm256_max_ps(y, lo), hi))
                };
                // In [-127, 127]: the saturating packs are exact; adding -128 as bytes
                // is adding 128 mod 256.
                let ab = _mm256_packs_epi32(r(0), r(8));
                let cd = _mm256_packs_epi32(r(16), r(24));
                let bytes = in_order(_mm256_packs_epi16(ab, cd));
                _mm256_storeu_si256(o.as_mut_ptr() as *mut __m256i, _mm256_add_epi8(bytes, bias));
            }
        }
        for (o, &v) in qc.into_remainder().iter_mut().zip(xc.remainder()) {
            *o = (super::round_small((v * inv).clamp(-127.0, 127.0)) + 128) as u8;
        }
    }

    /// See [`super::softmax_quantize_portable`]: the same numbers, the bytes rounded
    /// to nearest even by `cvtps2dq` (the MXCSR default) as the portable code does.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn softmax_quantize(x: &mut [f32], q: &mut [u8], scale: &mut f32) {
        let q = &mut q[..x.len()];
        // A non-finite score anywhere (x * 0 is NaN exactly for those, else +-0; OR-ed
        // as in `quantize_row`) makes the row's scale NaN, as in the portable code.
        let mut z = _mm256_setzero_ps();
        let mut chunks = x.chunks_exact(8);
        for c in &mut chunks {
            // SAFETY: `c` is 8 values.
            z = _mm256_or_ps(
                z,
                _mm256_mul_ps(unsafe { _mm256_loadu_ps(c.as_ptr()) }, _mm256_setzero_ps()),
            );
        }
        let zr: f32 = chunks.remainder().iter().map(|v| v * 0.0).sum();
        if hsum(z) + zr != 0.0 {
            q.fill(0);
            *scale = f32::NAN;
            return;
        }
        let (_, sum) = exp_shifted(x);
        let k = splat(255.0);
        let mut xc = x.chunks_exact(32);
        let mut qc = q.chunks_exact_mut(32);
        for (c, o) in (&mut xc).zip(&mut qc) {
            // SAFETY: `c` is 32 values and `o` 32 bytes.
            unsafe {
                let p = c.as_ptr();
                let a = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(p), k));
                let b = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(p.add(8)), k));
                let cc = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(p.add(16)), k));
                let d = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(p.add(24)), k));
                // Values are in [0, 255]: the saturating packs are exact.
                let ab = _mm256_packus_epi32(a, b);
                let cd = _mm256_packus_epi32(cc, d);
                let bytes = in_order(_mm256_packus_epi16(ab, cd));
                _mm256_storeu_si256(o.as_mut_ptr() as *mut __m256i, bytes);
            }
        }
        for (o, &e) in qc.into_remainder().iter_mut().zip(xc.remainder()) {
            *o = super::round_small(e * 255.0) as u8;
        }
        *scale = 1.0 / (255.0 * sum);
    }
}

/// Exact GELU in f64 (reference for tests).
#[cfg(test)]
pub(crate) fn gelu_ref(x: f64) -> f64 {
    0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_and_exp_approximations_are_accurate() {
        let mut max_erf = 0f64;
        let mut max_exp = 0f64;
        for i in -80_000..80_000 {
            let x = i as f32 / 10_000.0;
            max_erf = max_erf.max((erf_approx(x) as f64 - libm::erf(x as f64)).abs());
            let xe = i as f32 / 1_000.0;
            let want = (xe as f64).exp();
            max_exp = max_exp.max(((exp_approx(xe) as f64 - want) / want).abs());
        }
        // The rational erf is ~6e-8 in exact arithmetic; f32 evaluation adds a few
        // ulp of 1.0 (measured 4.5e-7), far below the 1e-4 forward tolerance.
        assert!(max_erf < 1e-6, "erf max abs error {max_erf}");
        // Cephes expf: a few ulp relative (ulp = 6e-8).
        assert!(max_exp < 5e-7, "exp max rel error {max_exp}");
    }

    #[test]
    fn quantisers_flag_a_non_finite_value_anywhere_in_the_row_on_every_isa() {
        // Rows of 4 whole vectors of every width and a tail; the bad value in the
        // vector part (each lane position) or in the tail.
        let row: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
        for isa in Isa::all_supported() {
            let (mut q, mut scale) = (vec![0u8; 40], 0f32);
            quantize_row(isa, &row, &mut q, &mut scale);
            assert!(scale.is_finite() && scale > 0.0, "{isa}: finite row");
            let mut e = row.clone();
            softmax_quantize(isa, &mut e, &mut q, &mut scale);
            assert!(scale.is_finite() && scale > 0.0, "{isa}: finite scores");
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                for at in [0, 5, 13, 31, 36] {
                    let mut x = row.clone();
                    x[at] = bad;
                    quantize_row(isa, &x, &mut q, &mut scale);
                    assert!(scale.is_nan(), "{isa}: quantize_row, {bad} at {at}");
                    assert!(q.iter().all(|&b| b == 128), "{isa}: zero values");
                    softmax_quantize(isa, &mut x, &mut q, &mut scale);
                    assert!(scale.is_nan(), "{isa}: softmax_quantize, {bad} at {at}");
                    assert!(q[..37].iter().all(|&b| b == 0), "{isa}: zero bytes");
                }
            }
        }
    }

    #[test]
    fn softmax_numerator_is_nan_for_a_nan_score_anywhere_in_the_row_on_every_isa() {
        // 37 values: whole vectors of every width and a tail; NaN at each kind of
        // position, and a row of NaN (its max is NaN too).
        let row: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
        for isa in Isa::all_supported() {
            let mut x = row.clone();
            assert!(
                softmax_numerator(isa, &mut x).is_finite(),
                "{isa}: finite row"
            );
            for at in [0, 5, 13, 31, 36] {
                let mut x = row.clone();
                x[at] = f32::NAN;
                let sum = softmax_numerator(isa, &mut x);
                assert!(sum.is_nan(), "{isa}: NaN at {at} gave the sum {sum}");
            }
            let mut x = vec![f32::NAN; 37];
            let sum = softmax_numerator(isa, &mut x);
            assert!(sum.is_nan(), "{isa}: a NaN row gave the sum {sum}");
        }
    }

    /// The AVX2 exps against f64 on a grid of step 1e-3: `exp` on its clamp range
    /// [-87, 88), `exp_nonpositive` on [-87, 0] (the range the softmax hands it).
    #[test]
    fn vector_exps_are_within_a_few_ulp() {
        #[cfg(target_arch = "x86_64")]
        if Isa::all_supported()
            .iter()
            .any(|i| i.level() == IsaLevel::Avx2)
        {
            use std::arch::x86_64::*;
            type VecExp = unsafe fn(__m256) -> __m256;
            let cases: [(&str, VecExp, i32, f64); 2] = [
                // Measured 2.08e-7 and 3.84e-7: the cubic's 1.05e-7, f32 evaluation,
                // and for `exp_nonpositive` the one-part reduction (|n| x 1.9e-9).
                ("exp", avx2::exp, 87_999, 3e-7),
                ("exp_nonpositive", avx2::exp_nonpositive, 0, 5e-7),
            ];
            for (name, f, hi, tol) in cases {
                let mut max_rel = 0f64;
                for i in (-87_000..=hi).step_by(8) {
                    let x: [f32; 8] =
                        std::array::from_fn(|l| (i + l as i32).min(hi) as f32 / 1_000.0);
                    let mut y = [0f32; 8];
                    // SAFETY: an Avx2 token exists, so the CPU has AVX2 and FMA; both
                    // arrays are 8 values.
                    unsafe { _mm256_storeu_ps(y.as_mut_ptr(), f(_mm256_loadu_ps(x.as_ptr()))) };
                    for (a, b) in x.iter().zip(&y) {
                        let want = (*a as f64).exp();
                        max_rel = max_rel.max(((*b as f64 - want) / want).abs());
                    }
                }
                assert!(max_rel < tol, "AVX2 {name} max rel error {max_rel}");
                // NaN stays NaN.
                let mut y = [0f32; 8];
                // SAFETY: as above.
                unsafe { _mm256_storeu_ps(y.as_mut_ptr(), f(_mm256_set1_ps(f32::NAN))) };
                assert!(y.iter().all(|v| v.is_nan()), "AVX2 {name}(NaN) = {y:?}");
            }
        }
    }

    /// GELU and softmax of `x` on every instruction set against f64: errors below
    /// `gelu_tol * max(|want|, 1)` and `softmax_tol * max(want, 1e-3)`.
    fn check_gelu_and_softmax(x: &[f32], gelu_tol: f64, softmax_tol: f64) {
        let xd: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let mx = xd.iter().cloned().fold(f64::MIN, f64::max);
        let z: f64 = xd.iter().map(|v| (v - mx).exp()).sum();
        for isa in Isa::all_supported() {
            let mut y = x.to_vec();
            gelu(isa, &mut y);
            for (a, &v) in y.iter().zip(&xd) {
                let want = gelu_ref(v);
                assert!(
                    (*a as f64 - want).abs() < gelu_tol * want.abs().max(1.0),
                    "{isa} gelu({v}) = {a}, want {want}"
                );
            }
            // The numerator exp(x - max) (each <= 1) and the denominator; their
            // quotient is the softmax.
            let mut s = x.to_vec();
            let sum = softmax_numerator(isa, &mut s);
            assert!(
                (sum as f64 - z).abs() < softmax_tol * z,
                "{isa} softmax denominator {sum} vs {z}"
            );
            for (a, &v) in s.iter().zip(&xd) {
                let want = (v - mx).exp();
                assert!(
                    (*a as f64 - want).abs() < softmax_tol * want.max(1e-3),
                    "{isa} softmax numerator {a} vs {want}"
                );
                let (p, want) = (*a / sum, want / z);
                assert!(
                    (p as f64 - want).abs() < softmax_tol * want.max(1e-3),
                    "{isa} softmax {p} vs {want}"
                );
            }
            // The quantising softmax: scale x byte within half a level (1 / 510 of the
            // largest probability) of the probability, plus the exp error.
            let (mut e, mut q, mut sc) = (x.to_vec(), vec![7u8; x.len() + 3], 0f32);
            softmax_quantize(isa, &mut e, &mut q, &mut sc);
            let pmax = 1.0 / z;
            for (i, &v) in xd.iter().enumerate() {
                let want = (v - mx).exp() / z;
                let got = sc as f64 * q[i] as f64;
                assert!(
                    (got - want).abs() <= pmax * (0.5 / 255.0 + 1e-6),
                    "{isa} softmax_quantize {got} vs {want}"
                );
            }
            assert_eq!(
                &q[x.len()..],
                &[7, 7, 7],
                "{isa}: bytes past the row untouched"
            );
            assert!(q.contains(&255), "{isa}: the largest probability is 255");
        }
    }

    /// Rows of the attention's length (320) over the whole range the kernels clamp.
    #[test]
    fn gelu_rows_is_gelu_on_each_row_of_the_tile_only() {
        for isa in Isa::all_supported() {
            for (rows, w) in [(6usize, 16usize), (5, 13), (3, 3), (4, 24), (1, 40)] {
                let ld = w + 5;
                let src: Vec<f32> = (0..rows * ld)
                    .map(|i| (i as f32 * 0.618).fract() * 10.0 - 5.0)
                    .collect();
                let mut c = src.clone();
                // SAFETY: `rows` rows of `w` values at stride `ld` lie within `c`.
                unsafe { gelu_rows(isa, c.as_mut_ptr(), rows, ld, w) };
                for r in 0..rows {
                    for j in 0..ld {
                        let (got, x) = (c[r * ld + j], src[r * ld + j]);
                        if j < w {
                            let want = gelu_ref(x as f64);
                            assert!(
                                (got as f64 - want).abs() < 2e-6 * want.abs().max(1.0),
                                "{isa} {rows}x{w}: gelu({x}) = {got}"
                            );
                        } else {
                            assert_eq!(got, x, "{isa} {rows}x{w}: column {j} outside the tile");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn swiglu_rows_is_silu_gate_times_value_on_the_tile_only() {
        // Gates from -200 to 200 (both ends of exp's clamp), values of both signs.
        let special = [
            -200.0f32, -100.0, -88.5, -87.0, -30.0, -1e-3, 0.0, 1e-3, 30.0, 88.5, 200.0,
        ];
        for isa in Isa::all_supported() {
            for (rows, w) in [(6usize, 16usize), (5, 13), (3, 3), (4, 24), (1, 40)] {
                // Row layout: gates at 1..1 + w, values at w + 3..2w + 3, stride ld.
                let (gate, value, ld) = (1, w + 3, 2 * w + 6);
                let src: Vec<f32> = (0..rows * ld)
                    .map(|i| match i % 7 {
                        0 => special[(i / 7) % special.len()],
                        _ => (i as f32 * 0.618).fract() * 24.0 - 12.0,
                    })
                    .collect();
                let mut c = src.clone();
                // SAFETY: `rows` rows at stride `ld`, each with the disjoint column ranges
                // gate..gate + w and value..value + w, lie within `c`.
                unsafe { swiglu_rows(isa, c.as_mut_ptr(), rows, ld, gate, value, w) };
                for r in 0..rows {
                    for j in 0..ld {
                        let got = c[r * ld + j];
                        if (gate..gate + w).contains(&j) {
                            let (x, v) = (
                                src[r * ld + j] as f64,
                                src[r * ld + j - gate + value] as f64,
                            );
                            let want = x / (1.0 + (-x).exp()) * v;
                            assert!(
                                (got as f64 - want).abs() <= 1e-6 * want.abs() + 1e-30,
                                "{isa} {rows}x{w}: silu({x}) * {v} = {got}, want {want}"
                            );
                        } else {
                            assert_eq!(
                                got,
                                src[r * ld + j],
                                "{isa} {rows}x{w}: column {j} outside the gates"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn quantize_row_gives_the_same_bytes_on_every_isa() {
        for n in [5usize, 37, 64, 333] {
            // Values on half-level ties too (multiples of 0.5 / 127 of the maximum).
            let x: Vec<f32> = (0..n)
                .map(|i| match i % 3 {
                    0 => (i as f32 * 0.618).fract() * 8.0 - 4.0,
                    1 => (i % 254) as f32 * 0.5 / 127.0 * 4.0 - 2.0,
                    _ => -((i as f32 * 0.377).fract()) * 3.0,
                })
                .chain([4.0])
                .collect();
            let mut want = (vec![0u8; n + 4], 0f32);
            quantize_row_portable(Isa::scalar(), &x, &mut want.0, &mut want.1);
            for isa in Isa::all_supported() {
                let mut got = (vec![0u8; n + 4], 0f32);
                quantize_row(isa, &x, &mut got.0, &mut got.1);
                assert_eq!(got, want, "{isa}, {n} values");
            }
        }
    }

    #[test]
    fn gelu_and_softmax_match_f64_on_long_rows_on_every_isa() {
        for n in [320usize, 333, 5] {
            let x: Vec<f32> = (0..n)
                .map(|i| (i as f32 * 0.618).fract() * 24.0 - 12.0)
                .collect();
            check_gelu_and_softmax(&x, 2e-6, 1e-6);
        }
    }

    #[test]
    fn row_kernels_match_f64_references_on_every_isa() {
        let n = 37; // not a multiple of the lane count: exercises the remainders
        let x: Vec<f32> = (0..n)
            .map(|i| ((i * 7919) % 23) as f32 * 0.37 - 4.0)
            .collect();
        let g: Vec<f32> = (0..n).map(|i| 1.0 + i as f32 * 0.01).collect();
        let b: Vec<f32> = (0..n).map(|i| i as f32 * -0.02).collect();
        let xd: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let mean = xd.iter().sum::<f64>() / n as f64;
        let var = xd.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        // erf error 1.5e-7 times |x| <= 4, plus f32 rounding; softmax values <= 1
        // with a few ulp from exp and the sum.
        check_gelu_and_softmax(&x, 1e-6, 1e-6);
        for isa in Isa::all_supported() {
            let mut o = vec![0f32; n];
            layer_norm(isa, &x, &g, &b, 1e-6, &mut o);
            for i in 0..n {
                let want = (xd[i] - mean) / (var + 1e-6).sqrt() * g[i] as f64 + b[i] as f64;
                // normalised values are O(2): f32 rounding ~1e-6.
                assert!((o[i] as f64 - want).abs() < 1e-5, "{isa} layer_norm");
            }
        }
    }
}
