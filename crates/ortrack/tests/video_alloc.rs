//! Video sources do not allocate per frame: a counting global allocator sees
//! zero Rust allocations while frames 2..20 of an MP4 and every frame but
//! the first of a Y4M stream are decoded and converted to RGB. (OpenH264's
//! own picture buffers are C++ allocations made once when the stream starts.)
//!
//! One test only in this binary, so no other test allocates concurrently.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use ortrack::data::FrameSource;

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

/// Allocations while decoding frames `from..to` of `name`.
fn allocations(name: &str, from: usize, to: usize) -> usize {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/video")
        .join(name);
    let mut src = FrameSource::open(&path).unwrap();
    for _ in 0..from {
        src.next_frame().unwrap().unwrap();
    }
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    let mut sum = 0u64;
    for _ in from..to {
        let f = src.next_frame().unwrap().unwrap();
        sum += u64::from(f.image.as_raw()[0]);
    }
    COUNTING.store(false, Ordering::SeqCst);
    std::hint::black_box(sum);
    ALLOCS.load(Ordering::SeqCst)
}

#[test]
fn decoding_allocates_nothing_per_frame() {
    assert_eq!(
        allocations("baseline_faststart.mp4", 2, 20),
        0,
        "baseline MP4"
    );
    assert_eq!(
        allocations("main_bframes_moov_at_end.mp4", 2, 20),
        0,
        "B-frame MP4"
    );
    assert_eq!(allocations("clip_96x64.y4m", 1, 3), 0, "Y4M");
}
