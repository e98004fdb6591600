//! The fast CPU inference engine: the same network as [`crate::model`], built for
//! batch-1 latency.
