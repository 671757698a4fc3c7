-- Per-region adaptation: a published generation may come with its own encoder pair (the directory
-- of an adapted model; NULL = the service's default models), and a finished job may leave a result
-- (JSON: the adaptation's validation figures).
ALTER TABLE regions ADD COLUMN model_dir TEXT;
ALTER TABLE jobs ADD COLUMN result TEXT;
