-- The localizability map: per cell of a generation, the predicted 95 % error radius of a frame over it
-- and the probability of a unique, correct lock; per generation, the reference altitude and HFOV the
-- prediction is for and the predictor's version.
CREATE TABLE cell_localizability (
    region_id          TEXT NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation         INTEGER NOT NULL,
    cell_row           INTEGER NOT NULL,
    cell_col           INTEGER NOT NULL,
    predicted_error_m  REAL NOT NULL,
    p_unique           REAL NOT NULL,
    PRIMARY KEY (region_id, generation, cell_row, cell_col)
);

CREATE TABLE region_localizability (
    region_id    TEXT NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation   INTEGER NOT NULL,
    altitude_m   REAL NOT NULL,
    hfov_deg     REAL NOT NULL,
    model        TEXT NOT NULL,
    PRIMARY KEY (region_id, generation)
);
