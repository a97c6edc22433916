//! `--backend cpu|gpu [--adapter …] [--precision …]` for the commands that run the
//! kernel, and `bouncemap gpus`.

use anyhow::{bail, Result};
use clap::Args;
use kernel::gpu::{Gpu, Precision};
use kernel::Backend;

#[derive(Args, Debug, Clone)]
pub struct BackendArgs {
    /// cpu (f64 reference, rayon) or gpu (wgpu, Vulkan).
    #[arg(long, default_value = "cpu")]
    pub backend: wire::Backend,
    /// GPU adapter: index, PCI bus id or part of the name, as `bouncemap gpus` lists
    /// them (default: the first).
    #[arg(long)]
    pub adapter: Option<String>,
    /// Precision: f64 (the default; on a GPU it needs SHADER_F64), mixed (f64 positions
    /// and distances, f32 contact math; CPU or GPU) or f32 (GPU only).
    #[arg(long)]
    pub precision: Option<Precision>,
}

impl BackendArgs {
    pub fn resolve(&self) -> Result<Backend> {
        match self.backend {
            wire::Backend::Cpu => {
                if self.adapter.is_some() {
                    bail!("--adapter needs --backend gpu");
                }
                if let Some(p) = self.precision.filter(|p| !wire::Backend::Cpu.precisions().contains(p)) {
                    bail!("--precision {p}: the cpu backend runs f64 or mixed (f32 needs --backend gpu)");
                }
                Ok(Backend::cpu(self.precision.unwrap_or(Precision::F64))?)
            }
            wire::Backend::Gpu => {
                let precision = self.precision.unwrap_or(Precision::F64);
                let gpu = Gpu::open(self.adapter.as_deref())?;
                gpu.require(precision).map_err(|e| match e {
                    kernel::KernelError::Invalid { field, message } => anyhow::anyhow!("--{field} {message}"),
                    e => e.into(),
                })?;
                Ok(Backend::Gpu { gpu, precision })
            }
        }
    }
}

/// `bouncemap gpus`: the adapters, as JSON.
pub fn gpus() -> Result<()> {
    let list = kernel::gpu::adapters();
    println!("{}", serde_json::to_string_pretty(&list)?);
    if list.is_empty() {
        eprintln!("no Vulkan adapter found (without a GPU, install Mesa's lavapipe: mesa-vulkan-drivers)");
    }
    Ok(())
}
