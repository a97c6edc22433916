-- Version 3 (issue 16): adaptive sweeps. A collision's refinement level (0: the coarse
-- grid, and every cell of a fixed grid); its phi_index and v_index are then indices on
-- the sweep's finest grid (the cell's first finest cell).
ALTER TABLE jobs ADD COLUMN level INTEGER NOT NULL DEFAULT 0;
CREATE INDEX jobs_sweep_cell ON jobs (sweep_id, level, phi_index, v_index);
