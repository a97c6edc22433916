//! Stored files: uploaded and staged artifacts, where a ledger is, and retention.

use super::*;

/// Store an uploaded artifact (already validated, named by its hash).
pub async fn put_artifact(
    state: &AppState,
    kind: crate::files::ArtifactKind,
    file: &crate::files::Received,
) -> Result<(), sqlx::Error> {
    let mut conn = state.db.acquire().await?;
    store_artifact(state, &mut conn, kind, file).await
}

/// Move a received file into `artifacts/` under its hash (unless it is there) and
/// record it: the one way an artifact is stored.
pub(super) async fn store_artifact(
    state: &AppState,
    conn: &mut sqlx::SqliteConnection,
    kind: crate::files::ArtifactKind,
    file: &crate::files::Received,
) -> Result<(), sqlx::Error> {
    let path = state.cfg.data_dir.join("artifacts").join(&file.sha256);
    if !path.exists() {
        std::fs::rename(&file.path, &path).map_err(sqlx::Error::Io)?;
    }
    // A long ledger's page points, made while it was validated, go with it.
    let points = crate::files::points_beside(&file.path);
    if points.exists() {
        let beside = crate::files::points_beside(&path);
        if beside.exists() {
            let _ = std::fs::remove_file(&points);
        } else {
            std::fs::rename(&points, &beside).map_err(sqlx::Error::Io)?;
        }
    }
    sqlx::query("INSERT OR IGNORE INTO artifacts (hash, bytes, created_at, kind, rows) VALUES (?, ?, ?, ?, ?)")
        .bind(&file.sha256)
        .bind(file.bytes as i64)
        .bind(now())
        .bind(kind.name())
        .bind(file.rows.map(|r| r as i64))
        .execute(conn)
        .await?;
    Ok(())
}

/// An artifact the coordinator made itself (an inline ledger moved out of a result),
/// written beside under a temporary name; `complete` stores it only if it records the
/// result, so a refused report leaves the database as it was.
pub async fn stage_artifact(
    state: &AppState,
    bytes: Vec<u8>,
    rows: Option<u64>,
) -> Result<crate::files::Received, sqlx::Error> {
    use sha2::Digest;
    let hash = format!("{:x}", sha2::Sha256::digest(&bytes));
    let tmp = state.cfg.data_dir.join("artifacts").join(format!("{hash}.{}.tmp", uuid::Uuid::new_v4().simple()));
    let n = bytes.len() as u64;
    let t = tmp.clone();
    tokio::task::spawn_blocking(move || std::fs::write(&t, &bytes))
        .await
        .map_err(|e| sqlx::Error::Io(std::io::Error::other(e)))?
        .map_err(sqlx::Error::Io)?;
    Ok(crate::files::Received { path: tmp, sha256: hash, bytes: n, rows })
}

/// The bytes the stored artifacts take together (the quota's measure).
pub async fn artifact_bytes(pool: &SqlitePool) -> Result<u64, sqlx::Error> {
    let n: Option<i64> = sqlx::query_scalar("SELECT SUM(bytes) FROM artifacts").fetch_one(pool).await?;
    Ok(n.unwrap_or(0).max(0) as u64)
}

/// Where a finished collision's ledger is.
pub enum LedgerSource {
    Artifact {
        hash: String,
        rows: Option<u64>,
    },
    /// A result stored by an older coordinator, with its ledger inline.
    Inline(Vec<serde_json::Map<String, Value>>),
}

pub async fn ledger_source(pool: &SqlitePool, id: i64) -> Result<Option<LedgerSource>, sqlx::Error> {
    let row: Option<(Option<String>, Option<i64>, Option<String>)> = sqlx::query_as(
        "SELECT ledger_artifact,
                COALESCE((SELECT rows FROM artifacts WHERE hash = ledger_artifact), json_extract(result, '$.ledger_rows')),
                CASE WHEN ledger_artifact IS NULL THEN json_extract(result, '$.ledger') END
         FROM jobs WHERE id = ? AND kind = 'collision' AND state = 'succeeded'",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?;
    Ok(match row {
        Some((Some(hash), rows, _)) => Some(LedgerSource::Artifact { hash, rows: rows.map(|r| r as u64) }),
        Some((None, _, Some(inline))) => serde_json::from_str::<Vec<serde_json::Map<String, Value>>>(&inline)
            .ok()
            .filter(|v| !v.is_empty())
            .map(LedgerSource::Inline),
        _ => None,
    })
}

/// The retention rule (docs/runner.md): checkpoints of cancelled jobs are dropped;
/// files no job names (checkpoints, temporary uploads) go after an hour; artifacts no
/// job refers to go after `artifact_retention_s`.
pub async fn apply_retention(state: &AppState) -> Result<crate::files::Retention, sqlx::Error> {
    sqlx::query("UPDATE jobs SET checkpoint = NULL WHERE state = 'cancelled' AND checkpoint IS NOT NULL")
        .execute(&state.db)
        .await?;
    let ckpts: Vec<(String,)> =
        sqlx::query_as("SELECT checkpoint FROM jobs WHERE checkpoint IS NOT NULL").fetch_all(&state.db).await?;
    let arts: Vec<(String,)> = sqlx::query_as(
        "SELECT artifact FROM jobs WHERE artifact IS NOT NULL
         UNION SELECT ledger_artifact FROM jobs WHERE ledger_artifact IS NOT NULL
         UNION SELECT json_extract(result, '$.frames_artifact') FROM jobs
               WHERE kind = 'collision' AND json_extract(result, '$.frames_artifact') IS NOT NULL",
    )
    .fetch_all(&state.db)
    .await?;
    let live_c = ckpts.into_iter().map(|r| r.0).collect();
    let live_a = arts.into_iter().map(|r| r.0).collect();
    let (dir, grace, orphans) = (state.cfg.data_dir.clone(), state.cfg.artifact_retention_s, state.cfg.orphan_grace_s);
    let r = tokio::task::spawn_blocking(move || crate::files::sweep_files(&dir, &live_c, &live_a, orphans, grace))
        .await
        .map_err(|e| sqlx::Error::Io(std::io::Error::other(e)))?;
    for h in &r.artifacts_removed {
        sqlx::query("DELETE FROM artifacts WHERE hash = ?").bind(h).execute(&state.db).await?;
    }
    Ok(r)
}

/// A finished collision's frames artifact, if it kept frames.
pub async fn frames_artifact(pool: &SqlitePool, id: i64) -> Result<Option<String>, sqlx::Error> {
    let h: Option<Option<String>> = sqlx::query_scalar(
        "SELECT json_extract(result, '$.frames_artifact') FROM jobs WHERE id = ? AND kind = 'collision' AND state = 'succeeded'",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?;
    Ok(h.flatten())
}

pub async fn artifact_exists(pool: &SqlitePool, hash: &str) -> Result<bool, sqlx::Error> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM artifacts WHERE hash = ?").bind(hash).fetch_one(pool).await?;
    Ok(n > 0)
}
