//! `bench map`: a small bouncing map on this machine (the validation of the
//! collisions issue), as CSV and SVG.

use anyhow::{bail, Context, Result};
use bouncemap::aggregates::build;
use kernel::aggregate::bam;
use kernel::aggregate::recipe::{Method, Recipe};
use kernel::collision::{self, CollisionSpec, Outcome, StopRule, Thresholds};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

struct Cell {
    phi: f64,
    v: f64,
    gamma: f64,
    gamma2: f64,
    /// The verdict (`wire::accuracy::verdict`, as the coordinator records it): the
    /// classifier's outcome only where the stop rule decided it within the tolerance.
    outcome: Outcome,
    provisional: Outcome,
    energy_error_rel: f64,
    stop: collision::CollisionStop,
    simulated_s: f64,
    max_s: f64,
    wall_s: f64,
    monomers: usize,
}

pub fn run(kind: &str, diameter_um: f64, phis: &[f64], vs: &[f64], out_prefix: &Path, cap_s: f64) -> Result<()> {
    let method = match kind.parse() {
        Ok(m @ (Method::Cpe | Method::Bam)) => m,
        _ => bail!("--kind must be cpe or bam, got {kind:?}"),
    };
    let t_all = Instant::now();
    let mut cells = Vec::new();
    let mut measured = Vec::new();
    let mut bar = bouncemap::progress::Progress::new((phis.len() * vs.len()) as u64, "collisions", "bench map");
    for &phi in phis {
        let make = |seed: u64| {
            build(&Recipe {
                method,
                diameter_um,
                filling_factor: Some(phi),
                seed,
                migration: bam::Migration::Center,
                migration_probabilities: None,
                filling_factor_definition: Default::default(),
                material: kernel::Material::silicate(),
            })
        };
        let (a, b) = (make(1)?, make(2)?);
        // The column's φ by centres too (the paper's), for the second figure.
        let by = |d| 0.5 * (a.filling_factor_by(d) + b.filling_factor_by(d));
        measured.push(by(wire::PhiDefinition::Centres));
        for &v in vs {
            let spec = CollisionSpec::head_on(v);
            let prep = collision::prepare(&a, &b, &spec)?;
            // The collide default, capped to bound the map's run time.
            let max_s = prep.default_max_time_s().min(cap_s);
            let rule = StopRule::with_max_time(max_s);
            let t = Instant::now();
            let (run, sim) = collision::run(
                &kernel::Backend::Cpu,
                &prep,
                &collision::RunSettings::new(&rule, &Thresholds::default(), 1000),
            )?;
            let energy_error_rel = kernel::ledger::energy_error_rel(&run.ledger);
            let tolerance = wire::accuracy::DEFAULT_ENERGY_TOLERANCE;
            let cell = Cell {
                phi,
                v,
                gamma: run.analysis.gamma,
                gamma2: run.analysis.gamma2,
                outcome: wire::accuracy::verdict(run.analysis.outcome, run.stop_reason, energy_error_rel, tolerance),
                provisional: run.analysis.outcome,
                energy_error_rel,
                stop: run.stop_reason,
                simulated_s: run.simulated_time_s,
                max_s,
                wall_s: t.elapsed().as_secs_f64(),
                monomers: sim.len(),
            };
            bar.note(
                cells.len() as u64 + 1,
                format!(
                    "φ {phi:.2} v {v:>5} m/s: {:?} γ {:.3} γ₂ {:.3} ({:?} at {:.2e} of max {:.2e} s, {:.1} s wall)",
                    cell.outcome, cell.gamma, cell.gamma2, cell.stop, cell.simulated_s, cell.max_s, cell.wall_s
                ),
            );
            cells.push(cell);
        }
    }
    let total = t_all.elapsed().as_secs_f64();
    bar.finish(format!("bench map: {} collisions in {total:.0} s", cells.len()));
    let mut csv = String::from(
        "filling_factor,velocity_m_s,gamma,gamma2,outcome,stop_reason,simulated_time_s,max_time_s,wall_time_s,monomers,\
         provisional_outcome,energy_error_rel\n",
    );
    for c in &cells {
        writeln!(
            csv,
            "{},{},{:.4},{:.4},{:?},{:?},{:.4e},{:.4e},{:.2},{},{:?},{:.3e}",
            c.phi,
            c.v,
            c.gamma,
            c.gamma2,
            c.outcome,
            c.stop,
            c.simulated_s,
            c.max_s,
            c.wall_s,
            c.monomers,
            c.provisional,
            c.energy_error_rel
        )?;
    }
    let saved: f64 = cells.iter().map(|c| 1.0 - c.simulated_s / c.max_s).sum::<f64>() / cells.len() as f64;
    writeln!(
        csv,
        "# total wall time {total:.1} s on {} threads; the stop rule ran {:.1} % less simulated time than the (capped) fixed duration, mean over cells",
        rayon::current_num_threads(),
        100.0 * saved
    )?;
    std::fs::write(out_prefix.with_extension("csv"), &csv).with_context(|| "writing the map CSV")?;
    std::fs::write(out_prefix.with_extension("svg"), svg(&cells, phis, vs, kind, diameter_um, None))
        .with_context(|| "writing the map SVG")?;
    // The same collisions with each column at its aggregates' measured centres φ.
    if measured.windows(2).all(|w| w[0] < w[1]) {
        let mut p = out_prefix.as_os_str().to_owned();
        p.push("-centres.svg");
        std::fs::write(&p, svg(&cells, phis, vs, kind, diameter_um, Some(&measured)))
            .with_context(|| "writing the centres-φ map SVG")?;
    }
    println!(
        "map of {} cells in {total:.1} s; stop rule saved {:.1} % of the simulated time on average",
        cells.len(),
        100.0 * saved
    );
    Ok(())
}

/// The map drawn by the renderer of the page and `bouncemap plot` (γ colour, bouncing
/// hatched, φ on x, log v on y).
/// With `centres`, each column is drawn at its aggregates' measured φ by centres.
fn svg(cells: &[Cell], phis: &[f64], vs: &[f64], kind: &str, diameter_um: f64, centres: Option<&[f64]>) -> String {
    let index = |xs: &[f64], x: f64| xs.iter().position(|p| *p == x).expect("a cell of the grid");
    let cells = cells
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let at = (index(phis, c.phi), index(vs, c.v), 0);
            wire::map::MapCell::finished(k as i64, at, c.gamma, c.gamma2, c.outcome)
        })
        .collect();
    let axis = centres.map_or(phis.to_vec(), |c| c.to_vec());
    let mut map = wire::map::Map::new(0, (axis, vs.to_vec(), vec![0.0]), 1, cells);
    let mut title = format!("{} {diameter_um} µm, head-on, aligned (bouncemap bench map)", kind.to_uppercase());
    if centres.is_some() {
        map.filling_factor_definition = wire::PhiDefinition::Centres;
        title.push_str(": φ measured by centres");
    }
    server::plot::map_svg(&map, &title, false)
}
