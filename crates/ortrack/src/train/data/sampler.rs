//! Template/search pair sampling across training sets (pytracking's
//! `TrackingSampler`, "causal" mode, one template and one search frame).
//!
//! A draw picks a training set with probability proportional to its ratio (1:1:1:1
//! by default), then a sequence of it with enough visible frames (more than 4 and at
//! least 20 frames for videos; any for image sets), then:
//! - the template frame uniformly among the visible frames `0 .. len - 1`;
//! - the search frame uniformly among the visible frames strictly after it and less
//!   than `max_gap` (200) frames later: `t + 1 .. t + max_gap`. When there is none,
//!   the template is redrawn with the window widened by 5 frames each time, as the
//!   reference does.
//!
//! For image sets (COCO) template and search are the same frame. Pairs that the
//! processing rejects (box too small, crop all padding) are redrawn from scratch by
//! [`crate::train::data::PairSource`].

use std::sync::Arc;

use rand::Rng;

use super::{BoxXywh, DataError, TrackingDataset};

/// Sampler settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplerConfig {
    /// Relative frequency of each training set (same order as the datasets).
    pub ratios: Vec<f64>,
    /// Largest template-to-search frame distance (exclusive), 200 in the reference.
    pub max_gap: usize,
    /// Give up after this many sequence or frame draws (a set without usable
    /// sequences would otherwise loop forever).
    pub max_attempts: usize,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            ratios: Vec::new(),
            max_gap: 200,
            max_attempts: 1000,
        }
    }
}

/// One sampled pair of frames of one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePair {
    /// Index of the training set.
    pub dataset: usize,
    /// Sequence index within it.
    pub sequence: usize,
    /// Template frame (0-based).
    pub template_frame: usize,
    /// Search frame (0-based).
    pub search_frame: usize,
    /// GT box of the template frame (pixels, xywh).
    pub template_box: BoxXywh,
    /// GT box of the search frame (pixels, xywh).
    pub search_box: BoxXywh,
}

/// Draws [`FramePair`]s from several training sets.
#[derive(Clone)]
pub struct Sampler {
    datasets: Vec<Arc<dyn TrackingDataset>>,
    cumulative: Vec<f64>,
    config: SamplerConfig,
}

impl std::fmt::Debug for Sampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<&str> = self.datasets.iter().map(|d| d.name()).collect();
        f.debug_struct("Sampler")
            .field("datasets", &names)
            .field("config", &self.config)
            .finish()
    }
}

/// Visible frame indices in `[min, max)` (clamped to the sequence).
fn visible_in(visible: &[bool], min: i64, max: i64) -> Vec<usize> {
    let lo = min.max(0) as usize;
    let hi = (max.max(0) as usize).min(visible.len());
    (lo..hi).filter(|&i| visible[i]).collect()
}

impl Sampler {
    /// A sampler over `datasets`; `config.ratios` empty means equal ratios.
    pub fn new(
        datasets: Vec<Arc<dyn TrackingDataset>>,
        mut config: SamplerConfig,
    ) -> Result<Self, DataError> {
        if datasets.is_empty() {
            return Err(DataError::Config("no training set given".into()));
        }
        if config.ratios.is_empty() {
            config.ratios = vec![1.0; datasets.len()];
        }
        if config.ratios.len() != datasets.len() {
            return Err(DataError::Config(format!(
                "{} dataset ratios for {} datasets",
                config.ratios.len(),
                datasets.len()
            )));
        }
        if config.ratios.iter().any(|r| !(r.is_finite() && *r >= 0.0))
            || config.ratios.iter().sum::<f64>() <= 0.0
        {
            return Err(DataError::Config(format!(
                "dataset ratios {:?} must be >= 0 with a positive sum",
                config.ratios
            )));
        }
        if config.max_gap < 1 {
            return Err(DataError::Config("max_gap must be at least 1".into()));
        }
        for d in &datasets {
            if d.num_sequences() == 0 {
                return Err(DataError::Config(format!(
                    "training set {} has no sequences",
                    d.name()
                )));
            }
        }
        let total: f64 = config.ratios.iter().sum();
        let mut acc = 0.0;
        let cumulative = config
            .ratios
            .iter()
            .map(|r| {
                acc += r / total;
                acc
            })
            .collect();
        Ok(Self {
            datasets,
            cumulative,
            config,
        })
    }

    /// The training sets.
    pub fn datasets(&self) -> &[Arc<dyn TrackingDataset>] {
        &self.datasets
    }

    /// Draws one pair.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<FramePair, DataError> {
        let u: f64 = rng.random();
        let dataset = self
            .cumulative
            .iter()
            .position(|&c| u < c)
            .unwrap_or(self.cumulative.len() - 1);
        let ds = &self.datasets[dataset];
        let is_video = ds.is_video();
        for _ in 0..self.config.max_attempts {
            let sequence = rng.random_range(0..ds.num_sequences());
            let anno = ds.sequence_anno(sequence)?;
            let n_visible = anno.num_visible();
            let enough = if is_video {
                n_visible > 4 && anno.len() >= 20
            } else {
                !anno.is_empty()
            };
            if !enough {
                continue;
            }
            let (template_frame, search_frame) = if is_video {
                match self.causal_frames(&anno.visible, rng)? {
                    Some(p) => p,
                    None => continue,
                }
            } else {
                (0, 0)
            };
            return Ok(FramePair {
                dataset,
                sequence,
                template_frame,
                search_frame,
                template_box: anno.boxes[template_frame],
                search_box: anno.boxes[search_frame],
            });
        }
        Err(DataError::NoValidPair {
            attempts: self.config.max_attempts,
            last: format!("no sequence of {} has enough visible frames", ds.name()),
        })
    }

    /// Template then search frame, "causal" mode.
    fn causal_frames<R: Rng + ?Sized>(
        &self,
        visible: &[bool],
        rng: &mut R,
    ) -> Result<Option<(usize, usize)>, DataError> {
        let len = visible.len() as i64;
        let mut gap_increase = 0i64;
        let bases = visible_in(visible, 0, len - 1);
        if bases.is_empty() {
            return Ok(None);
        }
        for _ in 0..self.config.max_attempts {
            let t = bases[rng.random_range(0..bases.len())];
            let max_gap = self.config.max_gap as i64 + gap_increase;
            let searches = visible_in(visible, t as i64 + 1, t as i64 + max_gap);
            gap_increase += 5;
            if searches.is_empty() {
                continue;
            }
            return Ok(Some((t, searches[rng.random_range(0..searches.len())])));
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::SequenceAnno;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::path::PathBuf;

    /// An in-memory dataset: sequence i has `lens[i]` frames, visibility from a rule.
    struct Mem {
        lens: Vec<usize>,
        video: bool,
        hidden_every: usize,
    }

    impl TrackingDataset for Mem {
        fn name(&self) -> &str {
            "mem"
        }
        fn is_video(&self) -> bool {
            self.video
        }
        fn num_sequences(&self) -> usize {
            self.lens.len()
        }
        fn sequence_name(&self, s: usize) -> String {
            format!("s{s}")
        }
        fn sequence_anno(&self, s: usize) -> Result<SequenceAnno, DataError> {
            let n = self.lens[s];
            Ok(SequenceAnno {
                boxes: (0..n).map(|i| [i as f32, 0.0, 10.0, 10.0]).collect(),
                visible: (0..n)
                    .map(|i| self.hidden_every == 0 || i % self.hidden_every != 0)
                    .collect(),
            })
        }
        fn frame_path(&self, _: usize, _: usize) -> PathBuf {
            PathBuf::new()
        }
    }

    #[test]
    fn pairs_are_causal_visible_within_gap_and_seeded() {
        let video: Arc<dyn TrackingDataset> = Arc::new(Mem {
            lens: vec![10, 1000, 500],
            video: true,
            hidden_every: 3,
        });
        let image: Arc<dyn TrackingDataset> = Arc::new(Mem {
            lens: vec![1; 5],
            video: false,
            hidden_every: 0,
        });
        let s = Sampler::new(
            vec![video, image],
            SamplerConfig {
                ratios: vec![3.0, 1.0],
                ..Default::default()
            },
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut from_image = 0;
        for _ in 0..2000 {
            let p = s.sample(&mut rng).unwrap();
            if p.dataset == 1 {
                from_image += 1;
                assert_eq!((p.template_frame, p.search_frame), (0, 0));
                continue;
            }
            assert_ne!(
                p.sequence, 0,
                "the 10-frame sequence is too short (< 20 frames)"
            );
            assert!(p.search_frame > p.template_frame);
            assert!(p.search_frame - p.template_frame < 200);
            assert!(
                !p.template_frame.is_multiple_of(3) && !p.search_frame.is_multiple_of(3),
                "visible frames only"
            );
            assert_eq!(p.template_box[0], p.template_frame as f32);
        }
        // 3:1 ratio: 500 expected; binomial std ~19, 100 is > 5 of them.
        assert!((from_image as i64 - 500).abs() < 100, "{from_image}");
        let a: Vec<FramePair> = (0..5)
            .map(|_| s.sample(&mut ChaCha8Rng::seed_from_u64(9)).unwrap())
            .collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
    }

    #[test]
    fn unusable_sets_fail_instead_of_looping() {
        let short: Arc<dyn TrackingDataset> = Arc::new(Mem {
            lens: vec![5, 8],
            video: true,
            hidden_every: 0,
        });
        let s = Sampler::new(vec![short], SamplerConfig::default()).unwrap();
        let e = s.sample(&mut ChaCha8Rng::seed_from_u64(0)).unwrap_err();
        assert!(matches!(e, DataError::NoValidPair { .. }));
        let one: Arc<dyn TrackingDataset> = Arc::new(Mem {
            lens: vec![30],
            video: true,
            hidden_every: 0,
        });
        assert!(Sampler::new(
            vec![one],
            SamplerConfig {
                ratios: vec![1.0, 1.0],
                ..Default::default()
            }
        )
        .is_err());
    }
}
