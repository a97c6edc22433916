//! `bouncemap`: bouncing maps of colliding dust aggregates (Seizinger & Kley 2013).

use anyhow::Result;
use bouncemap::{aggregates, backend, collide, reproduce, simulate, slurm, sweeps};
use clap::{Parser, Subcommand};
use std::path::PathBuf;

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
    Serve(sweeps::ServeArgs),
    /// Run a worker daemon that claims jobs from a coordinator and runs them.
    Work(sweeps::WorkArgs),
    /// Submit a sweep spec to a coordinator and follow its progress.
    Submit(sweeps::SubmitArgs),
    /// Show a sweep's status (or all sweeps).
    Status(sweeps::StatusArgs),
    /// Cancel a sweep's unfinished jobs; what ran stays.
    Cancel(sweeps::CancelArgs),
    /// Render a sweep's map as SVG, PNG or PDF (the page's rendering; the paper's layout by default).
    Plot(sweeps::PlotArgs),
    /// A sweep as a collision model for coagulation codes (JSON, docs/model.md).
    ExportModel(sweeps::ExportModelArgs),
    /// A coordinator, a local worker and a small built-in sweep: the page at the printed URL.
    Demo(sweeps::DemoArgs),
    /// Staff a sweep with a Slurm job array of workers sized to finish in about the hours
    /// asked: submits the sweep, writes the sbatch script, runs sbatch (`--dry-run`
    /// prints the script).
    Slurm(slurm::SlurmArgs),
    /// Benchmarks whose numbers go into BENCHMARKS.md: runs `bouncemap-bench` (the
    /// benches' own binary, beside this one) with these arguments; `bench --help` lists them.
    #[command(disable_help_flag = true)]
    Bench {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
}

fn main() {
    // Before any thread exists (lavapipe's inline mode, the SIMD path of BOUNCEMAP_SIMD).
    if let Err(e) = bouncemap::set_up_process() {
        eprintln!("error: {e}");
        std::process::exit(2);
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
    // One simulation at a time on the whole machine: its passes on threads of its own
    // that stay awake between them (kernel::team; 1.83× against rayon's 1.70× at two
    // threads, BENCHMARKS.md). The benches, which run many at once, keep rayon's pool.
    kernel::team::dedicate_threads(true);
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
        Command::Serve(a) => sweeps::serve(a),
        Command::Work(a) => sweeps::work(a),
        Command::Submit(a) => sweeps::submit(a),
        Command::Slurm(a) => slurm::run(a),
        Command::Status(a) => sweeps::status(a),
        Command::Cancel(a) => sweeps::cancel(a),
        Command::Plot(a) => sweeps::plot(a),
        Command::ExportModel(a) => sweeps::export_model(a),
        Command::Demo(a) => sweeps::demo(a),
        Command::Bench { args } => bench(args),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// `bouncemap bench …`: the benches live in their own binary (`bench/`, with the counting
/// allocator its memory numbers need, which no `serve` or `work` should pay for); this
/// runs it, found beside this binary (cargo builds both), with the same arguments.
fn bench(args: Vec<std::ffi::OsString>) -> Result<()> {
    let me = std::env::current_exe()?;
    let exe = me.with_file_name(format!("bouncemap-bench{}", std::env::consts::EXE_SUFFIX));
    if !exe.exists() {
        anyhow::bail!(
            "`bench` runs the benches' binary, {}, which is not built: `cargo build --release --bin bouncemap-bench` \
             (or run `cargo run --release --bin bouncemap-bench -- …`)",
            exe.display()
        );
    }
    let status = std::process::Command::new(&exe).args(&args).status()?;
    std::process::exit(status.code().unwrap_or(1));
}
