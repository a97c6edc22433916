//! `bouncemap-bench` (also run as `bouncemap bench …`): the measurements behind
//! BENCHMARKS.md. Every comparison is a ratio of runs made in the same invocation (the
//! machines are shared and noisy). Its own binary, so the counting allocator below (the
//! memory per monomer of `kernel`) is in no product command.

pub mod accuracy;
mod accuracy_map;
pub mod chaos;
mod hostile;
pub mod map;
pub mod queue;
pub mod reads;
mod refine;
mod size_trend;
pub mod structure;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use kernel::builders::{equilibrium_distance, fcc_ball};
use kernel::scene::{Effect, Particles, Scene, Wall};
use kernel::{Backend, Material};
use serde::Serialize;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

/// Heap bytes live now (the allocator below counts them): `kernel` reports an engine's
/// memory per monomer from it.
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
#[command(
    name = "bouncemap-bench",
    version,
    about = "The measurements behind BENCHMARKS.md (also `bouncemap bench …`)"
)]
struct Cli {
    #[command(subcommand)]
    which: Which,
}

fn main() {
    if let Err(e) = bouncemap::set_up_process() {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
    let cli = Cli::parse();
    // SAFETY: before any thread is started; a closed pipe ends a bench quietly.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // The benches run many simulations at once on rayon's pool; `kernel` measures both.
    kernel::team::dedicate_threads(false);
    if let Err(e) = run(cli.which) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// `kernel`'s settings.
#[derive(clap::Args)]
pub struct KernelArgs {
    /// Thread counts to measure.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 2])]
    pub threads: Vec<usize>,
    /// Timed steps (after `--warmup` untimed ones), as in the LAMMPS input.
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    #[arg(long, default_value_t = 200)]
    pub warmup: u64,
    /// Rounds of our measurements, each followed by a LAMMPS run; the table gives the
    /// best and the median of the rounds, ours against LAMMPS' median (the machine is
    /// shared).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Ball radius in fcc cells (8.4 gives the peer's 10,005 monomers).
    #[arg(long, default_value_t = 8.4)]
    pub radius_cells: f64,
    /// The LAMMPS input to run beside us; skipped when `lmp` is not installed.
    #[arg(long, default_value = "examples/peers/lammps_fcc_ball.in")]
    pub lammps_input: PathBuf,
    /// Do not run LAMMPS even if it is installed.
    #[arg(long)]
    pub no_lammps: bool,
    /// Leave out the real collision (two 30 µm CPE, φ 0.5, head-on at 1 m/s, the
    /// first `--steps` after touch) timed beside the ball.
    #[arg(long)]
    pub no_collision: bool,
    /// Also time the ball on one thread on each of these instruction sets of the
    /// contact pass and the predictor (avx512, avx2, generic, scalar; `all`: every
    /// one this machine has), interleaved in the same rounds: what the SIMD paths
    /// buy, side by side.
    #[arg(long, value_delimiter = ',')]
    pub simd: Vec<String>,
    /// The threads the passes run on at more than one thread, each measured in the
    /// same rounds: `team` (threads of the simulation's own that spin between passes,
    /// `kernel::team`; what `collide`, `simulate` and workers use) and `rayon` (the
    /// shared pool, whose idle threads sleep between passes).
    #[arg(long, value_delimiter = ',', default_values_t = vec!["team".to_string(), "rayon".to_string()])]
    pub pools: Vec<String>,
    /// The CPU precisions to time, each at every thread count and pool in the same
    /// rounds: f64 (the reference) and mixed (the contact math in f32).
    #[arg(long, value_delimiter = ',', default_values_t = vec![wire::Precision::F64, wire::Precision::Mixed])]
    pub precisions: Vec<wire::Precision>,
    /// cpu (the thread counts above, beside LAMMPS) or gpu (every precision mode
    /// the adapter supports, at each of `--monomers`).
    #[arg(long, default_value = "cpu")]
    pub backend: wire::Backend,
    #[arg(long)]
    pub adapter: Option<String>,
    /// GPU scene sizes (fcc balls of about this many monomers); a size whose
    /// buffers exceed the adapter's binding limit is reported as refused.
    #[arg(long, value_delimiter = ',', default_values_t = vec![10_000, 100_000, 1_000_000])]
    pub monomers: Vec<usize>,
}

#[derive(Subcommand)]
pub enum Which {
    /// Monomer-steps/s of the full model on the 10,005-monomer fcc ball of
    /// examples/peers/lammps_fcc_ball.in, at each thread count, beside LAMMPS when `lmp` exists.
    Kernel(KernelArgs),
    /// What accuracy costs in time: a reference collision and the two-monomer
    /// threshold over time steps × backends × precision modes (table, CSV, SVG).
    Accuracy {
        /// Time steps (s).
        #[arg(long, value_delimiter = ',', default_values_t = vec![0.25e-10, 0.5e-10, 1e-10, 2e-10, 3e-10])]
        dt_s: Vec<f64>,
        /// Diameter of the two CPE aggregates (φ 0.5; 8 µm: 268 monomers in all).
        #[arg(long, default_value_t = 8.0)]
        diameter_um: f64,
        /// 3 m/s: partial fragmentation (γ ≈ 0.46), sensitive to the integration.
        #[arg(long, default_value_t = 3.0)]
        velocity_m_s: f64,
        /// The collision's simulated time (µs), the same for every run.
        #[arg(long, default_value_t = 1.0)]
        max_time_us: f64,
        #[arg(long)]
        adapter: Option<String>,
        #[arg(long, default_value = "docs/accuracy")]
        out_prefix: PathBuf,
        /// Only re-draw OUT_PREFIX.svg from OUT_PREFIX.csv (measured before, elsewhere).
        #[arg(long)]
        replot: bool,
    },
    /// The filling factor – coordination number relation of every generator at one
    /// size (the paper's Fig. 2), as CSV and SVG.
    Structure {
        #[arg(long, default_value_t = 10.0)]
        diameter_um: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Static-compaction targets (each takes minutes).
        #[arg(long, value_delimiter = ',', default_value = "0.3,0.4,0.5,0.55")]
        sc_filling_factors: Vec<f64>,
        /// Leave static compaction out (CPE and BAM only: seconds).
        #[arg(long)]
        no_sc: bool,
        #[arg(long, default_value = "docs/structure")]
        out_prefix: PathBuf,
    },
    /// Generation times (CPE and BAM at 60 µm) and the aggregate file's write and load
    /// times at ~350,000 monomers.
    Generate {
        #[arg(long, default_value_t = 60.0)]
        diameter_um: f64,
    },
    /// What the time step costs and changes on a whole map (issue 16): the same map at
    /// each dt (CPU f64), the cells whose outcome changes, how far each boundary moves,
    /// the wall-time ratio.
    AccuracyMap {
        #[command(flatten)]
        domain: MapDomain,
        /// Cells along φ and v (sampled at their centres).
        #[arg(long, value_delimiter = ',', default_values_t = vec![8, 16])]
        cells: Vec<usize>,
        /// Time steps (s) on the CPU; the finest is the reference.
        #[arg(long, value_delimiter = ',', default_values_t = vec![1e-10, 3e-10])]
        dt_s: Vec<f64>,
        /// Also run the map at the default dt on the GPU in these precision modes
        /// (f64, mixed, f32; `all`: every one the adapter has).
        #[arg(long, value_delimiter = ',')]
        gpu: Vec<String>,
        /// The GPU adapter (index, PCI bus or name part; default: the first).
        #[arg(long)]
        adapter: Option<String>,
        #[arg(long, default_value = "docs/accuracy-map")]
        out_prefix: PathBuf,
        /// The energy tolerance of the tolerance-driven run (the runner's default plan:
        /// each cell's step from the error model, re-run while it misses), and the one
        /// the fixed steps' cells are flagged by.
        #[arg(long, default_value_t = wire::accuracy::DEFAULT_ENERGY_TOLERANCE)]
        energy_tolerance: f64,
    },
    /// An adaptive map against the full grid it stands for (issue 16): the fraction of
    /// the collisions it runs and of the cells whose outcome it gives the same.
    Refine {
        #[command(flatten)]
        domain: MapDomain,
        /// Coarse cells along φ and v (with `levels`: the full grid has coarse·2^levels).
        #[arg(long, value_delimiter = ',', default_values_t = vec![2, 4])]
        coarse: Vec<usize>,
        #[arg(long, default_value_t = 3)]
        levels: u32,
        /// Orientations per cell, one run each: 1 aligned, more random (the runner's
        /// seeds), each against its own full grid.
        #[arg(long, value_delimiter = ',', default_values_t = vec![1, 3])]
        orientations: Vec<usize>,
        /// The caps on a mixed cell's orientations (`refine.max_orientations`), one
        /// adaptive run each for every random count at or under it.
        #[arg(long, value_delimiter = ',', default_values_t = vec![3, 12])]
        max_orientations: Vec<usize>,
        #[arg(long, default_value = "docs/refine-cpe8")]
        out_prefix: PathBuf,
    },
    /// What size does (issue 40): per kind and diameter, the onset of fragmentation
    /// (bisected) and the bouncing share at low speed, head-on, random orientations, the
    /// runner's step plan. Slow: about an hour with the defaults; resumes from its file.
    SizeTrend {
        #[arg(long, value_delimiter = ',', default_values_t = vec![6.0, 10.0, 14.0, 20.0])]
        sizes_um: Vec<f64>,
        /// METHOD:PHI, e.g. cpe:0.5,bam:0.35.
        #[arg(long, value_delimiter = ',', default_values_t = vec!["cpe:0.5".to_string(), "bam:0.35".to_string()])]
        kinds: Vec<String>,
        /// Which φ the kinds' filling factors are (the paper's: centres).
        #[arg(long, default_value = "centres")]
        filling_factor_definition: String,
        #[arg(long, value_delimiter = ',', default_values_t = vec![0.5, 1.0, 2.0, 4.0, 8.0, 16.0])]
        velocities_m_s: Vec<f64>,
        #[arg(long, default_value_t = 3)]
        orientations: usize,
        /// Bisection steps of the onset's bracket (each halves it in log v).
        #[arg(long, default_value_t = 2)]
        bisect: u32,
        /// The bouncing share counts the collisions at or below this speed.
        #[arg(long, default_value_t = 1.0)]
        low_max_m_s: f64,
        #[arg(long, default_value = "docs/size-trend")]
        out_prefix: PathBuf,
    },
    /// A small bouncing map (CPE by default: 6 φ × 8 v, head-on, aligned), as CSV and
    /// SVG, with the time it took. Slow: minutes.
    Map {
        #[arg(long, default_value = "cpe")]
        kind: String,
        #[arg(long, default_value_t = 10.0)]
        diameter_um: f64,
        #[arg(long, value_delimiter = ',', default_values_t = vec![0.25, 0.3, 0.35, 0.4, 0.45, 0.5])]
        filling_factors: Vec<f64>,
        #[arg(long, value_delimiter = ',', default_values_t = vec![0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 3.0, 10.0])]
        velocities_m_s: Vec<f64>,
        #[arg(long, default_value = "docs/map-cpe10")]
        out_prefix: PathBuf,
        /// Cap on each collision's simulated time (µs); the stop rule usually ends sooner.
        #[arg(long, default_value_t = 20.0)]
        max_time_us: f64,
    },
    /// The coordinator under load: simulated workers claim and complete no-op jobs over
    /// HTTP on loopback; claims+completions per second, claim latency, duplicates.
    Queue {
        #[arg(long, default_value_t = 64)]
        workers: usize,
        #[arg(long, default_value_t = 10_000)]
        jobs: usize,
    },
    /// What reads cost at the paper's scale: a 1008-cell sweep whose collisions all have
    /// `--rows`-row ledgers; time and bytes of the map, its SVG, the status and the CSV.
    Reads {
        #[arg(long, default_value_t = 10_000)]
        rows: usize,
        #[arg(long, default_value_t = 20)]
        repeat: usize,
    },
    /// Random inputs at every boundary (`--cases` each): aggregate files, scene files and
    /// checkpoints in the kernel; sweep specs and every worker-protocol body on the
    /// coordinator. Fails on any panic, server error, or refusal that changed the database.
    Fuzz {
        #[arg(long, default_value_t = 10_000)]
        cases: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// A sweep of real, short collisions (CPE 6 µm, 1 µs each) under chaos: worker
    /// processes killed, the coordinator restarted and kept away longer than the lease;
    /// then the same sweep clean. Fails unless 0 lost, 0 duplicated successes and every
    /// γ, γ₂, outcome equal to the clean run's. The default is ≥ 1,000 collisions.
    Chaos(chaos::ChaosArgs),
    /// The requests of issue 28 against a real coordinator on loopback: per attack the
    /// answer, the coordinator's peak RSS and CPU time, and whether it is still up.
    Hostile {
        #[arg(long, default_value = "docs/hostile.json")]
        out: PathBuf,
    },
    /// The cost of declaring effects a scene does not need: the same ball with the
    /// collision model, then with viscous damping (κ = 0) and a far wall declared too.
    Effects {
        #[arg(long, default_value_t = 1000)]
        steps: u64,
        #[arg(long, default_value_t = 6.0)]
        radius_cells: f64,
        #[arg(long)]
        threads: Option<usize>,
        /// cpu, or gpu (each precision mode the adapter supports).
        #[arg(long, default_value = "cpu")]
        backend: wire::Backend,
        #[arg(long)]
        adapter: Option<String>,
    },
}

/// fcc ball radius (cells) for about `n` monomers: n ≈ 4 · (4/3)π r³.
fn radius_for(n: usize) -> f64 {
    (n as f64 / (16.0 * std::f64::consts::PI / 3.0)).cbrt()
}

fn gpu_kernel(adapter: Option<&str>, sizes: &[usize], steps: u64, warmup: u64) -> Result<()> {
    let gpu = kernel::gpu::Gpu::open(adapter)?;
    let info = gpu.info().clone();
    eprintln!("adapter {}: {} ({}, {})", info.index, info.name, info.device_type, info.driver);
    println!("adapter: {} ({})\n", info.name, info.driver);
    println!("| monomers | precision | monomer-steps/s | steps/s | vs f64 |");
    println!("|---|---|---|---|---|");
    for &n in sizes {
        let scene = ball_scene(radius_for(n), kernel::scene::default_effects());
        let mut f64_rate = None;
        for p in kernel::gpu::Precision::ALL {
            if !gpu.supports(p) {
                println!("| {n} | {} | not supported by the adapter | | |", p.name());
                continue;
            }
            match time_steps_on(&Backend::Gpu { gpu: gpu.clone(), precision: p }, &scene, None, warmup, steps) {
                Ok((sps, m)) => {
                    let rate = sps * m as f64;
                    if p == kernel::gpu::Precision::F64 {
                        f64_rate = Some(rate);
                    }
                    let vs = f64_rate.map(|f| format!("{:.2}x", rate / f)).unwrap_or("-".into());
                    eprintln!("{m} monomers {}: {rate:.3e} monomer-steps/s", p.name());
                    println!("| {m} | {} | {rate:.3e} | {sps:.1} | {vs} |", p.name());
                }
                Err(e) => {
                    eprintln!("{n} monomers {}: {e}", p.name());
                    println!("| {n} | {} | refused: {e} | | |", p.name());
                }
            }
        }
    }
    Ok(())
}

fn ball_scene(radius_cells: f64, effects: Vec<Effect>) -> Scene {
    let m = Material::silicate();
    let pos = fcc_ball(equilibrium_distance(&m), radius_cells);
    let mut scene = Scene::new(Particles::at(pos.iter().map(|p| p.to_array()).collect()), 0.0);
    scene.effects = effects;
    scene
}

/// Steps per second of `steps` steps after `warmup` on a backend (the CPU in a pool
/// of `threads`; a GPU `advance` ends with a read-back, so the time is the GPU's, not
/// the submission's).
fn time_steps_on(
    backend: &Backend,
    scene: &Scene,
    threads: Option<usize>,
    warmup: u64,
    steps: u64,
) -> Result<(f64, usize)> {
    let pool = bouncemap::thread_pool(threads)?;
    pool.install(|| {
        let mut sim = backend.create(scene)?;
        sim.advance(warmup)?;
        let t0 = Instant::now();
        sim.advance(steps)?;
        Ok((steps as f64 / t0.elapsed().as_secs_f64(), sim.len()))
    })
}

/// The map `bench refine` and `bench accuracy-map` run: two CPE of a diameter over a
/// domain of φ × v (log), each collision capped.
#[derive(clap::Args, Debug)]
pub struct MapDomain {
    #[arg(long, default_value_t = 8.0)]
    diameter_um: f64,
    #[arg(long, value_delimiter = ',', default_values_t = vec![0.2, 0.5])]
    filling_factor_domain: Vec<f64>,
    #[arg(long, value_delimiter = ',', default_values_t = vec![0.05, 20.0])]
    velocity_domain_m_s: Vec<f64>,
    /// Cap on each collision's simulated time (µs); the stop rule usually ends sooner.
    #[arg(long, default_value_t = 20.0)]
    max_time_us: f64,
}

impl MapDomain {
    /// The domain divided into `cells` (φ, v) cells (`flag` names them), `levels` deep.
    fn grid(&self, cells: &[usize], flag: &str, levels: u32) -> Result<wire::refine::Grid> {
        let (p, v) = (&self.filling_factor_domain, &self.velocity_domain_m_s);
        if p.len() != 2 || v.len() != 2 || cells.len() != 2 {
            anyhow::bail!("--filling-factor-domain, --velocity-domain-m-s and {flag} take two values each");
        }
        Ok(wire::refine::Grid { phi: (p[0], p[1]), v: (v[0], v[1]), n_phi: cells[0], n_v: cells[1], levels })
    }
}

/// Two 30 µm CPE at φ 0.5 (seeds 1 and 2), head-on at 1 m/s, run to the first step with
/// a contact between them: that state, as a scene (its `time_steps` are the collision's
/// first steps after touch).
fn collision_at_touch() -> Result<Scene> {
    use kernel::aggregate::recipe::{Build, Recipe};
    let recipe = |seed| -> Recipe { format!("cpe:d=30,phi=0.5,seed={seed}").parse().expect("a recipe") };
    let (a, b) = (recipe(1).build()?, recipe(2).build()?);
    let prep = kernel::collision::prepare(&a, &b, &kernel::collision::CollisionSpec::head_on(1.0))?;
    let mut sim = Backend::Cpu.create(&prep.scene)?;
    sim.set_split(prep.projectile_monomers);
    let mut guard = 0;
    while sim.touched_step()?.is_none() {
        sim.advance(50)?;
        guard += 1;
        anyhow::ensure!(guard < 10_000, "the aggregates did not touch");
    }
    Ok(sim.final_state(&prep.scene)?)
}

/// The heap an engine of this scene holds once built and stepped a little, per monomer
/// (counted by the binary's allocator, `crate::LIVE_BYTES`).
fn bytes_per_monomer(scene: &Scene) -> Result<f64> {
    use std::sync::atomic::Ordering::Relaxed;
    let before = crate::LIVE_BYTES.load(Relaxed);
    let mut sim = Backend::Cpu.create(scene)?;
    sim.advance(10)?;
    let after = crate::LIVE_BYTES.load(Relaxed);
    let n = sim.len();
    drop(sim);
    Ok(after.saturating_sub(before) as f64 / n as f64)
}

/// The best and the median of a benchmark's rounds (the upper median of an even count).
fn best_and_median(rounds: &[f64]) -> (f64, f64) {
    let mut v = rounds.to_vec();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (v[v.len() - 1], v[v.len() / 2])
}

/// `time_steps_on` the CPU.
fn time_steps(scene: &Scene, threads: Option<usize>, warmup: u64, steps: u64) -> Result<(f64, usize)> {
    time_steps_on(&Backend::Cpu, scene, threads, warmup, steps)
}

#[derive(Serialize)]
struct KernelRow {
    code: String,
    backend: &'static str,
    threads: usize,
    monomers: usize,
    steps: u64,
    monomer_steps_per_s: f64,
}

/// LAMMPS' own "Loop time" of the second (timed) run of the peer input, on one core.
fn run_lammps(input: &std::path::Path) -> Result<Option<(f64, u64, usize)>> {
    if Command::new("lmp").arg("-h").output().is_err() {
        return Ok(None);
    }
    // LAMMPS prints its "Loop time" lines on the screen (stdout); one run, serial.
    let out = Command::new("lmp")
        .args(["-in", input.to_str().context("input path")?, "-log", "none", "-echo", "none"])
        .env("OMP_NUM_THREADS", "1")
        .output()
        .context("running lmp")?;
    let text = String::from_utf8_lossy(&out.stdout);
    let mut last = None;
    for line in text.lines() {
        // "Loop time of 14.2 on 1 procs for 2000 steps with 10005 atoms"
        if let Some(rest) = line.strip_prefix("Loop time of ") {
            let w: Vec<&str> = rest.split_whitespace().collect();
            if w.len() >= 9 {
                let secs: f64 = w[0].parse()?;
                let steps: u64 = w[5].parse()?;
                let atoms: usize = w[8].parse()?;
                last = Some((secs, steps, atoms));
            }
        }
    }
    anyhow::ensure!(last.is_some(), "no \"Loop time\" in LAMMPS output:\n{}", String::from_utf8_lossy(&out.stderr));
    Ok(last)
}

pub fn run(which: Which) -> Result<()> {
    match which {
        Which::Kernel(a) if matches!(a.backend, wire::Backend::Gpu) => {
            gpu_kernel(a.adapter.as_deref(), &a.monomers, a.steps, a.warmup)?
        }
        Which::Kernel(a) => cpu_kernel(a)?,
        Which::Accuracy { out_prefix, replot: true, .. } => {
            accuracy::replot(&out_prefix.with_extension("csv"), &out_prefix.with_extension("svg"))?
        }
        Which::Accuracy { dt_s, diameter_um, velocity_m_s, max_time_us, adapter, out_prefix, .. } => {
            accuracy::run(&dt_s, diameter_um, velocity_m_s, max_time_us, adapter.as_deref(), &out_prefix)?
        }
        Which::Structure { diameter_um, seed, sc_filling_factors, no_sc, out_prefix } => {
            let sc = if no_sc { Vec::new() } else { sc_filling_factors };
            structure::run(diameter_um, seed, &sc, &out_prefix)?
        }
        Which::Generate { diameter_um } => structure::generation_times(diameter_um)?,
        Which::SizeTrend {
            sizes_um,
            kinds,
            filling_factor_definition,
            velocities_m_s,
            orientations,
            bisect,
            low_max_m_s,
            out_prefix,
        } => {
            let kinds = kinds
                .iter()
                .map(|k| k.parse::<size_trend::Kind>().map_err(|e| anyhow::anyhow!("--kinds: {e}")))
                .collect::<Result<Vec<_>>>()?;
            let definition = filling_factor_definition
                .parse::<wire::PhiDefinition>()
                .map_err(|e| anyhow::anyhow!("--filling-factor-definition: {e}"))?;
            size_trend::run(&size_trend::Args {
                sizes_um,
                kinds,
                definition,
                velocities_m_s,
                orientations,
                bisect,
                low_max_m_s,
                out_prefix,
            })?
        }
        Which::Map { kind, diameter_um, filling_factors, velocities_m_s, out_prefix, max_time_us } => {
            map::run(&kind, diameter_um, &filling_factors, &velocities_m_s, &out_prefix, max_time_us * 1e-6)?
        }
        Which::Refine { domain, coarse, levels, orientations, max_orientations, out_prefix } => {
            let grid = domain.grid(&coarse, "--coarse", levels)?;
            refine::run(
                domain.diameter_um,
                grid,
                domain.max_time_us * 1e-6,
                &orientations,
                &max_orientations,
                &out_prefix,
            )?
        }
        Which::AccuracyMap { domain, cells, dt_s, gpu, adapter, out_prefix, energy_tolerance } => {
            if dt_s.is_empty() {
                anyhow::bail!("--dt-s takes one or more values");
            }
            let grid = domain.grid(&cells, "--cells", 0)?;
            let gpu = if gpu.is_empty() {
                None
            } else {
                let g = kernel::gpu::Gpu::open(adapter.as_deref())?;
                let modes: Vec<wire::Precision> = if gpu.iter().any(|m| m == "all") {
                    g.info().precisions.clone()
                } else {
                    let mut modes = Vec::new();
                    for m in &gpu {
                        let p: wire::Precision =
                            m.parse().map_err(|e| anyhow::anyhow!("--gpu {m}: {e} (f64, mixed, f32 or all)"))?;
                        g.require(p).map_err(|e| anyhow::anyhow!("--gpu {m}: {e}"))?;
                        modes.push(p);
                    }
                    modes
                };
                Some((g, modes))
            };
            if !wire::accuracy::tolerance_in_range(energy_tolerance) {
                anyhow::bail!(
                    "--energy-tolerance must lie in {}, got {energy_tolerance}",
                    wire::accuracy::tolerance_range_words()
                );
            }
            accuracy_map::run(
                domain.diameter_um,
                grid,
                &dt_s,
                domain.max_time_us * 1e-6,
                &out_prefix,
                gpu,
                energy_tolerance,
            )?
        }
        Which::Queue { workers, jobs } => queue::run(workers, jobs)?,
        Which::Chaos(args) => println!("{}", serde_json::to_string_pretty(&chaos::run(args)?)?),
        Which::Hostile { out } => {
            let r = serde_json::to_string_pretty(&hostile::run()?)?;
            println!("{r}");
            std::fs::write(&out, r).with_context(|| format!("writing {}", out.display()))?;
        }
        Which::Reads { rows, repeat } => reads::reads(rows, repeat)?,
        Which::Fuzz { cases, seed } => reads::fuzz(cases, seed)?,
        Which::Effects { steps, radius_cells, backend: wire::Backend::Gpu, adapter, .. } => {
            gpu_effects(adapter.as_deref(), steps, radius_cells)?
        }
        Which::Effects { steps, radius_cells, threads, .. } => cpu_effects(steps, radius_cells, threads)?,
    }
    Ok(())
}

/// `kernel` on the CPU: the ball (and the collision from touch) at each thread count and
/// pool, the SIMD paths, the memory per monomer, beside LAMMPS when it is installed.
fn cpu_kernel(a: KernelArgs) -> Result<()> {
    let KernelArgs {
        threads,
        steps,
        warmup,
        radius_cells,
        lammps_input,
        no_lammps,
        repeat,
        no_collision,
        simd,
        pools,
        precisions,
        ..
    } = a;
    let backends: Vec<(wire::Precision, Backend)> =
        precisions.iter().map(|&p| Ok((p, Backend::cpu(p)?))).collect::<Result<_>>()?;
    if let Some(p) = pools.iter().find(|p| !["team", "rayon"].contains(&p.as_str())) {
        anyhow::bail!("--pools: {p:?} is not team or rayon");
    }
    if pools.is_empty() {
        anyhow::bail!("--pools takes team, rayon or both");
    }
    // Each measured configuration: precision, threads and, above one thread, the pool.
    let mut configs: Vec<(usize, &str, usize)> = Vec::new();
    for b in 0..backends.len() {
        for &t in &threads {
            let kinds: Vec<&str> = if t == 1 { vec![""] } else { pools.iter().map(|p| p.as_str()).collect() };
            configs.extend(kinds.into_iter().map(|k| (t, k, b)));
        }
    }
    let label = |t: usize, pool: &str, b: usize| {
        let p = if backends[b].0 == wire::Precision::F64 { String::new() } else { format!("{}, ", backends[b].0) };
        if pool.is_empty() {
            format!("{p}{t} thread(s)")
        } else {
            format!("{p}{t} thread(s), {pool}")
        }
    };
    use kernel::simd::{self as ks, SimdPath};
    let default_path = ks::default_path();
    eprintln!("CPU contact pass: {} (BOUNCEMAP_SIMD forces another)", default_path.name());
    let paths: Vec<SimdPath> = if simd.iter().any(|s| s == "all") {
        SimdPath::available()
    } else {
        simd.iter().map(|s| SimdPath::parse(s)).collect::<Result<_, _>>()?
    };
    let mut path_samples: Vec<Vec<f64>> = vec![Vec::new(); paths.len()];
    let scene = ball_scene(radius_cells, kernel::scene::default_effects());
    let mut samples: Vec<Vec<f64>> = vec![Vec::new(); configs.len()];
    let mut monomers = 0;
    let mut lammps = None;
    // The collision: built once, run from its touch (`collision_at_touch`).
    let collision = if no_collision { None } else { Some(collision_at_touch()?) };
    let mut coll_samples: Vec<Vec<f64>> = vec![Vec::new(); configs.len()];
    let mut memory: Vec<(&str, usize, f64)> = Vec::new();
    let dedicated = kernel::team::dedicated();
    for round in 0..repeat.max(1) {
        for (k, &(t, pool, b)) in configs.iter().enumerate() {
            kernel::team::dedicate_threads(pool == "team");
            let backend = &backends[b].1;
            let (sps, n) = time_steps_on(backend, &scene, Some(t), warmup, steps)?;
            monomers = n;
            let what = label(t, pool, b);
            eprintln!("round {round}: bouncemap cpu, {what}: {:.3e} monomer-steps/s", sps * n as f64);
            samples[k].push(sps * n as f64);
            if let Some(state) = &collision {
                let (sps_c, nc) = time_steps_on(backend, state, Some(t), 0, steps)?;
                eprintln!(
                    "round {round}: collision (two 30 µm CPE φ 0.5 at 1 m/s, from touch), {what}: {:.3e} monomer-steps/s",
                    sps_c * nc as f64
                );
                coll_samples[k].push(sps_c * nc as f64);
            }
        }
        kernel::team::dedicate_threads(dedicated);
        for (k, &p) in paths.iter().enumerate() {
            ks::set_default(p)?;
            let timed = time_steps(&scene, Some(1), warmup, steps);
            ks::set_default(default_path)?;
            let (sps, n) = timed?;
            eprintln!("round {round}: fcc ball, 1 thread, {}: {:.3e} monomer-steps/s", p.name(), sps * n as f64);
            path_samples[k].push(sps * n as f64);
        }
        if round == 0 {
            memory.push(("fcc ball", monomers, bytes_per_monomer(&scene)?));
            if let Some(state) = &collision {
                memory.push(("collision", state.particles.positions_m.len(), bytes_per_monomer(state)?));
            }
        }
        // LAMMPS in every round, so that its median and ours come from the same stretch
        // of a shared machine's load (one run of it once swung the ratio by ±20 %).
        if !no_lammps && (round == 0 || lammps.is_some()) {
            match run_lammps(&lammps_input)? {
                Some((secs, st, atoms)) => {
                    let v = atoms as f64 * st as f64 / secs;
                    eprintln!("round {round}: LAMMPS, 1 core: {atoms} atoms, {v:.3e} atom-steps/s");
                    lammps.get_or_insert((Vec::new(), atoms)).0.push(v);
                }
                None => eprintln!("LAMMPS (lmp) not installed: peer not measured (scripts/install-peers.sh)"),
            }
        }
    }
    let mut rows = Vec::new();
    for (k, &(t, pool, b)) in configs.iter().enumerate() {
        let (best, median) = best_and_median(&samples[k]);
        rows.push((format!("bouncemap cpu, {}", label(t, pool, b)), t, monomers, best, median));
    }
    if let Some(state) = &collision {
        for (k, &(t, pool, b)) in configs.iter().enumerate() {
            let (best, median) = best_and_median(&coll_samples[k]);
            let n = state.particles.positions_m.len();
            rows.push((format!("bouncemap cpu, collision from touch, {}", label(t, pool, b)), t, n, best, median));
        }
    }
    let lammps_rate = lammps.as_ref().map(|(v, atoms)| {
        let (best, median) = best_and_median(v);
        rows.push(("LAMMPS granular (jkr, mindlin, sds, marshall), 1 core".into(), 1, *atoms, best, median));
        median
    });
    if !paths.is_empty() {
        let scalar = paths.iter().position(|p| *p == SimdPath::Scalar).map(|k| best_and_median(&path_samples[k]).1);
        println!("| SIMD path (fcc ball, 1 thread) | best monomer-steps/s | median | median / scalar |");
        println!("|---|---|---|---|");
        for (k, p) in paths.iter().enumerate() {
            let (best, med) = best_and_median(&path_samples[k]);
            let vs = scalar.map(|s| format!("{:.2}x", med / s)).unwrap_or("-".into());
            println!("| {} | {best:.3e} | {med:.3e} | {vs} |", p.name());
        }
        println!();
    }
    // Each scene against its own one-thread run in f64 (the first row of its kind).
    let own_1 = |name: &str| {
        let coll = name.contains("collision");
        rows.iter().find(|r| r.1 == 1 && r.0.contains("collision") == coll).map(|r| r.4)
    };
    println!("| code | threads | monomers | best monomer-steps/s | median | median / LAMMPS | median / own 1 thread |");
    println!("|---|---|---|---|---|---|---|");
    for (name, t, n, best, median) in &rows {
        let vs_l = lammps_rate.map(|l| format!("{:.2}x", median / l)).unwrap_or("-".into());
        let vs_1 = if name.starts_with("bouncemap") {
            own_1(name).map(|b| format!("{:.2}x", median / b)).unwrap_or("-".into())
        } else {
            "-".into()
        };
        println!("| {name} | {t} | {n} | {best:.3e} | {median:.3e} | {vs_l} | {vs_1} |");
    }
    let json: Vec<KernelRow> = rows
        .iter()
        .map(|(name, t, n, _, median)| KernelRow {
            code: name.clone(),
            backend: if name.starts_with("LAMMPS") { "lammps" } else { "cpu" },
            threads: *t,
            monomers: *n,
            steps,
            monomer_steps_per_s: *median,
        })
        .collect();
    eprintln!("{}", serde_json::to_string(&json)?);
    println!();
    println!("| scene | monomers | engine heap per monomer (bytes) |");
    println!("|---|---|---|");
    for (what, n, b) in &memory {
        println!("| {what} | {n} | {b:.0} |");
    }
    Ok(())
}

/// `effects` on the CPU: the ball with the collision model, then with effects it does not
/// need declared, each against the first.
fn cpu_effects(steps: u64, radius_cells: f64, threads: Option<usize>) -> Result<()> {
    let base = kernel::scene::default_effects();
    let mut with_viscous = base.clone();
    with_viscous.push(Effect::ViscousDamping);
    let mut with_walls = base.clone();
    with_walls.push(Effect::Walls);
    let plain = ball_scene(radius_cells, base.clone());
    let mut viscous = ball_scene(radius_cells, with_viscous);
    viscous.viscous_damping_kappa = Some(0.0);
    let mut walls = ball_scene(radius_cells, with_walls);
    // A wall 1 m below the ball: it never touches, but its pass runs.
    walls.walls = vec![Wall { point_m: [0.0, 0.0, -1.0], normal: [0.0, 0.0, 1.0], velocity_m_s: [0.0; 3] }];
    let mut normal_only = ball_scene(radius_cells, vec![]);
    normal_only.effects = vec![];
    println!("| scene | effects declared | steps/s | relative to the collision model |");
    println!("|---|---|---|---|");
    let (ref_sps, n) = time_steps(&plain, threads, 50, steps)?;
    for (label, sc) in [
        ("collision model (needed effects only)", &plain),
        ("+ viscous_damping, κ = 0 (unneeded)", &viscous),
        ("+ walls, one far wall (unneeded)", &walls),
        ("normal JKR only (no tangential effects)", &normal_only),
    ] {
        let sps = if std::ptr::eq(sc, &plain) { ref_sps } else { time_steps(sc, threads, 50, steps)?.0 };
        println!("| {label} | {:?} | {:.1} | {:.3} |", sc.effects, sps, sps / ref_sps);
    }
    eprintln!("{n} monomers, {steps} steps each");
    Ok(())
}

/// The GPU's effect specialisation: the same ball with fewer effects runs a shader
/// without their code (and without their buffer traffic).
fn gpu_effects(adapter: Option<&str>, steps: u64, radius_cells: f64) -> Result<()> {
    let gpu = kernel::gpu::Gpu::open(adapter)?;
    println!("adapter: {}\n", gpu.info().name);
    println!("| effects | precision | steps/s | relative to the collision model |");
    println!("|---|---|---|---|");
    let sets: [(&str, Vec<Effect>); 4] = [
        ("collision model", kernel::scene::default_effects()),
        ("elastic sliding, rolling, twisting", vec![Effect::Sliding, Effect::Rolling, Effect::Twisting]),
        ("normal JKR + damping", vec![Effect::NormalDamping]),
        ("normal JKR only", vec![]),
    ];
    for p in kernel::gpu::Precision::ALL.into_iter().filter(|p| gpu.supports(*p)) {
        let mut base = None;
        for (label, effects) in &sets {
            let mut scene = ball_scene(radius_cells, effects.clone());
            scene.effects = effects.clone();
            match time_steps_on(&Backend::Gpu { gpu: gpu.clone(), precision: p }, &scene, None, 50, steps) {
                Ok((sps, n)) => {
                    let b = *base.get_or_insert(sps);
                    println!("| {label} | {} | {sps:.1} | {:.3} |", p.name(), sps / b);
                    eprintln!("{n} monomers, {label}, {}: {sps:.1} steps/s", p.name());
                }
                Err(e) => {
                    println!("| {label} | {} | refused: {e} | |", p.name());
                    eprintln!("{label}, {}: {e}", p.name());
                }
            }
        }
    }
    Ok(())
}
