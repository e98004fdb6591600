//! The training-data loader: worker threads that build batches ahead of the
//! training step.
//!
//! Reproducibility does not depend on threads: pair `i` of epoch `e` is drawn (sampler,
//! frame decoding, processing, augmentation, optional template mask) from its own
//! ChaCha8 generator keyed by `(seed, e, i)`. Batch `b` holds pairs
//! `b * B .. (b + 1) * B`; worker `w` of `n` builds batches `start + w, start + w + n,
//! ...` into its own bounded channel and the loader reads the channels round-robin,
//! so batches come out in order whatever the timing, and a run resumed at batch `b`
//! sees exactly the batches an uninterrupted run would have.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::processing::{Processing, TrainingPair};
use super::sampler::Sampler;
use super::{load_frame, DataError};
use crate::train::masking::Masking;

/// Everything needed to produce training pair `i` of epoch `e`.
#[derive(Debug, Clone)]
pub struct PairSource {
    sampler: Sampler,
    processing: Processing,
    masking: Option<Masking>,
    seed: u64,
    max_redraws: usize,
}

/// One training pair with its optional masked template.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The processed pair.
    pub pair: TrainingPair,
    /// The template with the sampled mask applied (when the source has a masking
    /// operator).
    pub template_masked: Option<Vec<f32>>,
    /// Draws rejected before this pair (box too small, all padding, unreadable frame).
    pub redraws: usize,
}

impl PairSource {
    /// A source drawing with `sampler`, processed by `processing`, seeded by `seed`.
    pub fn new(sampler: Sampler, processing: Processing, seed: u64) -> Self {
        Self {
            sampler,
            processing,
            masking: None,
            seed,
            max_redraws: 100,
        }
    }

    /// Also draws a template mask per pair (from the pair's own generator).
    pub fn with_masking(mut self, masking: Masking) -> Self {
        self.masking = Some(masking);
        self
    }

    /// Maximum consecutive rejected draws before a pair fails (default 100).
    pub fn with_max_redraws(mut self, n: usize) -> Self {
        self.max_redraws = n.max(1);
        self
    }

    /// The processing settings.
    pub fn processing(&self) -> &Processing {
        &self.processing
    }

    /// The generator of pair `index` of `epoch`: ChaCha8 keyed by the triple.
    pub fn rng_for(&self, epoch: u64, index: u64) -> ChaCha8Rng {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&self.seed.to_le_bytes());
        key[8..16].copy_from_slice(&epoch.to_le_bytes());
        key[16..24].copy_from_slice(&index.to_le_bytes());
        key[24..].copy_from_slice(b"ortrackP");
        ChaCha8Rng::from_seed(key)
    }

    /// Training pair `index` of `epoch`, redrawing rejected pairs.
    pub fn sample(&self, epoch: u64, index: u64) -> Result<Sample, DataError> {
        let mut rng = self.rng_for(epoch, index);
        let mut last = String::new();
        for redraws in 0..self.max_redraws {
            let fp = self.sampler.sample(&mut rng)?;
            let ds = &self.sampler.datasets()[fp.dataset];
            let load = |frame: usize| {
                let path = ds.frame_path(fp.sequence, frame);
                load_frame(&path)
            };
            let frames = load(fp.template_frame).and_then(|t| {
                let s = if fp.search_frame != fp.template_frame {
                    Some(load(fp.search_frame)?)
                } else {
                    None
                };
                Ok((t, s))
            });
            let (mut t, mut s) = match frames {
                Ok(f) => f,
                Err(e @ (DataError::Io { .. } | DataError::Image { .. })) => {
                    tracing::warn!("skipping a training pair: {e}");
                    last = e.to_string();
                    continue;
                }
                Err(e) => return Err(e),
            };
            match self.processing.process(
                &mut t,
                fp.template_box,
                s.as_mut(),
                fp.search_box,
                &mut rng,
            )? {
                Ok(pair) => {
                    let template_masked = match &self.masking {
                        Some(m) => {
                            let c = self.processing.config();
                            let mut z = pair.template.clone();
                            m.sample(&mut rng).apply(
                                &mut z,
                                3,
                                c.template_size,
                                c.template_size,
                            )?;
                            Some(z)
                        }
                        None => None,
                    };
                    return Ok(Sample {
                        pair,
                        template_masked,
                        redraws,
                    });
                }
                Err(r) => {
                    last = format!(
                        "{} {} frames {}/{}: {r}",
                        ds.name(),
                        ds.sequence_name(fp.sequence),
                        fp.template_frame,
                        fp.search_frame
                    );
                }
            }
        }
        Err(DataError::NoValidPair {
            attempts: self.max_redraws,
            last,
        })
    }

    /// Builds batch `batch` (pairs `batch * size ..`) of `epoch`.
    pub fn batch(&self, epoch: u64, batch: usize, size: usize) -> Result<Batch, DataError> {
        let c = self.processing.config();
        let (ts, ss, fs) = (c.template_size, c.search_size, c.feat_size());
        let mut b = Batch {
            epoch,
            batch,
            batch_size: size,
            template_size: ts,
            search_size: ss,
            feat_size: fs,
            template: Vec::with_capacity(size * 3 * ts * ts),
            search: Vec::with_capacity(size * 3 * ss * ss),
            template_anno: Vec::with_capacity(size * 4),
            search_anno: Vec::with_capacity(size * 4),
            heatmap: Vec::with_capacity(size * fs * fs),
            template_masked: self
                .masking
                .as_ref()
                .map(|_| Vec::with_capacity(size * 3 * ts * ts)),
            redraws: 0,
        };
        for i in 0..size {
            let s = self.sample(epoch, (batch * size + i) as u64)?;
            b.template.extend_from_slice(&s.pair.template);
            b.search.extend_from_slice(&s.pair.search);
            b.template_anno.extend_from_slice(&s.pair.template_anno);
            b.search_anno.extend_from_slice(&s.pair.search_anno);
            b.heatmap.extend_from_slice(&s.pair.heatmap);
            if let (Some(dst), Some(src)) = (b.template_masked.as_mut(), s.template_masked.as_ref())
            {
                dst.extend_from_slice(src);
            }
            b.redraws += s.redraws;
        }
        Ok(b)
    }
}

/// A batch of training pairs as plain row-major `f32` buffers, ready to become
/// tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Epoch it belongs to.
    pub epoch: u64,
    /// Index of the batch within the epoch.
    pub batch: usize,
    /// Number of pairs B.
    pub batch_size: usize,
    /// Template side Ht = Wt.
    pub template_size: usize,
    /// Search side Hs = Ws.
    pub search_size: usize,
    /// Heat-map side F.
    pub feat_size: usize,
    /// Templates `[B, 3, Ht, Wt]`, normalised.
    pub template: Vec<f32>,
    /// Search regions `[B, 3, Hs, Ws]`, normalised.
    pub search: Vec<f32>,
    /// Template boxes `[B, 4]`, xywh normalised by Ht.
    pub template_anno: Vec<f32>,
    /// Search boxes `[B, 4]`, xywh normalised by Hs (the regression target).
    pub search_anno: Vec<f32>,
    /// Heat-map targets `[B, F, F]`.
    pub heatmap: Vec<f32>,
    /// Masked templates `[B, 3, Ht, Wt]` (`Z' = m(Z)`) when the source masks.
    pub template_masked: Option<Vec<f32>>,
    /// Rejected draws while building the batch.
    pub redraws: usize,
}

impl Batch {
    /// Shape of [`Batch::template`].
    pub fn template_shape(&self) -> [usize; 4] {
        [self.batch_size, 3, self.template_size, self.template_size]
    }

    /// Shape of [`Batch::search`].
    pub fn search_shape(&self) -> [usize; 4] {
        [self.batch_size, 3, self.search_size, self.search_size]
    }

    /// Shape of [`Batch::heatmap`].
    pub fn heatmap_shape(&self) -> [usize; 3] {
        [self.batch_size, self.feat_size, self.feat_size]
    }
}

/// Loader settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoaderConfig {
    /// Pairs per batch (32).
    pub batch_size: usize,
    /// Pairs per epoch (60,000); the epoch has `samples_per_epoch / batch_size`
    /// batches (the last partial batch is dropped, as the reference's loader does).
    pub samples_per_epoch: usize,
    /// Worker threads (at least 1).
    pub num_workers: usize,
    /// Batches each worker may build ahead (at least 1).
    pub prefetch: usize,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self {
            batch_size: 32,
            samples_per_epoch: 60_000,
            num_workers: 4,
            prefetch: 2,
        }
    }
}

impl LoaderConfig {
    /// Batches per epoch.
    pub fn batches_per_epoch(&self) -> usize {
        self.samples_per_epoch / self.batch_size.max(1)
    }
}

/// Iterator over the batches of one epoch, built by worker threads.
pub struct Loader {
    receivers: Vec<Receiver<Result<Batch, DataError>>>,
    handles: Vec<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    next: usize,
    end: usize,
    start: usize,
}

impl Loader {
    /// Starts the workers for batches `start_batch ..` of `epoch`.
    pub fn new(
        source: Arc<PairSource>,
        config: &LoaderConfig,
        epoch: u64,
        start_batch: usize,
    ) -> Result<Self, DataError> {
        if config.batch_size == 0 || config.num_workers == 0 || config.prefetch == 0 {
            return Err(DataError::Config(format!(
                "loader needs batch_size, num_workers and prefetch >= 1 (got {config:?})"
            )));
        }
        let end = config.batches_per_epoch();
        let stop = Arc::new(AtomicBool::new(false));
        let n = config
            .num_workers
            .min(end.saturating_sub(start_batch))
            .max(1);
        let mut receivers = Vec::with_capacity(n);
        let mut handles = Vec::with_capacity(n);
        for w in 0..n {
            let (tx, rx) = sync_channel(config.prefetch);
            let (source, stop) = (source.clone(), stop.clone());
            let size = config.batch_size;
            let h = std::thread::Builder::new()
                .name(format!("ortrack-data-{w}"))
                .spawn(move || {
                    let mut b = start_batch + w;
                    while b < end && !stop.load(Ordering::Relaxed) {
                        let r = source.batch(epoch, b, size);
                        let failed = r.is_err();
                        if tx.send(r).is_err() || failed {
                            break;
                        }
                        b += n;
                    }
                })
                .map_err(|e| DataError::Config(format!("cannot start a data worker: {e}")))?;
            receivers.push(rx);
            handles.push(h);
        }
        Ok(Self {
            receivers,
            handles,
            stop,
            next: start_batch,
            end,
            start: start_batch,
        })
    }

    /// Number of batches left.
    pub fn remaining(&self) -> usize {
        self.end.saturating_sub(self.next)
    }
}

impl Iterator for Loader {
    type Item = Result<Batch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.end {
            return None;
        }
        let w = (self.next - self.start) % self.receivers.len();
        self.next += 1;
        match self.receivers[w].recv() {
            Ok(r) => {
                if r.is_err() {
                    self.next = self.end;
                }
                Some(r)
            }
            Err(_) => {
                self.next = self.end;
                Some(Err(DataError::Config(
                    "a data worker stopped unexpectedly (panicked?)".into(),
                )))
            }
        }
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Dropping the receivers unblocks workers waiting to send.
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

/// Random access to batches, prefetched: `batch(epoch, index)` returns what
/// [`PairSource::batch`] would, read from a [`Loader`] whose workers run ahead while
/// requests are consecutive (a jump restarts the workers at the requested batch).
pub struct BatchStream {
    source: Arc<PairSource>,
    config: LoaderConfig,
    current: Option<(u64, Loader)>,
}

impl BatchStream {
    /// A stream over `source` with `config`'s batch size, workers and prefetch.
    pub fn new(source: Arc<PairSource>, config: LoaderConfig) -> Self {
        Self {
            source,
            config,
            current: None,
        }
    }

    /// The loader settings.
    pub fn config(&self) -> &LoaderConfig {
        &self.config
    }

    /// Batch `index` of `epoch`.
    pub fn batch(&mut self, epoch: u64, index: usize) -> Result<Batch, DataError> {
        if index >= self.config.batches_per_epoch() {
            // Beyond the loader's epoch length: build it here.
            return self.source.batch(epoch, index, self.config.batch_size);
        }
        let reuse = matches!(&self.current, Some((e, l)) if *e == epoch && l.next == index);
        if !reuse {
            self.current = None; // joins the old workers first
            self.current = Some((
                epoch,
                Loader::new(self.source.clone(), &self.config, epoch, index)?,
            ));
        }
        let (_, loader) = self.current.as_mut().expect("loader just set");
        match loader.next() {
            Some(r) => r,
            None => Err(DataError::Config(format!(
                "batch {index} of epoch {epoch} is past the loader's end"
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::got10k::{Got10k, Got10kSplit};
    use crate::train::data::processing::ProcessingConfig;
    use crate::train::data::sampler::SamplerConfig;
    use crate::train::data::testutil::{write, write_frame};
    use crate::train::data::TrackingDataset;
    use crate::train::masking::MaskingKind;
    use std::path::Path;

    /// Two 24-frame GOT-10k sequences of a square moving right (64x48 frames).
    fn mini(root: &Path) {
        write(&root.join("list.txt"), "a\nb\n");
        for s in ["a", "b"] {
            let mut gt = String::new();
            for f in 0..24u32 {
                let x = 4 + f;
                gt.push_str(&format!("{x},12,14,12\n"));
                write_frame(
                    &root.join(s).join(format!("{:08}.jpg", f + 1)),
                    64,
                    48,
                    [x, 12, 14, 12],
                );
            }
            write(&root.join(s).join("groundtruth.txt"), &gt);
        }
    }

    fn source(root: &Path, seed: u64) -> Arc<PairSource> {
        let ds: Arc<dyn TrackingDataset> = Arc::new(Got10k::open(root, Got10kSplit::All).unwrap());
        let sampler = Sampler::new(vec![ds], SamplerConfig::default()).unwrap();
        let cfg = ProcessingConfig {
            template_size: 32,
            search_size: 64,
            ..Default::default()
        };
        let masking = Masking::new(MaskingKind::Cox, 32, 32, 16, 0.3).unwrap();
        Arc::new(
            PairSource::new(sampler, Processing::new(cfg).unwrap(), seed).with_masking(masking),
        )
    }

    #[test]
    fn batches_are_reproducible_and_resumable_across_thread_counts() {
        let dir = tempfile::tempdir().unwrap();
        mini(dir.path());
        let src = source(dir.path(), 11);
        let cfg = LoaderConfig {
            batch_size: 3,
            samples_per_epoch: 15,
            num_workers: 3,
            prefetch: 1,
        };
        let all: Vec<Batch> = Loader::new(src.clone(), &cfg, 2, 0)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(all.len(), 5);
        let b = &all[1];
        assert_eq!(b.template.len(), 3 * 3 * 32 * 32);
        assert_eq!(b.search.len(), 3 * 3 * 64 * 64);
        assert_eq!(b.heatmap.len(), 3 * 4 * 4);
        assert_eq!(b.search_anno.len(), 12);
        assert!(b.template_masked.as_ref().unwrap().len() == b.template.len());
        assert_eq!(
            all.iter().map(|b| b.batch).collect::<Vec<_>>(),
            vec![0, 1, 2, 3, 4]
        );
        // One worker, resumed at batch 3: the same batches 3 and 4.
        let one = LoaderConfig {
            num_workers: 1,
            ..cfg.clone()
        };
        let resumed: Vec<Batch> = Loader::new(src.clone(), &one, 2, 3)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(resumed, all[3..].to_vec());
        // A pair depends only on (seed, epoch, index).
        assert_eq!(
            src.sample(2, 4).unwrap().pair.search,
            all[1].search[3 * 64 * 64..6 * 64 * 64].to_vec()
        );
        // Another epoch or seed gives other pairs.
        let other: Vec<Batch> = Loader::new(src.clone(), &cfg, 3, 0)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_ne!(other[0].search, all[0].search);
        let other_seed = source(dir.path(), 12);
        assert_ne!(other_seed.batch(2, 0, 3).unwrap().search, all[0].search);
        // Random access through the stream: in order, after a jump, and past the end.
        let mut stream = BatchStream::new(src.clone(), cfg.clone());
        assert_eq!(stream.batch(2, 0).unwrap(), all[0]);
        assert_eq!(stream.batch(2, 1).unwrap(), all[1]);
        assert_eq!(stream.batch(2, 4).unwrap(), all[4]);
        assert_eq!(stream.batch(2, 2).unwrap(), all[2]);
        assert_eq!(stream.batch(2, 7).unwrap(), src.batch(2, 7, 3).unwrap());
        // Stopping early (dropping the loader) joins the workers without hanging.
        let mut l = Loader::new(src, &cfg, 0, 0).unwrap();
        assert!(l.next().unwrap().is_ok());
        drop(l);
    }

    #[test]
    fn unreadable_frames_are_redrawn_then_reported() {
        let dir = tempfile::tempdir().unwrap();
        mini(dir.path());
        // Corrupt every frame of sequence b: its pairs are redrawn from sequence a.
        for f in 1..=24 {
            write(
                &dir.path().join("b").join(format!("{f:08}.jpg")),
                "not a jpeg",
            );
        }
        let src = source(dir.path(), 1);
        for i in 0..4 {
            src.sample(0, i).unwrap();
        }
        for f in 1..=24 {
            write(
                &dir.path().join("a").join(format!("{f:08}.jpg")),
                "not a jpeg",
            );
        }
        let src = source(dir.path(), 1);
        let e = src.sample(0, 0).unwrap_err().to_string();
        assert!(
            e.contains("no valid training pair") && e.contains(".jpg"),
            "{e}"
        );
        let cfg = LoaderConfig {
            batch_size: 2,
            samples_per_epoch: 8,
            num_workers: 2,
            prefetch: 1,
        };
        let mut l = Loader::new(src, &cfg, 0, 0).unwrap();
        assert!(l.next().unwrap().is_err());
        assert!(l.next().is_none(), "the loader stops after an error");
    }
}
