#!/usr/bin/env bash
# What the tests need beyond Rust, from Debian's packages: headless Chromium and its
# WebDriver for the page's browser test, a font for PNG maps, Python's ASE, numpy and
# pandas (export read-backs, the model example), and Mesa's lavapipe
# Vulkan driver (a CPU implementation of Vulkan) so the GPU backend runs for real in CI. Idempotent; run as
# root (or with sudo) on Debian or Ubuntu. .ci/run calls it.
set -euo pipefail
need=()
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need+=(chromium-driver)
[ -e /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || need+=(fonts-dejavu-core)
ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || need+=(mesa-vulkan-drivers)
# ASE reads the extended-XYZ exports back in tests/cli.rs; numpy and pandas run the
# model export's Python example (docs/).
/usr/bin/python3 -c "import ase, numpy, pandas" >/dev/null 2>&1 || need+=(python3-ase python3-pandas)
# jsonschema checks the coordinator's answers against its own API description
# (scripts/check-api-responses.py, tests/runner.rs), as a generated client would read them.
/usr/bin/python3 -c "import jsonschema" >/dev/null 2>&1 || need+=(python3-jsonschema)
[ -e /usr/lib/x86_64-linux-gnu/libvulkan.so.1 ] || ldconfig -p 2>/dev/null | grep -q libvulkan.so.1 || need+=(libvulkan1)
# A one-node Slurm for `bouncemap slurm`'s test (tests/slurm.rs starts it with
# scripts/slurm-local.sh).
command -v slurmctld >/dev/null 2>&1 && command -v sbatch >/dev/null 2>&1 || need+=(slurm-wlm)
command -v munged >/dev/null 2>&1 || need+=(munge)
if [ ${#need[@]} -eq 0 ]; then
    exit 0
fi
echo "installing ${need[*]}" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
