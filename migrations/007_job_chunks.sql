-- Chunk leases of an ingestion job: its cells split into contiguous ranges that several workers encode in
-- parallel (one job, several leases). A chunk is claimed, heartbeated and reclaimed like a job; done_cells
-- (the cells of the chunk already encoded and on disk) lets a reclaim resume where its worker died. The
-- worker that finishes the last chunk takes the job over and publishes its generation.
CREATE TABLE job_chunks (
    job_id        TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    idx           INTEGER NOT NULL,
    start_cell    INTEGER NOT NULL,
    stop_cell     INTEGER NOT NULL,
    state         TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed')),
    done_cells    INTEGER NOT NULL DEFAULT 0,
    attempts      INTEGER NOT NULL DEFAULT 0,
    worker_id     TEXT,
    heartbeat_at  REAL,
    PRIMARY KEY (job_id, idx)
);
CREATE INDEX job_chunks_state ON job_chunks(state, job_id);
