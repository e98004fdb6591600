//! Micro-benchmark: the engine's packed GEMM against the `gemm` crate at the
//! ORTrack-DeiT shapes, 1 and 2 threads, and the GELU / softmax kernels. Run by hand:
//! `cargo run --release -p ortrack --example engine_gemm_shapes [-- REPS]`.

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(50);
    print!("{}", ortrack::engine::bench::kernel_report(reps));
}
