//! The ORTrack network on candle: configuration, weights, backbone and center head.
//!
//! [`OrTrack`] is built from a [`candle_nn::VarBuilder`] with the PyTorch key names, so
//! the same code serves inference (a builder over [`Weights`], see
//! [`OrTrack::from_weights`]) and training (a `VarMap`-backed builder: every parameter
//! is a trainable [`candle_core::Var`]). Every op has a backward pass; in training mode
//! BatchNorm uses batch statistics and updates its running statistics, and stochastic
//! depth is active.

pub mod backbone;
pub mod head;
pub mod layers;

use std::collections::{HashMap, HashSet};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use rand::RngCore;

pub use backbone::{Backbone, BackboneOutput};
pub use head::{decode_boxes, CenterHead, HeadOutput};

use crate::checkpoint::{Weights, WeightsError};
use crate::network::{
    check_inputs, parameter_specs, HeadMaps, ModelConfig, NetworkError, TrackingNetwork,
};

/// Failure to build or run the candle model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Reading or validating the weights failed.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A candle operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Everything one forward pass produces (batched).
#[derive(Debug, Clone)]
pub struct OrTrackOutput {
    /// Backbone intermediates; `backbone.feat` is `backbone_feat` `[B, N, D]`.
    pub backbone: BackboneOutput,
    /// `[B, 1, F, F]`.
    pub score_map: Tensor,
    /// `[B, 2, F, F]`.
    pub size_map: Tensor,
    /// `[B, 2, F, F]`.
    pub offset_map: Tensor,
    /// `[B, 4]` (cx, cy, w, h) normalised to the search crop, decoded on the raw score
    /// map (no Hann window).
    pub pred_boxes: Tensor,
}

impl OrTrackOutput {
    /// `backbone_feat` `[B, N, D]`: the output of the final LayerNorm over all tokens.
    pub fn backbone_feat(&self) -> &Tensor {
        &self.backbone.feat
    }
}

/// The ORTrack network: ViT backbone and center head.
#[derive(Debug, Clone)]
pub struct OrTrack {
    config: ModelConfig,
    backbone: Backbone,
    head: CenterHead,
    device: Device,
}

impl OrTrack {
    /// Builds the network from `vb` with the PyTorch key names (`backbone.*`,
    /// `box_head.*`). With a `VarMap`-backed builder, missing tensors are created with
    /// the reference initialisation (zero position embeddings, Xavier-uniform head).
    pub fn new(vb: VarBuilder, config: &ModelConfig) -> candle_core::Result<Self> {
        layers::check_float(vb.dtype())?;
        if config.num_heads == 0 || !config.embed_dim.is_multiple_of(config.num_heads) {
            candle_core::bail!(
                "embed dim {} is not divisible by {} heads",
                config.embed_dim,
                config.num_heads
            );
        }
        Ok(Self {
            config: config.clone(),
            backbone: Backbone::new(vb.pp("backbone"), config)?,
            head: CenterHead::new(vb.pp("box_head"), config)?,
            device: vb.device().clone(),
        })
    }

    /// Builds the inference network from checkpoint weights; the architecture comes from
    /// [`Weights::config`]. Every tensor is checked first (a missing or mis-shaped key is
    /// an error naming the key and both shapes); unused entries are listed at debug level.
    pub fn from_weights(weights: &Weights, device: &Device) -> Result<Self, ModelError> {
        let cfg = weights.config()?;
        Self::from_weights_with_config(weights, &cfg, device, DType::F32)
    }

    /// [`OrTrack::from_weights`] with an explicit architecture and dtype.
    pub fn from_weights_with_config(
        weights: &Weights,
        config: &ModelConfig,
        device: &Device,
        dtype: DType,
    ) -> Result<Self, ModelError> {
        let specs = parameter_specs(config);
        let mut map = HashMap::with_capacity(specs.len());
        for s in &specs {
            let t = weights.require(&s.name, &s.shape)?;
            let tensor =
                Tensor::from_slice(&t.data, t.shape.as_slice(), device)?.to_dtype(dtype)?;
            map.insert(s.name.clone(), tensor);
        }
        let used: HashSet<&str> = specs.iter().map(|s| s.name.as_str()).collect();
        let unused: Vec<&str> = weights.names().filter(|n| !used.contains(n)).collect();
        if !unused.is_empty() {
            tracing::debug!(
                "{}: {} checkpoint entries unused by the network: {}",
                weights.source(),
                unused.len(),
                unused.join(", ")
            );
        }
        let vb = VarBuilder::from_tensors(map, dtype, device);
        Ok(Self::new(vb, config)?)
    }

    /// Loads a checkpoint file ([`Weights::load`]) onto `device` in float32.
    pub fn load(path: impl AsRef<std::path::Path>, device: &Device) -> Result<Self, ModelError> {
        Self::from_weights(&Weights::load(path)?, device)
    }

    /// The architecture.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The device the parameters live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Sets stochastic depth for training: per-block rates rising linearly from 0 to
    /// `rate` over the blocks (the reference uses 0.1).
    pub fn set_drop_path_rate(&mut self, rate: f64) {
        self.backbone.set_drop_path_rate(rate);
    }

    /// Eval-mode forward: template `[B, 3, Ht, Wt]`, search `[B, 3, Hs, Ws]`
    /// (normalised), BatchNorm on running statistics, no stochastic depth.
    pub fn forward(
        &self,
        template: &Tensor,
        search: &Tensor,
    ) -> candle_core::Result<OrTrackOutput> {
        self.forward_impl(template, search, None)
    }

    /// Training-mode forward: BatchNorm on batch statistics (running statistics
    /// updated), stochastic depth drawn from `rng`.
    pub fn forward_train(
        &self,
        template: &Tensor,
        search: &Tensor,
        rng: &mut dyn RngCore,
    ) -> candle_core::Result<OrTrackOutput> {
        self.forward_impl(template, search, Some(rng))
    }

    /// Forward in eval mode (`rng` `None`) or training mode (`Some`).
    pub fn forward_t(
        &self,
        template: &Tensor,
        search: &Tensor,
        rng: Option<&mut dyn RngCore>,
    ) -> candle_core::Result<OrTrackOutput> {
        self.forward_impl(template, search, rng)
    }

    fn forward_impl(
        &self,
        template: &Tensor,
        search: &Tensor,
        rng: Option<&mut dyn RngCore>,
    ) -> candle_core::Result<OrTrackOutput> {
        let train = rng.is_some();
        let bb = self.backbone.forward(template, search, rng)?;
        let nz = self.config.num_template_tokens();
        let nx = self.config.num_search_tokens();
        let search_tokens = bb.feat.narrow(1, nz, nx)?;
        let h = self.head.forward(&search_tokens, train)?;
        let pred_boxes = decode_boxes(&h.score_map, &h.size_map, &h.offset_map)?;
        Ok(OrTrackOutput {
            backbone: bb,
            score_map: h.score_map,
            size_map: h.size_map,
            offset_map: h.offset_map,
            pred_boxes,
        })
    }
}

impl TrackingNetwork for OrTrack {
    fn config(&self) -> &ModelConfig {
        &self.config
    }

    fn forward(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
    ) -> Result<(), NetworkError> {
        let c = &self.config;
        check_inputs(c, template, search)?;
        let (ts, ss) = (c.template_size, c.search_size);
        let backend = |e: candle_core::Error| NetworkError::Backend(e.to_string());
        let z = Tensor::from_slice(template, (1, 3, ts, ts), &self.device).map_err(backend)?;
        let x = Tensor::from_slice(search, (1, 3, ss, ss), &self.device).map_err(backend)?;
        let o = OrTrack::forward(self, &z, &x).map_err(backend)?;
        let f = c.search_feat_size();
        let flat = |t: &Tensor| -> Result<Vec<f32>, NetworkError> {
            t.to_dtype(DType::F32)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(backend)
        };
        out.feat_size = f;
        out.score = flat(&o.score_map)?;
        out.size = flat(&o.size_map)?;
        out.offset = flat(&o.offset_map)?;
        Ok(())
    }
}
