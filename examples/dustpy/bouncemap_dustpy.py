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

    python3 bouncemap_dustpy.py MODEL.json [--outside clamp] [--size-outside clamp]
        [--fill PHI] [--years T] [--rule auto|fate|gamma]

and prints a JSON summary (the rule read, the pairs answered at a clamped φ, v or size
at the first update, the share of pairs inside the model's domain, the mean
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


def _check(model):
    """examples/model/p_stick.py's `check` (ValueError naming the field)."""
    import importlib.util
    import pathlib
    path = pathlib.Path(__file__).resolve().parent.parent / "model" / "p_stick.py"
    spec = importlib.util.spec_from_file_location("bouncemap_p_stick", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.check(model)


RULES = ("auto", "fate", "gamma")
# The fates DustPy's sticking and fragmentation stand for (the rest is bouncing).
FATE_STICK = ("sticking", "mass_transfer")
FATE_FRAG = ("erosion", "fragmentation")


class Model:
    """A version-3 bouncemap collision model in cgs, as tables over (size pair, φ, log v)."""

    def __init__(self, model, rule="auto"):
        # Every field this reads, checked first (a malformed model ended in a traceback
        # or wrapped a negative index): examples/model/p_stick.py's check.
        _check(model)
        to_cgs = {"m/s": 100.0, "cm/s": 1.0}[model["units"]["velocity"]]
        self.phis = np.asarray(model["filling_factors"], dtype=float)
        self.v_cm_s = np.asarray(model["velocities"], dtype=float) * to_cgs
        self.logv = np.log(self.v_cm_s)
        # The size pairs (projectile, target diameter, µm), by `size_index`; a model
        # written before size axes names its one pair in its samples.
        pairs = model.get("size_pairs_um") or sorted(
            {(s["projectile"]["diameter_um"], s["target"]["diameter_um"]) for s in model["samples"]})
        if not pairs:
            raise ValueError("the model lists no size pairs or samples: its aggregate sizes are unknown")
        self.pairs_um = np.asarray(pairs, dtype=float)
        self.pairs_cm = [(p * 0.5e-4, t * 0.5e-4) for p, t in self.pairs_um]
        shape = (len(self.pairs_um), len(self.phis), len(self.v_cm_s))
        if rule not in RULES:
            raise ValueError(f"rule={rule!r}: must be one of {', '.join(RULES)}")
        has_fates = any(c.get("fates") for c in model["cells"])
        if rule == "fate" and not has_fates:
            raise ValueError("rule='fate': the model's cells carry no fates (results of workers before issue 38)")
        self.rule = "fate" if rule == "fate" or (rule == "auto" and has_fates) else "gamma"
        self.p = {o: np.full(shape, np.nan) for o in ("sticking", "bouncing", "fragmentation")}
        self.clamped = {"phi": 0, "v": 0, "size": 0}
        for c in model["cells"]:
            at = (c.get("size_index", 0), c["phi_index"], c["v_index"])
            if c["b_index"] != 0:
                continue
            if self.rule == "fate":
                fates = c.get("fates") or {}
                if fates:
                    p = {f: fates[f]["p"] if f in fates else 0.0 for f in FATE_STICK + FATE_FRAG + ("bouncing",)}
                    self.p["sticking"][at] = sum(p[f] for f in FATE_STICK)
                    self.p["fragmentation"][at] = sum(p[f] for f in FATE_FRAG)
                    self.p["bouncing"][at] = p["bouncing"]
                continue
            if not c["probabilities"]:
                continue
            for o, share in c["probabilities"].items():
                if o not in self.p:
                    raise ValueError(f"cells: outcome {o!r} is none of sticking, bouncing, fragmentation")
                self.p[o][at] = share["p"]
        # How sizes interpolate: a product of projectile and target diameters (bilinear in
        # log D), equal pairs (linear in log D), or only the pairs run.
        self.ps, self.ts = np.unique(self.pairs_um[:, 0]), np.unique(self.pairs_um[:, 1])
        self.equal = bool(np.allclose(self.pairs_um[:, 0], self.pairs_um[:, 1], rtol=1e-9))
        self.product = len(self.ps) * len(self.ts) == len(self.pairs_um)
        # The size index of (ps[i], ts[j]), -1 where the sweep did not run that pair.
        self.grid_index = np.full((len(self.ps), len(self.ts)), -1, dtype=int)
        for k, (p, t) in enumerate(self.pairs_um):
            self.grid_index[np.searchsorted(self.ps, p), np.searchsorted(self.ts, t)] = k

    @classmethod
    def load(cls, path, rule="auto"):
        with open(path) as f:
            return cls(json.load(f), rule)

    def size_weights(self, dp, dt):
        """Per query: up to four (size index, weight) corners as arrays (k, w) of shape
        (4,) + the query's, for the query taken into the sizes' range (the nearest
        sizes), and the mask of queries inside it; the caller applies the policy."""
        def near(a, b):
            return np.abs(a - b) <= 1e-6 * np.abs(b)

        def within(x, grid):
            return (x >= grid.min() * (1 - 1e-6)) & (x <= grid.max() * (1 + 1e-6))

        zero = np.zeros(dp.shape, dtype=int)
        if self.equal and len(self.pairs_um) > 1:
            # Equal pairs: linear in log D where D_p = D_t.
            inside = near(dp, dt) & within(dp, self.ps)
            d = np.sqrt(dp * dt)  # the clamp of an unequal pair: the same geometric mean
            k0, k1, w = bracket(np.log(self.ps), np.log(np.clip(d, self.ps.min(), self.ps.max())))
            diagonal = self.grid_index[np.arange(len(self.ps)), np.arange(len(self.ps))]
            ks = [diagonal[k0], diagonal[k1], zero, zero]
            ws = [1 - w, w, 0 * w, 0 * w]
        elif self.product:
            # Bilinear in log D_p, log D_t (either way round: the closer fit).
            straight = within(dp, self.ps) & within(dt, self.ts)
            swapped = within(dt, self.ps) & within(dp, self.ts)
            dp, dt = np.where(~straight & swapped, dt, dp), np.where(~straight & swapped, dp, dt)
            inside = straight | swapped
            i0, i1, s = bracket(np.log(self.ps), np.log(np.clip(dp, self.ps.min(), self.ps.max())))
            j0, j1, t = bracket(np.log(self.ts), np.log(np.clip(dt, self.ts.min(), self.ts.max())))
            g = self.grid_index
            ks = [g[i0, j0], g[i0, j1], g[i1, j0], g[i1, j1]]
            ws = [(1 - s) * (1 - t), (1 - s) * t, s * (1 - t), s * t]
        else:
            # Only the pairs run, either way round; clamp: the nearest in log size.
            dist = np.stack([np.minimum(np.log(dp / p) ** 2 + np.log(dt / t) ** 2,
                                        np.log(dt / p) ** 2 + np.log(dp / t) ** 2) for p, t in self.pairs_um])
            k = np.argmin(dist, axis=0)
            inside = np.min(dist, axis=0) <= 1e-10
            ks, ws = [k, zero, zero, zero], [np.ones(dp.shape), 0.0 * dp, 0.0 * dp, 0.0 * dp]
        return np.stack(ks), np.stack(ws), inside

    def probabilities(self, a1, a2, phi, v, outside="error", size_outside="error"):
        """P(sticking), P(fragmentation) at radii a1, a2 (cm), φ and v (cm/s), arrays
        that broadcast together; plus the mask of the pairs inside the model's sizes."""
        if outside not in POLICIES:
            raise ValueError(f"outside={outside!r}: must be one of {', '.join(POLICIES)}")
        if size_outside not in SIZE_POLICIES:
            raise ValueError(f"size_outside={size_outside!r}: must be one of {', '.join(SIZE_POLICIES)}")
        a1, a2, phi, v = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (a1, a2, phi, v)))
        # Radii (cm) to diameters (µm).
        ks, ws, inside_size = self.size_weights(a1 * 2e4, a2 * 2e4)
        if size_outside == "error" and not inside_size.all():
            ran = ", ".join(f"({p:g}, {t:g})" for p, t in self.pairs_um)
            how = ("interpolated in log size between them" if len(self.pairs_um) > 1
                   else "the one pair its sweep ran")
            raise OutsideModel(
                f"{(~inside_size).sum()} of {inside_size.size} pairs have radii outside the model's size "
                f"pairs {ran} µm in diameter ({how}); size_outside='clamp' takes the nearest sizes, "
                "'dustpy' keeps DustPy's own probabilities there, 'nan' marks them"
            )
        # φ and v matter only where the model answers: with size_outside 'dustpy' or 'nan'
        # the pairs outside its sizes are DustPy's or NaN (issue 38: a DustPy grid's
        # pairs outside the model's sizes failed on their velocities).
        answered = inside_size if size_outside in ("dustpy", "nan") else np.ones(a1.shape, dtype=bool)
        self.clamped = {"phi": 0, "v": 0, "size": int((~inside_size).sum()) if size_outside == "clamp" else 0}
        masks = []
        for name, x, grid, unit in (("phi", phi, self.phis, ""), ("v", v, self.v_cm_s, " cm/s")):
            glo, ghi = grid.min(), grid.max()
            slack = 1e-12 * max(abs(glo), abs(ghi))
            out = ~((x >= glo - slack) & (x <= ghi + slack)) & answered
            if outside == "clamp":
                self.clamped[name] = int(out.sum())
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
            total = np.zeros(a1.shape)
            for k, w in zip(ks, ws):
                if not np.any(w > 0):
                    continue  # a corner no query uses (one size, or on a grid line)
                here = ((1 - s) * ((1 - t) * p[k, i0, j0] + t * p[k, i0, j1])
                        + s * ((1 - t) * p[k, i1, j0] + t * p[k, i1, j1]))
                total = total + np.where(w > 0, w * here, 0.0)
            return total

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


def small_disk(fill, nr, r_au, mass_bins_per_decade, mmax_g):
    """A DustPy disk of `nr` radius cells over `r_au` (au) and a coarse mass grid up to
    `mmax_g`, every particle at filling factor `fill`, initialised and quiet."""
    from dustpy import Simulation
    from dustpy import constants as c

    sim = Simulation()
    sim.ini.grid.Nr = nr
    sim.ini.grid.rmin, sim.ini.grid.rmax = r_au[0] * c.au, r_au[1] * c.au
    sim.ini.grid.Nmbpd = mass_bins_per_decade
    sim.ini.grid.mmax = mmax_g
    sim.initialize()
    sim.dust.fill[...] = fill
    sim.update()
    sim.writer = None
    sim.verbosity = 0
    return sim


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
    if len(argv) != 2:
        raise SystemExit(__doc__)
    try:
        model = Model.load(argv[1], rule)
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"{argv[1]}: {e}")
    from dustpy import constants as c

    # A small disk (a few radius cells, 3 mass bins per decade), so that this runs in
    # seconds; the model does not depend on it.
    phi = float(fill) if fill is not None else float(np.median(model.phis))
    sim = small_disk(phi, 8, (10, 20), 3, 1e-3)
    install(sim, model, outside, size_outside)
    try:
        sim.update()
    except OutsideModel as e:
        raise SystemExit(f"{argv[1]}: {e}")
    clamped = dict(model.clamped)
    mass_before = float((sim.dust.Sigma * sim.grid.A[:, None]).sum())
    sim.t.snapshots = np.array([float(years) * c.year])
    sim.run()
    stick, frag = np.asarray(sim.dust.p.stick)[1:-1], np.asarray(sim.dust.p.frag)[1:-1]
    a = np.asarray(sim.dust.a)[1:-1]
    _, _, inside = model.probabilities(a[:, :, None], a[:, None, :], phi, 1.0, "clamp", "clamp")
    print(json.dumps({
        "fill": phi,
        "rule": model.rule,
        "clamped_pairs": clamped,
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
