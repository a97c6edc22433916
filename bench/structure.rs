//! `bench structure` (φ against n_c for every generator, the paper's Fig. 2) and
//! `bench generate` (how long generation and file IO take).

use anyhow::{Context, Result};
use kernel::aggregate::{bam, cpe, format};
use kernel::builders::equilibrium_distance;
use kernel::Material;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

struct Point {
    method: &'static str,
    detail: String,
    filling_factor: f64,
    filling_factor_gyration: f64,
    coordination_number: f64,
    monomers: usize,
}

pub fn run(diameter_um: f64, seed: u64, sc_filling_factors: &[f64], out_prefix: &Path) -> Result<()> {
    let m = Material::silicate();
    let (r, d) = (m.radius_m, equilibrium_distance(&m));
    let dm = diameter_um * 1e-6;
    let mut pts = Vec::new();
    let mut push = |method: &'static str, detail: String, agg: &kernel::aggregate::Aggregate| {
        let s = agg.structure();
        eprintln!(
            "{method} {detail}: φ {:.3}, n_c {:.2}, {} monomers",
            s.filling_factor, s.coordination_number, s.monomers
        );
        pts.push(Point {
            method,
            detail,
            filling_factor: s.filling_factor,
            filling_factor_gyration: s.filling_factor_gyration,
            coordination_number: s.coordination_number,
            monomers: s.monomers,
        });
    };
    let full = cpe::generate(r, d, dm, None, seed);
    let max_phi = full.structure().filling_factor;
    push("cpe", "full".into(), &full);
    let mut phi = 0.30;
    while phi < max_phi - 0.01 {
        push("cpe", format!("target {phi:.2}"), &cpe::generate(r, d, dm, Some(phi), seed));
        phi += 0.05;
    }
    for (name, mig) in [
        ("bam shortest", bam::Migration::Shortest),
        ("bam random", bam::Migration::Random),
        ("bam center", bam::Migration::Center),
    ] {
        for k in 0..=8 {
            let s = k as f64 * 0.25;
            let (p1, p2) = (s.min(1.0), (s - 1.0).max(0.0));
            let (agg, _) = bam::generate(r, d, bam::BamParams { p1, p2, migration: mig, diameter_m: dm, seed });
            push(name, format!("p1 {p1:.2} p2 {p2:.2}"), &agg);
        }
    }
    // Static compaction takes minutes per aggregate: the targets run side by side, one
    // thread each (small cakes gain little from a second thread).
    let t_sc = Instant::now();
    let sc: Vec<Result<kernel::aggregate::Aggregate, kernel::KernelError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = sc_filling_factors
            .iter()
            .map(|&phi| {
                scope.spawn(move || {
                    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("thread pool");
                    pool.install(|| {
                        // By gyration: near the material's density φ_core, which the
                        // plot's SC points were targeted at before SC took a definition.
                        let recipe = kernel::aggregate::recipe::Recipe::sc(
                            diameter_um,
                            phi,
                            wire::PhiDefinition::Gyration,
                            seed,
                        );
                        let mut last = Instant::now();
                        kernel::aggregate::recipe::Build::build_with_progress(
                            &recipe,
                            &mut |p: &kernel::aggregate::sc::Progress| {
                                if last.elapsed().as_secs_f64() > 30.0 {
                                    last = Instant::now();
                                    eprintln!(
                                        "sc target {phi}: {:?} step {}, gyration φ {:.3}, φ_core {:.3}",
                                        p.stage, p.steps, p.filling_factor, p.filling_factor_core
                                    );
                                }
                                true
                            },
                        )
                    })
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("sc thread")).collect()
    });
    for (phi, agg) in sc_filling_factors.iter().zip(sc) {
        let agg = agg.with_context(|| format!("sc at φ {phi}"))?;
        let p = &agg.provenance.parameters;
        let detail = format!(
            "target {phi:.2} by gyration released {:.3} core {:.3}",
            p["filling_factor_released"].as_f64().unwrap_or(f64::NAN),
            p["filling_factor_core_released"].as_f64().unwrap_or(f64::NAN)
        );
        push("sc", detail, &agg);
    }
    if !sc_filling_factors.is_empty() {
        eprintln!("sc: {} aggregates in {:.0} s", sc_filling_factors.len(), t_sc.elapsed().as_secs_f64());
    }
    let mut csv = String::from("method,detail,filling_factor,filling_factor_gyration,coordination_number,monomers\n");
    for p in &pts {
        writeln!(
            csv,
            "{},{},{:.5},{:.5},{:.4},{}",
            p.method, p.detail, p.filling_factor, p.filling_factor_gyration, p.coordination_number, p.monomers
        )?;
    }
    let csv_path = out_prefix.with_extension("csv");
    std::fs::write(&csv_path, csv).with_context(|| format!("writing {}", csv_path.display()))?;
    let svg_path = out_prefix.with_extension("svg");
    std::fs::write(&svg_path, svg(&pts, diameter_um)).with_context(|| format!("writing {}", svg_path.display()))?;
    println!("wrote {} and {}", csv_path.display(), svg_path.display());
    Ok(())
}

/// A scatter plot of φ (y) against n_c (x), one colour per method.
fn svg(pts: &[Point], diameter_um: f64) -> String {
    use server::figure::{Axis, Panel, Svg, Ticks};
    let (w, h) = (640.0, 440.0);
    let colours = [
        ("cpe", "#d62728", "CPE"),
        ("bam shortest", "#1f77b4", "BAM shortest"),
        ("bam random", "#2ca02c", "BAM random"),
        ("bam center", "#9467bd", "BAM center"),
        ("sc", "#ff7f0e", "SC"),
    ];
    let title = format!("φ against n_c, {diameter_um} µm aggregates (bouncemap bench structure)");
    let mut svg = Svg::new(w, h, &title, 13.0, Some((70.0, 22.0)));
    let panel = Panel {
        left: 70.0,
        top: 40.0,
        width: w - 70.0 - 170.0,
        height: h - 40.0 - 60.0,
        x: Axis::linear(0.0, 12.0, 2.0, 0, "coordination number n_c"),
        y: Axis::linear(0.0, 0.8, 0.1, 1, "filling factor φ"),
        title: String::new(),
        ticks: Ticks::Grid,
    };
    panel.draw_axes(&mut svg);
    for (method, colour, label) in colours {
        for p in pts.iter().filter(|p| p.method == method) {
            let tip = format!("{label} {}: φ {:.3}, n_c {:.2}", p.detail, p.filling_factor, p.coordination_number);
            panel.point(&mut svg, (p.coordination_number, p.filling_factor), colour, &tip, None);
        }
    }
    let legend: Vec<(&str, &str)> = colours.iter().map(|(_, c, l)| (*c, *l)).collect();
    svg.legend(w - 170.0 + 20.0, 60.0, &legend);
    svg.finish()
}

pub fn generation_times(diameter_um: f64) -> Result<()> {
    let m = Material::silicate();
    let (r, d) = (m.radius_m, equilibrium_distance(&m));
    let dm = diameter_um * 1e-6;
    println!("| what | monomers | time (s) |");
    println!("|---|---|---|");
    let t = Instant::now();
    let a = cpe::generate(r, d, dm, Some(0.5), 1);
    println!("| CPE {diameter_um} µm, φ 0.5 | {} | {:.3} |", a.len(), t.elapsed().as_secs_f64());
    for (label, p1, p2, mig) in
        [("BAM1 shortest", 1.0, 0.0, bam::Migration::Shortest), ("BAM2 center", 1.0, 1.0, bam::Migration::Center)]
    {
        let t = Instant::now();
        let (a, st) = bam::generate(r, d, bam::BamParams { p1, p2, migration: mig, diameter_m: dm, seed: 1 });
        println!(
            "| {label} {diameter_um} µm (grown {}) | {} | {:.3} |",
            st.grown_monomers,
            a.len(),
            t.elapsed().as_secs_f64()
        );
    }
    let t = Instant::now();
    let big = cpe::generate(r, d, 95e-6, None, 1);
    println!("| CPE 95 µm full (for the file test) | {} | {:.3} |", big.len(), t.elapsed().as_secs_f64());
    let path = std::env::temp_dir().join(format!("bouncemap-bench-{}.agg", std::process::id()));
    let t = Instant::now();
    std::fs::write(&path, format::to_bytes(&big))?;
    println!(
        "| write file ({} MB) | {} | {:.3} |",
        std::fs::metadata(&path)?.len() / 1_000_000,
        big.len(),
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let back = format::from_bytes(&std::fs::read(&path)?)?;
    println!("| load file (read + check + parse) | {} | {:.3} |", back.len(), t.elapsed().as_secs_f64());
    std::fs::remove_file(&path).ok();
    anyhow::ensure!(back == big, "round trip changed the aggregate");
    Ok(())
}
