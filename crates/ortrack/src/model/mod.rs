//! The ORTrack network on candle: configuration, weights, backbone and center head.

pub mod config;

pub use config::ModelConfig;
