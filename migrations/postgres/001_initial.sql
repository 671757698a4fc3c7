-- The PostgreSQL schema: the SQLite one of migrations/001-004 with pgvector vectors in the cells table.
-- Numbers are double precision (SQLite's REAL), times ISO-8601 text, JSON fields text, as the SQLite store
-- keeps them, so both backends hand out the same records. A later schema change comes as a migration here
-- and one in migrations/ for SQLite.

CREATE EXTENSION IF NOT EXISTS vector;

CREATE TABLE regions (
    id                  text PRIMARY KEY,
    seq                 bigint GENERATED ALWAYS AS IDENTITY,  -- insertion order (SQLite's rowid)
    name                text NOT NULL,
    state               text NOT NULL CHECK (state IN ('pending', 'ingesting', 'ready', 'failed')),
    error               text,
    crs                 text,
    west                double precision,
    south               double precision,
    east                double precision,
    north               double precision,
    gsd_m               double precision,
    cell_size_m         double precision,
    stride_m            double precision,
    cells               integer NOT NULL DEFAULT 0,
    generation          integer NOT NULL DEFAULT 0,   -- the generation readers see; 0 = none yet
    raster_path         text,
    params              text NOT NULL DEFAULT '{}',   -- JSON: requested gsd/cell/stride/altitudes
    created_at          text NOT NULL,
    updated_at          text NOT NULL,
    model_dir           text,
    model_version       text,
    ground_elevation_m  double precision
);

-- One row per grid cell of one generation of a region, with its stored (PCA-compressed) vector. The table
-- is partitioned by region: create_region attaches `cells_<region id>`, delete_region drops it. A large
-- generation (one with IVF centroids) gets a partial HNSW index on its partition when it is published.
CREATE SEQUENCE cells_id_seq AS bigint;
CREATE TABLE cells (
    id          bigint NOT NULL DEFAULT nextval('cells_id_seq'),
    region_id   text NOT NULL,
    generation  integer NOT NULL,
    cell_row    integer NOT NULL,
    cell_col    integer NOT NULL,
    x           double precision NOT NULL,   -- centre in the region's working CRS (metres)
    y           double precision NOT NULL,
    lat         double precision NOT NULL,   -- centre in WGS84
    lon         double precision NOT NULL,
    norm        double precision NOT NULL,   -- magnitude of the encoder vector before PCA
    embedding   vector(128) NOT NULL,
    PRIMARY KEY (region_id, id),
    UNIQUE (region_id, generation, cell_row, cell_col)
) PARTITION BY LIST (region_id);

CREATE TABLE region_pca (
    region_id   text NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation  integer NOT NULL,
    input_dim   integer NOT NULL,
    output_dim  integer NOT NULL,
    mean        bytea NOT NULL,   -- float32
    components  bytea NOT NULL,   -- output_dim x input_dim float32
    explained   double precision NOT NULL,
    PRIMARY KEY (region_id, generation)
);

-- The inverted-file centroids the worker computes for a large generation. Their presence marks the
-- generation as large; this backend searches it through HNSW rather than by probing lists.
CREATE TABLE region_ivf (
    region_id   text NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation  integer NOT NULL,
    lists       integer NOT NULL,
    centroids   bytea NOT NULL,   -- lists x 128 float32, unit-normalised
    PRIMARY KEY (region_id, generation)
);

CREATE TABLE jobs (
    id            text PRIMARY KEY,
    seq           bigint GENERATED ALWAYS AS IDENTITY,
    kind          text NOT NULL,
    region_id     text REFERENCES regions(id) ON DELETE CASCADE,
    state         text NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed')),
    progress      double precision NOT NULL DEFAULT 0,
    message       text,
    error         text,
    attempts      integer NOT NULL DEFAULT 0,
    worker_id     text,
    heartbeat_at  double precision,   -- seconds since the epoch
    params        text NOT NULL DEFAULT '{}',
    result        text,
    created_at    text NOT NULL,
    updated_at    text NOT NULL
);
CREATE INDEX jobs_state ON jobs(state, created_at, seq);
CREATE INDEX jobs_region ON jobs(region_id);

CREATE TABLE api_keys (
    id          text PRIMARY KEY,
    name        text NOT NULL,
    role        text NOT NULL CHECK (role IN ('operator', 'station')),
    key_hash    text NOT NULL UNIQUE,
    created_at  text NOT NULL,
    revoked_at  text
);
