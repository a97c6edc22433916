#!/usr/bin/env bash
# openapi-python-client (PyPI) in a virtual environment, for the test that generates a
# Python client from the coordinator's API description and reads its answers with it
# (tests/runner.rs, issue 31).
#
#   scripts/install-api-client.sh [VENV]    # default target/api-client-venv
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-target/api-client-venv}"
if [ ! -x "$venv/bin/openapi-python-client" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q "openapi-python-client==0.29.1"
fi
"$venv/bin/openapi-python-client" --version
