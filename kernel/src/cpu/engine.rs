//! `CpuSim` as an `Engine`: the trait's calls on the CPU backend's own methods.

use super::*;

impl Engine for CpuSim {
    fn info(&self) -> EngineInfo {
        EngineInfo { backend: wire::Backend::Cpu, precision: self.precision(), adapter: None, driver: None }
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
    fn model(&self) -> &Model {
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
    fn time(&self) -> f64 {
        self.time
    }
    fn kinetic_energy(&mut self) -> Result<f64, KernelError> {
        Ok(CpuSim::kinetic_energy(self))
    }
    fn wall_plane(&self, k: usize) -> (V3, V3) {
        CpuSim::wall_plane(self, k)
    }
    fn wall_load(&mut self, k: usize) -> Result<f64, KernelError> {
        Ok(CpuSim::wall_load(self, k))
    }
    fn set_wall_velocity(&mut self, k: usize, velocity: V3) -> Result<(), KernelError> {
        CpuSim::set_wall_velocity(self, k, velocity);
        Ok(())
    }
    fn remove_walls(&mut self) -> Result<(), KernelError> {
        CpuSim::remove_walls(self);
        Ok(())
    }
    fn displace(&mut self, by: &[V3]) -> Result<(), KernelError> {
        CpuSim::displace(self, by);
        Ok(())
    }
    fn set_viscous_damping(&mut self, kappa: Option<f64>) -> Result<(), KernelError> {
        self.model.viscous_damping_kappa = kappa;
        Ok(())
    }
}
