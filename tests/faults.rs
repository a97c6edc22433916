//! Faults an operator meets (issue 37): the coordinator's disk filling mid-sweep, a
//! second coordinator on the same data dir, and a crowd of slow clients.

mod common;

use common::*;
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// A tmpfs of `mib` MiB at `at`, unmounted on drop; None (with the reason) where this
/// process may not mount one.
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    fn mount(at: &Path, mib: u64) -> Result<Tmpfs, String> {
        std::fs::create_dir_all(at).map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(at)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !out.status.success() {
            return Err(String::from_utf8_lossy(&out.stderr).trim().to_string());
        }
        Ok(Tmpfs(at.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fill the file system at `dir` (a file of zeros written until the disk says no).
fn fill(dir: &Path) -> u64 {
    let mut f = std::fs::File::create(dir.join("fill")).unwrap();
    let block = vec![0u8; 64 << 10];
    let mut n = 0u64;
    while let Ok(k) = f.write(&block) {
        if k == 0 {
            break;
        }
        n += k as u64;
    }
    // The last few bytes too.
    while let Ok(k) = f.write(&block[..512]) {
        if k == 0 {
            break;
        }
        n += k as u64;
    }
    n
}

/// The job ids a worker's log says the coordinator acknowledged as recorded.
fn acknowledged(log: &str) -> BTreeSet<i64> {
    log.lines()
        .filter_map(|l| {
            let (_, rest) = l.split_once("job ")?;
            let (id, what) = rest.split_once(": ")?;
            (what.trim() == "result recorded").then(|| id.parse().ok())?
        })
        .collect()
}

fn refused_files(worker_dir: &Path) -> usize {
    std::fs::read_dir(worker_dir.join("outbox/refused")).map(|d| d.count()).unwrap_or(0)
}

/// The coordinator's disk fills mid-sweep and is freed again: no result that was
/// acknowledged is lost (checked after `kill -9` and a restart), nothing is set aside
/// as refused because of space, the sweep finishes without a restart, new sweeps are
/// refused (507) while the disk is critical, and `/health` and `/metrics` say so.
#[test]
fn a_full_disk_loses_no_acknowledged_result() {
    let d = dir("diskfull");
    let data = d.join("data");
    let _mnt = match Tmpfs::mount(&data, 24) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("SKIPPED a_full_disk_loses_no_acknowledged_result: cannot mount a tmpfs here ({e})");
            return;
        }
    };
    let bind = format!("127.0.0.1:{}", free_port());
    let flags = ["--disk-warn-mib", "4", "--disk-refuse-mib", "1", "--lease-s", "20"];
    let mut s = server(&d, &bind, &flags);
    let base = s.base.clone();
    let mut spec = tiny();
    spec["name"] = json!("disk full");
    spec["filling_factors"] = json!([0.3, 0.33, 0.36, 0.39, 0.42, 0.45]);
    spec["velocities_m_s"] = json!({"from": 0.3, "to": 3, "count": 5, "spacing": "log"});
    spec["max_time_s"] = json!(1e-6);
    let id = submit(&base, &spec);
    let w1 = worker(&base, &d, "w1", &[]);
    let w2 = worker(&base, &d, "w2", &[]);
    let logs = || format!("{}\n{}", w1.log(), w2.log());
    wait_until(Duration::from_secs(300), "a few results recorded before the disk fills", || {
        acknowledged(&logs()).len() >= 4
    });
    let before = acknowledged(&logs()).len();
    let filled = fill(&data);
    let t_full = Instant::now();
    // While full: the health says critical, a new sweep is refused with 507.
    wait_until(Duration::from_secs(10), "the health to say critical", || {
        http()
            .get(format!("{base}/api/v1/health"))
            .send()
            .ok()
            .and_then(|r| r.json::<Value>().ok())
            .is_some_and(|h| h["disk"]["level"] == "critical")
    });
    let r = http().post(format!("{base}/api/v1/sweeps")).json(&tiny()).send().unwrap();
    assert_eq!(r.status().as_u16(), 507, "a new sweep on a full disk: {}", r.text().unwrap_or_default());
    let metrics = http().get(format!("{base}/metrics")).send().unwrap().text().unwrap();
    assert!(metrics.contains("bouncemap_disk_level 2"), "{metrics}");
    // Full for 15 s while the workers go on computing and reporting.
    while t_full.elapsed() < Duration::from_secs(15) {
        std::thread::sleep(Duration::from_millis(200));
    }
    let during = acknowledged(&logs()).len() - before;
    let retried = logs().lines().filter(|l| l.contains("retrying") && (l.contains("503") || l.contains("507"))).count();
    std::fs::remove_file(data.join("fill")).unwrap();
    // Recovered without a restart: the sweep finishes.
    let st = wait_finished(&base, id, Duration::from_secs(600), &[&w1, &w2, &s.proc]);
    let acked = acknowledged(&logs());
    assert_eq!(refused_files(&d.join("w1")) + refused_files(&d.join("w2")), 0, "nothing set aside:\n{}", logs());
    assert_eq!(st["collisions_done"], 30, "{st}");
    // kill -9 and a restart: every acknowledged result is there.
    s.proc.kill9();
    let s2 = server(&d, &bind, &flags);
    // Aggregates and collisions alike: each acknowledged job is succeeded, with its result.
    let stored: BTreeSet<i64> = acked
        .iter()
        .copied()
        .filter(|j| {
            let job = get(&s2.base, &format!("/api/v1/jobs/{j}"));
            job["state"] == "succeeded" && job["result"].is_object()
        })
        .collect();
    let lost: Vec<&i64> = acked.iter().filter(|j| !stored.contains(j)).collect();
    eprintln!(
        "disk full: {filled} bytes filled for 15 s; {} results acknowledged ({before} before, {during} while full), \
         {} stored after kill -9 and restart, {retried} deliveries answered 503/507 and retried, 0 set aside",
        acked.len(),
        stored.len()
    );
    assert!(lost.is_empty(), "acknowledged but lost after a restart: {lost:?}\n{}", s.proc.log());
    assert_eq!(acked.len(), 30 + 12, "30 collisions and 12 aggregates acknowledged once each");
    assert_one_result_per_cell(&s2.base, id, 30);
    let log = s.proc.log();
    assert!(!log.contains("not a valid"), "no upload was judged invalid for want of space:\n{log}");
}

/// A second `serve` on a data dir in use exits at once, naming the first's pid.
#[test]
fn a_second_coordinator_on_one_data_dir_is_refused() {
    let d = dir("twoserve");
    let s = server(&d, "127.0.0.1:0", &[]);
    let out = bin().args(["serve", "--bind", "127.0.0.1:0", "--data-dir"]).arg(d.join("data")).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the second one must not start: {err}");
    assert!(err.contains(&format!("pid {}", s.proc.child.id())), "{err}");
    // The first serves on.
    assert_eq!(get(&s.base, "/api/v1/health")["ok"], true);
}

fn claim_latency(base: &str) -> (u16, Duration) {
    let body = json!({"worker": "probe", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]}, "wait_s": 0});
    let t0 = Instant::now();
    let client = reqwest::blocking::Client::builder().timeout(Duration::from_secs(20)).build().unwrap();
    let code = client.post(format!("{base}/api/v1/claim")).json(&body).send().map(|r| r.status().as_u16()).unwrap_or(0);
    (code, t0.elapsed())
}

/// 1,100 connections that send their headers a byte at a time, against a coordinator
/// with 1,024 file descriptors: a worker's claim is still answered within a second,
/// and a client that stops sending its headers is cut off after the header timeout.
#[test]
fn slow_clients_do_not_keep_a_claim_out() {
    let d = dir("slowloris");
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    let log = d.join("serve.log");
    let mut child = Command::new("bash")
        .arg("-c")
        .arg(r#"ulimit -n 1024 && exec "$0" serve --bind 127.0.0.1:0 --header-timeout-s 3 --data-dir "$1""#)
        .arg(env!("CARGO_BIN_EXE_bouncemap"))
        .arg(&data)
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(child.stdout.take().unwrap()), &mut line).unwrap();
    let proc = Proc { child, log };
    let base = line.trim().strip_prefix("bouncemap coordinator listening on ").expect("address").to_string();
    let addr = base.strip_prefix("http://").unwrap().to_string();
    let mut slow: Vec<TcpStream> = Vec::new();
    for _ in 0..1100 {
        if let Ok(mut c) = TcpStream::connect_timeout(&addr.parse().unwrap(), Duration::from_secs(2)) {
            let _ = c.write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n");
            slow.push(c);
        }
    }
    let mut worst = Duration::ZERO;
    for k in 0..10 {
        // The crowd trickles a header line now and then, as a slow-loris does.
        for c in slow.iter_mut().skip(k % 7).step_by(7) {
            let _ = c.write_all(b"X-a: b\r\n");
        }
        let (code, t) = claim_latency(&base);
        assert_eq!(code, 204, "a claim with no job queued is answered 204 (got {code} after {t:?})\n{}", proc.log());
        worst = worst.max(t);
    }
    eprintln!("slow clients: {} connections opened, worst of 10 claims {worst:?}", slow.len());
    assert!(worst < Duration::from_secs(1), "a claim waited {worst:?}");
    // A header left unfinished is cut off once the header timeout (3 s) passes.
    let mut c = TcpStream::connect(&addr).unwrap();
    c.write_all(b"GET /api/v1/health HTTP/1.1\r\n").unwrap();
    c.set_read_timeout(Some(Duration::from_secs(15))).unwrap();
    let t0 = Instant::now();
    let mut buf = [0u8; 64];
    let n = c.read(&mut buf).unwrap_or(0);
    assert!(n == 0 || !buf.starts_with(b"HTTP/1.1 200"), "no answer but a close");
    assert!(t0.elapsed() < Duration::from_secs(10), "cut off after {:?}", t0.elapsed());
    let text = proc.log();
    assert!(!text.contains("Too many open files"), "{text}");
}

/// A coordinator that answers every request with `response` (status line, headers and
/// body as given), for as long as the test runs.
fn fake_coordinator(response: Vec<u8>) -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    std::thread::spawn(move || {
        for c in l.incoming().flatten() {
            let mut c = c;
            let mut buf = Vec::new();
            let mut b = [0u8; 1024];
            while !buf.windows(4).any(|w| w == b"\r\n\r\n") {
                match c.read(&mut b) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => buf.extend_from_slice(&b[..n]),
                }
            }
            let _ = c.write_all(&response);
        }
    });
    format!("http://{addr}")
}

fn http_ok(body: &str) -> Vec<u8> {
    format!(
        "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

fn reproduce_from(base: &str) -> (bool, String, Duration) {
    let t0 = Instant::now();
    let out = bin().args(["reproduce", "--job", "1", "--server", base]).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).to_string(), t0.elapsed())
}

/// `reproduce --job N --server URL` distrusts what the coordinator answers: a
/// provenance out of bounds is refused by field before anything is built, a redirect
/// is not followed, an answer that is not a result is called so, and a body past the
/// bound is not read whole.
#[test]
fn reproduce_distrusts_its_coordinator() {
    let mut p = serde_json::to_value(wire::Provenance::synthetic(3e-10)).unwrap();
    let job = |p: &Value| {
        json!({"id": 1, "state": "succeeded", "result": {"kind": "collision", "provenance": p}}).to_string()
    };
    p["stop_rule"]["check_every_steps"] = json!(0);
    let (ok, err, t) = reproduce_from(&fake_coordinator(http_ok(&job(&p))));
    assert!(!ok && err.contains("stop_rule.check_every_steps"), "{err}");
    assert!(t < Duration::from_secs(10), "refused before anything ran ({t:?})");
    // An SC recipe of 400 µm: refused, not built.
    p["stop_rule"]["check_every_steps"] = json!(200);
    p["projectile_recipe"] = json!({"method": "sc", "diameter_um": 400.0, "filling_factor": 0.4, "seed": 1});
    let (ok, err, t) = reproduce_from(&fake_coordinator(http_ok(&job(&p))));
    assert!(!ok && err.contains("projectile_recipe.diameter_um"), "{err}");
    assert!(t < Duration::from_secs(10), "{t:?}");
    // Recorded every step for 1e8 steps: refused by its ledger's length.
    p["projectile_recipe"] = Value::Null;
    p["record_every_steps"] = json!(1);
    p["stop_rule"]["max_time_s"] = json!(3e-2);
    let (ok, err, _) = reproduce_from(&fake_coordinator(http_ok(&job(&p))));
    assert!(!ok && err.contains("record_every_steps"), "{err}");
    // A redirect is not followed.
    let redirect =
        b"HTTP/1.1 302 Found\r\nLocation: http://127.0.0.2:9/\r\nContent-Length: 0\r\nConnection: close\r\n\r\n";
    let (ok, err, _) = reproduce_from(&fake_coordinator(redirect.to_vec()));
    assert!(!ok && err.contains("redirect") && err.contains("not followed"), "{err}");
    // Not JSON, and JSON that is no result: said so, not "unreachable".
    let (ok, err, _) = reproduce_from(&fake_coordinator(http_ok("<html>hello</html>")));
    assert!(!ok && err.contains("answered something that is not") && !err.contains("unreachable"), "{err}");
    let (ok, err, _) = reproduce_from(&fake_coordinator(http_ok(r#"{"id": 1, "state": "queued"}"#)));
    assert!(!ok && err.contains("not a collision result") && err.contains("queued"), "{err}");
    // A body that says it is 400 MB.
    let huge =
        b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 400000000\r\nConnection: close\r\n\r\n{";
    let (ok, err, t) = reproduce_from(&fake_coordinator(huge.to_vec()));
    assert!(!ok && err.contains("longer than"), "{err}");
    assert!(t < Duration::from_secs(10), "{t:?}");
}
