//! `bouncemap simulate`: a scene file run on a backend, the result and its energy ledger
//! as JSON.

use crate::{backend, thread_pool};
use anyhow::{Context, Result};
use kernel::{LedgerRow, Scene};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Serialize)]
pub struct SimulateResult {
    pub steps: u64,
    pub simulated_time_s: f64,
    pub wall_time_s: f64,
    pub monomer_steps_per_s: f64,
    pub stop_reason: kernel::StopReason,
    pub contacts: usize,
    pub energy_error_rel: f64,
    /// `--energy-tolerance`, and whether the run met it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub energy_tolerance: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub within_tolerance: Option<bool>,
    pub monomers: usize,
    pub provenance: Provenance,
    pub ledger: Vec<LedgerRow>,
}

#[derive(Serialize)]
pub struct Provenance {
    pub code_version: &'static str,
    /// Backend, precision and adapter.
    #[serde(flatten)]
    pub engine: kernel::EngineInfo,
    pub threads: usize,
    pub dt_s: f64,
    pub material: kernel::Material,
    pub model: kernel::model::Model,
}

fn progress_printer(total_steps: u64) -> impl FnMut(&LedgerRow) {
    let mut bar = crate::progress::Progress::new(total_steps, "steps", "simulate");
    move |row: &LedgerRow| {
        let line = format!("t = {:.3e} s  contacts {}  E_kin {:.3e} J", row.time_s, row.contacts, row.e_kin);
        if row.step >= total_steps {
            bar.finish(format!("simulate: {} steps, {line}", row.step));
        } else {
            bar.set(row.step, format!("{line}  (step {} of {total_steps})", row.step));
        }
    }
}

pub fn simulate(
    scene_path: PathBuf,
    out: Option<PathBuf>,
    final_state: Option<PathBuf>,
    threads: Option<usize>,
    energy_tolerance: Option<f64>,
    backend: backend::BackendArgs,
) -> Result<()> {
    if let Some(t) = energy_tolerance.filter(|t| !wire::accuracy::tolerance_in_range(*t)) {
        anyhow::bail!(
            "--energy-tolerance (the largest energy error relative to the largest kinetic energy) must lie in {}, got {t}",
            wire::accuracy::tolerance_range_words()
        );
    }
    let backend = backend.resolve()?;
    let text = std::fs::read_to_string(&scene_path).with_context(|| format!("reading {}", scene_path.display()))?;
    let scene = Scene::from_json(&text).with_context(|| format!("scene {}", scene_path.display()))?;
    let pool = thread_pool(threads)?;
    let result = pool.install(|| -> Result<(SimulateResult, Box<dyn kernel::Engine>)> {
        let mut sim = backend.create(&scene).with_context(|| format!("scene {}", scene_path.display()))?;
        let steps = sim.steps_for(scene.duration_s);
        let t0 = Instant::now();
        let outcome =
            kernel::engine::run_scene(sim.as_mut(), steps, scene.record_every_steps, progress_printer(steps))?;
        let wall = t0.elapsed().as_secs_f64();
        let result = SimulateResult {
            steps: outcome.steps,
            simulated_time_s: outcome.simulated_time_s,
            wall_time_s: wall,
            monomer_steps_per_s: if wall > 0.0 { (sim.len() as f64 * steps as f64) / wall } else { 0.0 },
            stop_reason: outcome.stop_reason,
            contacts: outcome.contacts,
            energy_error_rel: outcome.energy_error_rel,
            energy_tolerance,
            within_tolerance: energy_tolerance.map(|t| outcome.energy_error_rel <= t),
            monomers: sim.len(),
            provenance: Provenance {
                code_version: env!("CARGO_PKG_VERSION"),
                engine: sim.info(),
                threads: rayon::current_num_threads(),
                dt_s: sim.dt(),
                material: sim.material().clone(),
                model: *sim.model(),
            },
            ledger: outcome.ledger,
        };
        Ok((result, sim))
    })?;
    let (result, mut sim) = result;
    if let Some(path) = final_state {
        let state = sim.final_state(&scene)?;
        std::fs::write(&path, serde_json::to_string(&state)?).with_context(|| format!("writing {}", path.display()))?;
    }
    let json = serde_json::to_string_pretty(&result)?;
    match out {
        Some(path) => std::fs::write(&path, json).with_context(|| format!("writing {}", path.display()))?,
        None => println!("{json}"),
    }
    if let (Some(t), Some(false)) = (result.energy_tolerance, result.within_tolerance) {
        eprintln!(
            "simulate: the energy error {:.3e} is over the tolerance {t:.3e} (a smaller dt_s in the scene lowers it)",
            result.energy_error_rel
        );
        std::process::exit(3);
    }
    Ok(())
}
