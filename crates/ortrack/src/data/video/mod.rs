//! Video in and out: MP4/MOV files with H.264 video, YUV4MPEG2 (Y4M) streams
//! from a file or standard input, and directories of frames, all behind one
//! [`FrameSource`]; and an H.264 MP4 writer for annotated output.
//!
//! # Why these crates
//! - **Decoding and encoding H.264: `openh264`** (Rust bindings of Cisco's
//!   OpenH264, BSD-2-Clause, maintained since 2020 with regular releases),
//!   built with its `source` feature only: the bundled C/C++ source is
//!   compiled by the `cc` crate with the system C++ compiler. The other
//!   feature, `libloading`, would load Cisco's prebuilt library at run time;
//!   it is off, so nothing is downloaded and no system library is needed.
//!   OpenH264 decodes the baseline, main and high profiles (CAVLC and CABAC,
//!   B-frames) in 8-bit 4:2:0, which is what drones and phones record.
//!   When `nasm` is installed at build time it also assembles the x86 SIMD
//!   kernels; without it, the C++ paths are used (same output, slower).
//! - **The container: our own reader and writer** ([`mp4`]): a video track
//!   needs a dozen boxes, and owning them lets every count and size be
//!   checked before it is trusted, the codec of a non-H.264 track be named,
//!   and `moov` be found before or after `mdat`. The `mp4` crate (MIT) was
//!   considered: its reader drops unknown sample entries (so an HEVC or AV1
//!   file could not be named) and it is not actively maintained.
//!
//! # Colour
//! YUV -> RGB follows the stream's declaration (see [`colour`]): the H.264
//! VUI (`matrix_coefficients`, `video_full_range_flag`) for MP4, the
//! `XCOLORRANGE` tag for Y4M; BT.601 limited range when nothing is declared,
//! as FFmpeg does.
//!
//! # Buffers
//! A video source owns its sample, bitstream, plane and RGB buffers and
//! reuses them: after the first frame, decoding a frame allocates nothing
//! (the decoder's own picture buffers are allocated once by OpenH264).

pub mod colour;
pub mod h264;
pub mod mp4;
pub mod y4m;

use std::io::{BufRead, BufReader, Seek, Write};
use std::path::{Path, PathBuf};

use openh264::decoder::{DecodeOptions, Decoder, DecoderConfig, Flush};
use openh264::formats::YUVSource;
use openh264::OpenH264API;

use super::frame::{FrameBuf, FrameError};
use super::frame_dir::{FrameDir, FrameDirError};
use colour::{ColourSpec, Yuv420};

/// Why a video cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MP4/MOV structure is broken or truncated.
    #[error("{path}: {what}")]
    Container {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The file has no video track.
    #[error("{path}: no video track (tracks found: {tracks})")]
    NoVideoTrack {
        /// The file.
        path: PathBuf,
        /// The handler types of the tracks it has.
        tracks: String,
    },
    /// The video track is in a codec other than H.264.
    #[error(
        "{path}: the video is {codec}; ortrack decodes H.264 only. Convert it \
         (`ffmpeg -i {path} -c:v libx264 out.mp4`) or pipe it in as Y4M: \
         `ffmpeg -i {path} -f yuv4mpegpipe - | ortrack track --video - --init x,y,w,h ...`"
    )]
    Codec {
        /// The file.
        path: PathBuf,
        /// The codec's name.
        codec: String,
    },
    /// H.264 in a form this decoder does not take (4:2:2, 10-bit, ...).
    #[error(
        "{path}: {what}; convert it with `ffmpeg -i {path} -pix_fmt yuv420p -c:v libx264 out.mp4`"
    )]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What.
        what: String,
    },
    /// The bitstream cannot be decoded.
    #[error("{path}: cannot decode frame {frame} (sample {sample} in decode order): {what}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The frame (presentation order) that was to come out next; frames
        /// before it were decoded.
        frame: usize,
        /// The sample that failed.
        sample: usize,
        /// What the decoder said.
        what: String,
    },
    /// A Y4M stream is malformed or ends early.
    #[error("Y4M {name}: {what}")]
    Y4m {
        /// "standard input" or the path.
        name: String,
        /// What is wrong.
        what: String,
    },
    /// A frames directory cannot be listed.
    #[error(transparent)]
    Dir(#[from] FrameDirError),
    /// An image in a frames directory cannot be decoded.
    #[error("frame {index}: {source}")]
    Frame {
        /// The frame index.
        index: usize,
        /// Why.
        source: FrameError,
    },
    /// The encoder or writer failed.
    #[error("writing video: {0}")]
    Encode(String),
}

/// One frame from a [`FrameSource`], borrowed until the next call.
#[derive(Debug, Clone, Copy)]
pub struct SourceFrame<'a> {
    /// 0-based index in presentation order.
    pub index: usize,
    /// Presentation time in seconds from the first frame, when the source
    /// has one (MP4 sample times; Y4M: index / declared frame rate).
    pub timestamp: Option<f64>,
    /// The pixels.
    pub image: &'a FrameBuf,
    /// The image file, for a frames directory.
    pub file: Option<&'a Path>,
    /// The target's true box `[x, y, w, h]` in this frame, where the frames
    /// come with one (a synthetic scene); `None` for a video or a directory.
    pub ground_truth: Option<[f64; 4]>,
}

impl<'a> SourceFrame<'a> {
    /// The frame numbered `*next`, which then advances: every source counts
    /// its frames this way. `timestamp` maps the index to the frame's time.
    fn numbered(
        next: &mut usize,
        timestamp: impl FnOnce(usize) -> Option<f64>,
        image: &'a FrameBuf,
        file: Option<&'a Path>,
    ) -> Self {
        let index = *next;
        *next += 1;
        Self {
            index,
            timestamp: timestamp(index),
            image,
            file,
            ground_truth: None,
        }
    }
}

/// Frames in order, each borrowed until the next call: what the tracking loop
/// ([`crate::tracker::run`]) reads. A [`FrameSource`] is one, a [`DirSource`]
/// over a list of files ([`FrameDir::from_files`], a benchmark sequence) is
/// another; frames made in memory (the demo's synthetic scene) can be a third.
pub trait Frames {
    /// The next frame, or `None` at the end.
    fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError>;

    /// The frame rate the frames declare, if any (real-time pacing).
    fn frame_rate(&self) -> Option<f64> {
        None
    }

    /// Whether frames arrive from a live stream rather than from something
    /// that can be read at any speed.
    fn is_stream(&self) -> bool {
        false
    }

    /// Moves past the next `n` frames without decoding them where the source
    /// can (a frames directory: its files are not even opened), and returns
    /// how many it moved past (fewer at the end of the source). A source
    /// that must decode every frame to reach a later one (a video) skips
    /// none: the default.
    fn skip(&mut self, n: usize) -> usize {
        let _ = n;
        0
    }
}

impl Frames for FrameSource {
    fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
        FrameSource::next_frame(self)
    }

    fn frame_rate(&self) -> Option<f64> {
        FrameSource::frame_rate(self)
    }

    fn is_stream(&self) -> bool {
        FrameSource::is_stream(self)
    }

    fn skip(&mut self, n: usize) -> usize {
        match self {
            Self::Dir(d) => d.skip(n),
            // H.264 frames depend on earlier ones; Y4M frames are read anyway.
            Self::Mp4(_) | Self::Y4m(_) => 0,
        }
    }
}

impl Frames for DirSource {
    fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
        DirSource::next_frame(self)
    }

    fn skip(&mut self, n: usize) -> usize {
        let k = n.min(self.dir.len().saturating_sub(self.next));
        self.next += k;
        k
    }
}

/// Frames from a directory, a video file or a Y4M stream, in order.
///
/// ```no_run
/// # fn demo() -> Result<(), ortrack::data::video::VideoError> {
/// let mut source = ortrack::data::video::FrameSource::open("flight.mp4".as_ref())?;
/// while let Some(f) = source.next_frame()? {
///     println!("frame {} at {:?} s: {}x{}", f.index, f.timestamp, f.image.width(), f.image.height());
/// }
/// # Ok(()) }
/// ```
pub enum FrameSource {
    /// A directory of numbered PNG/JPEG files.
    Dir(DirSource),
    /// An H.264 video track of an MP4/MOV file.
    Mp4(Box<Mp4Source>),
    /// A Y4M stream.
    Y4m(Box<Y4mSource>),
}

impl FrameSource {
    /// Opens `path`: `-` is a Y4M stream on standard input, a directory is a
    /// frames directory, a file starting with `YUV4MPEG2` is Y4M, anything
    /// else is read as MP4/MOV.
    pub fn open(path: &Path) -> Result<Self, VideoError> {
        if path.as_os_str() == "-" {
            let input: Box<dyn BufRead + Send> =
                Box::new(BufReader::with_capacity(1 << 20, StdinPump::start()));
            return Ok(Self::Y4m(Box::new(Y4mSource::new(
                input,
                "standard input",
            )?)));
        }
        if path.is_dir() {
            return Ok(Self::Dir(DirSource::new(FrameDir::open(path)?)));
        }
        let io = |source| VideoError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = std::fs::File::open(path).map_err(io)?;
        let mut magic = [0u8; 9];
        let n = std::io::Read::read(&mut file, &mut magic).map_err(io)?;
        let container = |what: &str| VideoError::Container {
            path: path.to_path_buf(),
            what: what.to_string(),
        };
        if n == 0 {
            return Err(container(
                "the file is empty (expected an MP4/MOV file or a Y4M stream)",
            ));
        }
        let y4m_name = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("y4m"));
        if y4m_name && &magic[..n] != b"YUV4MPEG2" {
            return Err(container(
                "not a Y4M stream: a .y4m file begins with the signature YUV4MPEG2",
            ));
        }
        if &magic[..n] == b"YUV4MPEG2" {
            file.rewind().map_err(io)?;
            let input: Box<dyn BufRead + Send> = Box::new(BufReader::with_capacity(1 << 20, file));
            return Ok(Self::Y4m(Box::new(Y4mSource::new(
                input,
                &path.display().to_string(),
            )?)));
        }
        Ok(Self::Mp4(Box::new(Mp4Source::open(path)?)))
    }

    /// The next frame, or `None` at the end.
    pub fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
        match self {
            Self::Dir(s) => s.next_frame(),
            Self::Mp4(s) => s.next_frame(),
            Self::Y4m(s) => s.next_frame(),
        }
    }

    /// The number of frames, when known in advance (not for a stream).
    pub fn len_hint(&self) -> Option<usize> {
        match self {
            Self::Dir(s) => Some(s.dir.len()),
            Self::Mp4(s) => Some(s.reader.len()),
            Self::Y4m(_) => None,
        }
    }

    /// The frame rate the source declares, if any.
    pub fn frame_rate(&self) -> Option<f64> {
        match self {
            Self::Dir(_) => None,
            Self::Mp4(s) => {
                let t = &s.reader.presentation_times;
                (t.len() > 1 && t[t.len() - 1] > 0.0).then(|| (t.len() - 1) as f64 / t[t.len() - 1])
            }
            Self::Y4m(s) => s.reader.header.frame_rate.map(|(n, d)| n as f64 / d as f64),
        }
    }

    /// Whether frames arrive from a live stream (standard input or a pipe)
    /// rather than a file that can be read at any speed.
    pub fn is_stream(&self) -> bool {
        matches!(self, Self::Y4m(s) if s.is_stdin)
    }
}

/// A frames directory as a [`FrameSource`].
pub struct DirSource {
    dir: FrameDir,
    next: usize,
    image: Option<FrameBuf>,
}

/// Standard input read on a thread of its own, so that waiting for a stream
/// that has gone quiet never blocks signal handling: the reading side waits
/// at most 100 ms at a time and, once [`crate::cancel`] has a signal, fails
/// with the [`crate::cancel::Interrupted`] error (the tracking loop reports
/// the interruption, with every frame tracked so far written). The pumping
/// thread is not joined: it may stay blocked in `read` until the process
/// exits. Chunks circulate between the two threads, so steady reading
/// allocates nothing.
struct StdinPump {
    full: std::sync::mpsc::Receiver<std::io::Result<Vec<u8>>>,
    empty: std::sync::mpsc::SyncSender<Vec<u8>>,
    chunk: Vec<u8>,
    pos: usize,
    ended: bool,
}

impl StdinPump {
    const CHUNK: usize = 1 << 16;

    fn start() -> Self {
        use std::io::Read;
        use std::sync::mpsc::sync_channel;
        let (full_tx, full) = sync_channel::<std::io::Result<Vec<u8>>>(8);
        let (empty, empty_rx) = sync_channel::<Vec<u8>>(16);
        std::thread::spawn(move || {
            let mut stdin = std::io::stdin().lock();
            loop {
                let mut buf = empty_rx.try_recv().unwrap_or_default();
                buf.resize(Self::CHUNK, 0);
                let r = loop {
                    match stdin.read(&mut buf) {
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        r => break r,
                    }
                };
                let last = !matches!(r, Ok(n) if n > 0);
                let item = r.map(|n| {
                    buf.truncate(n);
                    buf
                });
                if full_tx.send(item).is_err() || last {
                    return;
                }
            }
        });
        Self {
            full,
            empty,
            chunk: Vec::new(),
            pos: 0,
            ended: false,
        }
    }
}

impl std::io::Read for StdinPump {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        use std::sync::mpsc::RecvTimeoutError;
        loop {
            if self.pos < self.chunk.len() {
                let n = out.len().min(self.chunk.len() - self.pos);
                out[..n].copy_from_slice(&self.chunk[self.pos..self.pos + n]);
                self.pos += n;
                return Ok(n);
            }
            if self.ended {
                return Ok(0);
            }
            match self
                .full
                .recv_timeout(std::time::Duration::from_millis(100))
            {
                Ok(Ok(chunk)) if !chunk.is_empty() => {
                    let old = std::mem::replace(&mut self.chunk, chunk);
                    let _ = self.empty.try_send(old);
                    self.pos = 0;
                }
                Ok(Ok(_)) | Err(RecvTimeoutError::Disconnected) => self.ended = true,
                Ok(Err(e)) => {
                    self.ended = true;
                    return Err(e);
                }
                Err(RecvTimeoutError::Timeout) => {
                    if let Some(i) = crate::cancel::requested() {
                        return Err(std::io::Error::other(i));
                    }
                }
            }
        }
    }
}

/// The smallest width and height (after cropping to even) the H.264 encoder
/// accepts.
pub const MIN_VIDEO_SIDE: usize = 16;

impl DirSource {
    /// Wraps an opened directory.
    pub fn new(dir: FrameDir) -> Self {
        Self {
            dir,
            next: 0,
            image: None,
        }
    }

    /// The frames directory read.
    pub fn frames(&self) -> &FrameDir {
        &self.dir
    }

    fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
        let index = self.next;
        if index >= self.dir.len() {
            return Ok(None);
        }
        let img = self
            .dir
            .load(index)
            .map_err(|source| VideoError::Frame { index, source })?;
        let image = self.image.insert(img);
        let file = Some(self.dir.files()[index].as_path());
        Ok(Some(SourceFrame::numbered(
            &mut self.next,
            |_| None,
            image,
            file,
        )))
    }
}

/// Resizes `rgb` for a `w x h` frame if needed (only when the size changes).
fn rgb_buffer(rgb: &mut Option<FrameBuf>, w: usize, h: usize) -> &mut FrameBuf {
    if rgb
        .as_ref()
        .is_none_or(|b| b.width() != w || b.height() != h)
    {
        *rgb = Some(FrameBuf::filled(w, h, [0, 0, 0]).expect("non-empty size"));
    }
    rgb.as_mut().expect("just set")
}

/// A Y4M stream as a [`FrameSource`].
pub struct Y4mSource {
    reader: y4m::Y4mReader<Box<dyn BufRead + Send>>,
    raw: Vec<u8>,
    rgb: Option<FrameBuf>,
    next: usize,
    is_stdin: bool,
}

impl Y4mSource {
    /// Reads the header of `input`; `name` goes in errors.
    pub fn new(input: Box<dyn BufRead + Send>, name: &str) -> Result<Self, VideoError> {
        Ok(Self {
            reader: y4m::Y4mReader::new(input, name)?,
            raw: Vec::new(),
            rgb: None,
            next: 0,
            is_stdin: name == "standard input",
        })
    }

    /// The stream header.
    pub fn header(&self) -> &y4m::Y4mHeader {
        &self.reader.header
    }

    fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
        if !self.reader.read_frame(&mut self.raw)? {
            return Ok(None);
        }
        let h = self.reader.header;
        let (w, hh) = (h.width, h.height);
        let (cw, ch) = (w.div_ceil(2), hh.div_ceil(2));
        let (y, rest) = self.raw.split_at(w * hh);
        let (u, v) = rest.split_at(cw * ch);
        let yuv = Yuv420 {
            y,
            u,
            v,
            y_stride: w,
            uv_stride: cw,
            width: w,
            height: hh,
        };
        let rgb = rgb_buffer(&mut self.rgb, w, hh);
        colour::yuv420_to_rgb(&yuv, h.colour, rgb.as_raw_mut());
        let timestamp = |index: usize| {
            h.frame_rate
                .map(|(n, d)| index as f64 * d as f64 / n as f64)
        };
        Ok(Some(SourceFrame::numbered(
            &mut self.next,
            timestamp,
            rgb,
            None,
        )))
    }
}

/// An MP4/MOV H.264 track, decoded by OpenH264, as a [`FrameSource`].
pub struct Mp4Source {
    path: PathBuf,
    reader: mp4::Mp4Reader,
    decoder: Decoder,
    colour: ColourSpec,
    sample: Vec<u8>,
    annex_b: Vec<u8>,
    rgb: Option<FrameBuf>,
    /// Frames flushed from the decoder at the end of the stream, converted.
    flushed: Vec<FrameBuf>,
    /// Their packed planes, when `keep_planes`.
    flushed_planes: Vec<Vec<u8>>,
    keep_planes: bool,
    planes: Vec<u8>,
    flushed_next: usize,
    sample_index: usize,
    next: usize,
    at_end: bool,
}

impl Mp4Source {
    /// Opens `path` and checks its first video track is H.264 that the
    /// decoder takes (8-bit 4:2:0).
    pub fn open(path: &Path) -> Result<Self, VideoError> {
        let reader = mp4::Mp4Reader::open(path)?;
        let unsupported = |what: String| VideoError::Unsupported {
            path: path.to_path_buf(),
            what,
        };
        let sps = reader.sps.first().ok_or_else(|| VideoError::Container {
            path: path.to_path_buf(),
            what: "avcC holds no sequence parameter set".into(),
        })?;
        let info = h264::parse_sps(sps).ok_or_else(|| VideoError::Container {
            path: path.to_path_buf(),
            what: "the sequence parameter set is cut short".into(),
        })?;
        if info.chroma_format_idc != 1 {
            let name = match info.chroma_format_idc {
                0 => "monochrome",
                2 => "4:2:2",
                _ => "4:4:4",
            };
            return Err(unsupported(format!(
                "H.264 with {name} chroma (only 4:2:0 is decoded)"
            )));
        }
        if info.bit_depth != 8 {
            return Err(unsupported(format!(
                "{}-bit H.264 (only 8-bit is decoded)",
                info.bit_depth
            )));
        }
        let config = DecoderConfig::new().flush_after_decode(Flush::NoFlush);
        let decoder = Decoder::with_api_config(OpenH264API::from_source(), config)
            .map_err(|e| VideoError::Encode(format!("cannot start the H.264 decoder: {e}")))?;
        tracing::debug!(path = %path.display(), profile = info.profile_idc, colour = ?info.colour, frames = reader.len(), "opened H.264 track");
        // Buffers for the largest sample, so that no later frame grows them
        // (a start code per NAL is at most 3 bytes more than a 1-byte length).
        let max = reader.max_sample_size();
        let params: usize = reader
            .sps
            .iter()
            .chain(&reader.pps)
            .map(|p| p.len() + 4)
            .sum();
        Ok(Self {
            path: path.to_path_buf(),
            decoder,
            colour: info.colour,
            sample: Vec::with_capacity(max),
            annex_b: Vec::with_capacity(4 * max + params),
            reader,
            rgb: None,
            flushed: Vec::new(),
            flushed_planes: Vec::new(),
            keep_planes: false,
            planes: Vec::new(),
            flushed_next: 0,
            sample_index: 0,
            next: 0,
            at_end: false,
        })
    }

    /// The colour conversion the stream declares.
    pub fn colour(&self) -> ColourSpec {
        self.colour
    }

    /// Where sample `i` (decode order) lies in the file: `(offset, size)`.
    pub fn sample_range(&self, i: usize) -> Option<(u64, u32)> {
        self.reader.sample_range(i)
    }

    /// Also keep each decoded frame's 4:2:0 planes, packed (Y, then U, then
    /// V, no row padding), for [`Self::last_planes`]: for checking the
    /// decoder against another (FFmpeg's `framehash`). Off by default.
    pub fn keep_planes(&mut self, on: bool) {
        self.keep_planes = on;
    }

    /// The packed planes of the frame last returned (empty unless
    /// [`Self::keep_planes`] is on).
    pub fn last_planes(&self) -> &[u8] {
        &self.planes
    }

    fn pack_planes(yuv: &impl YUVSource, out: &mut Vec<u8>) {
        let (w, h) = yuv.dimensions();
        let (ys, us, vs) = yuv.strides();
        let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
        out.clear();
        for r in 0..h {
            out.extend_from_slice(&yuv.y()[r * ys..r * ys + w]);
        }
        for (plane, s) in [(yuv.u(), us), (yuv.v(), vs)] {
            for r in 0..ch {
                out.extend_from_slice(&plane[r * s..r * s + cw]);
            }
        }
    }

    fn decode_error(&self, what: String) -> VideoError {
        VideoError::Decode {
            path: self.path.clone(),
            frame: self.next,
            sample: self.sample_index,
            what,
        }
    }

    fn convert(
        yuv: &impl YUVSource,
        colour: ColourSpec,
        rgb: &mut Option<FrameBuf>,
        path: &Path,
    ) -> Result<(), VideoError> {
        let (w, h) = yuv.dimensions();
        let (ys, us, _) = yuv.strides();
        let planes = Yuv420 {
            y: yuv.y(),
            u: yuv.u(),
            v: yuv.v(),
            y_stride: ys,
            uv_stride: us,
            width: w,
            height: h,
        };
        if !planes.is_consistent() {
            return Err(VideoError::Container {
                path: path.to_path_buf(),
                what: format!("the decoder returned planes too short for {w}x{h}"),
            });
        }
        let buf = rgb_buffer(rgb, w, h);
        colour::yuv420_to_rgb(&planes, colour, buf.as_raw_mut());
        Ok(())
    }

    fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
        loop {
            if self.at_end {
                let i = self.flushed_next;
                if i >= self.flushed.len() {
                    return Ok(None);
                }
                self.flushed_next += 1;
                if self.keep_planes {
                    std::mem::swap(&mut self.planes, &mut self.flushed_planes[i]);
                }
                let times = &self.reader.presentation_times;
                return Ok(Some(SourceFrame::numbered(
                    &mut self.next,
                    |index| times.get(index).copied(),
                    &self.flushed[i],
                    None,
                )));
            }
            let more = self
                .reader
                .read_sample(&mut self.sample)
                .map_err(|e| match e {
                    VideoError::Container { what, .. } => self.decode_error(what),
                    e => e,
                })?;
            if !more {
                self.at_end = true;
                let frames = self
                    .decoder
                    .flush_remaining()
                    .map_err(|e| VideoError::Decode {
                        path: self.path.clone(),
                        frame: self.next,
                        sample: self.sample_index,
                        what: e.to_string(),
                    })?;
                for yuv in frames {
                    let mut img = None;
                    Self::convert(&yuv, self.colour, &mut img, &self.path)?;
                    self.flushed.extend(img);
                    if self.keep_planes {
                        let mut p = Vec::new();
                        Self::pack_planes(&yuv, &mut p);
                        self.flushed_planes.push(p);
                    }
                }
                continue;
            }
            self.annex_b.clear();
            if self.sample_index == 0 {
                for nal in self.reader.sps.iter().chain(&self.reader.pps) {
                    h264::push_annex_b(&mut self.annex_b, nal);
                }
            }
            if let Err(what) = h264::length_prefixed_to_annex_b(
                &self.sample,
                self.reader.nal_length_size,
                &mut self.annex_b,
            ) {
                return Err(self.decode_error(what));
            }
            let decoded = self.decoder.decode_with_options(
                &self.annex_b,
                DecodeOptions::new().flush_after_decode(Flush::NoFlush),
            );
            let got = match decoded {
                Ok(Some(yuv)) => {
                    Self::convert(&yuv, self.colour, &mut self.rgb, &self.path)?;
                    if self.keep_planes {
                        Self::pack_planes(&yuv, &mut self.planes);
                    }
                    true
                }
                Ok(None) => false,
                Err(e) => {
                    let what = format!("corrupt bitstream ({e})");
                    return Err(self.decode_error(what));
                }
            };
            self.sample_index += 1;
            if got {
                let img = self.rgb.as_ref().expect("converted");
                let times = &self.reader.presentation_times;
                return Ok(Some(SourceFrame::numbered(
                    &mut self.next,
                    |index| times.get(index).copied(),
                    img,
                    None,
                )));
            }
        }
    }
}

/// Encodes RGB frames as H.264 (OpenH264, constrained baseline, fixed
/// quantiser 20..26, an IDR frame every two seconds) into an MP4 file: the annotated output of `ortrack track
/// --visualize out.mp4`. Frames of odd width or height lose their last column
/// or row (4:2:0 H.264 from this encoder needs even sizes). Colours are
/// written as BT.601 limited range, the undeclared default every player
/// assumes.
pub struct Mp4VideoWriter<W: Write + Seek> {
    fps: f64,
    out: Option<W>,
    mux: Option<mp4::Mp4Writer<W>>,
    encoder: Option<openh264::encoder::Encoder>,
    size: (usize, usize),
    yuv: Vec<u8>,
    planes: (Vec<u8>, Vec<u8>, Vec<u8>),
    bitstream: Vec<u8>,
    frames: usize,
}

/// Borrowed packed I420 planes for the encoder.
struct I420<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
}

impl YUVSource for I420<'_> {
    fn dimensions(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    fn strides(&self) -> (usize, usize, usize) {
        (self.width, self.width / 2, self.width / 2)
    }
    fn y(&self) -> &[u8] {
        &self.data[..self.width * self.height]
    }
    fn u(&self) -> &[u8] {
        let n = self.width * self.height;
        &self.data[n..n + n / 4]
    }
    fn v(&self) -> &[u8] {
        let n = self.width * self.height;
        &self.data[n + n / 4..]
    }
}

impl<W: Write + Seek> Mp4VideoWriter<W> {
    /// A writer of frames shown at `fps` frames per second into `out`.
    pub fn new(out: W, fps: f64) -> Self {
        Self {
            fps: if fps.is_finite() && fps > 0.0 {
                fps
            } else {
                25.0
            },
            out: Some(out),
            mux: None,
            encoder: None,
            size: (0, 0),
            yuv: Vec::new(),
            planes: (Vec::new(), Vec::new(), Vec::new()),
            bitstream: Vec::new(),
            frames: 0,
        }
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Encodes and appends one frame. Every frame must have the first one's size.
    pub fn write(&mut self, frame: &FrameBuf) -> Result<(), VideoError> {
        let enc = |e: String| VideoError::Encode(e);
        let (w, h) = (frame.width() & !1, frame.height() & !1);
        if w < MIN_VIDEO_SIDE || h < MIN_VIDEO_SIDE {
            return Err(enc(format!(
                "cannot encode a {}x{} frame: H.264 video needs frames of at least \
                 {MIN_VIDEO_SIDE}x{MIN_VIDEO_SIDE} pixels (write a .gif or a folder of PNGs instead)",
                frame.width(),
                frame.height()
            )));
        }
        if w > usize::from(u16::MAX) || h > usize::from(u16::MAX) {
            return Err(enc(format!(
                "cannot encode a {}x{} frame",
                frame.width(),
                frame.height()
            )));
        }
        if self.encoder.is_none() {
            let config = openh264::encoder::EncoderConfig::new()
                .max_frame_rate(openh264::encoder::FrameRate::from_hz(self.fps as f32))
                .bitrate(openh264::encoder::BitRate::from_bps((w * h) as u32 * 4))
                .rate_control_mode(openh264::encoder::RateControlMode::Off)
                .qp(openh264::encoder::QpRange::new(20, 26))
                .skip_frames(false)
                .complexity(openh264::encoder::Complexity::Low)
                .intra_frame_period(openh264::encoder::IntraFramePeriod::from_num_frames(
                    (self.fps.round() as u32).max(1) * 2,
                ));
            self.encoder = Some(
                openh264::encoder::Encoder::with_api_config(OpenH264API::from_source(), config)
                    .map_err(|e| enc(format!("cannot start the H.264 encoder: {e}")))?,
            );
            let out = self
                .out
                .take()
                .ok_or_else(|| enc("writer already failed".into()))?;
            self.mux = Some(
                mp4::Mp4Writer::new(out, w as u16, h as u16, self.fps)
                    .map_err(|e| enc(e.to_string()))?,
            );
            self.size = (w, h);
        }
        if (w, h) != self.size {
            return Err(enc(format!(
                "frame {} is {}x{}, the video started at {}x{}",
                self.frames,
                frame.width(),
                frame.height(),
                self.size.0,
                self.size.1
            )));
        }
        // Crop to even size (a copy only when the size is odd).
        let rgb: &[u8] = frame.as_raw();
        let (y, u, v) = &mut self.planes;
        if (w, h) == (frame.width(), frame.height()) {
            colour::rgb_to_yuv420(rgb, w, h, ColourSpec::default(), y, u, v);
        } else {
            let full_w = frame.width();
            self.bitstream.clear();
            for r in 0..h {
                self.bitstream
                    .extend_from_slice(&rgb[3 * r * full_w..3 * (r * full_w + w)]);
            }
            colour::rgb_to_yuv420(&self.bitstream, w, h, ColourSpec::default(), y, u, v);
        }
        self.yuv.clear();
        self.yuv.extend_from_slice(y);
        self.yuv.extend_from_slice(u);
        self.yuv.extend_from_slice(v);
        let src = I420 {
            data: &self.yuv,
            width: w,
            height: h,
        };
        let encoder = self.encoder.as_mut().expect("started");
        let bits = encoder
            .encode(&src)
            .map_err(|e| enc(format!("frame {}: {e}", self.frames)))?;
        let keyframe = matches!(
            bits.frame_type(),
            openh264::encoder::FrameType::IDR | openh264::encoder::FrameType::I
        );
        self.bitstream.clear();
        bits.write_vec(&mut self.bitstream);
        self.mux
            .as_mut()
            .expect("started")
            .write_annex_b(&self.bitstream, keyframe)
            .map_err(|e| enc(e.to_string()))?;
        self.frames += 1;
        Ok(())
    }

    /// Writes the MP4 index and returns the output. Errors if no frame was written.
    pub fn finish(self) -> Result<W, VideoError> {
        let mux = self
            .mux
            .ok_or_else(|| VideoError::Encode("no frame was written".into()))?;
        mux.finish().map_err(|e| VideoError::Encode(e.to_string()))
    }
}
