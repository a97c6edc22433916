//! Which backend a scene or collision runs on, and creating its engine.

use crate::cpu::CpuSim;
use crate::engine::Engine;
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
}
