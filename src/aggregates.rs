//! `bouncemap generate | inspect | export`: aggregate files at the edge of the kernel.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use kernel::aggregate::recipe::{self, Build, Recipe};
use kernel::aggregate::{bam, format, sc, Aggregate};
use serde::Serialize;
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
    /// Which φ the target is: outer (default: outer radius incl. r), centres (radius to
    /// the farthest centre) or gyration (√(5/3) R_g); docs/aggregates.md.
    #[arg(long, default_value = "outer")]
    pub filling_factor_definition: wire::PhiDefinition,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// BAM: where a migrating monomer goes.
    #[arg(long, default_value = "shortest")]
    pub migration: bam::Migration,
    /// BAM: p1,p2 (alternative to --filling-factor).
    #[arg(long, value_delimiter = ',')]
    pub migration_probabilities: Option<Vec<f64>>,
    /// The monomers' material: silicate (default), ice, ice_gundlach2015, or a JSON file
    /// holding a material object. Sizes are in its monomer radii (ice's are 0.1 µm).
    #[arg(long, default_value = "silicate")]
    pub material: String,
    #[arg(long)]
    pub out: PathBuf,
    /// Where static compaction simulates (the other methods are geometry, on the CPU).
    #[command(flatten)]
    pub backend: crate::backend::BackendArgs,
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
    /// The monomers' material (its name).
    pub material: String,
}

pub fn summary(agg: &Aggregate) -> Summary {
    Summary {
        structure: agg.structure(),
        method: agg.provenance.method.clone(),
        seed: agg.provenance.seed,
        diameter_um: agg.provenance.diameter_um,
        parameters: agg.provenance.parameters.clone(),
        material: agg.material.name.clone(),
    }
}

impl GenerateArgs {
    pub fn recipe(&self) -> Result<Recipe> {
        Ok(Recipe {
            method: self.method,
            diameter_um: self.diameter_um,
            filling_factor: self.filling_factor,
            seed: self.seed,
            migration: self.migration,
            migration_probabilities: self.migration_probabilities.clone(),
            filling_factor_definition: self.filling_factor_definition,
            material: crate::material_arg("--material", &self.material)?,
        })
    }
}

/// Build an aggregate from its recipe (`generate`'s flags or a generator spec), showing
/// static compaction's stages; an error names the flag (`--diameter-um`) of the recipe
/// field it concerns.
pub fn build(recipe: &Recipe) -> Result<Aggregate> {
    build_on(recipe, &kernel::Backend::Cpu)
}

/// `build` with static compaction on `backend`.
pub fn build_on(recipe: &Recipe, backend: &kernel::Backend) -> Result<Aggregate> {
    recipe.build_on(backend, &mut sc_progress_printer()).map_err(|e| match e {
        kernel::KernelError::Invalid { field, message } => {
            anyhow::anyhow!("--{} {message}", field.replace('_', "-"))
        }
        e => e.into(),
    })
}

/// Static compaction takes minutes: a bar on a terminal, a line per stage change and
/// at most one every few seconds in between elsewhere, on stderr.
fn sc_progress_printer() -> impl FnMut(&sc::Progress) -> bool {
    let start = Instant::now();
    let mut bar: Option<crate::progress::Progress> = None;
    let mut stage: Option<sc::Stage> = None;
    move |p: &sc::Progress| {
        let bar = bar.get_or_insert_with(|| crate::progress::Progress::spinner("sc"));
        let line = format!(
            "sc {:?}: step {}  {} φ {:.4} (target {})  φ_core {:.4}  E_kin/monomer {:.2e} J  {} monomers  {:.0} s",
            p.stage,
            p.steps,
            p.definition,
            p.filling_factor,
            p.target,
            p.filling_factor_core,
            p.kinetic_energy_per_monomer_j,
            p.monomers,
            start.elapsed().as_secs_f64()
        );
        if stage != Some(p.stage) {
            stage = Some(p.stage);
            bar.note(p.steps, line);
        } else {
            bar.set(p.steps, line);
        }
        true
    }
}

pub fn generate(a: GenerateArgs) -> Result<()> {
    let t0 = Instant::now();
    let recipe = a.recipe()?;
    if recipe.method != recipe::Method::Sc && a.backend.backend != wire::Backend::Cpu {
        bail!(
            "--backend {}: only static compaction (sc) simulates; {} is geometry, built on the CPU",
            a.backend.backend,
            recipe.method
        );
    }
    let agg = build_on(&recipe, &a.backend.resolve()?)?;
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
    /// Extended XYZ for OVITO and ASE, in their units: positions and radii in Å,
    /// velocities in Å/fs, masses in amu; fragment, contact count, origin.
    Extxyz,
    /// Legacy VTK polydata for ParaView: points, contacts as lines, the same point data.
    Vtk,
}

/// `export`: an aggregate file, a state (a `--final-state` or `simulate` scene, JSON) or
/// a collision's frames (`collide --frames`, a job's frames artifact) as a file a viewer
/// reads. `projectile_monomers` marks the first N monomers of a collision's state as the
/// projectile (origin 0) and the rest as the target (1).
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// An aggregate file, a state (`collide --final-state`, `simulate --final-state`)
    /// or frames (`collide --frames`, a job's frames artifact).
    #[arg(required_unless_present = "job")]
    pub file: Option<PathBuf>,
    /// Or a finished collision job's frames, by id (with --server, --token).
    #[arg(long, conflicts_with = "file")]
    pub job: Option<i64>,
    #[command(flatten)]
    pub coordinator: crate::sweeps::Coordinator,
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// Write here instead of stdout (VTK of several frames: one file each beside it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A collision's state: its first N monomers are the projectile (origin 0).
    #[arg(long)]
    pub projectile_monomers: Option<usize>,
}

pub fn export(a: ExportArgs) -> Result<()> {
    match (&a.file, a.job) {
        (Some(f), _) => export_file(f, a.format, a.out, a.projectile_monomers),
        (None, Some(id)) => {
            let (base, c) = a.coordinator.connect()?;
            let rt = crate::sweeps::runtime()?;
            let job = rt.block_on(c.job(id)).with_context(|| format!("job {id} from {base}"))?;
            let Some(hash) = job["result"]["frames_artifact"].as_str() else {
                bail!("job {id} has no frames (not a finished collision, or its sweep asked for \"frames\": 0)");
            };
            // A frames artifact is gzip: at most the coordinator's largest file (2 GiB).
            let bytes =
                rt.block_on(c.get_artifact(hash, 2 << 30)).with_context(|| format!("job {id}'s frames from {base}"))?;
            let frames = wire::frames::Frames::decode(&bytes[..]).with_context(|| format!("job {id}'s frames"))?;
            write_frames(&frames, a.format, a.out, &format!("bouncemap job {id} ({base})"))
        }
        (None, None) => bail!("give a file or --job ID"),
    }
}

fn export_file(path: &Path, fmt: ExportFormat, out: Option<PathBuf>, projectile_monomers: Option<usize>) -> Result<()> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let is_scene = bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{');
    let title = format!("bouncemap {}", path.display());
    if bytes.starts_with(&[0x1f, 0x8b]) {
        // gzip: a frames artifact.
        let frames = wire::frames::Frames::decode(&bytes[..]).with_context(|| format!("frames {}", path.display()))?;
        return write_frames(&frames, fmt, out, &title);
    }
    let frames = if is_scene {
        if matches!(fmt, ExportFormat::Json | ExportFormat::Xyz) {
            bail!("--format {fmt:?}: a state exports as extxyz or vtk (json and xyz are for aggregate files)");
        }
        let scene = kernel::Scene::from_json(std::str::from_utf8(&bytes).context("not UTF-8")?)
            .with_context(|| format!("state {}", path.display()))?;
        let sim = kernel::CpuSim::new(&scene).with_context(|| format!("state {}", path.display()))?;
        let n = sim.len();
        if let Some(p) = projectile_monomers.filter(|p| *p > n) {
            bail!("--projectile-monomers {p}: the state has {n} monomers");
        }
        let f = kernel::frames::frame(
            "state",
            0,
            scene.start_time_s,
            sim.positions(),
            Some(sim.velocities()),
            sim.contact_pairs().iter().copied(),
        );
        wire::frames::Frames::new(sim.derived.radius, n, projectile_monomers, vec![f])
    } else {
        let agg = format::from_bytes(&bytes).with_context(|| format!("aggregate {}", path.display()))?;
        match fmt {
            ExportFormat::Json => return write_text(&format::to_json(&agg), out),
            ExportFormat::Xyz => return write_text(&format::to_xyz(&agg), out),
            _ => {}
        }
        let contacts = agg.contacts.iter().map(|&(i, j)| (i as usize, j as usize));
        let f = kernel::frames::frame("aggregate", 0, 0.0, &agg.positions, None, contacts);
        wire::frames::Frames::new(agg.monomer_radius_m, agg.positions.len(), None, vec![f])
    };
    write_frames(&frames, fmt, out, &title)
}

/// Frames as extended XYZ (all of them, one block each) or VTK (one file per frame:
/// `OUT` itself for one frame, `OUT` with `-K-LABEL` before its extension for several).
pub fn write_frames(frames: &wire::frames::Frames, fmt: ExportFormat, out: Option<PathBuf>, title: &str) -> Result<()> {
    match fmt {
        ExportFormat::Extxyz => write_text(&frames.to_extxyz(title), out),
        ExportFormat::Vtk if frames.frames.len() == 1 => write_text(&frames.to_vtk(0, title), out),
        ExportFormat::Vtk => {
            let Some(out) = out else {
                bail!(
                    "--format vtk: {} frames are a file each; give --out (frame K is written as OUT-K-LABEL.vtk)",
                    frames.frames.len()
                );
            };
            let stem = out.with_extension("");
            for (k, f) in frames.frames.iter().enumerate() {
                let p = PathBuf::from(format!("{}-{k}-{}.vtk", stem.display(), f.label));
                std::fs::write(&p, frames.to_vtk(k, title)).with_context(|| format!("writing {}", p.display()))?;
                eprintln!("wrote {}", p.display());
            }
            Ok(())
        }
        ExportFormat::Json | ExportFormat::Xyz => {
            bail!("--format {fmt:?}: frames export as extxyz or vtk (json and xyz are for aggregate files)")
        }
    }
}

fn write_text(text: &str, out: Option<PathBuf>) -> Result<()> {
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
