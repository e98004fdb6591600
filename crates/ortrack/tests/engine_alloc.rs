//! The fast engine does not allocate per frame: a counting global allocator sees
//! zero allocations in the engine over many forward passes after warm-up.
//!
//! The count must be exactly zero at 1 and at 2 threads: the engine's pool
//! (`engine::pool::Workers`) publishes borrowed jobs without allocating.
//!
//! One test only in this binary, so no other test allocates concurrently.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use ortrack::engine::{FastNetwork, SyntheticWeights};
use ortrack::network::ModelConfig;
use ortrack::network::{HeadMaps, TrackingNetwork};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn forward_does_not_allocate_after_warm_up() {
    // A reduced model keeps the test fast; the code path is the same for any size.
    let cfg = ModelConfig {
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
        ALLOCS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        let passes = 130;
        for _ in 0..passes {
            net.forward(&z, &x, &mut out).unwrap();
        }
        COUNTING.store(false, Ordering::SeqCst);
        let n = ALLOCS.load(Ordering::SeqCst);
        assert_eq!(
            n, 0,
            "{n} heap allocations in {passes} forward passes at {threads} thread(s)"
        );
        // The passes did run: the maps are filled with valid probabilities.
        assert!(out.score.iter().all(|&s| (1e-4..=1.0 - 1e-4).contains(&s)));
    }
}
