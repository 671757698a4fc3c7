-- Inverted-file index of large regions: k-means centroids of the stored vectors. Cells of such a
-- region are stored in one cell_vectors partition per centroid ('<region>/<generation>/<list>'), so a
-- search scans only the lists nearest to the query instead of the whole region.
CREATE TABLE region_ivf (
    region_id   TEXT NOT NULL REFERENCES regions(id) ON DELETE CASCADE,
    generation  INTEGER NOT NULL,
    lists       INTEGER NOT NULL,
    centroids   BLOB NOT NULL,   -- lists x VECTOR_DIM float32, unit-normalised
    PRIMARY KEY (region_id, generation)
);
