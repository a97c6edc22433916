//! `bench accuracy-map`: what the time step and the precision cost and change on a whole
//! map (issue 16, "the accuracy cost of a map"). The same small map (two CPE, head-on,
//! aligned, cells sampled at their centres as an adaptive sweep's finest grid) at each
//! time step on the CPU in f64, and at the default time step in each GPU precision mode
//! asked for (`--gpu`); the CPU at the finest dt is the reference. Reported per run: the
//! wall time and its ratio to the reference's, the cells whose outcome changes, and for
//! every regime boundary of the reference (per φ, `wire::map::boundaries`) how far its
//! v* moves (in log10 v) and whether its bracket does.

use super::refine::Cells;
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use wire::map::{Boundary, Map, MapCell};
use wire::refine::Grid;

fn map_of(grid: &Grid, cells: &Cells, orientations: &[&Cells]) -> Map {
    let (phis, vs) = grid.fine_axes();
    let mut out = Vec::new();
    for (o, c) in std::iter::once(cells).chain(orientations.iter().copied()).enumerate() {
        for (i, &phi) in phis.iter().enumerate() {
            for (j, &v) in vs.iter().enumerate() {
                let r = c.get(phi, v);
                let job_id = (o * phis.len() * vs.len() + i * vs.len() + j) as i64;
                out.push(MapCell::finished(job_id, (i, j, o), r.gamma, r.gamma2, r.outcome));
            }
        }
    }
    Map::new(0, (phis, vs, vec![0.0]), 1 + orientations.len() as u32, out)
}

/// The stability probe round of a sweep (`wire::probe`, the coordinator's rule) on a
/// map run as `cells` in `wall` seconds: its boundary cells' collisions once more at
/// 0.8 × their step. Reported: the extra collisions and wall time, the cells that turn
/// marginal, and how many of the cells `changed` (by the reference step) are marginal
/// or on the boundary.
fn probe_round(
    grid: &Grid,
    cells: &Cells,
    wall: f64,
    changed: &dyn Fn(f64, f64) -> bool,
) -> Result<(Map, serde_json::Value)> {
    let (phis, vs) = grid.fine_axes();
    let probe = wire::probe::Probe::default();
    let fixed = wire::probe::fixed_grid(phis.len(), vs.len());
    let at = |i: usize, j: usize| wire::refine::CellId { level: 0, i, j };
    let mut runs = Vec::new();
    for (i, &p) in phis.iter().enumerate() {
        for (j, &v) in vs.iter().enumerate() {
            let o = cells.get(p, v).outcome;
            runs.push(wire::probe::Run { tree: (0, 0), cell: at(i, j), outcome: Some(o).filter(|o| o.is_decided()) });
        }
    }
    let boundary = wire::probe::boundary(&fixed, &runs);
    let due: Vec<(usize, usize)> = boundary
        .iter()
        .map(|(_, c)| (c.i, c.j))
        .filter(|&(i, j)| cells.get(phis[i], vs[j]).outcome.is_decided())
        .collect();
    let points: Vec<(f64, f64, usize, f64)> =
        due.iter().map(|&(i, j)| (phis[i], vs[j], 0, probe.dt_s(cells.get(phis[i], vs[j]).dt_s))).collect();
    let t0 = Instant::now();
    let probed = cells.probe(&points)?;
    let probe_wall = t0.elapsed().as_secs_f64();
    // The figure: the map with its probes as the coordinator stores them (one more
    // collision of the cell, `probe_of` its original), marginal cells marked.
    let mut map = map_of(grid, cells, &[]);
    let n = map.cells.len() as i64;
    for (k, (&(i, j), r)) in due.iter().zip(&probed).enumerate() {
        let original = (i * vs.len() + j) as i64;
        map.cells.push(MapCell {
            probe_of: Some(original),
            ..MapCell::finished(n + k as i64, (i, j, 0), r.gamma, r.gamma2, r.outcome)
        });
    }
    let map = Map::new(0, (phis.clone(), vs.clone(), vec![0.0]), 1, map.cells);
    let mut marginal = Vec::new();
    for (&(i, j), r) in due.iter().zip(&probed) {
        let original = cells.get(phis[i], vs[j]).outcome;
        if wire::probe::disagrees(Some(original), Some(r.outcome)) {
            marginal.push(serde_json::json!({"phi": phis[i], "v_m_s": vs[j], "original": original,
                                             "probe": r.outcome, "probe_dt_s": r.dt_s}));
        }
    }
    let changed_cells: Vec<(usize, usize)> = (0..phis.len())
        .flat_map(|i| (0..vs.len()).map(move |j| (i, j)))
        .filter(|&(i, j)| changed(phis[i], vs[j]))
        .collect();
    let is_marginal = |i: usize, j: usize| {
        marginal.iter().any(|m| m["phi"].as_f64() == Some(phis[i]) && m["v_m_s"].as_f64() == Some(vs[j]))
    };
    Ok((
        map,
        serde_json::json!({
            "dt_factor": probe.dt_factor,
            "cells": phis.len() * vs.len(),
            "boundary_cells": boundary.len(),
            "probes": points.len(),
            "extra_collisions_percent": 100.0 * points.len() as f64 / (phis.len() * vs.len()) as f64,
            "probe_wall_s": probe_wall,
            "extra_wall_percent": 100.0 * probe_wall / wall,
            "marginal_cells": marginal.len(),
            "marginal": marginal,
            "cells_changed_by_the_reference_step": changed_cells.len(),
            "of_those_on_the_boundary": changed_cells.iter().filter(|&&(i, j)| boundary.contains(&((0, 0), at(i, j)))).count(),
            "of_those_marginal": changed_cells.iter().filter(|&&(i, j)| is_marginal(i, j)).count(),
        }),
    ))
}

/// The map at each of `dts` on the CPU, then at the default dt on `gpu` in each of its
/// precision modes.
pub fn run(
    diameter_um: f64,
    grid: Grid,
    dts: &[f64],
    cap_s: f64,
    out_prefix: &Path,
    gpu: Option<(kernel::gpu::Gpu, Vec<wire::Precision>)>,
    tolerance: f64,
) -> Result<()> {
    let (phis, vs) = grid.fine_axes();
    let points: Vec<(f64, f64)> = phis.iter().flat_map(|&p| vs.iter().map(move |&v| (p, v))).collect();
    let mut dts = dts.to_vec();
    dts.sort_by(|a, b| a.total_cmp(b));
    // (label, backend, dt, tolerance-driven)
    let mut configs: Vec<(String, kernel::Backend, f64, bool)> =
        dts.iter().map(|&dt| ("cpu f64".to_string(), kernel::Backend::Cpu, dt, false)).collect();
    // The runner's default: each cell's step from the error model, re-run while it
    // misses the tolerance (docs/accuracy.md).
    configs.push((format!("cpu f64 tolerance {tolerance}"), kernel::Backend::Cpu, wire::sweep::DEFAULT_DT_S, true));
    // The CPU's mixed precision at the default step (issue 41).
    configs.push(("cpu mixed".to_string(), kernel::Backend::CpuMixed, wire::sweep::DEFAULT_DT_S, false));
    if let Some((g, modes)) = &gpu {
        for &precision in modes {
            configs.push((
                format!("gpu {precision}"),
                kernel::Backend::Gpu { gpu: g.clone(), precision },
                wire::sweep::DEFAULT_DT_S,
                false,
            ));
        }
    }
    let mut runs = Vec::new();
    let mut labels = Vec::new();
    let mut bar = bouncemap::progress::Progress::new(configs.len() as u64, "maps", "bench accuracy-map");
    for (label, backend, dt, checked) in configs {
        let cells = Cells::on(backend, diameter_um, cap_s, dt);
        let cells = if checked { cells.with_tolerance(tolerance) } else { cells };
        let t0 = Instant::now();
        cells.run_all(&points)?;
        let wall = t0.elapsed().as_secs_f64();
        bar.note(runs.len() as u64 + 1, format!("{label}, dt {dt:e} s: {} collisions in {wall:.1} s", points.len()));
        runs.push((dt, cells, wall));
        labels.push(label);
    }
    bar.finish(format!("bench accuracy-map: {} maps", runs.len()));
    let (ref_dt, reference, ref_wall) = (&runs[0].0, &runs[0].1, runs[0].2);
    let ref_map = map_of(&grid, reference, &[]);
    let ref_b: Vec<&Boundary> = ref_map.boundaries.iter().collect();
    let mut rows = Vec::new();
    let mut csv = String::from("phi,v_m_s");
    for ((dt, _, _), label) in runs.iter().zip(&labels) {
        let tag = label.replace(' ', "_");
        write!(csv, ",outcome_{tag}_dt_{dt:e},gamma_{tag}_dt_{dt:e}")?;
    }
    csv.push('\n');
    for &(p, v) in &points {
        write!(csv, "{p},{v}")?;
        for (_, c, _) in &runs {
            let r = c.get(p, v);
            write!(csv, ",{},{:.4}", r.outcome, r.gamma)?;
        }
        csv.push('\n');
    }
    for ((dt, cells, wall), label) in runs.iter().zip(&labels) {
        let changed: Vec<serde_json::Value> = points
            .iter()
            .filter(|(p, v)| cells.get(*p, *v).outcome != reference.get(*p, *v).outcome)
            .map(|(p, v)| {
                serde_json::json!({"phi": p, "v_m_s": v, "reference": reference.get(*p, *v).outcome,
                                   "here": cells.get(*p, *v).outcome})
            })
            .collect();
        let m = map_of(&grid, cells, &[]);
        // Each reference boundary and the same one (φ, from, to) here, nearest in v*.
        let mut shifts = Vec::new();
        let mut missing = 0;
        for b in &ref_b {
            let same = m
                .boundaries
                .iter()
                .filter(|x| x.phi_index == b.phi_index && x.from == b.from && x.to == b.to)
                .min_by(|x, y| (x.v_star / b.v_star).ln().abs().total_cmp(&(y.v_star / b.v_star).ln().abs()));
            match same {
                Some(x) => shifts.push(((x.v_star / b.v_star).log10(), x.v_low != b.v_low || x.v_high != b.v_high)),
                None => missing += 1,
            }
        }
        let max_shift = shifts.iter().map(|(s, _)| s.abs()).fold(0.0, f64::max);
        let mean_shift = if shifts.is_empty() {
            0.0
        } else {
            shifts.iter().map(|(s, _)| s.abs()).sum::<f64>() / shifts.len() as f64
        };
        let all: Vec<super::refine::Run> = points.iter().map(|(p, v)| cells.get(*p, *v)).collect();
        // Cells whose recorded error is over the tolerance: flagged `inaccurate` by the
        // runner (at a fixed step), or not met within the plan (tolerance-driven).
        let flagged = all.iter().filter(|r| r.energy_error_rel.is_nan() || r.energy_error_rel > tolerance).count();
        let max_error = all.iter().map(|r| r.energy_error_rel).fold(0.0, f64::max);
        let dt_min = all.iter().map(|r| r.dt_s).fold(f64::INFINITY, f64::min);
        let reruns: usize = all.iter().map(|r| r.rejected).sum();
        rows.push(serde_json::json!({
            "engine": label,
            "dt_s": dt,
            "cells_over_tolerance": flagged,
            "energy_tolerance": tolerance,
            "max_energy_error_rel": max_error,
            "smallest_dt_s": dt_min,
            "reruns": reruns,
            "wall_s": wall,
            "wall_ratio_to_reference": wall / ref_wall,
            "cells": points.len(),
            "cells_changed": changed.len(),
            "fraction_changed": changed.len() as f64 / points.len() as f64,
            "changed": changed,
            "boundaries": m.boundaries.len(),
            "reference_boundaries": ref_b.len(),
            "reference_boundaries_missing_here": missing,
            "boundaries_moved_bracket": shifts.iter().filter(|(_, moved)| *moved).count(),
            "mean_abs_shift_log10_v": mean_shift,
            "max_abs_shift_log10_v": max_shift,
            "grid_step_log10_v": (grid.v.1 / grid.v.0).log10() / vs.len() as f64,
        }));
    }
    // Stability probes (issue 38) on the runner's default run: what they cost and
    // which cells they mark, against the cells the reference step changes.
    let (probe_map, probe) = {
        let (_, cells, wall) = &runs[dts.len()];
        let changed = |p: f64, v: f64| cells.get(p, v).outcome != reference.get(p, v).outcome;
        probe_round(&grid, cells, *wall, &changed)?
    };
    let report = serde_json::json!({
        "aggregates": format!("CPE {diameter_um} µm, seeds 1 and 2, head-on, aligned"),
        "stability_probe": probe,
        "reference": "cpu f64 at the finest dt",
        "gpu_adapter": gpu.as_ref().map(|(g, _)| g.info().name.clone()),
        "grid": [phis.len(), vs.len()],
        "domain": {"filling_factor": grid.phi, "velocity_m_s": grid.v},
        "max_time_us": cap_s * 1e6,
        "reference_dt_s": ref_dt,
        "threads": rayon::current_num_threads(),
        "runs": rows,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    // The figure: the coarsest CPU dt and the reference as two panels; the average
    // panel rings the cells where they disagree.
    let cpu_runs = dts.len();
    // The per-cell figures, every run (error, step, runs) beside the outcomes.
    let mut cells_csv = String::from("run,phi,v_m_s,outcome,gamma,energy_error_rel,dt_s,rejected_runs\n");
    for ((_, c, _), label) in runs.iter().zip(&labels) {
        for &(p, v) in &points {
            let r = c.get(p, v);
            writeln!(
                cells_csv,
                "{label},{p},{v},{},{:.4},{:.4e},{:.4e},{}",
                r.outcome, r.gamma, r.energy_error_rel, r.dt_s, r.rejected
            )?;
        }
    }
    let last = runs[..cpu_runs].last().map(|r| &r.1).unwrap_or(reference);
    let m = map_of(&grid, last, &[reference]);
    let title = format!(
        "CPE {diameter_um} µm head-on: orientation 1 = dt {:e} s, orientation 2 = dt {:e} s (ringed: the outcome changes)",
        runs[cpu_runs - 1].0,
        ref_dt
    );
    let with = |ext: &str| {
        let mut p = out_prefix.as_os_str().to_owned();
        p.push(format!(".{ext}"));
        std::path::PathBuf::from(p)
    };
    std::fs::write(with("svg"), server::plot::map_svg(&m, &title, false)).context("writing the figure")?;
    std::fs::write(with("csv"), csv).context("writing the CSV")?;
    std::fs::write(with("cells.csv"), cells_csv).context("writing the per-cell CSV")?;
    std::fs::write(with("json"), serde_json::to_string_pretty(&report)?).context("writing the report")?;
    let title = format!(
        "CPE {diameter_um} µm head-on, the runner's default steps, boundary cells probed at 0.8 × dt (◆ marginal)"
    );
    std::fs::write(with("probes.svg"), server::plot::map_svg(&probe_map, &title, false))
        .context("writing the probes' figure")?;
    eprintln!("wrote {}, {} and {}", with("svg").display(), with("csv").display(), with("json").display());
    Ok(())
}
