-- Per-region adaptation: a published generation may come with its own encoder pair (the directory
-- of an adapted model; NULL = the service's default models), records the version of the pair its
-- vectors were made with, and a finished job may leave a result (JSON: the adaptation's figures).
ALTER TABLE regions ADD COLUMN model_dir TEXT;
ALTER TABLE regions ADD COLUMN model_version TEXT;
ALTER TABLE jobs ADD COLUMN result TEXT;
