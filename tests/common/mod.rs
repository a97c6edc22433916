//! Real processes on loopback: a coordinator and workers of the `bouncemap` binary,
//! killed when the test ends (pass or fail).

#![allow(dead_code)]

use reqwest::blocking::Client;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bouncemap"))
}

/// A fresh directory for one test.
/// `examples/sweeps/tiny.json`, the small sweep most runner tests start from.
/// Without stability probes (issue 38): these tests count the grid's collisions; the
/// probes have their own tests (server/tests/adaptive.rs, tests/fates.rs).
pub fn tiny() -> Value {
    let mut spec: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/sweeps/tiny.json")).unwrap(),
    )
    .unwrap();
    spec["stability_probe"] = Value::Bool(false);
    spec
}

pub fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bouncemap-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub use bouncemap::harness::{Proc, Server};

/// A free loopback port (bound and released: a small race, fine for tests).
pub fn free_port() -> u16 {
    bouncemap::harness::free_port()
}

/// Start `bouncemap serve` on `bind` (port 0: any free port) and read its address.
pub fn server(dir: &Path, bind: &str, extra: &[&str]) -> Server {
    static STARTS: AtomicUsize = AtomicUsize::new(0);
    let log = dir.join(format!("serve-{}.log", STARTS.fetch_add(1, Ordering::Relaxed)));
    let cmd =
        bouncemap::harness::serve_command(Path::new(env!("CARGO_BIN_EXE_bouncemap")), bind, &dir.join("data"), extra);
    bouncemap::harness::start_server(cmd, &log).unwrap_or_else(|e| panic!("{e:#}"))
}

/// Start `bouncemap work --cpu` against `base`.
pub fn worker(base: &str, dir: &Path, name: &str, extra: &[&str]) -> Proc {
    let exe = Path::new(env!("CARGO_BIN_EXE_bouncemap"));
    bouncemap::harness::start_worker(exe, base, &dir.join(name), name, extra, &dir.join(format!("{name}.log")))
        .unwrap_or_else(|e| panic!("{e:#}"))
}

pub fn http() -> Client {
    Client::builder().timeout(Duration::from_secs(30)).build().unwrap()
}

pub fn get(base: &str, path: &str) -> Value {
    let r = http().get(format!("{base}{path}")).send().unwrap();
    assert!(r.status().is_success(), "GET {path}: {}", r.status());
    r.json().unwrap()
}

pub fn submit(base: &str, spec: &Value) -> i64 {
    let r = http().post(format!("{base}/api/v1/sweeps")).json(spec).send().unwrap();
    assert_eq!(r.status().as_u16(), 201, "{}", r.text().unwrap_or_default());
    r.json::<Value>().unwrap()["id"].as_i64().unwrap()
}

/// Poll until `f` is true; panic with `what` after `timeout`.
pub fn wait_until(timeout: Duration, what: &str, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < timeout, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Poll the sweep until it is finished (reads go through `base`, which may change).
pub fn wait_finished(base: &str, id: i64, timeout: Duration, logs: &[&Proc]) -> Value {
    let t0 = Instant::now();
    loop {
        if let Ok(r) = http().get(format!("{base}/api/v1/sweeps/{id}")).send() {
            if let Ok(v) = r.json::<Value>() {
                if v["finished"] == true {
                    return v;
                }
            }
        }
        if t0.elapsed() > timeout {
            let text: Vec<String> = logs.iter().map(|p| p.log()).collect();
            panic!("sweep {id} not finished after {timeout:?}\n{}", text.join("\n----\n"));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Every collision cell has exactly one successful attempt and a result.
pub fn assert_one_result_per_cell(base: &str, id: i64, cells: usize) {
    let map = get(base, &format!("/api/v1/sweeps/{id}/map"));
    let list = map["cells"].as_array().unwrap();
    assert_eq!(list.len(), cells, "{map}");
    for c in list {
        assert_eq!(c["state"], "succeeded", "{c}");
        assert!(c["gamma"].as_f64().is_some_and(|g| g > 0.0 && g <= 1.0), "{c}");
        let job = get(base, &format!("/api/v1/jobs/{}", c["job_id"]));
        let wins = job["attempt_history"].as_array().unwrap().iter().filter(|a| a["outcome"] == "succeeded").count();
        assert_eq!(wins, 1, "job {} has {wins} successful attempts: {job}", c["job_id"]);
        assert!(job["result"].get("ledger").is_none(), "the stored result keeps scalars only: {job}");
        let ledger = get(base, &format!("/api/v1/jobs/{}/ledger", c["job_id"]));
        assert!(ledger["points"].as_array().is_some_and(|l| l.len() >= 2), "a ledger: {ledger}");
        assert_eq!(ledger["rows"], job["result"]["ledger_rows"], "{ledger}");
    }
}
