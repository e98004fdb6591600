//! `ortrack mask`: statistics and example renderings of the ORR masking operators.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use ortrack::preprocess::{sample_target, Normalizer, IMAGENET_MEAN, IMAGENET_STD};
use ortrack::train::masking::{
    check_grid_size, render_masked_templates, MaskStats, Masking, MaskingKind,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Arguments of `ortrack mask`.
#[derive(clap::Args)]
pub struct Args {
    /// Masking operator: `cox` (m_C, the reference's Cox process), `uniform` (m_U, the
    /// paper's MAE-style masking) or `none`.
    #[arg(long, default_value = "cox")]
    pub operator: String,
    /// Mask ratio sigma.
    #[arg(long, default_value_t = 0.3)]
    pub ratio: f64,
    /// Number of masks drawn for the statistics (1 to 10^8, and at most 10^10
    /// blocks drawn in all: 10^8 masks of the default 8x8 grid take about a
    /// minute, a 4096x4096 grid of 1 px blocks allows 596 masks).
    #[arg(long, default_value_t = 100_000,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=100_000_000))]
    pub samples: usize,
    /// Print statistics (the default when `--out` is not given).
    #[arg(long)]
    pub stats: bool,
    /// Print the statistics as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write a PNG grid: the clean template, then masked examples.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Number of masked examples in the grid (0 to 1000, and a grid of at most
    /// 256 MiB: 1000 examples of 128 px, 83 of 1024 px, 3 of 4096 px).
    #[arg(long, default_value_t = 11,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=1000))]
    pub examples: usize,
    /// Image to cut the template from (default: the first frame of the demo
    /// sequence, with its target as the box).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Target box `x,y,w,h` in the image (required with `--image`).
    #[arg(long, value_delimiter = ',', num_args = 4)]
    pub bbox: Option<Vec<f64>>,
    /// Template side in pixels (at most 4096; the trackers use 128).
    #[arg(long, default_value_t = 128)]
    pub template_size: usize,
    /// Block (patch) side in pixels.
    #[arg(long, default_value_t = 16)]
    pub block: usize,
    /// Random seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The most blocks the statistics draw in all (`--samples` x blocks per mask):
/// 10^8 masks of the default 8x8 grid (about a minute), or 596 masks of a
/// 4096x4096 grid of 1 px blocks (about ten minutes; each such mask is 16.7
/// million blocks). A run can be interrupted with Ctrl-C at any time.
const MAX_BLOCK_DRAWS: u128 = 10_000_000_000;

/// Masks per row of the `--out` grid.
const GRID_COLUMNS: usize = 4;

/// Runs `ortrack mask`.
pub fn run(a: Args) -> Result<()> {
    let kind: MaskingKind = a.operator.parse()?;
    let masking = Masking::new(kind, a.template_size, a.template_size, a.block, a.ratio)?;
    let stats = a.stats || a.json || a.out.is_none();
    // Both bounds before any work: a refused rendering does not wait for the
    // statistics, nor its masks for the allocator.
    let (rows, cols) = masking.grid();
    let blocks = (rows * cols) as u128;
    if stats && a.samples as u128 * blocks > MAX_BLOCK_DRAWS {
        bail!(
            "--samples {} masks of {rows}x{cols} blocks (--template-size {}, --block {}) are {} \
             block draws, more than the {MAX_BLOCK_DRAWS} allowed: give --samples {} or fewer, \
             or a larger --block",
            a.samples,
            a.template_size,
            a.block,
            a.samples as u128 * blocks,
            MAX_BLOCK_DRAWS / blocks
        );
    }
    if a.out.is_some() {
        check_grid_size(a.template_size, a.examples + 1, GRID_COLUMNS).with_context(|| {
            format!(
                "--examples {} with --template-size {}: give fewer examples or a smaller \
                 template",
                a.examples, a.template_size
            )
        })?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    if stats {
        let s = MaskStats::collect(&masking, a.ratio, a.samples, &mut rng)?;
        if a.json {
            println!("{}", serde_json::to_string(&s)?);
        } else {
            println!(
                "{} sigma {}: {} masks, masked blocks {:.3} +- {:.3} of {}, centre p {:.3}, corner p {:.3}",
                s.operator,
                s.ratio,
                s.samples,
                s.mean_masked_blocks,
                s.std_masked_blocks,
                masking.grid().0 * masking.grid().1,
                s.p_center(),
                s.p_corners()
            );
            for row in &s.p_block_masked {
                let cells: Vec<String> = row.iter().map(|p| format!("{p:.3}")).collect();
                println!("  {}", cells.join(" "));
            }
        }
    }
    if let Some(out) = &a.out {
        let (frame, bbox) = match (&a.image, &a.bbox) {
            (Some(p), Some(b)) => (
                ortrack::data::FrameBuf::load(p)
                    .with_context(|| format!("reading {}", p.display()))?,
                [b[0], b[1], b[2], b[3]],
            ),
            (Some(_), None) => bail!("--image needs --bbox x,y,w,h"),
            (None, b) => {
                // The first frame of the demo sequence (rendered in memory) and
                // its target, unless a box is given.
                let cfg = ortrack::demo::demo_synth_config();
                let assets = ortrack::data::synth::SynthAssets::load(&cfg)?;
                let f = ortrack::data::synth::SequenceRenderer::new(&cfg, &assets, 0)?.render(0);
                let gt = ortrack::demo::gt_box(&f);
                let b = b.as_ref().map_or(gt, |b| [b[0], b[1], b[2], b[3]]);
                let (w, h) = f.image.dimensions();
                (
                    ortrack::data::FrameBuf::from_raw(f.image.into_raw(), w as usize, h as usize)?,
                    b,
                )
            }
        };
        let crop = sample_target(&frame.view(), bbox, 2.0, a.template_size)
            .with_context(|| format!("cropping the template around {bbox:?}"))?;
        let template = Normalizer::imagenet().normalize(&crop.image);
        let mut masks = Vec::with_capacity(a.examples);
        for _ in 0..a.examples {
            ortrack::cancel::check()?;
            masks.push(masking.sample(&mut rng));
        }
        let grid = render_masked_templates(
            &template,
            a.template_size,
            &masks,
            GRID_COLUMNS,
            IMAGENET_MEAN,
            IMAGENET_STD,
        )?;
        // Through the atomic writer: a failed or interrupted write leaves no
        // temporary and keeps any previous file.
        let write = || -> Result<()> {
            let mut file = ortrack::files::AtomicFile::create(out)?;
            grid.write_to(&mut file, image::ImageFormat::Png)?;
            Ok(file.commit()?)
        };
        ortrack::cancel::check()?;
        write().with_context(|| format!("writing {}", out.display()))?;
        eprintln!(
            "wrote {} ({} examples of {})",
            out.display(),
            masks.len(),
            kind.as_str()
        );
    }
    Ok(())
}
