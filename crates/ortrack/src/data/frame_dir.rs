//! A sequence stored as a directory of image files (`000001.jpg`, `img00042.png`, ...),
//! ordered by the number in each file name.

use std::path::{Path, PathBuf};

use super::frame::{FrameBuf, FrameError};

/// Image file extensions a frames directory may hold (case-insensitive).
pub const FRAME_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// The frames of a directory, in the order of the number in their names.
#[derive(Debug, Clone)]
pub struct FrameDir {
    dir: PathBuf,
    files: Vec<PathBuf>,
}

/// Why a frames directory cannot be listed.
#[derive(Debug, thiserror::Error)]
pub enum FrameDirError {
    /// The directory cannot be read.
    #[error("cannot list frames directory {dir}: {source}")]
    Io {
        /// The directory.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// No PNG/JPEG file in the directory.
    #[error("no .png/.jpg/.jpeg frames in {0}")]
    NoFrames(PathBuf),
    /// An image file whose name has no number, so its place is unknown.
    #[error(
        "frame file {0} has no number in its name, so its position in the sequence is unknown"
    )]
    NoNumber(PathBuf),
    /// Two image files carry the same number.
    #[error("frame files {0} and {1} carry the same number")]
    DuplicateNumber(PathBuf, PathBuf),
}

/// The last run of ASCII digits in `stem`, leading zeros stripped ("0" for all zeros).
fn frame_number(stem: &str) -> Option<&str> {
    let bytes = stem.as_bytes();
    let end = bytes.iter().rposition(|b| b.is_ascii_digit())? + 1;
    let start = bytes[..end]
        .iter()
        .rposition(|b| !b.is_ascii_digit())
        .map_or(0, |i| i + 1);
    let digits = &stem[start..end];
    let trimmed = digits.trim_start_matches('0');
    Some(if trimmed.is_empty() { "0" } else { trimmed })
}

/// Orders decimal digit strings without leading zeros numerically (any length).
fn cmp_numbers(a: &str, b: &str) -> std::cmp::Ordering {
    a.len().cmp(&b.len()).then_with(|| a.cmp(b))
}

/// Orders frame files by the last number in each file name (`9.jpg` before
/// `10.jpg`, whatever the zero padding): the one ordering rule of frames
/// folders, used by [`FrameDir::open`] and the benchmark readers. A file whose
/// name has no number, or two with the same number, is an error (the order
/// would be a guess).
pub fn order_by_number(files: Vec<PathBuf>) -> Result<Vec<PathBuf>, FrameDirError> {
    let mut numbered = Vec::with_capacity(files.len());
    for path in files {
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let number = frame_number(&stem)
            .ok_or_else(|| FrameDirError::NoNumber(path.clone()))?
            .to_string();
        numbered.push((number, path));
    }
    numbered.sort_by(|a, b| cmp_numbers(&a.0, &b.0).then_with(|| a.1.cmp(&b.1)));
    for w in numbered.windows(2) {
        if w[0].0 == w[1].0 {
            return Err(FrameDirError::DuplicateNumber(
                w[0].1.clone(),
                w[1].1.clone(),
            ));
        }
    }
    Ok(numbered.into_iter().map(|(_, p)| p).collect())
}

impl FrameDir {
    /// Lists the PNG/JPEG files of `dir`, ordered by the last number in each
    /// file name. Other files are ignored; an image file without a number, or
    /// two with the same number, is an error (the order would be a guess).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, FrameDirError> {
        let dir = dir.as_ref().to_path_buf();
        let io = |source| FrameDirError::Io {
            dir: dir.clone(),
            source,
        };
        let mut images = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(io)? {
            let path = entry.map_err(io)?.path();
            let is_image = path
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| FRAME_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)));
            if is_image && !path.is_dir() {
                images.push(path);
            }
        }
        if images.is_empty() {
            return Err(FrameDirError::NoFrames(dir));
        }
        let files = order_by_number(images)?;
        Ok(Self { dir, files })
    }

    /// Frames listed elsewhere (a benchmark's sequence table), in the order
    /// given; [`Self::dir`] is the first file's folder. The files are not
    /// checked here: one that is missing fails when it is loaded.
    pub fn from_files(files: Vec<PathBuf>) -> Self {
        let dir = files
            .first()
            .and_then(|f| f.parent())
            .map(Path::to_path_buf)
            .unwrap_or_default();
        Self { dir, files }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The frame files in sequence order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether there are no frames (never true for a directory [`Self::open`]ed).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// Decodes frame `index` (0-based).
    pub fn load(&self, index: usize) -> Result<FrameBuf, FrameError> {
        FrameBuf::load(&self.files[index])
    }

    /// Decodes the frames in order, lazily.
    pub fn iter(&self) -> impl Iterator<Item = Result<FrameBuf, FrameError>> + '_ {
        self.files.iter().map(FrameBuf::load)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_the_last_digit_run() {
        assert_eq!(frame_number("000123"), Some("123"));
        assert_eq!(frame_number("img0042"), Some("42"));
        assert_eq!(frame_number("v2_frame_0010"), Some("10"));
        assert_eq!(frame_number("0000"), Some("0"));
        assert_eq!(frame_number("frame"), None);
        assert!(cmp_numbers("9", "10").is_lt());
        assert!(cmp_numbers("123456789012345678901234", "99").is_gt());
    }

    #[test]
    fn files_are_ordered_numerically_and_ambiguity_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        for name in ["f10.png", "f9.jpg", "f100.JPEG", "notes.txt"] {
            std::fs::write(d.path().join(name), b"x").unwrap();
        }
        let fd = FrameDir::open(d.path()).unwrap();
        let names: Vec<_> = fd
            .files()
            .iter()
            .map(|p| p.file_name().unwrap().to_str().unwrap().to_string())
            .collect();
        assert_eq!(names, ["f9.jpg", "f10.png", "f100.JPEG"]);

        std::fs::write(d.path().join("f009.png"), b"x").unwrap();
        assert!(matches!(
            FrameDir::open(d.path()),
            Err(FrameDirError::DuplicateNumber(..))
        ));
        std::fs::remove_file(d.path().join("f009.png")).unwrap();
        std::fs::write(d.path().join("cover.png"), b"x").unwrap();
        assert!(matches!(
            FrameDir::open(d.path()),
            Err(FrameDirError::NoNumber(..))
        ));

        let empty = tempfile::tempdir().unwrap();
        assert!(matches!(
            FrameDir::open(empty.path()),
            Err(FrameDirError::NoFrames(..))
        ));
        assert!(matches!(
            FrameDir::open(empty.path().join("nope")),
            Err(FrameDirError::Io { .. })
        ));
    }
}
