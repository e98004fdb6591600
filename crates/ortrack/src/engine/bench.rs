//! Measuring a network: forward latency statistics and peak memory, as printed
//! by `ortrack bench`, and the host's multiply-add peak they are compared with
//! ([`fma_peak`], [`peak_fraction`]).

use std::time::Instant;

use serde::Serialize;

use crate::network::NetworkError;
use crate::network::{HeadMaps, TrackingNetwork};

/// Latency statistics over timed forward passes, in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Median.
    pub median: f64,
    /// 10th percentile.
    pub p10: f64,
    /// 90th percentile.
    pub p90: f64,
}

impl Latency {
    /// Statistics of `samples_ms` (nearest-rank percentiles); `None` if empty.
    pub fn from_samples(samples_ms: &[f64]) -> Option<Latency> {
        if samples_ms.is_empty() {
            return None;
        }
        let mut s = samples_ms.to_vec();
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)];
        Some(Latency {
            median: at(0.5),
            p10: at(0.1),
            p90: at(0.9),
        })
    }
}

/// Deterministic normalised inputs of the right sizes for `net` (a smooth pattern
/// plus hash noise in about [-2, 2], like normalised crops).
pub fn synthetic_inputs(net: &dyn TrackingNetwork) -> (Vec<f32>, Vec<f32>) {
    let cfg = net.config();
    let gen = |side: usize, seed: u32| -> Vec<f32> {
        (0..3 * side * side)
            .map(|i| {
                let (c, p) = (i / (side * side), i % (side * side));
                let (y, x) = ((p / side) as f32, (p % side) as f32);
                let h = (i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 24;
                ((x * 0.05 + c as f32).sin() + (y * 0.07).cos()) * 0.8
                    + (h as f32 / 255.0 - 0.5) * 0.4
            })
            .collect()
    };
    (gen(cfg.template_size, 1), gen(cfg.search_size, 2))
}

/// Why [`time_forward`] stopped.
#[derive(Debug, thiserror::Error)]
pub enum TimingError {
    /// A forward pass failed.
    #[error(transparent)]
    Network(#[from] NetworkError),
    /// A signal arrived ([`crate::cancel`]) before a pass.
    #[error(transparent)]
    Interrupted(#[from] crate::cancel::Interrupted),
}

/// Runs `warmup` untimed then `iters` timed forward passes on
/// [`synthetic_inputs`]; returns each timed pass's milliseconds and calls
/// `after_each` with the network after every timed pass (e.g. to collect a
/// per-stage profile). Polls [`crate::cancel`] before every pass, so a long
/// run stops at Ctrl-C.
pub fn time_forward<N: TrackingNetwork>(
    net: &mut N,
    warmup: usize,
    iters: usize,
    mut after_each: impl FnMut(&N),
) -> Result<Vec<f64>, TimingError> {
    let (z, x) = synthetic_inputs(&*net);
    let mut out = HeadMaps::default();
    for _ in 0..warmup {
        crate::cancel::check()?;
        net.forward(&z, &x, &mut out)?;
    }
    let mut ms = Vec::with_capacity(iters.min(1 << 20));
    for _ in 0..iters {
        crate::cancel::check()?;
        let t = Instant::now();
        net.forward(&z, &x, &mut out)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        after_each(net);
    }
    Ok(ms)
}

/// Peak resident memory of this process in MiB (`VmHWM` of `/proc/self/status`);
/// `None` where that file does not exist (non-Linux).
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub use super::kernel_bench::kernel_report;
pub use super::peak::{fma_peak, peak_fraction, PeakFlops};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=11).rev().map(f64::from).collect();
        let l = Latency::from_samples(&v).unwrap();
        assert_eq!((l.p10, l.median, l.p90), (2.0, 6.0, 10.0));
        assert!(Latency::from_samples(&[]).is_none());
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn peak_rss_is_read_on_linux() {
        let mb = peak_rss_mb().unwrap();
        assert!(mb > 0.1 && mb < 1e6, "{mb}");
    }
}
