-- Version 7 (issue 37): a submit may carry an Idempotency-Key; a retry with the same
-- key (after an answer lost in a crash or a timeout) gets the sweep it created, with the
-- answer it was given then, instead of a duplicate sweep.
ALTER TABLE sweeps ADD COLUMN idempotency_key TEXT;
ALTER TABLE sweeps ADD COLUMN created_answer TEXT;
CREATE UNIQUE INDEX sweeps_idempotency_key ON sweeps (idempotency_key) WHERE idempotency_key IS NOT NULL;
