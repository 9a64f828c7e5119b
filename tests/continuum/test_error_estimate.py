"""The front velocity's error estimate says how its mesh part was found; a replay measures it."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from continuum.error_estimate import SPACE_SHARE, coarse_scene, velocity_error_estimate
from continuum.scene import SceneError, load_scene, scene_from_dict
from continuum.simulate import simulate

SCENES = Path(__file__).resolve().parents[2] / "scenes"
TC = {"error_median": 0.02, "integrator": "backward_euler"}  # a clock's report


def test_the_lattice_has_no_mesh_part():
    sc = load_scene(SCENES / "strip.toml")
    est = velocity_error_estimate(sc, TC, 0.027)
    assert (est["mesh"], est["mesh_method"], est["mesh_measured"]) == (0.0, "lattice", False)
    assert est["total"] == est["time"] > 0.0
    assert velocity_error_estimate(sc, None, 0.027) is None  # fixed dt, no replay


def test_a_front_size_from_the_accuracy_is_the_share_by_construction():
    sc = load_scene(SCENES / "length" / "strip.toml")
    h = 0.0191505  # the front size the accuracy 0.05 gives (0.71 ell)
    est = velocity_error_estimate(sc, TC, h)
    assert est["mesh_method"] == "model"
    assert est["mesh_measured"] is False
    assert est["mesh"] == pytest.approx(SPACE_SHARE * sc.solver.accuracy, rel=1e-5)
    assert "not measured on this run" in est["mesh_basis"]
    assert "share by construction" in est["mesh_basis"]
    # a front size given by hand: the law's value at it, not a share
    given = replace(sc, solver=replace(sc.solver, front_size=h))
    assert "by construction" not in velocity_error_estimate(given, TC, h)["mesh_basis"]


def test_a_failed_replay_is_not_measured_and_has_no_total():
    sc = load_scene(SCENES / "length" / "strip.toml")
    rec = {"h": 0.02, "velocity": 27.0, "estimate": None, "reason": "the replay failed: x"}
    est = velocity_error_estimate(sc, TC, 0.02, rec)
    assert (est["mesh"], est["total"], est["mesh_measured"]) == (None, None, False)
    assert est["mesh_basis"] == "not measured: the replay failed: x"
    assert est["mesh_model"] > 0.0  # the law's value stays beside it


def test_coarse_scene_doubles_the_fronts_element_size():
    sc = load_scene(SCENES / "eq5" / "strip.toml")
    c, hc = coarse_scene(sc, sc.geometry.mesh_size)
    assert hc == c.geometry.mesh_size == 2.0 * sc.geometry.mesh_size
    assert (c.output.vtu, c.output.snapshots, c.solver.mesh_error) == (False, (), "model")
    ad = load_scene(SCENES / "length" / "strip.toml")  # adapt_mesh, mesh_size 0.1 m
    c, hc = coarse_scene(ad, 0.02)
    assert hc == c.solver.front_size == 0.04
    assert c.geometry.mesh_size == ad.geometry.mesh_size
    assert coarse_scene(ad, 0.07)[1] == 0.1  # capped at the mesh size
    assert coarse_scene(ad, 0.1) is None  # nothing coarser to follow the front with


def test_a_replay_measures_the_runs_mesh_error(tmp_path):
    # Eq. 5 on a uniform 0.05 m mesh (w / 6): far from its mesh limit (the law says +194 %
    # against the limit 4.1 m/s); the replay at 0.1 m measures this scene's own number
    sc = load_scene(SCENES / "eq5" / "strip.toml")
    sc = replace(sc, geometry=replace(sc.geometry, mesh_size=0.05),
                 time=replace(sc.time, t_end=0.4), output=replace(sc.output, vtu=False),
                 solver=replace(sc.solver, mesh_error="replay"))
    res = simulate(sc, tmp_path, progress=False)
    est = res.velocity_error_estimate
    rep = est["mesh_replay"]
    assert (est["mesh_method"], est["mesh_measured"]) == ("replay", True)
    assert (rep["h"], rep["h_coarse"]) == (0.05, 0.1)
    # the replay is the coarse scene's own run, number for number
    coarse = simulate(coarse_scene(sc, 0.05)[0], None, progress=False)
    assert rep["velocity_coarse"] == pytest.approx(coarse.velocity, rel=1e-12)
    assert rep["elements_coarse"] == coarse.mesh.n_elems < res.mesh.n_elems
    v, vc, p = res.velocity, coarse.velocity, rep["order"]
    assert p == 1.223
    d = (vc - v) / (2.0**p - 1.0)
    assert rep["velocity_limit"] == pytest.approx(v - d, rel=1e-12)
    assert est["mesh"] == pytest.approx(abs(d / (v - d)), rel=1e-12)
    # the coarser mesh runs faster (Eq. 5's speed falls towards its limit as h does): the
    # extrapolated limit lies below both, and is a speed
    assert vc > v > rep["velocity_limit"] > 0.0
    assert est["mesh"] > 0.3  # tens of per cent at w / 6, as the law says (it says 1.9)
    assert "measured: this scene replayed at h = 0.1 m" in est["mesh_basis"]
    assert est["total"] is None  # fixed dt: no time part
    summ = json.loads((tmp_path / "summary.json").read_text())
    assert summ["front"]["velocity_error_estimate"] == json.loads(json.dumps(est))
    assert summ["scene"]["solver"]["mesh_error"] == "replay"


def test_mesh_error_is_read_checked_and_written():
    sc = load_scene(SCENES / "eq5" / "strip.toml")
    d = sc.to_dict()
    d["solver"]["mesh_error"] = "replay"
    assert scene_from_dict(d).solver.mesh_error == "replay"
    assert scene_from_dict(scene_from_dict(d).to_dict()) == scene_from_dict(d)
    d["solver"]["mesh_error"] = "guess"
    with pytest.raises(SceneError, match=r"solver.mesh_error: must be one of 'model', "
                                         r"'replay', got 'guess'"):
        scene_from_dict(d)


def test_without_a_law_the_mesh_part_is_not_measured_and_says_how_to_measure_it():
    sc = load_scene(SCENES / "eq5" / "or_gate.toml")  # Eq. 5 on a union: no law there
    est = velocity_error_estimate(sc, TC, 0.01)
    assert (est["mesh"], est["mesh_model"], est["total"]) == (None, None, None)
    assert est["mesh_basis"].startswith("not measured: no convergence law for this union")
    assert 'mesh_error = "replay"' in est["mesh_basis"]
