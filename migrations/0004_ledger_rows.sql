-- Version 4 (issue 28): a ledger artifact's row count, counted once when it is
-- validated at upload, so a read never trusts a result's declared count (a result with
-- ledger_rows 0 made every `?points=` read count the whole artifact again).
ALTER TABLE artifacts ADD COLUMN rows INTEGER;
