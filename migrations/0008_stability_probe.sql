-- Version 8 (issue 38): stability probes. A probe is a collision job that re-runs
-- another of its sweep (`probe_of`, that job's id) from the same initial state at a
-- perturbed step; it lies in the same cell (same indices) as its original.
ALTER TABLE jobs ADD COLUMN probe_of INTEGER REFERENCES jobs(id);
CREATE INDEX jobs_probe_of ON jobs (probe_of) WHERE probe_of IS NOT NULL;
