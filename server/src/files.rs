//! Files on the coordinator's disk: uploads streamed to disk and validated before they
//! are stored, ledger artifacts read back as a stream (downsampled for the page, whole
//! as CSV), and the retention rule for checkpoints and artifacts.

use futures_util::StreamExt;
use sha2::{Digest, Sha256};
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use tokio::io::AsyncWriteExt;

pub use wire::ArtifactKind;

/// An upload's `kind` parameter (an aggregate when absent); each kind has its own
/// validator.
pub fn artifact_kind(s: Option<&str>) -> Result<ArtifactKind, String> {
    s.unwrap_or("aggregate").parse().map_err(|e| format!("kind: {e}"))
}

/// Why an upload was refused.
#[derive(Debug)]
pub enum UploadError {
    /// Past the size limit: 413.
    TooLarge(u64),
    /// The body broke off: 400.
    Body(String),
    /// Our disk: 500.
    Io(std::io::Error),
}

/// A body streamed to a fresh temporary file, hashed on the way.
pub struct Received {
    pub path: PathBuf,
    pub sha256: String,
    pub bytes: u64,
    /// A ledger's row count, once it is validated (stored with the artifact).
    pub rows: Option<u64>,
}

impl Received {
    /// Remove the file and its stored points (a refused upload leaves nothing).
    pub fn discard(&self) {
        let _ = std::fs::remove_file(&self.path);
        let _ = std::fs::remove_file(points_beside(&self.path));
    }
}

/// Where the page's points of a ledger at `path` are kept (`NAME.points`; for a
/// temporary upload `NAME.points.tmp`, which the retention rule clears like any `.tmp`).
pub fn points_beside(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    match name.strip_suffix(".tmp") {
        Some(stem) => path.with_file_name(format!("{stem}.points.tmp")),
        None => path.with_file_name(format!("{name}.points")),
    }
}

/// A ledger longer than this many rows gets at most this many of its rows, evenly
/// strided, stored beside it at upload (`Thin`), so the page's plot never re-reads a
/// long ledger (issue 28: a read of `?points=2` re-read a gigabyte).
pub const STORED_POINTS: usize = 4096;

/// Rows kept evenly strided from the first as they stream past, never more than `cap`
/// (plus the last row): whenever the kept rows would pass `cap`, the stride doubles and
/// every other kept row goes. One pass, without knowing the total.
pub struct Thin {
    stride: u64,
    cap: usize,
    kept: Vec<(u64, Row)>,
    last: Option<Row>,
}

impl Thin {
    pub fn new(cap: usize) -> Thin {
        Thin { stride: 1, cap: cap.max(2), kept: Vec::new(), last: None }
    }
    pub fn push(&mut self, k: u64, row: Row) {
        if !k.is_multiple_of(self.stride) {
            self.last = Some(row);
            return;
        }
        self.kept.push((k, row));
        self.last = None;
        while self.kept.len() > self.cap {
            self.stride *= 2;
            let s = self.stride;
            // The newest row stays as the last one if the new stride drops it.
            if let Some((i, row)) = self.kept.pop() {
                if i.is_multiple_of(s) {
                    self.kept.push((i, row));
                } else {
                    self.last = Some(row);
                }
            }
            self.kept.retain(|(i, _)| i.is_multiple_of(s));
        }
    }
    pub fn finish(self) -> Vec<Row> {
        self.kept.into_iter().map(|(_, r)| r).chain(self.last).collect()
    }
}

/// Rows written as a ledger file (gzip of JSON lines, `wire::ledger`'s format).
fn write_ledger_rows(path: &Path, rows: &[Row]) -> std::io::Result<()> {
    use std::io::Write;
    let mut gz = flate2::write::GzEncoder::new(std::fs::File::create(path)?, flate2::Compression::fast());
    for row in rows {
        serde_json::to_writer(&mut gz, row)?;
        gz.write_all(b"\n")?;
    }
    gz.finish()?.sync_all()
}

/// Stream `body` to `dir/NAME.tmp`, never holding it whole; refuse it past `limit`.
pub async fn receive(body: axum::body::Body, dir: &Path, limit: u64) -> Result<Received, UploadError> {
    let path = dir.join(format!("upload-{}.tmp", uuid::Uuid::new_v4().simple()));
    let mut file = tokio::fs::File::create(&path).await.map_err(UploadError::Io)?;
    let mut hash = Sha256::new();
    let mut n = 0u64;
    let mut stream = body.into_data_stream();
    let fail = |e: UploadError, path: &Path| {
        let _ = std::fs::remove_file(path);
        e
    };
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| fail(UploadError::Body(e.to_string()), &path))?;
        n += chunk.len() as u64;
        if n > limit {
            return Err(fail(UploadError::TooLarge(limit), &path));
        }
        hash.update(&chunk);
        file.write_all(&chunk).await.map_err(|e| fail(UploadError::Io(e), &path))?;
    }
    // tokio's File writes in the background and reports a failed write on the next
    // operation; `sync_all` does not report it (a full disk gave a short file, then a
    // 400 "not a valid ledger": issue 37). So: flush (which does), sync, and check the
    // size on disk before anything reads the file.
    file.flush().await.map_err(|e| fail(UploadError::Io(e), &path))?;
    file.sync_all().await.map_err(|e| fail(UploadError::Io(e), &path))?;
    let on_disk = file.metadata().await.map_err(|e| fail(UploadError::Io(e), &path))?.len();
    if on_disk != n {
        let e = std::io::Error::other(format!("{on_disk} of {n} bytes reached the disk"));
        return Err(fail(UploadError::Io(e), &path));
    }
    Ok(Received { path, sha256: format!("{:x}", hash.finalize()), bytes: n, rows: None })
}

/// Why a stored upload was not taken.
#[derive(Debug)]
pub enum Invalid {
    /// Not a valid file of its kind: 400.
    File(String),
    /// Our disk (writing what is stored beside it): 507 or 500, never 400.
    Io(std::io::Error),
}

/// Check an artifact's contents (blocking: reads the file in pieces); a ledger's row
/// count.
pub fn validate_artifact(kind: ArtifactKind, path: &Path, bytes: u64) -> Result<Option<u64>, Invalid> {
    let f = std::fs::File::open(path).map_err(Invalid::Io)?;
    let bad = |e: String| Invalid::File(e);
    match kind {
        // The format, then the physics: a valid material (the one the file records:
        // an upload names no job; the worker checks it is its recipe's), its monomer
        // radius, no overlapping monomers (the kernel's read refuses the same files).
        ArtifactKind::Aggregate => {
            wire::aggfile::validate_physical_reader(BufReader::with_capacity(1 << 16, f), bytes, None)
                .map(|_| None)
                .map_err(|e| bad(e.to_string()))
        }
        // The row count, and for a long ledger its page points beside it.
        ArtifactKind::Ledger => {
            let mut thin = Thin::new(STORED_POINTS);
            let n = wire::ledger::for_each_row(BufReader::with_capacity(1 << 16, f), |k, row| thin.push(k, row))
                .map_err(|e| bad(e.to_string()))?;
            if n > STORED_POINTS as u64 {
                write_ledger_rows(&points_beside(path), &thin.finish()).map_err(Invalid::Io)?;
            }
            Ok(Some(n))
        }
        ArtifactKind::Frames => wire::frames::Frames::decode(BufReader::with_capacity(1 << 16, f))
            .map(|_| None)
            .map_err(|e| bad(e.to_string())),
    }
}

/// Check a checkpoint's shape: a JSON object with the kernel's version, the step it
/// claims, a state and a ledger (blocking).
pub fn validate_checkpoint(path: &Path, step: u64) -> Result<(), String> {
    let f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let shape: wire::CheckpointShape =
        serde_json::from_reader(BufReader::with_capacity(1 << 16, f)).map_err(|e| format!("checkpoint: {e}"))?;
    if shape.version != wire::CHECKPOINT_VERSION {
        return Err(format!(
            "checkpoint: version {} is not the supported version {}",
            shape.version,
            wire::CHECKPOINT_VERSION
        ));
    }
    if shape.step != step {
        return Err(format!("checkpoint: it holds step {}, but the upload says step={step}", shape.step));
    }
    Ok(())
}

type Row = serde_json::Map<String, serde_json::Value>;

/// At most `points` of `total` rows, evenly strided from the first, always with the
/// last (the page's plot), fed row by row.
pub struct Downsample {
    stride: u64,
    out: Vec<serde_json::Value>,
    last: Option<Row>,
}

impl Downsample {
    pub fn new(total: u64, points: u64) -> Downsample {
        Downsample { stride: total.div_ceil(points.max(2) - 1).max(1), out: Vec::new(), last: None }
    }
    pub fn push(&mut self, k: u64, row: Row) {
        if k.is_multiple_of(self.stride) {
            self.out.push(serde_json::Value::Object(row));
            self.last = None;
        } else {
            self.last = Some(row);
        }
    }
    pub fn finish(mut self) -> Vec<serde_json::Value> {
        self.out.extend(self.last.map(serde_json::Value::Object));
        self.out
    }
}

/// A ledger stored in the artifact at `path`, downsampled (`Downsample`), and the total
/// row count.
pub fn ledger_points(
    path: &Path,
    total_rows: Option<u64>,
    points: u64,
) -> Result<(u64, Vec<serde_json::Value>), String> {
    let open =
        |p: &Path| std::fs::File::open(p).map(|f| BufReader::with_capacity(1 << 16, f)).map_err(|e| e.to_string());
    // A long ledger's points stored at upload serve every request for fewer of them.
    if let (Some(total), Ok(stored)) = (total_rows.filter(|&n| n > 0), open(&points_beside(path))) {
        let mut rows = Vec::new();
        let n = wire::ledger::for_each_row(stored, |_, row| rows.push(row)).map_err(|e| e.to_string())?;
        if points <= n {
            let mut d = Downsample::new(n, points);
            rows.into_iter().enumerate().for_each(|(k, row)| d.push(k as u64, row));
            return Ok((total, d.finish()));
        }
    }
    let open = || open(path);
    let total = match total_rows {
        Some(n) if n > 0 => n,
        _ => wire::ledger::for_each_row(open()?, |_, _| {}).map_err(|e| e.to_string())?,
    };
    let mut d = Downsample::new(total, points);
    let n = wire::ledger::for_each_row(open()?, |k, row| d.push(k, row)).map_err(|e| e.to_string())?;
    Ok((n, d.finish()))
}

/// A ledger as CSV, row by row, handed to `out` in pieces of ~64 kB (`out` returns
/// false when the reader went away). Columns are the first row's keys (sorted; the
/// ledger's own vocabulary, `wire::ledger::COLUMNS`, since every row is validated), so
/// every row has the same columns; written by the one CSV writer (`csvout`).
pub struct Csv<F: FnMut(String) -> bool> {
    cols: Option<Vec<String>>,
    w: crate::csvout::CsvOut,
    open: bool,
    out: F,
}

impl<F: FnMut(String) -> bool> Csv<F> {
    pub fn new(out: F) -> Csv<F> {
        Csv { cols: None, w: crate::csvout::CsvOut::new(), open: true, out }
    }
    pub fn push(&mut self, row: &Row) {
        if !self.open {
            return;
        }
        let w = &mut self.w;
        let cols = self.cols.get_or_insert_with(|| {
            let c: Vec<String> = row.keys().cloned().collect();
            w.row(&c);
            c
        });
        w.row(cols.iter().map(|k| row.get(k).map(|v| v.to_string()).unwrap_or_default()));
        if w.written() > 1 << 16 {
            self.open = (self.out)(w.take());
        }
    }
    pub fn finish(mut self) {
        let rest = self.w.take();
        if self.open && !rest.is_empty() {
            (self.out)(rest);
        }
    }
}

/// The whole ledger of an artifact as CSV (blocking).
pub fn ledger_csv(r: impl Read, out: impl FnMut(String) -> bool) -> Result<u64, String> {
    let mut csv = Csv::new(out);
    let n = wire::ledger::for_each_row(r, |_, row| csv.push(&row)).map_err(|e| e.to_string())?;
    csv.finish();
    Ok(n)
}

/// Files no job refers to any more, removed (the retention rule, docs/runner.md):
/// checkpoint files not named by a job, and temporary uploads, once older than
/// `grace_s`; artifacts no job refers to, once older than `artifact_grace_s`.
pub struct Retention {
    pub checkpoints_removed: u64,
    pub temporaries_removed: u64,
    pub artifacts_removed: Vec<String>,
}

pub fn sweep_files(
    data_dir: &Path,
    live_checkpoints: &std::collections::HashSet<String>,
    live_artifacts: &std::collections::HashSet<String>,
    grace_s: f64,
    artifact_grace_s: f64,
) -> Retention {
    let mut r = Retention { checkpoints_removed: 0, temporaries_removed: 0, artifacts_removed: Vec::new() };
    let age = |e: &std::fs::DirEntry| {
        e.metadata().and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok()).map(|d| d.as_secs_f64())
    };
    if let Ok(dir) = std::fs::read_dir(data_dir.join("checkpoints")) {
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if !live_checkpoints.contains(&name)
                && age(&e).is_some_and(|a| a > grace_s)
                && std::fs::remove_file(e.path()).is_ok()
            {
                r.checkpoints_removed += 1;
            }
        }
    }
    if let Ok(dir) = std::fs::read_dir(data_dir.join("artifacts")) {
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if name.ends_with(".tmp") {
                if age(&e).is_some_and(|a| a > grace_s) && std::fs::remove_file(e.path()).is_ok() {
                    r.temporaries_removed += 1;
                }
            } else if !live_artifacts.contains(name.strip_suffix(".points").unwrap_or(&name))
                && age(&e).is_some_and(|a| a > artifact_grace_s)
                && std::fs::remove_file(e.path()).is_ok()
            {
                r.artifacts_removed.push(name);
            }
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_evenly_strided_rows_within_the_cap_and_always_the_last() {
        for n in [1u64, 2, 3, 16, 17, 33, 100, 1000, 4097, 20_011] {
            let mut t = Thin::new(16);
            for k in 0..n {
                let mut row = Row::new();
                row.insert("step".into(), k.into());
                t.push(k, row);
            }
            let steps: Vec<u64> = t.finish().iter().map(|r| r["step"].as_u64().unwrap()).collect();
            assert!(steps.len() <= 17, "n = {n}: {} rows", steps.len());
            assert_eq!((steps[0], *steps.last().unwrap()), (0, n - 1), "n = {n}: {steps:?}");
            let body = &steps[..steps.len() - 1];
            let gaps: std::collections::BTreeSet<u64> = body.windows(2).map(|w| w[1] - w[0]).collect();
            assert!(gaps.len() <= 1, "n = {n}: evenly strided {steps:?}");
            if n > 32 {
                assert!(steps.len() >= 8, "n = {n}: at least half the cap kept: {steps:?}");
            }
        }
    }

    #[test]
    fn points_of_an_upload_and_of_a_stored_ledger_live_beside_them() {
        let dir = Path::new("/data/artifacts");
        assert_eq!(points_beside(&dir.join("upload-ab.tmp")), dir.join("upload-ab.points.tmp"));
        assert_eq!(points_beside(&dir.join("0123abcd")), dir.join("0123abcd.points"));
    }
}
