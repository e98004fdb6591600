//! A network whose head maps are perturbed by a known relative amount: the
//! sensitivity study behind the int8 accuracy numbers.
//!
//! A tracking benchmark scores whole trajectories, and a trajectory can part from
//! another at one frame where a small change in the maps flips a decision (which
//! cell wins, whether the confidence clears a guard). How large a change that takes
//! is a property of the tracker and the sequences, not of any arithmetic: running
//! the same fp32 network with its maps multiplied by `1 + eps u` (`u` in `[-1, 1]`)
//! at a few `eps` shows how far AUC moves from perturbations of that size alone,
//! the yardstick for a quantised network's changes (`bench/int8_accuracy.py`).

use super::{HeadMaps, ModelConfig, NetworkError, TrackingNetwork};

/// `inner`, with every head-map value `v` replaced by `v (1 + eps u)`.
///
/// `u` in `[-1, 1)` is a hash of the value's bits and its index in its map, so a
/// run is reproducible and two maps that differ anywhere get unrelated noise.
/// Scores and sizes stay inside their clamp range `[1e-4, 1 - 1e-4]`.
#[derive(Debug)]
pub struct Perturbed<N> {
    inner: N,
    eps: f32,
}

impl<N: TrackingNetwork> Perturbed<N> {
    /// Wraps `inner`; `eps` is the largest relative change ([`check_eps`]).
    pub fn new(inner: N, eps: f32) -> Result<Self, NetworkError> {
        check_eps(eps)?;
        Ok(Self { inner, eps })
    }
}

/// Checks that `eps` is a relative size: finite, in `[0, 1)`.
pub fn check_eps(eps: f32) -> Result<(), NetworkError> {
    if eps.is_finite() && (0.0..1.0).contains(&eps) {
        Ok(())
    } else {
        Err(NetworkError::Setting(format!(
            "map perturbation {eps} is not a relative size in [0, 1)"
        )))
    }
}

/// Uniform in `[-1, 1)` from the value's bits, its index and the map's salt.
fn unit_noise(v: f32, i: usize, salt: u32) -> f32 {
    let mut h = v.to_bits() ^ (i as u32).wrapping_mul(0x9E37_79B9) ^ salt;
    // The 32-bit finaliser of MurmurHash3: every input bit reaches every output bit.
    h ^= h >> 16;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 13;
    h = h.wrapping_mul(0xC2B2_AE35);
    h ^= h >> 16;
    (h >> 8) as f32 / (1u32 << 23) as f32 - 1.0
}

impl<N: TrackingNetwork> TrackingNetwork for Perturbed<N> {
    fn config(&self) -> &ModelConfig {
        self.inner.config()
    }

    fn forward(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
    ) -> Result<(), NetworkError> {
        self.inner.forward(template, search, out)?;
        let eps = self.eps;
        let (lo, hi) = (1e-4f32, 1.0 - 1e-4);
        for (salt, map, clamp) in [
            (0x51u32, &mut out.score, true),
            (0x52, &mut out.size, true),
            (0x53, &mut out.offset, false),
        ] {
            for (i, v) in map.iter_mut().enumerate() {
                let p = *v * (1.0 + eps * unit_noise(*v, i, salt));
                *v = if clamp { p.clamp(lo, hi) } else { p };
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Returns fixed maps.
    #[derive(Debug)]
    struct Fixed(ModelConfig, HeadMaps);
    impl TrackingNetwork for Fixed {
        fn config(&self) -> &ModelConfig {
            &self.0
        }
        fn forward(
            &mut self,
            _: &[f32],
            _: &[f32],
            out: &mut HeadMaps,
        ) -> Result<(), NetworkError> {
            out.clone_from(&self.1);
            Ok(())
        }
    }

    fn maps() -> HeadMaps {
        let mut m = HeadMaps::zeros(8);
        for (i, v) in m.score.iter_mut().enumerate() {
            *v = 0.01 + 0.015 * i as f32;
        }
        for (i, v) in m.size.iter_mut().enumerate() {
            *v = 0.05 + 0.007 * i as f32;
        }
        for (i, v) in m.offset.iter_mut().enumerate() {
            *v = -0.505 + 0.01 * i as f32;
        }
        m
    }

    #[test]
    fn changes_each_value_by_at_most_eps_relative_and_is_reproducible() {
        let want = maps();
        let cfg = ModelConfig::ortrack_d_deit();
        let eps = 1e-3;
        let mut net = Perturbed::new(Fixed(cfg, want.clone()), eps).unwrap();
        let (mut a, mut b) = (HeadMaps::default(), HeadMaps::default());
        net.forward(&[], &[], &mut a).unwrap();
        net.forward(&[], &[], &mut b).unwrap();
        assert_eq!(a, b, "the same maps get the same noise");
        let mut rel = Vec::new();
        for (got, w) in [
            (&a.score, &want.score),
            (&a.size, &want.size),
            (&a.offset, &want.offset),
        ] {
            for (g, w) in got.iter().zip(w) {
                rel.push((g - w) / w);
            }
        }
        let max = rel.iter().fold(0.0f32, |m, r| m.max(r.abs()));
        assert!(max <= eps * 1.0001, "largest relative change {max}");
        // The noise uses its range: spread over both signs, not all tiny.
        assert!(max > 0.8 * eps, "largest relative change {max}");
        assert!(rel.iter().any(|&r| r > 0.3 * eps) && rel.iter().any(|&r| r < -0.3 * eps));
        let mean = rel.iter().sum::<f32>() / rel.len() as f32;
        assert!(mean.abs() < 0.2 * eps, "mean relative change {mean}");
    }

    #[test]
    fn zero_eps_is_the_identity_and_bad_eps_is_refused() {
        let want = maps();
        let mut net =
            Perturbed::new(Fixed(ModelConfig::ortrack_d_deit(), want.clone()), 0.0).unwrap();
        let mut got = HeadMaps::default();
        net.forward(&[], &[], &mut got).unwrap();
        assert_eq!(got, want);
        for bad in [-1e-3, 1.0, f32::NAN, f32::INFINITY] {
            let e = Perturbed::new(Fixed(ModelConfig::ortrack_d_deit(), maps()), bad).unwrap_err();
            assert!(e.to_string().contains("map perturbation"), "{e}");
        }
    }
}
