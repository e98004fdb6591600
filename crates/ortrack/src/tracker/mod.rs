//! The online tracker (one-pass evaluation protocol).

pub mod network;

pub use network::{HeadMaps, TrackingNetwork};
