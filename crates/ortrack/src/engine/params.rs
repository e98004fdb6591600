//! Where the engine's parameters come from: any name -> tensor source with the
//! official PyTorch key names
//! ([`crate::network::schema`]).

use std::collections::HashMap;

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use super::EngineError;
use crate::network::{parameter_specs, ModelConfig, ParamSpec};

/// A source of named float32 tensors with the official ORTrack key names.
pub trait ParamSource {
    /// The values of tensor `name`, which must have exactly `shape`.
    fn param(&self, name: &str, shape: &[usize]) -> Result<&[f32], EngineError>;
}

/// Random parameters of the right names and shapes (seeded), scaled so activations
/// stay O(1) through any depth: for micro-benchmarks, the allocation test and
/// parity tests of reduced configurations against a naive reference.
#[derive(Debug, Clone)]
pub struct SyntheticWeights {
    tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

impl SyntheticWeights {
    /// Parameters for `cfg` drawn from a ChaCha8 stream seeded with `seed`.
    pub fn new(cfg: &ModelConfig, seed: u64) -> Self {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n01 = Normal::new(0.0f32, 1.0).expect("unit normal");
        let mut tensors = HashMap::new();
        for ParamSpec { name, shape, .. } in parameter_specs(cfg) {
            let len: usize = shape.iter().product();
            let fan_in: usize = shape[1..].iter().product::<usize>().max(1);
            let mut draw = |scale: f32, offset: f32| -> Vec<f32> {
                (0..len)
                    .map(|_| offset + scale * n01.sample(&mut rng))
                    .collect()
            };
            let data = if name.ends_with("running_var") {
                draw(0.25, 0.0).into_iter().map(f32::exp).collect()
            } else if name.ends_with("running_mean") {
                draw(0.1, 0.0)
            } else if name.contains("norm") || name.ends_with(".1.weight") {
                draw(0.1, 1.0)
            } else if name.contains("pos_embed") {
                draw(0.02, 0.0)
            } else if name.ends_with("bias") {
                draw(0.03, 0.0)
            } else {
                draw(0.7 / (fan_in as f32).sqrt(), 0.0)
            };
            tensors.insert(name, (shape, data));
        }
        Self { tensors }
    }

    /// Mutable access to one tensor's values (to plant special values in tests).
    pub fn get_mut(&mut self, name: &str) -> Option<&mut Vec<f32>> {
        self.tensors.get_mut(name).map(|t| &mut t.1)
    }
}

impl ParamSource for SyntheticWeights {
    fn param(&self, name: &str, shape: &[usize]) -> Result<&[f32], EngineError> {
        match self.tensors.get(name) {
            None => Err(EngineError::MissingParam {
                name: name.to_string(),
            }),
            Some((s, d)) if s.as_slice() == shape => Ok(d),
            Some((s, _)) => Err(EngineError::ParamShape {
                name: name.to_string(),
                expected: shape.to_vec(),
                got: s.clone(),
            }),
        }
    }
}
