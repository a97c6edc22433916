#!/usr/bin/env bash
# The peer programs the benchmarks run beside bouncemap, from Debian's packages: LAMMPS
# (`lmp`, `bench kernel`'s peer on examples/peers/lammps_fcc_ball.in). Not needed by the
# tests. Idempotent; run as root (or with sudo) on Debian or Ubuntu.
set -euo pipefail
need=()
command -v lmp >/dev/null 2>&1 || need+=(lammps)
if [ ${#need[@]} -eq 0 ]; then
    exit 0
fi
echo "installing ${need[*]}" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
