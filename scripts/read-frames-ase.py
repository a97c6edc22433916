#!/usr/bin/env python3
"""Read an extended-XYZ file of `bouncemap export` with ASE (as OVITO and ASE users
do) and print what it found as JSON: per frame, the atom count, the per-atom arrays
and the info keys, the fragment and origin ids, and the positions' bounding box (µm).
tests/cli.rs runs it (Debian's python3-ase, installed by scripts/install-test-deps.sh)."""
import json
import sys

import ase.io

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
        "box_um": [float(pos.min()), float(pos.max())],
    })
json.dump(out, sys.stdout)
