//! # ortrack
//!
//! A Rust implementation of ORTrack ("Learning Occlusion-Robust Vision Transformers
//! for Real-Time UAV Tracking", CVPR 2025): the single-stream ViT-tiny tracker, its
//! official checkpoints, the online tracker, UAV benchmarks and metrics, teacher
//! training with occlusion-robust representations (ORR) and adaptive feature-based
//! knowledge distillation (AFKD).
//!
//! Tracking a sequence takes a network and a tracker:
//!
//! ```no_run
//! use ortrack::{load_network, EngineKind, FrameDir, Precision, Tracker, TrackerParams};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let net = load_network("ORTrack-DeiT.pth.tar", EngineKind::Fast, Precision::Fp32, 1)?;
//! let mut tracker = Tracker::new(net, TrackerParams::default())?;
//! let frames = FrameDir::open("sequence/img")?;
//! tracker.initialize(&frames.load(0)?.view(), [237.0, 191.0, 46.0, 31.0])?;
//! for i in 1..frames.len() {
//!     let p = tracker.track(&frames.load(i)?.view())?;
//!     println!("{:?} {:.3}", p.bbox, p.score);
//! }
//! # Ok(()) }
//! ```
//!
//! The modules follow the data flow; the contract every implementation of the
//! network shares is a leaf ([`network`]), its two implementations ([`model`],
//! [`engine`]) depend on it and not on each other, and [`backend`] picks one.
//!
//! | module | what it holds |
//! | --- | --- |
//! | [`data`] | frames in (images, sequences, video, the synthetic benchmark), box files and dataset formats, annotated frames out |
//! | [`preprocess`] | crops (`sample_target`), OpenCV-exact resizing, normalisation |
//! | [`network`] | the contract: `ModelConfig` (DeiT/ViT or EVA-02 blocks), the parameter schema, `TrackingNetwork`, `HeadMaps`, profile |
//! | [`checkpoint`] | reading and writing weights: `.pth` / `.pth.tar`, safetensors, `.npz` |
//! | [`model`] | the network on candle (training, GPU, reference) |
//! | [`engine`] | the fast CPU inference engine of the same network |
//! | [`backend`] | choosing one of the two (`EngineKind`, `load_network`) |
//! | [`isa`] | the CPU instruction-set token every SIMD path dispatches on |
//! | [`files`] | the one writer of output files (atomic, links followed, `-` for stdout) |
//! | [`cancel`] | SIGINT / SIGTERM as a flag the long loops poll |
//! | [`tracker`] | the online tracker and the one tracking loop (track, eval, demo) over any frame source |
//! | [`eval`] | benchmark readers, metrics, analysis, plots |
//! | [`train`] | sampling, augmentation, masking, losses, training loops |
//! | [`bundled`] | the bundled demo model and its tracker parameters |
//! | [`demo`] | the synthetic demo sequence and its scores |

#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]

pub mod backend;
pub mod bundled;
pub mod cancel;
pub mod checkpoint;
pub mod data;
pub mod demo;
pub mod engine;
pub mod eval;
pub mod files;
pub mod isa;
pub mod model;
pub mod network;
pub mod preprocess;
pub mod tracker;
pub mod train;

pub use backend::{load_network, network_from_weights, EngineKind, LoadError};
pub use checkpoint::{Weights, WeightsError};
pub use data::{Frame, FrameBuf, FrameDir};
pub use engine::Precision;
pub use isa::{Isa, IsaLevel};
pub use network::{BackboneFamily, HeadMaps, ModelConfig, TrackingNetwork};
pub use tracker::{Prediction, Tracker, TrackerError, TrackerParams};
