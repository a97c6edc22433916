-- bouncemap coordinator schema, version 1. Never edit once landed: add a migration.
-- Times are Unix seconds (REAL).

CREATE TABLE sweeps (
    id          INTEGER PRIMARY KEY,
    name        TEXT    NOT NULL,
    spec        TEXT    NOT NULL,          -- the submitted sweep spec (JSON)
    grid        TEXT    NOT NULL,          -- φ, v, b values and the orientation count (JSON)
    priority    INTEGER NOT NULL,
    created_at  REAL    NOT NULL,
    cancelled   INTEGER NOT NULL DEFAULT 0
);

-- state: waiting (dependencies) | queued | leased | succeeded | failed (retry after
-- not_before) | dead | cancelled
CREATE TABLE jobs (
    id                INTEGER PRIMARY KEY,
    kind              TEXT    NOT NULL,    -- aggregate | collision | noop
    sample_key        TEXT    UNIQUE,      -- aggregate jobs: the canonical recipe
    spec              TEXT    NOT NULL,    -- wire::JobSpec (JSON), artifact hashes filled in at queue time
    state             TEXT    NOT NULL,
    priority          INTEGER NOT NULL,
    backend           TEXT    NOT NULL,    -- any | cpu | gpu
    precision         TEXT    NOT NULL,    -- f64 | mixed | f32
    sweep_id          INTEGER REFERENCES sweeps(id),   -- collision jobs: their sweep
    phi_index         INTEGER,
    v_index           INTEGER,
    orientation_index INTEGER,
    b_index           INTEGER,
    attempts          INTEGER NOT NULL DEFAULT 0,
    max_attempts      INTEGER NOT NULL,
    not_before        REAL    NOT NULL DEFAULT 0,
    lease_token       TEXT,
    lease_worker      TEXT,
    lease_expires_at  REAL,
    cancel_requested  INTEGER NOT NULL DEFAULT 0,
    progress          TEXT,                -- last heartbeat's wire::Progress (JSON)
    checkpoint        TEXT,                -- file name under the data dir's checkpoints/
    checkpoint_step   INTEGER,
    artifact          TEXT,                -- aggregate jobs: SHA-256 of the result
    result            TEXT,                -- wire::JobResult (JSON)
    gamma             REAL,
    gamma2            REAL,
    outcome           TEXT,
    error             TEXT,
    created_at        REAL    NOT NULL,
    updated_at        REAL    NOT NULL
);
CREATE INDEX jobs_claim ON jobs (state, priority DESC, id);
CREATE INDEX jobs_sweep ON jobs (sweep_id);
CREATE INDEX jobs_lease ON jobs (state, lease_expires_at);

-- Which jobs a job waits for (a collision waits for its two aggregates).
CREATE TABLE job_deps (
    job_id  INTEGER NOT NULL REFERENCES jobs(id),
    dep_id  INTEGER NOT NULL REFERENCES jobs(id),
    PRIMARY KEY (job_id, dep_id)
);
CREATE INDEX job_deps_dep ON job_deps (dep_id);

-- Which jobs belong to a sweep (aggregate jobs may be shared by several sweeps).
CREATE TABLE sweep_jobs (
    sweep_id INTEGER NOT NULL REFERENCES sweeps(id),
    job_id   INTEGER NOT NULL REFERENCES jobs(id),
    PRIMARY KEY (sweep_id, job_id)
);
CREATE INDEX sweep_jobs_job ON sweep_jobs (job_id);

-- Every attempt at a job: who, when, how it ended.
CREATE TABLE attempts (
    id          INTEGER PRIMARY KEY,
    job_id      INTEGER NOT NULL REFERENCES jobs(id),
    number      INTEGER NOT NULL,
    worker      TEXT    NOT NULL,
    token       TEXT    NOT NULL UNIQUE,
    started_at  REAL    NOT NULL,
    ended_at    REAL,
    outcome     TEXT,                      -- succeeded | failed | expired | released | cancelled
    error       TEXT,
    resumed_from_step INTEGER
);
CREATE INDEX attempts_job ON attempts (job_id);

-- Content-addressed files (aggregates), stored once under the data dir's artifacts/.
CREATE TABLE artifacts (
    hash        TEXT PRIMARY KEY,
    bytes       INTEGER NOT NULL,
    created_at  REAL    NOT NULL
);
