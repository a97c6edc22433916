#!/usr/bin/env bash
# On a machine with an NVIDIA GPU: build, list the adapters, run the GPU parity tests
# on the NVIDIA adapter, then the GPU kernel benchmark at 1e5 and 1e6 monomers in every
# precision mode, the accuracy benchmark, and static compaction of a 30 µm aggregate on
# the GPU (issue 18; at most 2 minutes, its progress kept if it does not finish; SKIP_SC=1
# leaves it out). Budget: under 10 minutes (a clean release build is most of it).
# Results land in $OUT (or ./gpu-check-out) for BENCHMARKS.md.
#
#   scripts/gpu-check.sh [adapter]     # adapter: index, PCI bus or name part; default "nvidia"
#
# A machine that cannot reach crates.io cannot build: prepare the binaries where it
# can and carry them (stripped, they are a few tens of MB):
#   cargo build --release && strip -o gpu-bin/bouncemap target/release/bouncemap \
#     && strip -o gpu-bin/bouncemap-bench target/release/bouncemap-bench  (`bench` runs the one beside it)
#   cargo test --release -p kernel --test gpu --test golden --no-run   # prints the two test binaries
#   cp those to gpu-bin/kernel-gpu-tests and gpu-bin/kernel-golden-tests (strip them too)
# then run with BOUNCEMAP_BIN=gpu-bin/bouncemap GPU_TESTS=gpu-bin (the golden test reads
# $BOUNCEMAP_GOLDEN, by default the repository's kernel/tests/golden).
set -euo pipefail
cd "$(dirname "$0")/.."
ADAPTER="${1:-nvidia}"
OUT="${OUT:-gpu-check-out}"
mkdir -p "$OUT"
start=$(date +%s)
stamp() { echo "[$(( $(date +%s) - start )) s] $*" | tee -a "$OUT/log.txt"; }

nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > "$OUT/nvidia-smi.csv" 2>&1 || true
BIN="${BOUNCEMAP_BIN:-}"
if [ -z "$BIN" ]; then
    stamp "building (release)"
    cargo build --release --quiet 2>&1 | tail -20
    BIN=./target/release/bouncemap
fi
stamp "adapters"
"$BIN" gpus | tee "$OUT/gpus.json"

stamp "parity tests on $ADAPTER"
# The kernel's GPU tests (golden cases in f64, parity, determinism, twins, hard cases).
export BOUNCEMAP_GOLDEN="${BOUNCEMAP_GOLDEN:-$(pwd)/kernel/tests/golden}"
if [ -n "${GPU_TESTS:-}" ]; then
    for t in "$GPU_TESTS"/kernel-gpu-tests "$GPU_TESTS"/kernel-golden-tests; do
        t="$(realpath "$t")"
        (cd kernel && BOUNCEMAP_ADAPTER="$ADAPTER" timeout 240 "$t") 2>&1 \
            | grep -E "^test |test result|panicked|beyond" | tee -a "$OUT/tests.txt" || stamp "$t failed or timed out"
    done
else
    BOUNCEMAP_ADAPTER="$ADAPTER" timeout 240 cargo test --release -p kernel --test gpu --test golden 2>&1 \
        | grep -E "^test |test result|panicked|beyond" | tee "$OUT/tests.txt" || stamp "tests failed or timed out"
fi

stamp "kernel benchmark (1e5, 1e6 monomers, every mode)"
timeout 150 "$BIN" bench kernel --backend gpu --adapter "$ADAPTER" \
    --monomers 100000,1000000 --steps 500 --warmup 50 2>"$OUT/bench-kernel.err" | tee "$OUT/bench-kernel.md" || stamp "kernel bench failed or timed out"

stamp "effects benchmark"
timeout 40 "$BIN" bench effects --backend gpu --adapter "$ADAPTER" --radius-cells 20 \
    --steps 500 2>"$OUT/bench-effects.err" | tee "$OUT/bench-effects.md" || stamp "effects bench failed or timed out"

stamp "accuracy benchmark"
timeout 90 "$BIN" bench accuracy --adapter "$ADAPTER" --out-prefix "$OUT/accuracy" \
    2>"$OUT/bench-accuracy.err" | tee "$OUT/bench-accuracy.md" || stamp "accuracy bench failed or timed out"
if [ -z "${SKIP_SC:-}" ]; then
    stamp "static compaction, 30 µm, φ 0.55, on the GPU (mixed)"
    ( time timeout 120 "$BIN" generate sc --diameter-um 30 --filling-factor 0.55 --backend gpu \
        --adapter "$ADAPTER" --precision mixed --out "$OUT/sc30.agg" ) >"$OUT/sc30.json" 2>"$OUT/sc30.err" \
        || stamp "sc did not finish in 120 s (its last progress: $(tail -c 300 "$OUT/sc30.err" | tr '\r' '\n' | tail -1))"
fi
stamp "done"
