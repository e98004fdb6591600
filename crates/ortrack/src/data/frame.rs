//! Video frames: a borrowed view of an RGB8 buffer ([`Frame`]) and an owned
//! image ([`FrameBuf`]) loaded from PNG or JPEG.
//!
//! The tracker reads frames only through [`Frame`], so a caller that already
//! holds decoded pixels (a video decoder, a camera driver) passes them without
//! a copy: any row stride is accepted as long as each row holds `width` packed
//! RGB pixels.
//!
//! Colour order is RGB, as the reference reads frames (`cv2.imread` followed by
//! `cvtColor(BGR2RGB)`). PNG decoding is lossless and therefore identical to
//! OpenCV's; JPEG decoders may differ from OpenCV's libjpeg by a level here and
//! there (IDCT and chroma upsampling are implementation details), so
//! bit-exact parity with the reference is only defined on PNG frames.

use std::path::{Path, PathBuf};

/// A borrowed RGB8 image: `height` rows of `width` packed `[r, g, b]` pixels,
/// row `y` starting at byte `y * stride`.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

/// Why a buffer cannot be viewed as a frame, or an image cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// Width or height is zero.
    #[error("frame of {width}x{height} pixels is empty")]
    Empty {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
    },
    /// The stride is shorter than one row of pixels.
    #[error("row stride {stride} bytes is shorter than a row of {width} RGB pixels ({} bytes)", width * 3)]
    Stride {
        /// Bytes from one row to the next.
        stride: usize,
        /// Width in pixels.
        width: usize,
    },
    /// The buffer is too short for the given geometry.
    #[error("buffer of {got} bytes is too short for {width}x{height} RGB pixels with stride {stride} (needs {needed})")]
    BufferTooShort {
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        needed: usize,
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Bytes from one row to the next.
        stride: usize,
    },
    /// The file could not be read or decoded.
    #[error("cannot read image {path}: {source}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// What the decoder said.
        source: image::ImageError,
    },
}

impl<'a> Frame<'a> {
    /// Views `data` as a `width x height` RGB8 image whose rows start every
    /// `stride` bytes (`stride >= 3 * width`; the last row needs only
    /// `3 * width` bytes).
    pub fn new(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, FrameError> {
        if width == 0 || height == 0 {
            return Err(FrameError::Empty { width, height });
        }
        let row = width
            .checked_mul(3)
            .ok_or(FrameError::Stride { stride, width })?;
        if stride < row {
            return Err(FrameError::Stride { stride, width });
        }
        let needed = stride
            .checked_mul(height - 1)
            .and_then(|n| n.checked_add(row))
            .unwrap_or(usize::MAX);
        if data.len() < needed {
            return Err(FrameError::BufferTooShort {
                got: data.len(),
                needed,
                width,
                height,
                stride,
            });
        }
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// Views a tightly packed buffer (`stride = 3 * width`).
    pub fn packed(data: &'a [u8], width: usize, height: usize) -> Result<Self, FrameError> {
        Self::new(data, width, height, width.saturating_mul(3))
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Bytes from the start of one row to the start of the next.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Row `y` as `3 * width` bytes. Panics if `y >= height` (an indexing bug,
    /// not a user-input condition).
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        assert!(
            y < self.height,
            "row {y} of a frame with {} rows",
            self.height
        );
        let start = y * self.stride;
        &self.data[start..start + 3 * self.width]
    }

    /// The `[r, g, b]` value at column `x`, row `y`.
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let r = self.row(y);
        [r[3 * x], r[3 * x + 1], r[3 * x + 2]]
    }

    /// A packed owned copy.
    pub fn to_owned(&self) -> FrameBuf {
        let mut data = Vec::with_capacity(3 * self.width * self.height);
        for y in 0..self.height {
            data.extend_from_slice(self.row(y));
        }
        FrameBuf {
            data,
            width: self.width,
            height: self.height,
        }
    }
}

/// An owned, tightly packed RGB8 image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameBuf {
    data: Vec<u8>,
    width: usize,
    height: usize,
}

impl FrameBuf {
    /// Wraps packed RGB8 pixels (`data.len() == 3 * width * height`).
    pub fn from_raw(data: Vec<u8>, width: usize, height: usize) -> Result<Self, FrameError> {
        Frame::packed(&data, width, height)?;
        let needed = 3 * width * height;
        if data.len() != needed {
            return Err(FrameError::BufferTooShort {
                got: data.len(),
                needed,
                width,
                height,
                stride: 3 * width,
            });
        }
        Ok(Self {
            data,
            width,
            height,
        })
    }

    /// A `width x height` image filled with one colour.
    pub fn filled(width: usize, height: usize, rgb: [u8; 3]) -> Result<Self, FrameError> {
        let data = rgb
            .iter()
            .copied()
            .cycle()
            .take(3 * width * height)
            .collect();
        Self::from_raw(data, width, height)
    }

    /// Decodes a PNG or JPEG file (any colour type; converted to RGB8).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, FrameError> {
        let path = path.as_ref();
        let decoded = image::ImageReader::open(path)
            .map_err(|e| FrameError::Decode {
                path: path.to_path_buf(),
                source: image::ImageError::IoError(e),
            })?
            .with_guessed_format()
            .map_err(|e| FrameError::Decode {
                path: path.to_path_buf(),
                source: image::ImageError::IoError(e),
            })?
            .decode()
            .map_err(|e| FrameError::Decode {
                path: path.to_path_buf(),
                source: e,
            })?;
        Ok(Self::from(decoded.into_rgb8()))
    }

    /// The borrowed view the tracker takes.
    pub fn view(&self) -> Frame<'_> {
        Frame {
            data: &self.data,
            width: self.width,
            height: self.height,
            stride: 3 * self.width,
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The packed pixels, row-major `[r, g, b]`.
    pub fn as_raw(&self) -> &[u8] {
        &self.data
    }

    /// The packed pixels, mutable (for drawing).
    pub fn as_raw_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Converts to an `image` crate buffer (for encoding).
    pub fn into_rgb_image(self) -> image::RgbImage {
        image::RgbImage::from_raw(self.width as u32, self.height as u32, self.data)
            .expect("FrameBuf holds exactly width * height * 3 bytes")
    }
}

impl From<image::RgbImage> for FrameBuf {
    fn from(img: image::RgbImage) -> Self {
        let (w, h) = img.dimensions();
        Self {
            data: img.into_raw(),
            width: w as usize,
            height: h as usize,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_view_reads_the_right_pixels() {
        // 2x2 image with 2 bytes of row padding.
        let data = [1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12];
        let f = Frame::new(&data, 2, 2, 8).unwrap();
        assert_eq!(f.pixel(1, 0), [4, 5, 6]);
        assert_eq!(f.pixel(0, 1), [7, 8, 9]);
        assert_eq!(f.row(1), &[7, 8, 9, 10, 11, 12]);
        assert_eq!(
            f.to_owned().as_raw(),
            &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
        );
    }

    #[test]
    fn bad_geometry_is_an_error() {
        let data = [0u8; 11];
        assert!(matches!(
            Frame::new(&data, 2, 2, 6),
            Err(FrameError::BufferTooShort { needed: 12, .. })
        ));
        assert!(matches!(
            Frame::new(&data, 2, 1, 5),
            Err(FrameError::Stride { .. })
        ));
        assert!(matches!(
            Frame::new(&data, 0, 1, 0),
            Err(FrameError::Empty { .. })
        ));
        assert!(FrameBuf::from_raw(vec![0; 13], 2, 2).is_err());
    }

    #[test]
    fn png_round_trip_and_decode_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let img = FrameBuf::from_raw((0..24).collect(), 4, 2).unwrap();
        let p = dir.path().join("a.png");
        img.clone().into_rgb_image().save(&p).unwrap();
        assert_eq!(FrameBuf::load(&p).unwrap(), img);

        let bad = dir.path().join("b.png");
        std::fs::write(&bad, b"not a png").unwrap();
        let e = FrameBuf::load(&bad).unwrap_err().to_string();
        assert!(e.contains("b.png"), "{e}");
        let e = FrameBuf::load(dir.path().join("missing.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.png"), "{e}");
    }
}
