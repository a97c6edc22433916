#!/usr/bin/env python3
"""Read an extended-XYZ file of `bouncemap export` with ASE (as OVITO and ASE users
do) and print what it found as JSON: per frame, the atom count, the per-atom arrays
and the info keys, the fragment and origin ids, the positions' bounding box (µm, from
ASE's Å), the monomer mass (kg, from ASE's masses) and the largest speed (m/s) from
ASE's get_velocities() and from the velo column (OVITO's, Å/fs).
tests/cli.rs runs it (Debian's python3-ase, installed by scripts/install-test-deps.sh)."""
import json
import sys

import ase.io
from ase import units

frames = ase.io.read(sys.argv[1], index=":", format="extxyz")
out = []
for a in frames:
    pos = a.get_positions()
    out.append({
        "atoms": len(a),
        "arrays": sorted(a.arrays.keys()),
        "info": {k: (v if isinstance(v, (int, float, str)) else str(v)) for k, v in a.info.items()},
        "fragments": sorted(set(int(f) for f in a.arrays["fragment"])),
        "origin": [int(o) for o in a.arrays["origin"]] if "origin" in a.arrays else None,
        "velocity_max": float(abs(a.arrays["velo"]).max()) if "velo" in a.arrays else None,
        "speed_max_m_s": float((a.get_velocities() ** 2).sum(axis=1).max() ** 0.5 / (units.m / units.s)),
        "velo_speed_max_m_s": float((a.arrays["velo"] ** 2).sum(axis=1).max() ** 0.5 * 1e5),
        "mass_kg": float(a.get_masses()[0] * units._amu),
        "box_um": [float(pos.min() / 1e4), float(pos.max() / 1e4)],
    })
json.dump(out, sys.stdout)
