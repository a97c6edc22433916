"""The boundaries a model's `prescriptions` fit (docs/model.md): each fitted boundary's
v* at the sizes run, with the bracket the sweep's grid gives it (boundaries.csv), and
the power law v* = v1 (D / 1 um)^alpha through them, on log axes.

    python3 examples/model/plot_fit.py MODEL.json BOUNDARIES.csv OUT.png
"""
import csv
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def main(model_path, boundaries_path, out):
    model = json.load(open(model_path))
    rows = list(csv.DictReader(open(boundaries_path)))
    pairs = model["size_pairs_um"]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for k, p in enumerate(model.get("prescriptions") or []):
        d = np.array(p["diameters_um"])
        # The bracket of each size's boundary: boundaries.csv's rows of this column and
        # boundary, in size order (the CSV lists them per size pair).
        mine = [r for r in rows if int(r["phi_index"]) == p["phi_index"] and r["from"] == p["from"]
                and r["to"] == p["to"]]
        lo = np.array([float(r["v_low_m_s"]) for r in mine])
        hi = np.array([float(r["v_high_m_s"]) for r in mine])
        v = np.array(p["v_star"])
        colour = f"C{k}"
        ax.errorbar(d, v, yerr=[v - lo, hi - v], fmt="o", color=colour, capsize=3,
                    label=f"φ {p['filling_factor']:g}: v* run (bracket: the grid)")
        dd = np.geomspace(d.min() / 1.2, d.max() * 1.2, 50)
        ax.plot(dd, p["v_at_1um"] * dd ** p["exponent"], "-", color=colour,
                label=f"fit v* ∝ D^{p['exponent']:.2f} ± {p['exponent_sd']:.2f}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("diameter D (µm), equal pairs")
    ax.set_ylabel(f"v* ({model['units']['velocity']}), {rows[0]['from']} → {rows[0]['to']}")
    ax.set_xticks([p[0] for p in pairs])
    ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.get_yaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.get_yaxis().set_minor_formatter(matplotlib.ticker.ScalarFormatter())
    ax.set_title("The boundary against size, and its power-law fit", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130)


if __name__ == "__main__":
    if len(sys.argv) != 4:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
