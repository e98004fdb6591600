//! YUV4MPEG2 (`.y4m`, FFmpeg's `-f yuv4mpegpipe`): a text header line, then
//! `FRAME` lines each followed by the raw planes. 8-bit 4:2:0 only (`C420`,
//! `C420jpeg`, `C420paldv`, `C420mpeg2`, or no `C` tag); range from FFmpeg's
//! `XCOLORRANGE=FULL|LIMITED` extension (limited when absent). Y4M has no
//! matrix tag, so the matrix is BT.601, as FFmpeg assumes.

use std::io::{BufRead, ErrorKind, Read};

use super::colour::{ColourSpec, Range};
use super::VideoError;

/// The longest header or `FRAME` line accepted.
const MAX_LINE: usize = 4096;
/// The largest picture accepted (16384 x 16384).
const MAX_SIDE: usize = 16384;

/// The stream header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Y4mHeader {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Frame rate as `(numerator, denominator)`, if declared.
    pub frame_rate: Option<(u64, u64)>,
    /// Colour conversion.
    pub colour: ColourSpec,
}

/// Reads Y4M frames from any byte stream (a file, standard input).
pub struct Y4mReader<R: BufRead> {
    input: R,
    name: String,
    /// The header.
    pub header: Y4mHeader,
    line: Vec<u8>,
    frames: usize,
}

fn read_line<R: BufRead>(input: &mut R, line: &mut Vec<u8>) -> std::io::Result<bool> {
    line.clear();
    let n = input
        .by_ref()
        .take(MAX_LINE as u64)
        .read_until(b'\n', line)?;
    if n == 0 {
        return Ok(false);
    }
    if line.last() == Some(&b'\n') {
        line.pop();
    } else if n == MAX_LINE {
        return Err(std::io::Error::new(
            ErrorKind::InvalidData,
            format!("line longer than {MAX_LINE} bytes"),
        ));
    } else {
        return Err(std::io::Error::new(
            ErrorKind::UnexpectedEof,
            "line cut short",
        ));
    }
    Ok(true)
}

impl<R: BufRead> Y4mReader<R> {
    /// Reads the header. `name` ("standard input", a path) goes in errors.
    pub fn new(mut input: R, name: impl Into<String>) -> Result<Self, VideoError> {
        let name = name.into();
        let bad = |what: String| VideoError::Y4m {
            name: name.clone(),
            what,
        };
        let mut line = Vec::new();
        match read_line(&mut input, &mut line) {
            Ok(true) => {}
            Ok(false) => return Err(bad("empty stream (no YUV4MPEG2 header)".into())),
            Err(e) => return Err(bad(format!("reading the header: {e}"))),
        }
        let text = String::from_utf8_lossy(&line).into_owned();
        let mut tokens = text.split(' ');
        if tokens.next() != Some("YUV4MPEG2") {
            return Err(bad(format!(
                "not a Y4M stream: the first line is {:?}, expected it to start with YUV4MPEG2",
                truncate(&text)
            )));
        }
        let (mut width, mut height, mut frame_rate, mut range) = (None, None, None, Range::Limited);
        for t in tokens.filter(|t| !t.is_empty()) {
            // The tag is the first character, which need not be one byte (the
            // header may hold any bytes; lossy decoding made them characters).
            let cut = t.chars().next().map_or(0, char::len_utf8);
            let (tag, value) = t.split_at(cut);
            match tag {
                "W" => width = value.parse::<usize>().ok(),
                "H" => height = value.parse::<usize>().ok(),
                "F" => {
                    frame_rate = value
                        .split_once(':')
                        .and_then(|(n, d)| Some((n.parse::<u64>().ok()?, d.parse::<u64>().ok()?)))
                        .filter(|&(n, d)| n > 0 && d > 0);
                }
                "I" if value != "p" && value != "?" => {
                    return Err(bad(format!(
                        "interlaced stream (I{value}); only progressive frames are supported"
                    )));
                }
                "C" if !matches!(value, "420" | "420jpeg" | "420paldv" | "420mpeg2") => {
                    return Err(bad(format!(
                        "colour space C{value}: only 8-bit 4:2:0 is supported; convert with `ffmpeg ... -pix_fmt yuv420p -f yuv4mpegpipe -`"
                    )));
                }
                "X" => match value {
                    "COLORRANGE=FULL" => range = Range::Full,
                    "COLORRANGE=LIMITED" => range = Range::Limited,
                    _ => {}
                },
                _ => {}
            }
        }
        let (Some(width), Some(height)) = (width, height) else {
            return Err(bad(
                "the header has no valid W (width) and H (height) tags".into()
            ));
        };
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(bad(format!(
                "frame size {width}x{height} is outside 1..={MAX_SIDE}"
            )));
        }
        Ok(Self {
            input,
            name,
            header: Y4mHeader {
                width,
                height,
                frame_rate,
                colour: ColourSpec {
                    range,
                    ..Default::default()
                },
            },
            line,
            frames: 0,
        })
    }

    /// Bytes of one frame's planes.
    pub fn frame_bytes(&self) -> usize {
        let (w, h) = (self.header.width, self.header.height);
        w * h + 2 * w.div_ceil(2) * h.div_ceil(2)
    }

    /// Reads the next frame's planes into `buf` (resized to
    /// [`Self::frame_bytes`]). `Ok(false)` at a clean end of stream; a stream
    /// that ends inside a frame is an error naming the frame.
    pub fn read_frame(&mut self, buf: &mut Vec<u8>) -> Result<bool, VideoError> {
        let i = self.frames;
        let bad = |what: String| VideoError::Y4m {
            name: self.name.clone(),
            what,
        };
        match read_line(&mut self.input, &mut self.line) {
            Ok(false) => return Ok(false),
            Ok(true) => {}
            Err(e) => return Err(bad(format!("frame {i}: reading its FRAME line: {e}"))),
        }
        // `FRAME`, alone or followed by a space and its parameters: not
        // `FRAMEX`, which is no frame header (a corrupt or misaligned stream).
        let line = self.line.as_slice();
        if line != b"FRAME" && !line.starts_with(b"FRAME ") {
            return Err(bad(format!(
                "frame {i}: expected a FRAME line (FRAME, then a newline or a space and \
                 its parameters), found {:?}",
                truncate(&String::from_utf8_lossy(line))
            )));
        }
        let n = self.frame_bytes();
        buf.resize(n, 0);
        let mut got = 0;
        while got < n {
            match self.input.read(&mut buf[got..]) {
                Ok(0) => {
                    return Err(bad(format!(
                        "the stream ends inside frame {i}: {got} of its {n} bytes are there"
                    )));
                }
                Ok(k) => got += k,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(bad(format!("frame {i}: {e}"))),
            }
        }
        self.frames += 1;
        Ok(true)
    }
}

fn truncate(s: &str) -> String {
    s.chars().take(60).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stream(header: &str, frames: usize, w: usize, h: usize) -> Vec<u8> {
        let mut s = format!("{header}\n").into_bytes();
        for f in 0..frames {
            s.extend_from_slice(b"FRAME\n");
            s.extend((0..w * h + 2 * w.div_ceil(2) * h.div_ceil(2)).map(|i| (i + f) as u8));
        }
        s
    }

    #[test]
    fn reads_header_and_frames() {
        let data = stream(
            "YUV4MPEG2 W5 H3 F30000:1001 Ip A1:1 C420jpeg XCOLORRANGE=FULL",
            2,
            5,
            3,
        );
        let mut r = Y4mReader::new(&data[..], "test").unwrap();
        assert_eq!((r.header.width, r.header.height), (5, 3));
        assert_eq!(r.header.frame_rate, Some((30000, 1001)));
        assert_eq!(r.header.colour.range, Range::Full);
        assert_eq!(r.frame_bytes(), 15 + 2 * 6);
        let mut buf = Vec::new();
        assert!(r.read_frame(&mut buf).unwrap());
        assert_eq!(buf[..3], [0, 1, 2]);
        assert!(r.read_frame(&mut buf).unwrap());
        assert_eq!(buf[..3], [1, 2, 3]);
        assert!(!r.read_frame(&mut buf).unwrap());
    }

    #[test]
    fn bad_streams_are_clear_errors() {
        let e = |data: &[u8]| -> String {
            match Y4mReader::new(data, "in.y4m") {
                Err(e) => e.to_string(),
                Ok(mut r) => {
                    let mut buf = Vec::new();
                    loop {
                        match r.read_frame(&mut buf) {
                            Ok(true) => {}
                            Ok(false) => return "no error".into(),
                            Err(e) => return e.to_string(),
                        }
                    }
                }
            }
        };
        let mut cut = stream("YUV4MPEG2 W4 H4", 2, 4, 4);
        cut.truncate(cut.len() - 5);
        let msg = e(&cut);
        assert!(
            msg.contains("in.y4m")
                && msg.contains("inside frame 1")
                && msg.contains("19 of its 24"),
            "{msg}"
        );
        assert!(e(b"").contains("empty stream"));
        assert!(e(b"P6 640 480\n").contains("not a Y4M"));
        assert!(e(b"YUV4MPEG2 W4\n").contains("W (width) and H"));
        assert!(e(b"YUV4MPEG2 W4 H4 C444\n").contains("C444"));
        assert!(e(b"YUV4MPEG2 W4 H4 C420p10\n").contains("4:2:0"));
        assert!(e(b"YUV4MPEG2 W4 H4 It\n").contains("interlaced"));
        assert!(e(b"YUV4MPEG2 W0 H4\n").contains("outside"));
        assert!(e(b"YUV4MPEG2 W4 H4\nGARBAGE\n").contains("expected a FRAME line"));
        // `FRAME` must end the word: FRAMEX is no frame header.
        let mut bad = stream("YUV4MPEG2 W4 H4", 2, 4, 4);
        let second = bad.len() - 24 - 1;
        bad.splice(second..second, *b"X");
        let msg = e(&bad);
        assert!(
            msg.contains("frame 1: expected a FRAME line") && msg.contains("\"FRAMEX\""),
            "{msg}"
        );
        assert!(e(b"YUV4MPEG2 W4 H4\nFRAMEX\n").contains("frame 0: expected a FRAME line"));
        // Frame parameters after a space are read past.
        let mut params = b"YUV4MPEG2 W4 H4\nFRAME Ixyz XFOO=1\n".to_vec();
        params.extend([0u8; 24]);
        assert_eq!(e(&params), "no error");
        assert!(e(b"YUV4MPEG2 W4 H4").contains("cut short"));
        // A tag whose first byte is not ASCII (found by the fuzz suite: it
        // panicked slicing inside a character).
        assert!(e(b"YUV4MPEG2 W8 \x8d6 F25:1\n").contains("W (width) and H"));
    }
}
