//! Matrix multiplication with the right-hand operand packed once at load time.
//!
//! # Why a hand-written GEMM and not the `gemm` crate
//!
//! The `gemm` crate (0.19) is as fast as MKL on large products, but every call
//! packs both operands again and heap-allocates bookkeeping (`vec![false; mc / MR]`
//! per call and per thread in `gemm-common`), so a forward pass built on it
//! allocates ~100 times per frame, and it cannot use weights packed in advance.
//! At this network's shapes (M = 320 or 256 rows, K = 64..2304, N = 32..768) the
//! weights are re-read every frame either way, so packing them once, in the
//! microkernel's own panel layout, removes a copy of every weight per frame and all
//! per-call allocation; the measured comparison is in `engine::bench` and the
//! README's performance section. The microkernels are the classic register-blocked
//! outer-product form (AVX-512: 8 rows x 32 columns, 16 accumulators; AVX2:
//! 6 x 16, 12 accumulators), with the bias, ReLU and residual add done on the
//! accumulators before the single store (a fused epilogue `gemm` has no hook for).
//!
//! While a panel is in use, the microkernel prefetches the next one (the next
//! panel, the next depth chunk, or the caller's next operand), a quarter of a line
//! per depth step: where a product has few row tiles (the head's Winograd GEMMs have
//! 64 rows) each weight is used only a few times, and without it the kernel stalled
//! on the L3 for every panel (97 against 158 GFLOP/s on conv1's shape, 1 thread).
//!
//! Layout: `B` is logically `K x N`; it is stored as `ceil(N / NR)` panels, each
//! `K x NR` row-major, zero-padded past `N`. `A` (activations) is read in place,
//! row-major with any row stride; `C` likewise.

use super::kernels;
use super::pool::Workers;
use crate::isa::{Isa, IsaLevel};

/// Depth of one pass over a panel on AVX-512: a `KC x NR` slice of `B` (32 KiB at
/// NR = 32) stays in L1 while every row tile of `A` streams past it (tuned on
/// Sapphire Rapids).
const KC_AVX512: usize = 256;
/// The same on AVX2 (NR = 16) and the portable kernel: deep enough that no product
/// of the network is split in depth (its largest depth is 768: fc2, the patch
/// embedding, the head's Winograd conv2). Splitting loses here: on the Zen 3 host,
/// 1 thread, KC = 256 / 384 / 768 gave fc2 (320x192x768) 85-90 / 92 / 96 GFLOP/s
/// and head conv2 as im2col (256x128x2304, KC = 256 / 768 / 2304) 93 / 96 / 99 of a
/// 103 GFLOP/s peak: the weight panel streams from L2 with the kernel's prefetch,
/// and every extra pass reloads and restores C.
const KC_AVX2: usize = 1024;

/// A right-hand GEMM operand (`K x N`) in the microkernel's panel layout, with an
/// optional per-column bias.
#[derive(Debug, Clone)]
pub(crate) struct PackedB {
    isa: Isa,
    k: usize,
    n: usize,
    nr: usize,
    data: Vec<f32>,
    bias: Option<Vec<f32>>,
}

impl PackedB {
    /// A zero operand of shape `k x n` for `isa`'s panel width, to be filled by
    /// [`PackedB::pack_strided`] (per-frame packing of activations, e.g. K^T and V).
    pub(crate) fn zeros(isa: Isa, k: usize, n: usize) -> Self {
        let nr = isa.panel_width();
        let panels = n.div_ceil(nr);
        // The kernels read whole `k x nr` panels from `data` (`panel_ptr`): its length
        // must be exactly this product, overflow-checked.
        let len = checked_product(&[panels, k, nr]);
        Self {
            isa,
            k,
            n,
            nr,
            data: vec![0.0; len.expect("packed operand size overflows")],
            bias: None,
        }
    }

    /// Packs `B[kk][j] = src[kk * rs + j * cs]` for a `k x n` operand.
    pub(crate) fn from_strided(
        isa: Isa,
        src: &[f32],
        k: usize,
        n: usize,
        rs: usize,
        cs: usize,
    ) -> Self {
        let mut p = Self::zeros(isa, k, n);
        p.pack_strided(src, rs, cs);
        p
    }

    /// Packs a PyTorch `Linear` / flattened conv weight `w` of shape `[n, k]`
    /// (`y = x w^T + bias`), i.e. `B = w^T`.
    pub(crate) fn from_linear(
        isa: Isa,
        w: &[f32],
        n: usize,
        k: usize,
        bias: Option<&[f32]>,
    ) -> Self {
        assert_eq!(
            w.len(),
            n * k,
            "linear weight has {} values, expected {n} x {k}",
            w.len()
        );
        let mut p = Self::from_strided(isa, w, k, n, 1, k);
        if let Some(b) = bias {
            p.set_bias(b);
        }
        p
    }

    /// Sets the per-column bias (`n` values).
    pub(crate) fn set_bias(&mut self, bias: &[f32]) {
        assert_eq!(bias.len(), self.n, "bias length");
        let mut b = vec![0.0; self.panels() * self.nr];
        b[..self.n].copy_from_slice(bias);
        self.bias = Some(b);
    }

    /// Re-packs the whole operand from `src` (`B[kk][j] = src[kk * rs + j * cs]`);
    /// allocation-free, used per frame.
    pub(crate) fn pack_strided(&mut self, src: &[f32], rs: usize, cs: usize) {
        let (k, n, nr) = (self.k, self.n, self.nr);
        if k == 0 || n == 0 {
            return;
        }
        assert_strided_fits(src.len(), k, n, rs, cs);
        // The in-register transpose for K^T (`rs == 1`) and its block side: 16 x 16 on
        // AVX-512, 8 x 8 on AVX2.
        #[cfg(target_arch = "x86_64")]
        let transpose: Option<(usize, x86::Transpose)> = match self.isa.level() {
            IsaLevel::Avx512 if rs == 1 => Some((16, x86::transpose16)),
            IsaLevel::Avx2 if rs == 1 => Some((8, x86::transpose8)),
            _ => None,
        };
        for p in 0..self.panels() {
            let j0 = p * nr;
            let w = nr.min(n - j0);
            let panel = &mut self.data[p * k * nr..(p + 1) * k * nr];
            if cs == 1 {
                for kk in 0..k {
                    let s = kk * rs + j0;
                    let (dst, from) = (&mut panel[kk * nr..kk * nr + w], &src[s..s + w]);
                    // A copy of a known 32 or 16 values is a few vector moves; one of
                    // a run-time length is a `memmove` call (per row of V, every block).
                    match w {
                        32 => copy_fixed::<32>(dst, from),
                        16 => copy_fixed::<16>(dst, from),
                        _ => dst.copy_from_slice(from),
                    }
                }
            } else {
                // Rows 0..kb x columns 0..jb by in-register transposes (K^T), the
                // rest element by element.
                #[allow(unused_mut)]
                let (mut kb, mut jb) = (0, 0);
                #[cfg(target_arch = "x86_64")]
                if let Some((tb, tr)) = transpose {
                    (kb, jb) = (k / tb * tb, w / tb * tb);
                    for k0 in (0..kb).step_by(tb) {
                        for jj in (0..jb).step_by(tb) {
                            let (from, to) = ((j0 + jj) * cs + k0, k0 * nr + jj);
                            // SAFETY: the block reads rows j0 + jj.. j0 + jj + tb - 1 (< n)
                            // of `src` at stride cs, values k0..k0 + tb (<= k) each: with
                            // rs == 1 all lie within `src` (its last index was checked
                            // above); it writes depth rows k0..k0 + tb (<= k) of this
                            // panel, columns jj..jj + tb (<= w <= nr). `tr` is the
                            // transpose picked for the token's level, which proves the
                            // CPU has its features (AVX-512F for tb = 16, AVX2 for 8).
                            unsafe {
                                tr(src.as_ptr().add(from), cs, panel.as_mut_ptr().add(to), nr)
                            };
                        }
                    }
                }
                for kk in 0..k {
                    let from = if kk < kb { jb } else { 0 };
                    let row = &mut panel[kk * nr..kk * nr + w];
                    for (j, d) in row.iter_mut().enumerate().skip(from) {
                        *d = src[kk * rs + (j0 + j) * cs];
                    }
                }
            }
        }
    }

    /// Columns `N`.
    pub(crate) fn n(&self) -> usize {
        self.n
    }

    /// Number of `NR`-wide panels.
    pub(crate) fn panels(&self) -> usize {
        self.n.div_ceil(self.nr)
    }

    fn panel_ptr(&self, p: usize, k0: usize) -> *const f32 {
        self.data[p * self.k * self.nr + k0 * self.nr..].as_ptr()
    }
}

/// What happens to a product tile before it is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Activation {
    /// `C = A B + bias`.
    None,
    /// `C = max(A B + bias, 0)`.
    Relu,
    /// `C = gelu(A B + bias)` with exact (erf) GELU.
    Gelu,
    /// SwiGLU on a product of `n = 2 hidden` columns (gate `[0, hidden)`, value
    /// `[hidden, 2 hidden)`): when a tile of value columns is stored, its gate
    /// columns (stored before it: columns are finished in increasing order on one
    /// thread) become `silu(gate) * value`. The result is `C[.., 0..hidden]`, read
    /// with row stride `ldc` by the next product; the value columns are scratch.
    SwiGlu {
        /// Columns per half.
        hidden: usize,
    },
}

/// One GEMM call's operands: `C[m x n] (+)= act(A[m x k] B + bias)`.
#[derive(Clone, Copy)]
pub(crate) struct MatMul<'a> {
    /// Rows of `A` and `C`.
    pub(crate) m: usize,
    /// Left operand, row-major with row stride `lda` (at least `(m-1)*lda + k` values).
    pub(crate) a: &'a [f32],
    /// Row stride of `a`.
    pub(crate) lda: usize,
    /// Packed right operand.
    pub(crate) b: &'a PackedB,
    /// Row stride of the output.
    pub(crate) ldc: usize,
    /// Add the product to the existing contents of `C` (a residual connection).
    pub(crate) accumulate: bool,
    /// Activation applied after the bias.
    pub(crate) act: Activation,
}

/// Microkernel: `MR` rows x one full `NR`-wide panel over depth `k`.
/// Arguments: k, a, lda, b panel (stride NR), c, ldc, load_c, bias (null: none), relu,
/// pf: where to start prefetching `k / 4` cache lines of the weights needed next
/// (any address: a prefetch never faults).
type Kernel = unsafe fn(
    usize,
    *const f32,
    usize,
    *const f32,
    *mut f32,
    usize,
    bool,
    *const f32,
    bool,
    *const f32,
);

/// The GEMM implementation for one instruction set.
#[derive(Clone, Copy)]
pub(crate) struct Gemm {
    isa: Isa,
    mr: usize,
    nr: usize,
    /// Depth of one pass over a panel ([`KC_AVX512`], [`KC_AVX2`]).
    kc: usize,
    kernels: [Kernel; 8],
}

impl std::fmt::Debug for Gemm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Gemm({}, {}x{})", self.isa, self.mr, self.nr)
    }
}

/// The product of `factors` (a buffer's size from its dimensions), or `None` if it
/// overflows: the engine's raw accesses rely on sizes that did not wrap.
pub(crate) fn checked_product(factors: &[usize]) -> Option<usize> {
    factors.iter().try_fold(1usize, |a, &f| a.checked_mul(f))
}

/// The values `rows` rows of `w` values at stride `ld` span (`(rows - 1) ld + w`, 0
/// for no rows): the length a buffer needs to hold them, or `None` if it overflows.
pub(crate) fn rows_span(rows: usize, ld: usize, w: usize) -> Option<usize> {
    match rows {
        0 => Some(0),
        r => (r - 1).checked_mul(ld)?.checked_add(w),
    }
}

/// Panics unless a `k x n` operand read as `src[kk * rs + j * cs]` lies within `len`
/// values (for `k, n > 0`; the index arithmetic is checked for overflow).
pub(crate) fn assert_strided_fits(len: usize, k: usize, n: usize, rs: usize, cs: usize) {
    let last = (k - 1)
        .checked_mul(rs)
        .zip((n - 1).checked_mul(cs))
        .and_then(|(a, b)| a.checked_add(b));
    assert!(
        last.is_some_and(|l| l < len),
        "pack source too short: {len} values for {k} x {n} at strides ({rs}, {cs})"
    );
}

/// `dst = src` for slices of exactly `N` values (panics otherwise): a copy of known
/// size, which compiles to vector moves where `copy_from_slice` of a run-time length
/// calls `memmove`.
#[inline(always)]
fn copy_fixed<const N: usize>(dst: &mut [f32], src: &[f32]) {
    let d: &mut [f32; N] = dst.try_into().expect("N values");
    *d = src.try_into().expect("N values");
}

/// Raw pointer that may cross to another pool worker (each task writes a disjoint
/// region; see the call sites).
#[derive(Clone, Copy)]
pub(crate) struct SendPtr(pub *mut f32);
impl SendPtr {
    /// The pointer (a method, so closures capture the whole `Send` wrapper).
    pub(crate) fn get(self) -> *mut f32 {
        self.0
    }
}

// SAFETY: only used to hand disjoint output regions to parallel tasks.
unsafe impl Send for SendPtr {}
// SAFETY: as above.
unsafe impl Sync for SendPtr {}

/// A microkernel's instances indexed by tile height - 1: `tile_table!(x86::k256; 1, 2, 3)`
/// is `[x86::k256::<1>, x86::k256::<2>, x86::k256::<3>]` (a height past the kernel's
/// largest repeats it; the drivers never ask for more rows than `mr`).
macro_rules! tile_table {
    ($m:ident :: $f:ident; $($h:literal),+) => {
        [$($m::$f::<$h>),+]
    };
    ($f:ident; $($h:literal),+) => {
        [$($f::<$h>),+]
    };
}
pub(crate) use tile_table;

impl Gemm {
    /// The GEMM for `isa`. Its microkernels are compiled for `isa`'s features; they
    /// are called only through this value, which the token proves the CPU can run.
    pub(crate) fn new(isa: Isa) -> Self {
        let kernels: [Kernel; 8] = match isa.level() {
            #[cfg(target_arch = "x86_64")]
            IsaLevel::Avx512 => tile_table!(x86::k512; 1, 2, 3, 4, 5, 6, 7, 8),
            #[cfg(target_arch = "x86_64")]
            IsaLevel::Avx2 => tile_table!(x86::k256; 1, 2, 3, 4, 5, 6, 6, 6),
            _ => tile_table!(kscalar; 1, 2, 3, 4, 4, 4, 4, 4),
        };
        Self {
            isa,
            mr: isa.tile_rows(),
            nr: isa.panel_width(),
            kc: if isa.level() == IsaLevel::Avx512 {
                KC_AVX512
            } else {
                KC_AVX2
            },
            kernels,
        }
    }

    /// The instruction set the kernels use.
    pub(crate) fn isa(&self) -> Isa {
        self.isa
    }

    /// The bounds every kernel call relies on: `A` holds `m` rows of `k` at stride
    /// `lda`, `C` holds `m` rows of `n` at stride `ldc >= n` (so different rows of
    /// `C` never overlap: the parallel paths hand disjoint row ranges to their
    /// tasks), all without overflow.
    fn check(&self, mm: &MatMul<'_>, c_len: usize) {
        assert_eq!(
            mm.b.nr, self.nr,
            "operand packed for another instruction set"
        );
        assert!(mm.ldc >= mm.b.n, "ldc {} < n {}", mm.ldc, mm.b.n);
        if let Activation::SwiGlu { hidden } = mm.act {
            assert_eq!(mm.b.n, 2 * hidden, "SwiGLU needs n = 2 x hidden");
        }
        if mm.m == 0 {
            return;
        }
        assert!(
            rows_span(mm.m, mm.lda, mm.b.k).is_some_and(|n| mm.a.len() >= n),
            "A too short"
        );
        assert!(
            rows_span(mm.m, mm.ldc, mm.b.n).is_some_and(|n| c_len >= n),
            "C too short"
        );
    }

    /// `C = ...` on one thread.
    pub(crate) fn run(&self, mm: &MatMul<'_>, c: &mut [f32]) {
        self.check(mm, c.len());
        // SAFETY: bounds checked above; the whole range is ours.
        unsafe { self.run_range(mm, c.as_mut_ptr(), 0..mm.m, 0..mm.b.panels(), None) }
    }

    /// `C = ...` on one thread, writing through a raw pointer (for parallel tasks that
    /// each own a disjoint, non-contiguous block of one output).
    ///
    /// # Safety
    /// `c` must be valid for writes of rows `0..m` x columns `0..n` at stride `ldc`,
    /// and no one else may access that block meanwhile.
    pub(crate) unsafe fn run_ptr(&self, mm: &MatMul<'_>, c: *mut f32) {
        // SAFETY: the caller vouches for the output block; `check` has bounded A.
        unsafe {
            self.check(mm, usize::MAX);
            self.run_range(mm, c, 0..mm.m, 0..mm.b.panels(), None)
        }
    }

    /// [`Gemm::run_ptr`], prefetching the first weights of `next` (the operand of
    /// the caller's next product) while it finishes.
    ///
    /// # Safety
    /// As [`Gemm::run_ptr`].
    pub(crate) unsafe fn run_ptr_then(&self, mm: &MatMul<'_>, c: *mut f32, next: &PackedB) {
        // SAFETY: as in `run_ptr`.
        unsafe {
            self.check(mm, usize::MAX);
            self.run_range(mm, c, 0..mm.m, 0..mm.b.panels(), Some(next))
        }
    }

    /// `C = ...` split over the pool's threads: by panels when there are enough of
    /// them (each thread then reads only its share of the weights), else by row
    /// tiles.
    pub(crate) fn run_par(&self, mm: &MatMul<'_>, c: &mut [f32], pool: &Workers) {
        self.check(mm, c.len());
        // A panel split would finish a row's gate and value columns on different
        // threads (a race on the gate columns).
        assert!(
            !matches!(mm.act, Activation::SwiGlu { .. }),
            "SwiGLU products are split by rows (run_par_rows)"
        );
        let threads = pool.threads();
        let panels = mm.b.panels();
        let tiles = mm.m.div_ceil(self.mr);
        if threads <= 1 || tiles * panels < 2 {
            return self.run(mm, c);
        }
        let cp = SendPtr(c.as_mut_ptr());
        let by_panels =
            panels >= threads && (panels.is_multiple_of(threads) || panels >= 4 * threads);
        pool.run(threads, |t, _| {
            let (rows, pans) = if by_panels {
                (0..mm.m, split(panels, threads, t, 1))
            } else {
                let r = split(tiles, threads, t, 1);
                (
                    (r.start * self.mr).min(mm.m)..(r.end * self.mr).min(mm.m),
                    0..panels,
                )
            };
            // SAFETY: tasks write disjoint column panels or disjoint row ranges of C.
            unsafe { self.run_range(mm, cp.get(), rows, pans, None) }
        });
    }

    /// `C = ...` split by rows over the pool's threads; each task then calls
    /// `after(rows, c)` on its finished rows while they are still in cache (the
    /// fused residual + LayerNorm). `c` must be exactly the `m x ldc` output.
    pub(crate) fn run_par_rows<F>(&self, mm: &MatMul<'_>, c: &mut [f32], pool: &Workers, after: F)
    where
        F: Fn(std::ops::Range<usize>, &mut [f32]) + Sync,
    {
        self.check(mm, c.len());
        let tiles = mm.m.div_ceil(self.mr);
        let threads = pool.threads().min(tiles.max(1));
        let cp = SendPtr(c.as_mut_ptr());
        let clen = c.len();
        let ldc = mm.ldc;
        let task = |t: usize| {
            let r = split(tiles, threads, t, 1);
            let rows = (r.start * self.mr).min(mm.m)..(r.end * self.mr).min(mm.m);
            if rows.is_empty() {
                return;
            }
            // SAFETY: tasks own disjoint row ranges of C.
            unsafe { self.run_range(mm, cp.get(), rows.clone(), 0..mm.b.panels(), None) };
            let lo = rows.start * ldc;
            let hi = (rows.end * ldc).min(clen);
            // SAFETY: the row range is this task's alone.
            let mine = unsafe { std::slice::from_raw_parts_mut(cp.get().add(lo), hi - lo) };
            after(rows, mine);
        };
        pool.run(threads, |t, _| task(t));
    }

    /// # Safety
    /// `c` must be valid for the rows and panels given (checked by the callers).
    unsafe fn run_range(
        &self,
        mm: &MatMul<'_>,
        c: *mut f32,
        rows: std::ops::Range<usize>,
        panels: std::ops::Range<usize>,
        next: Option<&PackedB>,
    ) {
        // SAFETY: the caller vouches for C's rows and panels; `check` bounded A (rows
        // `rows`, depth k) and B's panels are its own (`zeros` sized `data` to whole
        // panels, overflow-checked); the kernels are this Gemm's,
        // whose token proves the CPU runs them; `gelu_rows` gets the tile just stored.
        unsafe {
            let (b, k, nr, mr, kcw) = (mm.b, mm.b.k, self.nr, self.mr, self.kc);
            let relu = mm.act == Activation::Relu;
            let mut tmp = [0f32; 8 * 32];
            let nk = k.div_ceil(kcw).max(1);
            // Loop order: depth chunk outer (`kcw` deep), panels inner. Each panel's
            // slice of B is reused across all row tiles (from L1 at KC_AVX512, from L2
            // at KC_AVX2); every weight is read from memory once per call.
            for kc in 0..nk {
                let k0 = kc * kcw;
                let kl = kcw.min(k - k0.min(k));
                let first = kc == 0;
                let last = kc + 1 == nk;
                let load_c = mm.accumulate || !first;
                for p in panels.clone() {
                    let j0 = p * nr;
                    let w = nr.min(b.n - j0);
                    let bias = match (&b.bias, last) {
                        (Some(v), true) => v.as_ptr().add(j0),
                        _ => std::ptr::null(),
                    };
                    let relu_here = last && relu;
                    let bp = b.panel_ptr(p, k0);
                    // The weights needed after this panel: the next panel of this depth
                    // chunk, else the first of the next chunk, else `next`'s first.
                    let ahead = if p + 1 < panels.end {
                        b.panel_ptr(p + 1, k0)
                    } else if !last {
                        b.panel_ptr(panels.start, k0 + kcw)
                    } else {
                        next.map_or(bp, |nb| nb.panel_ptr(0, 0))
                    };
                    let mut r = rows.start;
                    let mut tile = 0;
                    while r < rows.end {
                        let h = mr.min(rows.end - r);
                        let kern = self.kernels[h - 1];
                        let ap = mm.a.as_ptr().add(r * mm.lda + k0);
                        let cp = c.add(r * mm.ldc + j0);
                        // A kernel call prefetches kl / 4 lines; the first nr / 4 row
                        // tiles together cover the kl x nr floats ahead. Where the row
                        // tiles are few (the Winograd products: 8 tiles of 8 rows), each
                        // weight is used only a few times once loaded, and without this
                        // the kernel waits on the L3 for every panel (measured 1.6x).
                        let pf = if tile < nr / 4 {
                            ahead.wrapping_add(tile * (kl / 4) * 16)
                        } else {
                            bp
                        };
                        tile += 1;
                        if w == nr {
                            kern(kl, ap, mm.lda, bp, cp, mm.ldc, load_c, bias, relu_here, pf);
                        } else {
                            // Partial last panel: go through a full-width stack tile.
                            if load_c {
                                for i in 0..h {
                                    for j in 0..w {
                                        tmp[i * nr + j] = *cp.add(i * mm.ldc + j);
                                    }
                                }
                            }
                            kern(
                                kl,
                                ap,
                                mm.lda,
                                bp,
                                tmp.as_mut_ptr(),
                                nr,
                                load_c,
                                bias,
                                relu_here,
                                pf,
                            );
                            for i in 0..h {
                                for j in 0..w {
                                    *cp.add(i * mm.ldc + j) = tmp[i * nr + j];
                                }
                            }
                        }
                        match mm.act {
                            Activation::Gelu if last => {
                                kernels::gelu_rows(self.isa, cp, h, mm.ldc, w);
                            }
                            Activation::SwiGlu { hidden } if last && j0 + w > hidden => {
                                // Value columns max(j0, hidden)..j0 + w of these rows;
                                // their gates (hidden columns to the left) are final.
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
}

/// The `t`-th of `parts` near-equal contiguous pieces of `0..n` (in units of `unit`).
pub(crate) fn split(n: usize, parts: usize, t: usize, unit: usize) -> std::ops::Range<usize> {
    let units = n.div_ceil(unit);
    let lo = units * t / parts;
    let hi = units * (t + 1) / parts;
    (lo * unit).min(n)..(hi * unit).min(n)
}

/// Portable microkernel (`NR` = 16).
///
/// # Safety
/// Pointers valid for an `MR x 16` tile over depth `k`.
#[allow(clippy::too_many_arguments)]
unsafe fn kscalar<const MR: usize>(
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
    bias: *const f32,
    relu: bool,
    _pf: *const f32,
) {
    // SAFETY: the caller's contract: an MR x 16 tile of C, MR rows of A and a 16-wide
    // panel of B over depth k, all valid.
    unsafe {
        const NR: usize = 16;
        let mut acc = [[0f32; NR]; MR];
        if load_c {
            for (i, row) in acc.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = *c.add(i * ldc + j);
                }
            }
        }
        for kk in 0..k {
            let brow = std::slice::from_raw_parts(b.add(kk * NR), NR);
            for (i, row) in acc.iter_mut().enumerate() {
                let av = *a.add(i * lda + kk);
                for j in 0..NR {
                    row[j] += av * brow[j];
                }
            }
        }
        for (i, row) in acc.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                let mut x = *v;
                if !bias.is_null() {
                    x += *bias.add(j);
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
    use std::arch::x86_64::*;

    /// One register-blocked microkernel per vector width: `MR` rows x 2 vectors of
    /// columns (`NR = 2 W`), 2 x MR accumulators, bias and ReLU on the accumulators
    /// before the single store. The AVX-512 and AVX2 kernels are the same algorithm
    /// with different intrinsics, so one body serves both.
    ///
    /// The depth loop is unrolled by 4: each row's address is formed once per 4
    /// steps and the 4 broadcasts use fixed displacements from it, so the integer
    /// address arithmetic (which shares execution ports with the FMAs; ~15% of the
    /// cycles when formed every step) is a quarter of what it was.
    macro_rules! microkernel {
        ($(#[$doc:meta])* $name:ident, $feature:literal, $w:literal,
         $zero:ident, $load:ident, $store:ident, $set1:ident, $fma:ident, $add:ident, $max:ident) => {
            $(#[$doc])*
            #[target_feature(enable = $feature)]
            #[allow(clippy::too_many_arguments)]
            pub unsafe fn $name<const MR: usize>(
                k: usize,
                a: *const f32,
                lda: usize,
                b: *const f32,
                c: *mut f32,
                ldc: usize,
                load_c: bool,
                bias: *const f32,
                relu: bool,
                pf: *const f32,
            ) {
                // SAFETY: the caller's contract: an MR x 2W tile of C, MR rows of A and
                // a 2W-wide panel of B over depth k, all valid (a prefetch never faults).
                unsafe {
                    const W: usize = $w;
                    let mut pf = pf;
                    let mut c0 = [$zero(); MR];
                    let mut c1 = [$zero(); MR];
                    if load_c {
                        for i in 0..MR {
                            c0[i] = $load(c.add(i * ldc));
                            c1[i] = $load(c.add(i * ldc + W));
                        }
                    }
                    let mut ap = a;
                    let mut bp = b;
                    let k4 = k / 4 * 4;
                    let mut kk = 0;
                    while kk < k4 {
                        for u in 0..4 {
                            let b0 = $load(bp.add(2 * W * u));
                            let b1 = $load(bp.add(2 * W * u + W));
                            for i in 0..MR {
                                let av = $set1(*ap.add(i * lda + u));
                                c0[i] = $fma(av, b0, c0[i]);
                                c1[i] = $fma(av, b1, c1[i]);
                            }
                        }
                        _mm_prefetch::<_MM_HINT_T0>(pf as *const i8);
                        pf = pf.wrapping_add(16);
                        ap = ap.add(4);
                        bp = bp.add(8 * W);
                        kk += 4;
                    }
                    while kk < k {
                        let b0 = $load(bp);
                        let b1 = $load(bp.add(W));
                        for i in 0..MR {
                            let av = $set1(*ap.add(i * lda));
                            c0[i] = $fma(av, b0, c0[i]);
                            c1[i] = $fma(av, b1, c1[i]);
                        }
                        ap = ap.add(1);
                        bp = bp.add(2 * W);
                        kk += 1;
                    }
                    if !bias.is_null() {
                        let b0 = $load(bias);
                        let b1 = $load(bias.add(W));
                        for i in 0..MR {
                            c0[i] = $add(c0[i], b0);
                            c1[i] = $add(c1[i], b1);
                        }
                    }
                    if relu {
                        let z = $zero();
                        for i in 0..MR {
                            c0[i] = $max(c0[i], z);
                            c1[i] = $max(c1[i], z);
                        }
                    }
                    for i in 0..MR {
                        $store(c.add(i * ldc), c0[i]);
                        $store(c.add(i * ldc + W), c1[i]);
                    }
                }
            }
        };
    }

    /// An in-register block transpose, `dst[c * lds + i] = src[i * lss + c]`
    /// ([`transpose16`], [`transpose8`]).
    pub type Transpose = unsafe fn(*const f32, usize, *mut f32, usize);

    /// `dst[c * lds + i] = src[i * lss + c]` for a 16 x 16 block: a transpose in
    /// registers (4 rounds of 16 shuffles), for packing K^T.
    ///
    /// # Safety
    /// The CPU has AVX-512F; 16 rows of 16 values readable at `src` (stride `lss`)
    /// and writable at `dst` (stride `lds`).
    #[target_feature(enable = "avx512f")]
    pub unsafe fn transpose16(src: *const f32, lss: usize, dst: *mut f32, lds: usize) {
        // SAFETY: the caller's contract: 16 rows readable at `src`, writable at `dst`.
        unsafe {
            let mut r = [_mm512_setzero_ps(); 16];
            for (i, v) in r.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(src.add(i * lss));
            }
            // Per 128-bit lane: (a0 b0 a1 b1), (a2 b2 a3 b3) of row pairs.
            let mut t = [_mm512_setzero_ps(); 16];
            for i in 0..8 {
                t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
                t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
            }
            // s[4 g + m], lane l: rows 4g..4g+3 of column 4 l + m.
            let pd = _mm512_castps_pd;
            let ps = _mm512_castpd_ps;
            for g in 0..4 {
                let (a, b, c, d) = (t[4 * g], t[4 * g + 1], t[4 * g + 2], t[4 * g + 3]);
                r[4 * g] = ps(_mm512_unpacklo_pd(pd(a), pd(c)));
                r[4 * g + 1] = ps(_mm512_unpackhi_pd(pd(a), pd(c)));
                r[4 * g + 2] = ps(_mm512_unpacklo_pd(pd(b), pd(d)));
                r[4 * g + 3] = ps(_mm512_unpackhi_pd(pd(b), pd(d)));
            }
            // Output row 4 l + m, lane g = s[4 g + m] lane l: a 4 x 4 transpose of lanes.
            for m in 0..4 {
                let (x0, x1, x2, x3) = (r[m], r[4 + m], r[8 + m], r[12 + m]);
                let p0 = _mm512_shuffle_f32x4::<0x44>(x0, x1);
                let p1 = _mm512_shuffle_f32x4::<0xEE>(x0, x1);
                let p2 = _mm512_shuffle_f32x4::<0x44>(x2, x3);
                let p3 = _mm512_shuffle_f32x4::<0xEE>(x2, x3);
                _mm512_storeu_ps(dst.add(m * lds), _mm512_shuffle_f32x4::<0x88>(p0, p2));
                _mm512_storeu_ps(dst.add((4 + m) * lds), _mm512_shuffle_f32x4::<0xDD>(p0, p2));
                _mm512_storeu_ps(dst.add((8 + m) * lds), _mm512_shuffle_f32x4::<0x88>(p1, p3));
                _mm512_storeu_ps(
                    dst.add((12 + m) * lds),
                    _mm512_shuffle_f32x4::<0xDD>(p1, p3),
                );
            }
        }
    }

    /// `dst[c * lds + i] = src[i * lss + c]` for an 8 x 8 block, in registers (the
    /// AVX2 form of [`transpose16`]: pair unpacks, 64-bit shuffles, 128-bit lane
    /// swaps), for packing K^T.
    ///
    /// # Safety
    /// The CPU has AVX2; 8 rows of 8 values readable at `src` (stride `lss`) and
    /// writable at `dst` (stride `lds`).
    #[target_feature(enable = "avx2")]
    pub unsafe fn transpose8(src: *const f32, lss: usize, dst: *mut f32, lds: usize) {
        // SAFETY: the caller's contract: 8 rows readable at `src`, writable at `dst`.
        unsafe {
            let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(src.add(i * lss)));
            // t[2g], t[2g + 1] per 128-bit half: (a0 b0 a1 b1), (a2 b2 a3 b3) of rows 2g, 2g + 1.
            let t: [__m256; 8] = std::array::from_fn(|i| {
                let (a, b) = (r[i / 2 * 2], r[i / 2 * 2 + 1]);
                if i % 2 == 0 {
                    _mm256_unpacklo_ps(a, b)
                } else {
                    _mm256_unpackhi_ps(a, b)
                }
            });
            // s[4h + m], half l: rows 4h..4h + 3 of column 4l + m.
            let mut s = [_mm256_setzero_ps(); 8];
            for h in 0..2 {
                let (a, b, c, d) = (t[4 * h], t[4 * h + 1], t[4 * h + 2], t[4 * h + 3]);
                s[4 * h] = _mm256_shuffle_ps::<0x44>(a, c);
                s[4 * h + 1] = _mm256_shuffle_ps::<0xEE>(a, c);
                s[4 * h + 2] = _mm256_shuffle_ps::<0x44>(b, d);
                s[4 * h + 3] = _mm256_shuffle_ps::<0xEE>(b, d);
            }
            for m in 0..4 {
                _mm256_storeu_ps(
                    dst.add(m * lds),
                    _mm256_permute2f128_ps::<0x20>(s[m], s[4 + m]),
                );
                _mm256_storeu_ps(
                    dst.add((4 + m) * lds),
                    _mm256_permute2f128_ps::<0x31>(s[m], s[4 + m]),
                );
            }
        }
    }

    microkernel!(
        /// AVX-512 microkernel: `MR` (<= 8) rows x 32 columns, 2 x MR zmm accumulators.
        ///
        /// # Safety
        /// CPU has AVX-512F; pointers valid for an `MR x 32` tile over depth `k`.
        k512, "avx512f", 16,
        _mm512_setzero_ps, _mm512_loadu_ps, _mm512_storeu_ps, _mm512_set1_ps,
        _mm512_fmadd_ps, _mm512_add_ps, _mm512_max_ps
    );

    microkernel!(
        /// AVX2 + FMA microkernel: `MR` (<= 6) rows x 16 columns, 2 x MR ymm accumulators.
        ///
        /// # Safety
        /// CPU has AVX2 and FMA; pointers valid for an `MR x 16` tile over depth `k`.
        k256, "avx2,fma", 8,
        _mm256_setzero_ps, _mm256_loadu_ps, _mm256_storeu_ps, _mm256_set1_ps,
        _mm256_fmadd_ps, _mm256_add_ps, _mm256_max_ps
    );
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

    #[allow(clippy::too_many_arguments)]
    fn naive(
        m: usize,
        k: usize,
        n: usize,
        a: &[f32],
        lda: usize,
        b: &[f32],
        bias: &[f32],
        c: &mut [f32],
        ldc: usize,
        acc: bool,
        act: Activation,
    ) {
        for i in 0..m {
            for j in 0..n {
                let mut s = 0f64;
                for kk in 0..k {
                    s += a[i * lda + kk] as f64 * b[kk * n + j] as f64;
                }
                let mut v = s + bias[j] as f64;
                if acc {
                    v += c[i * ldc + j] as f64;
                }
                let v = match act {
                    Activation::None => v,
                    Activation::Relu => v.max(0.0),
                    Activation::Gelu => kernels::gelu_ref(v),
                    Activation::SwiGlu { .. } => v,
                };
                c[i * ldc + j] = v as f32;
            }
        }
    }

    /// The size helpers the bounds checks use: exact products and spans, `None` on
    /// overflow (of the product or of `(rows - 1) ld + w`), 0 for no rows.
    #[test]
    fn buffer_sizes_are_exact_or_none_on_overflow() {
        assert_eq!(checked_product(&[3, 4, 5]), Some(60));
        assert_eq!(checked_product(&[]), Some(1));
        assert_eq!(checked_product(&[1 << 40, 1 << 30, 16]), None);
        assert_eq!(rows_span(0, 7, 3), Some(0));
        assert_eq!(rows_span(4, 7, 3), Some(24));
        assert_eq!(rows_span(usize::MAX, 2, 1), None);
        assert_eq!(rows_span(2, usize::MAX, 1), None);
    }

    /// The GEMM reads whole `k x NR` panels of a `PackedB`, so `zeros` must allocate
    /// exactly that many values: a shape whose size overflows (2^40 x 2^30 wrapped to
    /// 0: an empty operand claiming 2^70 values) is refused with a panic.
    #[test]
    fn an_operand_whose_size_overflows_is_refused() {
        for isa in Isa::all_supported() {
            let r = std::panic::catch_unwind(|| PackedB::zeros(isa, 1 << 40, 1 << 30).data.len());
            assert!(r.is_err(), "{isa}: accepted");
        }
    }

    /// Per-frame packing (K^T: transposing, row stride 1; V: contiguous rows) puts
    /// every value where the microkernel reads it and zeros in the padding, on every
    /// instruction set, with whole 16 x 16 blocks and remainders in both directions.
    #[test]
    fn strided_packing_matches_the_logical_operand() {
        let mut seed = 3u64;
        for &(k, n, rs, cs) in &[
            (64usize, 320usize, 1usize, 576usize),
            (20, 37, 1, 45),
            (16, 16, 1, 16),
            (33, 70, 1, 71),
            (320, 64, 576, 1),
            (5, 40, 41, 1),
        ] {
            let src: Vec<f32> = (0..(k - 1) * rs + (n - 1) * cs + 1)
                .map(|_| lcg(&mut seed))
                .collect();
            for isa in Isa::all_supported() {
                let mut p = PackedB::zeros(isa, k, n);
                p.data.fill(f32::NAN);
                p.pack_strided(&src, rs, cs);
                let nr = p.nr;
                for pi in 0..p.panels() {
                    for kk in 0..k {
                        for jj in 0..nr {
                            let j = pi * nr + jj;
                            let got = p.data[pi * k * nr + kk * nr + jj];
                            if j < n {
                                assert_eq!(
                                    got,
                                    src[kk * rs + j * cs],
                                    "k {k} n {n} {isa:?} ({kk}, {j})"
                                );
                            } else {
                                assert!(got.is_nan() || got == 0.0, "padding ({kk}, {j})");
                            }
                        }
                    }
                }
            }
        }
    }

    /// Every instruction set, tails in M, N and K, strides, bias, accumulate, activations,
    /// one and two threads, against an f64 reference.
    #[test]
    fn packed_gemm_matches_naive_on_odd_shapes() {
        let pools = [Workers::new(1).unwrap(), Workers::new(2).unwrap()];
        let mut seed = 7u64;
        for isa in Isa::all_supported() {
            let g = Gemm::new(isa);
            for &(m, k, n) in &[
                (1, 1, 1),
                (13, 7, 33),
                (20, 300, 50),
                (9, 520, 64),
                (33, 64, 17),
                // Deeper than both depth passes (KC_AVX512, KC_AVX2), with a tail.
                (7, 2 * KC_AVX2 + 5, 20),
            ] {
                for (acc, act) in [
                    (false, Activation::None),
                    (true, Activation::None),
                    (false, Activation::Relu),
                    (false, Activation::Gelu),
                ] {
                    let lda = k + 3;
                    let ldc = n + 5;
                    let a: Vec<f32> = (0..m * lda).map(|_| lcg(&mut seed)).collect();
                    let b: Vec<f32> = (0..k * n).map(|_| lcg(&mut seed)).collect();
                    let bias: Vec<f32> = (0..n).map(|_| lcg(&mut seed)).collect();
                    let c0: Vec<f32> = (0..m * ldc).map(|_| lcg(&mut seed)).collect();
                    let mut pb = PackedB::from_strided(g.isa(), &b, k, n, n, 1);
                    pb.set_bias(&bias);
                    let mm = MatMul {
                        m,
                        a: &a,
                        lda,
                        b: &pb,
                        ldc,
                        accumulate: acc,
                        act,
                    };
                    let mut want = c0.clone();
                    naive(m, k, n, &a, lda, &b, &bias, &mut want, ldc, acc, act);
                    for pool in &pools {
                        let threads = pool.threads();
                        let mut got = c0.clone();
                        g.run_par(&mm, &mut got, pool);
                        for i in 0..m {
                            for j in 0..n {
                                let (x, y) = (got[i * ldc + j], want[i * ldc + j]);
                                // f32 accumulation over k <= 520 terms of size <= 0.25: error << 1e-4.
                                assert!((x - y).abs() < 1e-4, "{isa} {m}x{k}x{n} acc={acc} {act:?} t={threads} ({i},{j}): {x} vs {y}");
                            }
                            // Padding columns of C are untouched.
                            for j in n..ldc {
                                assert_eq!(got[i * ldc + j], c0[i * ldc + j]);
                            }
                        }
                    }
                }
            }
        }
    }

    /// SwiGLU in the store: every instruction set, hidden widths below, at and above
    /// a panel, one and two threads (row split), against silu(gate) * value in f64.
    #[test]
    fn swiglu_epilogue_matches_naive() {
        let pools = [Workers::new(1).unwrap(), Workers::new(2).unwrap()];
        let mut seed = 11u64;
        for isa in Isa::all_supported() {
            let g = Gemm::new(isa);
            for &(m, k, hidden) in &[
                (1, 3, 1),
                (13, 7, 5),
                (20, 64, 16),
                (9, 40, 17),
                (33, 192, 512),
            ] {
                let n = 2 * hidden;
                let (lda, ldc) = (k + 1, n + 3);
                let a: Vec<f32> = (0..m * lda).map(|_| 4.0 * lcg(&mut seed)).collect();
                let b: Vec<f32> = (0..k * n).map(|_| lcg(&mut seed)).collect();
                let bias: Vec<f32> = (0..n).map(|_| lcg(&mut seed)).collect();
                let mut lin = vec![0f32; m * ldc];
                naive(
                    m,
                    k,
                    n,
                    &a,
                    lda,
                    &b,
                    &bias,
                    &mut lin,
                    ldc,
                    false,
                    Activation::None,
                );
                let mut pb = PackedB::from_strided(isa, &b, k, n, n, 1);
                pb.set_bias(&bias);
                let mm = MatMul {
                    m,
                    a: &a,
                    lda,
                    b: &pb,
                    ldc,
                    accumulate: false,
                    act: Activation::SwiGlu { hidden },
                };
                for pool in &pools {
                    let mut got = vec![f32::NAN; m * ldc];
                    if pool.threads() == 1 {
                        g.run(&mm, &mut got);
                    } else {
                        g.run_par_rows(&mm, &mut got, pool, |_, _| {});
                    }
                    for i in 0..m {
                        for j in 0..hidden {
                            let (x, v) =
                                (lin[i * ldc + j] as f64, lin[i * ldc + hidden + j] as f64);
                            let want = x / (1.0 + (-x).exp()) * v;
                            let y = got[i * ldc + j] as f64;
                            assert!(
                                (y - want).abs() < 1e-4 * (1.0 + want.abs()),
                                "{isa} m {m} k {k} hidden {hidden} t={} ({i},{j}): {y} vs {want}",
                                pool.threads()
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "SwiGLU needs n = 2 x hidden")]
    fn swiglu_refuses_a_product_of_the_wrong_width() {
        let isa = Isa::scalar();
        let pb = PackedB::from_strided(isa, &[0.0; 6], 2, 3, 3, 1);
        let mm = MatMul {
            m: 1,
            a: &[0.0; 2],
            lda: 2,
            b: &pb,
            ldc: 3,
            accumulate: false,
            act: Activation::SwiGlu { hidden: 2 },
        };
        Gemm::new(isa).run(&mm, &mut [0.0; 3]);
    }
}
