"""A bouncemap collision model (docs/model.md): read, checked, and evaluated.

    from bouncemap import Model
    m = Model.load("model.json")                       # version 3, SI or cgs
    p_stick, p_frag, inside = m.probabilities(a1, a2, phi, v)   # radii cm, v cm/s

`Model` reads a version-3 model (`bouncemap export-model`), checks every field it reads
(`check`: one clear ValueError naming the field, never a traceback or a wrapped index),
and answers P(sticking) and P(fragmentation) vectorised over numpy arrays, interpolated
bilinearly in φ and log v and in log size, as `wire::model::CollisionModel` does. By
default a model whose cells carry each body's fate is read by fate (`rule`); nothing
outside the grid is answered silently (`outside`, `size_outside`), and every clamp is
counted (`Model.clamped`).
"""
import json

import numpy as np

# Each body's fate (wire::fate, docs/collisions.md), the classes a model's cells may carry.
FATES = ("sticking", "mass_transfer", "bouncing", "erosion", "fragmentation")
# The paper's γ rule's outcomes (`probabilities`).
OUTCOMES = ("sticking", "bouncing", "fragmentation")
# The per-cell moments a model carries (mean, sd, n over a cell's finished collisions).
MOMENTS = ("gamma", "gamma2", "restitution", "mass_transfer", "accretion_efficiency", "delta_phi",
           "delta_phi_gyration")


def check(model):
    """Raise ValueError naming the first field of `model` a reader cannot trust: the
    format, the axes (non-empty, increasing, positive), every cell's indices (within
    their axes, never negative: numpy would wrap -1 to the last row) and probabilities
    (each a number in [0, 1])."""
    if not isinstance(model, dict) or model.get("format") != "bouncemap-collision-model" \
            or model.get("version") != 3:
        raise ValueError("not a version-3 bouncemap collision model (bouncemap export-model)")
    if not isinstance(model.get("units"), dict) or model["units"].get("velocity") not in ("m/s", "cm/s"):
        raise ValueError("units.velocity: must be 'm/s' or 'cm/s'")
    axes = {}
    for name in ("filling_factors", "velocities"):
        a = model.get(name)
        if not isinstance(a, list) or not a or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) and x > 0 for x in a):
            raise ValueError(f"{name}: must be a non-empty list of positive numbers, got {str(a)[:80]}")
        if any(b <= a for a, b in zip(a, a[1:])):
            raise ValueError(f"{name}: must increase, got {a}")
        axes[name] = len(a)
    pairs = model.get("size_pairs_um") or [None]
    cells = model.get("cells")
    if not isinstance(cells, list):
        raise ValueError(f"cells: must be a list, got {type(cells).__name__}")
    bounds = {"phi_index": axes["filling_factors"], "v_index": axes["velocities"], "b_index": None,
              "size_index": len(pairs)}
    for k, c in enumerate(cells):
        if not isinstance(c, dict):
            raise ValueError(f"cells[{k}]: must be an object")
        for key, n in bounds.items():
            x = c.get(key, 0 if key == "size_index" else None)
            if not isinstance(x, int) or isinstance(x, bool) or x < 0 or (n is not None and x >= n):
                allowed = f"[0, {n - 1}]" if n is not None else "an integer >= 0"
                raise ValueError(f"cells[{k}].{key} = {x!r}: must lie in {allowed}")
        fates = c.get("fates")
        if fates is not None:
            if not isinstance(fates, dict):
                raise ValueError(f"cells[{k}].fates: must be an object of fates")
            for f, share in fates.items():
                if f not in FATES:
                    raise ValueError(f"cells[{k}].fates.{f}: not a fate ({', '.join(FATES)})")
                p = share.get("p") if isinstance(share, dict) else None
                if not isinstance(p, (int, float)) or isinstance(p, bool) or not 0 <= p <= 1:
                    raise ValueError(f"cells[{k}].fates.{f}.p = {p!r}: must be a number in [0, 1]")
            # The exporter lists every fate of a cell that records one (0 for those not
            # seen): a missing one is a damaged file, not a probability of 0.
            missing = [f for f in FATES if f not in fates]
            if fates and missing:
                raise ValueError(f"cells[{k}].fates: missing {', '.join(missing)} (a model lists every fate)")
        probs = c.get("probabilities")
        # Empty (or null) where no collision of the cell is decided (n = 0): the
        # exporter writes {} for a cell of only undecided or inaccurate collisions.
        if probs is None or probs == {}:
            continue
        if not isinstance(probs, dict):
            raise ValueError(f"cells[{k}].probabilities: must be null or an object of outcomes")
        for o, share in probs.items():
            if o not in OUTCOMES:
                raise ValueError(f"cells[{k}].probabilities.{o}: not an outcome ({', '.join(OUTCOMES)})")
            p = share.get("p") if isinstance(share, dict) else None
            if not isinstance(p, (int, float)) or isinstance(p, bool) or not 0 <= p <= 1:
                raise ValueError(f"cells[{k}].probabilities.{o}.p = {p!r}: must be a number in [0, 1]")
        missing = [o for o in OUTCOMES if o not in probs]
        if missing:
            raise ValueError(f"cells[{k}].probabilities: missing {', '.join(missing)} (a model lists every outcome)")
        if "marginal" in c and not isinstance(c["marginal"], bool):
            raise ValueError(f"cells[{k}].marginal = {c['marginal']!r}: must be true or false")



POLICIES = ("error", "nan", "clamp")
# `dustpy` (DustPy's own outside the sizes, in bouncemap.dustpy) and `fit` (the model's
# fitted boundaries v*(φ, D), `prescriptions`: only where asked, never by default).
SIZE_POLICIES = POLICIES + ("dustpy", "fit")


class OutsideModel(ValueError):
    pass


RULES = ("auto", "fate", "gamma")
# The fates DustPy's sticking and fragmentation stand for (the rest is bouncing).
FATE_STICK = ("sticking", "mass_transfer")
FATE_FRAG = ("erosion", "fragmentation")


class Model:
    """A version-3 bouncemap collision model in cgs, as tables over (size pair, φ, log v)."""

    def __init__(self, model, rule="auto"):
        # Every field this reads, checked first (a malformed model ended in a traceback
        # or wrapped a negative index).
        check(model)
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
        # The boundaries fitted as power laws in D per φ column (wire::prescription), v in
        # cm/s; what the last size_outside="fit" call extrapolated.
        self.prescriptions = [dict(p, v_at_1um=p["v_at_1um"] * to_cgs) for p in model.get("prescriptions") or []]
        self.extrapolated = {"pairs": 0, "most_beyond": 1.0}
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

        # The monomers' material as the collisions ran it (a model written before
        # materials travelled, or of no finished collision, is silicate's): models of
        # two materials are kept apart by it (`dustpy.install_by_radius`).
        material = model.get("material")
        self.material = material if isinstance(material, dict) and material.get("name") else {"name": "silicate"}
        self.material_name = self.material["name"]

        # The cells as read, for the per-cell tables (`moment`, `masses`, ...).
        self.cells = model["cells"]
        self.mass_unit = model["units"].get("mass", "kg")

    @classmethod
    def load(cls, path, rule="auto"):
        try:
            with open(path) as f:
                model = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not a complete JSON file ({e.msg} at line {e.lineno}): "
                             "a truncated or damaged model; export it again") from None
        return cls(model, rule)

    def _table(self, size_index, value, fill=np.nan, dtype=float):
        """Per (φ index, v index) of one size pair at impact parameter index 0: `value(cell)`
        (None: `fill`)."""
        if not isinstance(size_index, (int, np.integer)) or not 0 <= size_index < len(self.pairs_um):
            raise ValueError(f"size_index={size_index!r}: must lie in [0, {len(self.pairs_um) - 1}]")
        out = np.full((len(self.phis), len(self.v_cm_s)), fill, dtype=dtype)
        for c in self.cells:
            if c["b_index"] == 0 and c.get("size_index", 0) == size_index:
                x = value(c)
                if x is not None:
                    out[c["phi_index"], c["v_index"]] = x
        return out

    def moment(self, name, size_index=0):
        """Mean, standard deviation and count of a per-cell quantity over each cell's
        finished collisions (`MOMENTS`: γ, γ₂, the restitution, the mass transfer, the
        accretion efficiency, the remnant's compaction Δφ by the sweep's φ and by the
        gyration radius), as three (φ, v) arrays; NaN (count 0) where none recorded it."""
        if name not in MOMENTS:
            raise ValueError(f"moment {name!r}: must be one of {', '.join(MOMENTS)}")
        get = lambda key: lambda c: ((c.get("moments") or {}).get(name) or {}).get(key)
        return (self._table(size_index, get("mean")), self._table(size_index, get("sd")),
                self._table(size_index, get("n"), 0, int))

    def masses(self, size_index=0):
        """The mean projectile and target masses per cell (in `mass_unit`), NaN where the
        results did not record them."""
        get = lambda body: lambda c: ((c.get("masses") or {}).get(body) or {}).get("mean")
        return self._table(size_index, get("projectile")), self._table(size_index, get("target"))

    def fragments(self, size_index=0):
        """Per cell, the mean mass of the largest remnant (in `mass_unit`) and the mean
        number of fragments, NaN where no fragments were recorded."""
        get = lambda key: lambda c: ((c.get("fragments") or {}).get(key) or {}).get("mean")
        return self._table(size_index, get("largest_mass")), self._table(size_index, get("count"))

    def marginal(self, size_index=0):
        """Per cell, whether a stability probe (a re-run at a smaller step) decided
        otherwise than its original: the cell's outcome is a close call (docs/accuracy.md)."""
        return self._table(size_index, lambda c: bool(c.get("marginal", False)), False, bool)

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
        answered = inside_size if size_outside in ("dustpy", "nan", "fit") else np.ones(a1.shape, dtype=bool)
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
                # Corners of zero weight (a query on a grid line) do not count: a cell
                # without a decided collision there leaves its neighbours' answer known.
                here = sum(np.where(cw > 0, cw * p[k, ci, cj], 0.0) for cw, ci, cj in (
                    ((1 - s) * (1 - t), i0, j0), ((1 - s) * t, i0, j1), (s * (1 - t), i1, j0), (s * t, i1, j1)))
                total = total + np.where(w > 0, w * here, 0.0)
            return total

        stick, frag = at(self.p["sticking"]), at(self.p["fragmentation"])
        hide = np.zeros(a1.shape, dtype=bool)
        if outside == "nan":
            hide |= masks[0] | masks[1]
        if size_outside == "nan":
            hide |= ~inside_size
        self.extrapolated = {"pairs": 0, "most_beyond": 1.0}
        if size_outside == "fit" and not inside_size.all():
            out = ~inside_size
            d_um = np.sqrt(a1 * a2)[out] * 2e4
            fs, ff, beyond = self.fitted(phi[out], d_um, v[out])
            stick, frag = stick.copy(), frag.copy()
            stick[out], frag[out] = fs, ff
            self.extrapolated = {"pairs": int(out.sum()), "most_beyond": float(beyond.max())}
        return np.where(hide, np.nan, stick), np.where(hide, np.nan, frag), inside_size

    def fitted(self, phi, d_um, v):
        """P(sticking), P(fragmentation) by the fitted boundaries (`prescriptions`) at the
        φ column nearest each φ, diameter D (µm; a pair's geometric mean) and v (cm/s):
        the regime below the first boundary's v*(D), then each boundary's `to` above it
        (a step: the fit says where, not how sharply). Also, per query, how far D lies
        beyond the sizes fitted (1 inside). The boundaries are the γ rule's."""
        phi, d_um, v = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (phi, d_um, v)))
        stick, frag, beyond = np.zeros(phi.shape), np.zeros(phi.shape), np.ones(phi.shape)
        column = np.argmin(np.abs(self.phis[:, None] - phi.ravel()[None, :]), axis=0).reshape(phi.shape)
        # Vectorised per φ column (a DustPy grid asks for tens of thousands of pairs).
        for k in np.unique(column):
            fits = [p for p in self.prescriptions if p["phi_index"] == k]
            if not fits:
                raise OutsideModel(
                    f"size_outside='fit': no fitted boundary at φ = {self.phis[k]:g} (a fit needs three or more "
                    "equal size pairs with one boundary each there; docs/model.md)")
            q = column == k
            d, vq = d_um[q], v[q]
            v_star = np.stack([p["v_at_1um"] * d ** p["exponent"] for p in fits])  # (fits, queries)
            # Above the highest boundary crossed: its `to`; below them all: the lowest's `from`.
            crossed = vq[None, :] > v_star
            top = np.argmax(np.where(crossed, v_star, -np.inf), axis=0)
            low = np.argmin(v_star, axis=0)
            to = np.array([p["to"] for p in fits])
            fr = np.array([p["from"] for p in fits])
            regime = np.where(crossed.any(axis=0), to[top], fr[low])
            stick[q], frag[q] = regime == "sticking", regime == "fragmentation"
            lo = np.array([p["valid_um"][0] for p in fits])[:, None]
            hi = np.array([p["valid_um"][1] for p in fits])[:, None]
            far = np.where(d[None, :] < lo, lo / d[None, :], np.where(d[None, :] > hi, d[None, :] / hi, 1.0))
            beyond[q] = far.max(axis=0)
        return stick, frag, beyond


def bracket(grid, x):
    """Per x: the indices of its two grid neighbours and the upper one's weight."""
    n = len(grid)
    if n == 1:
        zero = np.zeros(np.shape(x), dtype=int)
        return zero, zero, np.zeros(np.shape(x))
    k = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, n - 2)
    w = (x - grid[k]) / (grid[k + 1] - grid[k])
    return k, k + 1, np.clip(w, 0.0, 1.0)


