//! Int8 matrix multiplication with int32 accumulation: the linear layers of
//! `--precision int8`, and attention's `P V`.
//!
//! # Numbers
//!
//! - Weights (`B`, `K x N`): symmetric per output channel in 7 bits,
//!   `w ~ s_w[j] * q`, `s_w[j] = max_k |w[k][j]| / 63`, `q` in `[-63, 63]`, computed
//!   once at load.
//! - Activations (`A`, `M x K`): symmetric per row (per token) in 8 bits, quantised
//!   on the fly by [`QRows::quantize_row`]: `s_a[i] = max_k |a[i][k]| / 127`,
//!   `q` in `[-127, 127]`, stored as `u = q + 128` (unsigned, `[1, 255]`).
//! - Attention's probabilities (`A`): unsigned per row with zero point 0,
//!   `p ~ s_p[i] * u`, `u` in `[0, 255]`, written by [`QRows::softmax_row`]; their
//!   right-hand operand (V) is quantised per column per frame by [`PackedQ::refill`]
//!   into a [`PackedQ::zeros`] made for zero point 0.
//! - `acc[i][j] = sum_k u[i][k] q[k][j] - z sum_k q[k][j]` with the left operand's zero
//!   point `z` (128, or 0) (exact in int32; the column sums are computed when `B` is
//!   packed), and
//!   `C[i][j] = fma(acc as f32, s_a[i] * s_w[j], bias[j])` (plus the old `C` for a
//!   residual).
//!
//! Every kernel computes the same integer `acc` and the same float epilogue (one
//! rounding for the product of scales, one fused multiply-add, one add), so int8
//! products are bit-identical across the portable, AVX2, AVX-VNNI and AVX-512 VNNI
//! kernels.
//!
//! # Why unsigned activations and 7-bit weights
//!
//! AVX2 has no signed 8-bit dot product. `vpmaddubsw` multiplies unsigned by signed
//! bytes and adds adjacent pairs into saturating `i16`; `vpmaddwd` against ones then
//! widens to `i32` (sums of 4). With `u <= 255` and `|q| <= 63` a pair is at most
//! `2 x 255 x 63 = 32130 < 2^15`, so nothing saturates and the product is exact. (With
//! 8-bit weights a pair can reach 64770 and saturate; ONNX Runtime's
//! `reduce_range` makes the same trade.) Per 4 depth steps x 8 columns that is 3
//! instructions, against 4 for the exact sign-extend-to-`i16` + `vpmaddwd` route, which
//! measured 1.1-1.5x the fp32 GEMM here; this one is faster (README, "int8").
//!
//! # Kernels
//!
//! [`Int8Kernels`] names the four families; [`QGemm::new`] picks the best one the CPU
//! has, checking the VNNI features at run time beside the [`Isa`] token:
//! - AVX-512 VNNI (an AVX-512 token and `avx512vnni`): `vpdpbusd zmm` does a whole
//!   panel quad (16 columns x 4 depth bytes) per instruction, into two accumulators
//!   per row (even and odd quads) so that 12 chains hide its latency;
//! - AVX-VNNI (an AVX2 token and `avxvnni`): `vpdpbusd ymm` in place of the
//!   `vpmaddubsw` + `vpmaddwd` + `vpaddd` triple;
//! - AVX2: that triple;
//! - portable.
//!
//! `vpdpbusd` adds the four exact `u8 x i8` products of a quad to the `i32` lane
//! without saturation, which is the triple's result whenever the triple is exact
//! (7-bit weights), so all four agree to the bit; the tests run every family the
//! CPU has ([`QGemm::all_supported`]).
//!
//! # Layout
//!
//! `B` is stored as `ceil(N / QNR)` panels of `QNR` columns; within a panel, depth
//! quads `4p..4p + 4` of column `j` sit side by side (`[K/4][QNR][4]` bytes), so one
//! 256-bit load holds 8 columns x one quad, the operand of `vpmaddubsw` against a
//! broadcast quad of `A`. Depth is padded to a multiple of 4: zero weights, and
//! activations `u = 128` (zero).

use super::gemm::{assert_strided_fits, rows_span, split, tile_table, Activation, SendPtr};
use super::kernels;
use super::pool::Workers;
use crate::isa::{Isa, IsaLevel};

/// Columns per packed panel on every ISA (two 256-bit vectors of 8 `i32`).
pub(crate) const QNR: usize = 16;
/// Largest quantised weight magnitude (7 bits, see the module docs).
pub(crate) const WMAX: f32 = 63.0;
/// Largest depth whose int32 accumulation cannot overflow: `255 x 63 x K < 2^31`.
pub(crate) const MAX_DEPTH: usize = 1 << 17;
/// The activations' zero point: `u = q + 128`.
const ZERO_POINT: i32 = 128;

/// `round(y)` (ties to even, [`kernels::round_small`]) clamped to `[-WMAX, WMAX]`, as
/// a byte.
#[inline(always)]
fn quantize_weight(y: f32) -> i8 {
    kernels::round_small(y.clamp(-WMAX, WMAX)) as i8
}

/// Depth rounded up to a whole number of quads.
pub(crate) fn padded_depth(k: usize) -> usize {
    k.div_ceil(4) * 4
}

/// One panel quad from four quantised rows of `QNR` columns: `quad[4 c + r] =
/// rows[r][c]` (column-major in the quad's 4 rows), and `corr[c] += sum_r
/// rows[r][c]`. SSE2 (part of x86-64): two rounds of byte / word unpacks, and the
/// column sums from the quads' sign-extended bytes (the per-byte loop did not
/// vectorise; with the scale pass in registers, int8 attention's V packing per head
/// went from 36 to 9 us).
#[cfg(target_arch = "x86_64")]
fn interleave_quad(rows: [&[i8; QNR]; 4], quad: &mut [i8; 4 * QNR], corr: &mut [i32; QNR]) {
    use std::arch::x86_64::*;
    // SAFETY: 16-byte unaligned loads from the four 16-byte rows and from the 16
    // `i32` of `corr`, 16-byte unaligned stores into the 64-byte quad and into `corr`;
    // SSE2 is in every x86-64 CPU.
    unsafe {
        let [r0, r1, r2, r3] = rows.map(|r| _mm_loadu_si128(r.as_ptr() as *const __m128i));
        let (ab_lo, ab_hi) = (_mm_unpacklo_epi8(r0, r1), _mm_unpackhi_epi8(r0, r1));
        let (cd_lo, cd_hi) = (_mm_unpacklo_epi8(r2, r3), _mm_unpackhi_epi8(r2, r3));
        let q = [
            _mm_unpacklo_epi16(ab_lo, cd_lo),
            _mm_unpackhi_epi16(ab_lo, cd_lo),
            _mm_unpacklo_epi16(ab_hi, cd_hi),
            _mm_unpackhi_epi16(ab_hi, cd_hi),
        ];
        for (i, &v) in q.iter().enumerate() {
            _mm_storeu_si128(quad.as_mut_ptr().add(16 * i) as *mut __m128i, v);
            // Each i32 lane of v holds one column's 4 bytes: sign-extend and add.
            let b0 = _mm_srai_epi32::<24>(_mm_slli_epi32::<24>(v));
            let b1 = _mm_srai_epi32::<24>(_mm_slli_epi32::<16>(v));
            let b2 = _mm_srai_epi32::<24>(_mm_slli_epi32::<8>(v));
            let b3 = _mm_srai_epi32::<24>(v);
            let sum = _mm_add_epi32(_mm_add_epi32(b0, b1), _mm_add_epi32(b2, b3));
            let cp = corr.as_mut_ptr().add(4 * i) as *mut __m128i;
            _mm_storeu_si128(cp, _mm_add_epi32(_mm_loadu_si128(cp), sum));
        }
    }
}

/// See the x86-64 version.
#[cfg(not(target_arch = "x86_64"))]
fn interleave_quad(rows: [&[i8; QNR]; 4], quad: &mut [i8; 4 * QNR], corr: &mut [i32; QNR]) {
    for c in 0..QNR {
        for (r, row) in rows.iter().enumerate() {
            quad[4 * c + r] = row[c];
            corr[c] += row[c] as i32;
        }
    }
}

/// A right-hand operand (`K x N`) quantised per output column, in the panel layout.
#[derive(Debug, Clone)]
pub(crate) struct PackedQ {
    k: usize,
    kp: usize,
    n: usize,
    /// The zero point of the left-hand rows this operand multiplies (128 or 0).
    a_zero_point: i32,
    data: Vec<i8>,
    /// `a_zero_point x sum_k q[k][j]` per column (the zero point's share of `acc`).
    corr: Vec<i32>,
    /// `s_w` per column, zero past `n` (padded to whole panels).
    scale: Vec<f32>,
    /// Per-column bias, zero where absent or past `n`.
    bias: Vec<f32>,
}

impl PackedQ {
    /// Quantises and packs `B[kk][j] = src[kk * rs + j * cs]` (`k x n`), with an
    /// optional per-column bias (`n` values).
    pub(crate) fn from_strided(
        src: &[f32],
        k: usize,
        n: usize,
        rs: usize,
        cs: usize,
        bias: Option<&[f32]>,
    ) -> Self {
        let mut b = Self::zeros(k, n, ZERO_POINT);
        b.refill(Isa::scalar(), src, rs, cs);
        if let Some(bias) = bias {
            assert_eq!(bias.len(), n, "bias length");
            b.bias[..n].copy_from_slice(bias);
        }
        b
    }

    /// An all-zero `k x n` operand (no bias) for a left-hand operand whose zero point
    /// is `a_zero_point` (128 for [`QRows::quantize_row`] rows, 0 for the unsigned
    /// rows of [`QRows::softmax_row`]), to be filled per frame by
    /// [`PackedQ::refill`] without allocating.
    pub(crate) fn zeros(k: usize, n: usize, a_zero_point: i32) -> Self {
        assert!(
            k <= MAX_DEPTH,
            "depth {k} > {MAX_DEPTH}: int32 could overflow"
        );
        assert!(
            a_zero_point == 0 || a_zero_point == ZERO_POINT,
            "zero point {a_zero_point}"
        );
        let kp = padded_depth(k);
        let panels = n.div_ceil(QNR);
        Self {
            k,
            kp,
            n,
            a_zero_point,
            data: vec![0i8; panels * kp * QNR],
            corr: vec![0i32; panels * QNR],
            scale: vec![0f32; panels * QNR],
            bias: vec![0f32; panels * QNR],
        }
    }

    /// Quantises `B[kk][j] = src[kk * rs + j * cs]` (this operand's `k x n`) in place,
    /// per column, keeping the bias: at load for the weights (`rs = 1`: a PyTorch
    /// `Linear` weight; `cs = 1`: the head's transformed filters), per frame for int8
    /// attention's V (`cs = 1`). One of the strides must be 1.
    pub(crate) fn refill(&mut self, isa: Isa, src: &[f32], rs: usize, cs: usize) {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn avx2(b: &mut PackedQ, src: &[f32], rs: usize, cs: usize) {
            b.refill_body(src, rs, cs)
        }
        match isa.level() {
            // SAFETY: an AVX2 or AVX-512 token exists only where the CPU has AVX2 and
            // FMA (the token's invariant); the body is safe code.
            #[cfg(target_arch = "x86_64")]
            IsaLevel::Avx2 | IsaLevel::Avx512 => unsafe { avx2(self, src, rs, cs) },
            _ => self.refill_body(src, rs, cs),
        }
    }

    #[inline(always)]
    fn refill_body(&mut self, src: &[f32], rs: usize, cs: usize) {
        let (k, n, kp) = (self.k, self.n, self.kp);
        if k == 0 || n == 0 {
            return;
        }
        assert!(
            rs == 1 || cs == 1,
            "quantised pack: strides ({rs}, {cs}), one must be 1"
        );
        assert_strided_fits(src.len(), k, n, rs, cs);
        let at = |kk: usize, j: usize| (j / QNR * kp / 4 + kk / 4) * 4 * QNR + j % QNR * 4 + kk % 4;
        // Per-column scales (the column maxima, walked row by row when rows are
        // contiguous so the loads are).
        const CHUNK: usize = 64;
        if cs == 1 {
            // Per chunk of columns, unconditionally updated: the max of |v|
            // (`f32::max` ignores NaN) and `sum v x 0`, which is NaN exactly where the
            // column holds a NaN or an infinity; that column's scale is then NaN. (A
            // select that kept the NaN compiled to masked stores, microcoded on AMD:
            // most of the 36 us that V's packing took per head.)
            for j0 in (0..n).step_by(CHUNK) {
                let w = CHUNK.min(n - j0);
                let (mut m, mut z) = ([0f32; CHUNK], [0f32; CHUNK]);
                for kk in 0..k {
                    let row = &src[kk * rs + j0..kk * rs + j0 + w];
                    for ((m, z), &v) in m.iter_mut().zip(z.iter_mut()).zip(row) {
                        *m = m.max(v.abs());
                        *z += v * 0.0;
                    }
                }
                for ((s, &m), &z) in self.scale[j0..j0 + w].iter_mut().zip(&m).zip(&z) {
                    *s = if z == 0.0 { m } else { f32::NAN };
                }
            }
        } else {
            for j in 0..n {
                self.scale[j] = kernels::abs_max(&src[j * cs..j * cs + k]);
            }
        }
        // An all-zero or non-finite column gets inverse scale 0 (then zero weights, and
        // scale 0 or NaN, which poisons the column's output as a NaN weight does in fp32).
        let inv_of = |amax: f32| {
            if amax > 0.0 && amax.is_finite() {
                WMAX / amax
            } else {
                0.0
            }
        };
        // Sums of the quantised columns accumulate in `corr` and are scaled at the end.
        self.corr[..n].fill(0);
        if cs == 1 {
            // Rows contiguous (V): quantise 4 rows of up to CHUNK columns into
            // contiguous scratch (vectorisable), then interleave them into the quads.
            let mut inv = [0f32; CHUNK];
            let mut t = [[0i8; CHUNK]; 4];
            for j0 in (0..n).step_by(CHUNK) {
                let w = CHUNK.min(n - j0);
                for (i, &a) in inv[..w].iter_mut().zip(&self.scale[j0..j0 + w]) {
                    *i = inv_of(a);
                }
                for k0 in (0..k).step_by(4) {
                    for (r, tr) in t.iter_mut().enumerate() {
                        let kk = k0 + r;
                        if kk < k {
                            let row = &src[kk * rs + j0..kk * rs + j0 + w];
                            for ((o, &v), &i) in tr[..w].iter_mut().zip(row).zip(&inv[..w]) {
                                *o = quantize_weight(v * i);
                            }
                        } else {
                            tr[..w].fill(0);
                        }
                    }
                    // Whole panels of the chunk (j0 is a multiple of CHUNK, so of QNR):
                    // the quad of 16 columns is 64 contiguous bytes, column-major in
                    // the 4 rows (`interleave_quad`); the other columns one by one.
                    let full = w / QNR * QNR;
                    for p0 in (0..full).step_by(QNR) {
                        let base = at(k0, j0 + p0);
                        let quad: &mut [i8; 4 * QNR] = (&mut self.data[base..base + 4 * QNR])
                            .try_into()
                            .expect("a panel quad is 4 x QNR bytes");
                        let rows: [&[i8; QNR]; 4] = std::array::from_fn(|r| {
                            t[r][p0..p0 + QNR].try_into().expect("QNR columns")
                        });
                        let corr: &mut [i32; QNR] = (&mut self.corr[j0 + p0..j0 + p0 + QNR])
                            .try_into()
                            .expect("QNR columns");
                        interleave_quad(rows, quad, corr);
                    }
                    let [t0, t1, t2, t3] = &t;
                    for (jj, (((&a, &b), &c), &e)) in t0
                        .iter()
                        .zip(t1)
                        .zip(t2)
                        .zip(t3)
                        .enumerate()
                        .take(w)
                        .skip(full)
                    {
                        let base = at(k0, j0 + jj);
                        self.data[base..base + 4].copy_from_slice(&[a, b, c, e]);
                        self.corr[j0 + jj] += a as i32 + b as i32 + c as i32 + e as i32;
                    }
                }
            }
        } else {
            // Columns contiguous (PyTorch Linear weights): quantise CHUNK values of
            // a column into scratch, then copy its quads into place.
            let mut t = [0i8; CHUNK];
            for j in 0..n {
                let inv = inv_of(self.scale[j]);
                for k0 in (0..k).step_by(CHUNK) {
                    let len = CHUNK.min(k - k0);
                    let col = &src[j * cs + k0..j * cs + k0 + len];
                    for (o, &v) in t[..len].iter_mut().zip(col) {
                        *o = quantize_weight(v * inv);
                    }
                    t[len..].fill(0);
                    self.corr[j] += t[..len].iter().map(|&v| v as i32).sum::<i32>();
                    for (qq, quad) in t[..padded_depth(len)].chunks_exact(4).enumerate() {
                        let base = at(k0 + 4 * qq, j);
                        self.data[base..base + 4].copy_from_slice(quad);
                    }
                }
            }
        }
        for j in 0..n {
            let amax = self.scale[j];
            if !amax.is_finite() {
                // Whatever the rounding made of NaN x 0: zero weights.
                (0..k).for_each(|kk| self.data[at(kk, j)] = 0);
                self.corr[j] = 0;
            }
            self.scale[j] = if amax.is_finite() {
                amax / WMAX
            } else {
                f32::NAN
            };
            self.corr[j] *= self.a_zero_point;
        }
    }

    /// A PyTorch `Linear` weight `w` of shape `[n, k]` (`y = x w^T + bias`).
    pub(crate) fn from_linear(w: &[f32], n: usize, k: usize, bias: Option<&[f32]>) -> Self {
        assert_eq!(
            w.len(),
            n * k,
            "linear weight has {} values, expected {n} x {k}",
            w.len()
        );
        Self::from_strided(w, k, n, 1, k, bias)
    }

    /// Columns `N`.
    pub(crate) fn n(&self) -> usize {
        self.n
    }

    /// Number of `QNR`-wide panels.
    fn panels(&self) -> usize {
        self.n.div_ceil(QNR)
    }

    /// The quantised weight `q[k][j]` (for tests).
    #[cfg(test)]
    pub(crate) fn quantized(&self, kk: usize, j: usize) -> i8 {
        let (p, jj) = (j / QNR, j % QNR);
        self.data[(p * self.kp / 4 + kk / 4) * 4 * QNR + jj * 4 + kk % 4]
    }
}

/// Activations quantised per row: `rows x kp` values `u = q + 128` (`kp` = padded
/// depth) and one scale per row. Only [`QRows::quantize_row`] writes them.
#[derive(Debug, Clone)]
pub(crate) struct QRows {
    k: usize,
    kp: usize,
    data: Vec<u8>,
    scale: Vec<f32>,
}

impl QRows {
    /// Room for `rows` rows of depth `k`, all zero.
    pub(crate) fn zeros(rows: usize, k: usize) -> Self {
        assert!(
            k <= MAX_DEPTH,
            "depth {k} > {MAX_DEPTH}: int32 could overflow"
        );
        let kp = padded_depth(k);
        Self {
            k,
            kp,
            data: vec![ZERO_POINT as u8; rows * kp],
            scale: vec![0.0; rows],
        }
    }

    /// Empty, with room for `rows` rows and `values` quantised values in all (see
    /// [`QRows::reshape`]).
    pub(crate) fn with_capacity(rows: usize, values: usize) -> Self {
        Self {
            k: 0,
            kp: 0,
            data: Vec::with_capacity(values),
            scale: Vec::with_capacity(rows),
        }
    }

    /// Re-shapes to `rows` rows of depth `k`, all zero, within the capacity this
    /// was built with (panics beyond it rather than allocating per frame).
    pub(crate) fn reshape(&mut self, rows: usize, k: usize) {
        assert!(
            k <= MAX_DEPTH,
            "depth {k} > {MAX_DEPTH}: int32 could overflow"
        );
        let kp = padded_depth(k);
        let n = rows.checked_mul(kp).expect("quantised rows overflow");
        assert!(
            n <= self.data.capacity() && rows <= self.scale.capacity(),
            "quantised scratch too small: {rows} x {kp}"
        );
        (self.k, self.kp) = (k, kp);
        self.data.clear();
        self.data.resize(n, ZERO_POINT as u8);
        self.scale.clear();
        self.scale.resize(rows, 0.0);
    }

    /// Rows held.
    pub(crate) fn rows(&self) -> usize {
        self.scale.len()
    }

    /// Quantises `src` (`k` values) into row `r`.
    pub(crate) fn quantize_row(&mut self, isa: Isa, r: usize, src: &[f32]) {
        let kp = self.kp;
        kernels::quantize_row(
            isa,
            &src[..self.k],
            &mut self.data[r * kp..(r + 1) * kp],
            &mut self.scale[r],
        );
    }

    /// Softmax of the scores `src` into row `r` as unsigned bytes with zero point 0
    /// (`kernels::softmax_quantize`; `src` is overwritten with the unnormalised
    /// exponentials): the left-hand operand of the product with a [`PackedQ`] made
    /// with zero point 0.
    pub(crate) fn softmax_row(&mut self, isa: Isa, r: usize, src: &mut [f32]) {
        let kp = self.kp;
        kernels::softmax_quantize(
            isa,
            &mut src[..self.k],
            &mut self.data[r * kp..(r + 1) * kp],
            &mut self.scale[r],
        );
    }

    /// A writer through which parallel tasks fill disjoint rows.
    pub(crate) fn writer(&mut self) -> QRowsWriter {
        QRowsWriter {
            k: self.k,
            kp: self.kp,
            rows: self.rows(),
            data: self.data.as_mut_ptr(),
            scale: self.scale.as_mut_ptr(),
        }
    }

    /// Rows `r0..` as a left-hand operand.
    pub(crate) fn rows_from(&self, r0: usize) -> QView<'_> {
        QView {
            kp: self.kp,
            data: &self.data[r0 * self.kp..],
            scale: &self.scale[r0..],
        }
    }
}

/// Raw access to a [`QRows`] for tasks that each quantise their own rows.
#[derive(Clone, Copy)]
pub(crate) struct QRowsWriter {
    k: usize,
    kp: usize,
    rows: usize,
    data: *mut u8,
    scale: *mut f32,
}

// SAFETY: only used to hand disjoint rows to parallel tasks (see `quantize_row`).
unsafe impl Send for QRowsWriter {}
// SAFETY: as above.
unsafe impl Sync for QRowsWriter {}

impl QRowsWriter {
    /// Quantises `src` (at least `k` values) into row `r`.
    ///
    /// # Safety
    /// The `QRows` this writer came from is alive and not otherwise borrowed, and no
    /// other task writes row `r` at the same time.
    pub(crate) unsafe fn quantize_row(&self, isa: Isa, r: usize, src: &[f32]) {
        assert!(r < self.rows, "row {r} of {}", self.rows);
        // SAFETY: row r is in bounds (checked) and this task's alone (the contract).
        let (q, s) = unsafe {
            (
                std::slice::from_raw_parts_mut(self.data.add(r * self.kp), self.kp),
                &mut *self.scale.add(r),
            )
        };
        kernels::quantize_row(isa, &src[..self.k], q, s);
    }
}

impl QRowsWriter {
    /// Rows `r0..r0 + m` as a left-hand operand.
    ///
    /// # Safety
    /// As [`QRowsWriter::quantize_row`], and no task writes these rows while the
    /// view is in use.
    pub(crate) unsafe fn view<'a>(&self, r0: usize, m: usize) -> QView<'a> {
        // Overflow-checked: a wrapped `r0 + m` would pass for any `r0`.
        assert!(
            r0.checked_add(m).is_some_and(|end| end <= self.rows),
            "rows {r0} + {m} of {}",
            self.rows
        );
        // SAFETY: rows r0..r0 + m lie within the `rows` rows of the buffers (checked,
        // so (r0 + m) kp <= their length does not overflow); not written meanwhile
        // (the contract).
        unsafe {
            QView {
                kp: self.kp,
                data: std::slice::from_raw_parts(self.data.add(r0 * self.kp), m * self.kp),
                scale: std::slice::from_raw_parts(self.scale.add(r0), m),
            }
        }
    }
}

/// Rows of a [`QRows`] from some row on: the left-hand operand of a product.
#[derive(Clone, Copy)]
pub(crate) struct QView<'a> {
    kp: usize,
    data: &'a [u8],
    scale: &'a [f32],
}

/// One int8 product: `C[m x n] (+)= act(dequant(A B) + bias)`.
#[derive(Clone, Copy)]
pub(crate) struct QMatMul<'a> {
    /// Rows of `A` and `C`.
    pub(crate) m: usize,
    /// Quantised left operand (its first `m` rows are used).
    pub(crate) a: QView<'a>,
    /// Quantised right operand.
    pub(crate) b: &'a PackedQ,
    /// Row stride of the output.
    pub(crate) ldc: usize,
    /// Add the result to the existing contents of `C` (a residual connection).
    pub(crate) accumulate: bool,
    /// Activation applied after the bias.
    pub(crate) act: Activation,
}

/// Microkernel: `MR` rows x one `QNR`-wide panel over `kp / 4` depth quads.
/// Arguments: quads, a, lda (bytes), b panel, c, ldc, the tile's epilogue values,
/// load_c, relu.
type QKernel = unsafe fn(usize, *const u8, usize, *const i8, *mut f32, usize, Epilogue, bool, bool);

/// Pointers to one tile's epilogue operands: `MR` row scales, and `QNR` column
/// scales, zero-point corrections and biases.
#[derive(Clone, Copy)]
struct Epilogue {
    sa: *const f32,
    sw: *const f32,
    corr: *const i32,
    bias: *const f32,
}

/// The int8 microkernel families (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Int8Kernels {
    /// Portable Rust, any CPU.
    Portable,
    /// AVX2: `vpmaddubsw` + `vpmaddwd` + `vpaddd` on 256-bit vectors.
    Avx2,
    /// AVX-VNNI: `vpdpbusd` on 256-bit vectors (VEX encoding).
    AvxVnni,
    /// AVX-512 VNNI: `vpdpbusd` on 512-bit vectors.
    Avx512Vnni,
}

impl Int8Kernels {
    /// Every family, from the least to the most capable.
    const ALL: [Int8Kernels; 4] = [
        Int8Kernels::Portable,
        Int8Kernels::Avx2,
        Int8Kernels::AvxVnni,
        Int8Kernels::Avx512Vnni,
    ];

    /// Whether this CPU runs the family at the instruction set `isa` allows.
    /// The `Isa` token proves its level's features; the VNNI extensions, which no
    /// level includes, are detected here.
    fn supported(self, isa: Isa) -> bool {
        match self {
            Int8Kernels::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Int8Kernels::Avx2 => isa.level() >= IsaLevel::Avx2,
            #[cfg(target_arch = "x86_64")]
            Int8Kernels::AvxVnni => {
                isa.level() >= IsaLevel::Avx2 && std::arch::is_x86_feature_detected!("avxvnni")
            }
            #[cfg(target_arch = "x86_64")]
            Int8Kernels::Avx512Vnni => {
                isa.level() >= IsaLevel::Avx512 && std::arch::is_x86_feature_detected!("avx512vnni")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => {
                let _ = isa;
                false
            }
        }
    }

    /// The best family this CPU runs at `isa` (what `--precision int8` uses).
    pub fn best(isa: Isa) -> Int8Kernels {
        Int8Kernels::ALL
            .into_iter()
            .rev()
            .find(|k| k.supported(isa))
            .unwrap_or(Int8Kernels::Portable)
    }
}

impl std::fmt::Display for Int8Kernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Int8Kernels::Portable => "portable",
            Int8Kernels::Avx2 => "avx2 (vpmaddubsw)",
            Int8Kernels::AvxVnni => "avx-vnni (vpdpbusd ymm)",
            Int8Kernels::Avx512Vnni => "avx512-vnni (vpdpbusd zmm)",
        })
    }
}

/// The int8 GEMM for one instruction set.
#[derive(Clone, Copy)]
pub(crate) struct QGemm {
    isa: Isa,
    family: Int8Kernels,
    mr: usize,
    kernels: [QKernel; 6],
}

impl std::fmt::Debug for QGemm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "QGemm({}, {}, {}x{QNR})", self.isa, self.family, self.mr)
    }
}

impl QGemm {
    /// The int8 GEMM for `isa` with the best kernels the CPU has; its kernels run
    /// only through this value, which is made only for a supported family.
    pub(crate) fn new(isa: Isa) -> Self {
        Self::with_kernels(isa, Int8Kernels::best(isa)).expect("the best family is supported")
    }

    /// The int8 GEMM with the kernels of `family`, if this CPU runs them at `isa`.
    pub(crate) fn with_kernels(isa: Isa, family: Int8Kernels) -> Option<Self> {
        if !family.supported(isa) {
            return None;
        }
        // SAFETY (of every later call through `kernels`): `supported` has just
        // checked the features each family's kernels are compiled with.
        let kernels: [QKernel; 6] = match family {
            #[cfg(target_arch = "x86_64")]
            Int8Kernels::Avx2 => tile_table!(x86::q256; 1, 2, 3, 4, 5, 6),
            #[cfg(target_arch = "x86_64")]
            Int8Kernels::AvxVnni => tile_table!(x86::q256vnni; 1, 2, 3, 4, 5, 6),
            #[cfg(target_arch = "x86_64")]
            Int8Kernels::Avx512Vnni => tile_table!(x86::q512vnni; 1, 2, 3, 4, 5, 6),
            _ => tile_table!(qscalar; 1, 2, 3, 4, 4, 4),
        };
        let mr = if family == Int8Kernels::Portable {
            4
        } else {
            6
        };
        Some(Self {
            isa,
            family,
            mr,
            kernels,
        })
    }

    /// Every kernel family this CPU runs, at every instruction set it has (the
    /// tests' list).
    #[cfg(test)]
    pub(crate) fn all_supported() -> Vec<Self> {
        let mut v = Vec::new();
        for isa in Isa::all_supported() {
            for family in Int8Kernels::ALL {
                if let Some(g) = Self::with_kernels(isa, family) {
                    v.push(g);
                }
            }
        }
        v
    }

    /// The kernel family in use.
    pub(crate) fn family(&self) -> Int8Kernels {
        self.family
    }

    /// The bounds every kernel call relies on.
    fn check(&self, mm: &QMatMul<'_>, c_len: usize) {
        assert_eq!(mm.a.kp, mm.b.kp, "operand depths differ");
        assert!(mm.ldc >= mm.b.n, "ldc {} < n {}", mm.ldc, mm.b.n);
        if let Activation::SwiGlu { hidden } = mm.act {
            assert_eq!(mm.b.n, 2 * hidden, "SwiGLU needs n = 2 x hidden");
        }
        if mm.m == 0 {
            return;
        }
        assert!(mm.a.scale.len() >= mm.m, "A has too few rows");
        assert!(
            rows_span(mm.m, mm.a.kp, mm.a.kp).is_some_and(|n| mm.a.data.len() >= n),
            "A too short"
        );
        assert!(
            rows_span(mm.m, mm.ldc, mm.b.n).is_some_and(|n| c_len >= n),
            "C too short"
        );
    }

    /// `C = ...` on one thread.
    #[cfg(test)]
    pub(crate) fn run(&self, mm: &QMatMul<'_>, c: &mut [f32]) {
        self.check(mm, c.len());
        // SAFETY: bounds checked above; the whole output is ours.
        unsafe { self.run_rows(mm, c.as_mut_ptr(), 0..mm.m) }
    }

    /// `C = ...` on one thread, writing through a raw pointer (a parallel task's
    /// own block of a shared output).
    ///
    /// # Safety
    /// `c` must be valid for writes of rows `0..m` x columns `0..n` at stride `ldc`,
    /// and no one else may access that block meanwhile.
    pub(crate) unsafe fn run_ptr(&self, mm: &QMatMul<'_>, c: *mut f32) {
        self.check(mm, usize::MAX);
        // SAFETY: the caller vouches for the output block; `check` bounded A.
        unsafe { self.run_rows(mm, c, 0..mm.m) }
    }

    /// `C = ...` split by rows over the pool's threads; each task then calls
    /// `after(rows, c)` on its finished rows (a fused LayerNorm or quantisation of
    /// the next product's input). `c` must be exactly the `m x ldc` output.
    pub(crate) fn run_par_rows<F>(&self, mm: &QMatMul<'_>, c: &mut [f32], pool: &Workers, after: F)
    where
        F: Fn(std::ops::Range<usize>, &mut [f32]) + Sync,
    {
        self.check(mm, c.len());
        let tiles = mm.m.div_ceil(self.mr);
        let threads = pool.threads().min(tiles.max(1));
        let cp = SendPtr(c.as_mut_ptr());
        let (clen, ldc) = (c.len(), mm.ldc);
        pool.run(threads, |t, _| {
            let r = split(tiles, threads, t, 1);
            let rows = (r.start * self.mr).min(mm.m)..(r.end * self.mr).min(mm.m);
            if rows.is_empty() {
                return;
            }
            // SAFETY: tasks own disjoint row ranges of C (checked to fit).
            unsafe { self.run_rows(mm, cp.get(), rows.clone()) };
            let lo = rows.start * ldc;
            let hi = (rows.end * ldc).min(clen);
            // SAFETY: the row range is this task's alone.
            let mine = unsafe { std::slice::from_raw_parts_mut(cp.get().add(lo), hi - lo) };
            after(rows, mine);
        });
    }

    /// # Safety
    /// `c` must be valid for rows `rows` of the output (checked by the callers), and
    /// no one else may access them meanwhile.
    unsafe fn run_rows(&self, mm: &QMatMul<'_>, c: *mut f32, rows: std::ops::Range<usize>) {
        // SAFETY: the caller vouches for C's rows; `check` bounded A's rows and
        // depth; B's panels, scales and bias are its own (whole panels); the kernels
        // are this QGemm's, whose token proves the CPU runs them.
        unsafe {
            let (b, kp, mr) = (mm.b, mm.b.kp, self.mr);
            let relu = mm.act == Activation::Relu;
            let mut tmp = [0f32; 8 * QNR];
            for p in 0..b.panels() {
                let j0 = p * QNR;
                let w = QNR.min(b.n - j0);
                let bp = b.data.as_ptr().add(p * kp * QNR);
                let mut r = rows.start;
                while r < rows.end {
                    let h = mr.min(rows.end - r);
                    let kern = self.kernels[h - 1];
                    let ap = mm.a.data.as_ptr().add(r * kp);
                    let ep = Epilogue {
                        sa: mm.a.scale.as_ptr().add(r),
                        sw: b.scale.as_ptr().add(j0),
                        corr: b.corr.as_ptr().add(j0),
                        bias: b.bias.as_ptr().add(j0),
                    };
                    let cp = c.add(r * mm.ldc + j0);
                    let acc = mm.accumulate;
                    if w == QNR {
                        kern(kp / 4, ap, kp, bp, cp, mm.ldc, ep, acc, relu);
                    } else {
                        if mm.accumulate {
                            for i in 0..h {
                                for j in 0..w {
                                    tmp[i * QNR + j] = *cp.add(i * mm.ldc + j);
                                }
                            }
                        }
                        kern(kp / 4, ap, kp, bp, tmp.as_mut_ptr(), QNR, ep, acc, relu);
                        for i in 0..h {
                            for j in 0..w {
                                *cp.add(i * mm.ldc + j) = tmp[i * QNR + j];
                            }
                        }
                    }
                    match mm.act {
                        Activation::Gelu => kernels::gelu_rows(self.isa, cp, h, mm.ldc, w),
                        Activation::SwiGlu { hidden } if j0 + w > hidden => {
                            // Value columns max(j0, hidden)..j0 + w of these rows; their
                            // gates (hidden columns to the left) are final: panels are
                            // finished in increasing order on this thread.
                            let lo = j0.max(hidden);
                            kernels::swiglu_rows(
                                self.isa,
                                c.add(r * mm.ldc),
                                h,
                                mm.ldc,
                                lo - hidden,
                                lo,
                                j0 + w - lo,
                            );
                        }
                        _ => {}
                    }
                    r += h;
                }
            }
        }
    }
}

/// The epilogue every kernel applies to one accumulator (the definition the SIMD
/// kernels reproduce lane by lane): `acc` is `sum u q`, `corr` the zero point's share.
#[inline(always)]
fn dequant(acc: i32, corr: i32, sa: f32, sw: f32, bias: f32) -> f32 {
    ((acc - corr) as f32).mul_add(sa * sw, bias)
}

/// Portable microkernel (`QNR` columns).
///
/// # Safety
/// Pointers valid for an `MR x QNR` tile of `C`, `MR` rows of `A` over `quads`
/// quads at stride `lda`, a panel of `B` over as many quads, and the epilogue's
/// `MR` + 3 x `QNR` values.
#[allow(clippy::too_many_arguments)]
unsafe fn qscalar<const MR: usize>(
    quads: usize,
    a: *const u8,
    lda: usize,
    b: *const i8,
    c: *mut f32,
    ldc: usize,
    ep: Epilogue,
    load_c: bool,
    relu: bool,
) {
    // SAFETY: the caller's contract.
    unsafe {
        let mut acc = [[0i32; QNR]; MR];
        for p in 0..quads {
            let bq = std::slice::from_raw_parts(b.add(p * 4 * QNR), 4 * QNR);
            for (i, row) in acc.iter_mut().enumerate() {
                let aq = std::slice::from_raw_parts(a.add(i * lda + 4 * p), 4);
                for (j, v) in row.iter_mut().enumerate() {
                    for t in 0..4 {
                        *v += aq[t] as i32 * bq[4 * j + t] as i32;
                    }
                }
            }
        }
        for (i, row) in acc.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                let mut x = dequant(
                    v,
                    *ep.corr.add(j),
                    *ep.sa.add(i),
                    *ep.sw.add(j),
                    *ep.bias.add(j),
                );
                if load_c {
                    x += *c.add(i * ldc + j);
                }
                if relu && x < 0.0 {
                    x = 0.0;
                }
                *c.add(i * ldc + j) = x;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Epilogue, QNR};
    use std::arch::x86_64::*;

    /// AVX2 microkernel: `MR` (<= 6) rows x 16 columns, 2 x MR `i32` accumulators.
    /// Per depth quad: two loads of `B`, and per accumulator `vpmaddubsw` (the row's
    /// broadcast quad of unsigned activations against 8 columns x 4 signed weights,
    /// pairs into `i16`, exact: see the module docs), `vpmaddwd` against ones (quads
    /// into `i32`) and `vpaddd`. Epilogue as [`super::dequant`].
    ///
    /// # Safety
    /// CPU has AVX2 and FMA; pointers valid as for [`super::qscalar`].
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn q256<const MR: usize>(
        quads: usize,
        a: *const u8,
        lda: usize,
        b: *const i8,
        c: *mut f32,
        ldc: usize,
        ep: Epilogue,
        load_c: bool,
        relu: bool,
    ) {
        // SAFETY: the caller's contract: MR rows of A over `quads` quads, a 16-wide
        // panel of B, an MR x 16 tile of C and the epilogue's values.
        unsafe {
            let mut c0 = [_mm256_setzero_si256(); MR];
            let mut c1 = [_mm256_setzero_si256(); MR];
            let ones = _mm256_set1_epi16(1);
            let mut bp = b;
            let mut ap = a;
            for _ in 0..quads {
                let b0 = _mm256_loadu_si256(bp as *const __m256i);
                let b1 = _mm256_loadu_si256(bp.add(32) as *const __m256i);
                for i in 0..MR {
                    let av = _mm256_set1_epi32((ap.add(i * lda) as *const i32).read_unaligned());
                    let p0 = _mm256_madd_epi16(_mm256_maddubs_epi16(av, b0), ones);
                    c0[i] = _mm256_add_epi32(c0[i], p0);
                    let p1 = _mm256_madd_epi16(_mm256_maddubs_epi16(av, b1), ones);
                    c1[i] = _mm256_add_epi32(c1[i], p1);
                }
                bp = bp.add(4 * QNR);
                ap = ap.add(4);
            }
            store256(&c0, &c1, c, ldc, ep, load_c, relu);
        }
    }

    /// The epilogue of the 256-bit kernels ([`super::dequant`] lane by lane) on
    /// accumulators `c0` (columns 0..8) and `c1` (8..16) of `MR` rows.
    ///
    /// # Safety
    /// CPU has AVX2 and FMA; `c` valid for an `MR x 16` tile at stride `ldc`, `ep`
    /// for `MR` row scales and 16 column values.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn store256<const MR: usize>(
        c0: &[__m256i; MR],
        c1: &[__m256i; MR],
        c: *mut f32,
        ldc: usize,
        ep: Epilogue,
        load_c: bool,
        relu: bool,
    ) {
        // SAFETY: the caller's contract.
        unsafe {
            let (w0, w1) = (_mm256_loadu_ps(ep.sw), _mm256_loadu_ps(ep.sw.add(8)));
            let (o0, o1) = (_mm256_loadu_ps(ep.bias), _mm256_loadu_ps(ep.bias.add(8)));
            let k0 = _mm256_loadu_si256(ep.corr as *const __m256i);
            let k1 = _mm256_loadu_si256(ep.corr.add(8) as *const __m256i);
            let z = _mm256_setzero_ps();
            for i in 0..MR {
                let s = _mm256_set1_ps(*ep.sa.add(i));
                let a0 = _mm256_cvtepi32_ps(_mm256_sub_epi32(c0[i], k0));
                let a1 = _mm256_cvtepi32_ps(_mm256_sub_epi32(c1[i], k1));
                let mut f0 = _mm256_fmadd_ps(a0, _mm256_mul_ps(s, w0), o0);
                let mut f1 = _mm256_fmadd_ps(a1, _mm256_mul_ps(s, w1), o1);
                let cp = c.add(i * ldc);
                if load_c {
                    f0 = _mm256_add_ps(f0, _mm256_loadu_ps(cp));
                    f1 = _mm256_add_ps(f1, _mm256_loadu_ps(cp.add(8)));
                }
                if relu {
                    f0 = _mm256_max_ps(f0, z);
                    f1 = _mm256_max_ps(f1, z);
                }
                _mm256_storeu_ps(cp, f0);
                _mm256_storeu_ps(cp.add(8), f1);
            }
        }
    }

    /// AVX-VNNI microkernel: as [`q256`] with `vpdpbusd ymm` (one instruction per
    /// accumulator and quad, no saturating intermediate).
    ///
    /// # Safety
    /// CPU has AVX2, FMA and AVX-VNNI; pointers valid as for [`super::qscalar`].
    #[target_feature(enable = "avx2,fma,avxvnni")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn q256vnni<const MR: usize>(
        quads: usize,
        a: *const u8,
        lda: usize,
        b: *const i8,
        c: *mut f32,
        ldc: usize,
        ep: Epilogue,
        load_c: bool,
        relu: bool,
    ) {
        // SAFETY: the caller's contract, as for `q256`.
        unsafe {
            let mut c0 = [_mm256_setzero_si256(); MR];
            let mut c1 = [_mm256_setzero_si256(); MR];
            let mut bp = b;
            let mut ap = a;
            for _ in 0..quads {
                let b0 = _mm256_loadu_si256(bp as *const __m256i);
                let b1 = _mm256_loadu_si256(bp.add(32) as *const __m256i);
                for i in 0..MR {
                    let av = _mm256_set1_epi32((ap.add(i * lda) as *const i32).read_unaligned());
                    c0[i] = _mm256_dpbusd_avx_epi32(c0[i], av, b0);
                    c1[i] = _mm256_dpbusd_avx_epi32(c1[i], av, b1);
                }
                bp = bp.add(4 * QNR);
                ap = ap.add(4);
            }
            store256(&c0, &c1, c, ldc, ep, load_c, relu);
        }
    }

    /// AVX-512 VNNI microkernel: `MR` rows x 16 columns, one 512-bit load of `B`
    /// per quad (the whole panel quad) and one `vpdpbusd zmm` per row; even and
    /// odd quads go to separate accumulators (2 x MR chains), summed before the
    /// epilogue (integer addition: the same `acc`).
    ///
    /// # Safety
    /// CPU has AVX-512F, AVX-512 VNNI, AVX2 and FMA; pointers valid as for
    /// [`super::qscalar`].
    #[target_feature(enable = "avx512f,avx512vnni,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn q512vnni<const MR: usize>(
        quads: usize,
        a: *const u8,
        lda: usize,
        b: *const i8,
        c: *mut f32,
        ldc: usize,
        ep: Epilogue,
        load_c: bool,
        relu: bool,
    ) {
        // SAFETY: the caller's contract: MR rows of A over `quads` quads, a 16-wide
        // panel of B (64 bytes per quad), an MR x 16 tile of C, the epilogue's values.
        unsafe {
            let mut e = [_mm512_setzero_si512(); MR];
            let mut o = [_mm512_setzero_si512(); MR];
            let quad = |row: *const u8| _mm512_set1_epi32((row as *const i32).read_unaligned());
            let (mut bp, mut ap) = (b, a);
            for _ in 0..quads / 2 {
                let b0 = _mm512_loadu_si512(bp as *const __m512i);
                let b1 = _mm512_loadu_si512(bp.add(4 * QNR) as *const __m512i);
                for i in 0..MR {
                    let row = ap.add(i * lda);
                    e[i] = _mm512_dpbusd_epi32(e[i], quad(row), b0);
                    o[i] = _mm512_dpbusd_epi32(o[i], quad(row.add(4)), b1);
                }
                bp = bp.add(8 * QNR);
                ap = ap.add(8);
            }
            if quads % 2 == 1 {
                let b0 = _mm512_loadu_si512(bp as *const __m512i);
                for (i, ei) in e.iter_mut().enumerate() {
                    *ei = _mm512_dpbusd_epi32(*ei, quad(ap.add(i * lda)), b0);
                }
            }
            let w = _mm512_loadu_ps(ep.sw);
            let bias = _mm512_loadu_ps(ep.bias);
            let k = _mm512_loadu_si512(ep.corr as *const __m512i);
            let z = _mm512_setzero_ps();
            for i in 0..MR {
                let s = _mm512_set1_ps(*ep.sa.add(i));
                let acc = _mm512_add_epi32(e[i], o[i]);
                let af = _mm512_cvtepi32_ps(_mm512_sub_epi32(acc, k));
                let mut f = _mm512_fmadd_ps(af, _mm512_mul_ps(s, w), bias);
                let cp = c.add(i * ldc);
                if load_c {
                    f = _mm512_add_ps(f, _mm512_loadu_ps(cp));
                }
                if relu {
                    f = _mm512_max_ps(f, z);
                }
                _mm512_storeu_ps(cp, f);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    }

    /// The definition: quantise, integer dot products, the documented epilogue.
    fn reference(
        a: &[f32],
        m: usize,
        k: usize,
        b: &PackedQ,
        acc: Option<&[f32]>,
        ldc: usize,
    ) -> Vec<f32> {
        let mut q = QRows::zeros(m, k);
        for r in 0..m {
            q.quantize_row(Isa::scalar(), r, &a[r * k..(r + 1) * k]);
        }
        let n = b.n();
        let mut c = acc.map_or_else(|| vec![0f32; m * ldc], |v| v.to_vec());
        for i in 0..m {
            for j in 0..n {
                let mut s = 0i32;
                let mut wsum = 0i32;
                for kk in 0..k {
                    let qa = q.data[i * q.kp + kk] as i32;
                    let qb = b.quantized(kk, j) as i32;
                    s += qa * qb;
                    wsum += qb;
                }
                let v = dequant(s, 128 * wsum, q.scale[i], b.scale[j], b.bias[j]);
                c[i * ldc + j] = if acc.is_some() { v + c[i * ldc + j] } else { v };
            }
        }
        c
    }

    /// `QRowsWriter::view` bounds its rows itself (its contract covers aliasing
    /// only): a row range past the buffer, including one whose end `r0 + m` wraps
    /// around, is refused with a panic instead of becoming slices out of bounds.
    #[test]
    fn writer_views_past_the_rows_are_refused() {
        let mut q = QRows::zeros(4, 8);
        let w = q.writer();
        for (r0, m) in [(usize::MAX, 2usize), (3, 2), (5, 0)] {
            // SAFETY: `q` is alive and not otherwise borrowed, and nothing writes it.
            let r = std::panic::catch_unwind(|| unsafe { w.view(r0, m) }.scale.len());
            assert!(r.is_err(), "rows {r0} + {m} of 4 accepted");
        }
        // SAFETY: as above.
        assert_eq!(unsafe { w.view(1, 3) }.scale.len(), 3);
    }

    #[test]
    fn every_isa_computes_the_defined_integer_product_exactly() {
        let pool = Workers::new(2).unwrap();
        let families: Vec<Int8Kernels> =
            QGemm::all_supported().iter().map(|g| g.family()).collect();
        assert!(families.contains(&Int8Kernels::Portable));
        assert_eq!(
            QGemm::new(Isa::detect_hardware()).family(),
            Int8Kernels::best(Isa::detect_hardware())
        );
        for g in QGemm::all_supported() {
            let isa = g.isa;
            // Odd depth (padding), even and odd quad counts, partial panels, every
            // row-tile height.
            for &(m, k, n) in &[
                (1, 1, 1),
                (7, 5, 17),
                (13, 64, 32),
                (20, 193, 50),
                (6, 768, 16),
            ] {
                let mut seed = (m * 1000 + k * 10 + n) as u64;
                let a: Vec<f32> = (0..m * k).map(|_| lcg(&mut seed) * 4.0).collect();
                let w: Vec<f32> = (0..n * k).map(|_| lcg(&mut seed)).collect();
                let bias: Vec<f32> = (0..n).map(|_| lcg(&mut seed)).collect();
                let b = PackedQ::from_linear(&w, n, k, Some(&bias));
                let mut q = QRows::zeros(m, k);
                for r in 0..m {
                    q.quantize_row(isa, r, &a[r * k..(r + 1) * k]);
                }
                let ldc = n + 3;
                let old: Vec<f32> = (0..m * ldc).map(|_| lcg(&mut seed)).collect();
                for accumulate in [false, true] {
                    let mm = QMatMul {
                        m,
                        a: q.rows_from(0),
                        b: &b,
                        ldc,
                        accumulate,
                        act: Activation::None,
                    };
                    let want = reference(&a, m, k, &b, accumulate.then_some(&old[..]), ldc);
                    let mut c = if accumulate {
                        old.clone()
                    } else {
                        vec![0f32; m * ldc]
                    };
                    g.run_par_rows(&mm, &mut c, &pool, |_, _| {});
                    for i in 0..m {
                        for j in 0..n {
                            assert_eq!(
                                c[i * ldc + j].to_bits(),
                                want[i * ldc + j].to_bits(),
                                "{g:?} m{m} k{k} n{n} acc {accumulate} at ({i}, {j})"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn quantised_product_is_close_to_the_float_product() {
        // Per-row / per-column symmetric scales: each product's error is bounded by
        // about (|a| max / 127) * (|w| max / 127) * K / 4 (two half-step rounding
        // errors per term, uncorrelated); check a loose multiple of the typical error.
        let (m, k, n) = (16, 192, 40);
        let mut seed = 7u64;
        let a: Vec<f32> = (0..m * k).map(|_| lcg(&mut seed) * 2.0).collect();
        let w: Vec<f32> = (0..n * k).map(|_| lcg(&mut seed) * 0.2).collect();
        let b = PackedQ::from_linear(&w, n, k, None);
        let mut q = QRows::zeros(m, k);
        for r in 0..m {
            q.quantize_row(Isa::detect(), r, &a[r * k..(r + 1) * k]);
        }
        let mut c = vec![0f32; m * n];
        let mm = QMatMul {
            m,
            a: q.rows_from(0),
            b: &b,
            ldc: n,
            accumulate: false,
            act: Activation::None,
        };
        QGemm::new(Isa::detect()).run(&mm, &mut c);
        let mut worst = 0f32;
        let mut scale = 0f32;
        for i in 0..m {
            for j in 0..n {
                let exact: f32 = (0..k).map(|kk| a[i * k + kk] * w[j * k + kk]).sum();
                worst = worst.max((c[i * n + j] - exact).abs());
                scale = scale.max(exact.abs());
            }
        }
        assert!(
            worst < 0.02 * scale,
            "int8 error {worst} against outputs up to {scale}"
        );
        assert!(
            worst > 0.0,
            "a quantised product cannot be exact on random data"
        );
    }

    #[test]
    fn both_packing_orders_quantise_per_column_as_defined() {
        // Rows contiguous (attention's V, per frame) and columns contiguous (a Linear
        // weight, at load) of the same K x N operand: the same bytes, column sums and
        // scales, and those of the definition; widths across QNR and CHUNK tails, odd
        // depths, and a NaN and an infinite column.
        for &(k, n) in &[(1, 1), (5, 7), (13, 16), (8, 50), (320, 64), (9, 130)] {
            let mut seed = (k * 977 + n) as u64;
            let mut b: Vec<f32> = (0..k * n).map(|_| lcg(&mut seed) * 3.0).collect();
            if n > 5 {
                b[(k / 2) * n + 3] = f32::NAN;
                b[(k - 1) * n + 5] = f32::INFINITY;
            }
            // Columns contiguous: bt[j][kk].
            let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            let by_cols = PackedQ::from_strided(&bt, k, n, 1, k, None);
            for isa in Isa::all_supported() {
                let mut by_rows = PackedQ::zeros(k, n, ZERO_POINT);
                by_rows.refill(isa, &b, n, 1);
                assert_eq!(by_rows.data, by_cols.data, "{isa} k{k} n{n} bytes");
                assert_eq!(by_rows.corr, by_cols.corr, "{isa} k{k} n{n} sums");
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&by_rows.scale), bits(&by_cols.scale), "{isa} scales");
            }
            for j in 0..n {
                let col: Vec<f32> = (0..k).map(|kk| b[kk * n + j]).collect();
                let amax = col.iter().fold(0f32, |m, v| m.max(v.abs()));
                let finite = col.iter().all(|v| v.is_finite());
                let mut sum = 0i32;
                for (kk, &v) in col.iter().enumerate() {
                    let want = if finite && amax > 0.0 {
                        quantize_weight(v * (WMAX / amax))
                    } else {
                        0
                    };
                    assert_eq!(by_cols.quantized(kk, j), want, "k{k} n{n} ({kk}, {j})");
                    sum += want as i32;
                }
                assert_eq!(by_cols.corr[j], ZERO_POINT * sum, "k{k} n{n} column {j}");
                if finite {
                    assert_eq!(by_cols.scale[j], amax / WMAX);
                } else {
                    assert!(by_cols.scale[j].is_nan(), "k{k} n{n} column {j}");
                }
            }
        }
    }

    #[test]
    fn quantisers_keep_values_in_range_and_propagate_non_finite_inputs() {
        let isa = Isa::detect();
        let mut q = QRows::zeros(3, 5);
        q.quantize_row(isa, 0, &[0.0; 5]);
        assert_eq!(q.scale[0], 0.0);
        q.quantize_row(isa, 1, &[1.0, -2.0, 0.5, 2.0, -0.001]);
        // u = q + 128 for q = 64, -127, 32, 127, 0; depth padded to 8 with zeros.
        assert_eq!(&q.data[8..16], &[192, 1, 160, 255, 128, 128, 128, 128]);
        q.quantize_row(isa, 2, &[1.0, f32::NAN, 0.5, 2.0, 0.0]);
        assert!(q.scale[2].is_nan());
        let b = PackedQ::from_linear(&[1.0, f32::INFINITY, 0.0, 0.0], 2, 2, None);
        assert!(b.scale[0].is_nan());
        assert_eq!(b.scale[1], 0.0);
    }
}
