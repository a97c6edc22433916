//! `bouncemap reproduce`: re-run a recorded collision from its provenance alone and say
//! whether it came out the same, bit for bit.
//!
//! The input is a result: a file `collide` wrote, or a job of a coordinator. Its
//! provenance names the aggregates' recipes and the SHA-256 of their files, the
//! collision, the stop rule, the thresholds, dt, the ledger's cadence, the backend and
//! the precision. The aggregates are rebuilt from the recipes (or read from files given
//! here) and their hashes checked; the collision is run again, on the recorded backend
//! and precision unless others are asked for, in which case the answer is a comparison.

use crate::aggregates;
use anyhow::{bail, Context, Result};
use clap::Args;
use kernel::aggregate::{format, Aggregate};
use kernel::collision::{self, sha256_hex};
use serde_json::{json, Value};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// A result file written by `collide --out` (or a job's JSON from the coordinator).
    #[arg(required_unless_present = "job")]
    pub result: Option<PathBuf>,
    /// A job of a coordinator, by id (with --server, --token).
    #[arg(long, conflicts_with = "result")]
    pub job: Option<i64>,
    #[command(flatten)]
    pub coordinator: crate::sweeps::Coordinator,
    /// Use this aggregate file for the projectile instead of its recipe (its SHA-256 is
    /// checked against the recorded one).
    #[arg(long)]
    pub projectile_file: Option<PathBuf>,
    #[arg(long)]
    pub target_file: Option<PathBuf>,
    /// Run on another backend than the recorded one (a comparison, not a check).
    #[arg(long)]
    pub backend: Option<wire::Backend>,
    #[arg(long)]
    pub adapter: Option<String>,
    #[arg(long)]
    pub precision: Option<wire::Precision>,
    #[arg(long)]
    pub threads: Option<usize>,
    /// Refuse a re-run of more steps than this (max time ÷ dt): the sweeps' bound, so a
    /// provenance with a tiny dt does not run for ever.
    #[arg(long, default_value_t = wire::sweep::DEFAULT_MAX_STEPS_PER_COLLISION)]
    pub max_steps: u64,
}

fn recorded(a: &ReproduceArgs) -> Result<Value> {
    let v: Value = match (&a.result, a.job) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?
        }
        (None, Some(id)) => {
            let (base, c) = a.coordinator.connect()?;
            crate::sweeps::runtime()?.block_on(c.job(id)).with_context(|| format!("job {id} from {base}"))?
        }
        (None, None) => bail!("give a result file or --job ID"),
    };
    // A job's detail holds the result under "result".
    let r = if v.get("provenance").is_some() { v.clone() } else { v["result"].clone() };
    if let (Some(id), false) = (a.job, r["provenance"].is_object()) {
        let state = v["state"].as_str().map(|s| format!(" (job state {s:?})")).unwrap_or_default();
        bail!("job {id}: the coordinator answered something that is not a collision result with a provenance{state}");
    }
    if r.get("provenance").is_none() {
        bail!("no collision result with a provenance here (a job that has not succeeded, or not a collision?)");
    }
    Ok(r)
}

/// The aggregate a side was made of: from a file given here, or rebuilt from its recipe;
/// either way its SHA-256 must be the recorded one.
fn aggregate(
    side: &str,
    (want, recipe): (&str, Option<&wire::Recipe>),
    file: &Option<PathBuf>,
) -> Result<(Aggregate, Vec<String>)> {
    let agg = match (file, recipe) {
        (Some(path), _) => aggregates::read(path)?,
        (None, Some(recipe)) => aggregates::build(recipe)?,
        (None, None) => {
            bail!("the result names no recipe for the {side} (collided from a file?): give --{side}-file")
        }
    };
    let got = sha256_hex(&format::to_bytes(&agg));
    let mut problems = Vec::new();
    if want.is_empty() {
        problems.push(format!("{side}: the result records no SHA-256 of its aggregate"));
    } else if got != want {
        problems.push(format!("{side} aggregate: SHA-256 {got}, the result recorded {want}"));
    }
    Ok((agg, problems))
}

pub fn reproduce(a: ReproduceArgs) -> Result<()> {
    let rec = recorded(&a)?;
    // The provenance, typed (`wire::Provenance`: results of earlier builds parse, the
    // fields added since at the values those builds ran with).
    let p: wire::Provenance = serde_path_to_error::deserialize(&rec["provenance"])
        .map_err(|e| anyhow::anyhow!("provenance.{}: {}", e.path(), e.inner()))?;
    // The provenance against the bounds the coordinator keeps, and the step bound,
    // before anything is built or run: a result handed over (a file, or a coordinator
    // not to be trusted) decides nothing about how long this runs (issue 37).
    p.check_bounds(a.max_steps.min(wire::sweep::MAX_STEPS_PER_COLLISION)).map_err(|m| {
        anyhow::anyhow!("{m} (reproduce refuses what no coordinator records; --max-steps raises the step bound)")
    })?;
    let (spec, rule, thresholds, dt) = (p.collision.clone(), p.stop_rule, p.thresholds, p.dt_s);
    let (was_backend, was_precision) = (p.engine.backend, p.engine.precision);
    let backend_args = crate::backend::BackendArgs {
        backend: a.backend.unwrap_or(was_backend),
        adapter: a.adapter.clone().or_else(|| p.engine.adapter.clone().filter(|_| a.backend.is_none())),
        // The recorded precision where the backend runs it (a CPU runs f64 and mixed).
        precision: a
            .precision
            .or(Some(was_precision).filter(|p| a.backend.unwrap_or(was_backend).precisions().contains(p))),
    };
    let backend = backend_args.resolve()?;
    let (projectile, mut problems) =
        aggregate("projectile", (&p.projectile_sha256, p.projectile_recipe.as_ref()), &a.projectile_file)?;
    let (target, more) = aggregate("target", (&p.target_sha256, p.target_recipe.as_ref()), &a.target_file)?;
    problems.extend(more);
    let record_every = Some(p.record_every_steps).filter(|n| *n > 0).unwrap_or(collision::DEFAULT_RECORD_EVERY_STEPS);
    // The bodies' material is the recorded one (the recipes carry it; files record it).
    if projectile.material != p.material {
        problems.push(format!(
            "material: the aggregates are of {}, the result ran {}",
            projectile.material.name, p.material.name
        ));
    }
    let mut prep = collision::prepare(&projectile, &target, &spec)?;
    prep.scene.dt_s = dt;
    // The recorded run is re-run at its own step (the rejected runs before it are not),
    // judged by the tolerance it was judged by (results from before tolerances: the
    // default).
    let tolerance = p.energy_tolerance;
    let plan = collision::StepPlan::fixed(dt, tolerance, wire::sweep::MAX_STEPS_PER_COLLISION);
    let mut attempts = collision::Attempts::new(plan, spec.velocity_m_s, rule.max_time_s);
    if let Some(rejected) = rec.get("rejected_attempts").filter(|r| !r.is_null()) {
        attempts.rejected = serde_json::from_value(rejected.clone()).context("rejected_attempts")?;
    }
    let pool = crate::thread_pool(a.threads)?;
    let (run, mut sim) = pool.install(|| {
        let settings = collision::RunSettings { rule, thresholds, record_every, keep_frames: 0, extend_to_s: None };
        collision::execute(&backend, &mut prep, &settings, &mut attempts, None, &mut collision::NoHooks)?.finished()
    })?;
    let info = sim.info();
    let provenance =
        collision::provenance_of(&*sim, &projectile, &target, &spec, &rule, &thresholds, pool.current_num_threads());
    let now = serde_json::to_value(collision::Report::new(&run, &prep, sim.as_mut(), provenance, &attempts)?)?;
    let comparison = info.backend != was_backend || info.precision != was_precision;
    let mut differences = Vec::new();
    // The fields compared, in the order a difference is reported (`wire::result_fields`).
    for (k, where_recorded) in wire::result_fields::reproduced() {
        let (was, is) = (&rec[k], &now[k]);
        if was.is_null() && where_recorded {
            continue; // results from before this was recorded
        }
        if was != is {
            let rel = match (was.as_f64(), is.as_f64()) {
                (Some(x), Some(y)) if x != 0.0 => Some((y - x).abs() / x.abs()),
                _ => None,
            };
            differences.push(json!({"field": k, "recorded": was, "now": is, "relative_difference": rel}));
        }
    }
    let identical = differences.is_empty() && problems.is_empty();
    let verdict = if identical {
        "identical".to_string()
    } else if let Some(pr) = problems.first() {
        pr.clone()
    } else {
        let d = &differences[0];
        format!(
            "{} differs: recorded {}, now {}{}",
            d["field"].as_str().unwrap_or(""),
            d["recorded"],
            d["now"],
            d["relative_difference"].as_f64().map(|r| format!(" (relative difference {r:.3e})")).unwrap_or_default()
        )
    };
    let report = json!({
        "verdict": verdict,
        "identical": identical,
        "comparison": comparison,
        "recorded": {"backend": was_backend, "precision": was_precision},
        "now": {"backend": info.backend, "precision": info.precision, "adapter": info.adapter},
        "problems": problems,
        "differences": differences,
        // What a newer build recorded and this one does not know (it ran without them).
        "unknown_provenance_fields": p.unknown.keys().collect::<Vec<_>>(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    if !p.unknown.is_empty() {
        let keys: Vec<&str> = p.unknown.keys().map(String::as_str).collect();
        eprintln!(
            "note: the result records provenance fields this build does not know ({}): a newer build ran it, \
             and this re-run ignores them",
            keys.join(", ")
        );
    }
    if comparison {
        eprintln!(
            "comparison ({} {} against the recorded {was_backend} {was_precision}): {verdict}",
            info.backend, info.precision
        );
        return Ok(());
    }
    eprintln!("{verdict}");
    if !identical {
        std::process::exit(1);
    }
    Ok(())
}
