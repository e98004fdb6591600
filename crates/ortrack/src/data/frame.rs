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
    /// The image is larger than ortrack decodes ([`MAX_FRAME_PIXELS`]).
    #[error(
        "image {path} is {width}x{height} pixels: larger than the {} pixels ortrack decodes",
        MAX_FRAME_PIXELS
    )]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
    },
    /// A JPEG file is truncated or corrupt.
    #[error("corrupt JPEG frame {path}: {why}")]
    CorruptJpeg {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
}

/// The most pixels a frame may have (16.7 Mpx, e.g. 5472 x 3064; 4K UHD is
/// 8.3 Mpx): the size in an image header decides how much memory the decoder
/// reserves, so a forged header must not reserve gigabytes.
pub const MAX_FRAME_PIXELS: usize = 1 << 24;

/// Whether `bytes` end with a JPEG end-of-image marker (`FF D9`), allowing
/// the zero padding some cameras append.
fn has_jpeg_eoi(bytes: &[u8]) -> bool {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    bytes[..end].ends_with(&[0xFF, 0xD9])
}

/// Decodes a JPEG strictly: a missing end-of-image marker, data that ends
/// inside the entropy-coded segment, or a corrupt Huffman stream is an error
/// (the lenient default fills the rest of the image with grey or garbage).
fn decode_jpeg_strict(bytes: &[u8], path: &Path) -> Result<FrameBuf, FrameError> {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let corrupt = |why: String| FrameError::CorruptJpeg {
        path: path.to_path_buf(),
        why,
    };
    if !has_jpeg_eoi(bytes) {
        return Err(corrupt(format!(
            "no end-of-image marker after {} bytes (the file is cut short)",
            bytes.len()
        )));
    }
    let options = DecoderOptions::default()
        .set_strict_mode(true)
        .set_max_width(1 << 16)
        .set_max_height(1 << 16)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    dec.decode_headers().map_err(|e| corrupt(e.to_string()))?;
    if let Some((width, height)) = dec.dimensions() {
        if width.saturating_mul(height) > MAX_FRAME_PIXELS {
            return Err(FrameError::TooLarge {
                path: path.to_path_buf(),
                width,
                height,
            });
        }
    }
    let pixels = dec.decode().map_err(|e| corrupt(e.to_string()))?;
    let (w, h) = dec
        .dimensions()
        .ok_or_else(|| corrupt("no image size after decoding".into()))?;
    FrameBuf::from_raw(pixels, w, h).map_err(|e| corrupt(e.to_string()))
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
    ///
    /// JPEG frames are decoded strictly ([`FrameError::CorruptJpeg`] for a
    /// truncated or bit-flipped file); PNG's checksums catch corruption there.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, FrameError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| FrameError::Decode {
            path: path.to_path_buf(),
            source: image::ImageError::IoError(e),
        })?;
        Self::decode(&bytes, path)
    }

    /// Decodes PNG or JPEG bytes (see [`FrameBuf::load`]); `path` names the
    /// source in errors.
    pub fn decode(bytes: &[u8], path: &Path) -> Result<Self, FrameError> {
        if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
            return decode_jpeg_strict(bytes, path);
        }
        let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| FrameError::Decode {
                path: path.to_path_buf(),
                source: image::ImageError::IoError(e),
            })?;
        // The decoder reserves what the header declares: cap it at
        // MAX_FRAME_PIXELS RGBA pixels (16-bit samples count double).
        let mut limits = image::Limits::default();
        limits.max_alloc = Some(4 * MAX_FRAME_PIXELS as u64);
        reader.limits(limits);
        let decoded = reader.decode().map_err(|e| FrameError::Decode {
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

    fn jpeg_bytes() -> Vec<u8> {
        let (w, h) = (64u16, 48u16);
        let px: Vec<u8> = (0..w as usize * h as usize * 3)
            .map(|i| ((i * 37) % 251) as u8)
            .collect();
        let mut out = Vec::new();
        jpeg_encoder::Encoder::new(&mut out, 90)
            .encode(&px, w, h, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        out
    }

    #[test]
    fn whole_jpegs_decode_like_the_image_crate() {
        let bytes = jpeg_bytes();
        let ours = FrameBuf::decode(&bytes, Path::new("a.jpg")).unwrap();
        let theirs = image::load_from_memory(&bytes).unwrap().into_rgb8();
        assert_eq!(ours, FrameBuf::from(theirs));
        // Zero padding after the end-of-image marker is accepted.
        let mut padded = bytes.clone();
        padded.extend([0u8; 16]);
        assert_eq!(FrameBuf::decode(&padded, Path::new("a.jpg")).unwrap(), ours);
    }

    #[test]
    fn truncated_and_bit_flipped_jpegs_are_errors_naming_the_frame() {
        let bytes = jpeg_bytes();
        for cut in [bytes.len() - 2, bytes.len() / 2, 200, 3] {
            let e = FrameBuf::decode(&bytes[..cut], Path::new("f/000042.jpg")).unwrap_err();
            let e = e.to_string();
            assert!(
                e.starts_with("corrupt JPEG frame f/000042.jpg:"),
                "cut {cut}: {e}"
            );
        }
        // The lenient decoder the image crate uses accepts this cut silently.
        assert!(image::load_from_memory(&bytes[..bytes.len() / 2]).is_ok());
        // Flipped bits in the entropy-coded data, the end marker kept.
        let sos = bytes.windows(2).rposition(|w| w == [0xFF, 0xDA]).unwrap();
        let mut refused = 0;
        for k in 0..32 {
            let mut b = bytes.clone();
            let i = sos + 20 + k * (b.len() - sos - 24) / 32;
            b[i] ^= 0xFF;
            b[i + 1] = 0xFF; // a marker-looking byte pair inside the scan
            if FrameBuf::decode(&b, Path::new("x.jpg")).is_err() {
                refused += 1;
            }
        }
        assert!(
            refused >= 16,
            "only {refused} of 32 corrupted scans refused"
        );
    }

    #[test]
    fn a_forged_huge_size_is_refused_before_decoding() {
        let mut bytes = jpeg_bytes();
        // The frame header (SOF0): FF C0, length, precision, height, width.
        let sof = bytes.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
        bytes[sof + 5..sof + 9].copy_from_slice(&[0xFF, 0xF0, 0xFF, 0xF0]);
        let e = FrameBuf::decode(&bytes, Path::new("big.jpg")).unwrap_err();
        assert!(
            matches!(
                e,
                FrameError::TooLarge {
                    width: 65520,
                    height: 65520,
                    ..
                }
            ),
            "{e}"
        );
    }
}
