//! Runtime CPU-feature dispatch: which instruction set the engine's kernels use.
//!
//! The binary is compiled for baseline x86-64 (or any other target); the SIMD
//! kernels are compiled with `#[target_feature]` and chosen once, at network
//! construction, from what the CPU reports. `ORTRACK_ENGINE_ISA=avx512|avx2|scalar`
//! forces a lower level (for testing the fallbacks on a machine that has more).

use std::fmt;

/// Environment variable that caps the instruction set the engine uses.
pub const ISA_ENV: &str = "ORTRACK_ENGINE_ISA";

/// The instruction-set level a kernel family is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// Portable Rust, no explicit SIMD (any CPU).
    Scalar,
    /// x86-64 AVX2 + FMA (Haswell and later).
    Avx2,
    /// x86-64 AVX-512F (Skylake-SP and later).
    Avx512,
}

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        })
    }
}

impl Isa {
    /// The best level this CPU supports.
    pub fn detect_hardware() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx2;
            }
        }
        Isa::Scalar
    }

    /// The level the engine uses: the hardware's, capped by `$ORTRACK_ENGINE_ISA`
    /// if set (an unknown value is ignored with a warning).
    pub fn detect() -> Isa {
        let hw = Isa::detect_hardware();
        match std::env::var(ISA_ENV) {
            Ok(v) => match Isa::parse(&v) {
                Some(want) => want.min(hw),
                None => {
                    tracing::warn!("{ISA_ENV}={v:?} is not avx512, avx2 or scalar; ignored");
                    hw
                }
            },
            Err(_) => hw,
        }
    }

    /// Parses `avx512`, `avx2` or `scalar`.
    pub fn parse(s: &str) -> Option<Isa> {
        match s.trim().to_ascii_lowercase().as_str() {
            "avx512" => Some(Isa::Avx512),
            "avx2" => Some(Isa::Avx2),
            "scalar" => Some(Isa::Scalar),
            _ => None,
        }
    }

    /// `self` if the CPU supports it, else the best supported level below it.
    pub fn supported(self) -> Isa {
        self.min(Isa::detect_hardware())
    }

    /// Width of one packed weight panel (columns of the right-hand GEMM operand
    /// processed by one microkernel call): two vector registers.
    pub fn panel_width(self) -> usize {
        match self {
            Isa::Avx512 => 32,
            Isa::Avx2 | Isa::Scalar => 16,
        }
    }

    /// Rows of the left-hand operand one microkernel call processes.
    pub fn tile_rows(self) -> usize {
        match self {
            Isa::Avx512 => 8,
            Isa::Avx2 => 6,
            Isa::Scalar => 4,
        }
    }
}
