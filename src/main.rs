//! `bouncemap`: bouncing maps of colliding dust aggregates (Seizinger & Kley 2013).

mod aggregates;
mod backend;
mod bench;
mod collide;
mod runner;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use kernel::{LedgerRow, Scene};
use serde::Serialize;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "bouncemap", version, about = "Bouncing maps of colliding dust aggregates by molecular dynamics")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene file and print the result (JSON) with its energy ledger.
    Simulate {
        /// The scene (JSON): particles, contacts, material, effects, dt_s, duration_s.
        scene: PathBuf,
        /// Write the result here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write the final state as a scene that resumes the run.
        #[arg(long)]
        final_state: Option<PathBuf>,
        /// Worker threads (default: all cores). Results do not depend on it.
        #[arg(long)]
        threads: Option<usize>,
        #[command(flatten)]
        backend: backend::BackendArgs,
    },
    /// List the GPU adapters (Vulkan) with the precision modes each supports (JSON).
    Gpus,
    /// Generate an aggregate (cpe, bam, sc) and print its structure (JSON).
    Generate(aggregates::GenerateArgs),
    /// Print the structure of an aggregate file (JSON).
    Inspect { file: PathBuf },
    /// Export an aggregate file as plain JSON or XYZ for other tools.
    Export {
        file: PathBuf,
        #[arg(long, value_enum)]
        format: aggregates::ExportFormat,
        /// Write here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Collide two aggregates (files or generator specs) and print γ, γ₂, the outcome,
    /// the energy ledger and the provenance (JSON).
    Collide(Box<collide::CollideArgs>),
    /// Classify a final state (fragments, γ, γ₂, outcome).
    Outcome {
        state: PathBuf,
        /// Impact speed, for the coefficient of restitution.
        #[arg(long)]
        velocity_m_s: Option<f64>,
    },
    /// Run the coordinator: sweeps, the job queue, results (HTTP API under /api/v1).
    Serve(runner::ServeArgs),
    /// Run a worker daemon that claims jobs from a coordinator and runs them.
    Work(runner::WorkArgs),
    /// Submit a sweep spec to a coordinator and follow its progress.
    Submit(runner::SubmitArgs),
    /// Show a sweep's status (or all sweeps).
    Status(runner::StatusArgs),
    /// Render a sweep's map as SVG or PNG (the page's rendering).
    Plot(runner::PlotArgs),
    /// A coordinator, a local worker and a small built-in sweep: the page at the printed URL.
    Demo(runner::DemoArgs),
    /// Benchmarks whose numbers go into BENCHMARKS.md.
    Bench {
        #[command(subcommand)]
        which: bench::Which,
    },
}

#[derive(Serialize)]
pub struct SimulateResult {
    pub steps: u64,
    pub simulated_time_s: f64,
    pub wall_time_s: f64,
    pub monomer_steps_per_s: f64,
    pub stop_reason: kernel::StopReason,
    pub contacts: usize,
    pub energy_error_rel: f64,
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

pub fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        anyhow::ensure!(t >= 1, "--threads must be >= 1");
        b = b.num_threads(t);
    }
    Ok(b.build()?)
}

fn progress_printer(total_steps: u64) -> impl FnMut(&LedgerRow) {
    let tty = std::io::stderr().is_terminal();
    let start = Instant::now();
    move |row: &LedgerRow| {
        if tty {
            let frac = row.step as f64 / total_steps.max(1) as f64;
            let eta = if frac > 0.0 { start.elapsed().as_secs_f64() * (1.0 - frac) / frac } else { 0.0 };
            eprint!(
                "\r  step {}/{} ({:5.1} %)  t = {:.3e} s  contacts {}  E_kin {:.3e} J  ETA {:.0} s   ",
                row.step,
                total_steps,
                100.0 * frac,
                row.time_s,
                row.contacts,
                row.e_kin,
                eta
            );
            if row.step >= total_steps {
                eprintln!();
            }
        }
    }
}

fn simulate(
    scene_path: PathBuf,
    out: Option<PathBuf>,
    final_state: Option<PathBuf>,
    threads: Option<usize>,
    backend: backend::BackendArgs,
) -> Result<()> {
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
    Ok(())
}

fn main() {
    // Before any thread exists: lavapipe (the CPU Vulkan driver) runs inline, 10× faster
    // for the step's small dispatches, unless the user chose (kernel::gpu::LAVAPIPE_ENV).
    let (k, v) = kernel::gpu::LAVAPIPE_ENV;
    if std::env::var_os(k).is_none() {
        std::env::set_var(k, v);
    }
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Simulate { scene, out, final_state, threads, backend } => {
            simulate(scene, out, final_state, threads, backend)
        }
        Command::Gpus => backend::gpus(),
        Command::Generate(args) => aggregates::generate(args),
        Command::Inspect { file } => aggregates::inspect(&file),
        Command::Export { file, format, out } => aggregates::export(&file, format, out),
        Command::Collide(args) => collide::collide(*args),
        Command::Outcome { state, velocity_m_s } => collide::outcome(&state, velocity_m_s),
        Command::Serve(a) => runner::serve(a),
        Command::Work(a) => runner::work(a),
        Command::Submit(a) => runner::submit(a),
        Command::Status(a) => runner::status(a),
        Command::Plot(a) => runner::plot(a),
        Command::Demo(a) => runner::demo(a),
        Command::Bench { which } => bench::run(which),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
