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
- `clamp`: the nearest edge of the grid (in size: the model's own size, i.e. every
  particle is treated as the aggregates the sweep ran);
- `dustpy` (size only): DustPy's own probabilities (its fragmentation-velocity step)
  outside the model's sizes, the model's inside.

A model covers the sizes its sweep ran: one projectile and one target diameter today
(equal, or unequal with the sweep's `aggregate.target`; bouncemap does not yet sweep
sizes as an axis), so a pair is inside in size only where its two radii are that pair's
(either way round) within 1e-6. Run as a script, it builds a small DustPy
disk, installs the model and integrates a few steps:

    python3 bouncemap_dustpy.py MODEL.json [--outside clamp] [--size-outside clamp]
        [--fill PHI] [--years T]

and prints a JSON summary (the share of pairs inside the model's domain, the mean
probabilities set, the dust mass before and after). Without DustPy, `Model.probabilities`
is the evaluator for any code (mcdust-style: per collision pair, vectorised over numpy
arrays); `--bench N` times N evaluations:

    python3 bouncemap_dustpy.py MODEL.json --bench 1000000
"""
import json
import sys

import numpy as np

POLICIES = ("error", "nan", "clamp")
SIZE_POLICIES = POLICIES + ("dustpy",)


class OutsideModel(ValueError):
    pass


class Model:
    """A version-3 bouncemap collision model in cgs, as tables over (φ, log v)."""

    def __init__(self, model):
        if model.get("format") != "bouncemap-collision-model" or model.get("version") != 3:
            raise ValueError("not a version-3 bouncemap collision model (bouncemap export-model)")
        to_cgs = {"m/s": 100.0, "cm/s": 1.0}[model["units"]["velocity"]]
        self.phis = np.asarray(model["filling_factors"], dtype=float)
        self.v_cm_s = np.asarray(model["velocities"], dtype=float) * to_cgs
        self.logv = np.log(self.v_cm_s)
        shape = (len(self.phis), len(self.v_cm_s))
        self.p = {o: np.full(shape, np.nan) for o in ("sticking", "bouncing", "fragmentation")}
        for c in model["cells"]:
            if c["b_index"] != 0 or not c["probabilities"]:
                continue
            for o, share in c["probabilities"].items():
                self.p[o][c["phi_index"], c["v_index"]] = share["p"]
        # The pairs of radii (cm) the sweep ran: (projectile, target), unequal or not.
        self.pairs_cm = sorted({(s["projectile"]["diameter_um"] * 0.5e-4, s["target"]["diameter_um"] * 0.5e-4)
                                for s in model["samples"]})
        if not self.pairs_cm:
            raise ValueError("the model lists no samples: its aggregate sizes are unknown")

    @classmethod
    def load(cls, path):
        with open(path) as f:
            return cls(json.load(f))

    def probabilities(self, a1, a2, phi, v, outside="error", size_outside="error"):
        """P(sticking), P(fragmentation) at radii a1, a2 (cm), φ and v (cm/s), arrays
        that broadcast together; plus the mask of the pairs inside the model's sizes."""
        if outside not in POLICIES:
            raise ValueError(f"outside={outside!r}: must be one of {', '.join(POLICIES)}")
        if size_outside not in SIZE_POLICIES:
            raise ValueError(f"size_outside={size_outside!r}: must be one of {', '.join(SIZE_POLICIES)}")
        a1, a2, phi, v = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (a1, a2, phi, v)))
        def near(a, r):
            return np.abs(a - r) <= 1e-6 * r

        # Inside in size: the two radii are a pair the sweep ran, in either order (which
        # body is the projectile does not change the outcome's probability).
        inside_size = np.zeros(a1.shape, dtype=bool)
        for rp, rt in self.pairs_cm:
            inside_size |= (near(a1, rp) & near(a2, rt)) | (near(a1, rt) & near(a2, rp))
        if size_outside == "error" and not inside_size.all():
            ran = ", ".join(f"({rp:.4g}, {rt:.4g})" for rp, rt in self.pairs_cm)
            raise OutsideModel(
                f"{(~inside_size).sum()} of {inside_size.size} pairs have radii outside the model's size "
                f"pairs {ran} cm (what its sweep ran); size_outside='clamp' treats them as those sizes, "
                "'dustpy' keeps DustPy's own probabilities there, 'nan' marks them"
            )
        masks = []
        for name, x, grid, unit in (("phi", phi, self.phis, ""), ("v", v, self.v_cm_s, " cm/s")):
            glo, ghi = grid.min(), grid.max()
            slack = 1e-12 * max(abs(glo), abs(ghi))
            out = ~((x >= glo - slack) & (x <= ghi + slack))
            if outside == "error" and out.any():
                example = x[out].flat[0]
                raise OutsideModel(
                    f"{name}: {out.sum()} of {out.size} pairs lie outside the computed grid "
                    f"[{glo:.4g}, {ghi:.4g}]{unit} (for example {example:.4g}); outside='clamp' takes "
                    "the nearest edge, 'nan' answers NaN"
                )
            masks.append(out)
        logv = np.log(np.clip(v, self.v_cm_s.min(), self.v_cm_s.max()))
        i0, i1, s = bracket(self.phis, np.clip(phi, self.phis.min(), self.phis.max()))
        j0, j1, t = bracket(self.logv, logv)

        def at(p):
            return (1 - s) * ((1 - t) * p[i0, j0] + t * p[i0, j1]) + s * ((1 - t) * p[i1, j0] + t * p[i1, j1])

        stick, frag = at(self.p["sticking"]), at(self.p["fragmentation"])
        hide = np.zeros(a1.shape, dtype=bool)
        if outside == "nan":
            hide |= masks[0] | masks[1]
        if size_outside == "nan":
            hide |= ~inside_size
        return np.where(hide, np.nan, stick), np.where(hide, np.nan, frag), inside_size


def bracket(grid, x):
    """Per x: the indices of its two grid neighbours and the upper one's weight."""
    n = len(grid)
    if n == 1:
        zero = np.zeros(np.shape(x), dtype=int)
        return zero, zero, np.zeros(np.shape(x))
    k = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, n - 2)
    w = (x - grid[k]) / (grid[k + 1] - grid[k])
    return k, k + 1, np.clip(w, 0.0, 1.0)


def install(sim, model, outside="error", size_outside="error"):
    """Set `sim.dust.p.stick` and `sim.dust.p.frag`'s updaters from `model`."""

    def both(sim):
        a = np.asarray(sim.dust.a)
        fill = np.asarray(sim.dust.fill)
        stick, frag, inside = model.probabilities(
            a[:, :, None], a[:, None, :], 0.5 * (fill[:, :, None] + fill[:, None, :]),
            np.asarray(sim.dust.v.rel.tot), outside, size_outside,
        )
        if size_outside == "dustpy" and not inside.all():
            import dustpy.std.dust as std

            own_frag = np.asarray(std.p_frag(sim))
            frag = np.where(inside, frag, own_frag)
            stick = np.where(inside, stick, 1.0 - own_frag)
        # DustPy's boundary convention: nothing collides in the first and last radius cell.
        stick[0], stick[-1], frag[0], frag[-1] = 0.0, 0.0, 0.0, 0.0
        return stick, frag

    sim.dust.p.frag.updater = lambda sim: both(sim)[1]
    sim.dust.p.stick.updater = lambda sim: both(sim)[0]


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
    if len(argv) != 2:
        raise SystemExit(__doc__)
    try:
        model = Model.load(argv[1])
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"{argv[1]}: {e}")
    from dustpy import Simulation
    from dustpy import constants as c

    sim = Simulation()
    # A small disk (a few radius cells, 3 mass bins per decade), so that this runs in
    # seconds; the model does not depend on it.
    sim.ini.grid.Nr = 8
    sim.ini.grid.rmin = 10 * c.au
    sim.ini.grid.rmax = 20 * c.au
    sim.ini.grid.Nmbpd = 3
    sim.ini.grid.mmax = 1e-3
    sim.initialize()
    phi = float(fill) if fill is not None else float(np.median(model.phis))
    sim.dust.fill[...] = phi
    sim.update()
    install(sim, model, outside, size_outside)
    try:
        sim.update()
    except OutsideModel as e:
        raise SystemExit(f"{argv[1]}: {e}")
    mass_before = float((sim.dust.Sigma * sim.grid.A[:, None]).sum())
    sim.t.snapshots = np.array([float(years) * c.year])
    sim.writer = None
    sim.verbosity = 0
    sim.run()
    stick, frag = np.asarray(sim.dust.p.stick)[1:-1], np.asarray(sim.dust.p.frag)[1:-1]
    a = np.asarray(sim.dust.a)[1:-1]
    _, _, inside = model.probabilities(a[:, :, None], a[:, None, :], phi, 1.0, "clamp", "clamp")
    print(json.dumps({
        "fill": phi,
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
