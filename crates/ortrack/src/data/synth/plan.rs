//! The script of one sequence, decided before any pixel is drawn: camera path
//! (pan, zoom, rotation, jitter, abrupt moves), target path (speed changes, turns,
//! leaving the view and coming back), distractors, illumination and the occluders
//! placed on the target's path so that each crossing has the planned fraction and
//! duration.
// The generator's angle ranges are +-3.14159, not pi: every synthetic scene (and the
// committed benchmark figures) depends on these exact values.
#![allow(clippy::approx_constant)]

use super::math::{random_curve, rotate_unit, sin_cos, smoothstep, SynthRng};
use super::sprite::{jitter, Kind, Sprite};
use super::OcclusionLevel;

/// Camera of one frame: image pixel `p` sees world point
/// `centre + scale * R(angle) * (p - image_centre)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Camera {
    pub(crate) cx: f32,
    pub(crate) cy: f32,
    /// World pixels per image pixel (altitude).
    pub(crate) scale: f32,
    pub(crate) sin: f32,
    pub(crate) cos: f32,
}

impl Camera {
    /// World point to image coordinates, for an image of `w` x `h`.
    pub(crate) fn to_image(self, wx: f32, wy: f32, w: f32, h: f32) -> (f32, f32) {
        let (dx, dy) = (wx - self.cx, wy - self.cy);
        let ix = (self.cos * dx + self.sin * dy) / self.scale;
        let iy = (-self.sin * dx + self.cos * dy) / self.scale;
        (ix + w * 0.5, iy + h * 0.5)
    }
    /// World direction to image direction (unit length preserved).
    pub(crate) fn dir_to_image(&self, x: f32, y: f32) -> (f32, f32) {
        (self.cos * x + self.sin * y, -self.sin * x + self.cos * y)
    }
}

/// Where an object is: world centre, unit heading, and a width factor (the
/// object's own aspect change).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Pose {
    pub(crate) x: f32,
    pub(crate) y: f32,
    pub(crate) hx: f32,
    pub(crate) hy: f32,
    pub(crate) stretch: f32,
}

/// An object with its sprite and size (world pixels per sprite pixel).
pub(crate) struct Actor {
    pub(crate) sprite: Sprite,
    pub(crate) scale: f32,
    pub(crate) poses: Vec<Pose>,
}

/// Static scene elements drawn above the targets.
pub(crate) enum Occluder {
    /// A tree crown: a union of discs `(x, y, r)` in world pixels.
    Crown {
        discs: Vec<[f32; 3]>,
        colour: [i32; 3],
        seed: u32,
    },
    /// A rectangle centred at `(cx, cy)` with axis `a` = `(ux, uy)` (half length
    /// `ha`) and axis `b` perpendicular to it (half length `hb`).
    Rect {
        cx: f32,
        cy: f32,
        ux: f32,
        uy: f32,
        ha: f32,
        hb: f32,
        kind: RectKind,
    },
}

/// What a rectangular occluder is.
#[derive(Clone, Copy, Debug)]
pub(crate) enum RectKind {
    /// A building seen from above, its edge crossing the target's path.
    Roof([i32; 3]),
    /// A pole or mast, thin and long.
    Pole,
    /// A road bridge / overpass spanning the scene.
    Bridge,
}

/// The shape of an occlusion event.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Shape {
    Crown,
    Building,
    Pole,
    Bridge,
}

/// One planned crossing of an occluder over the target.
#[derive(Clone, Copy, Debug)]
pub(crate) struct OcclusionEvent {
    pub(crate) shape: Shape,
    /// Planned peak hidden fraction (1 = full occlusion).
    pub(crate) fraction: f32,
    /// Planned number of frames during which the target is (partly) hidden.
    pub(crate) duration: usize,
    /// First frame of the straight-line window around the crossing.
    pub(crate) window_start: usize,
}

/// Straight-motion margin before and after a crossing.
const MARGIN: usize = 4;

/// Everything needed to render the frames of one sequence.
pub(crate) struct Plan {
    pub(crate) cameras: Vec<Camera>,
    pub(crate) target: Actor,
    pub(crate) distractors: Vec<Actor>,
    pub(crate) occluders: Vec<Occluder>,
    /// Occluders' tree-crown shadows are drawn on the ground (offset, darker).
    pub(crate) gains: Vec<f32>,
    /// Per frame: motion-blur length in pixels and whether it is horizontal.
    pub(crate) blur: Vec<Option<(u32, bool)>>,
    pub(crate) events: Vec<OcclusionEvent>,
    pub(crate) class: &'static str,
}

struct LevelParams {
    per_100: f32,
    frac: (f32, f32),
    full_p: f32,
    dur: (i32, i32),
}

fn level_params(level: OcclusionLevel) -> Option<LevelParams> {
    match level {
        OcclusionLevel::None => None,
        OcclusionLevel::Light => Some(LevelParams {
            per_100: 0.8,
            frac: (0.15, 0.45),
            full_p: 0.0,
            dur: (8, 24),
        }),
        OcclusionLevel::Moderate => Some(LevelParams {
            per_100: 1.0,
            frac: (0.3, 0.8),
            full_p: 0.3,
            dur: (12, 36),
        }),
        OcclusionLevel::Heavy => Some(LevelParams {
            per_100: 1.4,
            frac: (0.5, 0.95),
            full_p: 0.6,
            dur: (16, 48),
        }),
        OcclusionLevel::Mixed => unreachable!("resolved per sequence"),
    }
}

/// Inputs of the planner that come from the configuration and assets.
pub(crate) struct PlanInputs<'a> {
    pub(crate) frames: usize,
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) level: OcclusionLevel,
    pub(crate) out_of_view: bool,
    pub(crate) motion_blur: bool,
    /// Procedural kind, or a user sprite.
    pub(crate) kind: Kind,
    pub(crate) user_sprite: Option<&'a Sprite>,
    pub(crate) ground_mean: &'a dyn Fn(f32, f32) -> [i32; 3],
}

enum Window {
    Occlusion(usize),
    OutOfView {
        start: usize,
        ramp: usize,
        hold: usize,
    },
}

impl Plan {
    pub(crate) fn new(rng: &mut SynthRng, inp: &PlanInputs) -> Plan {
        let n = inp.frames;
        let (w, h) = (inp.width as f32, inp.height as f32);
        let unit = w / 640.0;
        let mut r_app = rng.fork(1);
        let mut r_sched = rng.fork(2);
        let mut r_target = rng.fork(3);
        let mut r_cam = rng.fork(4);
        let mut r_dis = rng.fork(5);
        let mut r_occ = rng.fork(6);

        // --- Appearance -------------------------------------------------------
        let start = (r_app.range(0.0, 4096.0), r_app.range(0.0, 4096.0));
        let (sprite, class) = match inp.user_sprite {
            Some(s) => (s.clone(), "object"),
            None => {
                // One sequence in four has a camouflaged target: its colour is
                // taken from the ground around its start (background clutter).
                let colour = if r_app.chance(0.25) {
                    jitter(&mut r_app, (inp.ground_mean)(start.0, start.1), 12)
                } else {
                    super::sprite::body_colour(&mut r_app)
                };
                (
                    Sprite::procedural(inp.kind, colour, &mut r_app),
                    inp.kind.class(),
                )
            }
        };
        let length = match inp.user_sprite {
            Some(_) => 30.0,
            None => inp.kind.length(),
        } * unit.sqrt()
            * r_app.range(0.85, 1.2);
        let tscale = length / sprite.w as f32;
        let width_w = sprite.h as f32 * tscale;
        let rigid =
            matches!(inp.kind, Kind::Car | Kind::Truck | Kind::Boat) && inp.user_sprite.is_none();
        let (v_lo, v_hi) = match inp.kind {
            Kind::Person => (0.3, 1.4),
            Kind::Object => (0.4, 2.5),
            _ => (0.6, 4.0),
        };
        let (v_lo, v_hi) = (v_lo * unit, v_hi * unit);

        // --- Schedule of occlusion and out-of-view windows --------------------
        let first = 16.min(n);
        let mut windows: Vec<(usize, Window)> = Vec::new(); // (length, what)
        let mut events = Vec::new();
        if let Some(p) = level_params(inp.level) {
            let count =
                ((n as f32 * p.per_100 / 100.0).round() as usize).max(if n >= 30 { 1 } else { 0 });
            for _ in 0..count {
                let full = r_sched.chance(p.full_p);
                let fraction = if full {
                    1.0
                } else {
                    r_sched.range(p.frac.0, p.frac.1)
                };
                let duration = (r_sched.int(p.dur.0, p.dur.1) as usize).min((n / 3).max(4));
                let shape = if full {
                    *r_sched.pick(&[Shape::Crown, Shape::Building, Shape::Bridge])
                } else if fraction <= 0.35 {
                    *r_sched.pick(&[Shape::Pole, Shape::Crown, Shape::Building])
                } else {
                    *r_sched.pick(&[Shape::Crown, Shape::Building])
                };
                events.push(OcclusionEvent {
                    shape,
                    fraction,
                    duration,
                    window_start: 0,
                });
                windows.push((duration + 2 * MARGIN, Window::Occlusion(events.len() - 1)));
            }
        }
        if inp.out_of_view && n >= 40 {
            let ramp = (n / 12).clamp(6, 14);
            let hold = (r_sched.int(6, 36) as usize).min(n / 8).max(3);
            windows.push((
                2 * ramp + hold + ramp,
                Window::OutOfView {
                    start: 0,
                    ramp,
                    hold,
                },
            ));
        }
        let avail = n.saturating_sub(first + 2);
        while windows.iter().map(|w| w.0).sum::<usize>() > avail && !windows.is_empty() {
            let (_, what) = windows.pop().expect("non-empty");
            if let Window::Occlusion(i) = what {
                events.truncate(i);
            }
        }
        // Shuffle (Fisher-Yates) and spread the free frames randomly between windows.
        for i in (1..windows.len()).rev() {
            let j = r_sched.below(i as u32 + 1) as usize;
            windows.swap(i, j);
        }
        let free = avail - windows.iter().map(|w| w.0).sum::<usize>();
        let weights: Vec<f32> = (0..=windows.len())
            .map(|_| r_sched.range(0.2, 1.0))
            .collect();
        let wsum: f32 = weights.iter().sum();
        let mut cursor = first;
        for (k, win) in windows.iter_mut().enumerate() {
            cursor += (free as f32 * weights[k] / wsum) as usize;
            match &mut win.1 {
                Window::Occlusion(i) => events[*i].window_start = cursor,
                Window::OutOfView { start, .. } => *start = cursor,
            }
            cursor += win.0;
        }
        let in_occlusion_window = |t: usize| {
            events
                .iter()
                .position(|e| t >= e.window_start && t < e.window_start + e.duration + 2 * MARGIN)
        };

        // One seed per event: the speed at the window start and the occluder
        // placed afterwards replay the same draws, so they describe one geometry.
        let event_seeds: Vec<u64> = events.iter().map(|_| r_occ.next_u64()).collect();

        // --- Target path -----------------------------------------------------
        let stretch_curve = if rigid {
            vec![1.0; n]
        } else {
            random_curve(&mut r_target, n, 30, 90, 0.8, 1.2)
        };
        let (s0, c0) = sin_cos(r_target.range(-3.14159, 3.14159));
        let (mut hx, mut hy) = (c0, s0);
        let (mut x, mut y) = start;
        let mut speed = r_target.range(v_lo, v_hi);
        let mut goal_speed = speed;
        let mut turn = 0.0f32;
        let mut seg_left = 0i32;
        let mut stretch_hold: Option<f32> = None;
        let mut poses = Vec::with_capacity(n);
        // `t` is the frame: it indexes several per-frame curves and the windows.
        #[allow(clippy::needless_range_loop)]
        for t in 0..n {
            let stretch;
            match in_occlusion_window(t) {
                Some(i) => {
                    let e = events[i];
                    if t == e.window_start {
                        let st = stretch_curve[t];
                        stretch_hold = Some(st);
                        let ww = width_w * st;
                        speed = event_speed(e, length, ww, &mut SynthRng::new(event_seeds[i], 0))
                            .clamp(0.3 * unit, 6.0 * unit);
                    }
                    stretch = stretch_hold.unwrap_or(1.0);
                    turn = 0.0;
                    seg_left = 0;
                }
                None => {
                    stretch_hold = None;
                    stretch = stretch_curve[t];
                    if seg_left <= 0 {
                        seg_left = r_target.int(25, 110);
                        goal_speed = if r_target.chance(0.12) {
                            v_lo * 0.3
                        } else {
                            r_target.range(v_lo, v_hi)
                        };
                        turn = if r_target.chance(0.4) {
                            0.0
                        } else {
                            r_target.sign() * r_target.range(0.004, 0.04)
                        };
                    }
                    seg_left -= 1;
                    speed += (goal_speed - speed) * 0.06;
                    if turn != 0.0 {
                        (hx, hy) = rotate_unit(hx, hy, turn);
                    }
                }
            }
            poses.push(Pose {
                x,
                y,
                hx,
                hy,
                stretch,
            });
            x += hx * speed;
            y += hy * speed;
        }

        // --- Occluders on the path -------------------------------------------
        let mut occluders = Vec::new();
        for (i, e) in events.iter().enumerate() {
            let mut r = SynthRng::new(event_seeds[i], 0);
            let centre = (e.window_start + MARGIN + e.duration / 2).min(n - 1);
            let p = poses[centre];
            let ww = width_w * p.stretch;
            occluders.push(place_occluder(*e, p, length, ww, &mut r));
        }

        // --- Camera ----------------------------------------------------------
        let zoom = random_curve(&mut r_cam, n, 40, 140, 0.75, 1.45);
        let rot = random_curve(&mut r_cam, n, 50, 160, -0.14, 0.14);
        let off_x = random_curve(&mut r_cam, n, 40, 120, -0.15 * w, 0.15 * w);
        let off_y = random_curve(&mut r_cam, n, 40, 120, -0.15 * h, 0.15 * h);
        let jerks: Vec<usize> = if n >= 30 && r_cam.chance(0.5) {
            (0..(n / 150).max(1))
                .map(|_| r_cam.int(first as i32 + 5, n as i32 - 3) as usize)
                .collect()
        } else {
            Vec::new()
        };
        let ov = windows.iter().find_map(|w| match w.1 {
            Window::OutOfView { start, ramp, hold } => Some((start, ramp, hold)),
            _ => None,
        });
        let ov_dir = (r_cam.chance(0.5), r_cam.sign());
        let mut cameras = Vec::with_capacity(n);
        let (mut cx, mut cy) = (poses[0].x, poses[0].y);
        let mut jerk_left = 0;
        let mut jerk_step = (0.0f32, 0.0f32);
        for t in 0..n {
            let s = zoom[t];
            let a = rot[t] + r_cam.range(-0.003, 0.003);
            let (sn, cs) = sin_cos(a);
            // Wanted target position in the image, relative to the centre.
            let settle = smoothstep(t as f32 / 30.0);
            let (mut ox, mut oy) = (off_x[t] * settle, off_y[t] * settle);
            if let Some((st, ramp, hold)) = ov {
                // Push the target out of view: its whole extent beyond the border.
                let push = if t < st {
                    0.0
                } else if t < st + ramp {
                    smoothstep((t - st) as f32 / ramp as f32)
                } else if t < st + 2 * ramp + hold {
                    if t < st + ramp + hold {
                        1.0
                    } else {
                        1.0 - smoothstep((t - st - ramp - hold) as f32 / ramp as f32)
                    }
                } else {
                    0.0
                };
                let reach = length / s * 1.5 + 24.0 * unit;
                if ov_dir.0 {
                    ox += ov_dir.1 * push * (w * 0.5 + reach) * 1.6;
                } else {
                    oy += ov_dir.1 * push * (h * 0.5 + reach) * 1.6;
                }
            }
            // Camera centre: the target minus the wanted offset (rotated, scaled).
            let p = poses[t];
            let gx = p.x - s * (cs * ox - sn * oy);
            let gy = p.y - s * (sn * ox + cs * oy);
            if t == 0 {
                (cx, cy) = (gx, gy);
            } else {
                cx += (gx - cx) * 0.14;
                cy += (gy - cy) * 0.14;
            }
            if jerks.contains(&t) {
                jerk_left = 3;
                let m = r_cam.range(25.0, 45.0) * unit * s;
                let (js, jc) = sin_cos(r_cam.range(-3.14159, 3.14159));
                jerk_step = (jc * m, js * m);
            }
            if jerk_left > 0 {
                jerk_left -= 1;
                cx += jerk_step.0;
                cy += jerk_step.1;
            }
            let j = 0.7 * unit * s;
            cameras.push(Camera {
                cx: cx + r_cam.range(-j, j),
                cy: cy + r_cam.range(-j, j),
                scale: s,
                sin: sn,
                cos: cs,
            });
        }

        // --- Distractors: look-alikes moving near the target -----------------
        let count = r_dis.int(0, 4) as usize;
        let mut distractors = Vec::with_capacity(count);
        for k in 0..count {
            let mut r = r_dis.fork(k as u64);
            let g = [
                r.range(0.82, 1.18),
                r.range(0.82, 1.18),
                r.range(0.82, 1.18),
            ];
            let dsprite = match inp.user_sprite {
                Some(s) => s.recoloured(g),
                None => Sprite::procedural(inp.kind, jitter(&mut r, sprite.mean, 25), &mut r),
            };
            let reach = length * 4.0;
            let dx = random_curve(&mut r, n, 60, 160, -reach, reach);
            let dy = random_curve(&mut r, n, 60, 160, -reach, reach);
            let mut dposes: Vec<Pose> = Vec::with_capacity(n);
            let (mut dhx, mut dhy) = (hx, hy);
            let min_d = length * 1.6;
            for t in 0..n {
                let (mut ox, mut oy) = (dx[t], dy[t]);
                let d = (ox * ox + oy * oy).sqrt();
                if d < min_d {
                    // Keep a gap: push radially out (or sideways if on top).
                    if d > 1e-3 {
                        ox *= min_d / d;
                        oy *= min_d / d;
                    } else {
                        ox = min_d;
                    }
                }
                let (px, py) = (poses[t].x + ox, poses[t].y + oy);
                if let Some(prev) = dposes.last() {
                    let (vx, vy) = (px - prev.x, py - prev.y);
                    let v = (vx * vx + vy * vy).sqrt();
                    if v > 0.05 * unit {
                        (dhx, dhy) = (vx / v, vy / v);
                    }
                }
                dposes.push(Pose {
                    x: px,
                    y: py,
                    hx: dhx,
                    hy: dhy,
                    stretch: 1.0,
                });
            }
            if let Some(p1) = dposes.get(1).copied() {
                dposes[0].hx = p1.hx;
                dposes[0].hy = p1.hy;
            }
            distractors.push(Actor {
                sprite: dsprite,
                scale: tscale * r.range(0.9, 1.1),
                poses: dposes,
            });
        }

        // --- Scenery: trees and roofs away from the target's path ------------
        let scenery = (n / 25).clamp(2, 14);
        for _ in 0..scenery {
            for _attempt in 0..12 {
                let t = r_occ.below(n as u32) as usize;
                let cam = cameras[t];
                let (px, py) = (
                    cam.cx + r_occ.range(-0.7, 0.7) * w * cam.scale,
                    cam.cy + r_occ.range(-0.7, 0.7) * h * cam.scale,
                );
                let radius = r_occ.range(1.2, 3.0) * 14.0 * unit;
                let clear = radius * 1.3 + length;
                let hits = poses.iter().step_by(2).any(|q| {
                    let (dx, dy) = (q.x - px, q.y - py);
                    dx * dx + dy * dy < clear * clear
                });
                if !hits {
                    occluders.push(crown(px, py, radius, &mut r_occ));
                    break;
                }
            }
        }

        // --- Illumination and blur ------------------------------------------
        let mut r_light = rng.fork(7);
        let mut gains = random_curve(&mut r_light, n, 60, 200, 0.92, 1.08);
        if n >= 30 && r_light.chance(0.35) {
            // A cloud shadow (or a bright break) passing over the scene.
            let depth = if r_light.chance(0.7) {
                -r_light.range(0.3, 0.45)
            } else {
                r_light.range(0.2, 0.3)
            };
            let len = r_light.int(16, 60).min(n as i32 / 2) as usize;
            let st = r_light.below((n - len) as u32) as usize;
            for (i, g) in gains.iter_mut().enumerate().skip(st).take(len) {
                let u = (i - st) as f32 / len as f32;
                let bump = smoothstep(if u < 0.5 { u * 2.0 } else { 2.0 - u * 2.0 });
                *g *= 1.0 + depth * bump;
            }
        }
        let blur = (0..n)
            .map(|t| {
                if !inp.motion_blur || t == 0 {
                    return None;
                }
                let (a, b) = (cameras[t - 1], cameras[t]);
                let (dx, dy) = b.dir_to_image(b.cx - a.cx, b.cy - a.cy);
                let (dx, dy) = (dx / b.scale, dy / b.scale);
                let m = (dx * dx + dy * dy).sqrt();
                let len = (m * 0.8).round() as u32;
                (len >= 2).then(|| (len.min(15), dx.abs() >= dy.abs()))
            })
            .collect();

        let target = Actor {
            sprite,
            scale: tscale,
            poses,
        };
        Plan {
            cameras,
            target,
            distractors,
            occluders,
            gains,
            blur,
            events,
            class,
        }
    }
}

/// The along-path extent of the occluder the event will place (world pixels),
/// chosen here from the event's own stream so that `place_occluder` (which
/// replays the stream) builds the same geometry; and from it the target speed
/// that makes the crossing last `duration` frames.
fn event_speed(e: OcclusionEvent, length: f32, width: f32, r: &mut SynthRng) -> f32 {
    let g = geometry(e, length, width, r);
    (g.along + length) / e.duration.max(1) as f32
}

struct Geometry {
    /// Extent along the path that hides some of the target.
    along: f32,
    /// Offset of the occluder centre across the path.
    across: f32,
    /// Size across the path (or the radius for crowns).
    size: f32,
}

fn geometry(e: OcclusionEvent, length: f32, width: f32, r: &mut SynthRng) -> Geometry {
    let f = e.fraction;
    match e.shape {
        Shape::Crown => {
            let half_diag = 0.5 * (length * length + width * width).sqrt();
            let radius = if f >= 1.0 {
                half_diag * r.range(1.2, 1.8)
            } else {
                length.max(width) * r.range(0.8, 1.5)
            };
            // Edge of the disc at `f` of the target's width across the path.
            let across = if f >= 1.0 {
                0.0
            } else {
                radius + width * 0.5 - f * width
            };
            let chord = 2.0 * (radius * radius - across * across).max(0.0).sqrt();
            Geometry {
                along: chord,
                across,
                size: radius,
            }
        }
        Shape::Building => {
            let depth = width * r.range(3.0, 8.0);
            let edge = if f >= 1.0 {
                -width * 0.5 - width * 0.4
            } else {
                width * 0.5 - f * width
            };
            let along = length * r.range(0.6, 2.5) + if f >= 1.0 { length * 1.2 } else { 0.0 };
            Geometry {
                along,
                across: edge + depth * 0.5,
                size: depth,
            }
        }
        Shape::Pole => {
            let thick = (f * length).max(1.5);
            Geometry {
                along: thick,
                across: 0.0,
                size: width * r.range(5.0, 12.0),
            }
        }
        Shape::Bridge => {
            let along = length * r.range(1.6, 3.0);
            Geometry {
                along,
                across: 0.0,
                size: 4000.0,
            }
        }
    }
}

fn place_occluder(
    e: OcclusionEvent,
    p: Pose,
    length: f32,
    width: f32,
    r: &mut SynthRng,
) -> Occluder {
    let g = geometry(e, length, width, r);
    let side = r.sign();
    let (nx, ny) = (-p.hy * side, p.hx * side);
    match e.shape {
        Shape::Crown => {
            let (cx, cy) = (p.x + nx * g.across, p.y + ny * g.across);
            crown_at(cx, cy, g.size, (nx, ny), r)
        }
        Shape::Building => {
            let colour = [r.int(90, 190), r.int(80, 150), r.int(70, 140)];
            Occluder::Rect {
                cx: p.x + nx * g.across,
                cy: p.y + ny * g.across,
                ux: p.hx,
                uy: p.hy,
                ha: g.along * 0.5,
                hb: g.size * 0.5,
                kind: RectKind::Roof(colour),
            }
        }
        Shape::Pole => {
            // A long thin mast across the path, offset so that it starts beside it.
            let off = g.size * 0.5 - width;
            Occluder::Rect {
                cx: p.x + nx * off,
                cy: p.y + ny * off,
                ux: p.hx,
                uy: p.hy,
                ha: g.along * 0.5,
                hb: g.size * 0.5,
                kind: RectKind::Pole,
            }
        }
        Shape::Bridge => Occluder::Rect {
            cx: p.x,
            cy: p.y,
            ux: p.hx,
            uy: p.hy,
            ha: g.along * 0.5,
            hb: g.size * 0.5,
            kind: RectKind::Bridge,
        },
    }
}

/// A tree crown at `(cx, cy)`: the main disc of `radius` and smaller lobes on the
/// side away from `away` (the target's path lies towards `-away`).
fn crown_at(cx: f32, cy: f32, radius: f32, away: (f32, f32), r: &mut SynthRng) -> Occluder {
    let mut discs = vec![[cx, cy, radius]];
    for _ in 0..r.int(2, 5) {
        let (s, c) = sin_cos(r.range(-1.4, 1.4));
        // Rotate `away` by the lobe angle: lobes stay on the far half.
        let (dx, dy) = (away.0 * c - away.1 * s, away.0 * s + away.1 * c);
        let d = radius * r.range(0.45, 0.7);
        discs.push([cx + dx * d, cy + dy * d, radius * r.range(0.4, 0.6)]);
    }
    let colour = [r.int(40, 70), r.int(75, 110), r.int(35, 55)];
    Occluder::Crown {
        discs,
        colour,
        seed: r.next_u32(),
    }
}

fn crown(cx: f32, cy: f32, radius: f32, r: &mut SynthRng) -> Occluder {
    let (s, c) = sin_cos(r.range(-3.14159, 3.14159));
    crown_at(cx, cy, radius, (c, s), r)
}
