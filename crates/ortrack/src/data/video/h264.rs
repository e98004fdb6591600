//! H.264 bits the decoder does not expose: the colour description in the
//! sequence parameter set's VUI, and the conversion of length-prefixed
//! (MP4) NAL units to the Annex-B start-code form the decoder reads.

use super::colour::ColourSpec;

/// What the SPS says about the picture format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpsInfo {
    /// `profile_idc` (66 baseline, 77 main, 100 high, ...).
    pub profile_idc: u8,
    /// `chroma_format_idc` (1: 4:2:0).
    pub chroma_format_idc: u32,
    /// Luma bit depth.
    pub bit_depth: u32,
    /// The colour matrix and range from the VUI (FFmpeg's defaults when absent).
    pub colour: ColourSpec,
}

/// Reads bits MSB first from an RBSP (emulation prevention already removed).
struct Bits<'a> {
    data: &'a [u8],
    pos: usize,
}

impl Bits<'_> {
    fn bit(&mut self) -> Option<u32> {
        let byte = *self.data.get(self.pos / 8)?;
        let b = (byte >> (7 - self.pos % 8)) & 1;
        self.pos += 1;
        Some(u32::from(b))
    }
    fn bits(&mut self, n: u32) -> Option<u32> {
        (0..n).try_fold(0u32, |acc, _| Some((acc << 1) | self.bit()?))
    }
    fn ue(&mut self) -> Option<u32> {
        let mut zeros = 0;
        while self.bit()? == 0 {
            zeros += 1;
            if zeros > 31 {
                return None;
            }
        }
        Some(((1u64 << zeros) - 1 + u64::from(self.bits(zeros)?)) as u32)
    }
    fn se(&mut self) -> Option<i32> {
        let k = self.ue()?;
        Some(if k % 2 == 1 {
            k.div_ceil(2) as i32
        } else {
            -((k / 2) as i32)
        })
    }
}

/// Parses an SPS NAL unit (with its one-byte header). `None` if it is cut short.
pub fn parse_sps(nal: &[u8]) -> Option<SpsInfo> {
    let mut rbsp = Vec::with_capacity(nal.len());
    let mut zeros = 0;
    for &b in nal.get(1..)? {
        if zeros >= 2 && b == 3 {
            zeros = 0;
            continue;
        }
        zeros = if b == 0 { zeros + 1 } else { 0 };
        rbsp.push(b);
    }
    let mut r = Bits {
        data: &rbsp,
        pos: 0,
    };
    let profile_idc = r.bits(8)? as u8;
    r.bits(16)?; // constraint flags, level_idc
    r.ue()?; // seq_parameter_set_id
    let (mut chroma_format_idc, mut bit_depth) = (1, 8);
    if matches!(
        profile_idc,
        100 | 110 | 122 | 244 | 44 | 83 | 86 | 118 | 128 | 138 | 139 | 134 | 135
    ) {
        chroma_format_idc = r.ue()?;
        if chroma_format_idc == 3 {
            r.bit()?;
        }
        bit_depth = r.ue()? + 8;
        r.ue()?; // chroma bit depth
        r.bit()?; // qpprime_y_zero_transform_bypass_flag
        if r.bit()? == 1 {
            let lists = if chroma_format_idc == 3 { 12 } else { 8 };
            for i in 0..lists {
                if r.bit()? == 1 {
                    let size = if i < 6 { 16 } else { 64 };
                    let (mut last, mut next) = (8i32, 8i32);
                    for _ in 0..size {
                        if next != 0 {
                            next = (last + r.se()? + 256) % 256;
                        }
                        if next != 0 {
                            last = next;
                        }
                    }
                }
            }
        }
    }
    r.ue()?; // log2_max_frame_num_minus4
    match r.ue()? {
        0 => {
            r.ue()?;
        }
        1 => {
            r.bit()?;
            r.se()?;
            r.se()?;
            let n = r.ue()?;
            if n > 255 {
                return None;
            }
            for _ in 0..n {
                r.se()?;
            }
        }
        _ => {}
    }
    r.ue()?; // max_num_ref_frames
    r.bit()?; // gaps_in_frame_num_value_allowed_flag
    r.ue()?; // pic_width_in_mbs_minus1
    r.ue()?; // pic_height_in_map_units_minus1
    if r.bit()? == 0 {
        r.bit()?; // mb_adaptive_frame_field_flag
    }
    r.bit()?; // direct_8x8_inference_flag
    if r.bit()? == 1 {
        for _ in 0..4 {
            r.ue()?;
        }
    }
    let (mut matrix, mut full) = (None, false);
    if r.bit()? == 1 {
        if r.bit()? == 1 && r.bits(8)? == 255 {
            r.bits(32)?; // sar_width, sar_height
        }
        if r.bit()? == 1 {
            r.bit()?; // overscan_appropriate_flag
        }
        if r.bit()? == 1 {
            r.bits(3)?; // video_format
            full = r.bit()? == 1;
            if r.bit()? == 1 {
                r.bits(16)?; // colour_primaries, transfer_characteristics
                matrix = Some(r.bits(8)?);
            }
        }
    }
    Some(SpsInfo {
        profile_idc,
        chroma_format_idc,
        bit_depth,
        colour: ColourSpec::from_h264(matrix, full),
    })
}

/// Appends `nal` to `out` behind a 4-byte start code.
pub fn push_annex_b(out: &mut Vec<u8>, nal: &[u8]) {
    out.extend_from_slice(&[0, 0, 0, 1]);
    out.extend_from_slice(nal);
}

/// Converts one MP4 sample (NAL units each behind a big-endian length of
/// `length_size` bytes) to Annex B, appending to `out`. `Err` names the byte
/// where a length runs past the sample.
pub fn length_prefixed_to_annex_b(
    sample: &[u8],
    length_size: usize,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    let mut i = 0;
    while i < sample.len() {
        if sample.len() - i < length_size {
            return Err(format!("NAL length at byte {i} cut short"));
        }
        let n = sample[i..i + length_size]
            .iter()
            .fold(0usize, |a, &b| (a << 8) | usize::from(b));
        i += length_size;
        if n > sample.len() - i {
            return Err(format!(
                "NAL unit at byte {i} declares {n} bytes, {} remain",
                sample.len() - i
            ));
        }
        push_annex_b(out, &sample[i..i + n]);
        i += n;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::video::colour::{Matrix, Range};

    #[test]
    fn length_prefixes_become_start_codes_and_bad_lengths_are_errors() {
        let mut out = Vec::new();
        length_prefixed_to_annex_b(&[0, 0, 0, 2, 0x65, 1, 0, 0, 0, 1, 0x41], 4, &mut out).unwrap();
        assert_eq!(out, [0, 0, 0, 1, 0x65, 1, 0, 0, 0, 1, 0x41]);
        assert!(length_prefixed_to_annex_b(&[0, 0, 0, 9, 1], 4, &mut out)
            .unwrap_err()
            .contains("9 bytes"));
        assert!(length_prefixed_to_annex_b(&[0, 0], 4, &mut out).is_err());
    }

    #[test]
    fn sps_colour_description() {
        // x264 High-profile SPS, 320x192, VUI with BT.709 full range
        // (from tests/data/video/high_bt709_full.mov).
        let sps = [
            0x67, 0x64, 0x00, 0x0c, 0xac, 0xd9, 0x41, 0x41, 0x9b, 0x01, 0x6e, 0x02, 0x02, 0x03,
            0x4a, 0x00, 0x00, 0x03, 0x00, 0x02, 0x00, 0x00, 0x03, 0x00, 0x64, 0x1e, 0x28, 0x53,
            0x2c,
        ];
        let info = parse_sps(&sps).unwrap();
        assert_eq!(info.profile_idc, 100);
        assert_eq!(info.chroma_format_idc, 1);
        assert_eq!(info.bit_depth, 8);
        assert_eq!(
            info.colour,
            ColourSpec {
                matrix: Matrix::Bt709,
                range: Range::Full
            }
        );
        assert!(parse_sps(&sps[..6]).is_none());
    }
}
