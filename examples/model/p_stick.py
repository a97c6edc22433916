#!/usr/bin/env python3
"""P(outcome | phi, v) from a bouncemap collision model (docs/model.md).

    python3 p_stick.py MODEL.json PHI V [PHI V ...] [--outcome sticking]

Loads the model with pandas, builds the probability table over (phi, v) for impact
parameter index 0, and interpolates bilinearly in phi and log v (clamped to the grid),
as `wire::model::CollisionModel::probability` does. Prints a JSON list, one number per
(PHI, V) pair (null where a corner cell has no decided orientation). The probabilities
are over each cell's decided orientations (`n`); its undecided and inaccurate ones are
counted beside them and are in no probability (version 2).
"""
import json
import sys

import numpy as np
import pandas as pd


def load(path):
    with open(path) as f:
        model = json.load(f)
    if model.get("format") != "bouncemap-collision-model" or model.get("version") != 2:
        raise SystemExit(f"{path}: not a version-2 bouncemap collision model")
    return model


def table(model, outcome):
    """The probability of `outcome` per (phi index, v index), NaN where none is decided."""
    rows = [
        {"phi_index": c["phi_index"], "v_index": c["v_index"],
         "p": c["probabilities"][outcome]["p"] if c["probabilities"] else np.nan}
        for c in model["cells"] if c["b_index"] == 0
    ]
    df = pd.DataFrame(rows)
    grid = df.pivot(index="phi_index", columns="v_index", values="p")
    return grid.reindex(index=range(len(model["filling_factors"])),
                        columns=range(len(model["velocities_m_s"]))).to_numpy()


def bracket(grid, x):
    n = len(grid)
    if n == 1 or x <= grid[0]:
        return 0, 0, 0.0
    if x >= grid[-1]:
        return n - 1, n - 1, 0.0
    k = int(np.searchsorted(grid, x, side="right") - 1)
    k = min(max(k, 0), n - 2)
    return k, k + 1, (x - grid[k]) / (grid[k + 1] - grid[k])


def probability(model, p, phi, v):
    phis = np.asarray(model["filling_factors"], dtype=float)
    logv = np.log(np.asarray(model["velocities_m_s"], dtype=float))
    i0, i1, s = bracket(phis, phi)
    j0, j1, t = bracket(logv, np.log(v))
    corners = [p[i0, j0], p[i0, j1], p[i1, j0], p[i1, j1]]
    if any(np.isnan(c) for c in corners):
        return None
    return float((1 - s) * ((1 - t) * p[i0, j0] + t * p[i0, j1]) + s * ((1 - t) * p[i1, j0] + t * p[i1, j1]))


def main(argv):
    outcome = "sticking"
    if "--outcome" in argv:
        k = argv.index("--outcome")
        outcome = argv[k + 1]
        argv = argv[:k] + argv[k + 2:]
    model = load(argv[1])
    pts = [float(x) for x in argv[2:]]
    if not pts or len(pts) % 2:
        raise SystemExit(__doc__)
    p = table(model, outcome)
    print(json.dumps([probability(model, p, pts[k], pts[k + 1]) for k in range(0, len(pts), 2)]))


if __name__ == "__main__":
    main(sys.argv)
