//! Drawing the frames of a planned sequence, with a per-pixel record of where the
//! target is visible, from which the ground truth is derived.

use super::ground::Ground;
use super::math::hash2;
use super::plan::{Actor, Camera, Occluder, Plan, Pose, RectKind};
use super::sprite::Sprite;
use image::RgbImage;

/// A ground-truth box in image pixels, 0-based: it covers columns `x..x + w` and
/// rows `y..y + h`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SynthBox {
    /// Left column.
    pub x: u32,
    /// Top row.
    pub y: u32,
    /// Width in pixels (at least 1).
    pub w: u32,
    /// Height in pixels (at least 1).
    pub h: u32,
}

impl SynthBox {
    /// True if pixel `(x, y)` lies inside the box.
    pub fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x && x < self.x + self.w && y >= self.y && y < self.y + self.h
    }
}

/// Where the target is in one frame, pixel by pixel, as drawn.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Visibility {
    /// Left column of the recorded rectangle (the target's image-clipped extent).
    pub x0: u32,
    /// Top row of the recorded rectangle.
    pub y0: u32,
    /// Width of the recorded rectangle (0 when the target is out of view).
    pub w: u32,
    /// Height of the recorded rectangle.
    pub h: u32,
    /// Per pixel of the rectangle, row-major: [`Visibility::BACKGROUND`],
    /// [`Visibility::VISIBLE`] or [`Visibility::HIDDEN`].
    pub mask: Vec<u8>,
    /// Target pixels in total, inside and outside the image.
    pub footprint: u32,
    /// Target pixels inside the image.
    pub in_view: u32,
    /// Target pixels inside the image and not hidden by an occluder.
    pub visible: u32,
}

impl Visibility {
    /// Mask value: not the target.
    pub const BACKGROUND: u8 = 0;
    /// Mask value: the target, seen.
    pub const VISIBLE: u8 = 1;
    /// Mask value: the target, hidden by an occluder drawn over it.
    pub const HIDDEN: u8 = 2;

    /// Image coordinates of every visible target pixel.
    pub fn visible_pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.mask
            .iter()
            .enumerate()
            .filter(|(_, &m)| m == Self::VISIBLE)
            .map(move |(i, _)| {
                let i = i as u32;
                (self.x0 + i % self.w, self.y0 + i / self.w)
            })
    }

    /// Fraction of the target's in-view extent hidden by occluders (0 when out of view).
    pub fn occluded_fraction(&self) -> f64 {
        if self.in_view == 0 {
            0.0
        } else {
            (self.in_view - self.visible) as f64 / self.in_view as f64
        }
    }

    /// Fraction of the whole target that is seen (truncation by the image border
    /// and occlusion both count), as GOT-10k's cover label measures it.
    pub fn visible_ratio(&self) -> f64 {
        if self.footprint == 0 {
            0.0
        } else {
            self.visible as f64 / self.footprint as f64
        }
    }
}

/// One rendered frame.
pub struct SynthFrame {
    /// 0-based frame index in its sequence.
    pub index: usize,
    /// The frame as it is encoded to JPEG.
    pub image: RgbImage,
    /// The ground truth: the target's full extent within the image (occluded parts
    /// included, the image border clips it), `None` when no target pixel is seen.
    pub gt: Option<SynthBox>,
    /// The per-pixel record the ground truth was derived from.
    pub visibility: Visibility,
    pub(crate) cues: Cues,
}

/// Per-frame measurements used for the attribute flags.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Cues {
    /// Mean absolute colour difference between the target and its surroundings.
    pub(crate) clutter: Option<u32>,
    /// A look-alike distractor is near the visible target.
    pub(crate) similar_near: bool,
    /// Image-space motion of the ground since the previous frame.
    pub(crate) ground_motion: (f32, f32),
    pub(crate) gain: f32,
    /// Target heading in the image (only meaningful for rotating sprites).
    pub(crate) heading: (f32, f32),
    pub(crate) rotates: bool,
}

/// Draws frame `t` of `plan` over `ground`.
pub(crate) fn render(
    plan: &Plan,
    ground: &Ground,
    t: usize,
    width: u32,
    height: u32,
) -> SynthFrame {
    let cam = plan.cameras[t];
    let (wf, hf) = (width as f32, height as f32);
    let mut buf = vec![0u8; (width * height * 3) as usize];
    let s = cam.scale as f64;
    let (c, sn) = (cam.cos as f64, cam.sin as f64);
    let (hw, hh) = (wf as f64 * 0.5, hf as f64 * 0.5);
    let origin = (
        cam.cx as f64 + s * (-c * hw + sn * hh),
        cam.cy as f64 + s * (-sn * hw - c * hh),
    );
    // Illumination: one gain per frame, applied through a table as pixels are drawn.
    let gain = plan.gains[t];
    let mut lut = [0u8; 256];
    for (v, l) in lut.iter_mut().enumerate() {
        *l = (v as f32 * gain).round().clamp(0.0, 255.0) as u8;
    }
    ground.sample(
        &mut buf,
        &lut,
        width,
        height,
        origin,
        (s * c, s * sn),
        (-s * sn, s * c),
    );

    let mut canvas = Canvas {
        buf: &mut buf,
        w: width,
        h: height,
        lut,
    };
    // Crown shadows fall on the ground, towards +x +y of the world.
    for occ in &plan.occluders {
        if let Occluder::Crown { discs, .. } = occ {
            for d in discs {
                let (ix, iy) = cam.to_image(d[0] + d[2] * 0.3, d[1] + d[2] * 0.3, wf, hf);
                canvas.disc(ix, iy, d[2] / cam.scale, |_, _, _, p| {
                    for v in p.iter_mut() {
                        *v = ((*v as u32 * 150) >> 8) as u8;
                    }
                    false
                });
            }
        }
    }
    for d in &plan.distractors {
        draw_actor(&mut canvas, &cam, d, t, None);
    }
    let mut vis = Visibility {
        x0: 0,
        y0: 0,
        w: 0,
        h: 0,
        mask: Vec::new(),
        footprint: 0,
        in_view: 0,
        visible: 0,
    };
    draw_actor(&mut canvas, &cam, &plan.target, t, Some(&mut vis));
    for occ in &plan.occluders {
        draw_occluder(&mut canvas, &cam, occ, &mut vis);
    }
    vis.visible = vis
        .mask
        .iter()
        .filter(|&&m| m == Visibility::VISIBLE)
        .count() as u32;

    // Camera motion blur (illumination was applied while drawing).
    if let Some((len, horizontal)) = plan.blur[t] {
        box_blur(&mut buf, width, height, len, horizontal);
    }

    let gt = ground_truth(&vis);
    let target = plan.target.poses[t];
    let mut cues = Cues {
        gain,
        rotates: plan.target.sprite.rotates,
        ..Cues::default()
    };
    cues.heading = cam.dir_to_image(target.hx, target.hy);
    if t > 0 {
        let prev = plan.cameras[t - 1];
        let (dx, dy) = cam.dir_to_image(cam.cx - prev.cx, cam.cy - prev.cy);
        cues.ground_motion = (dx / cam.scale, dy / cam.scale);
    }
    if let Some(b) = gt {
        if t.is_multiple_of(10) {
            cues.clutter = Some(clutter(
                &buf,
                width,
                height,
                b,
                plan.target.sprite.mean,
                gain,
            ));
        }
        let reach = plan.target.sprite.w as f32 * plan.target.scale * 3.0;
        cues.similar_near = plan.distractors.iter().any(|d| {
            let p = d.poses[t];
            let (dx, dy) = (p.x - target.x, p.y - target.y);
            let (ix, iy) = cam.to_image(p.x, p.y, wf, hf);
            dx * dx + dy * dy < reach * reach && ix >= 0.0 && iy >= 0.0 && ix < wf && iy < hf
        });
    }
    let image = RgbImage::from_raw(width, height, buf).expect("buffer sized width * height * 3");
    SynthFrame {
        index: t,
        image,
        gt,
        visibility: vis,
        cues,
    }
}

/// The box of the target's in-image extent, if any of it is seen.
fn ground_truth(vis: &Visibility) -> Option<SynthBox> {
    if vis.visible == 0 {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for (i, &m) in vis.mask.iter().enumerate() {
        if m != Visibility::BACKGROUND {
            let (x, y) = (i as u32 % vis.w, i as u32 / vis.w);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
    }
    Some(SynthBox {
        x: vis.x0 + x0,
        y: vis.y0 + y0,
        w: x1 - x0 + 1,
        h: y1 - y0 + 1,
    })
}

struct Canvas<'a> {
    buf: &'a mut [u8],
    lut: [u8; 256],
    w: u32,
    h: u32,
}

impl Canvas<'_> {
    /// Calls `f(x, y, d2/r2, pixel)` for every pixel centre inside the disc; `f`
    /// returns whether it drew an opaque occluder there.
    fn disc(
        &mut self,
        cx: f32,
        cy: f32,
        r: f32,
        mut f: impl FnMut(u32, u32, f32, &mut [u8]) -> bool,
    ) {
        let x0 = ((cx - r).floor().max(0.0)) as i64;
        let x1 = ((cx + r).ceil().min(self.w as f32 - 1.0)) as i64;
        let y0 = ((cy - r).floor().max(0.0)) as i64;
        let y1 = ((cy + r).ceil().min(self.h as f32 - 1.0)) as i64;
        let r2 = r * r;
        for y in y0..=y1 {
            let dy = y as f32 + 0.5 - cy;
            for x in x0..=x1 {
                let dx = x as f32 + 0.5 - cx;
                let d2 = dx * dx + dy * dy;
                if d2 <= r2 {
                    let i = ((y as u32 * self.w + x as u32) * 3) as usize;
                    f(x as u32, y as u32, d2 / r2, &mut self.buf[i..i + 3]);
                }
            }
        }
    }
}

fn draw_actor(
    canvas: &mut Canvas,
    cam: &Camera,
    actor: &Actor,
    t: usize,
    record: Option<&mut Visibility>,
) {
    let pose: Pose = actor.poses[t];
    let sp: &Sprite = &actor.sprite;
    let (wf, hf) = (canvas.w as f32, canvas.h as f32);
    let (icx, icy) = cam.to_image(pose.x, pose.y, wf, hf);
    let (ex, ey) = if sp.rotates {
        cam.dir_to_image(pose.hx, pose.hy)
    } else {
        (1.0, 0.0)
    };
    let (nx, ny) = (-ey, ex);
    let a = actor.scale / cam.scale; // image pixels per sprite pixel, along
    let b = actor.scale * pose.stretch / cam.scale; // across
    let (hl, hw) = (sp.w as f32 * 0.5 * a, sp.h as f32 * 0.5 * b);
    let bx = ex.abs() * hl + nx.abs() * hw;
    let by = ey.abs() * hl + ny.abs() * hw;
    let x0 = (icx - bx).floor() as i64 - 1;
    let x1 = (icx + bx).ceil() as i64 + 1;
    let y0 = (icy - by).floor() as i64 - 1;
    let y1 = (icy + by).ceil() as i64 + 1;
    let (cw, ch) = (canvas.w as i64, canvas.h as i64);
    let (kx0, ky0) = (x0.clamp(0, cw), y0.clamp(0, ch));
    let (kx1, ky1) = ((x1 + 1).clamp(0, cw), (y1 + 1).clamp(0, ch));
    let counting = record.is_some();
    let mut footprint = 0u32;
    let (rw, rh) = ((kx1 - kx0) as u32, (ky1 - ky0) as u32);
    let mut mask = if counting {
        vec![0u8; (rw * rh) as usize]
    } else {
        Vec::new()
    };
    let (half_w, half_h) = (sp.w as f32 * 0.5, sp.h as f32 * 0.5);
    let (ia, ib) = (1.0 / a, 1.0 / b);
    for y in y0..=y1 {
        let qy = y as f32 + 0.5 - icy;
        let inside_y = y >= 0 && y < ch;
        if !counting && !inside_y {
            continue;
        }
        for x in x0..=x1 {
            let inside = inside_y && x >= 0 && x < cw;
            if !counting && !inside {
                continue;
            }
            let qx = x as f32 + 0.5 - icx;
            let sx = (qx * ex + qy * ey) * ia + half_w;
            let sy = (qx * nx + qy * ny) * ib + half_h;
            if sx < 0.0 || sy < 0.0 || sx >= sp.w as f32 || sy >= sp.h as f32 {
                continue;
            }
            let p = sp.rgba[(sy as u32 * sp.w + sx as u32) as usize];
            if p[3] == 0 {
                continue;
            }
            footprint += 1;
            if inside {
                let i = ((y as u32 * canvas.w + x as u32) * 3) as usize;
                let lut = &canvas.lut;
                let px = [lut[p[0] as usize], lut[p[1] as usize], lut[p[2] as usize]];
                canvas.buf[i..i + 3].copy_from_slice(&px);
                if counting {
                    mask[((y - ky0) as u32 * rw + (x - kx0) as u32) as usize] = Visibility::VISIBLE;
                }
            }
        }
    }
    if let Some(v) = record {
        let in_view = mask.iter().filter(|&&m| m != 0).count() as u32;
        *v = Visibility {
            x0: kx0 as u32,
            y0: ky0 as u32,
            w: rw,
            h: rh,
            mask,
            footprint,
            in_view,
            visible: in_view,
        };
        if in_view == 0 {
            *v = Visibility {
                x0: 0,
                y0: 0,
                w: 0,
                h: 0,
                mask: Vec::new(),
                footprint,
                in_view: 0,
                visible: 0,
            };
        }
    }
}

fn hide(vis: &mut Visibility, x: u32, y: u32) {
    if x >= vis.x0 && y >= vis.y0 && x < vis.x0 + vis.w && y < vis.y0 + vis.h {
        let i = ((y - vis.y0) * vis.w + (x - vis.x0)) as usize;
        if vis.mask[i] == Visibility::VISIBLE {
            vis.mask[i] = Visibility::HIDDEN;
        }
    }
}

fn clampc(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

fn draw_occluder(canvas: &mut Canvas, cam: &Camera, occ: &Occluder, vis: &mut Visibility) {
    let (wf, hf) = (canvas.w as f32, canvas.h as f32);
    let s = cam.scale;
    let lut = canvas.lut;
    match occ {
        Occluder::Crown {
            discs,
            colour,
            seed,
        } => {
            for d in discs {
                let (ix, iy) = cam.to_image(d[0], d[1], wf, hf);
                let r = d[2] / s;
                canvas.disc(ix, iy, r, |x, y, q, p| {
                    // Leaf clusters: a 3-world-pixel cell hash, darker towards the rim.
                    let rx = ((x as f32 + 0.5 - ix) * s + 8192.0) as u32 / 3;
                    let ry = ((y as f32 + 0.5 - iy) * s + 8192.0) as u32 / 3;
                    let lum = (hash2(rx, ry, *seed) >> 27) as i32 - 16;
                    let sh = 14 - (44.0 * q) as i32;
                    p[0] = lut[clampc(colour[0] + lum + sh) as usize];
                    p[1] = lut[clampc(colour[1] + lum + sh) as usize];
                    p[2] = lut[clampc(colour[2] + lum / 2 + sh) as usize];
                    hide(vis, x, y);
                    true
                });
            }
        }
        Occluder::Rect {
            cx,
            cy,
            ux,
            uy,
            ha,
            hb,
            kind,
        } => {
            let (icx, icy) = cam.to_image(*cx, *cy, wf, hf);
            let (ax, ay) = cam.dir_to_image(*ux, *uy);
            let (bx, by) = (-ay, ax);
            let (ia, ib) = (ha / s, hb / s);
            let ex = ax.abs() * ia + bx.abs() * ib;
            let ey = ay.abs() * ia + by.abs() * ib;
            let x0 = (icx - ex).floor().max(0.0);
            let x1 = (icx + ex).ceil().min(wf - 1.0);
            let y0 = (icy - ey).floor().max(0.0);
            let y1 = (icy + ey).ceil().min(hf - 1.0);
            if x0 > x1 || y0 > y1 {
                return;
            }
            let unit = wf / 640.0;
            for y in y0 as u32..=y1 as u32 {
                let qy = y as f32 + 0.5 - icy;
                for x in x0 as u32..=x1 as u32 {
                    let qx = x as f32 + 0.5 - icx;
                    let a = (qx * ax + qy * ay) * s;
                    let b = (qx * bx + qy * by) * s;
                    if a.abs() > *ha || b.abs() > *hb {
                        continue;
                    }
                    let c = rect_colour(*kind, a, b, *ha, *hb, unit, x, y);
                    let i = ((y * canvas.w + x) * 3) as usize;
                    canvas.buf[i] = canvas.lut[clampc(c[0]) as usize];
                    canvas.buf[i + 1] = canvas.lut[clampc(c[1]) as usize];
                    canvas.buf[i + 2] = canvas.lut[clampc(c[2]) as usize];
                    hide(vis, x, y);
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn rect_colour(
    kind: RectKind,
    a: f32,
    b: f32,
    ha: f32,
    hb: f32,
    unit: f32,
    x: u32,
    y: u32,
) -> [i32; 3] {
    let grain = (hash2(x, y, 77) >> 29) as i32 - 4;
    match kind {
        RectKind::Roof(c) => {
            let border = (ha - a.abs()).min(hb - b.abs());
            if border < 2.5 * unit {
                return [c[0] - 45 + grain, c[1] - 45 + grain, c[2] - 45 + grain];
            }
            // Gabled roof: ridge along the longer axis, two shades, tile rows.
            let (along, across) = if ha >= hb { (a, b) } else { (b, a) };
            if across.abs() < 1.0 * unit {
                return [c[0] - 30, c[1] - 30, c[2] - 30];
            }
            let half = if across > 0.0 { 12 } else { -12 };
            let tile = if ((along + 8192.0) / (4.0 * unit)) as i32 % 2 == 0 {
                6
            } else {
                -6
            };
            let d = half + tile + grain;
            [c[0] + d, c[1] + d, c[2] + d]
        }
        RectKind::Pole => {
            let hi = if a.abs() < ha * 0.4 { 45 } else { 0 };
            [120 + hi + grain, 122 + hi + grain, 125 + hi + grain]
        }
        RectKind::Bridge => {
            if ha - a.abs() < 2.5 * unit {
                [178, 178, 172]
            } else if a.abs() < 0.7 * unit && ((b + 8192.0) / (9.0 * unit)) as i32 % 2 == 0 {
                [222, 222, 212]
            } else {
                [86 + grain, 86 + grain, 90 + grain]
            }
        }
    }
}

/// Mean absolute colour difference between the target's mean colour and a ring
/// of the frame around its box.
fn clutter(buf: &[u8], w: u32, h: u32, b: SynthBox, mean: [i32; 3], gain: f32) -> u32 {
    let m = b.w.max(b.h) / 2 + 2;
    let (x0, y0) = (b.x.saturating_sub(m), b.y.saturating_sub(m));
    let (x1, y1) = ((b.x + b.w + m).min(w), (b.y + b.h + m).min(h));
    let mut acc = [0u64; 3];
    let mut n = 0u64;
    for y in y0..y1 {
        for x in x0..x1 {
            if b.contains(x, y) {
                continue;
            }
            let i = ((y * w + x) * 3) as usize;
            for k in 0..3 {
                acc[k] += buf[i + k] as u64;
            }
            n += 1;
        }
    }
    if n == 0 {
        return u32::MAX;
    }
    let mut d = 0i64;
    for k in 0..3 {
        let t = (mean[k] as f32 * gain) as i64;
        d += ((acc[k] / n) as i64 - t).abs();
    }
    (d / 3) as u32
}

/// In-place box blur of `len` taps along rows (`horizontal`) or columns.
fn box_blur(buf: &mut [u8], w: u32, h: u32, len: u32, horizontal: bool) {
    let (n, lines, stride, step) = if horizontal {
        (w as usize, h as usize, w as usize * 3, 3usize)
    } else {
        (h as usize, w as usize, 3usize, w as usize * 3)
    };
    let before = (len as usize - 1) / 2;
    let after = len as usize - 1 - before;
    let mut line = vec![0u32; n + 1];
    for l in 0..lines {
        for c in 0..3 {
            let base = l * stride + c;
            line[0] = 0;
            for i in 0..n {
                line[i + 1] = line[i] + buf[base + i * step] as u32;
            }
            for i in 0..n {
                let lo = i.saturating_sub(before);
                let hi = (i + after + 1).min(n);
                let v = (line[hi] - line[lo]) / (hi - lo) as u32;
                buf[base + i * step] = v as u8;
            }
        }
    }
}

/// Indices of the occluders that hide some of the target in frame `t`.
pub(crate) fn occluders_hiding(plan: &Plan, t: usize, width: u32, height: u32) -> Vec<usize> {
    let cam = plan.cameras[t];
    let mut buf = vec![0u8; (width * height * 3) as usize];
    let lut: [u8; 256] = std::array::from_fn(|i| i as u8);
    let mut canvas = Canvas {
        buf: &mut buf,
        w: width,
        h: height,
        lut,
    };
    let mut vis = Visibility {
        x0: 0,
        y0: 0,
        w: 0,
        h: 0,
        mask: Vec::new(),
        footprint: 0,
        in_view: 0,
        visible: 0,
    };
    draw_actor(&mut canvas, &cam, &plan.target, t, Some(&mut vis));
    let base = vis.mask.clone();
    let mut out = Vec::new();
    for (i, occ) in plan.occluders.iter().enumerate() {
        vis.mask.copy_from_slice(&base);
        draw_occluder(&mut canvas, &cam, occ, &mut vis);
        if vis.mask.contains(&Visibility::HIDDEN) {
            out.push(i);
        }
    }
    out
}
