//! Which instruction set the CPU backend's contact pass runs on, chosen when the program
//! runs (one binary for every x86-64): AVX-512 where the machine has it, else AVX2,
//! else the generic build of the same lane code (SSE2), or the scalar reference law.
//! Every path gives the same bits (the floating-point policy is in `laws/lanes.rs`;
//! `kernel/tests/simd.rs` checks it), so the choice changes speed, never results.
//!
//! A new CPU engine takes the process's default path ([`default_path`]): the best the
//! machine has unless the program set another ([`set_default`]; the binary reads
//! `BOUNCEMAP_SIMD` = `auto` | `avx512` | `avx2` | `generic` | `scalar`, the kernel itself
//! reads no environment). A path the machine lacks is an error naming what it has.

use crate::KernelError;
use std::sync::atomic::{AtomicU8, Ordering};

/// The default path: 0 for the best the machine has, else 1 + its index in `ALL`.
static DEFAULT: AtomicU8 = AtomicU8::new(0);

/// The path new CPU engines take.
pub fn default_path() -> SimdPath {
    match DEFAULT.load(Ordering::Relaxed) {
        0 => SimdPath::best(),
        k => SimdPath::ALL[k as usize - 1],
    }
}

/// Make `path` the one new CPU engines take (a path the machine lacks is refused).
pub fn set_default(path: SimdPath) -> Result<(), KernelError> {
    path.require("BOUNCEMAP_SIMD")?;
    let k = SimdPath::ALL.iter().position(|p| *p == path).expect("in ALL");
    DEFAULT.store(k as u8 + 1, Ordering::Relaxed);
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimdPath {
    /// The scalar law, one contact at a time ([`crate::laws::pair_contact`]).
    Scalar,
    /// The lane code built for the baseline x86-64 (SSE2) or whatever the target is.
    Generic,
    /// The lane code built with AVX2.
    Avx2,
    /// The lane code built with AVX-512 (F, DQ, VL).
    Avx512,
}

impl SimdPath {
    pub const ALL: [SimdPath; 4] = [SimdPath::Avx512, SimdPath::Avx2, SimdPath::Generic, SimdPath::Scalar];

    pub fn name(self) -> &'static str {
        match self {
            SimdPath::Scalar => "scalar",
            SimdPath::Generic => "generic",
            SimdPath::Avx2 => "avx2",
            SimdPath::Avx512 => "avx512",
        }
    }

    /// Whether this machine can run the path.
    pub fn supported(self) -> bool {
        match self {
            SimdPath::Scalar | SimdPath::Generic => true,
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512vl")
            }
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => false,
        }
    }

    /// The fastest path this machine has.
    pub fn best() -> SimdPath {
        SimdPath::ALL.into_iter().find(|p| p.supported()).unwrap_or(SimdPath::Generic)
    }

    /// The paths this machine has, fastest first.
    pub fn available() -> Vec<SimdPath> {
        SimdPath::ALL.into_iter().filter(|p| p.supported()).collect()
    }

    /// A path by name (`auto` is the best the machine has); an error names the field,
    /// the allowed values and, for a path the machine lacks, the ones it has.
    pub fn parse(name: &str) -> Result<SimdPath, KernelError> {
        let name = name.trim();
        if name.is_empty() || name == "auto" {
            return Ok(SimdPath::best());
        }
        let Some(path) = SimdPath::ALL.into_iter().find(|p| p.name() == name) else {
            return Err(KernelError::invalid(
                "BOUNCEMAP_SIMD",
                format!("{name:?} is not one of auto, avx512, avx2, generic, scalar"),
            ));
        };
        path.require("BOUNCEMAP_SIMD")
    }

    /// This path if the machine has it; otherwise an error on `field` naming the paths
    /// it has.
    pub fn require(self, field: &str) -> Result<SimdPath, KernelError> {
        if self.supported() {
            return Ok(self);
        }
        let has: Vec<&str> = SimdPath::available().iter().map(|p| p.name()).collect();
        Err(KernelError::invalid(
            field,
            format!("{} is not supported by this CPU (it has: {})", self.name(), has.join(", ")),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_bad_names_are_refused() {
        for p in SimdPath::available() {
            assert_eq!(SimdPath::parse(p.name()).unwrap(), p);
        }
        assert_eq!(SimdPath::parse("auto").unwrap(), SimdPath::best());
        let e = SimdPath::parse("sse9").unwrap_err().to_string();
        assert!(e.contains("BOUNCEMAP_SIMD") && e.contains("avx512, avx2, generic, scalar"), "{e}");
        assert!(SimdPath::Scalar.supported() && SimdPath::Generic.supported());
    }
}
