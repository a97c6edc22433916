//! Which backend a scene or collision runs on, and creating its engine.

use crate::cpu::CpuSim;
use crate::engine::{Engine, EngineState};
use crate::{KernelError, Scene};

/// The backend a scene or collision runs on.
#[derive(Clone)]
pub enum Backend {
    /// The CPU in f64, the reference.
    Cpu,
    /// The CPU with the contact math in f32 (`CpuSim::set_precision`).
    CpuMixed,
    #[cfg(feature = "gpu")]
    Gpu { gpu: crate::gpu::Gpu, precision: crate::gpu::Precision },
}

impl Backend {
    /// The CPU backend in `precision` (f64 or mixed; f32 is the GPU's alone).
    pub fn cpu(precision: wire::Precision) -> Result<Backend, KernelError> {
        match precision {
            wire::Precision::F64 => Ok(Backend::Cpu),
            wire::Precision::Mixed => Ok(Backend::CpuMixed),
            p => Err(KernelError::Invalid {
                field: "precision".into(),
                message: format!("the cpu backend runs f64 or mixed, got {p} (f32 is the gpu's)"),
            }),
        }
    }

    pub fn create(&self, scene: &Scene) -> Result<Box<dyn Engine>, KernelError> {
        match self {
            Backend::Cpu => Ok(Box::new(CpuSim::new(scene)?)),
            Backend::CpuMixed => {
                let mut sim = CpuSim::new(scene)?;
                sim.set_precision(wire::Precision::Mixed)?;
                Ok(Box::new(sim))
            }
            #[cfg(feature = "gpu")]
            Backend::Gpu { gpu, precision } => Ok(Box::new(crate::gpu::GpuSim::new(gpu, scene, *precision)?)),
        }
    }

    /// An engine on this backend where a captured one stood (`EngineState::take`).
    pub fn resume(&self, state: &EngineState) -> Result<Box<dyn Engine>, KernelError> {
        let mut sim = self.create(&state.state)?;
        sim.restore_counters(state.step, &state.counters)?;
        if let Some(sums) = &state.exact_sums {
            sim.restore_exact_sums(sums)?;
        }
        Ok(sim)
    }
}
