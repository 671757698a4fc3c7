-- The localizability map: per cell of a generation, the predicted 95 % error radius of a frame over it
-- and the probability of a unique, correct lock; per generation, the reference altitude and HFOV the
-- prediction is for and the predictor's version.
CREATE TABLE cell_localizability (
    region_id          text NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation         integer NOT NULL,
    cell_row           integer NOT NULL,
    cell_col           integer NOT NULL,
    predicted_error_m  double precision NOT NULL,
    p_unique           double precision NOT NULL,
    PRIMARY KEY (region_id, generation, cell_row, cell_col)
);

CREATE TABLE region_localizability (
    region_id    text NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation   integer NOT NULL,
    altitude_m   double precision NOT NULL,
    hfov_deg     double precision NOT NULL,
    model        text NOT NULL,
    PRIMARY KEY (region_id, generation)
);
