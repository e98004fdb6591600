//! `ortrack track`: follow one target through a directory of frames, a video
//! file or a Y4M stream.
//!
//! Outputs are written to temporary files beside their destinations and renamed
//! into place when tracking ends, also when it ends early on bad input: a run
//! that stops at frame `k` leaves complete outputs for frames `0..k`.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ortrack::backend::EngineKind;
use ortrack::data::draw::{draw_box, draw_label};
use ortrack::data::{FrameBuf, FrameDir, FrameSource, FrameWriter, FrameWriterOptions};
use ortrack::files::AtomicFile;
use ortrack::network::TrackingNetwork;
use ortrack::tracker::run::{FrameRecord, RunOptions, RunSummary};
use ortrack::tracker::Tracker;

/// Arguments of `ortrack track`.
#[derive(clap::Args, Debug)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["frames", "video"])))]
pub struct Args {
    /// Tracker checkpoint: official `.pth.tar` / `.pth`, or ortrack `.safetensors`
    /// [default: the bundled demo model, trained on synthetic scenes only].
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Inference engine: `fast` (this crate's CPU engine) or `candle` (the
    /// reference implementation).
    #[arg(long, default_value = "fast")]
    pub engine: EngineKind,
    /// Arithmetic of the fast engine's linear layers: `fp32`, or `int8` (weights
    /// per output channel, activations per token, int32 accumulation).
    #[arg(long, default_value = "fp32")]
    pub precision: ortrack::Precision,
    /// Directory of PNG/JPEG frames, ordered by the number in their file names.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Video to track: an MP4/MOV file with H.264 video, a `.y4m` file, or
    /// `-` for a Y4M stream on standard input (any source FFmpeg reads:
    /// `ffmpeg -i rtsp://... -f yuv4mpegpipe - | ortrack track --video - ...`).
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// Target box in the initial frame: `x,y,w,h` in pixels (top-left corner).
    #[arg(long, value_parser = parse_box, allow_hyphen_values = true)]
    pub init: [f64; 4],
    /// The frame `--init` is given in (0-based); earlier frames are skipped.
    #[arg(long, default_value_t = 0)]
    pub init_frame: usize,
    /// Stop after this many frames (the initial one included; at least 1).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub max_frames: Option<usize>,
    /// Live pacing: the source runs at its own frame rate (a stream as it
    /// arrives, a file at its declared rate) and frames that arrive while the
    /// tracker is busy are dropped; prints how many, and the end-to-end latency.
    #[arg(long)]
    pub realtime: bool,
    /// Decode each frame on the tracking thread instead of reading one frame
    /// ahead in a second thread (the default overlaps decoding with tracking).
    #[arg(long)]
    pub no_read_ahead: bool,
    /// Box file to write: one `x,y,w,h` line per tracked frame (the first =
    /// `--init`), shortest decimals that round-trip the float64 values exactly
    /// (`-`: standard output).
    #[arg(long, allow_hyphen_values = true)]
    pub output: PathBuf,
    /// Also write the seconds each frame took (the first: initialisation).
    /// For a video, or with `--realtime`, each line is
    /// `frame,timestamp,seconds[,latency]` (frame index, presentation time in
    /// seconds from the container, tracker time, end-to-end latency).
    #[arg(long)]
    pub times: Option<PathBuf>,
    /// Also write the confidence of each frame (the Hann-windowed score maximum;
    /// frame 0, whose box is given, is written as 1).
    #[arg(long)]
    pub scores: Option<PathBuf>,
    /// Write annotated frames: an H.264 MP4 if the path ends in `.mp4`, an
    /// animated GIF if it ends in `.gif`, else a directory of PNGs named after
    /// the input frames (`NNNNNN.png` for a video).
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
        args.precision,
        crate::cmd::resolve_threads(args.threads),
    )
}

/// A text file written line by line into a temporary file, renamed into place
/// by [`LineFile::finish`] (dropped unfinished, nothing is left).
struct LineFile {
    path: PathBuf,
    w: BufWriter<AtomicFile>,
}

impl LineFile {
    fn create(path: &Path) -> Result<Self> {
        if path != Path::new("-") {
            // Refuses `newdir/` (a folder where a file is expected) before making any.
            ortrack::files::create_parent_dir(path)
                .with_context(|| format!("creating the folder of {}", path.display()))?;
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
        commit(w).with_context(|| format!("writing {}", path.display()))
    }
}

/// Flushes a buffered output and commits it into place.
fn commit(w: BufWriter<AtomicFile>) -> std::io::Result<()> {
    w.into_inner()
        .map_err(|e| e.into_error())
        .and_then(AtomicFile::commit)
}

/// Every output of a run.
struct Outputs {
    boxes: LineFile,
    times: Option<LineFile>,
    scores: Option<LineFile>,
    vis: Option<FrameWriter>,
    /// Why `--visualize` stopped (the other outputs go on, see [`Self::record`]).
    vis_error: Option<(PathBuf, anyhow::Error)>,
    frames: usize,
}

/// Every output path of a run, with its option.
fn output_paths(args: &Args) -> Vec<(&'static str, &Path)> {
    let mut paths = vec![("--output", args.output.as_path())];
    paths.extend(args.times.as_deref().map(|p| ("--times", p)));
    paths.extend(args.scores.as_deref().map(|p| ("--scores", p)));
    paths.extend(args.visualize.as_deref().map(|p| ("--visualize", p)));
    paths
}

/// Refuses outputs that would overwrite an input frame, or (`--visualize` as
/// a folder) write annotated PNGs into the frames folder, over its PNGs or
/// beside its JPEGs with the same numbers (the next run would refuse them).
fn check_inputs_survive(args: &Args, frames: &FrameDir) -> Result<()> {
    let mut inputs = vec![("--frames folder", frames.dir())];
    inputs.extend(frames.files().iter().map(|f| ("input frame", f.as_path())));
    ortrack::files::check_outputs_spare_inputs(&output_paths(args), &inputs)?;
    // An H.264 video of frames too small to encode: refused before any work.
    let mp4 = args
        .visualize
        .as_deref()
        .filter(|v| v.extension().is_some_and(|e| e.eq_ignore_ascii_case("mp4")));
    if let (Some(v), Some(first)) = (mp4, frames.files().first()) {
        let min = ortrack::data::video::MIN_VIDEO_SIDE;
        if let Ok((w, h)) = image::image_dimensions(first) {
            anyhow::ensure!(
                w as usize >= min && h as usize >= min,
                "--visualize {}: the frames are {w}x{h} ({}), H.264 video needs at least \
                 {min}x{min} pixels; write a .gif or a folder of PNGs instead",
                v.display(),
                first.display()
            );
        }
    }
    Ok(())
}

impl Outputs {
    fn create(args: &Args, fps: f64) -> Result<Self> {
        ortrack::files::check_distinct_outputs(&output_paths(args))?;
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
                .map(|p| {
                    let opts = FrameWriterOptions {
                        fps,
                        ..FrameWriterOptions::default()
                    };
                    FrameWriter::create(p, opts)
                })
                .transpose()?,
            vis_error: None,
            frames: 0,
        })
    }

    fn record(
        &mut self,
        r: &FrameRecord,
        frame: &FrameBuf,
        name: &Path,
        timed: bool,
    ) -> Result<()> {
        let (bbox, score) = (r.bbox, r.score);
        let [x, y, w, h] = bbox;
        self.boxes.line(&format!("{x},{y},{w},{h}"))?;
        if let Some(t) = &mut self.times {
            let seconds = r.seconds;
            if timed {
                let ts = r.timestamp.map_or_else(String::new, |t| format!("{t}"));
                let lat = r.latency.map_or_else(String::new, |l| format!(",{l}"));
                t.line(&format!("{},{ts},{seconds}{lat}", r.index))?;
            } else {
                t.line(&format!("{seconds}"))?;
            }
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
                format!("#{} init", r.index)
            } else {
                format!("#{} score {score:.3}", r.index)
            };
            let lx = (x.max(0.0) as i64).min(frame.width() as i64 - 1);
            let ly = (y as i64 - 8 * scale as i64).max(scale as i64);
            draw_label(&mut img, lx, ly, &label, colour, scale);
            // A visualization that cannot be written (a frame too small for
            // H.264, a full disk) must not cost the boxes: it is dropped (its
            // temporary removed) and reported when the run ends.
            if let Err(e) = v.write(img, name) {
                tracing::warn!("{e}; tracking goes on without --visualize");
                let path = v.path().to_path_buf();
                self.vis = None;
                self.vis_error = Some((path, e.into()));
            }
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
            keep(v.finish().map_err(anyhow::Error::from));
        }
        if let Some((path, e)) = self.vis_error {
            keep(Err(e.context(format!(
                "--visualize {} was not written; the other outputs hold all {} frame(s)",
                path.display(),
                self.frames
            ))));
        }
        first_err.map_or(Ok(()), Err)
    }
}

/// Runs `ortrack track`.
pub fn run(args: Args) -> Result<()> {
    let input = args
        .video
        .as_deref()
        .or(args.frames.as_deref())
        .expect("clap requires --frames or --video");
    let mut source = match (&args.frames, &args.video) {
        (Some(dir), _) => {
            let frames = FrameDir::open(dir)?;
            check_inputs_survive(&args, &frames)?;
            FrameSource::Dir(ortrack::data::video::DirSource::new(frames))
        }
        (None, Some(v)) => {
            let source = FrameSource::open(v)?;
            match &source {
                FrameSource::Dir(d) => check_inputs_survive(&args, d.frames())?,
                _ => ortrack::files::check_outputs_spare_inputs(
                    &output_paths(&args),
                    &[("--video input", v.as_path())],
                )?,
            }
            source
        }
        (None, None) => unreachable!("clap requires --frames or --video"),
    };
    let network = load_network(&args)?;
    let mut tracker = Tracker::new(network, args.tracker.params(args.checkpoint.is_none()))?;
    let fps = source.frame_rate().unwrap_or(25.0);
    let mut out = Outputs::create(&args, fps)?;
    let timed = args.video.is_some() || args.realtime;
    let opts = RunOptions {
        init: args.init,
        init_frame: args.init_frame,
        max_frames: args.max_frames,
        realtime: args.realtime,
        read_ahead: !args.no_read_ahead,
        ..RunOptions::default()
    };
    let len = source.len_hint();
    let pb = match len {
        Some(n) => indicatif::ProgressBar::new(
            n.saturating_sub(args.init_frame)
                .min(args.max_frames.unwrap_or(usize::MAX)) as u64,
        ),
        None => indicatif::ProgressBar::new_spinner(),
    };
    pb.set_style(indicatif::ProgressStyle::with_template(if len.is_some() {
        "tracking [{bar:30}] {pos}/{len} frames  {msg}  eta {eta}"
    } else {
        "tracking {pos} frames  {msg}"
    })?);
    let (mut tracked, mut track_secs) = (0usize, 0.0f64);
    let mut timestamps = Vec::new();
    let result = ortrack::tracker::run::run(&mut source, &mut tracker, &opts, |r, f| {
        let name = f.file.map_or_else(
            || PathBuf::from(format!("{:06}", r.index)),
            Path::to_path_buf,
        );
        out.record(r, f.image, &name, timed)?;
        if args.json {
            timestamps.push((r.index, r.timestamp));
        }
        if !r.is_init {
            tracked += 1;
            track_secs += r.seconds;
        }
        pb.inc(1);
        pb.set_message(format!("{:.1} FPS", tracked as f64 / track_secs.max(1e-9)));
        Ok(())
    });
    pb.finish_and_clear();
    let written = out.frames;
    if written == 0 {
        // Nothing tracked (the first frame failed): no empty outputs are left.
        drop(out);
    } else {
        out.finish()?;
    }
    let totals = match result {
        Ok(t) => t,
        Err(e) if written == 0 => {
            return Err(anyhow::Error::new(e).context(format!(
                "tracking {} stopped at the first frame; no output was written",
                input.display()
            )))
        }
        Err(e) => {
            return Err(anyhow::Error::new(e).context(format!(
            "tracking {} stopped; {} holds the boxes of the {written} frame(s) before the failure",
            input.display(),
            args.output.display()
        )))
        }
    };
    print_summary(&args, &totals, written, &timestamps);
    Ok(())
}

/// Prints the one-line (or JSON) summary.
fn print_summary(
    args: &Args,
    totals: &RunSummary,
    written: usize,
    timestamps: &[(usize, Option<f64>)],
) {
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
    let latency_ms = totals.latency_mean.map(|l| l * 1e3);
    let latency_max_ms = totals.latency_max.map(|l| l * 1e3);
    // With the boxes on standard output, the summary goes to standard error.
    let say = |line: String| {
        if args.output == Path::new("-") {
            eprintln!("{line}");
        } else {
            println!("{line}");
        }
    };
    if args.json {
        say(format!(
            "{}",
            serde_json::json!({
                "frames": written,
                "tracked_frames": totals.tracked,
                "first_frame": timestamps.first().map(|t| t.0),
                "mean_fps": fps,
                "network_ms_per_frame": net_ms,
                "pre_post_ms_per_frame": pp_ms,
                "image_decode_ms_per_frame": decode_ms,
                "realtime": args.realtime,
                "dropped_frames": totals.dropped,
                "latency_ms_mean": latency_ms,
                "latency_ms_max": latency_max_ms,
                "frame_indices": timestamps.iter().map(|t| t.0).collect::<Vec<_>>(),
                "timestamps": timestamps.iter().map(|t| t.1).collect::<Vec<_>>(),
                "output": args.output,
            })
        ));
        return;
    }
    let share = if net_ms > 0.0 {
        100.0 * pp_ms / net_ms
    } else {
        0.0
    };
    let live = match (latency_ms, latency_max_ms) {
        (Some(mean), Some(max)) if args.realtime => format!(
            "; real time: {} frame(s) dropped, end-to-end latency {mean:.1} ms mean, {max:.1} ms max",
            totals.dropped
        ),
        _ => String::new(),
    };
    // In real time the reader thread decodes while the tracker works.
    let decoding = if args.realtime {
        "decoding in a reader thread".to_string()
    } else if args.no_read_ahead {
        format!("decoding {decode_ms:.2} ms/frame")
    } else {
        format!("waiting {decode_ms:.2} ms/frame for the read-ahead decoder")
    };
    say(format!(
        "tracked {written} frames: {fps:.1} FPS; network {net_ms:.2} ms/frame, \
         pre/post-processing {pp_ms:.3} ms/frame ({share:.1}% of the network), \
         {decoding}{live}; boxes in {}",
        args.output.display()
    ));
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
