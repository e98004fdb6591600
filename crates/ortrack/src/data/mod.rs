//! Frames and boxes in: image loading, frame views, sequences on disk, the
//! one box-file reader ([`boxfile`]) and the dataset formats that evaluation
//! and training share ([`datasets`]), and the synthetic occlusion benchmark.

pub mod boxfile;
pub mod datasets;
pub mod draw;
pub mod frame;
pub mod frame_dir;
pub mod frame_writer;
pub mod synth;
pub mod video;

pub use frame::{Frame, FrameBuf, FrameError};
pub use frame_dir::{FrameDir, FrameDirError};
pub use frame_writer::{FrameWriter, FrameWriterError, FrameWriterOptions};
pub use video::{FrameSource, Frames, SourceFrame, VideoError};
