#!/usr/bin/env bash
# The slow validations that the default `cargo test` leaves out (marked #[ignore] with
# the reason): the 3 φ × 3 v CPE map against the paper's findings (kernel/tests/slow_map.rs,
# about a minute), static compaction over its φ range (about 4 minutes) and on the GPU in
# every mode (about 17 minutes on lavapipe; kernel/tests/aggregates.rs). Release build.
#
#   scripts/slow-validations.sh            # all of them
#   scripts/slow-validations.sh slow_map   # only the tests whose name contains a filter
#
# Schedule it (e.g. nightly with cron: `0 3 * * * cd /path/to/bouncemap &&
# scripts/slow-validations.sh >> slow.log 2>&1`); it exits non-zero when one fails.
set -euo pipefail
cd "$(dirname "$0")/.."
exec cargo test --release -p kernel --test slow_map --test aggregates -- --ignored "$@"
