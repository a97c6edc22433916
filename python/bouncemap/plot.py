"""A map from a collision model or a sweep's results CSV with matplotlib: P(outcome)
over φ × v for one size pair, the cells as the sweep ran them (no interpolation), NaN
where no collision is decided; marginal cells (a stability probe decided otherwise)
marked."""
import csv
import json

import numpy as np

from .model import FATES, OUTCOMES, check


def table(model, outcome="sticking", size_index=0, rule="gamma"):
    """P(`outcome`) per (φ index, v index) of one size pair at impact parameter index 0:
    by the γ rule's `probabilities` or (`rule="fate"`) each body's `fates`. NaN where
    a cell has no decided collision (or records no fate)."""
    key = {"gamma": "probabilities", "fate": "fates"}.get(rule)
    if key is None:
        raise ValueError(f"rule={rule!r}: must be 'gamma' or 'fate'")
    names = OUTCOMES if rule == "gamma" else FATES
    if outcome not in names:
        raise ValueError(f"outcome={outcome!r}: by the {rule} rule one of {', '.join(names)}")
    pairs = model.get("size_pairs_um") or [None]
    if not isinstance(size_index, int) or not 0 <= size_index < len(pairs):
        raise ValueError(f"size_index={size_index!r}: must lie in [0, {len(pairs) - 1}]")
    p = np.full((len(model["filling_factors"]), len(model["velocities"])), np.nan)
    for c in model["cells"]:
        if c["b_index"] != 0 or c.get("size_index", 0) != size_index:
            continue
        shares = c.get(key) or {}
        if shares:
            p[c["phi_index"], c["v_index"]] = shares[outcome]["p"] if outcome in shares else 0.0
    return p


def results_table(path, outcome="sticking", size_index=0, rule="gamma"):
    """From a sweep's results CSV (`/api/v1/sweeps/{id}/results.csv`): its φ and v values
    (sorted, as run: an adaptive sweep's cells at their own), P(`outcome`) per (φ, v)
    over the decided collisions at impact parameter index 0 (by the γ rule's `outcome`
    column or each body's `fate`), and which cells are marginal."""
    names = {"gamma": OUTCOMES, "fate": FATES}.get(rule)
    if names is None:
        raise ValueError(f"rule={rule!r}: must be 'gamma' or 'fate'")
    if outcome not in names:
        raise ValueError(f"outcome={outcome!r}: by the {rule} rule one of {', '.join(names)}")
    column = "outcome" if rule == "gamma" else "fate"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    need = ("filling_factor", "velocity_m_s", "b_index", "state", column)
    if not rows or any(k not in rows[0] for k in need):
        raise ValueError(f"{path}: not a bouncemap results CSV with columns {', '.join(need)}")
    cells = {}
    for k, r in enumerate(rows, start=2):
        if r["b_index"] != "0" or int(r.get("size_index") or 0) != size_index:
            continue
        try:
            at = (float(r["filling_factor"]), float(r["velocity_m_s"]))
        except ValueError:
            raise ValueError(f"{path} line {k}: filling_factor and velocity_m_s must be numbers") from None
        hits, n, marginal = cells.get(at, (0, 0, False))
        marginal = marginal or r.get("marginal") == "true"
        if r["state"] == "succeeded" and r[column] in names:
            hits, n = hits + (r[column] == outcome), n + 1
        cells[at] = (hits, n, marginal)
    if not cells:
        raise ValueError(f"{path}: no collisions of size pair {size_index} at impact parameter index 0")
    phis = np.array(sorted({a[0] for a in cells}))
    vs = np.array(sorted({a[1] for a in cells}))
    p = np.full((len(phis), len(vs)), np.nan)
    marg = np.zeros(p.shape, dtype=bool)
    for (phi, v), (hits, n, m) in cells.items():
        i, j = np.searchsorted(phis, phi), np.searchsorted(vs, v)
        if n:
            p[i, j] = hits / n
        marg[i, j] = m
    return phis, vs, p, marg


def plot_results(path, outcome="sticking", size_index=0, rule="gamma", ax=None):
    """Draw P(`outcome`) from a sweep's results CSV as `plot_map` draws a model's.
    Returns the axes."""
    phis, vs, p, marg = results_table(path, outcome, size_index, rule)
    return _draw(ax, phis, vs, p, marg, "outer", "m/s", f"P({outcome}) by the {rule} rule", outcome)


def plot_map(model, outcome="sticking", size_index=0, rule="gamma", ax=None):
    """Draw P(`outcome`) of `model` (a dict or a model.json path) on `ax` (a new figure's
    by default): φ linear, v on a log axis, each cell over the edges between the sweep's
    values, marginal cells marked. Returns the axes."""
    if not isinstance(model, dict):
        with open(model) as f:
            model = json.load(f)
    check(model)
    p = table(model, outcome, size_index, rule)
    marg = np.zeros(p.shape, dtype=bool)
    for c in model["cells"]:
        if c["b_index"] == 0 and c.get("size_index", 0) == size_index and c.get("marginal"):
            marg[c["phi_index"], c["v_index"]] = True
    pair = (model.get("size_pairs_um") or [None])[size_index]
    where = f", {pair[0]:g} on {pair[1]:g} µm" if pair else ""
    return _draw(ax, np.asarray(model["filling_factors"], dtype=float), np.asarray(model["velocities"], dtype=float),
                 p, marg, model.get("filling_factor_definition", "outer"), model["units"]["velocity"],
                 f"P({outcome}) by the {rule} rule{where}", outcome)


def _draw(ax, phis, vs, p, marg, definition, v_unit, title, outcome):
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4))
    mesh = ax.pcolormesh(edges(phis), np.exp(edges(np.log(vs))), p.T, vmin=0, vmax=1, cmap="viridis")
    if marg.any():
        i, j = np.nonzero(marg)
        ax.scatter(phis[i], vs[j], marker="D", s=18, c="black", edgecolors="white", linewidths=0.6,
                   label="marginal (a probe at a smaller step decided otherwise)")
        ax.legend(loc="lower right", fontsize="small")
    ax.set_yscale("log")
    ax.set_xlabel(f"filling factor φ ({definition})")
    ax.set_ylabel(f"v ({v_unit})")
    ax.set_title(title)
    ax.figure.colorbar(mesh, ax=ax, label=f"P({outcome})")
    return ax


def edges(c):
    """Cell edges around sorted centres: midpoints, the ends mirrored (as the SVG map)."""
    c = np.asarray(c, dtype=float)
    if len(c) == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = (c[1:] + c[:-1]) / 2
    return np.concatenate([[c[0] - (c[1] - c[0]) / 2], mid, [c[-1] + (c[-1] - c[-2]) / 2]])
