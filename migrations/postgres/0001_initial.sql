-- The hycbf store on PostgreSQL: the same tables, columns and meaning as the SQLite schema in
-- migrations/, with PostgreSQL's types (BIGINT for integers, DOUBLE PRECISION, BYTEA, BOOLEAN).
-- Times are milliseconds since the Unix epoch (UTC), taken from the database server's clock.
-- Foreign keys cascade, so deleting an automaton deletes its job, grids and report. `seq`
-- columns give the insertion order that SQLite's rowid gives.

CREATE TABLE automata (
    -- The content id: a hash of the canonical spec (SpecDoc::content_id).
    id          TEXT PRIMARY KEY NOT NULL,
    seq         BIGSERIAL NOT NULL,
    name        TEXT NOT NULL,
    -- The spec JSON with every default filled in (serde's serialisation of the validated SpecDoc).
    spec        TEXT NOT NULL,
    created_at  BIGINT NOT NULL
);

CREATE INDEX automata_newest ON automata (created_at DESC, seq DESC);

-- One synthesis job per automaton; a re-POST after a failure re-queues the same row.
CREATE TABLE jobs (
    id                 TEXT PRIMARY KEY NOT NULL,
    seq                BIGSERIAL NOT NULL,
    automaton_id       TEXT NOT NULL UNIQUE REFERENCES automata (id) ON DELETE CASCADE,
    status             TEXT NOT NULL
                       CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    progress_fraction  DOUBLE PRECISION NOT NULL DEFAULT 0,
    progress_stage     TEXT,
    progress_step      BIGINT,
    progress_residual  DOUBLE PRECISION,
    error              TEXT,
    -- How many times a worker has started this job; the attempt is the claim's identity.
    attempts           BIGINT NOT NULL DEFAULT 0,
    -- Set by DELETE /v1/jobs/{id}; the worker that runs the job polls it with its heartbeat.
    cancel_requested   BOOLEAN NOT NULL DEFAULT FALSE,
    created_at         BIGINT NOT NULL,
    -- Position in the queue: the time the job was (last) queued.
    queued_at          BIGINT NOT NULL,
    started_at         BIGINT,
    finished_at        BIGINT,
    heartbeat_at       BIGINT
);

CREATE INDEX jobs_queue ON jobs (status, queued_at, seq);

CREATE TABLE grids (
    seq           BIGSERIAL PRIMARY KEY,
    automaton_id  TEXT NOT NULL REFERENCES automata (id) ON DELETE CASCADE,
    mode          TEXT NOT NULL,
    -- The target mode of a transition grid; NULL for a mode grid.
    to_mode       TEXT,
    kind          TEXT NOT NULL,
    -- JSON list of the axis lengths, in the spec's `states` order.
    shape         TEXT NOT NULL,
    -- JSON {"lo": [..], "hi": [..], "periodic": [..]} of the lattice.
    bounds        TEXT NOT NULL,
    -- SHA-256 (hex) of the raw little-endian float32 values, C order.
    checksum      TEXT NOT NULL,
    -- Length of the raw values in bytes (4 per point).
    raw_bytes     BIGINT NOT NULL,
    -- The raw values, zlib-compressed (already compressed: kept out of TOAST compression).
    data          BYTEA NOT NULL
);

ALTER TABLE grids ALTER COLUMN data SET STORAGE EXTERNAL;

CREATE UNIQUE INDEX grids_key ON grids (automaton_id, mode, COALESCE(to_mode, ''), kind);

CREATE TABLE reports (
    automaton_id  TEXT PRIMARY KEY NOT NULL REFERENCES automata (id) ON DELETE CASCADE,
    -- The SynthesisReport as JSON.
    report        TEXT NOT NULL,
    created_at    BIGINT NOT NULL
);

-- Crash safety: one row per committed synthesis result, written in the same transaction as the
-- result and the job's `succeeded` status (see migrations/0002_completions.sql). No unique key on
-- purpose: a second row would be a bug to be seen, not a constraint error that hides it.
CREATE TABLE completions (
    seq           BIGSERIAL PRIMARY KEY,
    job_id        TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    automaton_id  TEXT NOT NULL,
    -- The job's `attempts` at the claim whose result was committed.
    attempt       BIGINT NOT NULL,
    -- The process id of the writer.
    pid           BIGINT NOT NULL,
    -- The number of grids written with the result.
    grids         BIGINT NOT NULL,
    completed_at  BIGINT NOT NULL
);

CREATE INDEX completions_job ON completions (job_id);

-- The change log (see migrations/0003_changes.sql). Rows are inserted under a transaction-level
-- advisory lock held to the commit, so they become visible in `seq` order and a reader that has
-- seen `seq` = n has seen every change before it.
CREATE TABLE changes (
    seq           BIGSERIAL PRIMARY KEY,
    automaton_id  TEXT NOT NULL,
    kind          TEXT NOT NULL CHECK (kind IN ('submitted', 'finished', 'deleted')),
    at            BIGINT NOT NULL
);
