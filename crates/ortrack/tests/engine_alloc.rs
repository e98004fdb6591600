//! The fast engine does not allocate per frame: a counting global allocator sees
//! zero allocations in the engine over many forward passes after warm-up.
//!
//! The count must be exactly zero at 1 and at 2 threads: the engine's pool
//! (`engine::pool`) publishes borrowed jobs without allocating.
//!
//! One test only in this binary, so no other test allocates concurrently.

use ortrack::engine::{FastNetwork, SyntheticWeights};
use ortrack::network::ModelConfig;
use ortrack::network::{HeadMaps, TrackingNetwork};

#[global_allocator]
static GLOBAL: ortrack_testing::CountingAllocator = ortrack_testing::CountingAllocator::new();

#[test]
fn forward_does_not_allocate_after_warm_up() {
    // A reduced model keeps the test fast; the code path is the same for any size.
    let cfg = ModelConfig {
        family: Default::default(),
        embed_dim: 64,
        depth: 2,
        num_heads: 2,
        mlp_ratio: 4,
        patch_size: 16,
        template_size: 64,
        search_size: 128,
        head_channels: 64,
    };
    let w = SyntheticWeights::new(&cfg, 5);
    for threads in [1, 2] {
        let mut net = FastNetwork::new(&cfg, &w, threads).unwrap();
        let z = vec![0.3f32; 3 * 64 * 64];
        let x = vec![-0.2f32; 3 * 128 * 128];
        let mut out = HeadMaps::default();
        for _ in 0..3 {
            net.forward(&z, &x, &mut out).unwrap();
        }
        let passes = 130;
        let n = GLOBAL.count(|| {
            for _ in 0..passes {
                net.forward(&z, &x, &mut out).unwrap();
            }
        });
        assert_eq!(
            n, 0,
            "{n} heap allocations in {passes} forward passes at {threads} thread(s)"
        );
        // The passes did run: the maps are filled with valid probabilities.
        assert!(out.score.iter().all(|&s| (1e-4..=1.0 - 1e-4).contains(&s)));
    }
}
