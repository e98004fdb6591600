//! The ISO base media file format (MP4, MOV) as far as an H.264 video track
//! needs it: find the first video track, read its `avcC` configuration and
//! sample table, and hand out one sample (access unit) at a time; and write
//! such a file.
//!
//! The reader loads only the `moov` box (a few kilobytes to megabytes; it may
//! come before or after the media data) and then reads each sample from the
//! file when asked. Every count and size read from the file is checked against
//! the box that holds it before anything is allocated, so a hostile file gives
//! an error, never a huge allocation or a panic. Fragmented MP4 (`moof`) and
//! edit lists are not interpreted: presentation times are the composition
//! times of the samples, relative to the first one shown.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::VideoError;

/// The largest `moov` box read into memory (a two-hour 60 fps track's sample
/// table is about 10 MB).
const MAX_MOOV: u64 = 256 << 20;

/// One child box, `(type, body)`, or why it cannot be read.
type BoxItem<'a> = Result<([u8; 4], &'a [u8]), &'static str>;

/// A box-level reader over an in-memory buffer.
struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(data: &'a [u8]) -> Self {
        Self { data, pos: 0 }
    }
    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
    fn bytes(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.remaining() < n {
            return None;
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Some(s)
    }
    fn u8(&mut self) -> Option<u8> {
        self.bytes(1).map(|b| b[0])
    }
    fn u16(&mut self) -> Option<u16> {
        self.bytes(2).map(|b| u16::from_be_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Option<u32> {
        self.bytes(4)
            .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Option<u64> {
        self.bytes(8)
            .map(|b| u64::from_be_bytes(b.try_into().expect("8 bytes")))
    }
    /// The next child box: `(type, body)`.
    fn next_box(&mut self) -> Option<BoxItem<'a>> {
        if self.remaining() == 0 {
            return None;
        }
        Some((|| {
            let start = self.pos;
            let size = self.u32().ok_or("box header cut short")? as u64;
            let kind: [u8; 4] = self
                .bytes(4)
                .ok_or("box header cut short")?
                .try_into()
                .expect("4");
            let size = match size {
                0 => (self.data.len() - start) as u64,
                1 => self.u64().ok_or("box header cut short")?,
                s => s,
            };
            let header = (self.pos - start) as u64;
            if size < header || size - header > self.remaining() as u64 {
                return Err("box size runs past its parent");
            }
            let body = self.bytes((size - header) as usize).expect("checked");
            Ok((kind, body))
        })())
    }
}

/// Finds the first child box of `kind` in `data`.
fn child<'a>(data: &'a [u8], kind: &[u8; 4]) -> Result<Option<&'a [u8]>, &'static str> {
    let mut c = Cursor::new(data);
    while let Some(b) = c.next_box() {
        let (k, body) = b?;
        if &k == kind {
            return Ok(Some(body));
        }
    }
    Ok(None)
}

/// A human name for a sample entry's four-character code.
pub fn codec_name(fourcc: &[u8; 4]) -> String {
    match fourcc {
        b"avc1" | b"avc3" => "H.264 (AVC)".into(),
        b"hvc1" | b"hev1" => "HEVC (H.265)".into(),
        b"vp09" => "VP9".into(),
        b"vp08" => "VP8".into(),
        b"av01" => "AV1".into(),
        b"mp4v" => "MPEG-4 Part 2".into(),
        b"apch" | b"apcn" | b"apcs" | b"apco" | b"ap4h" => "Apple ProRes".into(),
        b"jpeg" | b"mjpa" => "Motion JPEG".into(),
        other => format!("'{}'", String::from_utf8_lossy(other)),
    }
}

/// One sample (access unit) of the track.
#[derive(Debug, Clone, Copy)]
struct Sample {
    offset: u64,
    size: u32,
}

/// The H.264 video track of an MP4/MOV file, read sample by sample.
#[derive(Debug)]
pub struct Mp4Reader {
    path: PathBuf,
    file: File,
    file_len: u64,
    /// Coded width and height from the sample entry.
    pub width: u32,
    /// See `width`.
    pub height: u32,
    /// Units per second of the sample times.
    pub timescale: u32,
    /// Bytes of each NAL unit's length prefix (1, 2 or 4).
    pub nal_length_size: usize,
    /// Sequence parameter sets from `avcC`.
    pub sps: Vec<Vec<u8>>,
    /// Picture parameter sets from `avcC`.
    pub pps: Vec<Vec<u8>>,
    samples: Vec<Sample>,
    /// Presentation times in seconds, in presentation order, relative to the
    /// first frame shown.
    pub presentation_times: Vec<f64>,
    next: usize,
}

impl Mp4Reader {
    /// Opens `path` and reads its first video track's header. Errors name
    /// the file and what is missing or wrong; a video track in a codec other
    /// than H.264 is [`VideoError::Codec`].
    pub fn open(path: &Path) -> Result<Self, VideoError> {
        let io = |source| VideoError::Io {
            path: path.to_path_buf(),
            source,
        };
        let bad = |what: String| VideoError::Container {
            path: path.to_path_buf(),
            what,
        };
        let mut file = File::open(path).map_err(io)?;
        let file_len = file.metadata().map_err(io)?.len();
        // Scan the top-level boxes for moov (before or after mdat).
        let mut pos = 0u64;
        let mut moov = None;
        while pos < file_len {
            file.seek(SeekFrom::Start(pos)).map_err(io)?;
            let mut h = [0u8; 16];
            let avail = (file_len - pos).min(16) as usize;
            if avail < 8 {
                return Err(bad(format!(
                    "{} stray byte(s) at the end of the file (offset {pos})",
                    avail
                )));
            }
            file.read_exact(&mut h[..avail]).map_err(io)?;
            let size32 = u32::from_be_bytes(h[0..4].try_into().expect("4"));
            let kind: [u8; 4] = h[4..8].try_into().expect("4");
            if pos == 0
                && !matches!(
                    &kind,
                    b"ftyp" | b"moov" | b"mdat" | b"free" | b"wide" | b"skip"
                )
            {
                return Err(bad("not an MP4/MOV file (no ftyp box at the start)".into()));
            }
            let (size, header) = match size32 {
                0 => (file_len - pos, 8),
                1 if avail >= 16 => (u64::from_be_bytes(h[8..16].try_into().expect("8")), 16),
                1 => return Err(bad(format!("box header at offset {pos} cut short"))),
                s => (u64::from(s), 8),
            };
            if size < header {
                return Err(bad(format!(
                    "box '{}' at offset {pos} has size {size}",
                    String::from_utf8_lossy(&kind)
                )));
            }
            if &kind == b"moov" {
                if pos + size > file_len {
                    return Err(bad(format!(
                        "the file is truncated: its moov box (offset {pos}) needs {size} bytes, {} are there",
                        file_len - pos
                    )));
                }
                if size > MAX_MOOV {
                    return Err(bad(format!(
                        "moov box of {size} bytes is larger than {MAX_MOOV}"
                    )));
                }
                let mut body = vec![0u8; (size - header) as usize];
                file.seek(SeekFrom::Start(pos + header)).map_err(io)?;
                file.read_exact(&mut body).map_err(io)?;
                moov = Some(body);
                break;
            }
            pos = pos.saturating_add(size);
        }
        let moov = moov.ok_or_else(|| {
            bad("no moov box: the file is truncated (a recorder writes moov last, when it stops) or not an MP4/MOV".into())
        })?;
        Self::parse_moov(&moov, path, file, file_len)
    }

    fn parse_moov(moov: &[u8], path: &Path, file: File, file_len: u64) -> Result<Self, VideoError> {
        let bad = |what: &str| VideoError::Container {
            path: path.to_path_buf(),
            what: what.to_string(),
        };
        let mut handlers = Vec::new();
        let mut c = Cursor::new(moov);
        while let Some(b) = c.next_box() {
            let (kind, trak) = b.map_err(|e| bad(&format!("moov: {e}")))?;
            if &kind != b"trak" {
                continue;
            }
            let e = |e: &str| bad(&format!("trak: {e}"));
            let mdia = child(trak, b"mdia")
                .map_err(e)?
                .ok_or_else(|| e("no mdia box"))?;
            let hdlr = child(mdia, b"hdlr")
                .map_err(e)?
                .ok_or_else(|| e("no hdlr box"))?;
            let handler: [u8; 4] = hdlr
                .get(8..12)
                .ok_or_else(|| e("hdlr cut short"))?
                .try_into()
                .expect("4");
            if &handler != b"vide" {
                handlers.push(String::from_utf8_lossy(&handler).into_owned());
                continue;
            }
            return Self::parse_video_trak(mdia, path, file, file_len);
        }
        Err(VideoError::NoVideoTrack {
            path: path.to_path_buf(),
            tracks: if handlers.is_empty() {
                "none".into()
            } else {
                handlers.join(", ")
            },
        })
    }

    fn parse_video_trak(
        mdia: &[u8],
        path: &Path,
        file: File,
        file_len: u64,
    ) -> Result<Self, VideoError> {
        let bad = |what: String| VideoError::Container {
            path: path.to_path_buf(),
            what,
        };
        let need = |data: &[u8], kind: &[u8; 4]| -> Result<Vec<u8>, VideoError> {
            child(data, kind)
                .map_err(|e| bad(format!("{}: {e}", String::from_utf8_lossy(kind))))?
                .map(<[u8]>::to_vec)
                .ok_or_else(|| {
                    bad(format!(
                        "video track has no {} box",
                        String::from_utf8_lossy(kind)
                    ))
                })
        };
        let short = |kind: &str| bad(format!("{kind} box cut short"));
        let mdhd = need(mdia, b"mdhd")?;
        let mut c = Cursor::new(&mdhd);
        let version = c.u8().ok_or_else(|| short("mdhd"))?;
        let skip = if version == 1 { 3 + 16 } else { 3 + 8 };
        c.bytes(skip).ok_or_else(|| short("mdhd"))?;
        let timescale = c.u32().ok_or_else(|| short("mdhd"))?;
        if timescale == 0 {
            return Err(bad("mdhd timescale is 0".into()));
        }
        let minf = need(mdia, b"minf")?;
        let stbl = need(&minf, b"stbl")?;
        // Sample description: the first entry.
        let stsd = need(&stbl, b"stsd")?;
        let mut c = Cursor::new(stsd.get(8..).ok_or_else(|| short("stsd"))?);
        let (fourcc, entry) = match c.next_box() {
            Some(Ok(b)) => b,
            Some(Err(e)) => return Err(bad(format!("stsd: {e}"))),
            None => return Err(bad("stsd has no sample entry".into())),
        };
        if !matches!(&fourcc, b"avc1" | b"avc3") {
            return Err(VideoError::Codec {
                path: path.to_path_buf(),
                codec: codec_name(&fourcc),
            });
        }
        // VisualSampleEntry: 6 reserved + 2 index + 16 predefined, then width, height; 78 bytes before children.
        let width = entry
            .get(24..26)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .ok_or_else(|| short("avc1"))?;
        let height = entry
            .get(26..28)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .ok_or_else(|| short("avc1"))?;
        let avcc = child(entry.get(78..).ok_or_else(|| short("avc1"))?, b"avcC")
            .map_err(|e| bad(format!("avc1: {e}")))?
            .ok_or_else(|| bad("avc1 sample entry has no avcC box".into()))?;
        let mut a = Cursor::new(avcc);
        a.bytes(4).ok_or_else(|| short("avcC"))?;
        let nal_length_size = usize::from(a.u8().ok_or_else(|| short("avcC"))? & 3) + 1;
        if nal_length_size == 3 {
            return Err(bad("avcC declares 3-byte NAL lengths (not allowed)".into()));
        }
        let sets = |count: usize, a: &mut Cursor<'_>| -> Result<Vec<Vec<u8>>, VideoError> {
            (0..count)
                .map(|_| {
                    let n = a.u16().ok_or_else(|| short("avcC"))?;
                    a.bytes(usize::from(n))
                        .map(<[u8]>::to_vec)
                        .ok_or_else(|| short("avcC"))
                })
                .collect()
        };
        let nsps = usize::from(a.u8().ok_or_else(|| short("avcC"))? & 0x1f);
        let sps = sets(nsps, &mut a)?;
        let npps = usize::from(a.u8().ok_or_else(|| short("avcC"))?);
        let pps = sets(npps, &mut a)?;

        // Sample table.
        let table =
            |kind: &[u8; 4], entry: usize| -> Result<Option<(Vec<u8>, usize)>, VideoError> {
                let Some(b) = child(&stbl, kind).map_err(|e| bad(format!("stbl: {e}")))? else {
                    return Ok(None);
                };
                let name = String::from_utf8_lossy(kind).into_owned();
                let n = b
                    .get(4..8)
                    .map(|x| u32::from_be_bytes(x.try_into().expect("4")))
                    .ok_or_else(|| short(&name))? as usize;
                if (b.len() - 8) / entry.max(1) < n {
                    return Err(bad(format!(
                        "{name} declares {n} entries but holds {} bytes",
                        b.len() - 8
                    )));
                }
                Ok(Some((b[8..].to_vec(), n)))
            };
        let be32 = |d: &[u8], i: usize| u32::from_be_bytes(d[i..i + 4].try_into().expect("4"));
        // Sizes.
        let stsz = child(&stbl, b"stsz")
            .map_err(|e| bad(format!("stbl: {e}")))?
            .ok_or_else(|| bad("no stsz box".into()))?;
        let mut c = Cursor::new(stsz);
        c.bytes(4).ok_or_else(|| short("stsz"))?;
        let fixed = c.u32().ok_or_else(|| short("stsz"))?;
        let count = c.u32().ok_or_else(|| short("stsz"))? as usize;
        if fixed == 0 && c.remaining() / 4 < count {
            return Err(bad(format!(
                "stsz declares {count} samples but holds {} bytes",
                c.remaining()
            )));
        }
        if fixed != 0 && count as u64 > file_len {
            return Err(bad(format!(
                "stsz declares {count} samples, more than the file's bytes"
            )));
        }
        let sizes: Vec<u32> = if fixed != 0 {
            vec![fixed; count]
        } else {
            (0..count).map(|_| c.u32().expect("checked")).collect()
        };
        // Chunk offsets.
        let chunks: Vec<u64> = if let Some((d, n)) = table(b"stco", 4)? {
            (0..n).map(|i| u64::from(be32(&d, 4 * i))).collect()
        } else if let Some((d, n)) = table(b"co64", 8)? {
            (0..n)
                .map(|i| u64::from_be_bytes(d[8 * i..8 * i + 8].try_into().expect("8")))
                .collect()
        } else {
            return Err(bad("no stco/co64 box".into()));
        };
        let (stsc, nstsc) = table(b"stsc", 12)?.ok_or_else(|| bad("no stsc box".into()))?;
        let mut samples = Vec::with_capacity(count);
        for e in 0..nstsc {
            let first = be32(&stsc, 12 * e) as usize;
            let per = be32(&stsc, 12 * e + 4) as usize;
            let end = if e + 1 < nstsc {
                be32(&stsc, 12 * (e + 1)) as usize
            } else {
                chunks.len() + 1
            };
            if first == 0 || end < first || end > chunks.len() + 1 {
                return Err(bad(format!(
                    "stsc entry {e} names chunks {first}..{end} of {}",
                    chunks.len()
                )));
            }
            for &chunk in &chunks[first - 1..end - 1] {
                let mut off = chunk;
                for _ in 0..per {
                    if samples.len() == count {
                        break;
                    }
                    let size = sizes[samples.len()];
                    samples.push(Sample { offset: off, size });
                    off = off.saturating_add(u64::from(size));
                }
            }
        }
        if samples.len() != count {
            return Err(bad(format!(
                "the chunk table places {} of the {count} samples",
                samples.len()
            )));
        }
        // Decode times (stts) plus composition offsets (ctts).
        let (stts, nstts) = table(b"stts", 8)?.ok_or_else(|| bad("no stts box".into()))?;
        let mut pts = Vec::with_capacity(count);
        let mut dts = 0i64;
        'outer: for e in 0..nstts {
            let n = be32(&stts, 8 * e);
            let delta = i64::from(be32(&stts, 8 * e + 4));
            for _ in 0..n {
                if pts.len() == count {
                    break 'outer;
                }
                pts.push(dts);
                dts += delta;
            }
        }
        if pts.len() != count {
            return Err(bad(format!(
                "stts gives times to {} of the {count} samples",
                pts.len()
            )));
        }
        if let Some((ctts, nctts)) = table(b"ctts", 8)? {
            let mut i = 0;
            for e in 0..nctts {
                let n = be32(&ctts, 8 * e) as usize;
                // Version 0 offsets are unsigned, version 1 signed; both read as i32
                // (real files never need offsets of 2^31 units).
                let off = i64::from(be32(&ctts, 8 * e + 4) as i32);
                for p in pts.iter_mut().skip(i).take(n) {
                    *p += off;
                }
                i += n;
            }
        }
        pts.sort_unstable();
        let t0 = pts.first().copied().unwrap_or(0);
        let presentation_times = pts
            .iter()
            .map(|&p| (p - t0) as f64 / f64::from(timescale))
            .collect();
        Ok(Self {
            path: path.to_path_buf(),
            file,
            file_len,
            width: u32::from(width),
            height: u32::from(height),
            timescale,
            nal_length_size,
            sps,
            pps,
            samples,
            presentation_times,
            next: 0,
        })
    }

    /// Number of samples (frames) in the track.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether the track has no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The largest sample's size in bytes.
    pub fn max_sample_size(&self) -> usize {
        self.samples
            .iter()
            .map(|s| s.size as usize)
            .max()
            .unwrap_or(0)
    }

    /// Where sample `i` (decode order) lies in the file: `(offset, size)`.
    pub fn sample_range(&self, i: usize) -> Option<(u64, u32)> {
        self.samples.get(i).map(|s| (s.offset, s.size))
    }

    /// Reads the next sample, in decode order, into `buf` (replacing its
    /// contents). `Ok(false)` after the last one.
    pub fn read_sample(&mut self, buf: &mut Vec<u8>) -> Result<bool, VideoError> {
        let Some(&s) = self.samples.get(self.next) else {
            return Ok(false);
        };
        let i = self.next;
        let end = s.offset.saturating_add(u64::from(s.size));
        if end > self.file_len {
            return Err(VideoError::Container {
                path: self.path.clone(),
                what: format!(
                    "the file is truncated: sample {i} needs bytes {}..{end}, the file has {}",
                    s.offset, self.file_len
                ),
            });
        }
        buf.resize(s.size as usize, 0);
        let io = |source| VideoError::Io {
            path: self.path.clone(),
            source,
        };
        self.file.seek(SeekFrom::Start(s.offset)).map_err(io)?;
        self.file.read_exact(buf).map_err(io)?;
        self.next += 1;
        Ok(true)
    }
}

/// Writes one H.264 track as an MP4 file (`ftyp`, `mdat`, then `moov`):
/// samples go straight to the output, and the sample table is written when
/// [`Mp4Writer::finish`] is called.
pub struct Mp4Writer<W: Write + Seek> {
    out: W,
    width: u16,
    height: u16,
    timescale: u32,
    frame_duration: u32,
    sps: Option<Vec<u8>>,
    pps: Option<Vec<u8>>,
    sizes: Vec<u32>,
    sync: Vec<u32>,
    mdat_start: u64,
    pos: u64,
}

fn put_box(out: &mut Vec<u8>, kind: &[u8; 4], body: impl FnOnce(&mut Vec<u8>)) {
    let start = out.len();
    out.extend_from_slice(&[0, 0, 0, 0]);
    out.extend_from_slice(kind);
    body(out);
    let size = (out.len() - start) as u32;
    out[start..start + 4].copy_from_slice(&size.to_be_bytes());
}

fn put_full_box(
    out: &mut Vec<u8>,
    kind: &[u8; 4],
    version_flags: u32,
    body: impl FnOnce(&mut Vec<u8>),
) {
    put_box(out, kind, |o| {
        o.extend_from_slice(&version_flags.to_be_bytes());
        body(o);
    });
}

fn be(out: &mut Vec<u8>, words: &[u32]) {
    for w in words {
        out.extend_from_slice(&w.to_be_bytes());
    }
}

impl<W: Write + Seek> Mp4Writer<W> {
    /// Starts a file of `width x height` frames at `fps` frames per second
    /// (timescale: `fps * 1000` units, rounded).
    pub fn new(mut out: W, width: u16, height: u16, fps: f64) -> std::io::Result<Self> {
        let timescale = ((fps * 1000.0).round() as u32).max(1);
        let mut head = Vec::new();
        put_box(&mut head, b"ftyp", |o| {
            o.extend_from_slice(b"isom");
            be(o, &[0x200]);
            o.extend_from_slice(b"isomiso2avc1mp41");
        });
        out.write_all(&head)?;
        let mdat_start = head.len() as u64;
        // mdat with a 64-bit size, patched in finish().
        out.write_all(&1u32.to_be_bytes())?;
        out.write_all(b"mdat")?;
        out.write_all(&0u64.to_be_bytes())?;
        Ok(Self {
            out,
            width,
            height,
            timescale,
            frame_duration: 1000,
            sps: None,
            pps: None,
            sizes: Vec::new(),
            sync: Vec::new(),
            mdat_start,
            pos: mdat_start + 16,
        })
    }

    /// Appends one access unit given as Annex-B NAL units (start codes):
    /// SPS and PPS are kept for `avcC` (the first ones seen), every other NAL
    /// unit is written length-prefixed. `keyframe` marks a sync sample.
    pub fn write_annex_b(&mut self, annex_b: &[u8], keyframe: bool) -> std::io::Result<()> {
        let mut size = 0u32;
        for nal in split_annex_b(annex_b) {
            let Some(&h) = nal.first() else { continue };
            match h & 0x1f {
                7 => {
                    self.sps.get_or_insert_with(|| nal.to_vec());
                }
                8 => {
                    self.pps.get_or_insert_with(|| nal.to_vec());
                }
                _ => {
                    self.out.write_all(&(nal.len() as u32).to_be_bytes())?;
                    self.out.write_all(nal)?;
                    size += 4 + nal.len() as u32;
                }
            }
        }
        self.pos += u64::from(size);
        self.sizes.push(size);
        if keyframe {
            self.sync.push(self.sizes.len() as u32);
        }
        Ok(())
    }

    /// Writes the sample table and returns the output. Errors if no SPS/PPS
    /// was ever written.
    pub fn finish(mut self) -> std::io::Result<W> {
        let (Some(sps), Some(pps)) = (self.sps.take(), self.pps.take()) else {
            return Err(std::io::Error::other("no H.264 SPS/PPS was written"));
        };
        let n = self.sizes.len() as u32;
        let duration = n * self.frame_duration;
        let (w, h) = (u32::from(self.width), u32::from(self.height));
        let mut m = Vec::new();
        put_box(&mut m, b"moov", |o| {
            put_full_box(o, b"mvhd", 0, |o| {
                be(o, &[0, 0, self.timescale, duration, 0x0001_0000]);
                o.extend_from_slice(&[1, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
                be(
                    o,
                    &[0x0001_0000, 0, 0, 0, 0x0001_0000, 0, 0, 0, 0x4000_0000],
                );
                be(o, &[0; 6]);
                be(o, &[2]);
            });
            put_box(o, b"trak", |o| {
                put_full_box(o, b"tkhd", 3, |o| {
                    be(o, &[0, 0, 1, 0, duration, 0, 0, 0, 0]);
                    be(
                        o,
                        &[0x0001_0000, 0, 0, 0, 0x0001_0000, 0, 0, 0, 0x4000_0000],
                    );
                    be(o, &[w << 16, h << 16]);
                });
                put_box(o, b"mdia", |o| {
                    put_full_box(o, b"mdhd", 0, |o| {
                        be(o, &[0, 0, self.timescale, duration]);
                        o.extend_from_slice(&[0x55, 0xc4, 0, 0]); // language "und"
                    });
                    put_full_box(o, b"hdlr", 0, |o| {
                        be(o, &[0]);
                        o.extend_from_slice(b"vide");
                        be(o, &[0, 0, 0]);
                        o.extend_from_slice(b"ortrack\0");
                    });
                    put_box(o, b"minf", |o| {
                        put_full_box(o, b"vmhd", 1, |o| be(o, &[0, 0]));
                        put_box(o, b"dinf", |o| {
                            put_full_box(o, b"dref", 0, |o| {
                                be(o, &[1]);
                                put_full_box(o, b"url ", 1, |_| {});
                            });
                        });
                        put_box(o, b"stbl", |o| {
                            put_full_box(o, b"stsd", 0, |o| {
                                be(o, &[1]);
                                put_box(o, b"avc1", |o| {
                                    o.extend_from_slice(&[0; 6]);
                                    o.extend_from_slice(&1u16.to_be_bytes());
                                    o.extend_from_slice(&[0; 16]);
                                    o.extend_from_slice(&self.width.to_be_bytes());
                                    o.extend_from_slice(&self.height.to_be_bytes());
                                    be(o, &[0x0048_0000, 0x0048_0000, 0]);
                                    o.extend_from_slice(&1u16.to_be_bytes());
                                    o.extend_from_slice(&[0; 32]);
                                    o.extend_from_slice(&0x18u16.to_be_bytes());
                                    o.extend_from_slice(&0xffffu16.to_be_bytes());
                                    put_box(o, b"avcC", |o| {
                                        o.push(1);
                                        o.extend_from_slice(&sps[1..4.min(sps.len())]);
                                        o.resize(o.len() + 4usize.saturating_sub(sps.len()), 0);
                                        o.push(0xff); // 4-byte NAL lengths
                                        o.push(0xe1);
                                        o.extend_from_slice(&(sps.len() as u16).to_be_bytes());
                                        o.extend_from_slice(&sps);
                                        o.push(1);
                                        o.extend_from_slice(&(pps.len() as u16).to_be_bytes());
                                        o.extend_from_slice(&pps);
                                    });
                                });
                            });
                            put_full_box(o, b"stts", 0, |o| be(o, &[1, n, self.frame_duration]));
                            put_full_box(o, b"stss", 0, |o| {
                                be(o, &[self.sync.len() as u32]);
                                be(o, &self.sync);
                            });
                            put_full_box(o, b"stsc", 0, |o| be(o, &[1, 1, n.max(1), 1]));
                            put_full_box(o, b"stsz", 0, |o| {
                                be(o, &[0, n]);
                                be(o, &self.sizes);
                            });
                            put_full_box(o, b"co64", 0, |o| {
                                be(o, &[1]);
                                o.extend_from_slice(&(self.mdat_start + 16).to_be_bytes());
                            });
                        });
                    });
                });
            });
        });
        self.out.write_all(&m)?;
        let mdat_size = self.pos - self.mdat_start;
        self.out.seek(SeekFrom::Start(self.mdat_start + 8))?;
        self.out.write_all(&mdat_size.to_be_bytes())?;
        self.out.seek(SeekFrom::End(0))?;
        self.out.flush()?;
        Ok(self.out)
    }
}

/// The NAL units of an Annex-B byte stream (without their start codes).
pub fn split_annex_b(data: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= data.len() {
        if data[i] == 0 && data[i + 1] == 0 && data[i + 2] == 1 {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let ends: Vec<usize> = starts
        .iter()
        .skip(1)
        .map(|&s| {
            let mut e = s - 3;
            while e > 0 && data[e - 1] == 0 {
                e -= 1;
            }
            e
        })
        .chain(std::iter::once(data.len()))
        .collect();
    starts
        .into_iter()
        .zip(ends)
        .map(move |(s, e)| &data[s..e.max(s)])
}
