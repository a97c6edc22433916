//! `bouncemap generate | inspect | export`: aggregate files at the edge of the kernel.

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use kernel::aggregate::recipe::{self, Build, Recipe};
use kernel::aggregate::{bam, format, sc, Aggregate};
use serde::Serialize;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct GenerateArgs {
    /// cpe (hexagonal close packing, random extraction), bam (ballistic aggregation with
    /// migration) or sc (a ballistic cake compacted statically, a sphere cut out).
    pub method: recipe::Method,
    /// Outer diameter of the aggregate (µm), in (0, 200].
    #[arg(long)]
    pub diameter_um: f64,
    /// Target volume filling factor. CPE: below the full packing's; BAM: within the
    /// reachable range of the migration; SC: at most 0.58.
    #[arg(long)]
    pub filling_factor: Option<f64>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// BAM: where a migrating monomer goes.
    #[arg(long, default_value = "shortest")]
    pub migration: bam::Migration,
    /// BAM: p1,p2 (alternative to --filling-factor).
    #[arg(long, value_delimiter = ',')]
    pub migration_probabilities: Option<Vec<f64>>,
    #[arg(long)]
    pub out: PathBuf,
}

/// The structure of an aggregate and how it was made (the JSON that `generate` and
/// `inspect` print).
#[derive(Serialize)]
pub struct Summary {
    #[serde(flatten)]
    pub structure: kernel::aggregate::Structure,
    pub method: String,
    pub seed: u64,
    pub diameter_um: f64,
    pub parameters: serde_json::Value,
}

pub fn summary(agg: &Aggregate) -> Summary {
    Summary {
        structure: agg.structure(),
        method: agg.provenance.method.clone(),
        seed: agg.provenance.seed,
        diameter_um: agg.provenance.diameter_um,
        parameters: agg.provenance.parameters.clone(),
    }
}

impl GenerateArgs {
    pub fn recipe(&self) -> Recipe {
        Recipe {
            method: self.method,
            diameter_um: self.diameter_um,
            filling_factor: self.filling_factor,
            seed: self.seed,
            migration: self.migration,
            migration_probabilities: self.migration_probabilities.clone(),
        }
    }
}

/// Build an aggregate from its recipe (`generate`'s flags or a generator spec), showing
/// static compaction's stages; an error names the flag (`--diameter-um`) of the recipe
/// field it concerns.
pub fn build(recipe: &Recipe) -> Result<Aggregate> {
    recipe.build_with_progress(&mut sc_progress_printer()).map_err(|e| match e {
        kernel::KernelError::Invalid { field, message } => {
            anyhow::anyhow!("--{} {message}", field.replace('_', "-"))
        }
        e => e.into(),
    })
}

/// Static compaction takes minutes: one line per stage change, and at most one a
/// second in between (a terminal gets them on one line), on stderr.
fn sc_progress_printer() -> impl FnMut(&sc::Progress) -> bool {
    let tty = std::io::stderr().is_terminal();
    let start = Instant::now();
    let mut last: Option<(sc::Stage, f64)> = None;
    move |p: &sc::Progress| {
        let now = start.elapsed().as_secs_f64();
        let new_stage = last.is_none_or(|(s, _)| s != p.stage);
        if !new_stage && now - last.map_or(0.0, |(_, t)| t) < 1.0 {
            return true;
        }
        if new_stage && tty && last.is_some() {
            eprintln!();
        }
        last = Some((p.stage, now));
        let line = format!(
            "sc {:?}: step {}  φ_core {:.4} (target {})  E_kin/monomer {:.2e} J  {} monomers  {:.0} s",
            p.stage, p.steps, p.filling_factor_core, p.target, p.kinetic_energy_per_monomer_j, p.monomers, now
        );
        if tty {
            eprint!("\r{line}   ");
        } else {
            eprintln!("{line}");
        }
        true
    }
}

pub fn generate(a: GenerateArgs) -> Result<()> {
    let t0 = Instant::now();
    let agg = build(&a.recipe())?;
    write(&agg, &a.out)?;
    let mut v = serde_json::to_value(summary(&agg))?;
    v["generation_time_s"] = serde_json::json!(t0.elapsed().as_secs_f64());
    v["file"] = serde_json::json!(a.out.display().to_string());
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

pub fn write(agg: &Aggregate, path: &Path) -> Result<()> {
    std::fs::write(path, format::to_bytes(agg)).with_context(|| format!("writing {}", path.display()))
}

pub fn read(path: &Path) -> Result<Aggregate> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    format::from_bytes(&bytes).with_context(|| format!("aggregate {}", path.display()))
}

pub fn inspect(path: &Path) -> Result<()> {
    let agg = read(path)?;
    println!("{}", serde_json::to_string_pretty(&summary(&agg))?);
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
pub enum ExportFormat {
    /// The aggregate as JSON (aggregate files only).
    Json,
    /// Plain XYZ (aggregate files only).
    Xyz,
    /// Extended XYZ for OVITO and ASE: positions (µm), velocities, radius, fragment,
    /// contact count, origin.
    Extxyz,
    /// Legacy VTK polydata for ParaView: points, contacts as lines, the same point data.
    Vtk,
}

/// `export`: an aggregate file, or a state (a `--final-state` or `simulate` scene, JSON),
/// as a file a viewer reads. `projectile_monomers` marks the first N monomers of a
/// collision's state as the projectile (origin 0) and the rest as the target (1).
pub fn export(path: &Path, fmt: ExportFormat, out: Option<PathBuf>, projectile_monomers: Option<usize>) -> Result<()> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let is_scene = bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{');
    let text = if is_scene {
        if matches!(fmt, ExportFormat::Json | ExportFormat::Xyz) {
            anyhow::bail!("--format {fmt:?}: a state exports as extxyz or vtk (json and xyz are for aggregate files)");
        }
        let scene = kernel::Scene::from_json(std::str::from_utf8(&bytes).context("not UTF-8")?)
            .with_context(|| format!("state {}", path.display()))?;
        let sim = kernel::CpuSim::new(&scene).with_context(|| format!("state {}", path.display()))?;
        let n = sim.len();
        if let Some(p) = projectile_monomers.filter(|p| *p > n) {
            anyhow::bail!("--projectile-monomers {p}: the state has {n} monomers");
        }
        let contacts: Vec<(u32, u32)> = sim.contact_pairs().iter().map(|&(i, j)| (i as u32, j as u32)).collect();
        let frame = kernel::aggregate::frames::Frame {
            positions: sim.positions(),
            velocities: Some(sim.velocities()),
            contacts: &contacts,
            radius_m: sim.derived.radius,
            origin: projectile_monomers.map(|p| (0..n).map(|k| u8::from(k >= p)).collect()),
            time_s: scene.start_time_s,
        };
        let title = format!("bouncemap state {}", path.display());
        if fmt == ExportFormat::Vtk {
            frame.to_vtk(&title)
        } else {
            frame.to_extxyz(&title)
        }
    } else {
        let agg = format::from_bytes(&bytes).with_context(|| format!("aggregate {}", path.display()))?;
        let frame = kernel::aggregate::frames::Frame {
            positions: &agg.positions,
            velocities: None,
            contacts: &agg.contacts,
            radius_m: agg.monomer_radius_m,
            origin: None,
            time_s: 0.0,
        };
        let title = format!("bouncemap aggregate, {} method, seed {}", agg.provenance.method, agg.provenance.seed);
        match fmt {
            ExportFormat::Json => format::to_json(&agg),
            ExportFormat::Xyz => format::to_xyz(&agg),
            ExportFormat::Extxyz => frame.to_extxyz(&title),
            ExportFormat::Vtk => frame.to_vtk(&title),
        }
    };
    match out {
        Some(p) => std::fs::write(&p, text).with_context(|| format!("writing {}", p.display())),
        None => {
            use std::io::Write;
            match std::io::stdout().write_all(text.as_bytes()) {
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
                r => r.context("writing to stdout"),
            }
        }
    }
}
