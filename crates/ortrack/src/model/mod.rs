//! The ORTrack network on candle: configuration, weights, backbone and center head.

pub mod config;
mod pickle;
pub mod weights;

pub use config::ModelConfig;
pub use pickle::PickleError;
pub use weights::{WeightTensor, Weights, WeightsError};
