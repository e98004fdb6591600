//! Training-pair processing, as OSTrack's `STARKProcessing` and transforms do it
//! (docs/spec.md, section 5):
//!
//! 1. **Joint augmentation on the full frames** (one draw shared by template and
//!    search): grayscale with p 0.05 (OpenCV's fixed-point `RGB2GRAY`, then back to
//!    three channels) and a horizontal flip with p 0.5 (boxes mirrored with
//!    pytracking's pixel convention `x' = W - 1 - x - w`).
//! 2. **Jitter** of the box the crop is centred on: `size *= exp(N(0,1) * s)` per
//!    axis, then the centre moves by `sqrt(w' * h') * c * (U(0,1) - 0.5)` per axis,
//!    with `w', h'` the *jittered* size (reference order). Search: s = 0.25, c = 3,
//!    i.e. up to `±0.5 * 3 * sqrt(w' h')`; template: s = c = 0 (not jittered).
//! 3. **Crop** with the tracker's own [`crate::preprocess::sample_target`] (factors 2 /
//!    4, sizes 128 / 256 by default); a crop that fails (box too small) or whose
//!    padding mask is all padding, at full size or subsampled to the token grid as
//!    the reference checks it, rejects the pair.
//! 4. **GT in the crop**: `centre = (out - 1)/2 + (c_gt - c_jittered) * resize_factor`,
//!    `size = wh_gt * resize_factor`, normalised by `out`.
//! 5. **Per-crop augmentation**, independently for template and search: brightness
//!    `x * U(0.8, 1.2) / 255` clamped to [0, 1], a second horizontal flip with p 0.5
//!    (`x' = 1 - x - w` in normalised coordinates), then ImageNet normalisation.
//! 6. **Targets**: the Gaussian heat map of the final search box ([`super::heatmap`]).

use rand::Rng;
use rand_distr::StandardNormal;

use super::heatmap::generate_heatmap;
use super::{BoxXywh, DataError, RgbFrame};
use crate::network::ModelConfig;
use crate::preprocess::{sample_target, Crop};

pub use crate::preprocess::{IMAGENET_MEAN, IMAGENET_STD};

/// Processing settings; [`Default`] is the reference's (ORTrack / OSTrack configs).
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessingConfig {
    /// Template area factor (2.0).
    pub template_factor: f64,
    /// Template crop side in pixels (128).
    pub template_size: usize,
    /// Search area factor (4.0).
    pub search_factor: f64,
    /// Search crop side in pixels (256).
    pub search_size: usize,
    /// Patch size / backbone stride (16): the heat map is `search_size / stride`.
    pub stride: usize,
    /// Search scale jitter (0.25).
    pub search_scale_jitter: f64,
    /// Search centre jitter (3.0).
    pub search_center_jitter: f64,
    /// Template scale jitter (0).
    pub template_scale_jitter: f64,
    /// Template centre jitter (0).
    pub template_center_jitter: f64,
    /// Probability of the joint grayscale conversion (0.05).
    pub grayscale_prob: f64,
    /// Probability of the joint horizontal flip of the full frames (0.5).
    pub joint_flip_prob: f64,
    /// Probability of the per-crop horizontal flip (0.5).
    pub crop_flip_prob: f64,
    /// Brightness jitter b: factor `U(max(0, 1 - b), 1 + b)` (0.2).
    pub brightness_jitter: f64,
    /// Normalisation mean (ImageNet).
    pub mean: [f32; 3],
    /// Normalisation standard deviation (ImageNet).
    pub std: [f32; 3],
}

impl Default for ProcessingConfig {
    fn default() -> Self {
        Self {
            template_factor: 2.0,
            template_size: 128,
            search_factor: 4.0,
            search_size: 256,
            stride: 16,
            search_scale_jitter: 0.25,
            search_center_jitter: 3.0,
            template_scale_jitter: 0.0,
            template_center_jitter: 0.0,
            grayscale_prob: 0.05,
            joint_flip_prob: 0.5,
            crop_flip_prob: 0.5,
            brightness_jitter: 0.2,
            mean: IMAGENET_MEAN,
            std: IMAGENET_STD,
        }
    }
}

impl ProcessingConfig {
    /// The reference settings with the crop sizes and stride of `model`.
    pub fn for_model(model: &ModelConfig) -> Self {
        Self {
            template_size: model.template_size,
            search_size: model.search_size,
            stride: model.patch_size,
            ..Self::default()
        }
    }

    /// Side of the heat map (`search_size / stride`).
    pub fn feat_size(&self) -> usize {
        self.search_size / self.stride
    }

    fn check(&self) -> Result<(), DataError> {
        let ok = self.stride > 0
            && self.template_size > 0
            && self.search_size > 0
            && self.template_size.is_multiple_of(self.stride)
            && self.search_size.is_multiple_of(self.stride)
            && self.template_factor > 0.0
            && self.search_factor > 0.0
            && self.std.iter().all(|s| *s > 0.0);
        if !ok {
            return Err(DataError::Config(format!(
                "bad processing config: crops {}/{} must be positive multiples of the stride {}, \
                 factors and std positive",
                self.template_size, self.search_size, self.stride
            )));
        }
        Ok(())
    }
}

/// One processed training pair: plain `f32` buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingPair {
    /// Normalised template, CHW `3 x template_size x template_size`.
    pub template: Vec<f32>,
    /// Normalised search region, CHW `3 x search_size x search_size`.
    pub search: Vec<f32>,
    /// Template GT box in the template crop, xywh normalised by `template_size`.
    pub template_anno: [f32; 4],
    /// Search GT box in the search crop, xywh normalised by `search_size`.
    pub search_anno: [f32; 4],
    /// Gaussian heat-map target, `feat_size x feat_size`.
    pub heatmap: Vec<f32>,
}

/// Why a pair was rejected (it is then redrawn).
#[derive(Debug, Clone, PartialEq)]
pub enum Rejection {
    /// `sample_target` refused the box (too small, empty or not finite).
    Crop(String),
    /// The crop is entirely padding (at full size or on the token grid).
    AllPadding(&'static str),
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejection::Crop(e) => write!(f, "crop rejected: {e}"),
            Rejection::AllPadding(which) => write!(f, "{which} crop is entirely padding"),
        }
    }
}

/// OpenCV `COLOR_RGB2GRAY` on uint8 (fixed point, 14 bits), written back to all
/// three channels (`GRAY2RGB`).
pub fn to_grayscale(frame: &mut RgbFrame) {
    for p in frame.pixels_mut() {
        let [r, g, b] = p.0;
        let y = ((r as u32 * 4899 + g as u32 * 9617 + b as u32 * 1868 + (1 << 13)) >> 14) as u8;
        p.0 = [y, y, y];
    }
}

/// Mirrors a frame horizontally in place.
pub fn flip_horizontal(frame: &mut RgbFrame) {
    image::imageops::flip_horizontal_in_place(frame);
}

/// The reference's jitter of a box (see the module docs). `scale` and `center` are
/// the jitter factors; the draws are made even when they are 0.
pub fn jitter_box<R: Rng + ?Sized>(b: BoxXywh, scale: f64, center: f64, rng: &mut R) -> [f64; 4] {
    let n0: f64 = rng.sample(StandardNormal);
    let n1: f64 = rng.sample(StandardNormal);
    let w = b[2] as f64 * (n0 * scale).exp();
    let h = b[3] as f64 * (n1 * scale).exp();
    let max_offset = (w * h).sqrt() * center;
    let u0: f64 = rng.random();
    let u1: f64 = rng.random();
    let cx = b[0] as f64 + 0.5 * b[2] as f64 + max_offset * (u0 - 0.5);
    let cy = b[1] as f64 + 0.5 * b[3] as f64 + max_offset * (u1 - 0.5);
    [cx - 0.5 * w, cy - 0.5 * h, w, h]
}

/// The GT box in crop coordinates, normalised by `out_size` (pytracking's
/// `transform_image_to_crop`): the crop is taken as centred on `extract`.
pub fn box_in_crop(
    gt: BoxXywh,
    extract: [f64; 4],
    resize_factor: f64,
    out_size: usize,
) -> [f32; 4] {
    let out = out_size as f64;
    let (ecx, ecy) = (extract[0] + 0.5 * extract[2], extract[1] + 0.5 * extract[3]);
    let (gcx, gcy) = (
        gt[0] as f64 + 0.5 * gt[2] as f64,
        gt[1] as f64 + 0.5 * gt[3] as f64,
    );
    let cx = (out - 1.0) / 2.0 + (gcx - ecx) * resize_factor;
    let cy = (out - 1.0) / 2.0 + (gcy - ecy) * resize_factor;
    let w = gt[2] as f64 * resize_factor;
    let h = gt[3] as f64 * resize_factor;
    [
        ((cx - 0.5 * w) / out) as f32,
        ((cy - 0.5 * h) / out) as f32,
        (w / out) as f32,
        (h / out) as f32,
    ]
}

/// Whether a padding mask is padding everywhere, at full size or subsampled to the
/// token grid by nearest neighbour (`F.interpolate(mode="nearest")`: pixel
/// `(i * stride, j * stride)`), as the reference rejects crops.
fn all_padding(mask: &[u8], size: usize, stride: usize) -> bool {
    if mask.iter().all(|&m| m != 0) {
        return true;
    }
    let g = size / stride;
    (0..g).all(|i| (0..g).all(|j| mask[i * stride * size + j * stride] != 0))
}

/// The processing of docs/spec.md, section 5.
#[derive(Debug, Clone)]
pub struct Processing {
    config: ProcessingConfig,
}

impl Processing {
    /// Processing with `config`.
    pub fn new(config: ProcessingConfig) -> Result<Self, DataError> {
        config.check()?;
        Ok(Self { config })
    }

    /// The settings.
    pub fn config(&self) -> &ProcessingConfig {
        &self.config
    }

    /// Processes one pair. `search` is `None` when template and search are the same
    /// frame (image datasets, or the same frame index). The frames are modified in
    /// place by the joint augmentation. Returns `Ok(Err(_))` for a pair that must be
    /// redrawn.
    pub fn process<R: Rng + ?Sized>(
        &self,
        template_frame: &mut RgbFrame,
        template_box: BoxXywh,
        mut search_frame: Option<&mut RgbFrame>,
        search_box: BoxXywh,
        rng: &mut R,
    ) -> Result<Result<TrainingPair, Rejection>, DataError> {
        let c = &self.config;
        // 1. Joint augmentation: one draw for both frames.
        let gray = rng.random::<f64>() < c.grayscale_prob;
        let flip = rng.random::<f64>() < c.joint_flip_prob;
        let mirror = |b: BoxXywh, w: u32| [w as f32 - 1.0 - b[0] - b[2], b[1], b[2], b[3]];
        let (mut tbox, mut sbox) = (template_box, search_box);
        let tw = template_frame.width();
        for f in std::iter::once(&mut *template_frame).chain(search_frame.as_deref_mut()) {
            if gray {
                to_grayscale(f);
            }
            if flip {
                flip_horizontal(f);
            }
        }
        if flip {
            tbox = mirror(tbox, tw);
            let sw = search_frame.as_ref().map_or(tw, |f| f.width());
            sbox = mirror(sbox, sw);
        }
        let search_frame: &RgbFrame = match search_frame {
            Some(f) => f,
            None => &*template_frame,
        };

        // 2-5 for the template, then the search region.
        let template = match self.crop_one(
            &*template_frame,
            tbox,
            (c.template_scale_jitter, c.template_center_jitter),
            (c.template_factor, c.template_size),
            "template",
            rng,
        )? {
            Ok(t) => t,
            Err(r) => return Ok(Err(r)),
        };
        let search = match self.crop_one(
            search_frame,
            sbox,
            (c.search_scale_jitter, c.search_center_jitter),
            (c.search_factor, c.search_size),
            "search",
            rng,
        )? {
            Ok(s) => s,
            Err(r) => return Ok(Err(r)),
        };
        // 6. Targets.
        let heatmap = generate_heatmap(search.1, c.feat_size());
        Ok(Ok(TrainingPair {
            template: template.0,
            search: search.0,
            template_anno: template.1,
            search_anno: search.1,
            heatmap,
        }))
    }

    /// Jitter, crop, GT mapping and per-crop augmentation of one frame.
    #[allow(clippy::type_complexity)]
    fn crop_one<R: Rng + ?Sized>(
        &self,
        frame: &RgbFrame,
        gt: BoxXywh,
        (scale, center): (f64, f64),
        (factor, size): (f64, usize),
        which: &'static str,
        rng: &mut R,
    ) -> Result<Result<(Vec<f32>, [f32; 4]), Rejection>, DataError> {
        let c = &self.config;
        let extract = jitter_box(gt, scale, center, rng);
        let view = crate::data::Frame::packed(
            frame.as_raw(),
            frame.width() as usize,
            frame.height() as usize,
        )
        .map_err(|e| DataError::Crop(e.to_string()))?;
        let crop: Crop = match sample_target(&view, extract, factor, size) {
            Ok(c) => c,
            Err(e) => return Ok(Err(Rejection::Crop(e.to_string()))),
        };
        if all_padding(&crop.mask, size, c.stride) {
            return Ok(Err(Rejection::AllPadding(which)));
        }
        let mut anno = box_in_crop(gt, extract, crop.resize_factor, size);
        let b = c.brightness_jitter;
        let brightness = rng.random_range((1.0 - b).max(0.0)..=1.0 + b);
        let flip = rng.random::<f64>() < c.crop_flip_prob;
        if flip {
            anno[0] = 1.0 - anno[0] - anno[2];
        }
        Ok(Ok((
            self.to_tensor(&crop.image, size, brightness, flip),
            anno,
        )))
    }

    /// HWC u8 -> CHW f32 in one pass: `clamp(x * (brightness / 255), 0, 1)`
    /// (`ToTensorAndJitter`), optional mirror, then `(v - mean) / std` (`Normalize`).
    fn to_tensor(&self, hwc: &[u8], size: usize, brightness: f64, flip: bool) -> Vec<f32> {
        let c = &self.config;
        let k = (brightness / 255.0) as f32;
        // Every output value depends only on (channel, level): one 3x256 table per crop.
        let mut lut = [[0f32; 256]; 3];
        for (ch, table) in lut.iter_mut().enumerate() {
            for (v, out) in table.iter_mut().enumerate() {
                *out = ((v as f32 * k).clamp(0.0, 1.0) - c.mean[ch]) / c.std[ch];
            }
        }
        let plane = size * size;
        let mut out = vec![0f32; 3 * plane];
        let (r, rest) = out.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        for y in 0..size {
            let row = &hwc[3 * y * size..3 * (y + 1) * size];
            let o = y * size;
            for (x, px) in row.chunks_exact(3).enumerate() {
                let dx = if flip { size - 1 - x } else { x };
                r[o + dx] = lut[0][px[0] as usize];
                g[o + dx] = lut[1][px[1] as usize];
                b[o + dx] = lut[2][px[2] as usize];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    //! Contract: geometry follows pytracking exactly (jitter, GT in the crop, flips);
    //! with augmentation off, the crop is `sample_target`'s bytes normalised.
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn frame(w: u32, h: u32) -> RgbFrame {
        RgbFrame::from_fn(w, h, |x, y| {
            image::Rgb([(x % 256) as u8, (y % 256) as u8, ((x + y) % 256) as u8])
        })
    }

    fn quiet() -> ProcessingConfig {
        ProcessingConfig {
            search_scale_jitter: 0.0,
            search_center_jitter: 0.0,
            grayscale_prob: 0.0,
            joint_flip_prob: 0.0,
            crop_flip_prob: 0.0,
            brightness_jitter: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn gt_maps_to_crop_centre_without_jitter() {
        let p = Processing::new(quiet()).unwrap();
        let mut f = frame(640, 360);
        let b = [300.0, 150.0, 40.0, 30.0];
        let pair = p
            .process(&mut f, b, None, b, &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap()
            .unwrap();
        // Centre at (out - 1) / 2, size = wh * out / crop_sz with crop_sz = ceil(sqrt(1200) * f).
        let crop_t = (1200f64.sqrt() * 2.0).ceil();
        let w = 40.0 * 128.0 / crop_t / 128.0;
        assert!((pair.template_anno[2] as f64 - w).abs() < 1e-6); // f32 rounding of the ratio
        let cx = pair.template_anno[0] + pair.template_anno[2] / 2.0;
        assert!((cx - 63.5 / 128.0).abs() < 1e-6); // f32 rounding
        let sy = pair.search_anno[1] + pair.search_anno[3] / 2.0;
        assert!((sy - 127.5 / 256.0).abs() < 1e-6); // f32 rounding
                                                    // Normalised values: the crop of sample_target, (x/255 - mean)/std.
        let view = crate::data::Frame::packed(f.as_raw(), 640, 360).unwrap();
        let crop = sample_target(&view, [300.0, 150.0, 40.0, 30.0], 4.0, 256).unwrap();
        let v = crop.image[3 * (10 * 256 + 20) + 1] as f32 / 255.0;
        let want = (v - IMAGENET_MEAN[1]) / IMAGENET_STD[1];
        // Brightness factor exactly 1: x * (1/255) vs x / 255 can differ by one ulp.
        assert!((pair.search[256 * 256 + 10 * 256 + 20] - want).abs() < 1e-6);
        // The heat map peaks at the centre cell (7.5 * 16/256 + ... rounds to 8).
        assert_eq!(pair.heatmap.len(), 256);
        assert_eq!(pair.heatmap[8 * 16 + 8], 1.0);
    }

    #[test]
    fn jitter_follows_reference_ranges() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let b = [100.0, 100.0, 40.0, 10.0];
        let mut max_dx: f64 = 0.0;
        for _ in 0..2000 {
            let j = jitter_box(b, 0.25, 3.0, &mut rng);
            let dx = (j[0] + j[2] / 2.0 - 120.0).abs();
            // Offset bound uses the jittered size: 0.5 * 3 * sqrt(w' h').
            assert!(dx <= 1.5 * (j[2] * j[3]).sqrt() + 1e-9);
            max_dx = max_dx.max(dx / (1.5 * (j[2] * j[3]).sqrt()));
        }
        assert!(max_dx > 0.95, "the full range is used: {max_dx}");
        // Template: no jitter at all.
        let t = jitter_box(b, 0.0, 0.0, &mut rng);
        assert_eq!(t, [100.0, 100.0, 40.0, 10.0]);
    }

    #[test]
    fn flips_mirror_boxes_and_pixels() {
        let cfg = ProcessingConfig {
            joint_flip_prob: 1.0,
            ..quiet()
        };
        let p = Processing::new(cfg).unwrap();
        let mut f = frame(640, 360);
        let b = [100.0, 150.0, 40.0, 30.0];
        let flipped = p
            .process(&mut f, b, None, b, &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap()
            .unwrap();
        // The frame was mirrored; the pair equals an unflipped pair cut around
        // x' = W - 1 - x - w on the mirrored frame.
        let q = Processing::new(quiet()).unwrap();
        let mb = [640.0 - 1.0 - 100.0 - 40.0, 150.0, 40.0, 30.0];
        let plain = q
            .process(
                &mut f.clone(),
                mb,
                None,
                mb,
                &mut ChaCha8Rng::seed_from_u64(0),
            )
            .unwrap()
            .unwrap();
        assert_eq!(flipped, plain);

        let cfg = ProcessingConfig {
            crop_flip_prob: 1.0,
            ..quiet()
        };
        let p = Processing::new(cfg).unwrap();
        let mut g = frame(640, 360);
        let a = p
            .process(
                &mut g.clone(),
                b,
                None,
                b,
                &mut ChaCha8Rng::seed_from_u64(0),
            )
            .unwrap()
            .unwrap();
        let z = q
            .process(&mut g, b, None, b, &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap()
            .unwrap();
        assert!((a.search_anno[0] - (1.0 - z.search_anno[0] - z.search_anno[2])).abs() < 1e-7);
        assert_eq!(a.search[5 * 256], z.search[5 * 256 + 255], "row 5 mirrored");
    }

    #[test]
    fn grayscale_is_opencv_fixed_point() {
        let mut f = RgbFrame::from_pixel(1, 1, image::Rgb([200, 100, 50]));
        to_grayscale(&mut f);
        // (200*4899 + 100*9617 + 50*1868 + 8192) >> 14 = 124
        assert_eq!(f.get_pixel(0, 0).0, [124, 124, 124]);
    }

    #[test]
    fn rejects_tiny_and_all_padding_crops() {
        let p = Processing::new(quiet()).unwrap();
        let mut f = frame(64, 64);
        let r = p.process(
            &mut f,
            [10.0, 10.0, 0.0, 5.0],
            None,
            [10.0, 10.0, 0.0, 5.0],
            &mut ChaCha8Rng::seed_from_u64(0),
        );
        assert!(matches!(r.unwrap(), Err(Rejection::Crop(_))));
        let far = [5000.0, 5000.0, 10.0, 10.0];
        let r = p.process(
            &mut f,
            [10.0, 10.0, 10.0, 10.0],
            None,
            far,
            &mut ChaCha8Rng::seed_from_u64(0),
        );
        assert!(
            r.unwrap().is_err(),
            "a crop window off the frame is rejected"
        );
        // All padding at full size, or only on the token grid (pixels (16i, 16j)).
        let mut mask = vec![1u8; 64 * 64];
        assert!(all_padding(&mask, 64, 16));
        mask[64 + 1] = 0;
        assert!(all_padding(&mask, 64, 16), "(1, 1) is not a grid pixel");
        mask[16 * 64 + 32] = 0;
        assert!(!all_padding(&mask, 64, 16));
        assert!(Processing::new(ProcessingConfig {
            template_size: 100,
            ..Default::default()
        })
        .is_err());
    }
}
