//! The GPU backend: the reference step of docs/physics.md §8 in WGSL compute shaders on
//! wgpu 30 (Vulkan), the same algorithm as `CpuSim` (ARCHITECTURE.md, "The step").
//!
//! - Precision modes (`Precision`): `f64` (needs SHADER_F64), `mixed` (positions,
//!   velocities and sums in f64, contact math in f32), `f32`.
//! - The shader is composed per scene from `contact.wgsl` (the contact laws, twins of
//!   the Rust functions) and `step.wgsl` (the passes), behind a header of constants:
//!   the precision types, the material's contact constants, the time step and the
//!   effect set. A law that is off is a constant-false branch the compiler removes, so
//!   it costs no work and no buffer traffic; pipelines are cached by source.
//! - Many steps per submit; the host reads back only the control words (errors, the
//!   first contact across the projectile/target split) at the end of each `advance`,
//!   and the ledger rows recorded on the GPU.
//! - The state of t = 0 (validation, initial contacts, forces of t = 0) is the
//!   kernel's `Start`, which the CPU backend starts from too; this backend reads
//!   nothing of the CPU's.
//!
//! Files: `adapter.rs` (adapters, the device, the pipeline cache), `shader.rs` (the
//! composed source and the twins' test entry), `sim.rs` (`GpuSim`: buffers, steps,
//! read-backs, and its `Engine` impl). The contact laws' WGSL lives beside their Rust
//! (`crate::laws`).

mod adapter;
mod parts;
mod shader;
mod sim;

pub use adapter::{adapters, AdapterInfo, Gpu, LAVAPIPE_ENV};
pub use shader::{eval_pair_twin, eval_twins, eval_wall_twin, source};
pub use sim::{GpuSim, State};

/// Candidates per particle (pairs within 2r(1 + skin/2)); 12 touch in a close packing.
pub const CANDIDATE_CAP: usize = 48;
/// Particles per hash-grid bucket.
pub const BUCKET_CAP: usize = 16;
/// Steps per queue submission.
const STEPS_PER_SUBMIT: u64 = 32;
/// Ledger rows held on the GPU between read-backs.
const LEDGER_CAP: u32 = 256;
const WG: u32 = 64;
const NQ: usize = 15;
const ROW: usize = 16;
const L_PARTIALS: usize = 16;

const EMPTY: u32 = u32::MAX;
const C_REBUILD: usize = 0;
const C_CHANGED: usize = 1;
const C_ERR_SLOTS: usize = 2;
const C_ERR_NONFINITE: usize = 3;
const C_ERR_CAND: usize = 4;
const C_ERR_BUCKET: usize = 5;
const C_STEP: usize = 6;
const C_ROWS: usize = 7;
const C_TOUCH: usize = 8;
const C_ERR_SLOT_STEP: usize = 10;
const NCTL: usize = 16;

/// The precision modes are the shared vocabulary's (`wire::Precision`); what each means
/// for the shaders is `ModeLayout`.
pub use wire::Precision;

/// The WGSL layout of a precision mode.
trait ModeLayout {
    /// WGSL types of the particle state P and of the contact math R.
    fn types(self) -> (&'static str, &'static str);
    /// Bytes of P and of R.
    fn sizes(self) -> (usize, usize);
    fn needs_f64(self) -> bool;
}

impl ModeLayout for Precision {
    fn types(self) -> (&'static str, &'static str) {
        match self {
            Precision::F64 => ("f64", "f64"),
            Precision::Mixed => ("f64", "f32"),
            Precision::F32 => ("f32", "f32"),
        }
    }
    fn sizes(self) -> (usize, usize) {
        match self {
            Precision::F64 => (8, 8),
            Precision::Mixed => (8, 4),
            Precision::F32 => (4, 4),
        }
    }
    fn needs_f64(self) -> bool {
        self != Precision::F32
    }
}

/// Loss accumulators per particle in `acc` (step.wgsl `PA`): the contacts formed and
/// viscous damping, and with walls the wall losses and the walls' work.
fn particle_accumulators(walls: usize) -> usize {
    if walls > 0 {
        4
    } else {
        2
    }
}

fn to_bytes(v: &[f64], bytes: usize) -> Vec<u8> {
    if bytes == 8 {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    } else {
        v.iter().flat_map(|x| (*x as f32).to_le_bytes()).collect()
    }
}

fn from_bytes(b: &[u8], bytes: usize) -> Vec<f64> {
    if bytes == 8 {
        b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
    } else {
        b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()
    }
}
