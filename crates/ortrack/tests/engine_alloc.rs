//! The fast engine does not allocate per frame: a counting global allocator sees
//! zero allocations in the engine over many forward passes after warm-up.
//!
//! The count must be exactly zero at 1 and at 2 threads: the engine's pool
//! (`engine::pool`) publishes borrowed jobs without allocating.
//!
//! One test only in this binary, so no other test allocates concurrently.

use ortrack::engine::{FastNetwork, Precision, SyntheticWeights};
use ortrack::network::{BackboneFamily, ModelConfig};
use ortrack::network::{HeadMaps, TrackingNetwork};
use ortrack::Isa;

#[global_allocator]
static GLOBAL: ortrack_testing::CountingAllocator = ortrack_testing::CountingAllocator::new();

#[test]
fn forward_does_not_allocate_after_warm_up() {
    // Reduced models keep the test fast; the code path is the same for any size. Both
    // block families: DeiT/ViT (patch 16) and EVA-02 (patch 14, SwiGLU, no final norm).
    let vit = ModelConfig {
        family: BackboneFamily::Vit,
        embed_dim: 64,
        depth: 2,
        num_heads: 2,
        mlp_ratio: 4,
        patch_size: 16,
        template_size: 64,
        search_size: 128,
        head_channels: 64,
    };
    let eva = ModelConfig {
        family: BackboneFamily::Eva,
        patch_size: 14,
        template_size: 56,
        search_size: 112,
        ..vit.clone()
    };
    let runs = [(&vit, 1), (&vit, 2), (&eva, 1), (&eva, 2)]
        .into_iter()
        .flat_map(|(c, t)| [(c, t, Precision::Fp32), (c, t, Precision::Int8)]);
    for (cfg, threads, precision) in runs {
        let w = SyntheticWeights::new(cfg, 5);
        let mut net =
            FastNetwork::with_precision(cfg, &w, threads, Isa::detect(), precision).unwrap();
        let z = vec![0.3f32; 3 * cfg.template_size * cfg.template_size];
        let x = vec![-0.2f32; 3 * cfg.search_size * cfg.search_size];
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
            "{n} heap allocations in {passes} forward passes at {threads} thread(s), {:?} {precision}",
            cfg.family
        );
        // The passes did run: the maps are filled with valid probabilities.
        assert!(out.score.iter().all(|&s| (1e-4..=1.0 - 1e-4).contains(&s)));
    }
}
