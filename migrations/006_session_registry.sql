-- The streaming sessions of every API process on this database, so that any process can list them all.
-- Each process upserts its live sessions (at most once a second each) and touches their heartbeat_at
-- periodically; a row whose heartbeat_at is older than VNPS_SESSION_LEASE_S belongs to a process that
-- stopped and is listed as closed. Times are seconds since the epoch.
CREATE TABLE stream_sessions (
    id             TEXT PRIMARY KEY,
    region_id      TEXT NOT NULL,
    instance       TEXT NOT NULL,   -- the API process that owns the stream (host:pid:random)
    state          TEXT NOT NULL,
    frames         INTEGER NOT NULL DEFAULT 0,
    heading_deg    REAL,
    uncertainty_m  REAL,
    last_fix       TEXT,            -- JSON: t, lat, lon, state, confidence
    opened_at      REAL NOT NULL,
    heartbeat_at   REAL NOT NULL,
    closed_at      REAL
);
CREATE INDEX stream_sessions_instance ON stream_sessions(instance, closed_at);
CREATE INDEX stream_sessions_opened ON stream_sessions(opened_at);
