-- Reuse and resumption (docs/contract.md, "Reuse and resumption").
--
-- `solves`: every finished level-set solve of any synthesis, under the SHA-256 of everything it
-- depends on (the compiled dynamics, the control box after the reserve, the grid, the solver
-- settings, the bytes of its starting values and target). A later synthesis, of the same
-- automaton or another, that needs the same solve reads it from here.
CREATE TABLE solves (
    key         TEXT PRIMARY KEY NOT NULL,
    -- Grid points of the values.
    points      INTEGER NOT NULL,
    -- SHA-256 (hex) of the raw little-endian float32 values, C order.
    checksum    TEXT NOT NULL,
    -- The solver's report (levelset::SolveReport as JSON).
    report      TEXT NOT NULL,
    -- The raw values, zlib-compressed.
    data        BLOB NOT NULL,
    created_at  INTEGER NOT NULL
);

-- Which automata use which solves. Deleting an automaton deletes its rows here (cascade), and
-- the deletion's transaction then frees every solve no automaton uses any more.
CREATE TABLE solve_uses (
    automaton_id  TEXT NOT NULL REFERENCES automata (id) ON DELETE CASCADE,
    key           TEXT NOT NULL REFERENCES solves (key) ON DELETE CASCADE,
    PRIMARY KEY (automaton_id, key)
);

CREATE INDEX solve_uses_key ON solve_uses (key);

-- The latest checkpoint of a solve that has not finished: its whole state after a time step
-- (levelset::Checkpoint's encoding, zlib-compressed), so that a job resumed after a crash or a
-- restart continues from it. Dropped when the solve finishes; deleted with its automaton.
CREATE TABLE checkpoints (
    key           TEXT PRIMARY KEY NOT NULL,
    automaton_id  TEXT NOT NULL REFERENCES automata (id) ON DELETE CASCADE,
    step          INTEGER NOT NULL,
    time          REAL NOT NULL,
    checksum      TEXT NOT NULL,
    raw_bytes     INTEGER NOT NULL,
    data          BLOB NOT NULL,
    written_at    INTEGER NOT NULL
);

CREATE INDEX checkpoints_automaton ON checkpoints (automaton_id);
