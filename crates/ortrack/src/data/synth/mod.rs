//! The synthetic occlusion benchmark (`ortrack synth`): deterministic, license-free
//! UAV-like sequences with controlled occlusion, written in the UAV123 or GOT-10k
//! layout.
//!
//! Each sequence is scripted before it is drawn (the private `plan` module): a low-altitude camera
//! pans after the target, changes altitude (zoom), rotates slightly and shakes,
//! sometimes jerks or loses the target out of view and finds it again; the target
//! (a top-down car, truck, pedestrian, boat or patterned object, or a crop of a
//! user image) changes speed, turns and changes aspect; look-alike distractors move
//! nearby; tree crowns, building edges, poles and bridges are placed on the
//! target's path so that each crossing hides the planned fraction of it for the
//! planned number of frames. Frames are then rendered over an aerial ground
//! texture (fields, roads, roofs, forest, vegetation noise at several scales, or a
//! user image) with a per-pixel record of where the target is visible
//! ([`Visibility`]), from which the ground truth is derived.
//!
//! **Ground-truth convention** (decided here, following UAV123): the box is the
//! target's full extent in the image, including its occluded parts, clipped to the
//! image border; a frame in which no pixel of the target is seen (fully occluded or
//! out of view) has no box (`NaN,NaN,NaN,NaN` in UAV123 files). Boxes are integer,
//! 0-based pixel boxes: `x,y,w,h` covers columns `x..x+w`.
//!
//! **Determinism**: every draw comes from a ChaCha8 stream per (seed, sequence);
//! everything that reaches a pixel uses integer arithmetic or IEEE basic
//! operations and `sqrt` (trigonometry is our own polynomial, see `math`), so the
//! same configuration gives byte-identical files on any machine and thread count.

mod ground;
mod layout;
mod math;
mod plan;
mod render;
mod sprite;

use std::path::{Path, PathBuf};

use image::{RgbImage, RgbaImage};
use serde::Serialize;

pub use layout::{
    clear_output_dir, cover_level, encode_jpeg, generate, generate_with_progress, SequenceSummary,
    SynthSummary,
};
pub use render::{SynthBox, SynthFrame, Visibility};

use ground::Ground;
use math::SynthRng;
use plan::{Plan, PlanInputs};
use sprite::{Kind, Sprite};

/// Errors of the generator; each names the file or setting at fault.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A configuration value is out of range.
    #[error("invalid synth configuration: {0}")]
    Config(String),
    /// Reading or writing a file failed.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done ("cannot write", "cannot read directory", ...).
        action: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A user image could not be decoded.
    #[error("cannot decode image {path}: {source}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// A `--backgrounds` or `--targets` directory holds no usable image.
    #[error("no images (.png, .jpg, .jpeg) in {0}")]
    NoImages(PathBuf),
    /// The output folder already holds files (stale frames would mix with the new ones).
    #[error("{0} is not empty: choose an empty folder, or pass --force to clear it first")]
    NotEmpty(PathBuf),
    /// The output folder path is empty.
    #[error("the output folder path is empty: give the folder to write the benchmark into")]
    EmptyOutPath,
    /// Clearing the output folder would delete an input folder inside it.
    #[error(
        "the {what} folder {input} lies inside the output folder {out}, which clearing \
         would delete: move it out of the output folder first"
    )]
    InputInsideOutput {
        /// `"backgrounds"` or `"targets"`.
        what: &'static str,
        /// The input folder, as given.
        input: PathBuf,
        /// The output folder.
        out: PathBuf,
    },
    /// A signal stopped the generation.
    #[error(transparent)]
    Interrupted(#[from] crate::cancel::Interrupted),
    /// JPEG encoding failed.
    #[error("cannot encode frame {frame} of sequence {sequence}: {source}")]
    Encode {
        /// Sequence name.
        sequence: String,
        /// 1-based frame number.
        frame: usize,
        /// The encoder's error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// Output layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `data_seq/UAV123/<seq>/%06d.jpg`, `anno/UAV123/<seq>.txt`, attribute and
    /// occlusion files, and `synth.json` (the sequence list in the format of
    /// `benchmarks/uav123.json`).
    Uav123,
    /// `train/<seq>/%08d.jpg`, `groundtruth.txt`, `absence.label`, `cover.label`,
    /// `meta_info.ini`, `occlusion.txt`, and `train/list.txt`.
    Got10k,
}

impl std::str::FromStr for Layout {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, SynthError> {
        match s.to_ascii_lowercase().as_str() {
            "uav123" => Ok(Layout::Uav123),
            "got10k" | "got-10k" => Ok(Layout::Got10k),
            _ => Err(SynthError::Config(format!(
                "unknown layout {s:?}: expected uav123 or got10k"
            ))),
        }
    }
}

/// How much and how long occluders hide the target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum OcclusionLevel {
    /// No planned crossings (scenery stays off the target's path).
    None,
    /// ~0.8 crossings per 100 frames, partial only (15-45 % hidden), 8-24 frames.
    Light,
    /// ~1 per 100 frames, 30-80 % hidden or full (30 %), 12-36 frames.
    Moderate,
    /// ~1.4 per 100 frames, 50-95 % hidden or full (60 %), 16-48 frames.
    Heavy,
    /// Sequence `i` gets none, light, moderate, heavy for `i % 4` = 0, 1, 2, 3.
    Mixed,
}

impl OcclusionLevel {
    /// The level sequence `index` gets.
    pub fn for_sequence(self, index: usize) -> OcclusionLevel {
        match self {
            OcclusionLevel::Mixed => [
                OcclusionLevel::None,
                OcclusionLevel::Light,
                OcclusionLevel::Moderate,
                OcclusionLevel::Heavy,
            ][index % 4],
            l => l,
        }
    }
    /// Lower-case name, as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            OcclusionLevel::None => "none",
            OcclusionLevel::Light => "light",
            OcclusionLevel::Moderate => "moderate",
            OcclusionLevel::Heavy => "heavy",
            OcclusionLevel::Mixed => "mixed",
        }
    }
}

impl std::str::FromStr for OcclusionLevel {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, SynthError> {
        Ok(match s.to_ascii_lowercase().as_str() {
            "none" => OcclusionLevel::None,
            "light" => OcclusionLevel::Light,
            "moderate" => OcclusionLevel::Moderate,
            "heavy" => OcclusionLevel::Heavy,
            "mixed" => OcclusionLevel::Mixed,
            _ => {
                return Err(SynthError::Config(format!(
                    "unknown occlusion level {s:?}: expected none, light, moderate, heavy or mixed"
                )))
            }
        })
    }
}

/// Named configurations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// 3 sequences of 80 frames at 256x144, heavy occlusion: for tests and CI.
    Tiny,
    /// The occlusion benchmark: 24 sequences of 300 frames at 640x360, mixed
    /// occlusion levels, out-of-view events, motion blur, seed 20250611. Training
    /// data must be generated with other seeds.
    Bench,
}

impl std::str::FromStr for Preset {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, SynthError> {
        match s.to_ascii_lowercase().as_str() {
            "tiny" => Ok(Preset::Tiny),
            "bench" => Ok(Preset::Bench),
            _ => Err(SynthError::Config(format!(
                "unknown preset {s:?}: expected tiny or bench"
            ))),
        }
    }
}

/// Everything that determines the generated files.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SynthConfig {
    /// Number of sequences.
    pub sequences: usize,
    /// Frames per sequence.
    pub frames: usize,
    /// Seed; sequence `i` draws from ChaCha8 stream `i` of this seed.
    pub seed: u64,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Output layout.
    pub layout: Layout,
    /// Occlusion level.
    pub occlusion: OcclusionLevel,
    /// Odd-indexed sequences (of at least 40 frames) lose the target out of view
    /// once and find it again.
    pub out_of_view: bool,
    /// Camera motion blur along the dominant direction of the ground's motion.
    pub motion_blur: bool,
    /// Directory of user ground images instead of procedural ground.
    pub backgrounds: Option<PathBuf>,
    /// Directory of user target images instead of procedural targets.
    pub targets: Option<PathBuf>,
    /// JPEG quality (1-100).
    pub jpeg_quality: u8,
}

impl Default for SynthConfig {
    /// 10 sequences of 300 frames at 640x360, moderate occlusion, seed 0.
    fn default() -> Self {
        SynthConfig {
            sequences: 10,
            frames: 300,
            seed: 0,
            width: 640,
            height: 360,
            layout: Layout::Uav123,
            occlusion: OcclusionLevel::Moderate,
            out_of_view: true,
            motion_blur: false,
            backgrounds: None,
            targets: None,
            jpeg_quality: 90,
        }
    }
}

impl SynthConfig {
    /// The most sequences [`SynthConfig::validate`] accepts.
    pub const MAX_SEQUENCES: usize = 100_000;
    /// The most frames per sequence [`SynthConfig::validate`] accepts.
    pub const MAX_FRAMES: usize = 100_000;

    /// The configuration of a preset.
    pub fn preset(p: Preset) -> SynthConfig {
        match p {
            Preset::Tiny => SynthConfig {
                sequences: 3,
                frames: 80,
                seed: 7,
                width: 256,
                height: 144,
                occlusion: OcclusionLevel::Heavy,
                ..SynthConfig::default()
            },
            Preset::Bench => SynthConfig {
                sequences: 24,
                frames: 300,
                seed: 20_250_611,
                occlusion: OcclusionLevel::Mixed,
                motion_blur: true,
                ..SynthConfig::default()
            },
        }
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Config(m));
        if self.sequences == 0 || self.sequences > Self::MAX_SEQUENCES {
            return bad(format!(
                "sequences must be 1..={}, got {}",
                Self::MAX_SEQUENCES,
                self.sequences
            ));
        }
        if self.frames == 0 || self.frames > Self::MAX_FRAMES {
            return bad(format!(
                "frames must be 1..={}, got {}",
                Self::MAX_FRAMES,
                self.frames
            ));
        }
        if !(64..=4096).contains(&self.width) || !(64..=4096).contains(&self.height) {
            return bad(format!(
                "size must be within 64x64..4096x4096, got {}x{}",
                self.width, self.height
            ));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad(format!(
                "jpeg quality must be 1..=100, got {}",
                self.jpeg_quality
            ));
        }
        Ok(())
    }

    /// Name of sequence `index` (0-based): `synth_0001`, ...
    pub fn sequence_name(&self, index: usize) -> String {
        format!("synth_{:04}", index + 1)
    }
}

/// Parses `WxH` (e.g. `640x360`).
pub fn parse_size(s: &str) -> Result<(u32, u32), SynthError> {
    let err = || SynthError::Config(format!("size {s:?}: expected WIDTHxHEIGHT, e.g. 640x360"));
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(err)?;
    Ok((
        w.trim().parse().map_err(|_| err())?,
        h.trim().parse().map_err(|_| err())?,
    ))
}

/// User images for grounds and targets, loaded once and shared by all sequences.
#[derive(Default)]
pub struct SynthAssets {
    backgrounds: Vec<RgbImage>,
    targets: Vec<Sprite>,
}

fn list_images(dir: &Path) -> Result<Vec<PathBuf>, SynthError> {
    let rd = std::fs::read_dir(dir).map_err(|source| SynthError::Io {
        action: "cannot read directory",
        path: dir.into(),
        source,
    })?;
    let mut files = Vec::new();
    for e in rd {
        let e = e.map_err(|source| SynthError::Io {
            action: "cannot read directory",
            path: dir.into(),
            source,
        })?;
        let p = e.path();
        let ext = p
            .extension()
            .and_then(|x| x.to_str())
            .map(|x| x.to_ascii_lowercase());
        if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            files.push(p);
        }
    }
    // Sorted by name: directory order differs between file systems.
    files.sort();
    if files.is_empty() {
        return Err(SynthError::NoImages(dir.into()));
    }
    Ok(files)
}

fn open_image(p: &Path) -> Result<image::DynamicImage, SynthError> {
    image::open(p).map_err(|source| SynthError::Image {
        path: p.into(),
        source,
    })
}

impl SynthAssets {
    /// Loads the images of `config.backgrounds` and `config.targets` (sorted by
    /// file name); none when both are unset.
    pub fn load(config: &SynthConfig) -> Result<SynthAssets, SynthError> {
        let mut a = SynthAssets::default();
        if let Some(dir) = &config.backgrounds {
            for p in list_images(dir)? {
                a.backgrounds.push(open_image(&p)?.to_rgb8());
            }
        }
        if let Some(dir) = &config.targets {
            for p in list_images(dir)? {
                let img: RgbaImage = open_image(&p)?.to_rgba8();
                a.targets.push(Sprite::from_image(&img));
            }
        }
        Ok(a)
    }
}

/// Streams the frames of one sequence, in memory (no files written).
pub struct SequenceRenderer {
    name: String,
    level: OcclusionLevel,
    width: u32,
    height: u32,
    plan: Plan,
    ground: Ground,
    next: usize,
}

impl SequenceRenderer {
    /// Plans sequence `index` of `config` (the same sequence [`generate`] writes).
    pub fn new(
        config: &SynthConfig,
        assets: &SynthAssets,
        index: usize,
    ) -> Result<SequenceRenderer, SynthError> {
        config.validate()?;
        let mut rng = SynthRng::new(config.seed, index as u64);
        let mut r_ground = rng.fork(100);
        let mut r_kind = rng.fork(101);
        let unit = config.width as f32 / 640.0;
        let ground = if assets.backgrounds.is_empty() {
            let size = (config.width.max(config.height) * 2)
                .next_power_of_two()
                .clamp(512, 4096);
            Ground::procedural(&mut r_ground, size, unit)
        } else {
            let img = &assets.backgrounds[r_ground.below(assets.backgrounds.len() as u32) as usize];
            Ground::from_image(img, config.width.max(config.height))
        };
        let kind = *r_kind.pick(&[
            Kind::Car,
            Kind::Car,
            Kind::Car,
            Kind::Truck,
            Kind::Person,
            Kind::Person,
            Kind::Boat,
            Kind::Object,
        ]);
        let user_sprite = if assets.targets.is_empty() {
            None
        } else {
            Some(&assets.targets[r_kind.below(assets.targets.len() as u32) as usize])
        };
        let level = config.occlusion.for_sequence(index);
        let mean = |x: f32, y: f32| ground.mean_near(x, y, 24);
        let inputs = PlanInputs {
            frames: config.frames,
            width: config.width,
            height: config.height,
            level,
            out_of_view: config.out_of_view && index % 2 == 1,
            motion_blur: config.motion_blur,
            kind,
            user_sprite,
            ground_mean: &mean,
        };
        let mut plan = Plan::new(&mut rng, &inputs);
        // Frame 1 initialises a tracker: it must show the whole target. Drop any
        // occluder (planned crossing or scenery) that would hide part of it there.
        for i in render::occluders_hiding(&plan, 0, config.width, config.height)
            .into_iter()
            .rev()
        {
            plan.occluders.remove(i);
            if i < plan.events.len() {
                plan.events.remove(i);
            }
        }
        Ok(SequenceRenderer {
            name: config.sequence_name(index),
            level,
            width: config.width,
            height: config.height,
            plan,
            ground,
            next: 0,
        })
    }

    /// Sequence name (`synth_0001`, ...).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Object class of the target (`car`, `truck`, `person`, `boat`, `object`).
    pub fn class(&self) -> &'static str {
        self.plan.class
    }
    /// Occlusion level of this sequence.
    pub fn level(&self) -> OcclusionLevel {
        self.level
    }
    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.plan.cameras.len()
    }
    /// Number of planned occluder crossings.
    pub fn planned_occlusions(&self) -> usize {
        self.plan.events.len()
    }
    /// Renders frame `t` (0-based) without advancing the iterator.
    pub fn render(&self, t: usize) -> SynthFrame {
        render::render(&self.plan, &self.ground, t, self.width, self.height)
    }
}

impl Iterator for SequenceRenderer {
    type Item = SynthFrame;
    fn next(&mut self) -> Option<SynthFrame> {
        if self.next >= self.frames() {
            return None;
        }
        let f = self.render(self.next);
        self.next += 1;
        Some(f)
    }
}

/// One sequence rendered in memory.
pub struct SynthSequence {
    /// Sequence name.
    pub name: String,
    /// Object class of the target.
    pub class: &'static str,
    /// The frames with their ground truth and visibility records.
    pub frames: Vec<SynthFrame>,
    /// The 12 UAV123 attribute flags measured on the frames.
    pub attributes: Attributes,
}

/// Renders sequence `index` of `config` in memory (loads the user images itself;
/// use [`SequenceRenderer`] to stream frames or share loaded assets).
pub fn render_sequence(config: &SynthConfig, index: usize) -> Result<SynthSequence, SynthError> {
    let assets = SynthAssets::load(config)?;
    let r = SequenceRenderer::new(config, &assets, index)?;
    let (name, class) = (r.name().to_string(), r.class());
    let mut att = AttributeTracker::default();
    let frames: Vec<SynthFrame> = r.inspect(|f| att.observe(f)).collect();
    Ok(SynthSequence {
        name,
        class,
        frames,
        attributes: att.finish(),
    })
}

/// The 12 UAV123 attributes, in the order of UAV123's `att` files.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Attributes {
    /// Scale variation: a box's area differs from the first's by more than x2.
    pub sv: bool,
    /// Aspect ratio change: a box's aspect differs from the first's by more than x2.
    pub arc: bool,
    /// Low resolution: a box has fewer than 400 pixels.
    pub lr: bool,
    /// Fast motion: the box centre moves more than 20 pixels between frames.
    pub fm: bool,
    /// Full occlusion: the target is in view but entirely hidden.
    pub foc: bool,
    /// Partial occlusion: the target is partly hidden by an occluder.
    pub poc: bool,
    /// Out of view: some part of the target leaves the image.
    pub ov: bool,
    /// Background clutter: the surroundings' mean colour is within 30 levels of the target's.
    pub bc: bool,
    /// Illumination variation: the brightest frame is more than 1.3x the darkest.
    pub iv: bool,
    /// Viewpoint change: the target turns by more than 90 degrees.
    pub vc: bool,
    /// Camera motion: the ground's image motion changes abruptly (> 8 px between frames).
    pub cm: bool,
    /// Similar object: a look-alike is within three target lengths of the target.
    pub sob: bool,
}

impl Attributes {
    /// Flag names, in file order.
    pub const NAMES: [&'static str; 12] = [
        "SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB",
    ];

    /// The flags in file order.
    pub fn flags(&self) -> [bool; 12] {
        [
            self.sv, self.arc, self.lr, self.fm, self.foc, self.poc, self.ov, self.bc, self.iv,
            self.vc, self.cm, self.sob,
        ]
    }
}

/// Measures [`Attributes`] frame by frame.
#[derive(Default)]
pub struct AttributeTracker {
    att: Attributes,
    first: Option<SynthBox>,
    prev_centre: Option<(f64, f64)>,
    prev_motion: Option<(f32, f32)>,
    first_heading: Option<(f32, f32)>,
    gain: Option<(f32, f32)>,
}

impl AttributeTracker {
    /// Takes one frame into account (frames in order).
    pub fn observe(&mut self, f: &SynthFrame) {
        let a = &mut self.att;
        let v = &f.visibility;
        if let Some(b) = f.gt {
            let area = (b.w * b.h) as f64;
            let aspect = b.w as f64 / b.h as f64;
            let first = *self.first.get_or_insert(b);
            let (fa, fr) = ((first.w * first.h) as f64, first.w as f64 / first.h as f64);
            a.sv |= !(0.5..=2.0).contains(&(area / fa));
            a.arc |= !(0.5..=2.0).contains(&(aspect / fr));
            a.lr |= area < 400.0;
            let c = (b.x as f64 + b.w as f64 * 0.5, b.y as f64 + b.h as f64 * 0.5);
            if let Some(p) = self.prev_centre {
                let (dx, dy) = (c.0 - p.0, c.1 - p.1);
                a.fm |= dx * dx + dy * dy > 400.0;
            }
            self.prev_centre = Some(c);
        } else {
            self.prev_centre = None;
        }
        a.foc |= v.in_view > 0 && v.visible == 0;
        a.poc |= v.visible > 0 && v.visible < v.in_view;
        a.ov |= v.footprint > v.in_view;
        a.bc |= f.cues.clutter.is_some_and(|d| d < 30);
        let (lo, hi) = self.gain.get_or_insert((f.cues.gain, f.cues.gain));
        *lo = lo.min(f.cues.gain);
        *hi = hi.max(f.cues.gain);
        a.iv = *hi > *lo * 1.3;
        if f.cues.rotates {
            let h0 = *self.first_heading.get_or_insert(f.cues.heading);
            a.vc |= h0.0 * f.cues.heading.0 + h0.1 * f.cues.heading.1 < 0.0;
        }
        if f.index > 0 {
            let m = f.cues.ground_motion;
            if let Some(p) = self.prev_motion {
                let (dx, dy) = (m.0 - p.0, m.1 - p.1);
                a.cm |= dx * dx + dy * dy > 64.0;
            }
            self.prev_motion = Some(m);
        }
        a.sob |= f.cues.similar_near;
    }

    /// The measured flags.
    pub fn finish(&self) -> Attributes {
        self.att
    }
}
