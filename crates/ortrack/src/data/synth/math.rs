//! Portable arithmetic for the generator: a seeded ChaCha stream and trigonometry
//! built from IEEE basic operations only.
//!
//! Everything that influences a pixel or a box goes through these helpers. `f32`
//! addition, multiplication, division and `sqrt` are correctly rounded on every
//! IEEE-754 platform (Rust never contracts them into FMAs), whereas `sin`, `cos`,
//! `exp` and friends come from the platform's libm and may differ in the last bit
//! between machines; one differing bit can move a rasterised edge by a pixel.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A seeded random stream: ChaCha8 with an explicit stream number, so that
/// sequence `i` of seed `s` is the same on every machine and thread count.
pub(crate) struct SynthRng(ChaCha8Rng);

impl SynthRng {
    /// Stream `stream` of seed `seed`.
    pub(crate) fn new(seed: u64, stream: u64) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(stream);
        SynthRng(r)
    }

    /// An independent child stream (for one component of a scene), so that adding
    /// draws to one component does not shift the others.
    pub(crate) fn fork(&mut self, tag: u64) -> Self {
        let s = self.0.next_u64();
        SynthRng::new(s, tag)
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    pub(crate) fn next_u32(&mut self) -> u32 {
        self.0.next_u32()
    }

    /// Uniform in [0, 1), a multiple of 2^-24 (exact in `f32`).
    pub(crate) fn unit(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// Uniform in [lo, hi).
    pub(crate) fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in [0, n) (n > 0), by the multiply-shift method.
    pub(crate) fn below(&mut self, n: u32) -> u32 {
        ((self.next_u32() as u64 * n as u64) >> 32) as u32
    }

    /// Uniform integer in [lo, hi] (inclusive).
    pub(crate) fn int(&mut self, lo: i32, hi: i32) -> i32 {
        lo + self.below((hi - lo + 1) as u32) as i32
    }

    /// True with probability `p`.
    pub(crate) fn chance(&mut self, p: f32) -> bool {
        self.unit() < p
    }

    /// -1 or +1.
    pub(crate) fn sign(&mut self) -> f32 {
        if self.next_u32() & 1 == 0 {
            -1.0
        } else {
            1.0
        }
    }

    /// One element of a non-empty slice.
    pub(crate) fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len() as u32) as usize]
    }
}

const PI: f64 = std::f64::consts::PI;

/// `(sin a, cos a)` from range reduction and Taylor polynomials in `f64`
/// (error below 1e-12 on the reduced range [-pi/4, pi/4]), rounded to `f32`.
pub(crate) fn sin_cos(a: f32) -> (f32, f32) {
    let a = a as f64;
    // Quadrant: a = q * pi/2 + r, |r| <= pi/4. `round` is exact.
    let q = (a / (PI / 2.0)).round();
    let r = a - q * (PI / 2.0);
    let r2 = r * r;
    let s = r
        * (1.0
            + r2 * (-1.0 / 6.0
                + r2 * (1.0 / 120.0
                    + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362_880.0 + r2 * (-1.0 / 39_916_800.0))))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40_320.0 + r2 * (-1.0 / 3_628_800.0)))));
    let (s, c) = match (q as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    };
    (s as f32, c as f32)
}

/// Rotates the unit vector `(x, y)` by angle `a` and renormalises it.
pub(crate) fn rotate_unit(x: f32, y: f32, a: f32) -> (f32, f32) {
    let (s, c) = sin_cos(a);
    let nx = x * c - y * s;
    let ny = x * s + y * c;
    let n = (nx * nx + ny * ny).sqrt();
    (nx / n, ny / n)
}

/// Smooth 0..1 ramp (cubic smoothstep) of `t` clamped to [0, 1].
pub(crate) fn smoothstep(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Linear interpolation.
pub(crate) fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// A 32-bit integer hash of a lattice point (lowbias32-style finaliser).
pub(crate) fn hash2(x: u32, y: u32, seed: u32) -> u32 {
    let mut h =
        x.wrapping_mul(0x8da6_b343) ^ y.wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^= h >> 16;
    h
}

/// A piecewise-linear random signal over `frames` frames: knots every
/// `min_len..=max_len` frames with values in [lo, hi], eased between knots.
pub(crate) fn random_curve(
    rng: &mut SynthRng,
    frames: usize,
    min_len: i32,
    max_len: i32,
    lo: f32,
    hi: f32,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(frames);
    let mut a = rng.range(lo, hi);
    while out.len() < frames {
        let len = rng.int(min_len, max_len).max(1) as usize;
        let b = rng.range(lo, hi);
        for i in 0..len {
            if out.len() == frames {
                break;
            }
            out.push(lerp(a, b, smoothstep(i as f32 / len as f32)));
        }
        a = b;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against std's libm: agreement to 1e-6 (f32 rounding of both results).
    #[test]
    fn sin_cos_matches_std() {
        for i in -2000..=2000 {
            let a = i as f32 * 0.01;
            let (s, c) = sin_cos(a);
            assert!((s - a.sin()).abs() < 1e-6, "sin({a})");
            assert!((c - a.cos()).abs() < 1e-6, "cos({a})");
        }
    }

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u32> = (0..4)
            .map({
                let mut r = SynthRng::new(5, 1);
                move |_| r.next_u32()
            })
            .collect();
        let b: Vec<u32> = (0..4)
            .map({
                let mut r = SynthRng::new(5, 1);
                move |_| r.next_u32()
            })
            .collect();
        let c: Vec<u32> = (0..4)
            .map({
                let mut r = SynthRng::new(5, 2);
                move |_| r.next_u32()
            })
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn unit_and_below_stay_in_range() {
        let mut r = SynthRng::new(1, 0);
        for _ in 0..10_000 {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
            assert!(r.below(7) < 7);
            let k = r.int(-3, 3);
            assert!((-3..=3).contains(&k));
        }
    }
}
