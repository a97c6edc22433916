//! `bouncemap`: bouncing maps of colliding dust aggregates (Seizinger & Kley 2013).

mod aggregates;
mod backend;
mod bench;
mod collide;
mod estimate;
mod progress;
mod reproduce;
mod runner;
mod simulate;
mod slurm;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// Heap bytes live now (the allocator below counts them): `bench kernel` reports an
/// engine's memory per monomer from it.
pub static LIVE_BYTES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

struct Counting;

// SAFETY: forwards to the system allocator unchanged; only counts the sizes.
unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: std::alloc::Layout) -> *mut u8 {
        LIVE_BYTES.fetch_add(l.size(), std::sync::atomic::Ordering::Relaxed);
        std::alloc::System.alloc(l)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: std::alloc::Layout) {
        LIVE_BYTES.fetch_sub(l.size(), std::sync::atomic::Ordering::Relaxed);
        std::alloc::System.dealloc(p, l)
    }
    unsafe fn alloc_zeroed(&self, l: std::alloc::Layout) -> *mut u8 {
        LIVE_BYTES.fetch_add(l.size(), std::sync::atomic::Ordering::Relaxed);
        std::alloc::System.alloc_zeroed(l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: std::alloc::Layout, new: usize) -> *mut u8 {
        LIVE_BYTES.fetch_add(new, std::sync::atomic::Ordering::Relaxed);
        LIVE_BYTES.fetch_sub(l.size(), std::sync::atomic::Ordering::Relaxed);
        std::alloc::System.realloc(p, l, new)
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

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
        /// Check the energy-conservation error against this tolerance (relative to the
        /// largest kinetic energy, in (0, 1]): over it, the result says so and the
        /// command exits with status 3.
        #[arg(long)]
        energy_tolerance: Option<f64>,
        #[command(flatten)]
        backend: backend::BackendArgs,
    },
    /// List the GPU adapters (Vulkan) with the precision modes each supports (JSON).
    Gpus,
    /// Generate an aggregate (cpe, bam, sc) and print its structure (JSON).
    Generate(aggregates::GenerateArgs),
    /// Print the structure of an aggregate file (JSON).
    Inspect { file: PathBuf },
    /// Export an aggregate, a state or a collision's frames for other tools: extended
    /// XYZ (OVITO, ASE), legacy VTK (ParaView), or an aggregate as plain JSON or XYZ.
    Export(aggregates::ExportArgs),
    /// Collide two aggregates (files or generator specs) and print γ, γ₂, the outcome,
    /// the energy ledger and the provenance (JSON).
    Collide(Box<collide::CollideArgs>),
    /// Re-run a recorded collision (a result file or a coordinator's job) from its
    /// provenance and say whether it is identical, or where it differs and by how much.
    Reproduce(Box<reproduce::ReproduceArgs>),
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
    /// A sweep as a collision model for coagulation codes (JSON, docs/model.md).
    ExportModel(runner::ExportModelArgs),
    /// A coordinator, a local worker and a small built-in sweep: the page at the printed URL.
    Demo(runner::DemoArgs),
    /// Staff a sweep with a Slurm job array of workers sized to finish in about the hours
    /// asked: submits the sweep, writes the sbatch script, runs sbatch (`--dry-run`
    /// prints the script).
    Slurm(slurm::SlurmArgs),
    /// Benchmarks whose numbers go into BENCHMARKS.md.
    Bench {
        #[command(subcommand)]
        which: bench::Which,
    },
}

pub fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        anyhow::ensure!(t >= 1, "--threads must be >= 1");
        b = b.num_threads(t);
    }
    Ok(b.build()?)
}

fn main() {
    // Before any thread exists: lavapipe (the CPU Vulkan driver) runs inline, 10× faster
    // for the step's small dispatches, unless the user chose (kernel::gpu::LAVAPIPE_ENV).
    let (k, v) = kernel::gpu::LAVAPIPE_ENV;
    if std::env::var_os(k).is_none() {
        std::env::set_var(k, v);
    }
    let cli = Cli::parse();
    // Rust ignores SIGPIPE, so a write to a closed pipe (`export-model … | head`) panics
    // with "Broken pipe". The commands that print results die of it quietly instead, as
    // every Unix tool does; the long-running network ones keep ignoring it (their socket
    // writes report the error, and they must not die of one client).
    if !matches!(cli.command, Command::Serve { .. } | Command::Work { .. } | Command::Demo { .. }) {
        // SAFETY: before any thread is started; restores the default disposition.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    // The CPU contact pass's instruction set (kernel::simd): the best this machine has,
    // unless BOUNCEMAP_SIMD names one. Every path gives the same bits.
    if let Ok(name) = std::env::var("BOUNCEMAP_SIMD") {
        if let Err(e) = kernel::simd::SimdPath::parse(&name).and_then(kernel::simd::set_default) {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
    // One simulation at a time on the whole machine: its passes on threads of its own
    // that stay awake between them (kernel::team; 1.83× against rayon's 1.70× at two
    // threads, BENCHMARKS.md). The benches that run many simulations at once keep
    // rayon's pool, and `bench kernel` measures both.
    kernel::team::dedicate_threads(!matches!(cli.command, Command::Bench { .. }));
    let r = match cli.command {
        Command::Simulate { scene, out, final_state, threads, energy_tolerance, backend } => {
            simulate::simulate(scene, out, final_state, threads, energy_tolerance, backend)
        }
        Command::Gpus => backend::gpus(),
        Command::Generate(args) => aggregates::generate(args),
        Command::Inspect { file } => aggregates::inspect(&file),
        Command::Export(a) => aggregates::export(a),
        Command::Collide(args) => collide::collide(*args),
        Command::Reproduce(args) => reproduce::reproduce(*args),
        Command::Outcome { state, velocity_m_s } => collide::outcome(&state, velocity_m_s),
        Command::Serve(a) => runner::serve(a),
        Command::Work(a) => runner::work(a),
        Command::Submit(a) => runner::submit(a),
        Command::Slurm(a) => slurm::run(a),
        Command::Status(a) => runner::status(a),
        Command::Plot(a) => runner::plot(a),
        Command::ExportModel(a) => runner::export_model(a),
        Command::Demo(a) => runner::demo(a),
        Command::Bench { which } => bench::run(which),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
