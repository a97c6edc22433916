"""DustPy's sticking and fragmentation probabilities from a bouncemap collision model.

    from bouncemap import Model
    from bouncemap.dustpy import install
    install(sim, Model.load("model.json"), outside="error", size_outside="error")

`install` sets the updaters of `sim.dust.p.stick` and `sim.dust.p.frag` (docs/model.md,
"DustPy"); `small_disk` builds the small disk the example and the tests integrate.
"""
import numpy as np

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


