"""What size does (`bench size-trend`, docs/collisions.md): per kind, against the
aggregates' diameter, (a) the velocity where fragmentation becomes the leading outcome
and where the mean growth factor first drops below 0.9 (mass loss, the end of the map's
green), each as the bracket the run measured, beside the paper's v_s->f; (b) the
bouncing share of the collisions at low speed, with its 95 % Wilson interval.

    python3 examples/bench/plot_size_trend.py docs/size-trend.json docs/size-trend.png
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

# Seizinger & Kley 2013, Sect. 4: v_s->f of head-on collisions, three orientations
# averaged. CPE: ~4 m/s at 30 um; at 60 um ~10 m/s (phi < 0.43) and ~5 m/s (phi > 0.43).
# BAM (center migration) and static compaction: ~4 m/s at 30 um, ~12 m/s at 60 um.
PAPER = [
    ("CPE", [(30, 4.0), (60, 5.0)], "s", "paper: CPE (60 µm: φ > 0.43)"),
    ("BAM", [(30, 4.0), (60, 12.0)], "D", "paper: SC and BAM (centre)"),
]


def widest(rows):
    """Per (method, phi, diameter) the row of the widest velocity grid."""
    best = {}
    for r in rows:
        k = (r["kind"]["method"], r["kind"]["filling_factor"], r["diameter_um"])
        if k not in best or len(r["velocities_m_s"]) > len(best[k]["velocities_m_s"]):
            best[k] = r
    return best


def bracket(o):
    if not o or o.get("at_m_s") is None or o.get("below_m_s") is None:
        return None
    return o["below_m_s"], o["at_m_s"]


def main(path, out):
    doc = json.load(open(path))
    best = widest(doc["rows"])
    kinds = sorted({(m, p) for (m, p, _) in best})
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2))
    for k, (method, phi) in enumerate(kinds):
        rows = sorted((r for (m, p, _), r in best.items() if (m, p) == (method, phi)), key=lambda r: r["diameter_um"])
        colour = f"C{k}"
        name = f"{method.upper()} φ {phi:g}"
        for key, marker, fill, what in [("onset", "o", colour, "fragmentation leads"),
                                        ("mass_loss", "^", "none", "mean γ < 0.9")]:
            pts = [(r["diameter_um"], bracket(r.get(key))) for r in rows]
            pts = [(d, b) for d, b in pts if b]
            if not pts:
                continue
            d = [p[0] for p in pts]
            mid = [(b[0] * b[1]) ** 0.5 for _, b in pts]
            lo = [m - b[0] for m, (_, b) in zip(mid, pts)]
            hi = [b[1] - m for m, (_, b) in zip(mid, pts)]
            ax.errorbar(d, mid, yerr=[lo, hi], fmt=marker + "-", color=colour, mfc=fill, capsize=3,
                        label=f"{name}: {what}")
        d = [r["diameter_um"] for r in rows]
        share = [r["low"]["bouncing"]["p"] for r in rows]
        lo = [s - r["low"]["bouncing"]["low"] for s, r in zip(share, rows)]
        hi = [r["low"]["bouncing"]["high"] - s for s, r in zip(share, rows)]
        bx.errorbar([x * (1 + 0.03 * k) for x in d], share, yerr=[lo, hi], fmt="o-", color=colour, capsize=3,
                    label=f"{name} ({rows[0]['low']['decided']} collisions each)")
        for r in rows:
            bx.annotate(f"{r['monomers'][0]}", (r["diameter_um"] * (1 + 0.03 * k), r["low"]["bouncing"]["p"]),
                        textcoords="offset points", xytext=(4, 4 + 9 * k), fontsize=7, color=colour)
    for method, pts, marker, label in PAPER:
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker, color="0.3", mfc="none", ms=8, ls=":",
                label=label)
    low_max = next(iter(best.values()))["low"]["max_m_s"]
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("diameter D (µm), equal pairs, head-on")
    ax.set_ylabel("impact velocity (m/s), bracket measured")
    ax.set_title("(a) where mass loss and fragmentation begin", fontsize=10)
    ax.yaxis.set_major_locator(FixedLocator([0.5, 1, 2, 4, 8, 16, 32]))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda y, _: f"{y:g}"))
    ax.set_ylim(0.7, 40)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(True, which="both", alpha=0.3)
    bx.set_xscale("log")
    bx.set_ylim(-0.02, 1.02)
    bx.set_xlabel("diameter D (µm)")
    bx.set_ylabel(f"bouncing share at v ≤ {low_max:g} m/s")
    bx.set_title(f"(b) bouncing at low speed (95 % Wilson; numbers: monomers)", fontsize=10)
    bx.legend(fontsize=7, loc="upper right")
    bx.grid(True, which="both", alpha=0.3)
    sizes = sorted({d for (_, _, d) in best} | {30, 60})
    for a in (ax, bx):
        a.xaxis.set_major_locator(FixedLocator(sizes))
        a.xaxis.set_minor_locator(NullLocator())
        a.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
    fig.suptitle("bouncemap bench size-trend: " + doc["machine"], fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=150)


if __name__ == "__main__":
    main(*sys.argv[1:3])
