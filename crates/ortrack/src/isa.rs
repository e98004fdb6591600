//! Run-time CPU-feature dispatch for the whole crate: which instruction set the
//! SIMD code (the fast engine's kernels, the synthetic benchmark's texture sampler)
//! may use.
//!
//! The binary is compiled for baseline x86-64 (or any other target); the SIMD bodies
//! are compiled with `#[target_feature]` and reached only through an [`Isa`], a token
//! that only detection can create: its field is private, so safe code cannot claim a
//! level the CPU lacks. [`Isa::detect_hardware`] requires *every* feature the bodies
//! of a level enable, so holding `Isa` of level [`IsaLevel::Avx512`] proves the CPU
//! runs AVX-512F/VL/DQ, AVX2 and FMA instructions.
//! Extensions that no level includes (AVX-VNNI, AVX-512 VNNI) are detected where
//! their kernels are chosen (the int8 GEMM), on top of the level a token proves.
//! `ORTRACK_ENGINE_ISA=avx512|avx2|scalar` caps the level (for testing the
//! fallbacks on a machine that has more); a cap is a downgrade of a detected token
//! ([`Isa::capped`]), never an upgrade.
//!
//! A token cannot be made from a level by hand:
//!
//! ```compile_fail,E0423
//! let isa = ortrack::Isa(ortrack::IsaLevel::Avx512);
//! ```
//!
//! only detected, then lowered:
//!
//! ```
//! use ortrack::{Isa, IsaLevel};
//! let isa = Isa::detect_hardware().capped(IsaLevel::Avx2);
//! assert!(isa.level() <= IsaLevel::Avx2);
//! ```

use std::fmt;

/// Environment variable that caps the instruction set the SIMD code uses.
pub const ISA_ENV: &str = "ORTRACK_ENGINE_ISA";

/// An instruction-set level (what a kernel family is compiled for), ordered from
/// the least to the most capable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum IsaLevel {
    /// Portable Rust, no explicit SIMD (any CPU).
    Scalar,
    /// x86-64 AVX2 + FMA (Haswell, Zen and later).
    Avx2,
    /// x86-64 AVX-512F + VL + DQ with AVX2 and FMA (Skylake-SP, Zen 4 and later).
    Avx512,
}

impl IsaLevel {
    /// Every level, lowest first.
    pub const ALL: [IsaLevel; 3] = [IsaLevel::Scalar, IsaLevel::Avx2, IsaLevel::Avx512];

    /// Parses `avx512`, `avx2` or `scalar` (any case, surrounding spaces ignored).
    pub fn parse(s: &str) -> Option<IsaLevel> {
        match s.trim().to_ascii_lowercase().as_str() {
            "avx512" => Some(IsaLevel::Avx512),
            "avx2" => Some(IsaLevel::Avx2),
            "scalar" => Some(IsaLevel::Scalar),
            _ => None,
        }
    }
}

impl fmt::Display for IsaLevel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            IsaLevel::Scalar => "scalar",
            IsaLevel::Avx2 => "avx2",
            IsaLevel::Avx512 => "avx512",
        })
    }
}

/// Proof that this CPU supports an instruction-set level.
///
/// Invariant (what every `unsafe` dispatch on it relies on): an `Isa` of level `L`
/// exists only if [`Isa::detect_hardware`] found every CPU feature the code of level
/// `L` is compiled with (see [`IsaLevel`]). The field is private and the only
/// constructors are detection ([`Isa::detect_hardware`], [`Isa::detect`]), the
/// always-valid [`Isa::scalar`] and the downgrade [`Isa::capped`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Isa(IsaLevel);

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl Isa {
    /// The portable level, valid on every CPU.
    pub const fn scalar() -> Isa {
        Isa(IsaLevel::Scalar)
    }

    /// The best level this CPU supports, checking every feature each level's code
    /// enables (cached after the first call).
    pub fn detect_hardware() -> Isa {
        static HW: std::sync::OnceLock<IsaLevel> = std::sync::OnceLock::new();
        Isa(*HW.get_or_init(hardware_level))
    }

    /// The level the crate uses: the hardware's, capped by `$ORTRACK_ENGINE_ISA` if
    /// set (an unknown value is ignored with a warning).
    pub fn detect() -> Isa {
        let hw = Isa::detect_hardware();
        match std::env::var(ISA_ENV) {
            Ok(v) => match IsaLevel::parse(&v) {
                Some(want) => hw.capped(want),
                None => {
                    tracing::warn!("{ISA_ENV}={v:?} is not avx512, avx2 or scalar; ignored");
                    hw
                }
            },
            Err(_) => hw,
        }
    }

    /// This token lowered to at most `level` (a downgrade is always valid: each
    /// level's features include the lower levels').
    pub fn capped(self, level: IsaLevel) -> Isa {
        Isa(self.0.min(level))
    }

    /// The detected token lowered to each level in turn, deduplicated: every level
    /// this CPU can run, lowest first (for tests of every path).
    pub fn all_supported() -> Vec<Isa> {
        let hw = Isa::detect_hardware();
        let mut v: Vec<Isa> = IsaLevel::ALL.iter().map(|&l| hw.capped(l)).collect();
        v.dedup();
        v
    }

    /// The level this token proves.
    pub fn level(self) -> IsaLevel {
        self.0
    }

    /// Width of one packed weight panel of the fast engine's GEMM (columns of the
    /// right-hand operand processed by one microkernel call): two vector registers.
    pub fn panel_width(self) -> usize {
        match self.0 {
            IsaLevel::Avx512 => 32,
            IsaLevel::Avx2 | IsaLevel::Scalar => 16,
        }
    }

    /// Rows of the left-hand operand one GEMM microkernel call processes.
    pub fn tile_rows(self) -> usize {
        match self.0 {
            IsaLevel::Avx512 => 8,
            IsaLevel::Avx2 => 6,
            IsaLevel::Scalar => 4,
        }
    }
}

/// The best level whose every feature the CPU reports.
fn hardware_level() -> IsaLevel {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        let avx2 = has!("avx2") && has!("fma");
        if avx2 && has!("avx512f") && has!("avx512vl") && has!("avx512dq") {
            return IsaLevel::Avx512;
        }
        if avx2 {
            return IsaLevel::Avx2;
        }
    }
    IsaLevel::Scalar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn caps_only_lower_the_detected_level() {
        let hw = Isa::detect_hardware();
        for l in IsaLevel::ALL {
            let c = hw.capped(l);
            assert!(c.level() <= l && c.level() <= hw.level());
            assert_eq!(c.capped(IsaLevel::Avx512), c, "a cap never raises");
        }
        let all = Isa::all_supported();
        assert_eq!(all[0], Isa::scalar());
        assert_eq!(*all.last().unwrap(), hw);
    }

    #[test]
    fn levels_parse_from_their_names() {
        for l in IsaLevel::ALL {
            assert_eq!(
                IsaLevel::parse(&format!(" {} ", l.to_string().to_uppercase())),
                Some(l)
            );
        }
        assert_eq!(IsaLevel::parse("sse2"), None);
    }
}
