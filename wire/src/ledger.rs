//! The ledger artifact: a collision's energy ledger over time, as gzip-compressed JSON
//! lines (one `LedgerRow` object a line). A 10⁶-step collision records ~10⁴ rows
//! (~5 MB as JSON, ~1 MB compressed); the worker uploads it as a content-addressed
//! artifact beside the result, so results stay small and the coordinator streams the
//! ledger from disk (downsampled for the page, whole as CSV) without holding it.

use flate2::read::GzDecoder;
use flate2::write::GzEncoder;
use std::io::{BufRead, BufReader, Read, Write};

/// Most rows a ledger artifact may hold (a row every 100 steps of 10⁹ steps). A job's
/// own bound is smaller: `CollisionJob::ledger_row_bound` (its step bound over its
/// cadence); a job allowed more steps records less often (`CollisionJob::ledger_cadence`).
pub const MAX_ROWS: u64 = 10_000_000;
/// A ledger row every this many steps: every collision's cadence (the kernel's
/// `collision::DEFAULT_RECORD_EVERY_STEPS` is this), unless its step bound would make
/// more than `MAX_ROWS` rows.
pub const RECORD_EVERY_STEPS: u64 = 100;
/// Longest line: a row of every column at 24 digits is under 1 KB; 4 KiB bounds what a
/// crafted line (one key repeated: `{"e_kin":0,"e_kin":0,…}`) costs to parse (64 KiB
/// lines made 1.6 MB of upload 15.5 CPU-s of validation).
pub const MAX_LINE_BYTES: usize = 4 << 10;

/// The ledger's vocabulary: the columns of `kernel::ledger::LedgerRow` (a kernel test
/// checks they are these), and `energy_error_rel`, which a row may carry. A row with
/// any other key is refused: keys become the CSV's header, so they must be plain names.
pub const COLUMNS: [&str; 19] = [
    "step",
    "time_s",
    "e_kin",
    "e_rot",
    "u_normal",
    "u_roll",
    "u_slide",
    "u_twist",
    "diss_contact",
    "diss_rolling",
    "diss_sliding",
    "diss_twisting",
    "diss_damping",
    "diss_wall",
    "diss_viscous",
    "work_wall",
    "e_total",
    "contacts",
    "energy_error_rel",
];

/// One row of a collision's energy ledger (J; docs/physics.md §8): what the kernel
/// records every `RECORD_EVERY_STEPS` steps and at both ends, the worker uploads and
/// the coordinator serves. Its field names are `COLUMNS` (less `energy_error_rel`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq, utoipa::ToSchema)]
pub struct LedgerRow {
    pub step: u64,
    pub time_s: f64,
    pub e_kin: f64,
    pub e_rot: f64,
    pub u_normal: f64,
    pub u_roll: f64,
    pub u_slide: f64,
    pub u_twist: f64,
    pub diss_contact: f64,
    pub diss_rolling: f64,
    pub diss_sliding: f64,
    pub diss_twisting: f64,
    pub diss_damping: f64,
    pub diss_wall: f64,
    pub diss_viscous: f64,
    /// Work done on the particles by moving walls (external work: subtracted in e_total).
    pub work_wall: f64,
    pub e_total: f64,
    pub contacts: usize,
}

impl LedgerRow {
    /// Translational and rotational kinetic energy.
    pub fn kinetic(&self) -> f64 {
        self.e_kin + self.e_rot
    }
}

/// The artifact bytes of these rows (the worker's upload): the bytes it always wrote,
/// each row's keys in alphabetical order (a JSON object's order, as before the type).
pub fn encode_rows(rows: &[LedgerRow]) -> Vec<u8> {
    gzip_lines(rows.iter().map(|r| std::borrow::Cow::Owned(serde_json::to_value(r).expect("a ledger row serialises"))))
}

/// The artifact bytes of these rows.
pub fn encode(rows: &[serde_json::Value]) -> Vec<u8> {
    gzip_lines(rows.iter().map(std::borrow::Cow::Borrowed))
}

/// Gzip of one JSON line per value, made one row at a time (a 10⁶-row ledger is never
/// held as values all at once).
fn gzip_lines<'a>(rows: impl Iterator<Item = std::borrow::Cow<'a, serde_json::Value>>) -> Vec<u8> {
    let mut gz = GzEncoder::new(Vec::new(), flate2::Compression::default());
    for r in rows {
        serde_json::to_writer(&mut gz, r.as_ref()).expect("a JSON value serialises");
        gz.write_all(b"\n").expect("writing to memory");
    }
    gz.finish().expect("writing to memory")
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LedgerError {
    #[error("ledger artifact: not gzip-compressed JSON lines ({0})")]
    Encoding(String),
    #[error("ledger artifact, row {row}: {message}")]
    Row { row: u64, message: String },
    #[error("ledger artifact: more than {MAX_ROWS} rows")]
    TooManyRows,
}

/// Stream the rows of an artifact, calling `each(index, row)`; checks that every
/// line is a JSON object whose values are numbers (a ledger row), within the limits.
/// Returns the number of rows.
pub fn for_each_row(
    r: impl Read,
    mut each: impl FnMut(u64, serde_json::Map<String, serde_json::Value>),
) -> Result<u64, LedgerError> {
    let mut lines = BufReader::new(GzDecoder::new(r));
    let mut line = Vec::new();
    let mut n = 0u64;
    loop {
        line.clear();
        // Bounded read of one line: a crafted stream without newlines cannot grow it.
        let got = (&mut lines)
            .take(MAX_LINE_BYTES as u64 + 1)
            .read_until(b'\n', &mut line)
            .map_err(|e| LedgerError::Encoding(e.to_string()))?;
        if got == 0 {
            return Ok(n);
        }
        if line.len() > MAX_LINE_BYTES {
            return Err(LedgerError::Row { row: n, message: format!("longer than {MAX_LINE_BYTES} bytes") });
        }
        if n >= MAX_ROWS {
            return Err(LedgerError::TooManyRows);
        }
        let row: serde_json::Map<String, serde_json::Value> =
            serde_json::from_slice(&line).map_err(|e| LedgerError::Row { row: n, message: e.to_string() })?;
        if let Some(k) = row.keys().find(|k| !COLUMNS.contains(&k.as_str())) {
            let shown: String = k.chars().take(40).collect();
            return Err(LedgerError::Row { row: n, message: format!("{shown:?}: not a ledger column (COLUMNS)") });
        }
        if let Some((k, _)) = row.iter().find(|(_, v)| !v.is_number()) {
            return Err(LedgerError::Row { row: n, message: format!("{k}: not a number") });
        }
        each(n, row);
        n += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn rows_round_trip_and_bad_artifacts_are_errors() {
        let rows: Vec<_> =
            (0..500).map(|k| json!({"step": k * 100, "time_s": k as f64 * 3e-8, "e_kin": 1e-15})).collect();
        let bytes = encode(&rows);
        let mut back = Vec::new();
        assert_eq!(for_each_row(&bytes[..], |_, r| back.push(serde_json::Value::Object(r))).unwrap(), 500);
        assert_eq!(back, rows);
        assert!(bytes.len() < serde_json::to_vec(&rows).unwrap().len() / 4, "compressed");
        assert!(for_each_row(&b"plain text"[..], |_, _| {}).is_err());
        assert!(for_each_row(&bytes[..bytes.len() / 2], |_, _| {}).is_err(), "truncated");
        let strings = encode(&[json!({"step": "x"})]);
        assert!(matches!(for_each_row(&strings[..], |_, _| {}), Err(LedgerError::Row { row: 0, .. })));
        // One endless line (a gzip bomb of a single row) stops at the line limit.
        let mut gz = GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(&vec![b' '; 10 << 20]).unwrap();
        let bomb = gz.finish().unwrap();
        assert!(matches!(for_each_row(&bomb[..], |_, _| {}), Err(LedgerError::Row { .. })));
        // Issue 28: keys outside the vocabulary (they became the CSV header as they were:
        // a formula, a comma, a newline) and a line of one key repeated are refused.
        for key in ["=HYPERLINK(\"http://x\")", "a,b", "e\nx", "E_KIN"] {
            let e = for_each_row(&encode(&[json!({ key: 1.0 })])[..], |_, _| {}).unwrap_err();
            assert!(e.to_string().contains("not a ledger column"), "{key}: {e}");
        }
        let repeated = format!("{{{}\"e_kin\":0}}\n", "\"e_kin\":0,".repeat(1000));
        let mut gz = GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(repeated.as_bytes()).unwrap();
        let e = for_each_row(&gz.finish().unwrap()[..], |_, _| {}).unwrap_err();
        assert!(e.to_string().contains("longer than 4096 bytes"), "{e}");
    }

    /// The vocabulary is the row type's fields and `energy_error_rel`; the typed
    /// encoding is the one the validation reads.
    #[test]
    fn the_columns_are_the_row_types_and_typed_rows_validate() {
        let row = LedgerRow {
            step: 1,
            time_s: 0.0,
            e_kin: 1e-15,
            e_rot: 0.0,
            u_normal: 0.0,
            u_roll: 0.0,
            u_slide: 0.0,
            u_twist: 0.0,
            diss_contact: 0.0,
            diss_rolling: 0.0,
            diss_sliding: 0.0,
            diss_twisting: 0.0,
            diss_damping: 0.0,
            diss_wall: 0.0,
            diss_viscous: 0.0,
            work_wall: 0.0,
            e_total: 1e-15,
            contacts: 3,
        };
        let v = serde_json::to_value(&row).unwrap();
        let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        keys.push("energy_error_rel");
        keys.sort_unstable();
        let mut want = COLUMNS.to_vec();
        want.sort_unstable();
        assert_eq!(keys, want);
        let bytes = encode_rows(&[row.clone(), row.clone()]);
        assert_eq!(bytes, encode(&[v.clone(), v]), "the same bytes as the untyped encoding");
        let mut back = Vec::new();
        assert_eq!(for_each_row(&bytes[..], |_, r| back.push(r)).unwrap(), 2);
        assert_eq!(serde_json::from_value::<LedgerRow>(serde_json::Value::Object(back[0].clone())).unwrap(), row);
        assert_eq!(row.kinetic(), 1e-15);
    }

    fn job(max_steps: Option<u64>, extend: Option<f64>) -> crate::CollisionJob {
        let body = json!({"hash": "", "recipe": {"method": "cpe", "diameter_um": 4.0, "seed": 1}});
        let mut j: crate::CollisionJob = serde_json::from_value(json!({
            "projectile": body, "target": body, "velocity_m_s": 1.0, "impact_parameter": 0.0,
            "orientation": "aligned", "orientation_seed": 0, "kernel": {}, "max_time_s": null}))
        .unwrap();
        j.max_steps = max_steps;
        j.extend_undecided = extend;
        j
    }

    /// Issue 28: a job's ledger is bounded by its own step bound over its cadence, not
    /// only by `MAX_ROWS`; a job allowed more than 10⁹ steps records less often so that
    /// its ledger still fits.
    #[test]
    fn a_jobs_ledger_rows_are_bounded_by_its_own_step_bound() {
        // The default bound (10⁸ steps) at a row every 100: 10⁶ rows, the start and stop.
        let d = job(None, None);
        assert_eq!(d.step_bound(), crate::sweep::DEFAULT_MAX_STEPS_PER_COLLISION + 1);
        assert_eq!(d.ledger_cadence(), RECORD_EVERY_STEPS);
        assert_eq!(d.ledger_row_bound(), 1_000_002);
        // A small bound is small: 5,600 steps (a 30 µm cell at 1 m/s) give 58 rows.
        let small = job(Some(5_600), None);
        assert_eq!((small.ledger_cadence(), small.ledger_row_bound()), (100, 58));
        // An undecided cell continues up to 4× its max time: its bound grows with it
        // (a factor outside [1, 4] counts as its nearest end).
        assert_eq!(job(Some(5_600), Some(4.0)).ledger_row_bound(), 226);
        assert_eq!(job(Some(5_600), Some(100.0)).ledger_row_bound(), 226);
        assert_eq!(job(Some(5_600), Some(f64::NAN)).ledger_row_bound(), 58);
        // The largest bound a sweep may ask for keeps its ledger within MAX_ROWS, at a
        // longer cadence; up to 10⁹ steps the cadence is the usual one.
        let most = job(Some(crate::sweep::MAX_STEPS_PER_COLLISION), Some(crate::sweep::MAX_EXTEND_UNDECIDED));
        assert!(most.ledger_cadence() > RECORD_EVERY_STEPS);
        assert!(most.ledger_row_bound() <= MAX_ROWS, "{}", most.ledger_row_bound());
        assert!(most.ledger_row_bound() > MAX_ROWS * 9 / 10, "a long cadence, not a needlessly long one");
        assert_eq!(job(Some(999_999_000), None).ledger_cadence(), RECORD_EVERY_STEPS);
    }
}
