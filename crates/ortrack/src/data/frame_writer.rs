//! Annotated frames out: an H.264 MP4, an animated GIF or a folder of PNGs, the
//! kind chosen by the path (`.mp4`, `.gif`, anything else is a folder). The one
//! writer of `ortrack track --visualize` and of `ortrack demo`'s `demo.gif` and
//! `demo.mp4`; what is drawn on the frames is the caller's business.
//!
//! Every file goes through [`crate::files::AtomicFile`]: it appears complete at
//! [`FrameWriter::finish`] or not at all (an MP4 or GIF with no frame is not
//! written; a writer dropped unfinished leaves nothing).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame as GifFrame};

use super::video::{Mp4VideoWriter, VideoError};
use super::FrameBuf;
use crate::files::AtomicFile;

/// Failure to write annotated frames.
#[derive(Debug, thiserror::Error)]
#[error("{}: {reason}", path.display())]
pub struct FrameWriterError {
    /// The file or folder being written.
    pub path: PathBuf,
    /// What went wrong.
    pub reason: String,
}

/// How the frames are played and encoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameWriterOptions {
    /// Frames per second of the MP4 and the GIF.
    pub fps: f64,
    /// The GIF quantiser's speed, 1 (best colours) to 30 (fastest).
    pub gif_speed: i32,
}

impl Default for FrameWriterOptions {
    fn default() -> Self {
        Self {
            fps: 25.0,
            gif_speed: 10,
        }
    }
}

/// A buffered output file that the GIF encoder (which keeps its writer until it
/// is dropped) shares with [`FrameWriter::finish`], which takes it back.
type SharedFile = Arc<Mutex<BufWriter<AtomicFile>>>;

struct SharedWriter(SharedFile);

impl Write for SharedWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .flush()
    }
}

/// Where annotated frames go (see the module doc).
pub struct FrameWriter(Kind);

enum Kind {
    /// One PNG a frame in a folder.
    Pngs(PngDir),
    /// An H.264 MP4 (boxed: the encoder's state is several kilobytes).
    Mp4 {
        /// The file.
        path: PathBuf,
        /// The encoder and muxer.
        writer: Box<Mp4VideoWriter<BufWriter<AtomicFile>>>,
    },
    /// An animated GIF, looping.
    Gif {
        /// The file.
        path: PathBuf,
        /// The output, shared with the encoder.
        file: SharedFile,
        /// The encoder (`None` once finished).
        encoder: Option<GifEncoder<SharedWriter>>,
        /// Frame delay.
        delay_ms: u32,
        /// Frames written.
        frames: usize,
    },
}

/// The folder of a PNG sequence. One this writer created and never wrote a
/// frame into (the run failed first) is removed when the writer is dropped.
struct PngDir {
    dir: PathBuf,
    created: bool,
    written: usize,
}

impl Drop for PngDir {
    fn drop(&mut self) {
        if self.created && self.written == 0 {
            // Only an empty folder is removed; anything else in it stays.
            let _ = std::fs::remove_dir(&self.dir);
        }
    }
}

impl std::fmt::Debug for FrameWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match &self.0 {
            Kind::Pngs(_) => "Pngs",
            Kind::Mp4 { .. } => "Mp4",
            Kind::Gif { .. } => "Gif",
        };
        write!(f, "FrameWriter::{kind}({})", self.path().display())
    }
}

fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

impl FrameWriter {
    /// Where the frames go: the PNG folder, or the MP4 / GIF file.
    pub fn path(&self) -> &Path {
        match &self.0 {
            Kind::Pngs(p) => &p.dir,
            Kind::Mp4 { path, .. } | Kind::Gif { path, .. } => path,
        }
    }

    /// Starts writing annotated frames to `path`.
    pub fn create(path: &Path, opts: FrameWriterOptions) -> Result<Self, FrameWriterError> {
        let fail = |e: &dyn std::fmt::Display| FrameWriterError {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        let (mp4, gif) = (has_extension(path, "mp4"), has_extension(path, "gif"));
        if !mp4 && !gif {
            let created = !path.is_dir();
            crate::files::create_dir_all(path).map_err(|e| fail(&e))?;
            return Ok(Self(Kind::Pngs(PngDir {
                dir: path.to_path_buf(),
                created,
                written: 0,
            })));
        }
        crate::files::create_parent_dir(path).map_err(|e| fail(&e))?;
        let file = BufWriter::new(AtomicFile::create(path).map_err(|e| fail(&e))?);
        if mp4 {
            return Ok(Self(Kind::Mp4 {
                path: path.to_path_buf(),
                writer: Box::new(Mp4VideoWriter::new(file, opts.fps)),
            }));
        }
        let file = Arc::new(Mutex::new(file));
        let mut encoder = GifEncoder::new_with_speed(
            SharedWriter(Arc::clone(&file)),
            opts.gif_speed.clamp(1, 30),
        );
        encoder.set_repeat(Repeat::Infinite).map_err(|e| fail(&e))?;
        Ok(Self(Kind::Gif {
            path: path.to_path_buf(),
            file,
            encoder: Some(encoder),
            delay_ms: (1000.0 / opts.fps.max(1e-3)).round().clamp(1.0, 65_535.0) as u32,
            frames: 0,
        }))
    }

    /// Adds one frame; `name` names its PNG in a folder (its stem is kept, the
    /// extension becomes `.png`).
    pub fn write(&mut self, img: FrameBuf, name: &Path) -> Result<(), FrameWriterError> {
        match &mut self.0 {
            Kind::Mp4 { writer, path } => {
                writer
                    .write(&img)
                    .map_err(|e: VideoError| FrameWriterError {
                        path: path.clone(),
                        reason: e.to_string(),
                    })
            }
            Kind::Pngs(pngs) => {
                // `seq.001.jpg` -> `seq.001.png` (not `seq.png`, which every
                // frame of such a folder would overwrite).
                let mut file = name.file_stem().unwrap_or_default().to_os_string();
                file.push(".png");
                let out = pngs.dir.join(file);
                let fail = |e: &dyn std::fmt::Display| FrameWriterError {
                    path: out.clone(),
                    reason: e.to_string(),
                };
                let mut png = Vec::new();
                img.into_rgb_image()
                    .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                    .map_err(|e| fail(&e))?;
                crate::files::write_atomic(&out, &png).map_err(|e| fail(&e))?;
                pngs.written += 1;
                Ok(())
            }
            Kind::Gif {
                encoder,
                path,
                delay_ms,
                frames,
                ..
            } => {
                let rgba = image::DynamicImage::ImageRgb8(img.into_rgb_image()).into_rgba8();
                let frame =
                    GifFrame::from_parts(rgba, 0, 0, Delay::from_numer_denom_ms(*delay_ms, 1));
                let enc = encoder.as_mut().expect("the encoder lives until finish");
                enc.encode_frame(frame).map_err(|e| FrameWriterError {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
                *frames += 1;
                Ok(())
            }
        }
    }

    /// Ends the output and puts it in place (an MP4 or GIF with no frame is not
    /// written).
    pub fn finish(self) -> Result<(), FrameWriterError> {
        let commit = |path: &Path, w: BufWriter<AtomicFile>| {
            w.into_inner()
                .map_err(|e| e.into_error())
                .and_then(AtomicFile::commit)
                .map_err(|e| FrameWriterError {
                    path: path.to_path_buf(),
                    reason: e.to_string(),
                })
        };
        match self.0 {
            Kind::Pngs(_) => Ok(()),
            Kind::Mp4 { path, writer } => {
                if writer.frames() == 0 {
                    return Ok(());
                }
                let out = writer.finish().map_err(|e| FrameWriterError {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
                commit(&path, out)
            }
            Kind::Gif {
                path,
                file,
                mut encoder,
                frames,
                ..
            } => {
                // Dropping the encoder writes the GIF trailer.
                drop(encoder.take());
                if frames == 0 {
                    return Ok(());
                }
                let w = Arc::try_unwrap(file)
                    .map_err(|_| FrameWriterError {
                        path: path.clone(),
                        reason: "the GIF encoder still holds the file".into(),
                    })?
                    .into_inner()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                commit(&path, w)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(k: u8) -> FrameBuf {
        let px = (0..32 * 16 * 3)
            .map(|i| (i as u8).wrapping_add(k))
            .collect();
        FrameBuf::from_raw(px, 32, 16).unwrap()
    }

    #[test]
    fn each_kind_writes_whole_files_and_nothing_when_empty() {
        let d = tempfile::tempdir().unwrap();
        for name in ["a.gif", "a.mp4", "pngs"] {
            let p = d.path().join(name);
            let mut w = FrameWriter::create(&p, FrameWriterOptions::default()).unwrap();
            for k in 0..3 {
                w.write(frame(k), Path::new(&format!("{k:06}.jpg")))
                    .unwrap();
            }
            w.finish().unwrap();
            assert!(p.exists(), "{name}");
        }
        let gif = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
            std::fs::File::open(d.path().join("a.gif")).unwrap(),
        ))
        .unwrap();
        use image::AnimationDecoder;
        assert_eq!(gif.into_frames().collect_frames().unwrap().len(), 3);
        assert!(d.path().join("pngs/000002.png").is_file());
        // An empty GIF or MP4 is not written, and no temporary stays.
        for name in ["e.gif", "e.mp4"] {
            let p = d.path().join(name);
            FrameWriter::create(&p, FrameWriterOptions::default())
                .unwrap()
                .finish()
                .unwrap();
            assert!(!p.exists(), "{name}");
        }
        let left: Vec<_> = ortrack_testing::dir_names(d.path())
            .into_iter()
            .filter(|n| n.contains("ortrack-tmp"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }

    #[test]
    fn a_png_folder_made_for_a_run_that_wrote_nothing_is_removed() {
        let d = tempfile::tempdir().unwrap();
        // Made by the writer, no frame: gone when the writer is dropped.
        let p = d.path().join("new");
        drop(FrameWriter::create(&p, FrameWriterOptions::default()).unwrap());
        assert!(!p.exists());
        // A folder that was there before stays, empty or not.
        let old = d.path().join("old");
        std::fs::create_dir(&old).unwrap();
        drop(FrameWriter::create(&old, FrameWriterOptions::default()).unwrap());
        assert!(old.is_dir());
        // One frame written: the folder and the frame stay.
        let mut w = FrameWriter::create(&p, FrameWriterOptions::default()).unwrap();
        w.write(frame(1), Path::new("000001.jpg")).unwrap();
        drop(w);
        assert_eq!(ortrack_testing::dir_names(&p), ["000001.png"]);
    }

    #[test]
    fn dotted_frame_names_keep_their_number_in_png_folders() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("pngs");
        let mut w = FrameWriter::create(&p, FrameWriterOptions::default()).unwrap();
        for k in 1..=3u8 {
            w.write(frame(k), Path::new(&format!("seq.00{k}.jpg")))
                .unwrap();
        }
        w.finish().unwrap();
        assert_eq!(
            ortrack_testing::dir_names(&p),
            ["seq.001.png", "seq.002.png", "seq.003.png"]
        );
    }

    #[test]
    fn an_mp4_of_frames_under_16_pixels_names_the_minimum() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("small.mp4");
        let mut w = FrameWriter::create(&p, FrameWriterOptions::default()).unwrap();
        let small = FrameBuf::from_raw(vec![0; 8 * 8 * 3], 8, 8).unwrap();
        let e = w.write(small, Path::new("1.png")).unwrap_err().to_string();
        assert!(
            e.contains("cannot encode a 8x8 frame: H.264 video needs frames of at least 16x16"),
            "{e}"
        );
        drop(w);
        assert!(ortrack_testing::dir_names(d.path()).is_empty());
    }
}
