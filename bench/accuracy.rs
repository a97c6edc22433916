//! `bouncemap bench accuracy`: what accuracy costs in time. One reference collision
//! and the two-monomer sticking threshold over time steps × backends × precision
//! modes, measured in one invocation: wall time against the energy-ledger error, the
//! deviation of γ, γ₂ and the outcome from the finest f64 run, and the threshold
//! against its analytic value (docs/physics.md §11: v* = 0.1101 m/s, normal JKR only).

use anyhow::{Context, Result};
use kernel::aggregate::cpe;
use kernel::collision::{self, CollisionSpec, Outcome, StopRule, Thresholds};
use kernel::gpu::{Gpu, Precision};
use kernel::{Backend, Material};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub config: String,
    pub dt_s: f64,
    pub monomers: usize,
    pub steps: u64,
    pub wall_s: f64,
    pub energy_error_rel: f64,
    pub gamma: f64,
    pub gamma2: f64,
    /// None when the run failed (`error` says why: a mode that cannot hold the case).
    pub outcome: Option<Outcome>,
    pub error: Option<String>,
    /// |γ − γ_ref| + |γ₂ − γ₂_ref| against the finest f64 run.
    pub gamma_deviation: f64,
    pub same_outcome: bool,
    /// The sticking threshold of two monomers, normal JKR only (m/s), its bisection's
    /// wall time, and its deviation from the analytic 0.1101 m/s.
    pub threshold_m_s: f64,
    pub threshold_wall_s: f64,
    pub threshold_error_rel: f64,
}

/// The analytic threshold of docs/physics.md §11 (normal force only, no damping).
fn analytic_threshold() -> f64 {
    let k = kernel::Derived::new(&Material::silicate(), Default::default());
    let u = |y: f64| kernel::jkr::jkr_potential_ratio(y) * k.pair.f_c * k.pair.delta_c;
    (2.0 * (u(kernel::jkr::Y_BREAK) - u(kernel::jkr::jkr_sqrt_radius_ratio(0.0))) / (k.mass / 2.0)).sqrt()
}

/// Bisection on [0.09, 0.13] m/s to a width of 1e-3 relative (normal JKR only, 100 ns
/// per try); NaN where the mode cannot bracket it (it sticks at 0.13 or bounces at
/// 0.09: reported, not hidden).
fn threshold(backend: &Backend, dt: f64) -> Result<f64> {
    match kernel::threshold::sticking_threshold(
        backend,
        &kernel::Material::silicate(),
        &[],
        dt,
        100e-9,
        (0.09, 0.13),
        1e-3,
    )? {
        Some(v) => Ok(v),
        None => {
            eprintln!("  threshold not bracketed at dt {dt:e} in [0.09, 0.13] m/s");
            Ok(f64::NAN)
        }
    }
}

pub fn run(
    dts: &[f64],
    diameter_um: f64,
    velocity_m_s: f64,
    max_time_us: f64,
    adapter: Option<&str>,
    out_prefix: &Path,
) -> Result<()> {
    let m = Material::silicate();
    let d = kernel::builders::equilibrium_distance(&m);
    let a = cpe::generate(m.radius_m, d, diameter_um * 1e-6, Some(0.5), 1);
    let b = cpe::generate(m.radius_m, d, diameter_um * 1e-6, Some(0.5), 2);
    let mut configs: Vec<(String, Backend)> =
        vec![("cpu f64".into(), Backend::Cpu), ("cpu mixed".into(), Backend::CpuMixed)];
    match Gpu::open(adapter) {
        Ok(gpu) => {
            eprintln!("adapter: {} ({})", gpu.info().name, gpu.info().driver);
            for p in Precision::ALL {
                if gpu.supports(p) {
                    configs.push((format!("gpu {}", p.name()), Backend::Gpu { gpu: gpu.clone(), precision: p }));
                } else {
                    eprintln!("gpu {}: not supported by this adapter", p.name());
                }
            }
        }
        Err(e) => eprintln!("no GPU backend measured: {e}"),
    }
    let mut dts = dts.to_vec();
    dts.sort_by(|x, y| x.partial_cmp(y).unwrap());
    let spec = CollisionSpec::head_on(velocity_m_s);
    let th = Thresholds::default();
    let mut rows: Vec<Row> = Vec::new();
    let mut bar = bouncemap::progress::Progress::new((configs.len() * dts.len()) as u64, "runs", "bench accuracy");
    for (label, backend) in &configs {
        for &dt in &dts {
            let mut prep = collision::prepare(&a, &b, &spec)?;
            prep.scene.dt_s = dt;
            // The same simulated time for every run (no early stop): wall times compare,
            // and γ, γ₂ are read at the same moment.
            let rule = StopRule { check_every_steps: u64::MAX / 4, ..StopRule::with_max_time(max_time_us * 1e-6) };
            // A ledger row every 10 ns whatever the step: the errors compare.
            let record = ((1e-8 / dt).round() as u64).max(1);
            let t0 = Instant::now();
            let result = collision::run(backend, &prep, &collision::RunSettings::new(&rule, &th, record));
            let wall = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let v_star = threshold(backend, dt).with_context(|| format!("{label} threshold at dt {dt:e}"))?;
            let threshold_wall_s = t1.elapsed().as_secs_f64();
            let threshold_error_rel = (v_star - analytic_threshold()).abs() / analytic_threshold();
            let row = match result {
                Ok((run, sim)) => Row {
                    config: label.clone(),
                    dt_s: dt,
                    monomers: sim.len(),
                    steps: run.steps,
                    wall_s: wall,
                    energy_error_rel: kernel::ledger::energy_error_rel(&run.ledger),
                    gamma: run.analysis.gamma,
                    gamma2: run.analysis.gamma2,
                    outcome: Some(run.analysis.outcome),
                    error: None,
                    gamma_deviation: 0.0,
                    same_outcome: true,
                    threshold_m_s: v_star,
                    threshold_wall_s,
                    threshold_error_rel,
                },
                Err(e) => {
                    eprintln!("  {label} at dt {dt:e}: {e}");
                    Row {
                        config: label.clone(),
                        dt_s: dt,
                        monomers: prep.scene.particles.positions_m.len(),
                        steps: 0,
                        wall_s: wall,
                        energy_error_rel: f64::NAN,
                        gamma: f64::NAN,
                        gamma2: f64::NAN,
                        outcome: None,
                        error: Some(e.to_string()),
                        gamma_deviation: f64::NAN,
                        same_outcome: false,
                        threshold_m_s: v_star,
                        threshold_wall_s,
                        threshold_error_rel,
                    }
                }
            };
            bar.note(
                rows.len() as u64 + 1,
                format!(
                    "{label:>9} dt {dt:.2e}: {:.2} s, ledger error {:.2e}, γ {:.3} γ₂ {:.3} {}; v* {:.4} m/s ({:.2} s)",
                    row.wall_s,
                    row.energy_error_rel,
                    row.gamma,
                    row.gamma2,
                    row.outcome.map(|o| format!("{o:?}")).unwrap_or_else(|| "failed".into()),
                    v_star,
                    row.threshold_wall_s
                ),
            );
            rows.push(row);
        }
    }
    bar.finish(format!("bench accuracy: {} runs", rows.len()));
    // The reference: the finest f64 run (the CPU's).
    let reference = rows[0].clone();
    for r in rows.iter_mut().filter(|r| r.error.is_none()) {
        r.gamma_deviation = (r.gamma - reference.gamma).abs() + (r.gamma2 - reference.gamma2).abs();
        r.same_outcome = r.outcome == reference.outcome;
    }
    println!(
        "reference collision: CPE {diameter_um} µm, φ 0.5, seeds 1 and 2, head-on at {velocity_m_s} m/s, {} monomers, \
         {max_time_us} µs simulated (no early stop); threshold: two monomers, normal JKR only (analytic {:.4} m/s)\n",
        rows[0].monomers,
        analytic_threshold()
    );
    println!("| config | dt (s) | steps | wall (s) | ledger error | γ | γ₂ | outcome | \\|Δγ\\|+\\|Δγ₂\\| | v* (m/s) | v* error | v* wall (s) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {:.2e} | {} | {:.2} | {:.2e} | {:.3} | {:.3} | {}{} | {:.3} | {:.4} | {:.2e} | {:.2} |",
            r.config,
            r.dt_s,
            r.steps,
            r.wall_s,
            r.energy_error_rel,
            r.gamma,
            r.gamma2,
            match (&r.outcome, &r.error) {
                (Some(o), _) => format!("{o:?}"),
                (None, e) => format!("failed: {}", e.as_deref().unwrap_or("?")),
            },
            if r.same_outcome || r.error.is_some() { "" } else { " (differs)" },
            r.gamma_deviation,
            r.threshold_m_s,
            r.threshold_error_rel,
            r.threshold_wall_s
        );
    }
    if let Some(dir) = out_prefix.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    let csv_path = out_prefix.with_extension("csv");
    let mut csv = String::from(
        "config,dt_s,monomers,steps,wall_s,energy_error_rel,gamma,gamma2,outcome,gamma_deviation,same_outcome,threshold_m_s,threshold_error_rel,threshold_wall_s\n",
    );
    for r in &rows {
        let _ = writeln!(
            csv,
            "{},{:e},{},{},{:.4},{:e},{},{},{},{},{},{},{:e},{:.4}",
            r.config,
            r.dt_s,
            r.monomers,
            r.steps,
            r.wall_s,
            r.energy_error_rel,
            r.gamma,
            r.gamma2,
            r.outcome.map(|o| format!("{o:?}")).unwrap_or_else(|| "failed".into()),
            r.gamma_deviation,
            r.same_outcome,
            r.threshold_m_s,
            r.threshold_error_rel,
            r.threshold_wall_s
        );
    }
    std::fs::write(&csv_path, csv).with_context(|| format!("writing {}", csv_path.display()))?;
    let svg_path = out_prefix.with_extension("svg");
    std::fs::write(&svg_path, svg(&rows)).with_context(|| format!("writing {}", svg_path.display()))?;
    eprintln!("wrote {} and {}", csv_path.display(), svg_path.display());
    Ok(())
}

/// Re-draw the SVG from a CSV this bench wrote (numbers from another machine, say).
pub fn replot(csv_path: &Path, svg_path: &Path) -> Result<()> {
    let text = std::fs::read_to_string(csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
    let mut rows = Vec::new();
    for (k, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        anyhow::ensure!(f.len() == 14, "{}:{}: expected 14 fields, got {}", csv_path.display(), k + 1, f.len());
        let num = |i: usize| -> Result<f64> {
            f[i].parse::<f64>()
                .with_context(|| format!("{}:{}: field {} = {:?}", csv_path.display(), k + 1, i + 1, f[i]))
        };
        rows.push(Row {
            config: f[0].to_string(),
            dt_s: num(1)?,
            monomers: num(2)? as usize,
            steps: num(3)? as u64,
            wall_s: num(4)?,
            energy_error_rel: num(5)?,
            gamma: num(6)?,
            gamma2: num(7)?,
            outcome: None,
            error: (f[8] == "failed").then(|| "failed".to_string()),
            gamma_deviation: num(9)?,
            same_outcome: f[10] == "true",
            threshold_m_s: num(11)?,
            threshold_error_rel: num(12)?,
            threshold_wall_s: num(13)?,
        });
    }
    std::fs::write(svg_path, svg(&rows)).with_context(|| format!("writing {}", svg_path.display()))?;
    eprintln!("wrote {}", svg_path.display());
    Ok(())
}

const COLOURS: [(&str, &str); 5] = [
    ("cpu f64", "#000000"),
    ("cpu mixed", "#9467bd"),
    ("gpu f64", "#1f77b4"),
    ("gpu mixed", "#2ca02c"),
    ("gpu f32", "#d62728"),
];

/// One panel: title, x label, x values (wall times), y values, log y axis.
type Panel<'a> = (&'a str, &'a str, &'a Vec<f64>, Vec<f64>, bool);

/// Three panels against wall time (log): ledger error, |Δγ|+|Δγ₂|, threshold error.
fn svg(rows: &[Row]) -> String {
    use server::figure::{Axis, Svg, Ticks};
    let (pw, ph, ml, mt, mb, gap) = (300.0, 260.0, 70.0, 50.0, 60.0, 80.0);
    let w = ml + 3.0 * pw + 2.0 * gap + 150.0;
    let h = mt + ph + mb;
    let title = "What accuracy costs in time: time step × backend × precision (labels: dt in 1e-10 s)";
    let mut svg = Svg::new(w, h, title, 12.0, Some((ml, 22.0)));
    let wall: Vec<f64> = rows.iter().map(|r| r.wall_s.max(1e-3)).collect();
    let wall_t: Vec<f64> = rows.iter().map(|r| r.threshold_wall_s.max(1e-3)).collect();
    // Failed runs and unbracketed thresholds (NaN) are left out of the plot (the table has them).
    let panels: [Panel; 3] = [
        (
            "energy-ledger error",
            "collision wall time (s)",
            &wall,
            rows.iter().map(|r| r.energy_error_rel).collect(),
            true,
        ),
        (
            "|Δγ| + |Δγ₂| vs finest f64",
            "collision wall time (s)",
            &wall,
            rows.iter().map(|r| r.gamma_deviation).collect(),
            false,
        ),
        (
            "threshold error |v* − 0.1101|/0.1101",
            "threshold wall time (s)",
            &wall_t,
            rows.iter().map(|r| r.threshold_error_rel).collect(),
            true,
        ),
    ];
    for (k, (title, xlabel, xs, ys, log)) in panels.iter().enumerate() {
        let finite: Vec<f64> = ys.iter().cloned().filter(|y| y.is_finite()).collect();
        let y = if *log {
            Axis::log_around(&finite.iter().map(|y| y.max(1e-12)).collect::<Vec<_>>(), "")
        } else {
            let hi = finite.iter().cloned().fold(0.0, f64::max).max(0.05) * 1.1;
            Axis::linear(0.0, hi, hi / 4.0, 2, "")
        };
        let panel = server::figure::Panel {
            left: ml + k as f64 * (pw + gap),
            top: mt,
            width: pw,
            height: ph,
            x: Axis::log_around(xs, xlabel),
            y,
            title: title.to_string(),
            ticks: Ticks::Grid,
        };
        panel.draw_axes(&mut svg);
        for ((r, y), x) in rows.iter().zip(ys).zip(xs.iter()) {
            if !y.is_finite() {
                continue;
            }
            let colour = COLOURS.iter().find(|c| c.0 == r.config).map(|c| c.1).unwrap_or("gray");
            let y = if *log { y.max(1e-12) } else { *y };
            let tip = format!("{} dt {:e} s: wall {x:.2} s, {title} {y:.3e}", r.config, r.dt_s);
            let label = format!("{}", (r.dt_s / 1e-10 * 100.0).round() / 100.0);
            panel.point(&mut svg, (*x, y), colour, &tip, Some(&label));
        }
    }
    let legend: Vec<(&str, &str)> = COLOURS.iter().map(|(name, colour)| (*colour, *name)).collect();
    svg.legend(ml + 3.0 * pw + 2.0 * gap + 20.0, mt + 20.0, &legend);
    svg.finish()
}
