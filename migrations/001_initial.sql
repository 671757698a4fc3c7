-- Regions, their grid cells and vectors, the job queue and API keys.

CREATE TABLE regions (
    id            TEXT PRIMARY KEY,
    name          TEXT NOT NULL,
    state         TEXT NOT NULL CHECK (state IN ('pending', 'ingesting', 'ready', 'failed')),
    error         TEXT,
    crs           TEXT,
    west          REAL, south REAL, east REAL, north REAL,
    gsd_m         REAL,
    cell_size_m   REAL,
    stride_m      REAL,
    cells         INTEGER NOT NULL DEFAULT 0,
    generation    INTEGER NOT NULL DEFAULT 0,   -- the generation readers see; 0 = none yet
    raster_path   TEXT,
    params        TEXT NOT NULL DEFAULT '{}',  -- JSON: requested gsd/cell/stride/altitudes
    created_at    TEXT NOT NULL,
    updated_at    TEXT NOT NULL
);

-- One row per grid cell of one generation of a region. The vector lives in cell_vectors
-- under the same id.
CREATE TABLE cells (
    id          INTEGER PRIMARY KEY,
    region_id   TEXT NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation  INTEGER NOT NULL,
    cell_row    INTEGER NOT NULL,
    cell_col    INTEGER NOT NULL,
    x           REAL NOT NULL,   -- centre in the region's working CRS (metres)
    y           REAL NOT NULL,
    lat         REAL NOT NULL,   -- centre in WGS84
    lon         REAL NOT NULL,
    norm        REAL NOT NULL,   -- magnitude of the encoder vector before PCA
    UNIQUE (region_id, generation, cell_row, cell_col)
);

-- Per-region, per-generation PCA (mean and components as float32 blobs).
CREATE TABLE region_pca (
    region_id   TEXT NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation  INTEGER NOT NULL,
    input_dim   INTEGER NOT NULL,
    output_dim  INTEGER NOT NULL,
    mean        BLOB NOT NULL,
    components  BLOB NOT NULL,
    explained   REAL NOT NULL,
    PRIMARY KEY (region_id, generation)
);

CREATE VIRTUAL TABLE cell_vectors USING vec0(
    cell_id    INTEGER PRIMARY KEY,
    part       TEXT PARTITION KEY,        -- '<region_id>/<generation>'
    embedding  FLOAT[128] distance_metric=cosine,
    cell_row   INTEGER,
    cell_col   INTEGER
);

CREATE TABLE jobs (
    id            TEXT PRIMARY KEY,
    kind          TEXT NOT NULL,
    region_id     TEXT REFERENCES regions(id) ON DELETE CASCADE,
    state         TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed')),
    progress      REAL NOT NULL DEFAULT 0,
    message       TEXT,
    error         TEXT,
    attempts      INTEGER NOT NULL DEFAULT 0,
    worker_id     TEXT,
    heartbeat_at  REAL,
    params        TEXT NOT NULL DEFAULT '{}',
    created_at    TEXT NOT NULL,
    updated_at    TEXT NOT NULL
);
CREATE INDEX jobs_state ON jobs(state, created_at);

CREATE TABLE api_keys (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL,
    role        TEXT NOT NULL CHECK (role IN ('operator', 'station')),
    key_hash    TEXT NOT NULL UNIQUE,
    created_at  TEXT NOT NULL,
    revoked_at  TEXT
);
