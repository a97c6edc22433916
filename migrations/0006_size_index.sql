-- Version 6 (issue 30): sizes as an axis. A collision's size pair (projectile, target
-- diameters) is `size_index` into its sweep's `size_pairs` (grid JSON); 0 for every
-- collision of a sweep of one size, as all of them before.
ALTER TABLE jobs ADD COLUMN size_index INTEGER NOT NULL DEFAULT 0;
