"""A map from a collision model with matplotlib: P(outcome) over φ × v for one size
pair, the cells as the sweep ran them (no interpolation), NaN where no collision is
decided."""
import json

import numpy as np

from .model import FATES, check

OUTCOMES = ("sticking", "bouncing", "fragmentation")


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


def plot_map(model, outcome="sticking", size_index=0, rule="gamma", ax=None):
    """Draw P(`outcome`) of `model` (a dict or a model.json path) on `ax` (a new figure's
    by default): φ linear, v on a log axis, each cell over the edges between the sweep's
    values. Returns the axes."""
    import matplotlib.pyplot as plt

    if not isinstance(model, dict):
        with open(model) as f:
            model = json.load(f)
    check(model)
    p = table(model, outcome, size_index, rule)
    phis = np.asarray(model["filling_factors"], dtype=float)
    vs = np.asarray(model["velocities"], dtype=float)
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4))
    mesh = ax.pcolormesh(edges(phis), np.exp(edges(np.log(vs))), p.T, vmin=0, vmax=1, cmap="viridis")
    ax.set_yscale("log")
    ax.set_xlabel(f"filling factor φ ({model.get('filling_factor_definition', 'outer')})")
    ax.set_ylabel(f"v ({model['units']['velocity']})")
    pair = (model.get("size_pairs_um") or [None])[size_index]
    where = f", {pair[0]:g} on {pair[1]:g} µm" if pair else ""
    ax.set_title(f"P({outcome}) by the {rule} rule{where}")
    ax.figure.colorbar(mesh, ax=ax, label=f"P({outcome})")
    return ax


def edges(c):
    """Cell edges around sorted centres: midpoints, the ends mirrored (as the SVG map)."""
    c = np.asarray(c, dtype=float)
    if len(c) == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = (c[1:] + c[:-1]) / 2
    return np.concatenate([[c[0] - (c[1] - c[0]) / 2], mid, [c[-1] + (c[-1] - c[-2]) / 2]])
