#!/usr/bin/env python3
"""A short disk evolution with DustPy's own collision probabilities beside the same disk
with a bouncemap model's (issue 30), and a figure of the size distributions.

    python3 compare.py MODEL.json --out dustpy.png [--years 300] [--fill PHI]

Three runs of one small disk (DustPy's defaults but for a narrow radius range and a
coarse mass grid, so that they take minutes): DustPy's default (its fragmentation-velocity
step, p.stick = 1 − p.frag); the model where it has data and DustPy's step elsewhere
(`size_outside="dustpy"`); and the model's nearest sizes everywhere (`"clamp"`). All
three at the same filling factor (`sim.dust.fill`, the model's median φ unless given), so
that only the probabilities differ. φ and v outside the model's grid are clamped to its
edges in the model runs (said in the summary: how many pairs each policy touched).

Prints a JSON summary: the pairs inside the model's sizes, the share of pairs where the
model leaves room for bouncing (p.stick + p.frag < 1), DustPy's probabilities against
the model's at grid points, the largest relative mass error of DustPy's own mass
conservation check, and the dust mass before and after each run. Writes the figure: the
dust surface density per size at one radius after the runs, with the model's sizes
marked.
"""
import contextlib
import io
import json
import re
import sys

import numpy as np

import bouncemap_dustpy as bm


def mass_check(sim):
    """DustPy's own mass conservation check of its collision kernels: the largest
    relative error it prints."""
    out = io.StringIO()
    verbosity, sim.verbosity = sim.verbosity, 1
    with contextlib.redirect_stdout(out):
        sim.checkmassconservation()
    sim.verbosity = verbosity
    errors = [float(x) for x in re.findall(r"max\. rel\. error:\s*(?:\x1b\[[0-9;]*m)?\s*([0-9.eE+-]+)", out.getvalue())]
    return max(errors) if errors else None


def run(sim, years):
    from dustpy import constants as c

    before = float((sim.dust.Sigma * sim.grid.A[:, None]).sum())
    sim.t.snapshots = np.array([years * c.year])
    sim.run()
    after = float((sim.dust.Sigma * sim.grid.A[:, None]).sum())
    return before, after


def main(argv):
    argv, out = bm.option(argv, "--out", "dustpy.png")
    argv, years = bm.option(argv, "--years", "300")
    argv, fill = bm.option(argv, "--fill", None)
    if len(argv) != 2:
        raise SystemExit(__doc__)
    model = bm.Model.load(argv[1])
    phi = float(fill) if fill is not None else float(np.median(model.phis))
    years = float(years)
    runs, summary = {}, {"fill": phi, "years": years}
    for name, policy in (("DustPy default", None), ("model, DustPy elsewhere", "dustpy"),
                         ("model's nearest sizes everywhere", "clamp")):
        sim = bm.small_disk(phi, 6, (5, 10), 4, 1e-2)
        if policy is not None:
            bm.install(sim, model, outside="clamp", size_outside=policy)
            sim.update()
        stick, frag = np.asarray(sim.dust.p.stick)[1:-1], np.asarray(sim.dust.p.frag)[1:-1]
        entry = {"mean_p_stick": float(stick.mean()), "mean_p_frag": float(frag.mean()),
                 "pairs_with_bouncing": int(((stick + frag) < 1 - 1e-9).sum()), "pairs": int(stick.size)}
        if policy is not None:
            # DustPy now holds the model's numbers: at the model's sizes (and, clamped,
            # everywhere), pair for pair at the pairs' own v.
            a = np.asarray(sim.dust.a)[1:-1]
            v = np.asarray(sim.dust.v.rel.tot)[1:-1]
            want_s, want_f, inside = model.probabilities(a[:, :, None], a[:, None, :], phi, v, "clamp", "clamp")
            where = inside if policy == "dustpy" else np.ones_like(inside)
            entry["pairs_inside_model_sizes"] = int(inside.sum())
            entry["max_diff_from_model"] = float(max(np.max(np.abs(np.where(where, stick - want_s, 0.0))),
                                                     np.max(np.abs(np.where(where, frag - want_f, 0.0)))))
            entry["pairs_model_bounces"] = int((where & ((want_s + want_f) < 1 - 1e-9)).sum())
        entry["mass_check_max_rel_error"] = mass_check(sim)
        before, after = run(sim, years)
        entry["dust_mass_before_g"], entry["dust_mass_after_g"] = before, after
        entry["finite"] = bool(np.isfinite(sim.dust.Sigma).all())
        summary[name] = entry
        runs[name] = (np.asarray(sim.dust.a).copy(), np.asarray(sim.dust.Sigma).copy(), np.asarray(sim.grid.r).copy())
    figure(runs, model, out, years, phi)
    summary["figure"] = out
    print(json.dumps(summary, indent=1))


def figure(runs, model, out, years, phi):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dustpy import constants as c

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=150)
    styles = {"DustPy default": ("#1b9e77", "-"), "model, DustPy elsewhere": ("#7570b3", "--"),
              "model's nearest sizes everywhere": ("#d95f02", ":")}
    for name, (a, sigma, r) in runs.items():
        k = len(r) // 2
        colour, line = styles[name]
        ax.loglog(a[k] * 1e4, np.maximum(sigma[k], 1e-30), line, color=colour, lw=2, label=name)
    lo, hi = model.pairs_um.min() / 2, model.pairs_um.max() / 2
    ax.axvspan(lo, hi, color="0.85", zorder=0, label=f"model's sizes ({lo:g}–{hi:g} µm radius)")
    r_mid = next(iter(runs.values()))[2][len(next(iter(runs.values()))[2]) // 2] / c.au
    ax.set_xlabel("particle radius a (µm)")
    ax.set_ylabel("dust surface density per mass bin (g cm⁻²)")
    ax.set_title(f"after {years:g} yr at {r_mid:.1f} au, φ = {phi:g}", fontsize=10)
    sigmas = np.concatenate([s[len(r) // 2] for _, s, r in runs.values()])
    top = sigmas.max()
    ax.set_ylim(top * 1e-6, top * 3)
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(out)


if __name__ == "__main__":
    main(sys.argv)
