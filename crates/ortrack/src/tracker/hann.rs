//! The cosine (Hann) window the tracker multiplies the score map by, with the
//! reference's exact float32 values.
//!
//! The reference (`hann1d(sz, centered=True)`) evaluates
//! `0.5 * (1 - cos(2 * pi * k / (sz + 1)))` for `k = 1..=sz` in float32 with
//! torch's vectorised cosine (SLEEF, accurate to 1 ulp rather than correctly
//! rounded), and takes the outer product in float32. For the paper's 16x16 map
//! one of the 16 values (k = 15) comes out two ulps away from what a correctly
//! rounded `cosf` gives, which would change the 2-D window in 31 places; the
//! 16-value table below is the reference's (read from the fixture `hann` tensor,
//! whose 256 values are exactly its outer product, as a test checks). Other
//! sizes use the same formula with Rust's `f32::cos`, which may differ from torch
//! by an ulp.

/// The reference's 1-D window for `sz = 16`, as float32 bit patterns.
const HANN16_BITS: [u32; 16] = [
    0x3d0a4c00, 0x3e05a0a0, 0x3e8de418, 0x3ee8611a, 0x3f230763, 0x3f4d2322, 0x3f6cd3ea, 0x3f7dd210,
    0x3f7dd210, 0x3f6cd3ea, 0x3f4d2322, 0x3f230763, 0x3ee8611d, 0x3e8de417, 0x3e05a0a6, 0x3d0a4c00,
];

/// The centred 1-D Hann window of length `n`: `0.5 * (1 - cos(2 pi k / (n + 1)))`,
/// `k = 1..=n` (no zero end points; the peak is shared by the two middle values).
pub fn hann1d(n: usize) -> Vec<f32> {
    if n == 16 {
        return HANN16_BITS.iter().map(|&b| f32::from_bits(b)).collect();
    }
    // torch: (2 * math.pi / (n + 1)) is a Python float, applied to a float32
    // tensor, so the product is float32.
    let step = (2.0 * std::f64::consts::PI / (n as f64 + 1.0)) as f32;
    (1..=n)
        .map(|k| 0.5f32 * (1.0f32 - (k as f32 * step).cos()))
        .collect()
}

/// The `n x n` window, row-major: `w[r * n + c] = hann1d[r] * hann1d[c]` in float32.
pub fn hann2d(n: usize) -> Vec<f32> {
    let h = hann1d(n);
    let mut out = Vec::with_capacity(n * n);
    for &r in &h {
        out.extend(h.iter().map(|&c| r * c));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_agrees_with_the_formula_to_two_ulps() {
        let step = (2.0 * std::f64::consts::PI / 17.0) as f32;
        for (k, &v) in hann1d(16).iter().enumerate() {
            let f = 0.5f32 * (1.0f32 - ((k + 1) as f32 * step).cos());
            // torch's SLEEF cosine is within 1 ulp of the true cosine; after
            // `1 - cos` and the halving that is at most 2 ulps of the result.
            assert!(
                (v.to_bits() as i64 - f.to_bits() as i64).abs() <= 2,
                "k={}",
                k + 1
            );
        }
        let h = hann1d(16);
        assert_eq!(h[7], h[8]);
        assert!(h.iter().all(|&v| v > 0.0 && v < 1.0));
    }

    #[test]
    fn other_sizes_are_symmetric_bell_shapes() {
        let h = hann1d(7);
        assert_eq!(h.len(), 7);
        assert!((h[3] - 1.0).abs() < 1e-6);
        for k in 0..3 {
            assert!((h[k] - h[6 - k]).abs() < 1e-6);
            assert!(h[k] < h[k + 1]);
        }
        assert_eq!(hann2d(7).len(), 49);
    }
}
