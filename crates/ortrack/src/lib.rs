//! # ortrack
//!
//! A Rust implementation of ORTrack ("Learning Occlusion-Robust Vision Transformers
//! for Real-Time UAV Tracking", CVPR 2025): the single-stream ViT-tiny tracker, its
//! official checkpoints, the online tracker, UAV benchmarks and metrics, teacher
//! training with occlusion-robust representations (ORR) and adaptive feature-based
//! knowledge distillation (AFKD).
//!
//! The modules follow the data flow a user sees:
//!
//! | module | what it holds |
//! | --- | --- |
//! | [`data`] | frames and boxes in: images, sequences, the synthetic benchmark |
//! | [`preprocess`] | crops (`sample_target`), OpenCV-exact resizing, normalisation |
//! | [`model`] | the network on candle: config, backbone, center head, weights |
//! | [`engine`] | the fast CPU inference path of the same network |
//! | [`tracker`] | the online tracker |
//! | [`eval`] | benchmark readers, metrics, analysis, plots |
//! | [`train`] | sampling, augmentation, masking, losses, training loops |

pub mod cancel;
pub mod data;
pub mod demo;
pub mod engine;
pub mod eval;
pub mod files;
pub mod fixtures;
pub mod model;
pub mod preprocess;
pub mod tracker;
pub mod train;
