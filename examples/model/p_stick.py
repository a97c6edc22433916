#!/usr/bin/env python3
"""P(outcome | phi, v) from a bouncemap collision model (docs/model.md).

    python3 p_stick.py MODEL.json PHI V [PHI V ...] [--outcome sticking] [--outside error]
        [--size-index K]

Loads the model with pandas, builds the probability table over (phi, v) for impact
parameter index 0 and size pair K (`size_pairs_um[K]`, default 0: a model of one size
has only that one; examples/dustpy interpolates between sizes), and interpolates bilinearly in phi and log v, as
`wire::model::CollisionModel::probability` does. PHI is a fraction of 1 and V is in
the model's velocity unit (`units.velocity`: m/s, or cm/s in a model exported with
`--units cgs`). A point outside the computed grid is never answered silently: `--outside error`
(the default) stops naming the axis and the grid's range, `nan` answers NaN, `clamp`
takes the nearest edge. Prints a JSON list, one number per (PHI, V) pair (null where
a corner cell has no decided orientation). The probabilities
are over each cell's decided orientations (`n`); its undecided and inaccurate ones are
counted beside them and are in no probability (version 3).
"""
import json
import pathlib
import sys

import numpy as np

# The package's model check (python/bouncemap; `pip install ./python` installs it).
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "python"))
from bouncemap.model import check  # noqa: E402


def load(path):
    try:
        with open(path) as f:
            model = json.load(f)
    except (OSError, ValueError) as e:
        raise SystemExit(f"{path}: {e}")
    try:
        check(model)
    except ValueError as e:
        raise SystemExit(f"{path}: {e}")
    return model


def table(model, outcome, size=0):
    """The probability of `outcome` per (phi index, v index) of size pair `size`, NaN
    where none is decided."""
    # Here, not at the top: `check` serves readers without pandas (the DustPy example's).
    import pandas as pd
    rows = [
        {"phi_index": c["phi_index"], "v_index": c["v_index"],
         # A decided cell that never came out `outcome` lists it with p 0; one that
         # does not list it at all has no number for it.
         "p": c["probabilities"][outcome]["p"] if c["probabilities"] and outcome in c["probabilities"] else np.nan}
        for c in model["cells"] if c["b_index"] == 0 and c.get("size_index", 0) == size
    ]
    df = pd.DataFrame(rows)
    grid = df.pivot(index="phi_index", columns="v_index", values="p")
    return grid.reindex(index=range(len(model["filling_factors"])),
                        columns=range(len(model["velocities"]))).to_numpy()


def bracket(grid, x):
    n = len(grid)
    if n == 1 or x <= grid[0]:
        return 0, 0, 0.0
    if x >= grid[-1]:
        return n - 1, n - 1, 0.0
    k = int(np.searchsorted(grid, x, side="right") - 1)
    k = min(max(k, 0), n - 2)
    return k, k + 1, (x - grid[k]) / (grid[k + 1] - grid[k])


OUTSIDE = ("clamp", "nan", "error")


def outside_grid(model, phi, v):
    """The first axis on which (phi, v) lies outside the computed grid, as a message."""
    unit = model["units"]["velocity"]
    for axis, value, grid in (("phi", phi, model["filling_factors"]), (f"v ({unit})", v, model["velocities"])):
        lo, hi = min(grid), max(grid)
        slack = 1e-12 * max(abs(lo), abs(hi))
        if lo - slack <= value <= hi + slack:
            continue
        hint = ""
        if axis == "phi" and 1 < value <= 100:
            hint = " (phi is a fraction of 1: was it given in per cent?)"
        elif axis != "phi" and unit == "m/s" and lo <= value / 100 <= hi:
            hint = " (v is in m/s: was it given in cm/s?)"
        elif axis != "phi" and unit == "cm/s" and lo <= value * 100 <= hi:
            hint = " (v is in cm/s: was it given in m/s?)"
        return f"{axis} = {value} is outside the computed grid [{lo}, {hi}]{hint}"
    return None


def probability(model, p, phi, v, outside="error"):
    why = outside_grid(model, phi, v)
    if why and outside == "error":
        raise SystemExit(f"{why}; the model says nothing there (--outside clamp or nan to answer anyway)")
    if why and outside == "nan":
        return float("nan")
    phis = np.asarray(model["filling_factors"], dtype=float)
    logv = np.log(np.asarray(model["velocities"], dtype=float))
    i0, i1, s = bracket(phis, phi)
    j0, j1, t = bracket(logv, np.log(v))
    corners = [p[i0, j0], p[i0, j1], p[i1, j0], p[i1, j1]]
    if any(np.isnan(c) for c in corners):
        return None
    return float((1 - s) * ((1 - t) * p[i0, j0] + t * p[i0, j1]) + s * ((1 - t) * p[i1, j0] + t * p[i1, j1]))


def option(argv, name, default):
    if name not in argv:
        return argv, default
    k = argv.index(name)
    if k + 1 >= len(argv):
        raise SystemExit(f"{name} needs a value")
    return argv[:k] + argv[k + 2:], argv[k + 1]


def main(argv):
    argv, outcome = option(argv, "--outcome", "sticking")
    argv, outside = option(argv, "--outside", "error")
    argv, size = option(argv, "--size-index", "0")
    if outside not in OUTSIDE:
        raise SystemExit(f"--outside {outside!r}: must be one of {', '.join(OUTSIDE)}")
    if len(argv) < 2:
        raise SystemExit(__doc__)
    model = load(argv[1])
    pairs = model.get("size_pairs_um") or [[None, None]]
    if not size.isdigit() or int(size) >= len(pairs):
        raise SystemExit(f"--size-index {size!r}: must lie in [0, {len(pairs) - 1}] (size_pairs_um: {pairs})")
    outcomes = sorted({o for c in model["cells"] for o in (c["probabilities"] or {})})
    if outcome not in outcomes:
        raise SystemExit(f"--outcome {outcome!r}: not an outcome of this model; it has {', '.join(outcomes)}")
    try:
        pts = [float(x) for x in argv[2:]]
    except ValueError as e:
        raise SystemExit(f"PHI V pairs must be numbers: {e}")
    if not pts or len(pts) % 2:
        raise SystemExit(__doc__)
    p = table(model, outcome, int(size))
    print(json.dumps([probability(model, p, pts[k], pts[k + 1], outside) for k in range(0, len(pts), 2)]))


if __name__ == "__main__":
    main(sys.argv)
