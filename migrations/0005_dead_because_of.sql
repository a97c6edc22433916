-- Version 5 (issue 29): why a job is dead when it is dead for a dependency: that job's
-- id, as data. Reviving the dependents of an aggregate that succeeds after all matched
-- the error text with LIKE.
ALTER TABLE jobs ADD COLUMN dead_because_of INTEGER REFERENCES jobs(id);
UPDATE jobs SET dead_because_of = CAST(substr(error, 16, instr(substr(error, 16), ' ') - 1) AS INTEGER)
 WHERE state = 'dead' AND error LIKE 'dependency job % is dead%';
