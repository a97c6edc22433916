//! The deployment files are checked as files (no Docker engine or Slurm here): they
//! parse, reference what exists, ask for what GPU workers need, and every command they
//! run is one the binary accepts.

mod common;
use common::bin;
use serde_yaml::Value;

fn root(p: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// Every `--flag` of `args` (a bouncemap command line after the binary) is in the
/// subcommand's help.
fn assert_accepted(args: &[String], context: &str) {
    let sub = &args[0];
    let out = bin().args([sub.as_str(), "--help"]).output().unwrap();
    assert!(out.status.success(), "{context}: `bouncemap {sub}` is not a command");
    let help = String::from_utf8_lossy(&out.stdout);
    for a in args.iter().filter(|a| a.starts_with("--")) {
        let flag = a.split('=').next().unwrap();
        assert!(help.contains(flag), "{context}: `bouncemap {sub}` has no {flag}");
    }
}

fn strings(v: &Value) -> Vec<String> {
    v.as_sequence().unwrap().iter().map(|x| x.as_str().unwrap().to_string()).collect()
}

#[test]
fn docker_compose_runs_a_coordinator_with_a_volume_and_gpu_workers() {
    let text = std::fs::read_to_string(root("docker-compose.yml")).unwrap();
    let mut doc: Value = serde_yaml::from_str(&text).unwrap();
    doc.apply_merge().unwrap();
    let services = doc["services"].as_mapping().unwrap();
    let coord = &doc["services"]["coordinator"];
    assert_eq!(coord["build"].as_str(), Some("."));
    assert!(root("Dockerfile").exists());
    let volume = coord["volumes"][0].as_str().unwrap();
    let (name, mount) = volume.split_once(':').unwrap();
    assert_eq!(mount, "/data");
    assert!(doc["volumes"].as_mapping().unwrap().contains_key(name), "volume {name} is declared");
    let cmd = strings(&coord["command"]);
    assert_eq!(cmd[0], "serve");
    assert!(cmd.iter().any(|a| a == "/data"), "the database lives on the volume");
    assert_accepted(&cmd, "coordinator");
    let env = coord["environment"].as_mapping().unwrap();
    for t in ["BOUNCEMAP_SUBMIT_TOKEN", "BOUNCEMAP_WORKER_TOKEN"] {
        assert!(env.contains_key(t), "the coordinator binds beyond loopback: it needs {t}");
    }
    let workers: Vec<&Value> =
        services.iter().filter(|(k, _)| k.as_str().unwrap().starts_with("worker")).map(|(_, v)| v).collect();
    assert!(workers.len() >= 2);
    let mut ids = Vec::new();
    for w in workers {
        let dev = &w["deploy"]["resources"]["reservations"]["devices"][0];
        assert_eq!(dev["driver"].as_str(), Some("nvidia"));
        let caps = strings(&dev["capabilities"]);
        assert!(caps.contains(&"gpu".into()) && caps.contains(&"graphics".into()), "Vulkan needs graphics: {caps:?}");
        ids.extend(strings(&dev["device_ids"]));
        assert!(w["environment"]["NVIDIA_DRIVER_CAPABILITIES"].as_str().unwrap().contains("graphics"));
        assert!(w["environment"].as_mapping().unwrap().contains_key("BOUNCEMAP_WORKER_TOKEN"));
        let cmd = strings(&w["command"]);
        assert_eq!(cmd[0], "work");
        assert!(cmd.windows(2).any(|p| p[0] == "--server" && p[1] == "http://coordinator:8470"));
        assert_accepted(&cmd, "worker");
        assert!(w["stop_grace_period"].as_str().is_some(), "time to checkpoint on SIGTERM");
    }
    let mut unique = ids.clone();
    unique.dedup();
    assert_eq!(unique, ids, "one worker per device");
}

#[test]
fn the_dockerfile_builds_and_runs_the_binary() {
    let text = std::fs::read_to_string(root("Dockerfile")).unwrap();
    assert!(text.contains("cargo build --release --locked --bin bouncemap"));
    assert!(text.contains("COPY --from=build /src/target/release/bouncemap"));
    assert!(text.contains("STOPSIGNAL SIGTERM"));
    let cmd_line = text.lines().find(|l| l.starts_with("CMD ")).unwrap();
    let cmd: Vec<String> = serde_json::from_str(cmd_line.trim_start_matches("CMD ")).unwrap();
    assert_accepted(&cmd, "Dockerfile CMD");
}

#[test]
fn the_slurm_script_is_valid_bash_and_hands_jobs_back_before_the_time_limit() {
    let path = root("deploy/slurm/bouncemap-workers.sbatch");
    let st = std::process::Command::new("bash").arg("-n").arg(&path).status().unwrap();
    assert!(st.success(), "bash -n");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("#SBATCH --signal=B:TERM@"), "SIGTERM before the limit");
    assert!(text.contains("#SBATCH --gres=gpu:1"));
    // The worker command, joined over its continuation lines.
    let joined = text.replace("\\\n", " ");
    let line = joined.lines().find(|l| l.trim_start().starts_with("exec ")).unwrap();
    assert!(line.contains("\"$BOUNCEMAP\" work"), "exec: the worker gets the signal itself");
    let args: Vec<String> = line.split_whitespace().skip(2).map(String::from).collect();
    assert_accepted(&args, "slurm");
}
