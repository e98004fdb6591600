//! `ortrack track`: follow one target through a directory of frames.
//!
//! Outputs are written to temporary files beside their destinations and renamed
//! into place when tracking ends, also when it ends early on bad input: a run
//! that stops at frame `k` leaves complete outputs for frames `0..k`.

use std::cell::RefCell;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ortrack::data::draw::{draw_box, draw_label};
use ortrack::data::{FrameBuf, FrameDir};
use ortrack::engine::EngineKind;
use ortrack::files::AtomicFile;
use ortrack::tracker::{Tracker, TrackingNetwork};

/// Arguments of `ortrack track`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Tracker checkpoint: official `.pth.tar` / `.pth`, or ortrack `.safetensors`
    /// [default: the bundled demo model, trained on synthetic scenes only].
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Inference engine: `fast` (this crate's CPU engine) or `candle` (the
    /// reference implementation).
    #[arg(long, default_value = "fast")]
    pub engine: EngineKind,
    /// Directory of PNG/JPEG frames, ordered by the number in their file names.
    #[arg(long)]
    pub frames: PathBuf,
    /// Target box in the first frame: `x,y,w,h` in pixels (top-left corner).
    #[arg(long, value_parser = parse_box, allow_hyphen_values = true)]
    pub init: [f64; 4],
    /// Box file to write: one `x,y,w,h` line per frame (frame 0 = `--init`),
    /// shortest decimals that round-trip the float64 values exactly
    /// (`-`: standard output).
    #[arg(long, allow_hyphen_values = true)]
    pub output: PathBuf,
    /// Also write the seconds each frame took (frame 0: initialisation).
    #[arg(long)]
    pub times: Option<PathBuf>,
    /// Also write the confidence of each frame (the Hann-windowed score maximum;
    /// frame 0, whose box is given, is written as 1).
    #[arg(long)]
    pub scores: Option<PathBuf>,
    /// Write annotated frames: an animated GIF if the path ends in `.gif`,
    /// else a directory of PNGs named after the input frames.
    #[arg(long)]
    pub visualize: Option<PathBuf>,
    /// Inference threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The tracker's state-update guards.
    #[command(flatten)]
    pub tracker: crate::cmd::TrackerArgs,
}

/// Parses `x,y,w,h`.
fn parse_box(s: &str) -> Result<[f64; 4], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("expected x,y,w,h numbers, got {s:?}: {e}"))?;
    let b: [f64; 4] = v
        .try_into()
        .map_err(|v: Vec<f64>| format!("expected 4 numbers x,y,w,h, got {}", v.len()))?;
    if !b.iter().all(|x| x.is_finite()) {
        return Err(format!("box {s:?} has a non-finite value"));
    }
    if b[2] <= 0.0 || b[3] <= 0.0 {
        return Err(format!("box {s:?} has zero or negative width/height"));
    }
    Ok(b)
}

/// The network that runs the forward passes: `--checkpoint`, or the bundled
/// demo model.
fn load_network(args: &Args) -> Result<Box<dyn TrackingNetwork>> {
    let weights = crate::bundled::weights_or_bundled(args.checkpoint.as_deref())?;
    crate::bundled::network(
        &weights,
        args.engine,
        crate::cmd::resolve_threads(args.threads),
    )
}

/// A text file written line by line into a temporary file, renamed into place
/// by [`LineFile::finish`] (dropped unfinished, nothing is left).
struct LineFile {
    path: PathBuf,
    w: BufWriter<AtomicFile>,
}

/// The directory a new file at `path` goes in (created if missing).
fn parent_dir(path: &Path) -> Result<PathBuf> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

impl LineFile {
    fn create(path: &Path) -> Result<Self> {
        if path != Path::new("-") {
            parent_dir(path)?;
        }
        let f = AtomicFile::create(path).with_context(|| format!("creating {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            w: BufWriter::new(f),
        })
    }

    fn line(&mut self, s: &str) -> Result<()> {
        writeln!(self.w, "{s}").with_context(|| format!("writing {}", self.path.display()))
    }

    fn finish(self) -> Result<()> {
        let Self { path, w } = self;
        w.into_inner()
            .map_err(|e| e.into_error())
            .and_then(AtomicFile::commit)
            .with_context(|| format!("writing {}", path.display()))
    }
}

/// Where annotated frames go.
enum Visualizer {
    Pngs(PathBuf),
    Gif {
        path: PathBuf,
        file: Rc<RefCell<BufWriter<AtomicFile>>>,
        encoder: image::codecs::gif::GifEncoder<SharedWriter>,
    },
}

/// The GIF encoder's handle on the output file, which [`Visualizer::finish`]
/// takes back (the encoder writes its trailer when dropped) to commit it.
struct SharedWriter(Rc<RefCell<BufWriter<AtomicFile>>>);

impl Write for SharedWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.borrow_mut().flush()
    }
}

impl Visualizer {
    fn create(path: &Path) -> Result<Self> {
        let is_gif = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("gif"));
        if !is_gif {
            std::fs::create_dir_all(path)
                .with_context(|| format!("creating {}", path.display()))?;
            return Ok(Self::Pngs(path.to_path_buf()));
        }
        parent_dir(path)?;
        let f = AtomicFile::create(path).with_context(|| format!("creating {}", path.display()))?;
        let file = Rc::new(RefCell::new(BufWriter::new(f)));
        let mut encoder =
            image::codecs::gif::GifEncoder::new_with_speed(SharedWriter(file.clone()), 10);
        encoder.set_repeat(image::codecs::gif::Repeat::Infinite)?;
        Ok(Self::Gif {
            path: path.to_path_buf(),
            file,
            encoder,
        })
    }

    fn frame(&mut self, img: FrameBuf, name: &Path) -> Result<()> {
        match self {
            Self::Pngs(dir) => {
                let stem = name.file_stem().unwrap_or_default();
                let out = dir.join(Path::new(stem).with_extension("png"));
                let mut png = Vec::new();
                img.into_rgb_image()
                    .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                    .with_context(|| format!("encoding {}", out.display()))?;
                ortrack::files::write_atomic(&out, &png)
                    .with_context(|| format!("writing {}", out.display()))?;
            }
            Self::Gif { encoder, path, .. } => {
                let rgba = image::DynamicImage::ImageRgb8(img.into_rgb_image()).into_rgba8();
                let delay = image::Delay::from_numer_denom_ms(40, 1);
                encoder
                    .encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Ok(())
    }

    fn finish(self) -> Result<()> {
        if let Self::Gif {
            path,
            file,
            encoder,
        } = self
        {
            // Dropping the encoder writes the GIF trailer.
            drop(encoder);
            let w = Rc::try_unwrap(file)
                .map_err(|_| {
                    anyhow::anyhow!("{}: the GIF encoder still holds the file", path.display())
                })?
                .into_inner();
            w.into_inner()
                .map_err(|e| e.into_error())
                .and_then(AtomicFile::commit)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(())
    }
}

/// Every output of a run.
struct Outputs {
    boxes: LineFile,
    times: Option<LineFile>,
    scores: Option<LineFile>,
    vis: Option<Visualizer>,
    frames: usize,
}

impl Outputs {
    fn create(args: &Args) -> Result<Self> {
        let mut paths = vec![("--output", args.output.as_path())];
        paths.extend(args.times.as_deref().map(|p| ("--times", p)));
        paths.extend(args.scores.as_deref().map(|p| ("--scores", p)));
        paths.extend(args.visualize.as_deref().map(|p| ("--visualize", p)));
        ortrack::files::check_distinct_outputs(&paths)?;
        if let Some(v) = &args.visualize {
            anyhow::ensure!(
                v != Path::new("-"),
                "--visualize cannot be standard output (-)"
            );
        }
        Ok(Self {
            boxes: LineFile::create(&args.output)?,
            times: args.times.as_deref().map(LineFile::create).transpose()?,
            scores: args.scores.as_deref().map(LineFile::create).transpose()?,
            vis: args
                .visualize
                .as_deref()
                .map(Visualizer::create)
                .transpose()?,
            frames: 0,
        })
    }

    fn record(
        &mut self,
        frame: &FrameBuf,
        name: &Path,
        bbox: [f64; 4],
        seconds: f64,
        score: f32,
    ) -> Result<()> {
        let [x, y, w, h] = bbox;
        self.boxes.line(&format!("{x},{y},{w},{h}"))?;
        if let Some(t) = &mut self.times {
            t.line(&format!("{seconds}"))?;
        }
        if let Some(s) = &mut self.scores {
            s.line(&format!("{score}"))?;
        }
        if let Some(v) = &mut self.vis {
            let mut img = frame.clone();
            let first = self.frames == 0;
            let colour = if first { [255, 210, 0] } else { [0, 255, 80] };
            let thick = (frame.width().max(frame.height()) / 400).max(2);
            draw_box(&mut img, bbox, colour, thick);
            let scale = thick;
            let label = if first {
                format!("#{} init", self.frames)
            } else {
                format!("#{} score {score:.3}", self.frames)
            };
            let lx = (x.max(0.0) as i64).min(frame.width() as i64 - 1);
            let ly = (y as i64 - 8 * scale as i64).max(scale as i64);
            draw_label(&mut img, lx, ly, &label, colour, scale);
            v.frame(img, name)?;
        }
        self.frames += 1;
        Ok(())
    }

    fn finish(self) -> Result<()> {
        let mut first_err = None;
        let mut keep = |r: Result<()>| {
            if let Err(e) = r {
                first_err.get_or_insert(e);
            }
        };
        keep(self.boxes.finish());
        if let Some(t) = self.times {
            keep(t.finish());
        }
        if let Some(s) = self.scores {
            keep(s.finish());
        }
        if let Some(v) = self.vis {
            keep(v.finish());
        }
        first_err.map_or(Ok(()), Err)
    }
}

/// Totals of a run.
#[derive(Default)]
struct Totals {
    tracked: usize,
    track_time: Duration,
    network: Duration,
    pre_post: Duration,
    decode: Duration,
}

fn track_all(
    frames: &FrameDir,
    tracker: &mut Tracker<Box<dyn TrackingNetwork>>,
    init: [f64; 4],
    out: &mut Outputs,
    totals: &mut Totals,
) -> Result<()> {
    let files = frames.files();
    let load = |i: usize, totals: &mut Totals| -> Result<FrameBuf> {
        let t = Instant::now();
        let f = FrameBuf::load(&files[i])
            .with_context(|| format!("frame {i} ({})", files[i].display()))?;
        totals.decode += t.elapsed();
        Ok(f)
    };
    let first = load(0, totals)?;
    let t = Instant::now();
    tracker
        .initialize(&first.view(), init)
        .with_context(|| format!("initialising on frame 0 ({})", files[0].display()))?;
    out.record(&first, &files[0], init, t.elapsed().as_secs_f64(), 1.0)?;

    let pb = indicatif::ProgressBar::new(files.len() as u64);
    pb.set_style(indicatif::ProgressStyle::with_template(
        "tracking [{bar:30}] {pos}/{len} frames  {msg}  eta {eta}",
    )?);
    pb.inc(1);
    let result = (|| -> Result<()> {
        for i in 1..files.len() {
            // On SIGINT / SIGTERM: stop before the next frame; the outputs
            // are then finished with every frame tracked so far.
            ortrack::cancel::check()?;
            let frame = load(i, totals)?;
            let t = Instant::now();
            let p = tracker
                .track(&frame.view())
                .with_context(|| format!("frame {i} ({})", files[i].display()))?;
            let dt = t.elapsed();
            let timing = tracker.last_timing();
            totals.tracked += 1;
            totals.track_time += dt;
            totals.network += timing.network;
            totals.pre_post += timing.preprocess + timing.postprocess;
            out.record(&frame, &files[i], p.bbox, dt.as_secs_f64(), p.score)?;
            pb.inc(1);
            let fps = totals.tracked as f64 / totals.track_time.as_secs_f64().max(1e-9);
            pb.set_message(format!("{fps:.1} FPS"));
        }
        Ok(())
    })();
    pb.finish_and_clear();
    result
}

/// Runs `ortrack track`.
pub fn run(args: Args) -> Result<()> {
    let frames = FrameDir::open(&args.frames)?;
    let network = load_network(&args)?;
    let mut tracker = Tracker::new(network, args.tracker.params(args.checkpoint.is_none()))?;
    let mut out = Outputs::create(&args)?;
    let mut totals = Totals::default();
    let result = track_all(&frames, &mut tracker, args.init, &mut out, &mut totals);
    let written = out.frames;
    if written == 0 {
        // Nothing tracked (frame 0 failed): no empty outputs are left behind.
        drop(out);
    } else {
        out.finish()?;
    }
    if let Err(e) = result {
        if written == 0 {
            return Err(e.context("tracking stopped at the first frame; no output was written"));
        }
        return Err(e.context(format!(
            "tracking stopped; {} holds the boxes of the {written} frame(s) before the failure",
            args.output.display()
        )));
    }

    let n = totals.tracked.max(1) as f64;
    let secs = totals.track_time.as_secs_f64();
    let fps = if secs > 0.0 {
        totals.tracked as f64 / secs
    } else {
        0.0
    };
    let net_ms = totals.network.as_secs_f64() * 1e3 / n;
    let pp_ms = totals.pre_post.as_secs_f64() * 1e3 / n;
    let decode_ms = totals.decode.as_secs_f64() * 1e3 / written.max(1) as f64;
    let summary = if args.json {
        serde_json::json!({
            "frames": written,
            "tracked_frames": totals.tracked,
            "mean_fps": fps,
            "network_ms_per_frame": net_ms,
            "pre_post_ms_per_frame": pp_ms,
            "image_decode_ms_per_frame": decode_ms,
            "output": args.output,
        })
        .to_string()
    } else {
        let share = if net_ms > 0.0 {
            100.0 * pp_ms / net_ms
        } else {
            0.0
        };
        format!(
            "tracked {written} frames: {fps:.1} FPS; network {net_ms:.2} ms/frame, \
             pre/post-processing {pp_ms:.3} ms/frame ({share:.1}% of the network), \
             image decoding {decode_ms:.2} ms/frame; boxes in {}",
            args.output.display()
        )
    };
    // With the boxes on standard output, the summary goes to standard error.
    if args.output == Path::new("-") {
        eprintln!("{summary}");
    } else {
        println!("{summary}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_parse_strictly() {
        assert_eq!(parse_box("1,2.5,3,4").unwrap(), [1.0, 2.5, 3.0, 4.0]);
        assert_eq!(parse_box("-5, 3, 10, 10").unwrap(), [-5.0, 3.0, 10.0, 10.0]);
        for bad in [
            "1,2,3",
            "1,2,3,4,5",
            "a,b,c,d",
            "1,2,0,4",
            "nan,1,2,3",
            "1,2,-3,4",
            "",
        ] {
            assert!(parse_box(bad).is_err(), "{bad}");
        }
    }
}
