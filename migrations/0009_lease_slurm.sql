-- Version 9 (issue 40): the Slurm task a lease's worker runs as (wire::SlurmTask as
-- JSON, NULL for a worker outside Slurm), set with lease_worker at each claim, so
-- `status` and the page show which workers are Slurm tasks.
ALTER TABLE jobs ADD COLUMN lease_slurm TEXT;
