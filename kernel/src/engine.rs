//! One interface over the backends, so that scenes and collisions run on either:
//! `Backend::Cpu` (the f64 reference) or `Backend::Gpu` (wgpu, a precision mode).

use crate::ledger::LedgerRow;
use crate::material::Derived;
use crate::math::V3;
use crate::{CpuSim, KernelError, Scene};
use serde::Serialize;

/// What a run needs to see of the state between pieces.
pub struct Snapshot {
    pub pos: Vec<V3>,
    pub vel: Vec<V3>,
    pub omega: Vec<V3>,
    /// Contact pairs (i < j), sorted.
    pub pairs: Vec<(usize, usize)>,
}

/// Which backend, precision and adapter produced a result.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EngineInfo {
    pub backend: String,
    pub precision: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adapter: Option<String>,
}

pub trait Engine: Send {
    fn info(&self) -> EngineInfo;
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn dt(&self) -> f64;
    /// Steps a scene's duration needs.
    fn steps_for(&self, duration_s: f64) -> u64 {
        (duration_s / self.dt()).round() as u64
    }
    fn derived(&self) -> &Derived;
    fn material(&self) -> &crate::Material;
    fn model(&self) -> &crate::cpu::Model;
    fn step_count(&self) -> u64;
    /// Run `steps` steps.
    fn advance(&mut self, steps: u64) -> Result<(), KernelError>;
    fn ledger_row(&mut self) -> Result<LedgerRow, KernelError>;
    fn snapshot(&mut self) -> Result<Snapshot, KernelError>;
    /// The state as a scene that resumes the run.
    fn final_state(&mut self, template: &Scene) -> Result<Scene, KernelError>;
    /// Monomers below `split` form one body: `touched_step` reports the first step
    /// with a contact between the two bodies.
    fn set_split(&mut self, split: usize);
    fn touched_step(&mut self) -> Result<Option<u64>, KernelError>;
    fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) -> Result<(), KernelError>;
}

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

impl Engine for CpuSim {
    fn info(&self) -> EngineInfo {
        EngineInfo { backend: "cpu".into(), precision: "f64".into(), adapter: None }
    }
    fn len(&self) -> usize {
        CpuSim::len(self)
    }
    fn dt(&self) -> f64 {
        self.dt
    }
    fn derived(&self) -> &Derived {
        &self.derived
    }
    fn material(&self) -> &crate::Material {
        &self.material
    }
    fn model(&self) -> &crate::cpu::Model {
        &self.model
    }
    fn step_count(&self) -> u64 {
        self.step_count
    }
    fn advance(&mut self, steps: u64) -> Result<(), KernelError> {
        for _ in 0..steps {
            self.step()?;
        }
        Ok(())
    }
    fn ledger_row(&mut self) -> Result<LedgerRow, KernelError> {
        Ok(CpuSim::ledger_row(self))
    }
    fn snapshot(&mut self) -> Result<Snapshot, KernelError> {
        Ok(Snapshot {
            pos: self.positions().to_vec(),
            vel: self.velocities().to_vec(),
            omega: self.angular_velocities().to_vec(),
            pairs: self.contact_pairs(),
        })
    }
    fn final_state(&mut self, template: &Scene) -> Result<Scene, KernelError> {
        Ok(CpuSim::final_state(self, template))
    }
    fn set_split(&mut self, split: usize) {
        CpuSim::set_split(self, split)
    }
    fn touched_step(&mut self) -> Result<Option<u64>, KernelError> {
        Ok(CpuSim::touched_step(self))
    }
    fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) -> Result<(), KernelError> {
        CpuSim::restore_counters(self, step_count, row);
        Ok(())
    }
}

#[cfg(feature = "gpu")]
impl Engine for crate::gpu::GpuSim {
    fn info(&self) -> EngineInfo {
        EngineInfo {
            backend: "gpu".into(),
            precision: self.precision.name().into(),
            adapter: Some(self.adapter().name.clone()),
        }
    }
    fn len(&self) -> usize {
        crate::gpu::GpuSim::len(self)
    }
    fn dt(&self) -> f64 {
        self.dt
    }
    fn derived(&self) -> &Derived {
        &self.derived
    }
    fn material(&self) -> &crate::Material {
        &self.material
    }
    fn model(&self) -> &crate::cpu::Model {
        &self.model
    }
    fn step_count(&self) -> u64 {
        self.step_count
    }
    fn advance(&mut self, steps: u64) -> Result<(), KernelError> {
        crate::gpu::GpuSim::advance(self, steps, 0).map(|_| ())
    }
    fn ledger_row(&mut self) -> Result<LedgerRow, KernelError> {
        crate::gpu::GpuSim::ledger_row(self)
    }
    fn snapshot(&mut self) -> Result<Snapshot, KernelError> {
        let s = self.state()?;
        Ok(Snapshot { pos: s.pos, vel: s.vel, omega: s.omega, pairs: self.contact_pairs()? })
    }
    fn final_state(&mut self, template: &Scene) -> Result<Scene, KernelError> {
        crate::gpu::GpuSim::final_state(self, template)
    }
    fn set_split(&mut self, split: usize) {
        crate::gpu::GpuSim::set_split(self, split)
    }
    fn touched_step(&mut self) -> Result<Option<u64>, KernelError> {
        Ok(crate::gpu::GpuSim::touched_step(self))
    }
    fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) -> Result<(), KernelError> {
        crate::gpu::GpuSim::restore_counters(self, step_count, row)
    }
}

/// Run `steps` steps of a scene on any engine, a ledger row every `record_every`
/// steps and at both ends (as `CpuSim::run`). `progress` sees each row.
pub fn run_scene(
    sim: &mut dyn Engine,
    steps: u64,
    record_every: u64,
    mut progress: impl FnMut(&LedgerRow),
) -> Result<crate::RunOutcome, KernelError> {
    let record_every = record_every.max(1);
    let first = sim.ledger_row()?;
    progress(&first);
    let mut ledger = vec![first];
    let mut done = 0;
    while done < steps {
        let piece = record_every.min(steps - done);
        sim.advance(piece)?;
        done += piece;
        let row = sim.ledger_row()?;
        if !(row.e_total.is_finite() && row.e_kin.is_finite()) {
            return Err(KernelError::NonFinite { step: sim.step_count(), what: "energy ledger".into() });
        }
        progress(&row);
        ledger.push(row);
    }
    Ok(crate::RunOutcome {
        steps,
        simulated_time_s: steps as f64 * sim.dt(),
        stop_reason: crate::StopReason::Duration,
        contacts: ledger.last().map(|r| r.contacts).unwrap_or(0),
        energy_error_rel: crate::ledger::energy_error_rel(&ledger),
        ledger,
    })
}
