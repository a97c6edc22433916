//! `bouncemap collide` and `bouncemap outcome`.

use crate::aggregates;
use anyhow::{bail, Context, Result};
use clap::Args;
use kernel::aggregate::recipe::Recipe;
use kernel::aggregate::Aggregate;
use kernel::collision::{self, CollisionSpec, Orientation, StopRule, Thresholds};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct CollideArgs {
    /// An aggregate file, or a generator spec such as `cpe:d=10,phi=0.55,seed=1` or
    /// `bam:d=10,phi=0.4,migration=center,seed=2` (or `p=1,0.5` for the probabilities).
    #[arg(long)]
    pub projectile: String,
    #[arg(long)]
    pub target: String,
    /// Relative speed in the centre-of-mass frame (m/s).
    #[arg(long)]
    pub velocity_m_s: f64,
    /// Offset perpendicular to the velocity over the sum of the outer radii, in [0, 1).
    #[arg(long, default_value_t = 0.0)]
    pub impact_parameter: f64,
    #[arg(long, default_value = "aligned")]
    pub orientation: Orientation,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Stop at this simulated time at the latest (s); default 4 (R1 + R2)/v + 2 µs. A
    /// run that reaches it before the stop rule decides is `undecided`.
    #[arg(long)]
    pub max_time_s: Option<f64>,
    /// A fixed time step (s; at most silicate's limit): the tolerance then only flags.
    /// Default: the largest step the error model predicts to meet the tolerance at this
    /// speed (at most 3e-10 s), re-run at smaller steps while it misses
    /// (docs/accuracy.md).
    #[arg(long)]
    pub dt_s: Option<f64>,
    /// The largest energy-ledger error relative to the impact energy the outcome may
    /// have; a run that cannot meet it is `inaccurate`. In (0, 1].
    #[arg(long, default_value_t = wire::accuracy::DEFAULT_ENERGY_TOLERANCE)]
    pub energy_tolerance: f64,
    /// A run that reaches its max time before the stop rule decides continues from where
    /// it is up to this many times the max time (1: not at all, at most 4).
    #[arg(long, default_value_t = 1.0)]
    pub extend_undecided: f64,
    /// Settled sticking: dissipation changed by less than this fraction of the impact
    /// energy over the window.
    #[arg(long, default_value_t = 1e-3)]
    pub settle_fraction: f64,
    #[arg(long, default_value_t = 5000)]
    pub settle_window_steps: u64,
    #[arg(long, default_value_t = 100)]
    pub record_every_steps: u64,
    #[arg(long, default_value_t = 0.6)]
    pub sticking_gamma: f64,
    #[arg(long, default_value_t = 0.2)]
    pub bouncing_gamma2: f64,
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the prepared collision as a `simulate` scene (exact initial state).
    #[arg(long)]
    pub write_scene: Option<PathBuf>,
    /// Write the final state (a scene that `outcome` classifies or `simulate` resumes).
    #[arg(long)]
    pub final_state: Option<PathBuf>,
    /// Write the collision's frames (start, touch, turning point, end: `--keep-frames`)
    /// here; `bouncemap export FILE --format extxyz|vtk` turns them into viewer files.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// How many frames `--frames` keeps (docs/collisions.md: the first four are start,
    /// touch, turning point and end; more are evenly spaced after touch), 1 to 64.
    #[arg(long, default_value_t = wire::frames::DEFAULT_FRAMES)]
    pub keep_frames: u32,
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub backend: crate::backend::BackendArgs,
}

/// An aggregate from a file, or built from a generator spec (with its recipe).
fn load(what: &str, spec: &str) -> Result<(Aggregate, Option<Recipe>)> {
    if Path::new(spec).exists() {
        return Ok((aggregates::read(Path::new(spec)).with_context(|| format!("--{what}"))?, None));
    }
    if spec.contains(':') {
        let recipe: Recipe = spec.parse().with_context(|| format!("--{what}"))?;
        let agg = aggregates::build(&recipe).with_context(|| format!("--{what} {spec}"))?;
        return Ok((agg, Some(recipe)));
    }
    bail!("--{what} {spec:?}: neither a file nor a generator spec (like cpe:d=10,phi=0.55,seed=1)")
}

/// The kernel's report (the worker sends the same), with this run's speed and the
/// whole ledger inline.
#[derive(Serialize)]
struct CollideResult {
    #[serde(flatten)]
    report: collision::Report,
    wall_time_s: f64,
    monomer_steps_per_s: f64,
    ledger: Vec<kernel::LedgerRow>,
}

pub fn collide(a: CollideArgs) -> Result<()> {
    let (projectile, projectile_recipe) = load("projectile", &a.projectile)?;
    let (target, target_recipe) = load("target", &a.target)?;
    let spec = CollisionSpec {
        velocity_m_s: a.velocity_m_s,
        impact_parameter: a.impact_parameter,
        orientation: a.orientation,
        seed: a.seed,
        gap_r: collision::DEFAULT_GAP_R,
    };
    let mut prep = collision::prepare(&projectile, &target, &spec)?;
    let max_time_s = a.max_time_s.unwrap_or(prep.default_max_time_s());
    if !(max_time_s.is_finite() && max_time_s > 0.0) {
        bail!("--max-time-s must be > 0, got {max_time_s}");
    }
    if !(1.0..=wire::sweep::MAX_EXTEND_UNDECIDED).contains(&a.extend_undecided) {
        bail!("--extend-undecided must lie in [1, {}], got {}", wire::sweep::MAX_EXTEND_UNDECIDED, a.extend_undecided);
    }
    if !wire::accuracy::tolerance_in_range(a.energy_tolerance) {
        bail!(
            "--energy-tolerance (the largest energy error relative to the impact energy) must lie in {}, got {}",
            wire::accuracy::tolerance_range_words(),
            a.energy_tolerance
        );
    }
    // The bodies' material (`prepare` checked they share it): its step limit and plan.
    let material = projectile.material.clone();
    let max_dt = material.max_dt_s();
    if let Some(dt) = a.dt_s.filter(|dt| !(dt.is_finite() && *dt > 0.0 && *dt <= max_dt)) {
        bail!("--dt-s must lie in (0, {max_dt:.4e}] s (0.05 of {}'s sliding-spring period), got {dt}", material.name);
    }
    // The plan a worker's job with these settings runs under.
    let kernel = wire::KernelSettings {
        dt_s: a.dt_s,
        energy_tolerance: a.energy_tolerance,
        precision: wire::Precision::F64,
        backend: wire::BackendChoice::Any,
    };
    let plan = collision::StepPlan::of(&kernel, None, &material);
    let mut attempts = collision::Attempts::new(plan, a.velocity_m_s, max_time_s);
    prep.scene.dt_s = attempts.dt_s();
    // The written scene replays the whole collision with `simulate` (to the maximum time).
    prep.scene.duration_s = max_time_s;
    prep.scene.record_every_steps = a.record_every_steps.max(1);
    if let Some(p) = &a.write_scene {
        std::fs::write(p, serde_json::to_string(&prep.scene)?).with_context(|| format!("writing {}", p.display()))?;
    }
    let rule = StopRule {
        settle_window_steps: a.settle_window_steps.max(200),
        settle_fraction: a.settle_fraction,
        ..StopRule::with_max_time(max_time_s)
    };
    let thresholds =
        Thresholds { sticking_gamma: a.sticking_gamma, bouncing_gamma2: a.bouncing_gamma2, ..Default::default() };
    if a.frames.is_some() && !(1..=wire::frames::MAX_FRAMES).contains(&a.keep_frames) {
        bail!("--keep-frames must lie in [1, {}], got {}", wire::frames::MAX_FRAMES, a.keep_frames);
    }
    let pool = crate::thread_pool(a.threads)?;
    let t0 = Instant::now();
    let backend = a.backend.resolve()?;
    let record_every = a.record_every_steps.max(1);
    let keep = if a.frames.is_some() { a.keep_frames } else { 0 };
    let (run, mut sim) = pool.install(|| -> Result<_> {
        let mut bar = crate::progress::Progress::new(0, "steps", "collide");
        let mut shown_run = 0;
        let each = |runner: &collision::CollisionRunner, at: &collision::Attempts| {
            let run_no = at.rejected.len() + 1;
            if shown_run != run_no {
                if let Some(last) = at.rejected.last() {
                    bar.finish(format!(
                        "collide: run {} at dt {:.2e} s missed the tolerance {:.2e} (energy error {:.3e}); again at dt {:.2e} s",
                        run_no - 1,
                        last.dt_s,
                        at.plan.tolerance,
                        last.energy_error_rel,
                        at.dt_s()
                    ));
                }
                bar = crate::progress::Progress::new(runner.max_steps(), "steps", "collide");
                shown_run = run_no;
            }
            let row = runner.last_row();
            bar.set(
                runner.step(),
                format!(
                    "run {run_no} at dt {:.2e} s: t = {:.3e} s  contacts {}  E_kin {:.3e} J  (step {} of at most {})",
                    at.dt_s(),
                    row.time_s,
                    row.contacts,
                    row.e_kin,
                    runner.step(),
                    runner.max_steps()
                ),
            );
        };
        let settings = collision::RunSettings {
            rule,
            thresholds,
            record_every,
            keep_frames: keep,
            extend_to_s: (a.extend_undecided > 1.0).then_some(a.extend_undecided * max_time_s),
        };
        let mut hooks = each;
        Ok(collision::execute(&backend, &mut prep, &settings, &mut attempts, None, &mut hooks)?.finished()?)
    })?;
    eprintln!(
        "collide: {} steps at dt {:.2e} s{}",
        run.steps,
        attempts.dt_s(),
        if attempts.rejected.is_empty() {
            String::new()
        } else {
            format!(" after {} run(s) that missed the energy tolerance", attempts.rejected.len())
        }
    );
    let wall = t0.elapsed().as_secs_f64();
    if let (Some(p), Some(f)) = (&a.frames, &run.frames) {
        std::fs::write(p, f.encode()).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &a.final_state {
        std::fs::write(p, serde_json::to_string(&sim.final_state(&prep.scene)?)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let provenance =
        collision::provenance_of(&*sim, &projectile, &target, &spec, &rule, &thresholds, pool.current_num_threads())
            .with_recipes(projectile_recipe, target_recipe);
    let result = CollideResult {
        report: collision::Report::new(&run, &prep, sim.as_mut(), provenance, &attempts)?,
        wall_time_s: wall,
        monomer_steps_per_s: sim.len() as f64 * run.steps as f64 / wall.max(1e-9),
        ledger: run.ledger,
    };
    let json = serde_json::to_string_pretty(&result)?;
    match &a.out {
        Some(p) => std::fs::write(p, json).with_context(|| format!("writing {}", p.display()))?,
        None => println!("{json}"),
    }
    Ok(())
}

/// Classify a final state written by `simulate --final-state` or `collide --final-state`.
pub fn outcome(state: &Path, velocity_m_s: Option<f64>) -> Result<()> {
    let text = std::fs::read_to_string(state).with_context(|| format!("reading {}", state.display()))?;
    let scene = kernel::Scene::from_json(&text).with_context(|| format!("state {}", state.display()))?;
    let sim = kernel::CpuSim::new(&scene).with_context(|| format!("state {}", state.display()))?;
    let speed = velocity_m_s.unwrap_or(1.0);
    let a = collision::analyse(
        sim.positions(),
        sim.velocities(),
        &sim.contact_pairs(),
        speed,
        &Thresholds::default(),
        None,
    );
    println!("{}", serde_json::to_string_pretty(&a)?);
    Ok(())
}
