//! bouncemap's physics kernel: the monomer contact model of docs/physics.md (Dominik &
//! Tielens 1997; Wada et al. 2007; Seizinger, Speith & Kley 2012), its CPU backend,
//! and the energy ledger. Sans-IO: no files, no network.

pub mod aggregate;
pub mod backend;
pub mod builders;
pub mod collision;
pub mod cpu;
pub mod engine;
pub mod frames;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod jkr;
pub mod laws;
pub mod ledger;
pub mod material;
pub mod math;
pub mod model;
pub mod neighbours;
pub mod rng;
pub mod scene;
pub mod simd;
pub mod start;
pub mod team;
pub mod threshold;

pub use backend::Backend;
pub use cpu::CpuSim;
pub use engine::{Engine, EngineInfo, RunOutcome, StopReason};
pub use ledger::LedgerRow;
pub use material::{Derived, Material, TwistModulus};
pub use scene::Scene;

/// Contact slots per particle (ARCHITECTURE.md, "Invariants"): 12 is the kissing number of equal spheres,
/// so 16 leaves room for overlapping packings; more is an error, never corruption.
pub const CONTACT_SLOTS: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum KernelError {
    #[error("invalid {field}: {message}")]
    Invalid { field: String, message: String },
    #[error(
        "time step dt_s = {dt_s:e} s exceeds the limit 0.05 T_s = {limit_s:e} s \
         (T_s = 2π√(m/k_s), the period of the sliding spring); lower dt_s or set allow_large_dt"
    )]
    TimeStepTooLarge { dt_s: f64, limit_s: f64 },
    #[error(
        "particle {particle} needs more than {slots} contact slots at step {step} \
         (the packing is denser than equal spheres allow: overlapping input?)"
    )]
    ContactOverflow { particle: usize, slots: usize, step: u64 },
    #[error("non-finite state at step {step}: {what}")]
    NonFinite { step: u64, what: String },
    /// The caller's progress callback asked to stop (a worker shutting down).
    #[error("stopped by the caller")]
    Stopped,
    #[error("GPU: {message}")]
    Gpu { message: String },
}

impl KernelError {
    pub fn invalid(field: &str, message: impl Into<String>) -> KernelError {
        KernelError::Invalid { field: field.to_string(), message: message.into() }
    }
}
