//! Target appearance: top-down sprites of cars, trucks, pedestrians, boats and
//! patterned objects, or crops of user images; and similar-looking distractors.

use super::math::SynthRng;
use image::RgbaImage;

/// A sprite whose long axis (`w`, along x) points along the object's heading.
#[derive(Clone)]
pub(crate) struct Sprite {
    pub(crate) w: u32,
    pub(crate) h: u32,
    /// RGB and a coverage flag (alpha 0 or 255), row-major.
    pub(crate) rgba: Vec<[u8; 4]>,
    /// Rotates with its heading (top-down vehicles); user crops stay upright.
    pub(crate) rotates: bool,
    /// Mean colour of the covered pixels.
    pub(crate) mean: [i32; 3],
}

/// The kinds of procedural target, with the UAV123-style class written to the
/// sequence's metadata.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    Car,
    Truck,
    Person,
    Boat,
    Object,
}

impl Kind {
    pub(crate) fn class(self) -> &'static str {
        match self {
            Kind::Car => "car",
            Kind::Truck => "truck",
            Kind::Person => "person",
            Kind::Boat => "boat",
            Kind::Object => "object",
        }
    }
    /// Length of the object in world pixels at unit scale.
    pub(crate) fn length(self) -> f32 {
        match self {
            Kind::Car => 38.0,
            Kind::Truck => 62.0,
            Kind::Person => 16.0,
            Kind::Boat => 48.0,
            Kind::Object => 26.0,
        }
    }
}

const BODY: [[i32; 3]; 10] = [
    [230, 230, 228],
    [190, 192, 196],
    [40, 40, 44],
    [170, 30, 30],
    [30, 60, 150],
    [40, 90, 60],
    [220, 190, 40],
    [120, 60, 30],
    [200, 100, 30],
    [110, 40, 120],
];

fn clamp3(c: [i32; 3]) -> [u8; 4] {
    [
        c[0].clamp(0, 255) as u8,
        c[1].clamp(0, 255) as u8,
        c[2].clamp(0, 255) as u8,
        255,
    ]
}

fn shade(c: [i32; 3], d: i32) -> [i32; 3] {
    [c[0] + d, c[1] + d, c[2] + d]
}

/// A colour near `c` (each channel within `amount`).
pub(crate) fn jitter(rng: &mut SynthRng, c: [i32; 3], amount: i32) -> [i32; 3] {
    [
        c[0] + rng.int(-amount, amount),
        c[1] + rng.int(-amount, amount),
        c[2] + rng.int(-amount, amount),
    ]
}

/// A random body colour.
pub(crate) fn body_colour(rng: &mut SynthRng) -> [i32; 3] {
    let base = *rng.pick(&BODY);
    jitter(rng, base, 15)
}

impl Sprite {
    fn finish(w: u32, h: u32, mut rgba: Vec<[u8; 4]>, rotates: bool) -> Sprite {
        // Dark outline on the boundary of the covered region (object edges read
        // well from the air and give the tracker an edge to hold on to).
        let covered: Vec<bool> = rgba.iter().map(|p| p[3] != 0).collect();
        for y in 0..h as i32 {
            for x in 0..w as i32 {
                let i = (y * w as i32 + x) as usize;
                if !covered[i] {
                    continue;
                }
                let edge = [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|(dx, dy)| {
                    let (nx, ny) = (x + dx, y + dy);
                    nx < 0
                        || ny < 0
                        || nx >= w as i32
                        || ny >= h as i32
                        || !covered[(ny * w as i32 + nx) as usize]
                });
                if edge {
                    let p = &mut rgba[i];
                    for c in p.iter_mut().take(3) {
                        *c = (*c as u32 * 3 / 5) as u8;
                    }
                }
            }
        }
        let mut acc = [0i64; 3];
        let mut n = 0i64;
        for p in &rgba {
            if p[3] != 0 {
                for k in 0..3 {
                    acc[k] += p[k] as i64;
                }
                n += 1;
            }
        }
        let n = n.max(1);
        let mean = [
            (acc[0] / n) as i32,
            (acc[1] / n) as i32,
            (acc[2] / n) as i32,
        ];
        Sprite {
            w,
            h,
            rgba,
            rotates,
            mean,
        }
    }

    /// A procedural top-down object of `kind` with main colour `colour`.
    pub(crate) fn procedural(kind: Kind, colour: [i32; 3], rng: &mut SynthRng) -> Sprite {
        let (w, h) = match kind {
            Kind::Car => (64, 30),
            Kind::Truck => (96, 34),
            Kind::Person => (22, 28),
            Kind::Boat => (72, 26),
            Kind::Object => (40, 40),
        };
        let second = body_colour(rng);
        let pattern = rng.below(3);
        let mut rgba = vec![[0u8; 4]; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                // Normalised coordinates in [-1, 1]: u along the heading, v across.
                let u = (2 * x + 1) as f32 / w as f32 - 1.0;
                let v = (2 * y + 1) as f32 / h as f32 - 1.0;
                let c = match kind {
                    Kind::Car => car(u, v, colour),
                    Kind::Truck => truck(u, v, x, colour, second),
                    Kind::Person => person(u, v, colour),
                    Kind::Boat => boat(u, v, colour, second),
                    Kind::Object => object(u, v, x, y, pattern, colour, second),
                };
                if let Some(c) = c {
                    rgba[(y * w + x) as usize] = clamp3(c);
                }
            }
        }
        Sprite::finish(w, h, rgba, kind != Kind::Object || pattern != 0)
    }

    /// A sprite from a user image: the alpha channel is the mask if the image has
    /// one, otherwise the inscribed ellipse; long side resized to 64 pixels.
    pub(crate) fn from_image(img: &RgbaImage) -> Sprite {
        let (iw, ih) = img.dimensions();
        let scale = 64.0 / iw.max(ih) as f32;
        let w = ((iw as f32 * scale) as u32).max(4);
        let h = ((ih as f32 * scale) as u32).max(4);
        let small = image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle);
        let has_alpha = img.pixels().any(|p| p.0[3] < 255);
        let mut rgba = vec![[0u8; 4]; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let p = small.get_pixel(x, y).0;
                let u = (2 * x + 1) as f32 / w as f32 - 1.0;
                let v = (2 * y + 1) as f32 / h as f32 - 1.0;
                let inside = if has_alpha {
                    p[3] >= 128
                } else {
                    u * u + v * v <= 1.0
                };
                if inside {
                    rgba[(y * w + x) as usize] = [p[0], p[1], p[2], 255];
                }
            }
        }
        Sprite::finish(w, h, rgba, false)
    }

    /// The same sprite with its colours scaled per channel (a look-alike).
    pub(crate) fn recoloured(&self, gains: [f32; 3]) -> Sprite {
        let rgba = self
            .rgba
            .iter()
            .map(|p| {
                if p[3] == 0 {
                    *p
                } else {
                    let f = |k: usize| (p[k] as f32 * gains[k]).clamp(0.0, 255.0) as u8;
                    [f(0), f(1), f(2), 255]
                }
            })
            .collect();
        Sprite::finish(self.w, self.h, rgba, self.rotates)
    }
}

fn rounded_rect(u: f32, v: f32, ru: f32, rv: f32) -> bool {
    let du = (u.abs() - (1.0 - ru)).max(0.0) / ru;
    let dv = (v.abs() - (1.0 - rv)).max(0.0) / rv;
    du * du + dv * dv <= 1.0
}

fn car(u: f32, v: f32, body: [i32; 3]) -> Option<[i32; 3]> {
    if !rounded_rect(u, v, 0.28, 0.45) {
        return None;
    }
    let glass = [45, 55, 68];
    let bulge = (-40.0 * v * v) as i32 + 12;
    Some(if (0.22..0.52).contains(&u) && v.abs() < 0.78 {
        shade(glass, bulge / 2)
    } else if (-0.78..-0.58).contains(&u) && v.abs() < 0.74 {
        glass
    } else if (-0.58..0.22).contains(&u) && v.abs() < 0.72 {
        shade(body, bulge + 10) // the roof catches the light
    } else if u > 0.9 && v.abs() > 0.55 {
        [235, 235, 210] // headlights
    } else {
        shade(body, bulge)
    })
}

fn truck(u: f32, v: f32, x: u32, cab: [i32; 3], cargo: [i32; 3]) -> Option<[i32; 3]> {
    if !rounded_rect(u, v, 0.06, 0.2) {
        return None;
    }
    if (0.6..0.64).contains(&u) {
        return None; // the gap between cab and box
    }
    Some(if u >= 0.64 {
        if (0.8..0.9).contains(&u) && v.abs() < 0.8 {
            [45, 55, 68]
        } else {
            shade(cab, (-30.0 * v * v) as i32 + 8)
        }
    } else {
        let rib = if x.is_multiple_of(8) { -25 } else { 0 };
        shade(cargo, rib + (-15.0 * v * v) as i32)
    })
}

fn person(u: f32, v: f32, shirt: [i32; 3]) -> Option<[i32; 3]> {
    // Shoulders (an ellipse across the heading) with the head on top.
    let r = u * u * 2.2 + v * v;
    if r > 1.0 {
        return None;
    }
    let head = u * u + v * v < 0.2;
    Some(if head {
        [40, 30, 25]
    } else {
        shade(shirt, (-25.0 * r) as i32 + 10)
    })
}

fn boat(u: f32, v: f32, deck: [i32; 3], cabin: [i32; 3]) -> Option<[i32; 3]> {
    let half = if u > 0.35 { (1.0 - u) / 0.65 } else { 1.0 };
    if v.abs() > half || u < -0.97 {
        return None;
    }
    Some(if (-0.55..0.1).contains(&u) && v.abs() < 0.55 {
        shade(cabin, 10)
    } else if v.abs() > half - 0.18 {
        [240, 240, 240] // gunwale
    } else {
        deck
    })
}

fn object(
    u: f32,
    v: f32,
    x: u32,
    y: u32,
    pattern: u32,
    a: [i32; 3],
    b: [i32; 3],
) -> Option<[i32; 3]> {
    match pattern {
        0 => {
            if u * u + v * v > 1.0 {
                return None;
            }
            Some(if ((x / 6) + (y / 6)).is_multiple_of(2) {
                a
            } else {
                b
            })
        }
        1 => {
            if !rounded_rect(u, v, 0.3, 0.3) {
                return None;
            }
            Some(if (x / 5).is_multiple_of(2) { a } else { b })
        }
        _ => {
            if u.abs() + v.abs() > 1.0 {
                return None;
            }
            Some(if u * u + v * v < 0.15 { b } else { a })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_a_solid_body() {
        for kind in [
            Kind::Car,
            Kind::Truck,
            Kind::Person,
            Kind::Boat,
            Kind::Object,
        ] {
            let s = Sprite::procedural(kind, [200, 30, 30], &mut SynthRng::new(1, 0));
            let covered = s.rgba.iter().filter(|p| p[3] != 0).count();
            let total = (s.w * s.h) as usize;
            assert!(covered * 2 > total, "{kind:?}: {covered}/{total} covered");
        }
    }
}
