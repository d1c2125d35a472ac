-- The change log: one row per automaton submitted (or queued again), finished or deleted,
-- written in the same transaction as the change. Every process polls it (`seq` greater than the
-- last it saw) to drop what it caches of a deleted automaton and to wake its workers; rows older
-- than an hour are pruned.

CREATE TABLE changes (
    seq           INTEGER PRIMARY KEY AUTOINCREMENT,
    automaton_id  TEXT NOT NULL,
    kind          TEXT NOT NULL CHECK (kind IN ('submitted', 'finished', 'deleted')),
    at            INTEGER NOT NULL
);
