//! Network input normalisation: `((x / 255) - mean) / std` per channel in
//! float32, HWC uint8 -> CHW float32, bit-exact with the reference's
//! `Preprocessor.process` (fixtures README section 7, `lut.norm`).

/// ImageNet channel means (RGB) used by the reference.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB) used by the reference.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Per-channel lookup tables of the normalised value of every uint8 level.
#[derive(Clone)]
pub struct Normalizer {
    lut: [[f32; 256]; 3],
}

impl std::fmt::Debug for Normalizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Normalizer").finish_non_exhaustive()
    }
}

impl Default for Normalizer {
    fn default() -> Self {
        Self::imagenet()
    }
}

impl Normalizer {
    /// `((x / 255) - mean) / std` with the given per-channel statistics, each
    /// operation rounded to float32 as torch does.
    pub fn new(mean: [f32; 3], std: [f32; 3]) -> Self {
        let mut lut = [[0f32; 256]; 3];
        for c in 0..3 {
            for (v, out) in lut[c].iter_mut().enumerate() {
                *out = ((v as f32 / 255.0f32) - mean[c]) / std[c];
            }
        }
        Self { lut }
    }

    /// The reference's ImageNet statistics.
    pub fn imagenet() -> Self {
        Self::new(IMAGENET_MEAN, IMAGENET_STD)
    }

    /// The normalised value of level `v` in channel `c`.
    #[inline]
    pub fn value(&self, c: usize, v: u8) -> f32 {
        self.lut[c][v as usize]
    }

    /// Normalises an HWC RGB8 image of `hwc.len() / 3` pixels into CHW float32
    /// (`out.len() == hwc.len()`). Panics on mismatched lengths (a caller bug).
    pub fn normalize_into(&self, hwc: &[u8], out: &mut [f32]) {
        assert_eq!(hwc.len(), out.len(), "normalize_into: length mismatch");
        assert_eq!(hwc.len() % 3, 0, "normalize_into: not RGB");
        let n = hwc.len() / 3;
        let (r, rest) = out.split_at_mut(n);
        let (g, b) = rest.split_at_mut(n);
        let [l0, l1, l2] = &self.lut;
        for (i, px) in hwc.chunks_exact(3).enumerate() {
            r[i] = l0[px[0] as usize];
            g[i] = l1[px[1] as usize];
            b[i] = l2[px[2] as usize];
        }
    }

    /// Normalises into a new CHW vector.
    pub fn normalize(&self, hwc: &[u8]) -> Vec<f32> {
        let mut out = vec![0f32; hwc.len()];
        self.normalize_into(hwc, &mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_chw() {
        let n = Normalizer::imagenet();
        let out = n.normalize(&[0, 255, 10, 255, 0, 20]);
        assert_eq!(out[0], n.value(0, 0));
        assert_eq!(out[1], n.value(0, 255));
        assert_eq!(out[2], n.value(1, 255));
        assert_eq!(out[5], n.value(2, 20));
        // (0 - 0.485) / 0.229, in f32.
        assert!((out[0] + 2.117_904).abs() < 1e-6);
    }
}
