//! `bench map`: a small bouncing map on this machine (the validation of the
//! collisions issue), as CSV and SVG.

use crate::aggregates::build;
use anyhow::{bail, Context, Result};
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
    outcome: Outcome,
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
    for &phi in phis {
        let make = |seed: u64| {
            build(&Recipe {
                method,
                diameter_um,
                filling_factor: Some(phi),
                seed,
                migration: bam::Migration::Center,
                migration_probabilities: None,
            })
        };
        let (a, b) = (make(1)?, make(2)?);
        for &v in vs {
            let spec = CollisionSpec::head_on(v);
            let prep = collision::prepare(&a, &b, &spec)?;
            // The collide default, capped to bound the map's run time.
            let max_s = prep.default_max_time_s().min(cap_s);
            let rule = StopRule::with_max_time(max_s);
            let t = Instant::now();
            let (run, sim) = collision::run(&prep, &rule, &Thresholds::default(), 1000, |_, _| {})?;
            let cell = Cell {
                phi,
                v,
                gamma: run.analysis.gamma,
                gamma2: run.analysis.gamma2,
                outcome: run.analysis.outcome,
                stop: run.stop_reason,
                simulated_s: run.simulated_time_s,
                max_s,
                wall_s: t.elapsed().as_secs_f64(),
                monomers: sim.len(),
            };
            eprintln!(
                "φ {phi:.2} v {v:>5} m/s: {:?} γ {:.3} γ₂ {:.3} ({:?} at {:.2e} of max {:.2e} s, {:.1} s wall)",
                cell.outcome, cell.gamma, cell.gamma2, cell.stop, cell.simulated_s, cell.max_s, cell.wall_s
            );
            cells.push(cell);
        }
    }
    let total = t_all.elapsed().as_secs_f64();
    let mut csv = String::from("filling_factor,velocity_m_s,gamma,gamma2,outcome,stop_reason,simulated_time_s,max_time_s,wall_time_s,monomers\n");
    for c in &cells {
        writeln!(
            csv,
            "{},{},{:.4},{:.4},{:?},{:?},{:.4e},{:.4e},{:.2},{}",
            c.phi, c.v, c.gamma, c.gamma2, c.outcome, c.stop, c.simulated_s, c.max_s, c.wall_s, c.monomers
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
    std::fs::write(out_prefix.with_extension("svg"), svg(&cells, phis, vs, kind, diameter_um))
        .with_context(|| "writing the map SVG")?;
    println!(
        "map of {} cells in {total:.1} s; stop rule saved {:.1} % of the simulated time on average",
        cells.len(),
        100.0 * saved
    );
    Ok(())
}

/// Cells coloured by γ, green (sticking) through yellow (bouncing, told apart by γ₂)
/// to red (fragmentation), φ on x and v (log) on y, as in the paper's maps.
fn svg(cells: &[Cell], phis: &[f64], vs: &[f64], kind: &str, diameter_um: f64) -> String {
    let (cw, ch, ml, mt) = (70.0, 40.0, 80.0, 50.0);
    let (w, h) = (ml + cw * phis.len() as f64 + 160.0, mt + ch * vs.len() as f64 + 60.0);
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">
<rect width="{w}" height="{h}" fill="white"/>
<text x="{ml}" y="25" font-size="14">{} {diameter_um} µm, head-on, aligned: outcome by φ and v</text>
"#,
        kind.to_uppercase()
    );
    for c in cells {
        let i = phis.iter().position(|p| *p == c.phi).unwrap() as f64;
        let j = (vs.len() - 1 - vs.iter().position(|v| *v == c.v).unwrap()) as f64;
        let colour = match c.outcome {
            Outcome::Sticking => "rgb(60,170,80)",
            Outcome::Bouncing => "rgb(240,200,40)",
            Outcome::Fragmentation => "rgb(210,60,50)",
        };
        let _ = writeln!(
            s,
            r#"<rect x="{}" y="{}" width="{cw}" height="{ch}" fill="{colour}" stroke="white"><title>φ {} v {} m/s: {:?}, γ {:.2}, γ₂ {:.2}</title></rect><text x="{}" y="{}" text-anchor="middle">{:.2}/{:.2}</text>"#,
            ml + i * cw,
            mt + j * ch,
            c.phi,
            c.v,
            c.outcome,
            c.gamma,
            c.gamma2,
            ml + i * cw + cw / 2.0,
            mt + j * ch + ch / 2.0 + 4.0,
            c.gamma,
            c.gamma2
        );
    }
    for (i, p) in phis.iter().enumerate() {
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{p}</text>"#,
            ml + i as f64 * cw + cw / 2.0,
            mt + ch * vs.len() as f64 + 18.0
        );
    }
    for (j, v) in vs.iter().rev().enumerate() {
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="end">{v}</text>"#,
            ml - 8.0,
            mt + j as f64 * ch + ch / 2.0 + 4.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">filling factor φ</text><text x="18" y="{}" transform="rotate(-90 18 {})" text-anchor="middle">v (m/s, log)</text>"#,
        ml + cw * phis.len() as f64 / 2.0,
        mt + ch * vs.len() as f64 + 40.0,
        mt + ch * vs.len() as f64 / 2.0,
        mt + ch * vs.len() as f64 / 2.0
    );
    let lx = ml + cw * phis.len() as f64 + 20.0;
    for (k, (label, colour)) in
        [("sticking", "rgb(60,170,80)"), ("bouncing", "rgb(240,200,40)"), ("fragmentation", "rgb(210,60,50)")]
            .iter()
            .enumerate()
    {
        let y = mt + 22.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<rect x="{lx}" y="{y}" width="14" height="14" fill="{colour}"/><text x="{}" y="{}">{label}</text>"#,
            lx + 20.0,
            y + 12.0
        );
    }
    let _ = writeln!(s, r#"<text x="{lx}" y="{}">cell text: γ/γ₂</text>"#, mt + 80.0);
    s.push_str("</svg>\n");
    s
}
