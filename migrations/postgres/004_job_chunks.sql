-- Chunk leases of an ingestion job (migrations/007 for SQLite): contiguous ranges of its cells that several
-- workers encode in parallel, claimed with FOR UPDATE SKIP LOCKED, heartbeated and reclaimed like jobs.
CREATE TABLE job_chunks (
    job_id        text NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    idx           integer NOT NULL,
    start_cell    integer NOT NULL,
    stop_cell     integer NOT NULL,
    state         text NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed')),
    done_cells    integer NOT NULL DEFAULT 0,
    attempts      integer NOT NULL DEFAULT 0,
    worker_id     text,
    heartbeat_at  double precision,
    PRIMARY KEY (job_id, idx)
);
CREATE INDEX job_chunks_state ON job_chunks(state, job_id);
