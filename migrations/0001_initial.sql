-- The hycbf store: specs, their synthesis jobs, the grids a synthesis computes and its report.
-- Times are milliseconds since the Unix epoch (UTC). Foreign keys cascade, so deleting an
-- automaton deletes its job, grids and report.

CREATE TABLE automata (
    -- The content id: a hash of the canonical spec (SpecDoc::content_id).
    id          TEXT PRIMARY KEY NOT NULL,
    name        TEXT NOT NULL,
    -- The spec JSON with every default filled in (serde's serialisation of the validated SpecDoc).
    spec        TEXT NOT NULL,
    created_at  INTEGER NOT NULL
);

CREATE INDEX automata_newest ON automata (created_at DESC);

-- One synthesis job per automaton; a re-POST after a failure re-queues the same row.
CREATE TABLE jobs (
    id                 TEXT PRIMARY KEY NOT NULL,
    automaton_id       TEXT NOT NULL UNIQUE REFERENCES automata (id) ON DELETE CASCADE,
    status             TEXT NOT NULL
                       CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    progress_fraction  REAL NOT NULL DEFAULT 0,
    progress_stage     TEXT,
    progress_step      INTEGER,
    progress_residual  REAL,
    error              TEXT,
    -- How many times a worker has started this job.
    attempts           INTEGER NOT NULL DEFAULT 0,
    -- Set by DELETE /v1/jobs/{id}; the worker that runs the job polls it with its heartbeat.
    cancel_requested   INTEGER NOT NULL DEFAULT 0,
    created_at         INTEGER NOT NULL,
    -- Position in the queue: the time the job was (last) queued.
    queued_at          INTEGER NOT NULL,
    started_at         INTEGER,
    finished_at        INTEGER,
    heartbeat_at       INTEGER
);

CREATE INDEX jobs_queue ON jobs (status, queued_at);

CREATE TABLE grids (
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
    raw_bytes     INTEGER NOT NULL,
    -- The raw values, zlib-compressed.
    data          BLOB NOT NULL
);

CREATE UNIQUE INDEX grids_key ON grids (automaton_id, mode, COALESCE(to_mode, ''), kind);

CREATE TABLE reports (
    automaton_id  TEXT PRIMARY KEY NOT NULL REFERENCES automata (id) ON DELETE CASCADE,
    -- The SynthesisReport as JSON.
    report        TEXT NOT NULL,
    created_at    INTEGER NOT NULL
);
