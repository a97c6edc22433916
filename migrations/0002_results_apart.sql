-- Version 2 (issue 13): results keep their scalars; bulky parts (the ledger) are
-- artifacts. Late results, fenced checkpoints, retention.

-- The wall time of a finished collision (the ETA reads it without parsing results).
ALTER TABLE jobs ADD COLUMN wall_time_s REAL;
-- The ledger artifact of a finished collision (SHA-256), kept while the job exists.
ALTER TABLE jobs ADD COLUMN ledger_artifact TEXT;
UPDATE jobs SET wall_time_s = json_extract(result, '$.wall_time_s') WHERE result IS NOT NULL AND kind = 'collision';

-- What an artifact is: `aggregate` (the aggregate file format) or `ledger` (gzip JSON lines).
ALTER TABLE artifacts ADD COLUMN kind TEXT NOT NULL DEFAULT 'aggregate';
