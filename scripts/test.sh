#!/usr/bin/env bash
# Every test on a fresh machine: installs what the tests need (once; each installer
# returns at once when its part is there), then the Rust tests and the Python
# package's. Debian/Ubuntu, as root or with sudo for the packages:
#
#   scripts/install-test-deps.sh   chromium + chromium-driver (the page's browser test),
#                                  mesa-vulkan-drivers + libvulkan1 (lavapipe: the GPU
#                                  tests on the CPU), fonts-dejavu-core (PNG/PDF maps),
#                                  python3-ase, -pandas, -jsonschema (read-backs, the API
#                                  check), slurm-wlm + munge (the Slurm test)
#   scripts/install-dustpy.sh      DustPy built with gfortran into target/dustpy-venv
#                                  (a few minutes, once)
#   scripts/install-api-client.sh  openapi-python-client into target/api-client-venv
#
# then `cargo test --workspace` and scripts/test-python.sh. On this project's 2-core
# machine a fresh clone takes about 50 minutes (installs ~5, build ~10, tests ~35).
# A developer whose machine has the parts runs `cargo test` alone.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-test-deps.sh
scripts/install-dustpy.sh
scripts/install-api-client.sh
cargo test --workspace "$@"
# The Python package (python/): pip-installed into a fresh venv, then pytest.
scripts/test-python.sh
