//! Template masking operators of occlusion-robust representation learning (ORR).
//!
//! The teacher is trained to give the same template tokens for a template `Z` and a
//! masked copy `Z' = m(Z)` (docs/spec.md, section 5). A mask lives on the template's grid of
//! patch-size blocks (8x8 for a 128 px template and 16 px patches); a masked block is
//! zeroed in every channel of the *normalised* template.
//!
//! - [`CoxMasking`] is `m_C`, the spatial Cox process exactly as the reference code
//!   builds it: a Gaussian intensity on the pixel grid resized to the block grid with
//!   OpenCV `INTER_LINEAR` semantics, `Gamma ~ Poisson(floor(n_blocks * sigma))`, and
//!   thinning of `Poisson(n_blocks * max(Gamma * I))` uniform candidate blocks with
//!   acceptance `I / max I`; every accepted point masks its block.
//! - [`UniformMasking`] is `m_U` as the paper defines it (MAE-style): keep the
//!   `round((1 - sigma) * n_blocks)` blocks with the largest uniform noise and mask
//!   the others (19 of 64 at sigma 0.3). The reference's helper inverts its own mask
//!   (it zeroes 44 blocks); that defect is deliberately not reproduced.
//! - [`Masking::None`] leaves the template untouched (the "w/o ORR" ablation).
//! - [`CutMix`] is the paper's data-mixing baseline (its Table 3): instead of masking,
//!   a box of the template is replaced by the same box of another template of the
//!   batch (Yun et al., 2019: area fraction `1 - lambda`, `lambda ~ U(0, 1)`, centre
//!   uniform, clipped to the template). It mixes samples, so it works on a batch and
//!   has no block mask.

use rand::Rng;
use rand_distr::{Distribution, Poisson};
use serde::Serialize;

/// Errors of the masking operators.
#[derive(Debug, thiserror::Error)]
pub enum MaskingError {
    /// The template side is not a multiple of the block size.
    #[error("template {height}x{width} is not a whole number of {block}x{block} blocks")]
    NotBlockAligned {
        /// Template height in pixels.
        height: usize,
        /// Template width in pixels.
        width: usize,
        /// Block side in pixels.
        block: usize,
    },
    /// The template is larger than any crop a tracker uses.
    #[error("template {height}x{width} is larger than {max}x{max} pixels")]
    TooLarge {
        /// Template height in pixels.
        height: usize,
        /// Template width in pixels.
        width: usize,
        /// The largest side accepted ([`MAX_TEMPLATE_SIDE`]).
        max: usize,
    },
    /// The mask ratio is outside `[0, 1]`.
    #[error("mask ratio {0} is outside [0, 1]")]
    BadRatio(f64),
    /// An unknown operator name.
    #[error("unknown masking operator {0:?}: expected \"cox\", \"uniform\" or \"none\"")]
    UnknownOperator(String),
    /// A grid rendering would be larger than [`MAX_GRID_BYTES`].
    #[error(
        "a grid of {tiles} tiles of {size}x{size} pixels is {width}x{height} pixels ({mib} MiB \
         of RGB), more than the {max_mib} MiB a rendering may take"
    )]
    GridTooLarge {
        /// Tiles: the clean template and one per mask.
        tiles: usize,
        /// Tile side in pixels.
        size: usize,
        /// Grid width in pixels.
        width: usize,
        /// Grid height in pixels.
        height: usize,
        /// Its size in MiB (rounded up).
        mib: usize,
        /// [`MAX_GRID_BYTES`] in MiB.
        max_mib: usize,
    },
    /// A template buffer does not have the size the mask expects.
    #[error(
        "template buffer holds {got} values, expected {expected} ({channels}x{height}x{width})"
    )]
    BadTemplate {
        /// Number of values given.
        got: usize,
        /// Number of values expected.
        expected: usize,
        /// Channels.
        channels: usize,
        /// Height in pixels.
        height: usize,
        /// Width in pixels.
        width: usize,
    },
}

/// Which masking operator: the names used by configs and `ortrack mask --operator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MaskingKind {
    /// `m_C`, the spatial Cox process of the reference code.
    Cox,
    /// `m_U`, uniform (MAE-style) block masking as the paper defines it.
    Uniform,
    /// No masking.
    None,
}

impl MaskingKind {
    /// The operator's name as configs spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            MaskingKind::Cox => "cox",
            MaskingKind::Uniform => "uniform",
            MaskingKind::None => "none",
        }
    }
}

impl std::str::FromStr for MaskingKind {
    type Err = MaskingError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "cox" | "m_c" => Ok(MaskingKind::Cox),
            "uniform" | "m_u" | "random" => Ok(MaskingKind::Uniform),
            "none" | "off" => Ok(MaskingKind::None),
            _ => Err(MaskingError::UnknownOperator(s.to_string())),
        }
    }
}

/// A mask over the template's block grid: `true` = the block is masked (occluded).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlockMask {
    rows: usize,
    cols: usize,
    masked: Vec<bool>,
}

impl BlockMask {
    /// A mask with no block masked.
    pub fn clear(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            masked: vec![false; rows * cols],
        }
    }

    /// Rows of the block grid.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Columns of the block grid.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Whether block (`row`, `col`) is masked.
    pub fn is_masked(&self, row: usize, col: usize) -> bool {
        self.masked[row * self.cols + col]
    }

    /// Marks block (`row`, `col`) as masked.
    pub fn mask(&mut self, row: usize, col: usize) {
        self.masked[row * self.cols + col] = true;
    }

    /// The blocks, row-major, `true` = masked.
    pub fn blocks(&self) -> &[bool] {
        &self.masked
    }

    /// Number of masked blocks.
    pub fn num_masked(&self) -> usize {
        self.masked.iter().filter(|&&m| m).count()
    }

    /// Zeroes the masked blocks of a CHW template in place (`channels x height x
    /// width`, row-major); `height` and `width` must be the grid times a whole block.
    pub fn apply(
        &self,
        template: &mut [f32],
        channels: usize,
        height: usize,
        width: usize,
    ) -> Result<(), MaskingError> {
        let expected = channels * height * width;
        let aligned = self.rows > 0
            && self.cols > 0
            && height.is_multiple_of(self.rows)
            && width.is_multiple_of(self.cols)
            && height / self.rows == width / self.cols;
        if template.len() != expected || !aligned {
            return Err(MaskingError::BadTemplate {
                got: template.len(),
                expected,
                channels,
                height,
                width,
            });
        }
        let block = height / self.rows;
        for c in 0..channels {
            let plane = &mut template[c * height * width..(c + 1) * height * width];
            for y in 0..height {
                let row = &mut plane[y * width..(y + 1) * width];
                let by = y / block;
                for bx in 0..self.cols {
                    if self.is_masked(by, bx) {
                        row[bx * block..(bx + 1) * block].fill(0.0);
                    }
                }
            }
        }
        Ok(())
    }
}

/// The largest template side a masking operator is built for (the paper's templates
/// are 128 px or less; the Cox process's pixel intensity is `height x width` f64).
pub const MAX_TEMPLATE_SIDE: usize = 4096;

/// The block grid of a template: `rows x cols` blocks of `block` pixels.
fn block_grid(height: usize, width: usize, block: usize) -> Result<(usize, usize), MaskingError> {
    if height > MAX_TEMPLATE_SIDE || width > MAX_TEMPLATE_SIDE {
        return Err(MaskingError::TooLarge {
            height,
            width,
            max: MAX_TEMPLATE_SIDE,
        });
    }
    if block == 0
        || height == 0
        || width == 0
        || !height.is_multiple_of(block)
        || !width.is_multiple_of(block)
    {
        return Err(MaskingError::NotBlockAligned {
            height,
            width,
            block,
        });
    }
    Ok((height / block, width / block))
}

fn check_ratio(ratio: f64) -> Result<(), MaskingError> {
    if !(0.0..=1.0).contains(&ratio) {
        return Err(MaskingError::BadRatio(ratio));
    }
    Ok(())
}

/// The reference's Cox intensity on the pixel grid, normalised to sum 1: an isotropic
/// Gaussian density centred on the template, evaluated at integer offsets
/// `-height/2 .. height/2 - 1` (rows) and `-width/2 .. width/2 - 1` (columns), with a
/// standard deviation of half the template side on each axis (64 px for 128 px).
///
/// The reference builds the covariance as `64 * side/2`, which equals `(side/2)^2`
/// at its only size, 128 px; for other template sizes ortrack keeps docs/spec.md's
/// "half the side" so the block-grid distribution does not depend on resolution.
/// Row-major `height x width`, float64.
pub fn cox_pixel_intensity(height: usize, width: usize) -> Vec<f64> {
    let var_y = (height as f64 / 2.0).powi(2);
    let var_x = (width as f64 / 2.0).powi(2);
    let (hy, hx) = ((height / 2) as f64, (width / 2) as f64);
    let mut out = Vec::with_capacity(height * width);
    for r in 0..height {
        let dy = r as f64 - hy;
        for c in 0..width {
            let dx = c as f64 - hx;
            out.push((-0.5 * (dy * dy / var_y + dx * dx / var_x)).exp());
        }
    }
    let sum: f64 = out.iter().sum();
    out.iter_mut().for_each(|v| *v /= sum);
    out
}

/// One axis of OpenCV's `INTER_LINEAR` resize: for each output index, the source index
/// and the two weights (OpenCV computes the weights in float32: `fx = (float)((dx + 0.5)
/// * scale - 0.5)`, clamped at both borders).
fn linear_taps(src: usize, dst: usize) -> Vec<(usize, usize, f64, f64)> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor() as i64;
            let mut frac = f - s as f32;
            if s < 0 {
                s = 0;
                frac = 0.0;
            }
            if s >= src as i64 - 1 {
                s = src as i64 - 1;
                frac = 0.0;
            }
            let s = s as usize;
            let s1 = (s + 1).min(src - 1);
            (s, s1, (1.0 - frac) as f64, frac as f64)
        })
        .collect()
}

/// Bilinear resize of a float64 image with OpenCV `INTER_LINEAR` semantics
/// (half-pixel centres, edge clamp, float32 weights, float64 sums; horizontal pass
/// first, then vertical, as OpenCV's `resizeGeneric_` does).
pub fn resize_linear_f64(
    src: &[f64],
    src_h: usize,
    src_w: usize,
    dst_h: usize,
    dst_w: usize,
) -> Vec<f64> {
    assert_eq!(src.len(), src_h * src_w, "source buffer size");
    let xt = linear_taps(src_w, dst_w);
    let yt = linear_taps(src_h, dst_h);
    let hrow = |r: usize| -> Vec<f64> {
        let row = &src[r * src_w..(r + 1) * src_w];
        xt.iter()
            .map(|&(s0, s1, a0, a1)| row[s0] * a0 + row[s1] * a1)
            .collect()
    };
    let mut out = Vec::with_capacity(dst_h * dst_w);
    for &(r0, r1, b0, b1) in &yt {
        let (h0, h1) = (hrow(r0), hrow(r1));
        out.extend(h0.iter().zip(&h1).map(|(p, q)| p * b0 + q * b1));
    }
    out
}

/// `m_C`: occluded blocks drawn from a spatial Cox process concentrated on the
/// template centre, as the reference ORTrack code implements it.
#[derive(Debug, Clone)]
pub struct CoxMasking {
    rows: usize,
    cols: usize,
    ratio: f64,
    intensity: Vec<f64>,
    max_intensity: f64,
}

impl CoxMasking {
    /// The operator for a `height x width` template of `block`-pixel blocks and mask
    /// ratio `ratio` (0.3 in the reference).
    pub fn new(
        height: usize,
        width: usize,
        block: usize,
        ratio: f64,
    ) -> Result<Self, MaskingError> {
        let (rows, cols) = block_grid(height, width, block)?;
        check_ratio(ratio)?;
        let pixels = cox_pixel_intensity(height, width);
        let mut intensity = resize_linear_f64(&pixels, height, width, rows, cols);
        let sum: f64 = intensity.iter().sum();
        intensity.iter_mut().for_each(|v| *v /= sum);
        let max_intensity = intensity.iter().cloned().fold(f64::MIN, f64::max);
        Ok(Self {
            rows,
            cols,
            ratio,
            intensity,
            max_intensity,
        })
    }

    /// The block-grid intensity `I` (row-major, sums to 1).
    pub fn intensity(&self) -> &[f64] {
        &self.intensity
    }

    /// The mask ratio sigma.
    pub fn ratio(&self) -> f64 {
        self.ratio
    }

    /// Mean of the Poisson count `Gamma`: `floor(n_blocks * sigma)` (19 for 64 blocks
    /// at 0.3; the reference's `int(H * W * mask_ratio)`).
    pub fn poisson_mean(&self) -> f64 {
        ((self.rows * self.cols) as f64 * self.ratio).floor()
    }

    /// Draws one mask.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> BlockMask {
        let mut mask = BlockMask::clear(self.rows, self.cols);
        let gamma = poisson(rng, self.poisson_mean());
        // Candidates: a homogeneous process at the intensity's maximum over the grid.
        let candidates = poisson(
            rng,
            gamma * self.max_intensity * (self.rows * self.cols) as f64,
        );
        for _ in 0..candidates as u64 {
            let x = rng.random_range(0..self.cols);
            let y = rng.random_range(0..self.rows);
            // The reference looks the acceptance up as intensity[x, y]; the intensity
            // is symmetric (same grid on both axes), so [y, x] is the same number.
            let accept = self.intensity[y * self.cols + x] / self.max_intensity;
            if rng.random::<f64>() < accept {
                mask.mask(y, x);
            }
        }
        mask
    }
}

fn poisson<R: Rng + ?Sized>(rng: &mut R, lambda: f64) -> f64 {
    if lambda > 0.0 {
        // `Poisson::new` only fails for non-finite or non-positive lambda.
        Poisson::new(lambda).map(|d| d.sample(rng)).unwrap_or(0.0)
    } else {
        0.0
    }
}

/// `m_U`: `round((1 - sigma) * n_blocks)` blocks kept uniformly at random, the rest
/// masked (the paper's MAE-style definition).
#[derive(Debug, Clone)]
pub struct UniformMasking {
    rows: usize,
    cols: usize,
    ratio: f64,
    num_masked: usize,
}

impl UniformMasking {
    /// The operator for a `height x width` template of `block`-pixel blocks.
    pub fn new(
        height: usize,
        width: usize,
        block: usize,
        ratio: f64,
    ) -> Result<Self, MaskingError> {
        let (rows, cols) = block_grid(height, width, block)?;
        check_ratio(ratio)?;
        let n = rows * cols;
        let keep = (((1.0 - ratio) * n as f64).round_ties_even() as usize).min(n);
        Ok(Self {
            rows,
            cols,
            ratio,
            num_masked: n - keep,
        })
    }

    /// Number of blocks every mask hides (19 of 64 at sigma 0.3).
    pub fn num_masked(&self) -> usize {
        self.num_masked
    }

    /// The mask ratio sigma.
    pub fn ratio(&self) -> f64 {
        self.ratio
    }

    /// Draws one mask (a uniformly random subset of `num_masked` blocks, which is the
    /// distribution of "mask all but the K largest of n uniform draws").
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> BlockMask {
        let mut mask = BlockMask::clear(self.rows, self.cols);
        for i in rand::seq::index::sample(rng, self.rows * self.cols, self.num_masked) {
            mask.masked[i] = true;
        }
        mask
    }
}

/// A masking operator chosen at run time.
#[derive(Debug, Clone)]
pub enum Masking {
    /// `m_C`.
    Cox(CoxMasking),
    /// `m_U`.
    Uniform(UniformMasking),
    /// No masking over a `rows x cols` grid.
    None {
        /// Grid rows.
        rows: usize,
        /// Grid columns.
        cols: usize,
    },
}

impl Masking {
    /// The operator `kind` for a `height x width` template of `block`-pixel blocks.
    pub fn new(
        kind: MaskingKind,
        height: usize,
        width: usize,
        block: usize,
        ratio: f64,
    ) -> Result<Self, MaskingError> {
        Ok(match kind {
            MaskingKind::Cox => Masking::Cox(CoxMasking::new(height, width, block, ratio)?),
            MaskingKind::Uniform => {
                Masking::Uniform(UniformMasking::new(height, width, block, ratio)?)
            }
            MaskingKind::None => {
                let (rows, cols) = block_grid(height, width, block)?;
                Masking::None { rows, cols }
            }
        })
    }

    /// Which operator this is.
    pub fn kind(&self) -> MaskingKind {
        match self {
            Masking::Cox(_) => MaskingKind::Cox,
            Masking::Uniform(_) => MaskingKind::Uniform,
            Masking::None { .. } => MaskingKind::None,
        }
    }

    /// Draws one mask.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> BlockMask {
        match self {
            Masking::Cox(m) => m.sample(rng),
            Masking::Uniform(m) => m.sample(rng),
            Masking::None { rows, cols } => BlockMask::clear(*rows, *cols),
        }
    }

    /// Masks a batch of CHW templates in place (`batch x channels x height x width`,
    /// row-major), one independent draw per template, in batch order.
    pub fn mask_batch<R: Rng + ?Sized>(
        &self,
        templates: &mut [f32],
        channels: usize,
        height: usize,
        width: usize,
        rng: &mut R,
    ) -> Result<(), MaskingError> {
        let per = channels * height * width;
        if per == 0 || !templates.len().is_multiple_of(per) {
            return Err(MaskingError::BadTemplate {
                got: templates.len(),
                expected: per,
                channels,
                height,
                width,
            });
        }
        for t in templates.chunks_exact_mut(per) {
            self.sample(rng).apply(t, channels, height, width)?;
        }
        Ok(())
    }

    /// Grid size (rows, cols).
    pub fn grid(&self) -> (usize, usize) {
        match self {
            Masking::Cox(m) => (m.rows, m.cols),
            Masking::Uniform(m) => (m.rows, m.cols),
            Masking::None { rows, cols } => (*rows, *cols),
        }
    }
}

/// CutMix on the template: the "other view" of ORR is the template with a box
/// taken from the next template of the batch (sample `i` from sample `(i + 1) % B`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CutMix;

/// A pixel box `[y0, y1) x [x0, x1)` of a template.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CutBox {
    /// First row.
    pub y0: usize,
    /// One past the last row.
    pub y1: usize,
    /// First column.
    pub x0: usize,
    /// One past the last column.
    pub x1: usize,
}

impl CutMix {
    /// One CutMix box for a `height x width` template: `lambda ~ U(0, 1)`, a box of
    /// `sqrt(1 - lambda)` of each side centred at a uniform pixel, clipped (so the
    /// pasted area fraction is at most `1 - lambda`).
    pub fn sample_box<R: Rng + ?Sized>(height: usize, width: usize, rng: &mut R) -> CutBox {
        let lambda: f64 = rng.random();
        let cut = (1.0 - lambda).sqrt();
        let (ch, cw) = (
            (height as f64 * cut) as usize,
            (width as f64 * cut) as usize,
        );
        let cy = rng.random_range(0..height.max(1));
        let cx = rng.random_range(0..width.max(1));
        CutBox {
            y0: cy.saturating_sub(ch / 2),
            y1: (cy + ch / 2).min(height),
            x0: cx.saturating_sub(cw / 2),
            x1: (cx + cw / 2).min(width),
        }
    }
}

/// Statistics of an operator over many draws, in the shape of
/// `fixtures/masking/masking_stats.json` (and `ortrack mask --stats --json`).
#[derive(Debug, Clone, Serialize)]
pub struct MaskStats {
    /// Operator name.
    pub operator: String,
    /// Mask ratio sigma.
    pub ratio: f64,
    /// Number of masks drawn.
    pub samples: usize,
    /// Mean number of masked blocks per mask.
    pub mean_masked_blocks: f64,
    /// Standard deviation (unbiased, as `torch.std`) of the number of masked blocks.
    pub std_masked_blocks: f64,
    /// Per-block probability of being masked, `rows x cols`.
    pub p_block_masked: Vec<Vec<f64>>,
    /// Histogram of masked-block counts (index = count, 0..=n_blocks).
    #[serde(skip)]
    pub hist_masked_blocks: Vec<u64>,
}

impl MaskStats {
    /// Draws `samples` masks from `masking` and summarises them. Polls
    /// [`crate::cancel`] between draws: `Err(Interrupted)` once a signal came.
    pub fn collect<R: Rng + ?Sized>(
        masking: &Masking,
        ratio: f64,
        samples: usize,
        rng: &mut R,
    ) -> Result<Self, crate::cancel::Interrupted> {
        let (rows, cols) = masking.grid();
        let mut counts = vec![0u64; rows * cols];
        let mut hist = vec![0u64; rows * cols + 1];
        let (mut sum, mut sum_sq) = (0f64, 0f64);
        // A check per 1024 blocks drawn: at most ~0.1 ms between checks on the
        // default 8x8 grid, one check per draw on large grids.
        let every = (1024 / (rows * cols).max(1)).max(1);
        for i in 0..samples {
            if i % every == 0 {
                crate::cancel::check()?;
            }
            let m = masking.sample(rng);
            let mut k = 0usize;
            for (c, &b) in counts.iter_mut().zip(m.blocks()) {
                if b {
                    *c += 1;
                    k += 1;
                }
            }
            hist[k] += 1;
            sum += k as f64;
            sum_sq += (k * k) as f64;
        }
        let n = samples.max(1) as f64;
        let mean = sum / n;
        let var = if samples > 1 {
            ((sum_sq - n * mean * mean) / (n - 1.0)).max(0.0)
        } else {
            0.0
        };
        let p_block_masked = (0..rows)
            .map(|r| (0..cols).map(|c| counts[r * cols + c] as f64 / n).collect())
            .collect();
        Ok(Self {
            operator: masking.kind().as_str().to_string(),
            ratio,
            samples,
            mean_masked_blocks: mean,
            std_masked_blocks: var.sqrt(),
            p_block_masked,
            hist_masked_blocks: hist,
        })
    }

    /// Mean masked probability of the 4 (2x2) centre blocks (even grids) or the centre
    /// block (odd grids).
    pub fn p_center(&self) -> f64 {
        let rows = self.p_block_masked.len();
        let cols = self.p_block_masked.first().map_or(0, |r| r.len());
        let rs: Vec<usize> = if rows.is_multiple_of(2) {
            vec![rows / 2 - 1, rows / 2]
        } else {
            vec![rows / 2]
        };
        let cs: Vec<usize> = if cols.is_multiple_of(2) {
            vec![cols / 2 - 1, cols / 2]
        } else {
            vec![cols / 2]
        };
        let mut s = 0.0;
        for &r in &rs {
            for &c in &cs {
                s += self.p_block_masked[r][c];
            }
        }
        s / (rs.len() * cs.len()) as f64
    }

    /// Mean masked probability of the 4 corner blocks.
    pub fn p_corners(&self) -> f64 {
        let p = &self.p_block_masked;
        let (r, c) = (p.len() - 1, p[0].len() - 1);
        (p[0][0] + p[0][c] + p[r][0] + p[r][c]) / 4.0
    }
}

/// The most bytes (RGB, 8 bits per channel) a [`render_masked_templates`] grid may
/// take: 256 MiB, e.g. 1000 examples of 128 px (50 MiB) or 3 of 4096 px (192 MiB).
pub const MAX_GRID_BYTES: usize = 256 << 20;

/// The `(width, height)` in pixels of a [`render_masked_templates`] grid of
/// `tiles` tiles of `size` pixels, `columns` per row (saturating: a size past
/// any machine stays past [`MAX_GRID_BYTES`]).
pub fn grid_dimensions(size: usize, tiles: usize, columns: usize) -> (usize, usize) {
    const GAP: usize = 4;
    let columns = columns.max(1);
    let rows = tiles.div_ceil(columns);
    let side = |n: usize| {
        n.saturating_mul(size)
            .saturating_add(n.saturating_add(1).saturating_mul(GAP))
    };
    (side(columns), side(rows))
}

/// `Err(GridTooLarge)` when a grid of `tiles` tiles of `size` pixels, `columns` per
/// row, would take more than [`MAX_GRID_BYTES`]: the check to make before drawing
/// its masks.
pub fn check_grid_size(size: usize, tiles: usize, columns: usize) -> Result<(), MaskingError> {
    let (width, height) = grid_dimensions(size, tiles, columns);
    let bytes = width.saturating_mul(height).saturating_mul(3);
    if bytes > MAX_GRID_BYTES || width > u32::MAX as usize || height > u32::MAX as usize {
        return Err(MaskingError::GridTooLarge {
            tiles,
            size,
            width,
            height,
            mib: bytes.div_ceil(1 << 20),
            max_mib: MAX_GRID_BYTES >> 20,
        });
    }
    Ok(())
}

/// Renders masked copies of a normalised CHW template (`3 x size x size`) as a PNG-ready
/// grid: the clean template first, then one tile per mask, `columns` tiles per row,
/// 4-pixel white gutters. Values are denormalised with `mean`/`std`; a masked block
/// shows as 0 in normalised space, i.e. the mean colour, with a red outline so
/// the blocks stand out.
pub fn render_masked_templates(
    template: &[f32],
    size: usize,
    masks: &[BlockMask],
    columns: usize,
    mean: [f32; 3],
    std: [f32; 3],
) -> Result<image::RgbImage, MaskingError> {
    let plane = size * size;
    if template.len() != 3 * plane {
        return Err(MaskingError::BadTemplate {
            got: template.len(),
            expected: 3 * plane,
            channels: 3,
            height: size,
            width: size,
        });
    }
    let columns = columns.max(1);
    let tiles = masks.len() + 1;
    check_grid_size(size, tiles, columns)?;
    let gap = 4usize;
    let (w, h) = grid_dimensions(size, tiles, columns);
    let mut img = image::RgbImage::from_pixel(w as u32, h as u32, image::Rgb([255, 255, 255]));
    for t in 0..tiles {
        let mut z = template.to_vec();
        let mask = if t == 0 { None } else { Some(&masks[t - 1]) };
        if let Some(m) = mask {
            m.apply(&mut z, 3, size, size)?;
        }
        let (ox, oy) = (
            gap + (t % columns) * (size + gap),
            gap + (t / columns) * (size + gap),
        );
        for y in 0..size {
            for x in 0..size {
                let mut px = [0u8; 3];
                for c in 0..3 {
                    let v = (z[c * plane + y * size + x] * std[c] + mean[c]) * 255.0;
                    px[c] = v.round().clamp(0.0, 255.0) as u8;
                }
                if let Some(m) = mask {
                    let block = size / m.rows();
                    let (by, bx) = (y / block, x / block);
                    let edge = y % block == 0
                        || x % block == 0
                        || y % block == block - 1
                        || x % block == block - 1;
                    if m.is_masked(by, bx) && edge {
                        px = [220, 30, 30];
                    }
                }
                img.put_pixel((ox + x) as u32, (oy + y) as u32, image::Rgb(px));
            }
        }
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    //! Contract: the Cox intensity equals the reference's (float64, OpenCV resize) to
    //! 1e-12 relative; mask statistics over 100,000 draws match
    //! `fixtures/masking/masking_stats.json` within the tolerances.
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn stats_fixture() -> serde_json::Value {
        let dir = ortrack_testing::fixtures();
        let text = std::fs::read_to_string(dir.join("masking/masking_stats.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    fn f64_tensor(name: &str) -> (Vec<usize>, Vec<f64>) {
        let dir = ortrack_testing::fixtures();
        let bytes = std::fs::read(dir.join("masking/cox_intensity.safetensors")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F64);
        let v = t
            .data()
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
            .collect();
        (t.shape().to_vec(), v)
    }

    fn max_rel(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| ((x - y) / y.abs().max(1e-300)).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn cox_intensity_matches_reference() {
        let (shape, want_px) = f64_tensor("intensity_128x128");
        assert_eq!(shape, vec![128, 128]);
        // Same density, scipy's log-space evaluation vs ours: last-bits differences only.
        assert!(max_rel(&cox_pixel_intensity(128, 128), &want_px) < 1e-12);
        let (shape, want) = f64_tensor("intensity_8x8");
        assert_eq!(shape, vec![8, 8]);
        let cox = CoxMasking::new(128, 128, 16, 0.3).unwrap();
        // Two-tap weights of exactly 0.5 and two renormalisations: a few ulps at most.
        assert!(
            max_rel(cox.intensity(), &want) < 1e-12,
            "{:?}",
            cox.intensity()
        );
        // The grid's asymmetry (offsets -64..63) is visible: corner (0,0) < (7,7).
        assert!(want[0] < want[63]);
    }

    #[test]
    fn a_template_past_the_bound_is_refused_before_its_intensity_is_allocated() {
        for kind in [MaskingKind::Cox, MaskingKind::Uniform] {
            let e = Masking::new(kind, 100_000, 100_000, 16, 0.3).unwrap_err();
            assert!(matches!(e, MaskingError::TooLarge { .. }), "{e}");
            assert!(Masking::new(kind, MAX_TEMPLATE_SIDE, 16, 16, 0.3).is_ok());
        }
    }

    #[test]
    fn a_grid_past_the_byte_bound_is_refused_before_anything_is_drawn() {
        // The documented extremes: 1000 examples of 128 px, 3 of 4096 px.
        assert!(check_grid_size(128, 1001, 4).is_ok());
        assert!(check_grid_size(MAX_TEMPLATE_SIDE, 4, 4).is_ok());
        // The audit's case: 1001 tiles of 4096 px would be 50 GB.
        let e = check_grid_size(MAX_TEMPLATE_SIDE, 1001, 4).unwrap_err();
        assert!(matches!(e, MaskingError::GridTooLarge { .. }), "{e}");
        assert!(e.to_string().contains("16404x1029104 pixels"), "{e}");
        // Sizes past usize stay refused instead of wrapping.
        assert!(check_grid_size(usize::MAX, usize::MAX, 4).is_err());
        // 20,000 examples of 128 px: 1 GB, refused by the renderer itself.
        let t = vec![0f32; 3 * 128 * 128];
        let masks = vec![BlockMask::clear(8, 8); 20_000];
        let e = render_masked_templates(&t, 128, &masks, 4, [0.0; 3], [1.0; 3]).unwrap_err();
        assert!(matches!(e, MaskingError::GridTooLarge { .. }), "{e}");
    }

    #[test]
    fn opencv_linear_taps_upscale_and_clamp() {
        // 2 -> 4 upscaling: fx = (d + 0.5) / 2 - 0.5 = -0.25, 0.25, 0.75, 1.25 -> clamped.
        let out = resize_linear_f64(&[0.0, 4.0], 1, 2, 1, 4);
        assert_eq!(out, vec![0.0, 1.0, 3.0, 4.0]);
    }

    #[test]
    fn cox_statistics_match_reference() {
        let fx = stats_fixture();
        let cox_fx = &fx["operators"]["cox"];
        let m = Masking::new(MaskingKind::Cox, 128, 128, 16, 0.3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let s = MaskStats::collect(&m, 0.3, 100_000, &mut rng).unwrap();
        let want_mean = cox_fx["mean_masked_blocks"].as_f64().unwrap();
        // Issue tolerance; the standard error of the mean is 4.7/sqrt(1e5) = 0.015.
        assert!(
            (s.mean_masked_blocks - want_mean).abs() < 0.1,
            "mean {}",
            s.mean_masked_blocks
        );
        // Standard error of a std over 1e5 draws is ~0.011; 0.1 is ~9 of them.
        let want_std = cox_fx["std_masked_blocks"].as_f64().unwrap();
        assert!(
            (s.std_masked_blocks - want_std).abs() < 0.1,
            "std {}",
            s.std_masked_blocks
        );
        // Issue tolerances (0.01); standard errors are ~0.0007 for the 4-block means.
        let pc = cox_fx["p_center4_masked"].as_f64().unwrap();
        let pk = cox_fx["p_corner4_masked"].as_f64().unwrap();
        assert!((s.p_center() - pc).abs() < 0.01, "centre {}", s.p_center());
        assert!(
            (s.p_corners() - pk).abs() < 0.01,
            "corners {}",
            s.p_corners()
        );
        // Every block: standard error <= 0.0015 per block; 0.01 is > 6 of them.
        let want_p = cox_fx["p_block_masked"].as_array().unwrap();
        for (r, row) in want_p.iter().enumerate() {
            for (c, v) in row.as_array().unwrap().iter().enumerate() {
                let d = (s.p_block_masked[r][c] - v.as_f64().unwrap()).abs();
                assert!(d < 0.01, "block ({r},{c}) off by {d}");
            }
        }
    }

    #[test]
    fn uniform_masks_exactly_19_of_64() {
        let m = Masking::new(MaskingKind::Uniform, 128, 128, 16, 0.3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let s = MaskStats::collect(&m, 0.3, 100_000, &mut rng).unwrap();
        assert_eq!(s.hist_masked_blocks[19], 100_000);
        assert_eq!(s.std_masked_blocks, 0.0);
        // Uniform: every block at 19/64 = 0.297; standard error 0.0014, 0.01 is 7 of them.
        for row in &s.p_block_masked {
            for &p in row {
                assert!((p - 19.0 / 64.0).abs() < 0.01, "{p}");
            }
        }
        // The reference's inverted helper masks 44: we must not.
        let fx = stats_fixture();
        assert_eq!(
            fx["operators"]["uniform"]["mean_masked_blocks"].as_f64(),
            Some(44.0)
        );
    }

    #[test]
    fn generic_grid_and_apply() {
        // A 64 px template with 16 px blocks: a 4x4 grid; m_U at 0.3 keeps round(11.2) = 11.
        let u = UniformMasking::new(64, 64, 16, 0.3).unwrap();
        assert_eq!(u.num_masked(), 5);
        let cox = CoxMasking::new(64, 64, 16, 0.3).unwrap();
        assert_eq!(cox.intensity().len(), 16);
        assert_eq!(cox.poisson_mean(), 4.0);
        let mut mask = BlockMask::clear(4, 4);
        mask.mask(1, 2);
        let mut t = vec![1.0f32; 3 * 64 * 64];
        mask.apply(&mut t, 3, 64, 64).unwrap();
        let zeros = t.iter().filter(|&&v| v == 0.0).count();
        assert_eq!(zeros, 3 * 16 * 16);
        // Pixel (y 16, x 32) of channel 2 lies in block (1, 2); (y 15, x 32) does not.
        assert_eq!(t[2 * 4096 + 16 * 64 + 32], 0.0);
        assert_eq!(t[2 * 4096 + 15 * 64 + 32], 1.0);
        assert!(mask.apply(&mut t[..100], 3, 64, 64).is_err());
        assert!(CoxMasking::new(100, 100, 16, 0.3).is_err());
        assert!(UniformMasking::new(128, 128, 16, 1.5).is_err());
        let m = Masking::new(MaskingKind::Uniform, 64, 64, 16, 0.3).unwrap();
        let mut batch = vec![1.0f32; 2 * 3 * 64 * 64];
        m.mask_batch(&mut batch, 3, 64, 64, &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap();
        let per: Vec<usize> = batch
            .chunks(3 * 4096)
            .map(|t| t.iter().filter(|&&v| v == 0.0).count())
            .collect();
        assert_eq!(per, vec![5 * 3 * 256, 5 * 3 * 256]);
        assert!(m
            .mask_batch(
                &mut batch[..7],
                3,
                64,
                64,
                &mut ChaCha8Rng::seed_from_u64(0)
            )
            .is_err());
        let masks = vec![mask.clone(), BlockMask::clear(4, 4)];
        let img = render_masked_templates(&vec![0.0; 3 * 4096], 64, &masks, 2, [0.5; 3], [0.25; 3])
            .unwrap();
        // 2 columns x 2 rows of 64 px tiles with 4 px gutters.
        assert_eq!(img.dimensions(), (2 * 64 + 3 * 4, 2 * 64 + 3 * 4));
        // Tile 1 (top right), block (1, 2) outline is red; inside it the mean colour.
        assert_eq!(img.get_pixel(4 + 68 + 32, 4 + 16).0, [220, 30, 30]);
        assert_eq!(img.get_pixel(4 + 68 + 40, 4 + 24).0, [128, 128, 128]);
        assert_eq!("COX".parse::<MaskingKind>().unwrap(), MaskingKind::Cox);
        assert!("thomas".parse::<MaskingKind>().is_err());
    }
}
