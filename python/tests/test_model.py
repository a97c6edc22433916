"""The package's tests (scripts/test-python.sh runs them in a fresh virtual environment
with `pip install ./python`); no DustPy needed. The model files are built here in the
format `bouncemap export-model` writes (docs/model.md; the Rust tests check that the
evaluator equals `wire::model::CollisionModel::probability` on exported files)."""
import json
import types

import numpy as np
import pytest

import bouncemap
from bouncemap import Model, OutsideModel
from bouncemap.dustpy import install, install_by_radius


def share(count, n):
    return {"count": count, "p": count / n, "low": 0.0, "high": 1.0}


def model(fates=None, velocity_unit="cm/s", pairs=((6.0, 12.0),)):
    """A 2 × 2 (φ × v) model of one size pair. By γ every cell is sticking; `fates`
    (a class per cell, or None) gives the cells each body's fate."""
    cells = []
    for i in range(2):
        for j in range(2):
            c = {"size_index": 0, "phi_index": i, "v_index": j, "b_index": 0,
                 "probabilities": {"sticking": share(2, 2), "bouncing": share(0, 2), "fragmentation": share(0, 2)}}
            if fates:
                c["fates"] = {f: share(2 if f == fates[i][j] else 0, 2) for f in bouncemap.FATES}
                c["fate_n"] = 2
            cells.append(c)
    return {"format": "bouncemap-collision-model", "version": 3, "units": {"velocity": velocity_unit, "mass": "g"},
            "filling_factors": [0.3, 0.4], "velocities": [10.0, 100.0], "size_pairs_um": [list(p) for p in pairs],
            "cells": cells, "samples": []}


A1, A2 = 3e-4, 6e-4  # the radii (cm) of a 6 µm projectile and a 12 µm target


def test_a_model_with_fates_is_read_by_fate_and_the_gamma_rule_on_request():
    m = Model(model(fates=[["bouncing", "bouncing"], ["mass_transfer", "erosion"]]))
    assert m.rule == "fate"
    s, f, inside = m.probabilities(A1, A2, np.array([0.3, 0.4, 0.4]), np.array([10.0, 10.0, 100.0]))
    # bouncing: the target does not grow; mass transfer: it does; erosion: it loses mass.
    assert s.tolist() == [0.0, 1.0, 0.0] and f.tolist() == [0.0, 0.0, 1.0] and inside.all()
    g = Model(model(fates=[["bouncing"] * 2] * 2), rule="gamma")
    assert g.rule == "gamma" and float(g.probabilities(A1, A2, 0.3, 10.0)[0]) == 1.0
    with pytest.raises(ValueError, match="carry no fates"):
        Model(model(), rule="fate")
    assert Model(model()).rule == "gamma"


def test_probabilities_interpolate_in_phi_and_log_v_in_either_unit():
    raw = model(fates=[["bouncing", "sticking"], ["bouncing", "sticking"]])
    m = Model(raw)
    # Halfway in log v between 10 and 100 cm/s: half sticking.
    s = m.probabilities(A1, A2, 0.35, np.sqrt(10.0 * 100.0))[0]
    assert abs(float(s) - 0.5) < 1e-12
    si = dict(raw, units={"velocity": "m/s", "mass": "kg"}, velocities=[0.1, 1.0])
    assert abs(float(Model(si).probabilities(A1, A2, 0.35, np.sqrt(10.0 * 100.0))[0]) - 0.5) < 1e-12


def test_outside_the_grid_is_refused_clamped_and_counted_never_silent():
    m = Model(model())
    with pytest.raises(OutsideModel, match=r"v: 1 of 1 pairs lie outside the computed grid \[10, 100\] cm/s"):
        m.probabilities(A1, A2, 0.3, 1000.0)
    m.probabilities(A1, A2, np.array([0.3, 0.9]), np.array([1000.0, 50.0]), outside="clamp")
    assert m.clamped == {"phi": 1, "v": 1, "size": 0}
    # Pairs outside the model's sizes: refused by default, counted when clamped, and
    # with size_outside="dustpy" their velocities are DustPy's business, not an error.
    a = np.array([A1, 1e-2])
    with pytest.raises(OutsideModel, match="outside the model's size pairs"):
        m.probabilities(a, A2, 0.3, 50.0)
    _, _, inside = m.probabilities(a, A2, 0.3, np.array([50.0, 5000.0]), size_outside="dustpy")
    assert inside.tolist() == [True, False]
    m.probabilities(a, A2, 0.3, 50.0, size_outside="clamp")
    assert m.clamped["size"] == 1


@pytest.mark.parametrize("edit, words", [
    (lambda m: m.update(cells=None), "cells: must be a list"),
    (lambda m: m["cells"][0].update(phi_index=2), r"cells\[0\].phi_index = 2: must lie in \[0, 1\]"),
    (lambda m: m["cells"][1].update(v_index=-1), r"cells\[1\].v_index = -1"),
    (lambda m: m["cells"][0]["probabilities"]["sticking"].update(p=1.5), r"must be a number in \[0, 1\]"),
    (lambda m: m["cells"][0].update(fates={"sticky": share(1, 1)}), "not a fate"),
    (lambda m: m["cells"][0].update(fates={"bouncing": {"p": -0.1}}), r"fates.bouncing.p = -0.1"),
    (lambda m: m.update(version=2), "not a version-3 bouncemap collision model"),
    (lambda m: m.update(velocities=[100.0, 10.0]), "velocities: must increase"),
    (lambda m: m["cells"][2]["probabilities"].pop("bouncing"), r"cells\[2\].probabilities: missing bouncing"),
    (lambda m: m["cells"][0]["probabilities"].update(sticky=share(1, 1)), "sticky: not an outcome"),
    (lambda m: m["cells"][0].update(fates={"bouncing": share(1, 1)}), r"fates: missing sticking, mass_transfer"),
    (lambda m: m["cells"][0].update(marginal="yes"), r"cells\[0\].marginal = 'yes': must be true or false"),
])
def test_a_malformed_model_is_one_clear_error(edit, words):
    raw = model()
    edit(raw)
    with pytest.raises(ValueError, match=words):
        Model(raw)


def test_a_truncated_file_is_one_clear_error(tmp_path):
    path = tmp_path / "model.json"
    path.write_text(json.dumps(model())[:200])
    with pytest.raises(ValueError):
        Model.load(path)


def test_the_dustpy_updaters_fill_dustpys_shapes_by_fate():
    m = Model(model(fates=[["bouncing"] * 2] * 2))
    ns = types.SimpleNamespace
    a = np.full((4, 3), A1)
    a[:, 2] = A2
    sim = ns(dust=ns(a=a, fill=np.full((4, 3), 0.35), v=ns(rel=ns(tot=np.full((4, 3, 3), 30.0))),
                     p=ns(stick=ns(updater=None), frag=ns(updater=None))))
    install(sim, m, size_outside="nan")
    stick = sim.dust.p.stick.updater(sim)
    assert stick.shape == (4, 3, 3)
    assert stick[0].max() == 0.0 and stick[-1].max() == 0.0, "DustPy's boundary cells"
    assert stick[1, 0, 2] == 0.0, "6 on 12 µm bounces: the target does not grow"
    assert np.isnan(stick[1, 0, 0]), "6 on 6 µm is outside the model's one pair"


def test_an_ice_model_beyond_the_snow_line_and_a_silicate_one_inside():
    """Issue 42: two models of two materials, kept apart by the material they record;
    each answers for its own radius cells."""
    silicate = Model(dict(model(fates=[["bouncing"] * 2] * 2)))
    ice_doc = model(fates=[["sticking"] * 2] * 2)
    ice_doc["material"] = {"name": "ice", "radius_m": 1e-7}
    ice = Model(ice_doc)
    assert (silicate.material_name, ice.material_name) == ("silicate", "ice")
    ns = types.SimpleNamespace
    a = np.full((6, 3), A1)
    a[:, 2] = A2
    au = 1.495978707e13
    sim = ns(grid=ns(r=np.array([1.0, 2.0, 2.5, 3.0, 4.0, 5.0]) * au),
             dust=ns(a=a, fill=np.full((6, 3), 0.35), v=ns(rel=ns(tot=np.full((6, 3, 3), 30.0))),
                     p=ns(stick=ns(updater=None), frag=ns(updater=None))))
    install_by_radius(sim, inside=silicate, beyond=ice, r_au=2.7, size_outside="nan")
    stick = sim.dust.p.stick.updater(sim)
    assert stick.shape == (6, 3, 3)
    assert stick[1, 0, 2] == 0.0 and stick[2, 0, 2] == 0.0, "inside 2.7 au: silicate bounces"
    assert stick[3, 0, 2] == 1.0 and stick[4, 0, 2] == 1.0, "beyond it: ice sticks"
    assert stick[0].max() == 0.0 and stick[-1].max() == 0.0, "DustPy's boundary cells"
    with pytest.raises(ValueError, match="both models are of silicate"):
        install_by_radius(sim, inside=silicate, beyond=silicate, r_au=2.7)


def test_a_map_is_drawn(tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    from bouncemap.plot import plot_map, table

    raw = model(fates=[["bouncing", "sticking"], ["erosion", "sticking"]])
    assert table(raw, "bouncing", rule="fate").tolist() == [[1.0, 0.0], [0.0, 0.0]]
    assert table(raw, "sticking").tolist() == [[1.0, 1.0], [1.0, 1.0]]
    with pytest.raises(ValueError, match="size_index=3"):
        table(raw, size_index=3)
    ax = plot_map(raw, "bouncing", rule="fate")
    assert "by the fate rule, 6 on 12 µm" in ax.get_title()
    out = tmp_path / "map.png"
    ax.figure.savefig(out)
    assert out.stat().st_size > 1000


def test_the_fitted_boundaries_answer_beyond_the_sizes_run_only_where_asked():
    raw = model(pairs=((6.0, 6.0),))
    raw["prescriptions"] = [{"phi_index": 0, "filling_factor": 0.3, "from": "sticking", "to": "bouncing",
                             "diameters_um": [6.0, 8.0, 10.0], "v_star": [1.0, 0.8, 0.66], "v_at_1um": 4.2,
                             "exponent": -0.8, "exponent_sd": 0.2, "ln_v_at_1um_sd": 0.3, "valid_um": [6.0, 10.0]}]
    m = Model(raw)
    big = 30e-4 / 2  # a 30 µm pair: v* = 4.2 · 30^-0.8 ≈ 0.28 cm/s
    with pytest.raises(OutsideModel, match="outside the model's size pairs"):
        m.probabilities(big, big, 0.3, 0.1)
    # The velocities of pairs the fit answers are not checked against the grid (0.1 cm/s is below it).
    s, f, inside = m.probabilities(big, big, 0.3, np.array([0.1, 1.0]), size_outside="fit")
    assert s.tolist() == [1.0, 0.0] and f.tolist() == [0.0, 0.0] and not inside.any()
    assert m.extrapolated == {"pairs": 2, "most_beyond": 3.0}, "30 µm is 3× the largest size fitted"
    with pytest.raises(OutsideModel, match="no fitted boundary at φ = 0.4"):
        m.probabilities(big, big, 0.4, 0.1, size_outside="fit")


def test_the_per_cell_quantities_are_tables_over_phi_and_v():
    raw = model()
    c = raw["cells"][1]  # φ index 0, v index 1
    c["moments"] = {"delta_phi": {"n": 3, "mean": 0.02, "sd": 0.005},
                    "accretion_efficiency": {"n": 3, "mean": -0.4, "sd": 0.1}}
    c["masses"] = {"projectile": {"n": 3, "mean": 1e-10, "sd": 0.0}, "target": {"n": 3, "mean": 8e-10, "sd": 0.0}}
    c["fragments"] = {"mass_over_total": [], "cumulative_mass_fraction": [],
                      "largest_mass": {"n": 3, "mean": 7e-10, "sd": 0.0}, "count": {"n": 3, "mean": 4.0, "sd": 1.0}}
    c["marginal"], c["probes"] = True, 2
    m = Model(raw)
    mean, sd, n = m.moment("delta_phi")
    assert mean[0, 1] == 0.02 and sd[0, 1] == 0.005 and n[0, 1] == 3
    assert np.isnan(mean[1, 1]) and n[1, 1] == 0, "a cell that recorded none"
    assert m.moment("accretion_efficiency")[0][0, 1] == -0.4
    proj, targ = m.masses()
    assert (proj[0, 1], targ[0, 1]) == (1e-10, 8e-10) and m.mass_unit == "g"
    largest, count = m.fragments()
    assert (largest[0, 1], count[0, 1]) == (7e-10, 4.0) and np.isnan(largest[0, 0])
    assert m.marginal().tolist() == [[False, True], [False, False]]
    with pytest.raises(ValueError, match="moment 'volume': must be one of gamma"):
        m.moment("volume")
    with pytest.raises(ValueError, match=r"size_index=1: must lie in \[0, 0\]"):
        m.masses(1)


RESULTS = """job_id,phi_index,v_index,b_index,orientation_index,filling_factor,filling_factor_definition,velocity_m_s,impact_parameter,state,gamma,gamma2,outcome,fate,size_index,probe_of,marginal
1,0,0,0,0,0.3,outer,0.1,0,succeeded,0.9,0.1,sticking,sticking,0,,false
2,0,1,0,0,0.3,outer,1,0,succeeded,0.9,0.1,sticking,bouncing,0,,true
3,0,1,0,0,0.3,outer,1,0,succeeded,0.5,0.4,bouncing,bouncing,0,2,true
4,1,0,0,0,0.4,outer,0.1,0,succeeded,0.9,0.1,sticking,sticking,0,,false
5,1,1,0,0,0.4,outer,1,0,dead,,,,,0,,false
"""


def test_a_map_is_drawn_from_a_results_csv(tmp_path):
    from bouncemap.plot import results_table

    path = tmp_path / "results.csv"
    path.write_text(RESULTS)
    phis, vs, p, marg = results_table(path)
    assert phis.tolist() == [0.3, 0.4] and vs.tolist() == [0.1, 1.0]
    # The probe is a sample of its cell: 1 of 2 sticking; the dead collision decides nothing.
    assert p[0].tolist() == [1.0, 0.5] and p[1, 0] == 1.0 and np.isnan(p[1, 1])
    assert marg.tolist() == [[False, True], [False, False]]
    assert results_table(path, "bouncing", rule="fate")[2][0].tolist() == [0.0, 1.0]
    with pytest.raises(ValueError, match="not a bouncemap results CSV"):
        bad = tmp_path / "bad.csv"
        bad.write_text("a,b\n1,2\n")
        results_table(bad)
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    from bouncemap.plot import plot_results

    ax = plot_results(path, "sticking")
    assert "marginal" in ax.get_legend().get_texts()[0].get_text()
    out = tmp_path / "results.png"
    ax.figure.savefig(out)
    assert out.stat().st_size > 1000


def test_a_cell_without_a_decided_collision_reads_as_unknown():
    # The exporter writes `probabilities: {}` for a cell of only undecided collisions.
    raw = model()
    raw["cells"][3].update(probabilities={}, n=0, undecided=2)
    m = Model(raw, rule="gamma")
    stick, _, _ = m.probabilities(A1, A2, 0.4, 100.0)
    assert np.isnan(stick), "no decided collision: no probability"
    assert m.probabilities(A1, A2, 0.3, 10.0)[0] == 1.0


def test_a_real_export_over_four_sizes_reads_and_extrapolates_only_where_asked():
    # docs/size-fit-model.json: `bouncemap export-model` of examples/sweeps/size-fit.json
    # (CPE 6-12 um equal pairs, docs/model.md), with undecided cells (`probabilities: {}`).
    import pathlib
    path = pathlib.Path(__file__).resolve().parents[2] / "docs" / "size-fit-model.json"
    m = Model.load(path, rule="gamma")
    assert [round(p["exponent"], 2) for p in m.prescriptions] == [0.98, 1.64]
    a = np.array([15e-4, 5e-4])  # 30 um (outside the sizes) and 10 um (inside)
    with pytest.raises(OutsideModel, match="outside the model's size"):
        m.probabilities(a, a, 0.25, 300.0)
    s, f, inside = m.probabilities(a, a, 0.25, 300.0, size_outside="fit")
    assert inside.tolist() == [False, True]
    assert s[0] == 1.0 and f[0] == 0.0, "the phi 0.25 fit puts v* at 30 um near 30 m/s"
    assert m.extrapolated == {"pairs": 1, "most_beyond": 2.5}
