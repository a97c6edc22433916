"""DustPy's sticking and fragmentation probabilities from a bouncemap collision model.

    from bouncemap import Model
    from bouncemap.dustpy import install
    install(sim, Model.load("model.json"), outside="error", size_outside="error")

    # Ice beyond the snow line, silicate inside it (two models, one per material):
    install_by_radius(sim, inside=Model.load("silicate.json"), beyond=Model.load("ice.json"), r_au=2.7)

`install` sets the updaters of `sim.dust.p.stick` and `sim.dust.p.frag` (docs/model.md,
"DustPy"); `small_disk` builds the small disk the example and the tests integrate.
"""
import numpy as np

def install(sim, model, outside="error", size_outside="error"):
    """Set `sim.dust.p.stick` and `sim.dust.p.frag`'s updaters from `model`."""
    _set_updaters(sim, lambda sim: _probabilities(sim, model, outside, size_outside))


def install_by_radius(sim, inside, beyond, r_au, outside="error", size_outside="error"):
    """Set the updaters from two models of different materials: `inside` for the radius
    cells within `r_au` (au; a snow line), `beyond` for those outside it. Each model
    answers for its own cells only (`outside` and `size_outside` as in `install`). The two
    must be of different materials (`Model.material_name`): one material on both sides
    is one model."""
    if inside.material_name == beyond.material_name:
        raise ValueError(
            f"install_by_radius: both models are of {inside.material_name}; give one model of each material "
            "(or install one model everywhere)")
    au_cm = 1.495978707e13
    far = np.asarray(sim.grid.r) > r_au * au_cm

    def split(sim):
        shape = np.asarray(sim.dust.v.rel.tot).shape
        stick, frag = np.zeros(shape), np.zeros(shape)
        for model, cells in ((inside, ~far), (beyond, far)):
            if cells.any():
                stick[cells], frag[cells] = _probabilities(sim, model, outside, size_outside, cells)
        return stick, frag

    _set_updaters(sim, split)


def _probabilities(sim, model, outside, size_outside, cells=slice(None)):
    """The model's P(sticking) and P(fragmentation) for the radius cells `cells` of `sim`
    (all of them by default), and DustPy's own where `size_outside="dustpy"` and the
    pair's sizes are outside the model's."""
    a = np.asarray(sim.dust.a)[cells]
    fill = np.asarray(sim.dust.fill)[cells]
    stick, frag, inside = model.probabilities(
        a[:, :, None], a[:, None, :], 0.5 * (fill[:, :, None] + fill[:, None, :]),
        np.asarray(sim.dust.v.rel.tot)[cells], outside, size_outside,
    )
    if size_outside == "dustpy" and not inside.all():
        import dustpy.std.dust as std

        own_frag = np.asarray(std.p_frag(sim))[cells]
        frag = np.where(inside, frag, own_frag)
        stick = np.where(inside, stick, 1.0 - own_frag)
    return stick, frag


def _set_updaters(sim, probabilities):
    """`p.stick` and `p.frag`'s updaters from `probabilities(sim) -> (stick, frag)`, with
    DustPy's boundary convention: nothing collides in the first and last radius cell."""

    def both(sim):
        stick, frag = probabilities(sim)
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


