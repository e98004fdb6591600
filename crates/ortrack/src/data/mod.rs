//! Frames and boxes in: image loading, frame views, sequences on disk and the
//! synthetic occlusion benchmark.
