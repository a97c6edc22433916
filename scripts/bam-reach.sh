#!/usr/bin/env bash
# BAM's reach (BENCHMARKS.md, "BAM's reach"; wire::limits::bam_reach): for each
# migration, φ definition, diameter and seed, the range of φ the generator's search can
# reach on its probe, which `generate bam --filling-factor 0.99` answers as it refuses
# the target. One line each: migration definition diameter seed lowest highest.
#   scripts/bam-reach.sh [BINARY] > reach.txt   (BINARY: target/release/bouncemap)
set -euo pipefail
B=${1:-target/release/bouncemap}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
for m in shortest random center; do
  for def in outer centres gyration; do
    for d in 4 6 10 20 30; do
      for s in 1 2 3 4 5; do
        range=$("$B" generate bam --diameter-um "$d" --filling-factor 0.99 --filling-factor-definition "$def" \
          --migration "$m" --seed "$s" --out "$out/x.agg" 2>&1 | grep -o 'allowed \[[0-9.]*, [0-9.]*\]' | tr -d 'allowed[],' || true)
        echo "$m $def $d $s $range"
      done
    done
  done
done
