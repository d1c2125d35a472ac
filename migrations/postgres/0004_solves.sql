-- Reuse and resumption: the same tables as migrations/0004_solves.sql, with PostgreSQL's types.

CREATE TABLE solves (
    key         TEXT PRIMARY KEY NOT NULL,
    points      BIGINT NOT NULL,
    -- SHA-256 (hex) of the raw little-endian float32 values, C order.
    checksum    TEXT NOT NULL,
    -- The solver's report (levelset::SolveReport as JSON).
    report      TEXT NOT NULL,
    -- The raw values, zlib-compressed (already compressed: kept out of TOAST compression).
    data        BYTEA NOT NULL,
    created_at  BIGINT NOT NULL
);

ALTER TABLE solves ALTER COLUMN data SET STORAGE EXTERNAL;

CREATE TABLE solve_uses (
    automaton_id  TEXT NOT NULL REFERENCES automata (id) ON DELETE CASCADE,
    key           TEXT NOT NULL REFERENCES solves (key) ON DELETE CASCADE,
    PRIMARY KEY (automaton_id, key)
);

CREATE INDEX solve_uses_key ON solve_uses (key);

CREATE TABLE checkpoints (
    key           TEXT PRIMARY KEY NOT NULL,
    automaton_id  TEXT NOT NULL REFERENCES automata (id) ON DELETE CASCADE,
    step          BIGINT NOT NULL,
    time          DOUBLE PRECISION NOT NULL,
    checksum      TEXT NOT NULL,
    raw_bytes     BIGINT NOT NULL,
    data          BYTEA NOT NULL,
    written_at    BIGINT NOT NULL
);

ALTER TABLE checkpoints ALTER COLUMN data SET STORAGE EXTERNAL;

CREATE INDEX checkpoints_automaton ON checkpoints (automaton_id);
