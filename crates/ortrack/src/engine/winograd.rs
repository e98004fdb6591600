//! The head's 3x3 convolutions (stride 1, pad 1) by Winograd's minimal filtering
//! F(2x2, 3x3) (Lavin & Gray, "Fast Algorithms for Convolutional Neural Networks",
//! CVPR 2016).
//!
//! Each 2x2 block of output pixels is computed from the 4x4 input window around it:
//! `Y = A^T [ (G g G^T) (.) (B^T d B) ] A`, summed over input channels. The sum over
//! channels of the 16 element-wise products is 16 independent GEMMs
//! `[tiles x cin] x [cin x cout]`, so the multiply count is 16/36 = 0.44 of im2col's
//! (the head is a quarter of an ORTrack-DeiT frame and 40% of an ORTrack-D one).
//! The filter transform `G g G^T` is done once, at load time, in f64; the input and
//! output transforms are additions only (and halvings, exact in binary), so the
//! result differs from the direct convolution by summation order alone: measured
//! below 1e-6 relative on the head's activations (the parity tests hold the whole
//! network to the fixtures at 1e-4).
//!
//! Layout: channels-last like the rest of the head. The input `[fs*fs, cin]` (any
//! row stride) is transformed into `U = [16][tiles][cin]`; the GEMMs write
//! `M = [16][tiles][cout]`; the output transform adds the bias, applies ReLU and
//! writes `[fs*fs, cout]` at any row stride. The feature side `fs` must be even.
//!
//! Int8 ([`Precision::Int8`]): the 16 GEMMs run on the int8 kernels of
//! [`super::qgemm`], each transformed filter plane quantised per output channel at
//! load and each row of `U` (one tile's transformed input for one element) per row
//! on the fly; the transforms stay in fp32.

use super::gemm::{checked_product, rows_span, Activation, Gemm, MatMul, PackedB, SendPtr};
use super::pool::Workers;
use super::qgemm::{PackedQ, QGemm, QMatMul, QRows};
use super::Precision;
use crate::isa::{Isa, IsaLevel};

/// A 3x3 / pad 1 convolution with its filters in the Winograd domain.
#[derive(Debug, Clone)]
pub(crate) struct WinogradConv3x3 {
    cin: usize,
    cout: usize,
    /// Filter element `e = 4 i + j` of every (cin, cout) pair, as a `cin x cout` operand.
    filters: Filters,
    bias: Vec<f32>,
}

/// The 16 transformed filter planes in the convolution's precision.
#[derive(Debug, Clone)]
enum Filters {
    F32(Vec<PackedB>),
    I8(Vec<PackedQ>),
}

/// Scratch space of [`WinogradConv3x3::run`], allocated once for the largest
/// convolution it will serve.
#[derive(Debug, Clone)]
pub(crate) struct WinogradScratch {
    u: Vec<f32>,
    m: Vec<f32>,
    zeros: Vec<f32>,
    /// `U` quantised per row (int8 convolutions; reshaped per batch within its
    /// capacity, so no allocation per frame).
    uq: QRows,
}

impl WinogradScratch {
    /// Scratch for convolutions on an `fs x fs` map with at most `cin` input and
    /// `cout` output channels in all (summed over the convolutions of a batch).
    pub(crate) fn new(fs: usize, cin: usize, cout: usize) -> Self {
        let tiles = (fs / 2) * (fs / 2);
        Self {
            u: vec![0.0; 16 * tiles * cin],
            m: vec![0.0; 16 * tiles * cout],
            zeros: vec![0.0; cin],
            // Every row of U, each padded by at most 3 values.
            uq: QRows::with_capacity(16 * tiles * MAX_BATCH, 16 * tiles * (cin + 3 * MAX_BATCH)),
        }
    }
}

impl WinogradConv3x3 {
    /// Transforms the filters `w` (`[cout, 9 cin]`, column `(ky*3 + kx)*cin + c`, the
    /// im2col order of `network::folded_conv3x3`) and keeps the bias (`cout`).
    pub(crate) fn new(
        isa: Isa,
        precision: Precision,
        w: &[f32],
        bias: &[f32],
        cin: usize,
        cout: usize,
    ) -> Self {
        assert_eq!(w.len(), cout * 9 * cin, "3x3 filter size");
        assert_eq!(bias.len(), cout, "bias length");
        // G = [[1, 0, 0], [1/2, 1/2, 1/2], [1/2, -1/2, 1/2], [0, 0, 1]].
        const G: [[f64; 3]; 4] = [
            [1.0, 0.0, 0.0],
            [0.5, 0.5, 0.5],
            [0.5, -0.5, 0.5],
            [0.0, 0.0, 1.0],
        ];
        let mut planes = vec![vec![0f32; cin * cout]; 16];
        for o in 0..cout {
            for c in 0..cin {
                let g = |ky: usize, kx: usize| w[o * 9 * cin + (ky * 3 + kx) * cin + c] as f64;
                // t = G g (4 x 3), then u = t G^T (4 x 4).
                let mut t = [[0f64; 3]; 4];
                for (i, row) in t.iter_mut().enumerate() {
                    for (kx, v) in row.iter_mut().enumerate() {
                        *v = (0..3).map(|ky| G[i][ky] * g(ky, kx)).sum();
                    }
                }
                for i in 0..4 {
                    for j in 0..4 {
                        let u: f64 = (0..3).map(|kx| t[i][kx] * G[j][kx]).sum();
                        planes[i * 4 + j][c * cout + o] = u as f32;
                    }
                }
            }
        }
        let filters = match precision {
            Precision::Fp32 => Filters::F32(
                planes
                    .iter()
                    .map(|p| PackedB::from_strided(isa, p, cin, cout, cout, 1))
                    .collect(),
            ),
            Precision::Int8 => Filters::I8(
                planes
                    .iter()
                    .map(|p| PackedQ::from_strided(p, cin, cout, cout, 1, None))
                    .collect(),
            ),
        };
        Self {
            cin,
            cout,
            filters,
            bias: bias.to_vec(),
        }
    }

    /// Output channels.
    pub(crate) fn cout(&self) -> usize {
        self.cout
    }

    /// `dst = relu?(conv3x3(src) + bias)` on an `fs x fs` map: `src` is `[fs*fs, cin]`
    /// at row stride `ld`, `dst` `[fs*fs, cout]` at row stride `ldc`, on the pool's
    /// threads. `fs` must be even.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run(
        &self,
        gemm: &Gemm,
        pool: &Workers,
        fs: usize,
        src: &[f32],
        ld: usize,
        dst: &mut [f32],
        ldc: usize,
        relu: bool,
        scratch: &mut WinogradScratch,
    ) {
        let mut jobs = [WinogradJob {
            conv: self,
            src,
            ld,
            dst,
            ldc,
        }];
        run_batch(gemm, pool, fs, &mut jobs, relu, scratch);
    }
}

/// Most convolutions [`run_batch`] takes at once (the head's three branches).
pub(crate) const MAX_BATCH: usize = 4;

/// One convolution of a [`run_batch`]: `dst = relu?(conv(src) + bias)`, `src`
/// `[fs*fs, cin]` at row stride `ld`, `dst` `[fs*fs, cout]` at row stride `ldc`.
pub(crate) struct WinogradJob<'a> {
    /// The filters.
    pub(crate) conv: &'a WinogradConv3x3,
    /// Input map.
    pub(crate) src: &'a [f32],
    /// Row stride of `src`.
    pub(crate) ld: usize,
    /// Output map.
    pub(crate) dst: &'a mut [f32],
    /// Row stride of `dst`.
    pub(crate) ldc: usize,
}

/// Up to [`MAX_BATCH`] independent convolutions on `fs x fs` maps in three parallel
/// phases (input transforms, GEMMs, output transforms), each phase spreading the
/// tasks of every convolution over the pool: the head's three branches then cost
/// three synchronisations per layer instead of nine, and small convolutions
/// (conv4 has one weight panel) still keep both threads busy. `scratch` must hold
/// the sum of the jobs' transforms.
pub(crate) fn run_batch(
    gemm: &Gemm,
    pool: &Workers,
    fs: usize,
    jobs: &mut [WinogradJob<'_>],
    relu: bool,
    scratch: &mut WinogradScratch,
) {
    assert!(
        fs >= 2 && fs.is_multiple_of(2),
        "Winograd F(2x2, 3x3) needs an even map side, got {fs}"
    );
    assert!(
        jobs.len() <= MAX_BATCH,
        "at most {MAX_BATCH} convolutions per batch"
    );
    let nj = jobs.len();
    let side = fs / 2;
    // The sizes the raw reads and writes below rely on, overflow-checked (a wrapped
    // product would let short maps and scratch pass): `fs x fs` pixels, and
    // 16 planes of `tiles` rows for every job (the rows of the quantised U too).
    let too_large = "Winograd map sizes overflow";
    let pixels = fs.checked_mul(fs).expect(too_large);
    let tiles = side * side;
    tiles.checked_mul(16 * MAX_BATCH).expect(too_large);
    let fits = |len: usize, ld: usize, w: usize| rows_span(pixels, ld, w).is_some_and(|n| len >= n);
    let planes = |c: usize| checked_product(&[tiles, 16, c]);
    // Offsets of each job's U and M planes in the scratch.
    let (mut u_off, mut m_off) = ([0usize; MAX_BATCH + 1], [0usize; MAX_BATCH + 1]);
    let mut dsts = [SendPtr(std::ptr::null_mut()); MAX_BATCH];
    for (j, job) in jobs.iter_mut().enumerate() {
        let (cin, cout) = (job.conv.cin, job.conv.cout);
        assert!(
            job.ld >= cin && fits(job.src.len(), job.ld, cin),
            "input too short"
        );
        assert!(
            job.ldc >= cout && fits(job.dst.len(), job.ldc, cout),
            "output too short"
        );
        assert!(scratch.zeros.len() >= cin, "Winograd scratch too small");
        u_off[j + 1] = planes(cin)
            .and_then(|n| n.checked_add(u_off[j]))
            .expect(too_large);
        m_off[j + 1] = planes(cout)
            .and_then(|n| n.checked_add(m_off[j]))
            .expect(too_large);
        dsts[j] = SendPtr(job.dst.as_mut_ptr());
    }
    assert!(
        scratch.u.len() >= u_off[nj] && scratch.m.len() >= m_off[nj],
        "Winograd scratch too small"
    );
    let isa = gemm.isa();
    let int8 = matches!(jobs[0].conv.filters, Filters::I8(_));
    assert!(
        jobs.iter()
            .all(|j| matches!(j.conv.filters, Filters::I8(_)) == int8),
        "one precision per batch"
    );
    let WinogradScratch { u, m, zeros, uq } = scratch;
    if int8 {
        // One quantised row per row of U: (job, element, tile) in that order.
        let cin = jobs[0].conv.cin;
        assert!(
            jobs.iter().all(|j| j.conv.cin == cin),
            "int8 batches share cin"
        );
        uq.reshape(nj * 16 * tiles, cin);
    }
    let jobs: &[WinogradJob<'_>] = jobs;

    // Input transforms, one task per (convolution, row of tiles).
    let up = SendPtr(u.as_mut_ptr());
    let zeros: &[f32] = zeros;
    pool.run(nj * side, |task, _| {
        let (j, ty) = (task / side, task % side);
        let WinogradJob { conv, src, ld, .. } = &jobs[j];
        let cin = conv.cin;
        for tx in 0..side {
            let tile = ty * side + tx;
            let mut d = [zeros.as_ptr(); 16];
            for i in 0..4 {
                let y = (2 * ty + i) as isize - 1;
                for jj in 0..4 {
                    let x = (2 * tx + jj) as isize - 1;
                    if y >= 0 && x >= 0 && (y as usize) < fs && (x as usize) < fs {
                        d[i * 4 + jj] = src[(y as usize * fs + x as usize) * ld..].as_ptr();
                    }
                }
            }
            // SAFETY: every d[e] has cin readable values (a row of src, which holds
            // fs x fs rows at stride ld, or zeros: asserted, overflow-checked); this
            // task alone writes the rows `tile` of job j's 16 planes of U, which lie
            // below u_off[j + 1] <= u.len() (asserted).
            unsafe {
                let o: [*mut f32; 16] =
                    std::array::from_fn(|e| up.get().add(u_off[j] + (e * tiles + tile) * cin));
                input_transform(isa, &d, &o, cin);
            }
        }
    });

    // The GEMMs, one task per (convolution, 4 consecutive elements): each product
    // prefetches the next one's first filter panel while it finishes (each filter
    // is used by only `tiles / 8` row tiles, so a cold panel is a visible stall).
    let mp = SendPtr(m.as_mut_ptr());
    let u: &[f32] = u;
    const RUN: usize = 4;
    let (qg, uqw) = (QGemm::new(isa), uq.writer());
    pool.run(nj * 16 / RUN, |task, _| {
        let j = task * RUN / 16;
        let conv = jobs[j].conv;
        let (cin, cout) = (conv.cin, conv.cout);
        for e in task * RUN % 16..task * RUN % 16 + RUN {
            let a0 = u_off[j] + e * tiles * cin;
            let a = &u[a0..a0 + tiles * cin];
            match &conv.filters {
                Filters::F32(filters) => {
                    let mm = MatMul {
                        m: tiles,
                        a,
                        lda: cin,
                        b: &filters[e],
                        ldc: cout,
                        accumulate: false,
                        act: Activation::None,
                    };
                    let next = &filters[(e + 1).min(15)];
                    // SAFETY: this task alone writes plane e of job j's M (tiles x cout).
                    unsafe {
                        gemm.run_ptr_then(&mm, mp.get().add(m_off[j] + e * tiles * cout), next)
                    };
                }
                Filters::I8(filters) => {
                    let r0 = (j * 16 + e) * tiles;
                    for (t, row) in a.chunks_exact(cin).enumerate() {
                        // SAFETY: rows (j, e, ..) of the quantised U are this task's
                        // alone, and `uq` outlives the pool job.
                        unsafe { uqw.quantize_row(isa, r0 + t, row) };
                    }
                    // SAFETY: the rows just written, which no task writes again
                    // during this call.
                    let view = unsafe { uqw.view(r0, tiles) };
                    let mm = QMatMul {
                        m: tiles,
                        a: view,
                        b: &filters[e],
                        ldc: cout,
                        accumulate: false,
                        act: Activation::None,
                    };
                    // SAFETY: this task alone writes plane e of job j's M (tiles x cout).
                    unsafe { qg.run_ptr(&mm, mp.get().add(m_off[j] + e * tiles * cout)) };
                }
            }
        }
    });

    // Output transforms + bias + ReLU, one task per (convolution, row of tiles).
    let m: &[f32] = m;
    pool.run(nj * side, |task, _| {
        let (j, ty) = (task / side, task % side);
        let WinogradJob { conv, ldc, .. } = &jobs[j];
        let (cout, ldc, dp) = (conv.cout, *ldc, dsts[j]);
        for tx in 0..side {
            let tile = ty * side + tx;
            let planes: [*const f32; 16] =
                std::array::from_fn(|e| m[m_off[j] + (e * tiles + tile) * cout..].as_ptr());
            let (y, x) = (2 * ty, 2 * tx);
            // SAFETY: the four output pixels of this tile are rows of job j's dst that
            // no other task writes; each has cout writable values (dst holds fs x fs
            // rows at stride ldc >= cout: asserted above, overflow-checked).
            unsafe {
                let o = [
                    dp.get().add((y * fs + x) * ldc),
                    dp.get().add((y * fs + x + 1) * ldc),
                    dp.get().add(((y + 1) * fs + x) * ldc),
                    dp.get().add(((y + 1) * fs + x + 1) * ldc),
                ];
                output_transform(isa, &planes, &o, &conv.bias, relu);
            }
        }
    });
}

/// Channels per step of the transforms: the loads go to local arrays first, so
/// the arithmetic is on fixed-length arrays LLVM turns into vector registers
/// (with the 16 + 16 raw pointers it would otherwise need aliasing checks).
const LANES: usize = 16;

/// `n <= LANES` values from `p`, zero-padded (one vector load when `n == LANES`).
///
/// # Safety
/// `p` is valid for `n` reads.
#[inline(always)]
unsafe fn load(p: *const f32, n: usize) -> [f32; LANES] {
    // SAFETY: `p` is valid for `n <= LANES` reads (the caller's contract).
    unsafe {
        if n == LANES {
            std::ptr::read_unaligned(p as *const [f32; LANES])
        } else {
            let mut v = [0f32; LANES];
            std::ptr::copy_nonoverlapping(p, v.as_mut_ptr(), n);
            v
        }
    }
}

/// Column `j` of a 4x4 tile whose element `(i, j)` is at `p[4 i + j]`: the four
/// rows' `n <= LANES` values from offset `off`.
///
/// # Safety
/// Every `p[4 i + j]` is valid for `off + n` reads.
#[inline(always)]
unsafe fn load_column(p: &[*const f32; 16], j: usize, off: usize, n: usize) -> [[f32; LANES]; 4] {
    // SAFETY: each `p[4 i + j]` is valid for `off + n` reads (the caller's contract).
    unsafe { std::array::from_fn(|i| load(p[4 * i + j].add(off), n)) }
}

/// The first `n <= LANES` values of `v` to `p`.
///
/// # Safety
/// `p` is valid for `n` writes.
#[inline(always)]
unsafe fn store(p: *mut f32, v: &[f32; LANES], n: usize) {
    // SAFETY: `p` is valid for `n <= LANES` writes (the caller's contract).
    unsafe {
        if n == LANES {
            std::ptr::write_unaligned(p as *mut [f32; LANES], *v);
        } else {
            std::ptr::copy_nonoverlapping(v.as_ptr(), p, n);
        }
    }
}

/// `B^T d B` for every channel: `d[4 i + j]` points at the input pixel (i, j) of
/// the 4x4 window, `u[e]` at the output of element e.
///
/// # Safety
/// Every pointer is valid for `c` values; the `u` rows do not overlap the inputs.
#[inline(always)]
unsafe fn input_body(d: &[*const f32; 16], u: &[*mut f32; 16], c: usize) {
    // SAFETY: every pointer is valid for `c` values (the caller's contract) and each
    // access below is at a channel offset `ch + n <= c`.
    unsafe {
        let mut ch = 0;
        while ch < c {
            let n = LANES.min(c - ch);
            // t = B^T d, column by column (B^T = [[1,0,-1,0],[0,1,1,0],[0,-1,1,0],[0,1,0,-1]]),
            // so at most 16 + 4 vectors are live; then each row of t B is stored.
            let mut t = [[[0f32; LANES]; 4]; 4];
            // `j` is the tile column: it picks the loads and the output column.
            #[allow(clippy::needless_range_loop)]
            for j in 0..4 {
                let [d0, d1, d2, d3] = load_column(d, j, ch, n);
                for l in 0..LANES {
                    t[0][j][l] = d0[l] - d2[l];
                    t[1][j][l] = d1[l] + d2[l];
                    t[2][j][l] = d2[l] - d1[l];
                    t[3][j][l] = d1[l] - d3[l];
                }
            }
            for (i, r) in t.iter().enumerate() {
                let mut v = [[0f32; LANES]; 4];
                for l in 0..LANES {
                    v[0][l] = r[0][l] - r[2][l];
                    v[1][l] = r[1][l] + r[2][l];
                    v[2][l] = r[2][l] - r[1][l];
                    v[3][l] = r[1][l] - r[3][l];
                }
                for (jj, row) in v.iter().enumerate() {
                    store(u[4 * i + jj].add(ch), row, n);
                }
            }
            ch += n;
        }
    }
}

/// `A^T m A` + bias (+ ReLU) for every output channel: `m[e]` points at element e
/// of the tile's products, `y` at the four output pixels (0,0), (0,1), (1,0), (1,1).
///
/// # Safety
/// Every `m` pointer is valid for `bias.len()` reads, every `y` pointer for as many
/// writes, and they do not overlap.
#[inline(always)]
unsafe fn output_body(m: &[*const f32; 16], y: &[*mut f32; 4], bias: &[f32], relu: bool) {
    // SAFETY: every pointer is valid for `bias.len()` values (the caller's contract)
    // and each access below is at a channel offset `o + n <= c`.
    unsafe {
        let c = bias.len();
        let mut o = 0;
        while o < c {
            let n = LANES.min(c - o);
            let b = load(bias[o..].as_ptr(), n);
            // t = A^T m (2 x 4), column by column (A^T = [[1, 1, 1, 0], [0, 1, -1, -1]]);
            // then t A.
            let mut t = [[[0f32; LANES]; 4]; 2];
            // `j` is the tile column: it picks the loads and the output column.
            #[allow(clippy::needless_range_loop)]
            for j in 0..4 {
                let [m0, m1, m2, m3] = load_column(m, j, o, n);
                for l in 0..LANES {
                    t[0][j][l] = m0[l] + m1[l] + m2[l];
                    t[1][j][l] = m1[l] - m2[l] - m3[l];
                }
            }
            for (i, r) in t.iter().enumerate() {
                let mut v = [[0f32; LANES]; 2];
                for l in 0..LANES {
                    v[0][l] = r[0][l] + r[1][l] + r[2][l] + b[l];
                    v[1][l] = r[1][l] - r[2][l] - r[3][l] + b[l];
                    if relu {
                        v[0][l] = v[0][l].max(0.0);
                        v[1][l] = v[1][l].max(0.0);
                    }
                }
                store(y[2 * i].add(o), &v[0], n);
                store(y[2 * i + 1].add(o), &v[1], n);
            }
            o += n;
        }
    }
}

/// Defines a function dispatching to `body` compiled for AVX-512, AVX2 + FMA or the
/// baseline, so the per-channel loops vectorise (as `kernels` does for its kernels).
macro_rules! dispatch {
    ($name:ident, $body:ident, ($($arg:ident : $ty:ty),*)) => {
        /// See the body function of the same shape.
        ///
        /// # Safety
        /// As the body function's.
        unsafe fn $name(isa: Isa, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
            unsafe fn v512($($arg: $ty),*) {
                // SAFETY: the caller's contract, passed on.
                unsafe { $body($($arg),*) }
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn v256($($arg: $ty),*) {
                // SAFETY: the caller's contract, passed on.
                unsafe { $body($($arg),*) }
            }
            // SAFETY: the token's level is one the CPU has every feature of (its
            // invariant); the pointer contract is the caller's.
            unsafe {
                match isa.level() {
                    #[cfg(target_arch = "x86_64")]
                    IsaLevel::Avx512 => v512($($arg),*),
                    #[cfg(target_arch = "x86_64")]
                    IsaLevel::Avx2 => v256($($arg),*),
                    _ => $body($($arg),*),
                }
            }
        }
    };
}

dispatch!(input_portable, input_body, (d: &[*const f32; 16], u: &[*mut f32; 16], c: usize));
dispatch!(output_portable, output_body, (m: &[*const f32; 16], y: &[*mut f32; 4], bias: &[f32], relu: bool));

/// [`input_body`] for every channel: AVX-512 intrinsics on the whole 16-channel
/// groups, the portable body on the rest.
///
/// # Safety
/// As [`input_body`]'s; `isa` is supported by this CPU.
unsafe fn input_transform(isa: Isa, d: &[*const f32; 16], u: &[*mut f32; 16], c: usize) {
    // SAFETY: the caller's contract; an Avx512 token proves AVX-512F, and the portable
    // rest starts `done` channels into every row.
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa.level() == IsaLevel::Avx512 {
            let done = avx512::input(d, u, c);
            if done < c {
                let d = d.map(|p| p.add(done));
                let u = u.map(|p| p.add(done));
                input_portable(isa, &d, &u, c - done);
            }
            return;
        }
        input_portable(isa, d, u, c)
    }
}

/// [`output_body`] for every channel: AVX-512 intrinsics on the whole 16-channel
/// groups, the portable body on the rest.
///
/// # Safety
/// As [`output_body`]'s; `isa` is supported by this CPU.
unsafe fn output_transform(
    isa: Isa,
    m: &[*const f32; 16],
    y: &[*mut f32; 4],
    bias: &[f32],
    relu: bool,
) {
    // SAFETY: as in `input_transform`.
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa.level() == IsaLevel::Avx512 {
            let done = avx512::output(m, y, bias, relu);
            if done < bias.len() {
                let m = m.map(|p| p.add(done));
                let y = y.map(|p| p.add(done));
                output_portable(isa, &m, &y, &bias[done..], relu);
            }
            return;
        }
        output_portable(isa, m, y, bias, relu)
    }
}

/// The transforms with AVX-512 intrinsics. The portable bodies, compiled for
/// AVX-512, keep their 4x4 tiles of 16-lane arrays on the stack and copy them
/// through `memmove` (`perf`: ~3% of an ORTrack-D frame); here the 16 + 4 vectors
/// of a tile live in registers.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// `B^T d B` on the whole 16-channel groups of `c`; returns the channels done.
    ///
    /// # Safety
    /// As [`super::input_body`]'s; the CPU has AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn input(d: &[*const f32; 16], u: &[*mut f32; 16], c: usize) -> usize {
        // SAFETY: the caller's contract; every access is at channels `ch..ch + 16 <= c`.
        unsafe {
            let mut ch = 0;
            while ch + 16 <= c {
                let mut t = [[_mm512_setzero_ps(); 4]; 4];
                for j in 0..4 {
                    let d0 = _mm512_loadu_ps(d[j].add(ch));
                    let d1 = _mm512_loadu_ps(d[4 + j].add(ch));
                    let d2 = _mm512_loadu_ps(d[8 + j].add(ch));
                    let d3 = _mm512_loadu_ps(d[12 + j].add(ch));
                    t[0][j] = _mm512_sub_ps(d0, d2);
                    t[1][j] = _mm512_add_ps(d1, d2);
                    t[2][j] = _mm512_sub_ps(d2, d1);
                    t[3][j] = _mm512_sub_ps(d1, d3);
                }
                for (i, r) in t.iter().enumerate() {
                    _mm512_storeu_ps(u[4 * i].add(ch), _mm512_sub_ps(r[0], r[2]));
                    _mm512_storeu_ps(u[4 * i + 1].add(ch), _mm512_add_ps(r[1], r[2]));
                    _mm512_storeu_ps(u[4 * i + 2].add(ch), _mm512_sub_ps(r[2], r[1]));
                    _mm512_storeu_ps(u[4 * i + 3].add(ch), _mm512_sub_ps(r[1], r[3]));
                }
                ch += 16;
            }
            ch
        }
    }

    /// `A^T m A` + bias (+ ReLU) on the whole 16-channel groups of `bias.len()`;
    /// returns the channels done.
    ///
    /// # Safety
    /// As [`super::output_body`]'s; the CPU has AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn output(
        m: &[*const f32; 16],
        y: &[*mut f32; 4],
        bias: &[f32],
        relu: bool,
    ) -> usize {
        // SAFETY: the caller's contract; every access is at channels `o..o + 16 <= c`.
        unsafe {
            let c = bias.len();
            let mut o = 0;
            while o + 16 <= c {
                let b = _mm512_loadu_ps(bias.as_ptr().add(o));
                let mut t = [[_mm512_setzero_ps(); 4]; 2];
                for j in 0..4 {
                    let m0 = _mm512_loadu_ps(m[j].add(o));
                    let m1 = _mm512_loadu_ps(m[4 + j].add(o));
                    let m2 = _mm512_loadu_ps(m[8 + j].add(o));
                    let m3 = _mm512_loadu_ps(m[12 + j].add(o));
                    t[0][j] = _mm512_add_ps(_mm512_add_ps(m0, m1), m2);
                    t[1][j] = _mm512_sub_ps(_mm512_sub_ps(m1, m2), m3);
                }
                for (i, r) in t.iter().enumerate() {
                    let mut v0 = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(r[0], r[1]), r[2]), b);
                    let mut v1 = _mm512_add_ps(_mm512_sub_ps(_mm512_sub_ps(r[1], r[2]), r[3]), b);
                    if relu {
                        v0 = _mm512_max_ps(v0, _mm512_setzero_ps());
                        v1 = _mm512_max_ps(v1, _mm512_setzero_ps());
                    }
                    _mm512_storeu_ps(y[2 * i].add(o), v0);
                    _mm512_storeu_ps(y[2 * i + 1].add(o), v1);
                }
                o += 16;
            }
            o
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rand(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s as f32 / u32::MAX as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Direct 3x3 / pad 1 convolution in f64, im2col weight order.
    #[allow(clippy::too_many_arguments)]
    fn direct(
        src: &[f32],
        ld: usize,
        fs: usize,
        w: &[f32],
        b: &[f32],
        cin: usize,
        cout: usize,
        relu: bool,
    ) -> Vec<f64> {
        let mut out = vec![0f64; fs * fs * cout];
        for y in 0..fs {
            for x in 0..fs {
                for o in 0..cout {
                    let mut acc = b[o] as f64;
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let (sy, sx) =
                                (y as isize + ky as isize - 1, x as isize + kx as isize - 1);
                            if sy < 0 || sx < 0 || sy >= fs as isize || sx >= fs as isize {
                                continue;
                            }
                            let row = &src[(sy as usize * fs + sx as usize) * ld..];
                            for c in 0..cin {
                                acc +=
                                    row[c] as f64 * w[o * 9 * cin + (ky * 3 + kx) * cin + c] as f64;
                            }
                        }
                    }
                    out[(y * fs + x) * cout + o] = if relu { acc.max(0.0) } else { acc };
                }
            }
        }
        out
    }

    /// `run_batch` reads the input maps and writes the scratch and the output maps
    /// through raw pointers: sizes whose products overflow (an output stride with
    /// `15 ldc + cout` wrapping to 3, which passed a wrapping check and put pixel 1 at
    /// a wild address; `fs = 2^32`, where `fs x fs` wraps to 0) and maps or scratch one
    /// value short are refused before anything is written.
    #[test]
    fn run_batch_refuses_maps_and_scratch_that_do_not_fit() {
        let isa = Isa::detect();
        let (gemm, pool) = (Gemm::new(isa), Workers::new(1).unwrap());
        let (cin, cout) = (3usize, 2usize);
        let (w, b) = (rand(cout * 9 * cin, 1), [0.5f32; 2]);
        let conv = WinogradConv3x3::new(isa, Precision::Fp32, &w, &b, cin, cout);
        let (src_ok, dst_ok) = (4 * 4 * cin, 4 * 4 * cout);
        // 15 x this = 1 (mod 2^64).
        let wrap15 = 0xEEEE_EEEE_EEEE_EEEFusize;
        assert_eq!(15usize.wrapping_mul(wrap15), 1);
        // (fs, src length, dst length, dst row stride, scratch for fs)
        let cases = [
            (4usize, src_ok, 3usize, wrap15, 4usize),
            (1 << 32, 0, 0, cout, 2),
            (4, src_ok - 1, dst_ok, cout, 4),
            (4, src_ok, dst_ok - 1, cout, 4),
            (4, src_ok, dst_ok, cout, 2),
        ];
        for (i, &(fs, sl, dl, ldc, sfs)) in cases.iter().enumerate() {
            let src = vec![1f32; sl];
            let mut dst = vec![0f32; dl];
            let mut scratch = WinogradScratch::new(sfs, cin, cout);
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                conv.run(
                    &gemm,
                    &pool,
                    fs,
                    &src,
                    cin,
                    &mut dst,
                    ldc,
                    false,
                    &mut scratch,
                )
            }));
            assert!(r.is_err(), "case {i} was accepted");
            assert!(dst.iter().all(|&x| x == 0.0), "case {i} wrote its output");
            assert!(
                scratch.u.iter().chain(&scratch.m).all(|&x| x == 0.0),
                "case {i} wrote its scratch"
            );
        }
        // The exact sizes are accepted.
        let (src, mut dst) = (vec![1f32; src_ok], vec![0f32; dst_ok]);
        let mut scratch = WinogradScratch::new(4, cin, cout);
        conv.run(
            &gemm,
            &pool,
            4,
            &src,
            cin,
            &mut dst,
            cout,
            false,
            &mut scratch,
        );
    }

    #[test]
    fn matches_the_direct_convolution_on_every_instruction_set() {
        // Channel counts off the panel and vector widths, a strided input, both
        // activations, and map sides of the demo (8) and paper (16) heads.
        for &(fs, cin, cout, ld, relu) in &[
            (8usize, 64usize, 32usize, 64usize, true),
            (4, 13, 37, 20, false),
            (6, 20, 37, 24, true),
            (16, 48, 70, 3 * 48, true),
            (2, 5, 3, 5, false),
        ] {
            let src = rand((fs * fs - 1) * ld + cin, 1 + fs as u32);
            let w = rand(cout * 9 * cin, 2);
            let b = rand(cout, 3);
            let want = direct(&src, ld, fs, &w, &b, cin, cout, relu);
            for (isa, precision) in Isa::all_supported()
                .into_iter()
                .flat_map(|i| [(i, Precision::Fp32), (i, Precision::Int8)])
            {
                let conv = WinogradConv3x3::new(isa, precision, &w, &b, cin, cout);
                let gemm = Gemm::new(isa);
                let mut scratch = WinogradScratch::new(fs, cin, cout);
                let ldc = cout + 3;
                let mut dst = vec![f32::NAN; fs * fs * ldc];
                for threads in [1, 2] {
                    let pool = Workers::new(threads).unwrap();
                    conv.run(
                        &gemm,
                        &pool,
                        fs,
                        &src,
                        ld,
                        &mut dst,
                        ldc,
                        relu,
                        &mut scratch,
                    );
                    let scale = want.iter().fold(0f64, |a, v| a.max(v.abs()));
                    // fp32: summation order only. int8: 8-bit rows of U and 7-bit
                    // filter columns, each rounding error up to half a step of its
                    // row's / column's range; measured 1.4-2.6% of the output range
                    // on these uniform random data (few channels: little averaging).
                    let tol = match precision {
                        Precision::Fp32 => 1e-5,
                        Precision::Int8 => 5e-2,
                    };
                    let mut worst = 0f64;
                    for p in 0..fs * fs {
                        for o in 0..cout {
                            let d = (dst[p * ldc + o] as f64 - want[p * cout + o]).abs();
                            worst = worst.max(d / scale.max(1.0));
                            assert!(
                                d <= tol * scale.max(1.0),
                                "fs {fs} cin {cin} cout {cout} {isa:?} {precision} threads {threads}: pixel {p} channel {o}: {} vs {}",
                                dst[p * ldc + o],
                                want[p * cout + o]
                            );
                        }
                    }
                    if precision == Precision::Int8 {
                        assert!(worst > 0.0, "the int8 path must differ from fp32");
                    }
                    // The padding columns past cout are not written.
                    assert!(dst[cout..ldc].iter().all(|v| v.is_nan()));
                }
            }
        }
    }
}
