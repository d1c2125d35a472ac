-- Crash safety: one row per committed synthesis result, written in the same transaction as the
-- result and the job's `succeeded` status. The result write is fenced (it commits only while the
-- job is `running` under the writer's attempt), so a job has at most one row here; the table
-- makes that observable instead of assumed. No unique key on purpose: a second row would be a
-- bug to be seen, not a constraint error that hides it.

CREATE TABLE completions (
    job_id        TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    automaton_id  TEXT NOT NULL,
    -- The job's `attempts` at the claim whose result was committed.
    attempt       INTEGER NOT NULL,
    -- The process id of the writer.
    pid           INTEGER NOT NULL,
    -- The number of grids written with the result.
    grids         INTEGER NOT NULL,
    completed_at  INTEGER NOT NULL
);

CREATE INDEX completions_job ON completions (job_id);
