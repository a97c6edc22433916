//! `bench hostile`: the requests of issue 28, each accepted once by a coordinator, sent
//! to a real one (`bouncemap serve` on loopback, no tokens). Per attack: the answer
//! (status and the start of its message), the coordinator's peak resident memory so far
//! (VmHWM of /proc/PID/status), the CPU time it spent on the attack and whether it still
//! answers. Targets (issue 28): peak RSS under 512 MiB through all of them, no crash, no
//! 500, every refusal a 4xx (or 503) naming its limit; claims under a second during a
//! burst of big submits.

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use std::io::Write;
use std::process::Command;
use std::time::{Duration, Instant};

/// A coordinator under 1,024 file descriptors (as the slow-loris attack of issue 37 was
/// run), started by the tests' harness.
struct Coordinator {
    server: bouncemap::harness::Server,
    base: String,
    ticks_per_s: f64,
}

impl Coordinator {
    fn start(dir: &std::path::Path) -> Result<Coordinator> {
        let mut cmd = Command::new("bash");
        cmd.arg("-c")
            .arg(r#"ulimit -n 1024 && exec "$0" serve --bind 127.0.0.1:0 --data-dir "$1""#)
            .arg(bouncemap::harness::bouncemap_beside_me()?)
            .arg(dir.join("data"))
            .env("RUST_LOG", "warn");
        let server = bouncemap::harness::start_server(cmd, &dir.join("serve.log"))?;
        let ticks = Command::new("getconf")
            .arg("CLK_TCK")
            .output()
            .ok()
            .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse::<f64>().ok())
            .unwrap_or(100.0);
        Ok(Coordinator { base: server.base.clone(), server, ticks_per_s: ticks })
    }

    fn pid(&self) -> u32 {
        self.server.proc.child.id()
    }

    /// Peak resident memory so far (MiB).
    fn peak_rss_mib(&self) -> f64 {
        let s = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).unwrap_or_default();
        s.lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    }

    /// User + system CPU time so far (s).
    fn cpu_s(&self) -> f64 {
        let s = std::fs::read_to_string(format!("/proc/{}/stat", self.pid())).unwrap_or_default();
        // Fields after the command name (which may hold spaces) start at state (3).
        let rest = s.rsplit_once(')').map(|x| x.1).unwrap_or("");
        let f: Vec<&str> = rest.split_whitespace().collect();
        let t = |k: usize| f.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        (t(11) + t(12)) / self.ticks_per_s
    }

    fn up(&self) -> bool {
        http()
            .ok()
            .and_then(|c| c.get(format!("{}/api/v1/health", self.base)).send().ok())
            .is_some_and(|r| r.status().is_success())
    }
}

fn http() -> Result<reqwest::blocking::Client> {
    Ok(reqwest::blocking::Client::builder().timeout(Duration::from_secs(120)).build()?)
}

fn gz(parts: &[&[u8]], repeat_last: usize) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    for p in &parts[..parts.len() - 1] {
        e.write_all(p).unwrap();
    }
    for _ in 0..repeat_last {
        e.write_all(parts[parts.len() - 1]).unwrap();
    }
    e.finish().unwrap()
}

fn sha(b: &[u8]) -> String {
    use sha2::Digest;
    format!("{:x}", sha2::Sha256::digest(b))
}

/// (status, the start of the message: a JSON error's text with hashes shortened, or
/// what a binary body is).
fn answer(r: reqwest::blocking::Response) -> (u16, String) {
    let code = r.status().as_u16();
    let kind = r.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    let bytes = r.bytes().unwrap_or_default();
    if !kind.contains("json") && !kind.starts_with("text") {
        return (code, format!("{kind}, {} bytes", bytes.len()));
    }
    let text = String::from_utf8_lossy(&bytes).to_string();
    let msg =
        serde_json::from_str::<Value>(&text).ok().and_then(|v| v["error"].as_str().map(str::to_string)).unwrap_or(text);
    let short: Vec<String> = msg
        .split(' ')
        .map(|w| {
            if w.len() == 64 && w.bytes().all(|b| b.is_ascii_hexdigit()) {
                format!("{}…", &w[..8])
            } else {
                w.into()
            }
        })
        .collect();
    (code, short.join(" ").chars().take(200).collect())
}

/// Many requests' answers as one row: the status is 0 when any request got no answer
/// at all (a failed connection is a failure, not hidden under the others' highest
/// code), else the highest; the words count each status (`0` = no answer).
fn tally(codes: &[u16]) -> (u16, String) {
    let mut count = std::collections::BTreeMap::new();
    for c in codes {
        *count.entry(*c).or_insert(0usize) += 1;
    }
    let status = if count.contains_key(&0) { 0 } else { codes.iter().copied().max().unwrap_or(0) };
    (status, format!("answers {count:?}"))
}

fn post_json(base: &str, path: &str, body: &Value) -> Result<(u16, String)> {
    Ok(answer(http()?.post(format!("{base}{path}")).json(body).send()?))
}

fn put(base: &str, path: &str, bytes: Vec<u8>) -> Result<(u16, String)> {
    Ok(answer(http()?.put(format!("{base}{path}")).body(bytes).send()?))
}

/// The attacks' rows so far, against one coordinator.
struct Attacks {
    c: Coordinator,
    rows: Vec<Value>,
}

impl Attacks {
    /// One attack: its answer, wall and coordinator CPU time, peak RSS, and whether the
    /// coordinator still answers.
    fn attack(&mut self, name: &str, f: &mut dyn FnMut() -> Result<(u16, String)>) -> Result<()> {
        let cpu0 = self.c.cpu_s();
        let t0 = Instant::now();
        let (code, msg) = f().with_context(|| name.to_string())?;
        let row = json!({
            "attack": name, "status": code, "answer": msg,
            "wall_s": t0.elapsed().as_secs_f64(), "coordinator_cpu_s": self.c.cpu_s() - cpu0,
            "coordinator_peak_rss_mib": self.c.peak_rss_mib(), "up": self.c.up(),
        });
        eprintln!("{row}");
        self.rows.push(row);
        Ok(())
    }
}

pub fn run() -> Result<Value> {
    let dir = std::env::temp_dir().join(format!("bouncemap-hostile-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let mut a = Attacks { c: Coordinator::start(&dir)?, rows: Vec::new() };
    let many = many_panels(&mut a)?;
    bodies(&mut a)?;
    submissions(&mut a)?;
    loads(&mut a, many)?;
    let Attacks { c, rows } = a;
    let peak = c.peak_rss_mib();
    let up = c.up();
    let fives = rows.iter().filter(|r| r["status"].as_u64().is_some_and(|s| s >= 500 && s != 503)).count();
    // A request with no answer (a failed connection) fails its row.
    let unanswered =
        rows.iter().filter(|r| r["status"] == 0 || r["answer"].as_str().is_some_and(|a| a.contains("{0: "))).count();
    drop(c);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(json!({
        "attacks": rows,
        "coordinator_peak_rss_mib": peak,
        "coordinator_up_at_the_end": up,
        "answers_500_or_more_but_503": fives,
        "attacks_with_unanswered_requests": unanswered,
        "targets": {"peak_rss_mib_under": 512, "no_500": true, "claim_p99_s_under": 1.0},
    }))
}

/// 1. The 1025-panel map at scale 8 and 2; the sweep's id (cancelled: it is only drawn).
fn many_panels(a: &mut Attacks) -> Result<i64> {
    let base = a.c.base.clone();
    // 1. The 1025-panel map at scale 8 and 2.
    let many = json!({"name": "many panels", "aggregate": {"kind": "cpe", "diameter_um": 4},
        "filling_factors": [0.3], "velocities_m_s": {"from": 0.5, "to": 5, "count": 19, "spacing": "log"},
        "orientations": 64, "sample_pairs": 16, "max_time_s": 1e-7});
    let (code, text) = post_json(&base, "/api/v1/sweeps", &many)?;
    ensure!(code == 201, "the 1025-panel sweep: {code} {text}");
    let id = serde_json::from_str::<Value>(&http()?.get(format!("{base}/api/v1/sweeps")).send()?.text()?)?
        .as_array()
        .and_then(|a| a.last().and_then(|s| s["id"].as_i64()))
        .context("the sweep's id")?;
    http()?.post(format!("{base}/api/v1/sweeps/{id}/cancel")).send()?;
    for scale in [8, 2] {
        a.attack(&format!("map.png?scale={scale} of 64 orientations × 16 pairs"), &mut || {
            Ok(answer(http()?.get(format!("{base}/api/v1/sweeps/{id}/map.png?scale={scale}")).send()?))
        })?;
    }
    Ok(id)
}

/// Bodies built to cost: decompression bombs, absurd positions, repeated keys, made-up
/// methods.
fn bodies(a: &mut Attacks) -> Result<()> {
    let base = a.c.base.clone();
    // 2. A frames document and 1 GiB of spaces (1 MB compressed).
    let frame = wire::frames::Frame::new(
        "end",
        1,
        1e-9,
        [[0.0, 0.0, 0.0], [1.2e-6, 0.0, 0.0]].into_iter(),
        None,
        [(0usize, 1usize)].into_iter(),
    );
    let doc = serde_json::to_vec(&wire::frames::Frames::new(0.6e-6, 2, Some(1), vec![frame.clone()]))?;
    let bomb = gz(&[&doc, &[b' '; 1 << 20]], 1024);
    a.attack("frames + 1 GiB of spaces (gzip bomb)", &mut || {
        put(&base, &format!("/api/v1/artifacts/{}?kind=frames", sha(&bomb)), bomb.clone())
    })?;
    // 15. Frames with a position of 1e308 µm.
    let mut far = wire::frames::Frames::new(0.6e-6, 2, Some(1), vec![frame.clone()]);
    far.frames[0].positions_um[1][0] = 1e308;
    let far = far.encode();
    a.attack("frames with a 1e308 µm position", &mut || {
        put(&base, &format!("/api/v1/artifacts/{}?kind=frames", sha(&far)), far.clone())
    })?;
    // 3. Ledger rows of one key repeated, 64 KiB a line, 1 GiB decoded.
    let mut line = String::from("{");
    while line.len() < (64 << 10) - 20 {
        line.push_str("\"e_kin\":0,");
    }
    line.push_str("\"e_kin\":0}\n");
    let ledger = gz(&[line.as_bytes()], 16_384);
    a.attack(&format!("ledger of repeated keys ({:.1} MB, 1 GiB decoded)", ledger.len() as f64 / 1e6), &mut || {
        put(&base, &format!("/api/v1/artifacts/{}?kind=ledger", sha(&ledger)), ledger.clone())
    })?;
    // 4. Made-up methods, then 60 KB ones; the size of /metrics after.
    let metrics_lines =
        || -> Result<usize> { Ok(http()?.get(format!("{base}/metrics")).send()?.text()?.lines().count()) };
    let before = metrics_lines()?;
    a.attack("300 made-up methods and 200 of 60 KB", &mut || {
        let h = http()?;
        for k in 0..500 {
            let name = if k < 300 { format!("M{k}") } else { format!("M{}", "X".repeat(60_000)) };
            let m = reqwest::Method::from_bytes(name.as_bytes())?;
            let _ = h.request(m, format!("{base}/api/v1/sweeps")).send();
        }
        let after = metrics_lines()?;
        Ok((200, format!("/metrics: {before} lines before, {after} after")))
    })?;
    Ok(())
}

/// Submissions and claims that cannot run, break the page, or come in a burst.
fn submissions(a: &mut Attacks) -> Result<()> {
    let base = a.c.base.clone();
    // 10 and 12. Submissions that cannot run or break the page.
    let spec = |name: &str, phi: f64| {
        json!({"name": name, "aggregate": {"kind": "cpe", "diameter_um": 4}, "filling_factors": [phi],
               "velocities_m_s": [1.0], "max_time_s": 1e-7})
    };
    a.attack("CPE 4 µm at φ 0.05 (no two monomers)", &mut || {
        post_json(&base, "/api/v1/sweeps", &spec("sparse", 0.05))
    })?;
    a.attack("a name with control characters", &mut || {
        post_json(&base, "/api/v1/sweeps", &spec("map\u{7}\u{1b}[31m", 0.3))
    })?;
    // 11. Origin: null (a sandboxed frame).
    a.attack("submit with Origin: null", &mut || {
        Ok(answer(
            http()?.post(format!("{base}/api/v1/sweeps")).header("origin", "null").json(&spec("null", 0.3)).send()?,
        ))
    })?;
    // 14. A worker name of 300 characters.
    let caps = json!({"backends": ["gpu"], "precisions": ["f32"]});
    a.attack("claim with a 300-character worker name", &mut || {
        post_json(&base, "/api/v1/claim", &json!({"worker": "w".repeat(300), "capabilities": caps, "wait_s": 0}))
    })?;
    // 8. 20 parallel submissions of 20,000 collisions, claims during them.
    let big = |k: usize| {
        json!({"name": format!("burst {k}"), "aggregate": {"kind": "cpe", "diameter_um": 6},
               "filling_factors": {"from": 0.25, "to": 0.4, "count": 25},
               "velocities_m_s": {"from": 0.5, "to": 20, "count": 200, "spacing": "log"},
               "orientations": 4, "max_time_s": 1e-7})
    };
    a.attack("20 parallel submits of 20,000 collisions; claims during them", &mut || {
        let (codes, claims) = during_claims(&base, &caps, || {
            let submits: Vec<_> = (0..20)
                .map(|k| {
                    let (base, body) = (base.clone(), big(k));
                    std::thread::spawn(move || post_json(&base, "/api/v1/sweeps", &body).map(|r| r.0).unwrap_or(0))
                })
                .collect();
            submits.into_iter().map(|t| t.join().unwrap_or(0)).collect::<Vec<u16>>()
        });
        let created = codes.iter().filter(|c| **c == 201).count();
        let (status, words) = tally(&codes);
        Ok((status, format!("{created} of 20 created ({words}); {claims}")))
    })?;
    // Issue 30: 64 CPE sizes of 190–200 µm, each size's packing bound checked (4.6
    // million lattice sites each) on submit and on every model read; claims meanwhile.
    let sizes = json!({"name": "64 large sizes",
        "aggregate": {"kind": "cpe", "diameter_um": {"from": 190, "to": 200, "count": 64}},
        "filling_factors": [0.3], "velocities_m_s": [0.5], "orientation": "aligned", "max_time_s": 1e-8});
    let mut sizes_id = 0;
    a.attack("a sweep of 64 CPE sizes of 190–200 µm; claims during it", &mut || {
        let t = Instant::now();
        let (r, claims) = during_claims(&base, &caps, || post_json(&base, "/api/v1/sweeps", &sizes));
        let (code, answer) = r?;
        // The created sweep's id, from the start of its answer (`{"id":N,…`).
        let id = answer.split("\"id\":").nth(1).unwrap_or("");
        sizes_id = id.chars().take_while(char::is_ascii_digit).collect::<String>().parse().unwrap_or(0);
        Ok((code, format!("submit {:.2} s; {claims}", t.elapsed().as_secs_f64())))
    })?;
    a.attack("its model.json; claims during it", &mut || {
        let t = Instant::now();
        let (r, claims) = during_claims(&base, &caps, || {
            http()?.get(format!("{base}/api/v1/sweeps/{sizes_id}/model.json")).send().map_err(anyhow::Error::from)
        });
        let r = r?;
        Ok((r.status().as_u16(), format!("{} bytes in {:.2} s; {claims}", r.bytes()?.len(), t.elapsed().as_secs_f64())))
    })?;
    Ok(())
}

/// Load: parallel map reads and renders of sweep `id` (the many-panel one), and
/// slow-loris connections, claims meanwhile.
fn loads(a: &mut Attacks, id: i64) -> Result<()> {
    let base = a.c.base.clone();
    let caps = json!({"backends": ["gpu"], "precisions": ["f32"]});
    // 200 parallel map reads of a 20,000-collision sweep.
    a.attack("200 parallel map reads", &mut || {
        let reads: Vec<_> = (0..200)
            .map(|_| {
                let base = base.clone();
                std::thread::spawn(move || {
                    http()
                        .ok()
                        .and_then(|h| h.get(format!("{base}/api/v1/sweeps/2/map")).send().ok())
                        .map_or(0, |r| r.status().as_u16())
                })
            })
            .collect();
        let codes: Vec<u16> = reads.into_iter().map(|t| t.join().unwrap_or(0)).collect();
        Ok(tally(&codes))
    })?;
    // Issue 37: 50 parallel PNG renders of the many-panel map at scale 3.96 (each took
    // ~275 MB, 8 of them 2.5 GB); renders wait their turn (serve --renders).
    a.attack("50 parallel map.png?scale=3.96 of the many-panel sweep", &mut || {
        let t = Instant::now();
        let reads: Vec<_> = (0..50)
            .map(|_| {
                let base = base.clone();
                std::thread::spawn(move || {
                    reqwest::blocking::Client::builder()
                        .timeout(Duration::from_secs(300))
                        .build()
                        .ok()
                        .and_then(|h| h.get(format!("{base}/api/v1/sweeps/{id}/map.png?scale=3.96")).send().ok())
                        .map_or(0, |r| r.status().as_u16())
                })
            })
            .collect();
        let codes: Vec<u16> = reads.into_iter().map(|t| t.join().unwrap_or(0)).collect();
        let (status, words) = tally(&codes);
        Ok((status, format!("{words} in {:.1} s", t.elapsed().as_secs_f64())))
    })?;
    // Issue 37: 1,100 connections that send their headers a line at a time (the
    // coordinator has 1,024 descriptors); claims on fresh connections meanwhile.
    a.attack("1,100 slow-loris connections; claims during them", &mut || {
        raise_fd_limit(4096);
        let addr: std::net::SocketAddr = base.trim_start_matches("http://").parse()?;
        let mut slow = Vec::new();
        let (_, claims) = during_claims(&base, &caps, || {
            for _ in 0..1100 {
                if let Ok(mut c) = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2)) {
                    let _ = c.write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n");
                    slow.push(c);
                }
            }
            for k in 0..10 {
                for c in slow.iter_mut().skip(k % 5).step_by(5) {
                    let _ = c.write_all(b"X-a: b\r\n");
                }
                std::thread::sleep(Duration::from_millis(300));
            }
        });
        // How many of them the coordinator still holds (the rest it closed).
        let mut open = 0;
        for c in &mut slow {
            let _ = c.set_nonblocking(true);
            let mut b = [0u8; 1];
            match std::io::Read::read(c, &mut b) {
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => open += 1,
                _ => {}
            }
        }
        Ok((200, format!("{} opened, {open} still open; {claims}", slow.len())))
    })?;
    Ok(())
}

/// This process's open-file limit raised to `n` (within the hard limit), for the
/// slow-loris attack's connections.
fn raise_fd_limit(n: u64) {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit/setrlimit read and write the struct they are given.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) == 0 && r.rlim_cur < n {
            r.rlim_cur = n.min(r.rlim_max);
            libc::setrlimit(libc::RLIMIT_NOFILE, &r);
        }
    }
}

/// `work`, with a claim every 50 ms meanwhile: its result and the claims' latencies
/// (p50, p99, max) and codes, as words.
fn during_claims<R>(base: &str, caps: &Value, work: impl FnOnce() -> R) -> (R, String) {
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let claimer = {
        let (base, done, caps) = (base.to_string(), done.clone(), caps.clone());
        std::thread::spawn(move || {
            let mut lat = Vec::new();
            let mut codes = Vec::new();
            while !done.load(std::sync::atomic::Ordering::SeqCst) {
                let t = Instant::now();
                let r =
                    post_json(&base, "/api/v1/claim", &json!({"worker": "probe", "capabilities": caps, "wait_s": 0}));
                lat.push(t.elapsed().as_secs_f64());
                codes.push(r.map(|r| r.0).unwrap_or(0));
                std::thread::sleep(Duration::from_millis(50));
            }
            (lat, codes)
        })
    };
    let r = work();
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    let (mut lat, codes) = claimer.join().unwrap_or_default();
    lat.sort_by(f64::total_cmp);
    let p = |q: f64| lat.get(((lat.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(f64::NAN);
    let words = format!(
        "{} claims: p50 {:.3} s, p99 {:.3} s, max {:.3} s, {}",
        lat.len(),
        p(0.5),
        p(0.99),
        lat.last().copied().unwrap_or(f64::NAN),
        tally(&codes).1
    );
    (r, words)
}

#[cfg(test)]
mod tests {
    use super::tally;

    /// A request with no answer (status 0) fails its row however the others went, and
    /// every status is counted (issue 37: the highest code hid the failed connections).
    #[test]
    fn a_failed_connection_fails_its_row_and_every_status_is_counted() {
        assert_eq!(tally(&[200, 200, 503]), (503, "answers {200: 2, 503: 1}".to_string()));
        assert_eq!(tally(&[200, 0, 503, 200]), (0, "answers {0: 1, 200: 2, 503: 1}".to_string()));
        assert_eq!(tally(&[]).0, 0);
    }
}
