//! Micro-benchmark of the engine's kernels at the network's shapes (behind
//! [`super::bench::kernel_report`]; the kernels themselves are private to the crate).

use std::fmt::Write as _;
use std::time::Instant;

use super::gemm::{Activation, Gemm, MatMul, PackedB};
use super::pool::Workers;
use crate::isa::Isa;

/// The median of `reps` timed runs of `f`, in seconds.
fn median_secs(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Times the engine's packed GEMM against the `gemm` crate at the ORTrack-DeiT
/// shapes on 1 and 2 threads, and the GELU / softmax kernels, `reps` runs each
/// (medians); returns the report as text. Run by hand:
/// `cargo run --release -p ortrack --example engine_gemm_shapes [-- REPS]`.
pub fn kernel_report(reps: usize) -> String {
    let reps = reps.max(1);
    let mut out = String::new();
    let isa = Isa::detect();
    let g = Gemm::new(isa);
    let _ = writeln!(
        out,
        "isa {isa}; median of {reps} runs; GFLOP/s in parentheses"
    );
    let _ = writeln!(
        out,
        "{:<22} {:>18} {:>18} {:>18} {:>18}",
        "m x n x k", "ours 1t", "gemm 1t", "ours 2t", "gemm 2t"
    );
    let shapes = [
        ("qkv", 320, 576, 192),
        ("proj", 320, 192, 192),
        ("fc1", 320, 768, 192),
        ("fc2", 320, 192, 768),
        ("attn q k^T", 32, 320, 64),
        ("attn p v", 32, 64, 320),
        ("head conv1", 256, 768, 1728),
        ("head conv2", 256, 128, 2304),
        ("patch embed", 320, 192, 768),
    ];
    {
        use super::kernels;
        let v0: Vec<f32> = (0..320 * 768)
            .map(|i| (i % 101) as f32 * 0.05 - 2.5)
            .collect();
        let mut v = v0.clone();
        let t = Instant::now();
        for _ in 0..reps {
            v.copy_from_slice(&v0);
            kernels::gelu(isa, &mut v);
        }
        let _ = writeln!(
            out,
            "gelu 320x768: {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        let t = Instant::now();
        for _ in 0..reps {
            v.copy_from_slice(&v0);
            for row in v.chunks_exact_mut(768) {
                for c in row.chunks_exact_mut(32) {
                    kernels::gelu(isa, c);
                }
            }
        }
        let _ = writeln!(
            out,
            "gelu 320x768 in 32-wide tiles: {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        let mut s: Vec<f32> = (0..960 * 320)
            .map(|i| (i % 37) as f32 * 0.1 - 2.0)
            .collect();
        let t = Instant::now();
        for _ in 0..reps {
            for row in s.chunks_exact_mut(320) {
                std::hint::black_box(kernels::softmax_numerator(isa, row));
            }
        }
        let _ = writeln!(
            out,
            "softmax numerator 960 rows x 320: {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        let mut q = super::qgemm::QRows::zeros(320, 768);
        let t = Instant::now();
        for _ in 0..reps {
            for (r, row) in v0.chunks_exact(768).enumerate() {
                q.quantize_row(isa, r, row);
            }
        }
        let _ = writeln!(
            out,
            "int8 quantisation 320x768: {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        // Attention's V per head and frame: 320 tokens x 64 channels of the qkv rows.
        let qkv: Vec<f32> = (0..320 * 576)
            .map(|i| (i % 89) as f32 * 0.03 - 1.3)
            .collect();
        let mut vq = super::qgemm::PackedQ::zeros(320, 64, 0);
        let t = Instant::now();
        for _ in 0..reps {
            vq.refill(isa, &qkv[384..], 576, 1);
        }
        let _ = writeln!(
            out,
            "int8 V refill 320x64: {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
    }
    out.push_str(&attention_report(isa, reps));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("rayon threads");
    for (name, m, n, k) in shapes {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 17) as f32 * 0.01).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 13) as f32 * 0.01).collect();
        let pb = PackedB::from_strided(isa, &b, k, n, n, 1);
        let mut c = vec![0f32; m * n];
        let flop = 2.0 * (m * n * k) as f64;
        let mut row = Vec::new();
        for threads in [1usize, 2] {
            let workers = Workers::new(threads).expect("engine threads");
            workers.set_hot(true);
            let mm = MatMul {
                m,
                a: &a,
                lda: k,
                b: &pb,
                ldc: n,
                accumulate: false,
                act: Activation::None,
            };
            let ours = median_secs(reps, || {
                g.run_par(&mm, &mut c, &workers);
            });
            let par = if threads == 1 {
                ::gemm::Parallelism::None
            } else {
                ::gemm::Parallelism::Rayon(threads)
            };
            let theirs = median_secs(reps, || {
                // SAFETY: row-major m x k, k x n, m x n buffers of the right sizes.
                pool.install(|| unsafe {
                    ::gemm::gemm(
                        m,
                        n,
                        k,
                        c.as_mut_ptr(),
                        1,
                        n as isize,
                        false,
                        a.as_ptr(),
                        1,
                        k as isize,
                        b.as_ptr(),
                        1,
                        n as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        par,
                    )
                });
            });
            row.push((ours, flop / ours / 1e9));
            row.push((theirs, flop / theirs / 1e9));
        }
        let cell = |(s, gf): (f64, f64)| format!("{:7.1} us ({:5.1})", s * 1e6, gf);
        let _ = writeln!(
            out,
            "{:<22} {:>18} {:>18} {:>18} {:>18}",
            format!("{name} {m}x{n}x{k}"),
            cell(row[0]),
            cell(row[1]),
            cell(row[2]),
            cell(row[3])
        );
    }
    // The MLP's first product with its activation in the epilogue, against the bare
    // product (1 thread): what GELU (ORTrack-DeiT) and SwiGLU (ORTrack-Eva) cost.
    let workers = Workers::new(1).expect("engine thread");
    for (name, n, act) in [
        ("fc1 + GELU", 768, Activation::Gelu),
        ("fc1 + SwiGLU", 1024, Activation::SwiGlu { hidden: 512 }),
    ] {
        let (m, k) = (320, 192);
        let a: Vec<f32> = (0..m * k).map(|i| (i % 17) as f32 * 0.01 - 0.08).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 13) as f32 * 0.01 - 0.06).collect();
        let pb = PackedB::from_strided(isa, &b, k, n, n, 1);
        let mut c = vec![0f32; m * n];
        let mut time = |act| {
            let mm = MatMul {
                m,
                a: &a,
                lda: k,
                b: &pb,
                ldc: n,
                accumulate: false,
                act,
            };
            median_secs(reps, || {
                g.run_par_rows(&mm, &mut c, &workers, |_, _| {});
            })
        };
        let (bare, with) = (time(Activation::None), time(act));
        let _ = writeln!(
            out,
            "{name} {m}x{n}x{k}, 1t: {:.1} us, bare product {:.1} us, activation {:.1} us",
            with * 1e6,
            bare * 1e6,
            (with - bare) * 1e6
        );
    }
    out.push_str(&int8_report(isa, reps));
    out
}

/// One block's fp32 attention at the ORTrack-DeiT shape (320 tokens, 3 heads of 64:
/// K^T and V packing, the score products, softmax, the products with V), the fastest
/// of `reps` runs at 1 and 2 threads: the stage `ortrack bench --profile` calls
/// "attention", without the rest of a frame around it.
fn attention_report(isa: Isa, reps: usize) -> String {
    use super::network::{attention, Values, QUERY_BLOCK_MAX};
    use super::qgemm::QGemm;
    let (t, d, heads) = (320usize, 192usize, 3usize);
    let hd = d / heads;
    let qkv: Vec<f32> = (0..t * 3 * d)
        .map(|i| ((i * 7919) % 1009) as f32 / 1009.0 - 0.5)
        .collect();
    let (g, qg) = (Gemm::new(isa), QGemm::new(isa));
    let mut out = String::new();
    for threads in [1usize, 2] {
        let nt = Workers::new(threads).expect("engine threads");
        nt.set_hot(true);
        let mut kt: Vec<PackedB> = (0..heads).map(|_| PackedB::zeros(isa, hd, t)).collect();
        let mut v: Vec<PackedB> = (0..heads).map(|_| PackedB::zeros(isa, t, hd)).collect();
        let mut scores = vec![0f32; threads * QUERY_BLOCK_MAX * t];
        let mut attn = vec![0f32; t * d];
        let best = (0..reps)
            .map(|_| {
                let s = Instant::now();
                attention(
                    isa,
                    (&g, &qg),
                    &nt,
                    &mut kt,
                    Values::Fp32(&mut v),
                    &qkv,
                    &mut attn,
                    &mut scores,
                    (t, d, heads, hd),
                    0,
                );
                s.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        let flop = 2.0 * 2.0 * (heads * t * t * hd) as f64;
        let _ = writeln!(
            out,
            "attention 320 tokens x 3 heads, fp32, {threads}t: {:.1} us ({:.1} GFLOP/s in the products), fastest of {reps}",
            best * 1e6,
            flop / best / 1e9
        );
    }
    out
}

/// The int8 GEMM (quantisation of `A` included) against the fp32 GEMM, both split
/// by rows as the network runs them, at the ORTrack-DeiT block shapes.
fn int8_report(isa: Isa, reps: usize) -> String {
    use super::qgemm::{PackedQ, QGemm, QMatMul, QRows};
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<22} {:>18} {:>18} {:>18} {:>18}",
        "int8 vs fp32", "fp32 1t", "int8 1t", "fp32 2t", "int8 2t"
    );
    let (g, qg) = (Gemm::new(isa), QGemm::new(isa));
    for (name, m, n, k) in [
        ("qkv", 320, 576, 192),
        ("proj", 320, 192, 192),
        ("fc1", 320, 768, 192),
        ("fc2", 320, 192, 768),
        ("head conv1", 256, 768, 1728),
    ] {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 17) as f32 * 0.01 - 0.08).collect();
        let w: Vec<f32> = (0..k * n).map(|i| (i % 13) as f32 * 0.01 - 0.06).collect();
        let pb = PackedB::from_linear(isa, &w, n, k, None);
        let pq = PackedQ::from_linear(&w, n, k, None);
        let mut q = QRows::zeros(m, k);
        let mut c = vec![0f32; m * n];
        let flop = 2.0 * (m * n * k) as f64;
        let mut row = Vec::new();
        for threads in [1usize, 2] {
            let workers = Workers::new(threads).expect("engine threads");
            workers.set_hot(true);
            let mm = MatMul {
                m,
                a: &a,
                lda: k,
                b: &pb,
                ldc: n,
                accumulate: false,
                act: Activation::None,
            };
            let f = median_secs(reps, || {
                g.run_par_rows(&mm, &mut c, &workers, |_, _| {});
            });
            let i8t = median_secs(reps, || {
                for r in 0..m {
                    q.quantize_row(isa, r, &a[r * k..(r + 1) * k]);
                }
                let mm = QMatMul {
                    m,
                    a: q.rows_from(0),
                    b: &pq,
                    ldc: n,
                    accumulate: false,
                    act: Activation::None,
                };
                qg.run_par_rows(&mm, &mut c, &workers, |_, _| {});
            });
            row.push((f, flop / f / 1e9));
            row.push((i8t, flop / i8t / 1e9));
        }
        let cell = |(s, gf): (f64, f64)| format!("{:7.1} us ({:5.1})", s * 1e6, gf);
        let _ = writeln!(
            out,
            "{:<22} {:>18} {:>18} {:>18} {:>18}",
            format!("{name} {m}x{n}x{k}"),
            cell(row[0]),
            cell(row[1]),
            cell(row[2]),
            cell(row[3])
        );
    }
    out
}
