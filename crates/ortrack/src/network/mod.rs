//! What the tracker needs from a network: one forward pass from a normalised
//! template crop and a normalised search crop to the center head's maps.
//!
//! Both implementations of the ORTrack network (the candle model in
//! [`crate::model`] and the fast CPU engine in [`crate::engine`]) implement
//! [`TrackingNetwork`], so the tracker, `track`, `eval` and `demo` can run on either.

pub mod config;
pub mod perturb;
pub mod profile;
pub mod schema;

pub use config::{BackboneFamily, ModelConfig};
pub use perturb::Perturbed;
pub use schema::{parameter_specs, ParamKind, ParamSpec};

/// The center head's outputs for one search crop (batch 1), row-major over the
/// `feat_size x feat_size` grid (token `k` is row `k / feat_size`, column `k % feat_size`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeadMaps {
    /// Side of the maps (16 for the paper's models).
    pub feat_size: usize,
    /// `clamp(sigmoid, 1e-4, 1 - 1e-4)` target score, `feat_size^2` values.
    pub score: Vec<f32>,
    /// `clamp(sigmoid, 1e-4, 1 - 1e-4)` box size: channel 0 = w, channel 1 = h,
    /// normalised to the search crop; `2 * feat_size^2` values (channel-major).
    pub size: Vec<f32>,
    /// Raw sub-cell offset: channel 0 = x, channel 1 = y, in cells;
    /// `2 * feat_size^2` values (channel-major).
    pub offset: Vec<f32>,
}

impl HeadMaps {
    /// The box at `cell` (row-major index `row * feat_size + col`): `((col + off_x)
    /// / F, (row + off_y) / F, w, h)` with `F = feat_size`, i.e. `(cx, cy, w, h)`
    /// normalised to the search crop, in float32 like the reference's `cal_bbox`.
    /// `cell` must be below `feat_size^2`.
    pub fn box_at(&self, cell: usize) -> [f32; 4] {
        let fs = self.feat_size;
        let n = fs * fs;
        let f = fs as f32;
        let (row, col) = ((cell / fs) as f32, (cell % fs) as f32);
        [
            (col + self.offset[cell]) / f,
            (row + self.offset[n + cell]) / f,
            self.size[cell],
            self.size[n + cell],
        ]
    }

    /// Maps of side `feat_size`, zero-filled, ready to be written by a network.
    pub fn zeros(feat_size: usize) -> Self {
        let n = feat_size * feat_size;
        Self {
            feat_size,
            score: vec![0.0; n],
            size: vec![0.0; 2 * n],
            offset: vec![0.0; 2 * n],
        }
    }
}

/// A network the tracker can run: ORTrack's template + search -> head maps.
pub trait TrackingNetwork: Send {
    /// The architecture (crop sizes, patch size, map size).
    fn config(&self) -> &ModelConfig;

    /// One forward pass at batch 1.
    ///
    /// `template` is the normalised CHW float32 template crop
    /// (`3 * template_size^2` values), `search` the normalised CHW search crop
    /// (`3 * search_size^2` values). Writes the head maps into `out`, whose
    /// buffers an implementation may reuse (so steady-state tracking need not
    /// allocate).
    fn forward(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
    ) -> Result<(), NetworkError>;
}

/// A boxed network is a network, so `Tracker<Box<dyn TrackingNetwork>>` can
/// hold whichever implementation the user picked at run time.
impl<T: TrackingNetwork + ?Sized> TrackingNetwork for Box<T> {
    fn config(&self) -> &ModelConfig {
        (**self).config()
    }

    fn forward(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
    ) -> Result<(), NetworkError> {
        (**self).forward(template, search, out)
    }
}

/// Failure of a forward pass.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// An input buffer has the wrong number of values.
    #[error("{what} has {got} values, expected {expected}")]
    InputSize {
        /// Which input ("template" or "search").
        what: &'static str,
        /// Number of values given.
        got: usize,
        /// Number of values the network expects.
        expected: usize,
    },
    /// A wrapper's setting is out of range (e.g. [`Perturbed`]'s size).
    #[error("{0}")]
    Setting(String),
    /// The backend failed (candle error, device error, ...).
    #[error("network backend: {0}")]
    Backend(String),
}

/// Index of the first maximum of `values` (`torch.max` semantics: the first
/// maximal element wins); NaNs never win; 0 for an empty or all-NaN slice.
pub fn argmax_first(values: &[f32]) -> usize {
    let mut best = 0;
    let mut best_v = f32::NEG_INFINITY;
    for (i, &v) in values.iter().enumerate() {
        if v > best_v {
            best = i;
            best_v = v;
        }
    }
    best
}

/// Checks that `template` and `search` hold the `3 * size^2` values of one
/// normalised CHW crop each for `cfg` (what [`TrackingNetwork::forward`] takes).
pub fn check_inputs(
    cfg: &ModelConfig,
    template: &[f32],
    search: &[f32],
) -> Result<(), NetworkError> {
    let (ts, ss) = (cfg.template_size, cfg.search_size);
    for (what, got, expected) in [
        ("template", template.len(), 3 * ts * ts),
        ("search", search.len(), 3 * ss * ss),
    ] {
        if got != expected {
            return Err(NetworkError::InputSize {
                what,
                got,
                expected,
            });
        }
    }
    Ok(())
}
