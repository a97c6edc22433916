//! `bouncemap slurm`: staff a sweep with a Slurm job array of workers (issue 40,
//! docs/runner.md "On a Slurm cluster"). It submits the sweep (or takes one already
//! submitted), sizes the array from the sweep's estimate so that it finishes in about
//! the hours asked, writes the sbatch script, runs `sbatch` and says what it did.
//!
//! Each array task is one `bouncemap work` (`exec`: Slurm's signals reach it). On
//! SIGTERM — the time limit (`--signal=B:TERM@120`), `scancel --signal TERM`,
//! preemption, `scontrol requeue` — it checkpoints its collision and hands the job back;
//! the next task to claim it resumes from the checkpoint. A task whose queue stays
//! empty (`--exit-when-idle-s`) exits, so a finished sweep burns no allocation.

use crate::sweeps::{reach, runtime, Coordinator};
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct SlurmArgs {
    /// The sweep spec to submit (JSON); or `--sweep ID` for one already submitted.
    pub spec: Option<PathBuf>,
    /// Staff this sweep, already submitted (then give `--tasks`: its spec is not here to
    /// estimate from).
    #[arg(long, conflicts_with = "spec")]
    pub sweep: Option<i64>,
    /// The coordinator the workers reach (its URL as seen from the cluster's nodes).
    #[command(flatten)]
    pub coordinator: Coordinator,
    /// Finish in about this many hours: the array is sized from the sweep's estimate
    /// (its core-hours with the stop rule's measured share, at the rate measured now)
    /// over this time and `--cpus-per-task`.
    #[arg(long, default_value_t = 24.0)]
    pub hours: f64,
    /// This many array tasks instead of the estimate's.
    #[arg(long)]
    pub tasks: Option<u32>,
    /// The most array tasks the estimate may ask for.
    #[arg(long, default_value_t = 64)]
    pub max_tasks: u32,
    /// CPU cores per task (the worker's threads).
    #[arg(long, default_value_t = 4)]
    pub cpus_per_task: u32,
    /// GPUs per task: GPU workers (`work --gpus all`) instead of CPU ones.
    #[arg(long)]
    pub gpus_per_task: Option<u32>,
    /// Memory per task (Slurm's `--mem`, e.g. `16G`); absent: the partition's default.
    #[arg(long)]
    pub mem: Option<String>,
    #[arg(long)]
    pub partition: Option<String>,
    #[arg(long)]
    pub account: Option<String>,
    /// Each task's time limit (Slurm's `--time`, e.g. `24:00:00`); absent: the hours
    /// asked plus a quarter, in whole minutes.
    #[arg(long)]
    pub time: Option<String>,
    /// More `#SBATCH` lines, as written after `#SBATCH ` (repeatable), e.g. `--qos=long`.
    #[arg(long = "sbatch-line")]
    pub sbatch_lines: Vec<String>,
    /// Where the tasks' logs go (`bouncemap-<job>_<task>.log`).
    #[arg(long, default_value = "bouncemap-slurm-logs")]
    pub log_dir: PathBuf,
    /// Each task's work directory is `<this>/task-<index>`: keep it on storage that
    /// outlives a task, so that a requeued task sends unacknowledged results first.
    #[arg(long, default_value = "bouncemap-slurm-work")]
    pub work_dir_base: PathBuf,
    /// The `bouncemap` the tasks run (default: this one).
    #[arg(long)]
    pub bouncemap: Option<PathBuf>,
    /// Seconds between a worker's checkpoints.
    #[arg(long, default_value_t = 600.0)]
    pub checkpoint_every_s: f64,
    /// A task exits after its queue has been empty this long (the sweep is done).
    #[arg(long, default_value_t = 300.0)]
    pub exit_when_idle_s: f64,
    /// Write the script here (default: `<log-dir>/bouncemap-sweep-<id>.sbatch`).
    #[arg(long)]
    pub script_out: Option<PathBuf>,
    /// Print the script and the arithmetic; submit nothing (no sweep, no sbatch).
    #[arg(long)]
    pub dry_run: bool,
}

/// What the script is made of: everything `script` writes, nothing it looks up.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub sweep: String,
    pub tasks: u32,
    pub cpus_per_task: u32,
    pub gpus_per_task: Option<u32>,
    pub mem: Option<String>,
    pub partition: Option<String>,
    pub account: Option<String>,
    pub time: String,
    pub extra: Vec<String>,
    pub log_dir: PathBuf,
    pub work_dir_base: PathBuf,
    pub bouncemap: PathBuf,
    pub server: String,
    pub checkpoint_every_s: f64,
    pub exit_when_idle_s: f64,
}

/// The array's size for `core_hours` of work in `hours` on `cpus` cores a task: the
/// whole tasks that finish it in time, at least 1, at most `max` (and no more than there
/// are collisions: a task runs one at a time).
pub fn tasks_for(core_hours: f64, hours: f64, cpus: u32, max: u32, collisions: usize) -> u32 {
    let need = (core_hours / (hours * cpus.max(1) as f64)).ceil();
    let need = if need.is_finite() { need.max(1.0) as u64 } else { 1 };
    need.min(max.max(1) as u64).min(collisions.max(1) as u64) as u32
}

/// Slurm's `--time` for `hours` plus a quarter (time to hand back and for the
/// estimate's error), in whole minutes: `D-HH:MM:00`.
pub fn time_limit(hours: f64) -> String {
    let minutes = (hours * 60.0 * 1.25).ceil().max(10.0) as u64;
    let (d, h, m) = (minutes / 1440, minutes % 1440 / 60, minutes % 60);
    if d > 0 {
        format!("{d}-{h:02}:{m:02}:00")
    } else {
        format!("{h:02}:{m:02}:00")
    }
}

/// A word for a shell script: quoted unless plainly safe.
fn sh(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./:=@%+,".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The sbatch script of a plan.
pub fn script(p: &Plan) -> String {
    let mut s = String::from("#!/usr/bin/env bash\n");
    s.push_str(&format!(
        "# Written by `bouncemap slurm` for {}: {} array task(s), each one `bouncemap work`.\n\
         # The worker token, if the coordinator needs one, comes from BOUNCEMAP_WORKER_TOKEN in the\n\
         # environment sbatch was run in (sbatch exports it); it is not written here.\n",
        p.sweep, p.tasks
    ));
    let mut line = |l: String| s.push_str(&format!("#SBATCH {l}\n"));
    line(format!("--job-name=bouncemap-{}", p.sweep.replace(' ', "-")));
    line(format!("--array=0-{}", p.tasks.saturating_sub(1)));
    line(format!("--cpus-per-task={}", p.cpus_per_task));
    if let Some(g) = p.gpus_per_task {
        line(format!("--gpus-per-task={g}"));
    }
    if let Some(m) = &p.mem {
        line(format!("--mem={m}"));
    }
    if let Some(x) = &p.partition {
        line(format!("--partition={x}"));
    }
    if let Some(x) = &p.account {
        line(format!("--account={x}"));
    }
    line(format!("--time={}", p.time));
    // SIGTERM to the batch shell (the worker, by exec) 120 s before the limit: it
    // checkpoints and hands its job back; requeued (or preempted) tasks run again.
    line("--signal=B:TERM@120".into());
    line("--requeue".into());
    // A requeued task appends to its log instead of truncating it.
    line("--open-mode=append".into());
    line(format!("--output={}/bouncemap-%A_%a.log", p.log_dir.display()));
    for x in &p.extra {
        line(x.clone());
    }
    let backend = match p.gpus_per_task {
        Some(_) => "--gpus all".to_string(),
        None => "--cpu".to_string(),
    };
    s.push_str(&format!(
        "set -euo pipefail\n\
         WORK_DIR={}/task-\"${{SLURM_ARRAY_TASK_ID:-0}}\"\n\
         mkdir -p \"$WORK_DIR\"\n\
         # The worker's name says which Slurm task it is (`bouncemap status`, the page).\n\
         exec {} work {backend} \\\n    --server {} \\\n    --name \"slurm-${{SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}}_${{SLURM_ARRAY_TASK_ID:-0}}\" \\\n    \
         --threads \"${{SLURM_CPUS_PER_TASK:-{}}}\" \\\n    --work-dir \"$WORK_DIR\" \\\n    --checkpoint-every-s {} \\\n    \
         --exit-when-idle-s {}\n",
        sh(&p.work_dir_base.display().to_string()),
        sh(&p.bouncemap.display().to_string()),
        sh(&p.server),
        p.cpus_per_task,
        p.checkpoint_every_s,
        p.exit_when_idle_s,
    ));
    s
}

pub fn run(a: SlurmArgs) -> Result<()> {
    if !(a.hours.is_finite() && a.hours > 0.0 && a.hours <= 24.0 * 365.0) {
        bail!("--hours must lie in (0, 8760], got {}", a.hours);
    }
    if a.cpus_per_task == 0 || a.cpus_per_task > 1024 {
        bail!("--cpus-per-task must lie in [1, 1024], got {}", a.cpus_per_task);
    }
    if a.tasks == Some(0) || a.max_tasks == 0 {
        bail!("--tasks and --max-tasks must be at least 1");
    }
    if !(a.checkpoint_every_s.is_finite() && a.checkpoint_every_s > 0.0) {
        bail!("--checkpoint-every-s must be a positive number of seconds, got {}", a.checkpoint_every_s);
    }
    if !(a.exit_when_idle_s.is_finite() && a.exit_when_idle_s > 0.0) {
        bail!("--exit-when-idle-s must be a positive number of seconds, got {}", a.exit_when_idle_s);
    }
    if let Some(bad) = a.sbatch_lines.iter().find(|l| l.contains('\n') || !l.starts_with("--")) {
        bail!("--sbatch-line {bad:?}: one option as `#SBATCH` takes it, starting with `--`, on one line");
    }
    let bouncemap = match &a.bouncemap {
        Some(p) => p.clone(),
        None => std::env::current_exe().context("the path of this bouncemap (give --bouncemap)")?,
    };
    let absolute = |p: &PathBuf| -> Result<PathBuf> {
        Ok(if p.is_absolute() { p.clone() } else { std::env::current_dir()?.join(p) })
    };
    let (log_dir, work_dir_base) = (absolute(&a.log_dir)?, absolute(&a.work_dir_base)?);
    // The sweep, its size and (from the spec) its cost.
    let (text, name, sizing) = match (&a.spec, a.sweep) {
        (Some(path), None) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let spec = wire::SweepSpec::from_json(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            let en = spec.enumerate().map_err(|errs| {
                let list: Vec<String> = errs.iter().map(|e| format!("  {e}")).collect();
                anyhow::anyhow!("{}:\n{}", path.display(), list.join("\n"))
            })?;
            let plan = crate::estimate::Plan::of(&spec, &en);
            let rate = crate::estimate::calibrate(&spec, &en, 1e7, 1.0)?;
            // An adaptive sweep's rounds priced as `submit --estimate` prices them.
            let core_h = plan.monomer_steps() * crate::estimate::MEASURED_STOP_RULE_SHARE / rate.per_core / 3600.0
                * plan.expected_over_first_round()
                + plan.build_core_s / 3600.0;
            let tasks =
                a.tasks.unwrap_or_else(|| tasks_for(core_h, a.hours, a.cpus_per_task, a.max_tasks, plan.collisions));
            let why = format!(
                "estimate: {} collisions{}, about {} core-hours (the stop rule's measured share, at {:.2e} \
                 monomer-steps/s a core measured now, plus the aggregate builds); in {} h on {} core(s) a task: \
                 {} ÷ ({} × {}) = {:.2} → {} task(s){}",
                plan.collisions,
                match plan.refinement() {
                    Some((_, _, n)) => format!(" in the first round, about {n} with refinement"),
                    None => String::new(),
                },
                crate::estimate::sig3(core_h),
                rate.per_core,
                a.hours,
                a.cpus_per_task,
                crate::estimate::sig3(core_h),
                a.hours,
                a.cpus_per_task,
                core_h / (a.hours * a.cpus_per_task as f64),
                tasks,
                match a.tasks {
                    Some(_) => " (--tasks)".to_string(),
                    None => format!(" (at most --max-tasks {} and the collisions)", a.max_tasks),
                }
            );
            (Some(text), spec.name.clone(), (tasks, why))
        }
        (None, Some(id)) => {
            let Some(tasks) = a.tasks else {
                bail!("--sweep {id}: give --tasks N (the spec of a submitted sweep is not here to estimate from)")
            };
            (None, format!("sweep {id}"), (tasks, format!("--tasks {tasks} for sweep {id}")))
        }
        (None, None) => bail!("give a sweep spec (SWEEP.json) or --sweep ID"),
        (Some(_), Some(_)) => unreachable!("clap: --sweep conflicts with a spec"),
    };
    let (tasks, why) = sizing;
    let plan = |sweep: String| Plan {
        sweep,
        tasks,
        cpus_per_task: a.cpus_per_task,
        gpus_per_task: a.gpus_per_task,
        mem: a.mem.clone(),
        partition: a.partition.clone(),
        account: a.account.clone(),
        time: a.time.clone().unwrap_or_else(|| time_limit(a.hours)),
        extra: a.sbatch_lines.clone(),
        log_dir: log_dir.clone(),
        work_dir_base: work_dir_base.clone(),
        bouncemap: bouncemap.clone(),
        server: a.coordinator.server.trim_end_matches('/').to_string(),
        checkpoint_every_s: a.checkpoint_every_s,
        exit_when_idle_s: a.exit_when_idle_s,
    };
    eprintln!("{why}");
    if a.gpus_per_task.is_some() {
        eprintln!("GPU workers: no GPU rate is known (none measured); the array is sized by the CPU estimate");
    }
    if a.dry_run {
        // The sweep's id is known once it is submitted: `sweep` stands for it here.
        let p = plan(if a.sweep.is_some() { name } else { "sweep".into() });
        print!("{}", script(&p));
        eprintln!("dry run: no sweep submitted, no sbatch run");
        return Ok(());
    }
    let (base, c) = a.coordinator.connect()?;
    let id = match (text, a.sweep) {
        (_, Some(id)) => {
            reach(runtime()?.block_on(c.sweep_status(id)), &base)?;
            id
        }
        (Some(text), None) => {
            let created = reach(runtime()?.block_on(c.submit_sweep(text, None)), &base)?;
            eprintln!("submitted sweep {} ({name}): {} collision jobs", created.id, created.collision_jobs);
            created.id
        }
        (None, None) => unreachable!(),
    };
    let p = plan(format!("sweep {id}"));
    std::fs::create_dir_all(&log_dir).with_context(|| format!("creating {}", log_dir.display()))?;
    let path = a.script_out.clone().unwrap_or_else(|| log_dir.join(format!("bouncemap-sweep-{id}.sbatch")));
    std::fs::write(&path, script(&p)).with_context(|| format!("writing {}", path.display()))?;
    let out = std::process::Command::new("sbatch")
        .arg("--parsable")
        .arg(&path)
        .output()
        .context("running sbatch (is Slurm's client on PATH? scripts/slurm-local.sh starts a one-node Slurm)")?;
    if !out.status.success() {
        bail!("sbatch {}: {}", path.display(), String::from_utf8_lossy(&out.stderr).trim());
    }
    let job = String::from_utf8_lossy(&out.stdout).trim().split(';').next().unwrap_or_default().to_string();
    println!(
        "{}",
        serde_json::json!({
            "sweep_id": id,
            "slurm_job_id": job,
            "tasks": p.tasks,
            "time_limit": p.time,
            "script": path,
            "logs": format!("{}/bouncemap-{job}_<task>.log", log_dir.display()),
            "workers": format!("slurm-{job}_<task>"),
        })
    );
    eprintln!(
        "sbatch: job {job}, {} task(s) of {} core(s), time limit {}; logs in {}; follow with `bouncemap status {id} \
         --server {base}`",
        p.tasks,
        p.cpus_per_task,
        p.time,
        log_dir.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_array_is_sized_to_finish_in_time() {
        // 100 core-hours in 10 h on 4 cores a task: 2.5 → 3 tasks.
        assert_eq!(tasks_for(100.0, 10.0, 4, 64, 1000), 3);
        assert_eq!(tasks_for(1e6, 1.0, 1, 64, 1000), 64, "--max-tasks");
        assert_eq!(tasks_for(1e6, 1.0, 1, 64, 5), 5, "no more tasks than collisions");
        assert_eq!(tasks_for(0.0, 1.0, 1, 64, 5), 1, "at least one");
        assert_eq!(time_limit(24.0), "1-06:00:00");
        assert_eq!(time_limit(2.0), "02:30:00");
        assert_eq!(time_limit(0.01), "00:10:00", "ten minutes at the least");
    }

    #[test]
    fn the_script_runs_one_worker_per_task_that_slurm_signals() {
        let p = Plan {
            sweep: "sweep 7".into(),
            tasks: 3,
            cpus_per_task: 4,
            gpus_per_task: None,
            mem: Some("8G".into()),
            partition: Some("short".into()),
            account: None,
            time: "02:30:00".into(),
            extra: vec!["--qos=long".into()],
            log_dir: "/scratch/logs".into(),
            work_dir_base: "/scratch/my work".into(),
            bouncemap: "/opt/bouncemap".into(),
            server: "http://head:8470".into(),
            checkpoint_every_s: 600.0,
            exit_when_idle_s: 300.0,
        };
        let s = script(&p);
        for want in [
            "#SBATCH --array=0-2\n",
            "#SBATCH --cpus-per-task=4\n",
            "#SBATCH --mem=8G\n",
            "#SBATCH --partition=short\n",
            "#SBATCH --time=02:30:00\n",
            "#SBATCH --signal=B:TERM@120\n",
            "#SBATCH --requeue\n",
            "#SBATCH --output=/scratch/logs/bouncemap-%A_%a.log\n",
            "#SBATCH --qos=long\n",
            "WORK_DIR='/scratch/my work'/task-\"${SLURM_ARRAY_TASK_ID:-0}\"",
            "exec /opt/bouncemap work --cpu",
            "--server http://head:8470",
            "--exit-when-idle-s 300",
        ] {
            assert!(s.contains(want), "{want:?} in\n{s}");
        }
        assert!(!s.contains("--account") && !s.contains("gpus"));
        let gpu = script(&Plan { gpus_per_task: Some(1), ..p });
        assert!(gpu.contains("#SBATCH --gpus-per-task=1\n") && gpu.contains("work --gpus all"));
    }
}
