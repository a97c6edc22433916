#!/usr/bin/env bash
# The Python package's tests (python/, issue 38): a fresh virtual environment, the
# package installed as a user would (`pip install ./python[plot,test]`), then pytest.
#
#   scripts/test-python.sh [VENV]    # default target/python-venv (made anew each run)
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$(realpath -m "${1:-target/python-venv}")"
repo="$PWD"
rm -rf "$venv"
python3 -m venv "$venv"
"$venv/bin/pip" install -q "./python[plot,test]"
# From outside the checkout's python/, so the installed package is the one tested.
cd "$(mktemp -d)"
MPLBACKEND=Agg "$venv/bin/python" -m pytest -q -p no:cacheprovider "$repo/python/tests"
