//! `GET /metrics`: the coordinator in the Prometheus text format (version 0.0.4) — jobs
//! by state, claims, completions and failures per job kind, lease expiries, job
//! durations and request latencies as histograms, and the workers seen with the time of
//! their last claim or heartbeat. Counters live in memory (they restart with the
//! coordinator, as Prometheus counters may); the job states are read from the database.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// The job kinds, as the database and the wire name them.
pub const KINDS: [&str; 3] = ["aggregate", "collision", "noop"];

fn kind_index(kind: &str) -> usize {
    KINDS.iter().position(|k| *k == kind).unwrap_or(2)
}

/// A histogram with fixed upper bounds (seconds).
pub struct Histogram {
    bounds: &'static [f64],
    counts: Vec<AtomicU64>,
    /// The sum, in nanoseconds (an integer, so it adds atomically).
    sum_ns: AtomicU64,
}

impl Histogram {
    fn new(bounds: &'static [f64]) -> Histogram {
        Histogram { bounds, counts: (0..=bounds.len()).map(|_| AtomicU64::new(0)).collect(), sum_ns: AtomicU64::new(0) }
    }

    pub fn observe(&self, seconds: f64) {
        let s = if seconds.is_finite() && seconds > 0.0 { seconds } else { 0.0 };
        let k = self.bounds.iter().position(|b| s <= *b).unwrap_or(self.bounds.len());
        self.counts[k].fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add((s * 1e9).min(u64::MAX as f64 / 4.0) as u64, Ordering::Relaxed);
    }

    fn write(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        let mut cumulative = 0;
        for (k, b) in self.bounds.iter().enumerate() {
            cumulative += self.counts[k].load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{b}\"}} {cumulative}");
        }
        cumulative += self.counts[self.bounds.len()].load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {cumulative}");
        let sum = self.sum_ns.load(Ordering::Relaxed) as f64 / 1e9;
        let braces = if labels.is_empty() { String::new() } else { format!("{{{labels}}}") };
        let _ = writeln!(out, "{name}_sum{braces} {sum}");
        let _ = writeln!(out, "{name}_count{braces} {cumulative}");
    }
}

const JOB_BOUNDS: &[f64] = &[1.0, 10.0, 60.0, 300.0, 1800.0, 3600.0, 4.0 * 3600.0, 24.0 * 3600.0];
const REQUEST_BOUNDS: &[f64] = &[0.001, 0.005, 0.02, 0.1, 0.5, 2.0, 10.0, 60.0];

pub struct Metrics {
    claims: [AtomicU64; 3],
    completions: [AtomicU64; 3],
    failures: [AtomicU64; 3],
    lease_expiries: AtomicU64,
    /// Wall time of finished jobs, per kind.
    job_seconds: [Histogram; 3],
    /// Per route (its pattern, e.g. `/api/v1/jobs/{id}/heartbeat`) and method.
    requests: Mutex<BTreeMap<(String, String), Histogram>>,
    /// Worker name → when it last claimed or heartbeat (Unix seconds).
    workers: Mutex<BTreeMap<String, f64>>,
}

impl Default for Metrics {
    fn default() -> Metrics {
        Metrics {
            claims: Default::default(),
            completions: Default::default(),
            failures: Default::default(),
            lease_expiries: AtomicU64::new(0),
            job_seconds: [Histogram::new(JOB_BOUNDS), Histogram::new(JOB_BOUNDS), Histogram::new(JOB_BOUNDS)],
            requests: Mutex::new(BTreeMap::new()),
            workers: Mutex::new(BTreeMap::new()),
        }
    }
}

impl Metrics {
    pub fn claimed(&self, kind: &str, worker: &str) {
        self.claims[kind_index(kind)].fetch_add(1, Ordering::Relaxed);
        self.seen(worker);
    }

    pub fn completed(&self, kind: &str, wall_time_s: Option<f64>) {
        self.completions[kind_index(kind)].fetch_add(1, Ordering::Relaxed);
        if let Some(t) = wall_time_s {
            self.job_seconds[kind_index(kind)].observe(t);
        }
    }

    pub fn failed(&self, kind: &str) {
        self.failures[kind_index(kind)].fetch_add(1, Ordering::Relaxed);
    }

    pub fn leases_expired(&self, n: usize) {
        self.lease_expiries.fetch_add(n as u64, Ordering::Relaxed);
    }

    pub fn seen(&self, worker: &str) {
        let mut w = self.workers.lock().unwrap();
        // Bounded: a name is at most 200 characters; a thousand names is a big cluster.
        if w.len() < 10_000 || w.contains_key(worker) {
            w.insert(worker.to_string(), crate::now());
        }
    }

    /// A request's time, labelled by its route (a matched route's pattern, else
    /// `(none)`) and its method: the ones HTTP defines, any other `other` — a label is
    /// never taken from what a client made up (300 invented methods grew the exposition
    /// from 180 lines to 6,791; 60 KB method names to 134 MB).
    pub fn request(&self, route: &str, method: &str, seconds: f64) {
        const METHODS: [&str; 9] = ["GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS", "PATCH", "CONNECT", "TRACE"];
        let method = METHODS.iter().find(|m| **m == method).copied().unwrap_or("other");
        let route = if route.starts_with('/') && route.len() <= 128 { route } else { "(none)" };
        let mut r = self.requests.lock().unwrap();
        r.entry((route.to_string(), method.to_string()))
            .or_insert_with(|| Histogram::new(REQUEST_BOUNDS))
            .observe(seconds);
    }

    /// The text exposition, with the job states counted now.
    pub fn render(&self, states: &[(&str, u64)]) -> String {
        let mut s = String::new();
        let help = |s: &mut String, name: &str, kind: &str, text: &str| {
            let _ = writeln!(s, "# HELP {name} {text}\n# TYPE {name} {kind}");
        };
        help(&mut s, "bouncemap_jobs", "gauge", "Jobs by state.");
        for (state, n) in states {
            let _ = writeln!(s, "bouncemap_jobs{{state=\"{state}\"}} {n}");
        }
        for (name, counters, text) in [
            ("bouncemap_claims_total", &self.claims, "Jobs handed to workers, by kind."),
            ("bouncemap_completions_total", &self.completions, "Results recorded, by kind."),
            ("bouncemap_failures_total", &self.failures, "Failures reported by workers, by kind."),
        ] {
            help(&mut s, name, "counter", text);
            for (k, kind) in KINDS.iter().enumerate() {
                let _ = writeln!(s, "{name}{{kind=\"{kind}\"}} {}", counters[k].load(Ordering::Relaxed));
            }
        }
        help(&mut s, "bouncemap_lease_expiries_total", "counter", "Leases that lapsed (the worker died or hung).");
        let _ = writeln!(s, "bouncemap_lease_expiries_total {}", self.lease_expiries.load(Ordering::Relaxed));
        help(
            &mut s,
            "bouncemap_unreadable_rows_total",
            "counter",
            "Stored rows this build could not read (logged with their ids).",
        );
        let _ = writeln!(s, "bouncemap_unreadable_rows_total {}", crate::db::UNREADABLE_ROWS.load(Ordering::Relaxed));
        help(&mut s, "bouncemap_job_duration_seconds", "histogram", "Wall time of finished jobs, by kind.");
        for (k, kind) in KINDS.iter().enumerate() {
            self.job_seconds[k].write(&mut s, "bouncemap_job_duration_seconds", &format!("kind=\"{kind}\""));
        }
        let workers = self.workers.lock().unwrap();
        help(&mut s, "bouncemap_workers", "gauge", "Workers seen since the coordinator started.");
        let _ = writeln!(s, "bouncemap_workers {}", workers.len());
        help(
            &mut s,
            "bouncemap_worker_last_seen_seconds",
            "gauge",
            "When a worker last claimed or heartbeat (Unix time).",
        );
        for (w, t) in workers.iter() {
            let _ = writeln!(s, "bouncemap_worker_last_seen_seconds{{worker=\"{}\"}} {t}", label(w));
        }
        drop(workers);
        help(&mut s, "bouncemap_request_duration_seconds", "histogram", "HTTP request latency, by route and method.");
        for ((route, method), h) in self.requests.lock().unwrap().iter() {
            let labels = format!("route=\"{}\",method=\"{method}\"", label(route));
            h.write(&mut s, "bouncemap_request_duration_seconds", &labels);
        }
        s
    }
}

/// The data dir's free bytes and level (0 ok, 1 low, 2 critical) in the exposition.
pub fn disk_lines(free: u64, level: u8) -> String {
    format!(
        "# HELP bouncemap_disk_free_bytes Free bytes on the data dir's file system.\n\
         # TYPE bouncemap_disk_free_bytes gauge\nbouncemap_disk_free_bytes {free}\n\
         # HELP bouncemap_disk_level 0 ok, 1 below the warning threshold, 2 below the refusal threshold.\n\
         # TYPE bouncemap_disk_level gauge\nbouncemap_disk_level {level}\n"
    )
}

/// A label value with `\`, `"` and newlines escaped (the exposition format's rule).
fn label(v: &str) -> String {
    v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exposition_counts_and_buckets_what_happened() {
        let m = Metrics::default();
        m.claimed("collision", "w\"1");
        m.completed("collision", Some(42.0));
        m.failed("aggregate");
        m.leases_expired(2);
        m.request("/api/v1/claim", "POST", 0.003);
        let text = m.render(&[("queued", 5)]);
        assert!(text.contains("bouncemap_jobs{state=\"queued\"} 5"));
        assert!(text.contains("bouncemap_claims_total{kind=\"collision\"} 1"));
        assert!(text.contains("bouncemap_failures_total{kind=\"aggregate\"} 1"));
        assert!(text.contains("bouncemap_lease_expiries_total 2"));
        assert!(text.contains("bouncemap_job_duration_seconds_bucket{kind=\"collision\",le=\"10\"} 0"));
        assert!(text.contains("bouncemap_job_duration_seconds_bucket{kind=\"collision\",le=\"60\"} 1"));
        assert!(text.contains("bouncemap_job_duration_seconds_sum{kind=\"collision\"} 42"));
        assert!(text.contains("bouncemap_worker_last_seen_seconds{worker=\"w\\\"1\"}"));
        assert!(text.contains(
            "bouncemap_request_duration_seconds_bucket{route=\"/api/v1/claim\",method=\"POST\",le=\"0.005\"} 1"
        ));
        // Made-up methods share one label: 300 of them, 60 KB long, add one histogram.
        let before = m.render(&[]).lines().count();
        for k in 0..300 {
            m.request("(none)", &format!("M{k}{}", "X".repeat(60_000 * (k % 2))), 0.001);
        }
        let after = m.render(&[]);
        assert!(after.lines().count() <= before + 20 && after.len() < 20_000, "{}", after.lines().count());
        assert!(after.contains("route=\"(none)\",method=\"other\""));
        // Every sample line is `name{labels} value` or `name value`.
        for l in text.lines().filter(|l| !l.starts_with('#')) {
            let value = l.rsplit(' ').next().unwrap();
            assert!(value.parse::<f64>().is_ok(), "{l}");
        }
    }
}
