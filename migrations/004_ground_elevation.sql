-- A region may know the elevation of its ground above mean sea level (metres): fixes then carry an
-- altitude above mean sea level (height above ground + this). NULL = unknown.
ALTER TABLE regions ADD COLUMN ground_elevation_m REAL;
