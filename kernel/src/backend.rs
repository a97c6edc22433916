//! Which backend a scene or collision runs on, and creating its engine.

use crate::cpu::CpuSim;
use crate::engine::{Engine, EngineState};
use crate::{KernelError, Scene};

/// The backend a scene or collision runs on.
#[derive(Clone)]
pub enum Backend {
    Cpu,
    #[cfg(feature = "gpu")]
    Gpu {
        gpu: crate::gpu::Gpu,
        precision: crate::gpu::Precision,
    },
}

impl Backend {
    pub fn create(&self, scene: &Scene) -> Result<Box<dyn Engine>, KernelError> {
        match self {
            Backend::Cpu => Ok(Box::new(CpuSim::new(scene)?)),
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
