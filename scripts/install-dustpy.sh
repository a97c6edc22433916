#!/usr/bin/env bash
# DustPy in a virtual environment for the DustPy example's validation
# (examples/dustpy/, tests/cli.rs `dustpy_runs_with_a_bouncemap_model`): DustPy builds
# its Fortran core from source with gfortran (Debian's package) in a few minutes.
#
#   scripts/install-dustpy.sh [VENV]    # default target/dustpy-venv
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-target/dustpy-venv}"
if ! command -v gfortran > /dev/null; then
  sudo=""; [ "$(id -u)" = 0 ] || sudo=sudo
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq
  $sudo apt-get install -y -qq --no-install-recommends gfortran > /dev/null
fi
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import dustpy" 2> /dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q dustpy
fi
"$venv/bin/python" -c "import dustpy; print('dustpy', dustpy.__version__, 'in', '$venv')"
