//! Draws the README picture of the synthetic benchmark: a grid of generated
//! frames (bench preset) with their ground-truth boxes (green; frames without a
//! box get a red border).
//!
//! `cargo run --release --example synth_grid -- docs/synth.jpg`

use image::{Rgb, RgbImage};
use ortrack::data::synth::{Preset, SequenceRenderer, SynthAssets, SynthConfig, SynthFrame};

/// Draws a `t`-pixel border just outside the box `x0, y0, w, h` (clipped).
fn rect(img: &mut RgbImage, x0: u32, y0: u32, w: u32, h: u32, c: Rgb<u8>, t: u32) {
    let (iw, ih) = img.dimensions();
    let (ox0, oy0) = (x0.saturating_sub(t), y0.saturating_sub(t));
    let (ox1, oy1) = ((x0 + w + t).min(iw), (y0 + h + t).min(ih));
    for y in oy0..oy1 {
        for x in ox0..ox1 {
            let inside = x >= x0 && x < x0 + w && y >= y0 && y < y0 + h;
            if !inside {
                img.put_pixel(x, y, c);
            }
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "docs/synth.jpg".into());
    let mut cfg = SynthConfig::preset(Preset::Bench);
    cfg.occlusion = ortrack::data::synth::OcclusionLevel::Heavy;
    let assets = SynthAssets::load(&cfg)?;
    let (cols, rows) = (4u32, 3u32);
    let (tw, th) = (cfg.width / 2, cfg.height / 2);
    let mut sheet = RgbImage::new(cols * tw + (cols + 1) * 4, rows * th + (rows + 1) * 4);
    for r in 0..rows {
        let seq = SequenceRenderer::new(&cfg, &assets, r as usize * 2 + 1)?;
        // Frames chosen across the sequence: the start, and three interesting ones
        // (partial occlusion, no box, partial again) where they exist.
        let frames: Vec<SynthFrame> = (0..seq.frames()).map(|t| seq.render(t)).collect();
        let partial: Vec<usize> = frames
            .iter()
            .filter(|f| f.visibility.visible > 0 && f.visibility.visible < f.visibility.in_view)
            .map(|f| f.index)
            .collect();
        let absent: Vec<usize> = frames
            .iter()
            .filter(|f| f.gt.is_none())
            .map(|f| f.index)
            .collect();
        let mut pick = vec![0, frames.len() / 3];
        pick.push(
            *partial
                .get(partial.len() / 3)
                .unwrap_or(&(frames.len() / 2)),
        );
        pick.push(
            *absent
                .first()
                .or(partial.last())
                .unwrap_or(&(frames.len() - 1)),
        );
        for (c, &t) in pick.iter().enumerate() {
            let f = &frames[t];
            let mut img = f.image.clone();
            match f.gt {
                Some(b) => rect(&mut img, b.x, b.y, b.w, b.h, Rgb([40, 255, 40]), 2),
                None => rect(
                    &mut img,
                    6,
                    6,
                    cfg.width - 12,
                    cfg.height - 12,
                    Rgb([255, 40, 40]),
                    6,
                ),
            }
            let small =
                image::imageops::resize(&img, tw, th, image::imageops::FilterType::Triangle);
            image::imageops::replace(
                &mut sheet,
                &small,
                (4 + c as u32 * (tw + 4)) as i64,
                (4 + r * (th + 4)) as i64,
            );
        }
    }
    sheet.save(&out)?;
    println!("wrote {out}");
    Ok(())
}
