//! Quick forward-latency check of the engine on random ORTrack-DeiT-shaped weights.
//! `cargo run --release -p ortrack --example engine_speed [-- THREADS ITERS DEPTH]`.

use std::time::Instant;

use ortrack::engine::{FastNetwork, SyntheticWeights};
use ortrack::network::ModelConfig;
use ortrack::network::{HeadMaps, TrackingNetwork};

fn main() {
    let arg = |i: usize, d: usize| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let (threads, iters, depth) = (arg(1, 2), arg(2, 30), arg(3, 12));
    let cfg = ModelConfig {
        depth,
        ..ModelConfig::ortrack_deit()
    };
    let w = SyntheticWeights::new(&cfg, 1);
    let mut net = FastNetwork::new(&cfg, &w, threads).unwrap();
    let z = vec![0.1f32; 3 * 128 * 128];
    let x = vec![0.2f32; 3 * 256 * 256];
    let mut out = HeadMaps::default();
    for _ in 0..5 {
        net.forward(&z, &x, &mut out).unwrap();
    }
    let mut ts = Vec::new();
    let mut prof = vec![0f64; net.last_profile().len()];
    for _ in 0..iters {
        let t = Instant::now();
        net.forward(&z, &x, &mut out).unwrap();
        ts.push(t.elapsed().as_secs_f64() * 1e3);
        for (a, (_, s)) in prof.iter_mut().zip(net.last_profile()) {
            *a += s;
        }
    }
    ts.sort_by(f64::total_cmp);
    println!(
        "isa {} threads {threads} depth {depth}: median {:.2} ms, min {:.2} ms",
        net.isa(),
        ts[ts.len() / 2],
        ts[0]
    );
    for ((name, _), s) in net.last_profile().iter().zip(&prof) {
        if name.starts_with("block  0") || !name.starts_with("block") {
            println!("  {name:<45} {:7.3} ms", s / iters as f64 * 1e3);
        }
    }
}
