//! Issue 40: `bouncemap slurm` on a real Slurm — the one-node Slurm of
//! `scripts/slurm-local.sh` (root; `scripts/install-test-deps.sh` installs slurm-wlm and
//! munge). A sweep is staffed by a two-task array; the whole array is requeued while its
//! collisions run; the sweep still finishes with exactly one result per collision, a
//! collision handed back at the requeue resumes from its checkpoint, every attempt was
//! a Slurm task's, and the tasks exit once the sweep is done.

mod common;
use common::*;
use serde_json::{json, Value};
use std::process::Command;
use std::time::Duration;

/// Cancels the array however the test ends (no allocation left behind).
struct Cancel(String);
impl Drop for Cancel {
    fn drop(&mut self) {
        let _ = Command::new("scancel").arg(&self.0).status();
    }
}

fn run(cmd: &str, args: &[&str]) -> String {
    let out = Command::new(cmd).args(args).output().unwrap_or_else(|e| panic!("{cmd}: {e}"));
    assert!(out.status.success(), "{cmd} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn a_sweep_on_a_slurm_array_survives_a_requeue_and_its_tasks_exit_when_it_is_done() {
    let up = Command::new("bash").arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/slurm-local.sh")).output().unwrap();
    assert!(
        up.status.success(),
        "scripts/slurm-local.sh (as root, with slurm-wlm and munge): {}{}",
        String::from_utf8_lossy(&up.stdout),
        String::from_utf8_lossy(&up.stderr)
    );
    let d = dir("slurm");
    let s = server(&d, "127.0.0.1:0", &["--lease-s", "5"]);
    // Three collisions of ~15 s each here (tests/runner.rs's long one at three speeds).
    let spec = json!({
        "name": "slurm",
        "aggregate": {"kind": "cpe", "diameter_um": 10},
        "filling_factors": [0.5], "velocities_m_s": [0.01, 0.012, 0.014],
        "orientation": "aligned", "max_time_s": 8e-6, "stability_probe": false
    });
    let file = d.join("sweep.json");
    std::fs::write(&file, spec.to_string()).unwrap();
    let (logs, work) = (d.join("logs"), d.join("work"));
    let out = bin()
        .args(["slurm", file.to_str().unwrap(), "--server", &s.base, "--tasks", "2", "--cpus-per-task", "1"])
        .args(["--time", "00:20:00", "--checkpoint-every-s", "1", "--exit-when-idle-s", "10", "--log-dir"])
        .arg(&logs)
        .arg("--work-dir-base")
        .arg(&work)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let said: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {stderr}"));
    let job = said["slurm_job_id"].as_str().unwrap().to_string();
    let _cancel = Cancel(job.clone());
    let id = said["sweep_id"].as_i64().unwrap();
    assert_eq!((said["tasks"].clone(), said["time_limit"].clone()), (json!(2), json!("00:20:00")), "{said}");
    assert!(stderr.contains("--tasks") && stderr.contains(&format!("sbatch: job {job}, 2 task(s)")), "{stderr}");
    let script = std::fs::read_to_string(said["script"].as_str().unwrap()).unwrap();
    assert!(script.contains("#SBATCH --array=0-1") && script.contains("#SBATCH --signal=B:TERM@120"), "{script}");

    // Requeue the whole array once a collision has a checkpoint (it is running).
    let jobs: Vec<i64> = get(&s.base, &format!("/api/v1/sweeps/{id}/map"))["cells"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["job_id"].as_i64().unwrap())
        .collect();
    let checkpointed = || {
        jobs.iter().any(|j| {
            let detail = get(&s.base, &format!("/api/v1/jobs/{j}"));
            detail["state"] == "leased" && detail["checkpoint_step"].as_i64().is_some_and(|s| s > 0)
        })
    };
    wait_until(Duration::from_secs(300), "a running collision with a checkpoint", checkpointed);
    // The sweep's status lists its workers as the array's tasks (job, index, node).
    let holders = get(&s.base, &format!("/api/v1/sweeps/{id}"))["workers"].clone();
    let tasks: Vec<&Value> = holders.as_array().map(|h| h.iter().collect()).unwrap_or_default();
    assert!(!tasks.is_empty(), "workers shown while a collision runs: {holders}");
    for t in &tasks {
        let slurm = &t["slurm"];
        assert_eq!(slurm["job_id"].as_u64().map(|j| j.to_string()), Some(job.clone()), "{holders}");
        let index = slurm["array_task_id"].as_u64().unwrap_or_else(|| panic!("an array index: {holders}"));
        assert!(index < 2 && slurm["node"].as_str().is_some_and(|n| !n.is_empty()), "{holders}");
        assert!(t["worker"].as_str().unwrap().starts_with(&format!("slurm-{job}_{index}/")), "{holders}");
    }
    run("scontrol", &["requeue", &job]);
    // A requeued task waits for its begin time (Slurm's requeue delay, about two
    // minutes): once both are pending again, start them now.
    wait_until(Duration::from_secs(60), "the array's tasks to be pending again", || {
        let states = run("squeue", &["-h", "-j", &job, "-o", "%T"]);
        states.lines().count() == 2 && states.lines().all(|l| l.trim() == "PENDING")
    });
    run("scontrol", &["update", &format!("jobid={job}"), "StartTime=now"]);

    let st = wait_finished(&s.base, id, Duration::from_secs(600), &[&s.proc]);
    assert_eq!(st["collisions_done"], 3, "{st}");
    assert_one_result_per_cell(&s.base, id, 3);
    let mut resumed = 0;
    for j in &jobs {
        let detail = get(&s.base, &format!("/api/v1/jobs/{j}"));
        let attempts = detail["attempt_history"].as_array().unwrap();
        for a in attempts {
            let w = a["worker"].as_str().unwrap_or_default();
            assert!(w.starts_with(&format!("slurm-{job}_")), "every attempt a task of the array: {detail}");
        }
        let released = attempts.iter().any(|a| a["outcome"] == "released");
        if released && detail["result"]["resumed_from_step"].as_u64().is_some_and(|s| s > 0) {
            resumed += 1;
        }
    }
    assert!(resumed >= 1, "a collision handed back at the requeue resumed from its checkpoint");
    // Done: the tasks find no work and exit; nothing of the array is left.
    // (squeue lists pending and running tasks; a purged job is an error: none either.)
    wait_until(Duration::from_secs(180), "the array's tasks to exit", || {
        Command::new("squeue")
            .args(["-h", "-j", &job])
            .output()
            .is_ok_and(|o| o.stdout.iter().all(u8::is_ascii_whitespace))
    });
    let log = std::fs::read_dir(&logs)
        .unwrap()
        .filter_map(|e| e.ok())
        .any(|e| e.file_name().to_string_lossy().ends_with(".log"));
    assert!(log, "the tasks' logs are in {}", logs.display());
}
