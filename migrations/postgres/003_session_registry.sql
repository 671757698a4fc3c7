-- The streaming sessions of every API process on this database (migrations/006 for SQLite): each process
-- upserts its live sessions and touches their heartbeat_at; a row older than VNPS_SESSION_LEASE_S is listed
-- as closed. Times are seconds since the epoch.
CREATE TABLE stream_sessions (
    id             text PRIMARY KEY,
    region_id      text NOT NULL,
    instance       text NOT NULL,
    state          text NOT NULL,
    frames         integer NOT NULL DEFAULT 0,
    heading_deg    double precision,
    uncertainty_m  double precision,
    last_fix       text,
    opened_at      double precision NOT NULL,
    heartbeat_at   double precision NOT NULL,
    closed_at      double precision
);
CREATE INDEX stream_sessions_instance ON stream_sessions(instance, closed_at);
CREATE INDEX stream_sessions_opened ON stream_sessions(opened_at);
