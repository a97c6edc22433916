//! One interface over the backends (`Engine`, implemented beside each backend), so
//! that scenes and collisions run on either; `run_scene` runs a scene on any of them.
//! Which backend to create is `crate::backend::Backend`.

use crate::ledger::LedgerRow;
use crate::material::Derived;
use crate::math::V3;
use crate::model::Model;
use crate::{KernelError, Scene};
use serde::Serialize;

/// What a run needs to see of the state between pieces.
pub struct Snapshot {
    pub pos: Vec<V3>,
    pub vel: Vec<V3>,
    pub omega: Vec<V3>,
    /// Contact pairs (i < j), sorted.
    pub pairs: Vec<(usize, usize)>,
}

/// Which backend, precision and adapter produced a result (shared with the wire).
pub use wire::provenance::EngineInfo;

/// Why a run stopped (a scene runs for its duration; collisions have their own rule).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    Duration,
}

#[derive(Clone, Debug, Serialize)]
pub struct RunOutcome {
    pub steps: u64,
    pub simulated_time_s: f64,
    pub stop_reason: StopReason,
    pub contacts: usize,
    pub energy_error_rel: f64,
    pub ledger: Vec<LedgerRow>,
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
    fn model(&self) -> &Model;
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
    /// Running sums a ledger row does not show exactly (the GPU's compensated totals:
    /// value and compensation per channel), for a checkpoint; None where the row does.
    fn exact_sums(&mut self) -> Result<Option<Vec<f64>>, KernelError> {
        Ok(None)
    }
    /// Simulated time now (s).
    fn time(&self) -> f64;
    /// Kinetic energy, translational and rotational (J).
    fn kinetic_energy(&mut self) -> Result<f64, KernelError> {
        Ok(self.ledger_row()?.kinetic())
    }
    /// Where wall `k` is now (its reference point) and its unit normal.
    fn wall_plane(&self, k: usize) -> (V3, V3);
    /// The normal load on wall `k` (N): its contacts' normal forces of the last step,
    /// positive when the particles press on it.
    fn wall_load(&mut self, k: usize) -> Result<f64, KernelError>;
    /// Give wall `k` a new constant velocity from now on; the wall stays where it is.
    fn set_wall_velocity(&mut self, k: usize, velocity: V3) -> Result<(), KernelError>;
    /// Take every wall away at once, booking what their contacts hold as wall losses.
    fn remove_walls(&mut self) -> Result<(), KernelError>;
    /// Move monomers by `by[i]` without touching velocities or contact state.
    fn displace(&mut self, by: &[V3]) -> Result<(), KernelError>;
    /// Global viscous damping κ from now on (§7; None: off).
    fn set_viscous_damping(&mut self, kappa: Option<f64>) -> Result<(), KernelError>;
    /// Put back what `exact_sums` gave (after `restore_counters`).
    fn restore_exact_sums(&mut self, _sums: &[f64]) -> Result<(), KernelError> {
        Ok(())
    }
}

/// An engine's state to resume from: its final state, its step count, the ledger row
/// of that step (the booked energies a resumed run continues from) and, where the
/// backend keeps them, its exact running sums (a resume on the same backend then
/// continues bit for bit; on another it continues from the row): `Backend::resume`.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct EngineState {
    pub state: Scene,
    pub step: u64,
    pub counters: LedgerRow,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact_sums: Option<Vec<f64>>,
}

impl EngineState {
    /// Capture `sim`. It reads a ledger row, which on the GPU folds the losses booked
    /// since the last row into the totals: take it where the run reads a row anyway (a
    /// check), or the resumed run's sums differ in the last bits from one not stopped.
    pub fn take(sim: &mut dyn Engine, template: &Scene) -> Result<EngineState, KernelError> {
        let counters = sim.ledger_row()?;
        Ok(EngineState {
            exact_sums: sim.exact_sums()?,
            state: sim.final_state(template)?,
            step: sim.step_count(),
            counters,
        })
    }
}

/// Run `steps` steps of a scene on any engine, a ledger row every `record_every`
/// steps and at both ends (as `CpuSim::run`). `progress` sees each row.
pub fn run_scene(
    sim: &mut dyn Engine,
    steps: u64,
    record_every: u64,
    mut progress: impl FnMut(&LedgerRow),
) -> Result<RunOutcome, KernelError> {
    let record_every = record_every.max(1);
    let first = sim.ledger_row()?;
    check_finite(sim, &first)?;
    progress(&first);
    let mut ledger = vec![first];
    let mut done = 0;
    while done < steps {
        let piece = record_every.min(steps - done);
        sim.advance(piece)?;
        done += piece;
        let row = sim.ledger_row()?;
        check_finite(sim, &row)?;
        progress(&row);
        ledger.push(row);
    }
    Ok(RunOutcome {
        steps,
        simulated_time_s: steps as f64 * sim.dt(),
        stop_reason: StopReason::Duration,
        contacts: ledger.last().map(|r| r.contacts).unwrap_or(0),
        energy_error_rel: crate::ledger::energy_error_rel(&ledger),
        ledger,
    })
}

/// A ledger row that is not finite ends the run: a `NonFinite` error naming the step
/// and the first particle whose position, velocity or angular velocity is not finite
/// (or, when they all are, the energies that are not: overlapping monomers give a NaN
/// potential before they move). A NaN would otherwise pass every later comparison.
pub fn check_finite(sim: &mut dyn Engine, row: &LedgerRow) -> Result<(), KernelError> {
    let energies = [
        ("e_total", row.e_total),
        ("e_kin", row.e_kin),
        ("e_rot", row.e_rot),
        ("u_normal", row.u_normal),
        ("u_roll", row.u_roll),
        ("u_slide", row.u_slide),
        ("u_twist", row.u_twist),
    ];
    if energies.iter().all(|(_, e)| e.is_finite()) {
        return Ok(());
    }
    let step = sim.step_count();
    let s = sim.snapshot()?;
    let bad = |v: &V3| !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite());
    let particle = (0..s.pos.len()).find(|&i| bad(&s.pos[i]) || bad(&s.vel[i]) || bad(&s.omega[i]));
    let what = match particle {
        Some(i) => format!(
            "particle {i}: position {:?} m, velocity {:?} m/s, angular velocity {:?} rad/s",
            s.pos[i].to_array(),
            s.vel[i].to_array(),
            s.omega[i].to_array()
        ),
        None => {
            let names: Vec<String> =
                energies.iter().filter(|(_, e)| !e.is_finite()).map(|(n, e)| format!("{n} = {e}")).collect();
            format!(
                "the energy ledger ({}) with every position and velocity finite: monomers at the same place?",
                names.join(", ")
            )
        }
    };
    Err(KernelError::NonFinite { step, what })
}
