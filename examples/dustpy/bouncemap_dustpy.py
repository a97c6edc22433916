#!/usr/bin/env python3
"""DustPy's sticking and fragmentation probabilities from a bouncemap collision model.

    import bouncemap_dustpy as bm
    model = bm.Model.load("model.json")                  # version 3, SI or cgs
    bm.install(sim, model, outside="error", size_outside="error")

`install` sets the updaters of `sim.dust.p.stick` and `sim.dust.p.frag` (DustPy's
collision rates are kernel × p.stick and kernel × p.frag; the remainder of the
probability, 1 − p.stick − p.frag, is bouncing: nothing happens). For every radius
cell r and mass pair (i, j) it evaluates the model's P(sticking) and P(fragmentation)
at the pair's relative velocity `sim.dust.v.rel.tot` (cm/s), interpolated bilinearly
in φ and log v as `wire::model::CollisionModel::probability` does, with φ the mean of
the two particles' `sim.dust.fill`.

Nothing outside the computed grid is answered silently. `outside` (φ and v) and
`size_outside` (the particles' radii `sim.dust.a` against the model's aggregate sizes)
are each one of:

- `error` (the default): stop, naming the axis, the grid's range and how many pairs
  lie outside;
- `nan`: NaN there (DustPy cannot integrate NaN: for inspection only);
- `clamp`: the nearest edge of the grid (in size: the nearest computed sizes; for a
  model of equal pairs, an unequal pair at the equal size of the same geometric mean);
- `dustpy` (size only): DustPy's own probabilities (its fragmentation-velocity step)
  outside the model's sizes, the model's inside.

Which probabilities (`rule`): a model whose cells carry each body's fate (issue 38,
docs/collisions.md) is read by fate unless `rule="gamma"` asks for the paper's γ rule.
By fate, `p.stick` is P(sticking) + P(mass_transfer) (the target grows: Güttler et al.
2010's sticking and mass transfer; DustPy has no partial-transfer channel, so a
transfer counts as a merger, which overstates growth by 1 − ε, the accretion efficiency
whose moments the model carries), `p.frag` is P(erosion) + P(fragmentation) (the target
loses mass or shatters: DustPy's fragmentation, which for large mass ratios is its
erosion), and the remainder, P(bouncing), is bouncing. By γ (a model without fates,
or `rule="gamma"`), a projectile that bounces off a target holding more than 60 % of the
pair's mass counts as sticking (the γ rule's reading of an unequal pair).

Every clamp is counted: `Model.clamped` holds, for the last call, how many pairs were
answered at a clamped φ, v or size (the script prints it). φ and v are checked only for
the pairs the model answers: with `size_outside="dustpy"` or `"nan"`, the pairs outside
its sizes are DustPy's or NaN, whatever their velocity.

A model covers the size pairs its sweep ran (`size_pairs_um`): between them P is
interpolated in log size as `CollisionModel::probability_of_sizes` does (bilinear in log
D over a product of projectile and target diameters, linear in log D over equal pairs,
else only at the pairs run, either way round); outside them `size_outside` applies. Run
as a script, it builds a small DustPy
disk, installs the model and integrates a few steps:

    python3 bouncemap_dustpy.py MODEL.json [--outside error|nan|clamp]
        [--size-outside error|nan|clamp|dustpy|fit] [--fill PHI] [--years T]
        [--rule auto|fate|gamma] [--beyond MODEL2.json --snow-line-au R]

(`--beyond` takes a second model, of another material, for the radius cells beyond R au:
an ice model outside the snow line and MODEL.json, silicate, inside it;
`bouncemap.dustpy.install_by_radius`. Two models of one material are refused.)

(`--size-outside fit` answers the pairs outside the model's sizes by its fitted
boundaries v*(φ, D), `prescriptions`, docs/model.md; the summary's `extrapolated` says
for how many pairs and how far beyond the sizes fitted)

and prints a JSON summary (the rule read, the pairs answered at a clamped φ, v or size
at the first update, the share of pairs inside the model's domain, the mean
probabilities set, the dust mass before and after). Without DustPy, `Model.probabilities`
is the evaluator for any code (mcdust-style: per collision pair, vectorised over numpy
arrays); `--bench N` times N evaluations:

    python3 bouncemap_dustpy.py MODEL.json --bench 1000000
"""
import json
import pathlib
import sys

import numpy as np

# The package in python/ (`pip install ./python` installs it; from a checkout it is found here).
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "python"))
from bouncemap.dustpy import install, install_by_radius, small_disk  # noqa: E402
from bouncemap.model import (  # noqa: E402,F401
    FATE_FRAG, FATE_STICK, POLICIES, RULES, SIZE_POLICIES, Model, OutsideModel, bracket)


def option(argv, name, default):
    if name not in argv:
        return argv, default
    k = argv.index(name)
    if k + 1 >= len(argv):
        raise SystemExit(f"{name} needs a value")
    return argv[:k] + argv[k + 2:], argv[k + 1]


def bench(model, n):
    """Seconds per `n` evaluations (best of three) at random points inside the grid, at
    the model's first size pair: the cost of the vectorised evaluator, mcdust-style."""
    import time

    rng = np.random.default_rng(1)
    phi = rng.uniform(model.phis.min(), model.phis.max(), n)
    v = np.exp(rng.uniform(model.logv.min(), model.logv.max(), n))
    a1, a2 = (np.full(n, r) for r in model.pairs_cm[0])
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        model.probabilities(a1, a2, phi, v)
        best = min(best, time.perf_counter() - t)
    return best


def main(argv):
    argv, n_bench = option(argv, "--bench", None)
    if n_bench is not None:
        model = Model.load(argv[1])
        n = int(n_bench)
        print(json.dumps({"evaluations": n, "seconds_best_of_3": bench(model, n), "numpy": np.__version__}))
        return
    argv, outside = option(argv, "--outside", "error")
    argv, size_outside = option(argv, "--size-outside", "error")
    argv, fill = option(argv, "--fill", None)
    argv, years = option(argv, "--years", "1")
    argv, rule = option(argv, "--rule", "auto")
    argv, beyond_file = option(argv, "--beyond", None)
    argv, snow_line = option(argv, "--snow-line-au", None)
    if len(argv) != 2 or (beyond_file is None) != (snow_line is None):
        raise SystemExit(__doc__)
    models = []
    for path in [argv[1]] + ([beyond_file] if beyond_file else []):
        try:
            models.append(Model.load(path, rule))
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(f"{path}: {e}")
    model, beyond = models[0], (models[1] if beyond_file else None)
    from dustpy import constants as c

    # A small disk (a few radius cells, 3 mass bins per decade), so that this runs in
    # seconds; the model does not depend on it.
    phi = float(fill) if fill is not None else float(np.median(model.phis))
    sim = small_disk(phi, 8, (10, 20), 3, 1e-3)
    if beyond is None:
        install(sim, model, outside, size_outside)
    else:
        try:
            install_by_radius(sim, model, beyond, float(snow_line), outside, size_outside)
        except ValueError as e:
            raise SystemExit(f"--beyond {beyond_file}: {e}")
    try:
        sim.update()
    except OutsideModel as e:
        raise SystemExit(f"{argv[1]}: {e}")
    clamped = dict(model.clamped)
    extrapolated = dict(model.extrapolated)
    mass_before = float((sim.dust.Sigma * sim.grid.A[:, None]).sum())
    sim.t.snapshots = np.array([float(years) * c.year])
    sim.run()
    stick, frag = np.asarray(sim.dust.p.stick)[1:-1], np.asarray(sim.dust.p.frag)[1:-1]
    a = np.asarray(sim.dust.a)[1:-1]
    _, _, inside = model.probabilities(a[:, :, None], a[:, None, :], phi, 1.0, "clamp", "clamp")
    materials = {"inside": model.material_name}
    if beyond is not None:
        au = c.au
        materials.update(outside=beyond.material_name, snow_line_au=float(snow_line),
                         radius_cells_beyond=int((np.asarray(sim.grid.r) > float(snow_line) * au).sum()))
    print(json.dumps({
        "fill": phi,
        "materials": materials,
        "rule": model.rule,
        "clamped_pairs": clamped,
        "extrapolated": extrapolated,
        "pairs": int(stick.size),
        "pairs_inside_model_sizes": int(inside.sum()),
        "mean_p_stick": float(stick.mean()),
        "mean_p_frag": float(frag.mean()),
        "mean_p_bounce": float((1 - stick - frag).mean()),
        "dust_mass_before_g": mass_before,
        "dust_mass_after_g": float((sim.dust.Sigma * sim.grid.A[:, None]).sum()),
        "t_years": float(sim.t) / c.year,
        "finite": bool(np.isfinite(sim.dust.Sigma).all()),
    }))


if __name__ == "__main__":
    main(sys.argv)
