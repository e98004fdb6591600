//! Video sources do not allocate per frame: a counting global allocator sees
//! zero Rust allocations while frames 2..20 of an MP4 and every frame but
//! the first of a Y4M stream are decoded and converted to RGB. (OpenH264's
//! own picture buffers are C++ allocations made once when the stream starts.)
//!
//! One test only in this binary, so no other test allocates concurrently.

use std::path::Path;

use ortrack::data::FrameSource;

#[global_allocator]
static GLOBAL: ortrack_testing::CountingAllocator = ortrack_testing::CountingAllocator::new();

/// Allocations while decoding frames `from..to` of `name`.
fn allocations(name: &str, from: usize, to: usize) -> usize {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/video")
        .join(name);
    let mut src = FrameSource::open(&path).unwrap();
    for _ in 0..from {
        src.next_frame().unwrap().unwrap();
    }
    let mut sum = 0u64;
    let n = GLOBAL.count(|| {
        for _ in from..to {
            let f = src.next_frame().unwrap().unwrap();
            sum += u64::from(f.image.as_raw()[0]);
        }
    });
    std::hint::black_box(sum);
    n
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
