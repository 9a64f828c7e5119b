"""Scene extensions for the structures of Figs. 3D-F and 4.

Sectioned gradings, [logic], profile monitors, crossed union meshes, the front's velocity
profile, lateral swings, design families.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from continuum.mesh import build_mesh, element_properties
from continuum.monitors import _sign_runs
from continuum.observables import velocity_profile
from continuum.scene import SceneError, scene_from_dict
from continuum.studies import design_quartic, logic_table

PAPER = [585000.0, -3677630.0, 6041910.0]
LOW = PAPER
HIGH = [496196.0, -2897356.0, 4548605.0]


def _serpentine_table(strip_table, **grading: object) -> dict:
    g = {"start": "low", "end": "high", "along": "y", "layers": 8, "sections": 4,
         "smoothing": 4, **grading}
    return strip_table(
        geometry={"kind": "rectangle", "length": 3.2, "width": 0.4, "mesh_size": 0.025,
                  "mesher": "crossed"},
        designs={"low": {"quartic": LOW}, "high": {"quartic": HIGH}},
        material={"grading": g, "mu": 1.0e6, "beta": 200.0},
    )


def _blend_parameter(table: dict) -> tuple[np.ndarray, np.ndarray]:
    s = scene_from_dict(table)
    mesh = build_mesh(s.geometry)
    props = element_properties(s, mesh)
    frac = (props.coeffs[0] - LOW[0]) / (HIGH[0] - LOW[0])
    return mesh.centroids, frac


def test_sectioned_grading_alternates_and_smooths(strip) -> None:
    xy, frac = _blend_parameter(_serpentine_table(strip))
    x, y = xy
    layer = np.minimum(np.floor(y / 0.05), 7)  # 8 layers of 0.05 m
    up = layer / 7.0
    # section k spans [0.8 k, 0.8 (k + 1)]; smoothing zones of 4 x 0.05 m centred on the
    # boundaries at 0.8, 1.6, 2.4
    for k in range(4):
        pure = (x > 0.8 * k + 0.1 if k else x >= 0) & (x < 0.8 * (k + 1) - 0.1 if k < 3
                                                      else x <= 3.2)
        want = up if k % 2 == 0 else 1.0 - up
        np.testing.assert_allclose(frac[pure], want[pure], atol=1e-9,
                                   err_msg=f"section {k}")
    # inside the zone around x = 0.8: fractions 1/5 .. 4/5 of the way from section 0's
    # grading (up) to section 1's (1 - up), one step per 0.05 m
    zone = (x > 0.7) & (x < 0.9)
    step = np.floor((x[zone] - 0.7) / 0.05)
    f = (step + 1.0) / 5.0
    want = (1.0 - f) * up[zone] + f * (1.0 - up[zone])
    np.testing.assert_allclose(frac[zone], want, atol=1e-9)


def test_sectioned_grading_without_smoothing_is_abrupt(strip) -> None:
    t = _serpentine_table(strip)
    del t["material"]["grading"]["smoothing"]
    xy, frac = _blend_parameter(t)
    x, y = xy
    up = np.minimum(np.floor(y / 0.05), 7) / 7.0
    right = (x > 0.8) & (x < 1.6)
    np.testing.assert_allclose(frac[right], 1.0 - up[right], atol=1e-9)


@pytest.mark.parametrize(
    ("grading", "message"),
    [
        ({"sectoins": 4}, "material.grading: unknown key(s) ['sectoins']"),
        ({"sections": 1}, "material.grading.sections: must be 0 (none) or >= 2"),
        ({"sections": 0}, "material.grading.smoothing: only with sections >= 2"),
        ({"smoothing": 0, "smoothing_width": 0.1}, "smoothing_width: needs smoothing >= 1"),
    ],
)
def test_bad_sectioned_grading_is_rejected(strip, grading: dict, message: str) -> None:
    with pytest.raises(SceneError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        scene_from_dict(_serpentine_table(strip, **grading))


def _logic_table_dict(strip_table) -> dict:
    t = strip_table(
        geometry={"kind": "rectangle", "length": 0.9, "width": 0.15, "mesh_size": 0.05,
                  "mesher": "crossed"},
        monitors=[{"kind": "switched", "name": "mid", "where": {"x_min": 0.4, "x_max": 0.5}}],
        logic={"output": "mid", "inputs": {"L": {"x_max": 0.15}, "R": {"x_min": 0.75}}},
        impact={"x_max": 0.15}, time={"dt": 1e-3, "t_end": 0.15},
        stop={"all_switched": True},
    )
    return t


def test_logic_scene_round_trip_and_checks(strip) -> None:
    s = scene_from_dict(_logic_table_dict(strip))
    assert scene_from_dict(s.to_dict()) == s
    bad = _logic_table_dict(strip)
    bad["logic"] = {"output": "mid", "inputs": {"L": {"x_max": 0.15}}, "outptu": 1}
    with pytest.raises(SceneError, match=r"logic: unknown key\(s\) \['outptu'\]"):
        scene_from_dict(bad)
    bad["logic"] = {"output": "nowhere", "inputs": {"L": {"x_max": 0.15}}}
    with pytest.raises(SceneError, match=r"logic\.output: no switched monitor named 'nowhere'"):
        scene_from_dict(bad)
    bad["logic"] = {"output": "mid", "inputs": {"L": {"x_mx": 0.15}}}
    with pytest.raises(SceneError, match=r"logic.inputs.L: unknown key\(s\) \['x_mx'\]"):
        scene_from_dict(bad)


def test_logic_table_runs_every_subset(strip) -> None:
    lt = logic_table(scene_from_dict(_logic_table_dict(strip)))
    assert lt.inputs == ("L", "R")
    assert [r["mid"] for r in lt.table()] == [0, 1, 1, 1], lt.markdown()
    assert [(r["L"], r["R"]) for r in lt.table()] == [(0, 0), (1, 0), (0, 1), (1, 1)]
    assert lt.markdown().splitlines()[0] == "| L | R | mid |"


def test_profile_monitor_records_switch_times(strip) -> None:
    t = strip(monitors=[{"kind": "profile", "name": "edge",
                               "line": [[1.45, 0.0], [1.45, 0.3]]}], time__t_end=0.25,
              stop={"all_switched": True})
    s = scene_from_dict(t)
    assert scene_from_dict(s.to_dict()) == s
    from continuum.simulate import simulate

    r = simulate(s, None, progress=False)
    summ = r.monitors["edge"]
    assert summ["switched_fraction"] == 1.0
    ts = [v for v in summ["switch_times"] if v is not None]
    # a front arriving square to the edge switches it within a few steps
    assert max(ts) - min(ts) < 0.02, ts
    assert r.monitor_series["edge"].shape == (r.times.size, len(summ["s"]))
    bad = strip(monitors=[{"kind": "profile", "name": "edge"}])
    with pytest.raises(SceneError, match=r"monitors\[0\]\.line: required"):
        scene_from_dict(bad)
    bad = strip(monitors=[{"kind": "lateral", "line": [[0, 0], [1, 0]]}])
    with pytest.raises(SceneError, match="do not apply to kind = 'lateral'"):
        scene_from_dict(bad)


def test_crossed_union_mesh(strip) -> None:
    rects = [[0.0, 0.0, 0.6, 0.2], [0.0, 0.4, 0.6, 0.6], [0.6, 0.0, 0.8, 0.6],
             [0.5, 0.0, 0.7, 0.2]]  # the last overlaps two others
    t = strip(geometry={"kind": "union", "rectangles": rects, "mesh_size": 0.05,
                              "mesher": "crossed"})
    s = scene_from_dict(t)
    mesh = build_mesh(s.geometry)
    assert math.isclose(float(mesh.area.sum()), 0.12 + 0.12 + 0.12, rel_tol=1e-12)
    assert np.all(mesh.area > 0)
    # mirror symmetric about y = 0.3: every node has its mirror image
    key = {(round(x, 9), round(y, 9)) for x, y in mesh.p.T}
    assert key == {(round(x, 9), round(0.6 - y, 9)) for x, y in mesh.p.T}
    # conforming: every interior edge is shared by exactly two triangles
    e = np.sort(np.hstack([mesh.t[[0, 1]], mesh.t[[1, 2]], mesh.t[[2, 0]]]), axis=0)
    _, counts = np.unique(e, axis=1, return_counts=True)
    assert counts.max() == 2
    t["geometry"]["rectangles"] = [[0.0, 0.0, 0.63, 0.2]]
    with pytest.raises(SceneError, match="must lie on the grid"):
        scene_from_dict(t)


def test_velocity_profile_of_an_accelerating_front() -> None:
    t = np.linspace(0.0, 1.0, 401)
    x = 0.2 + t + t**2  # v = 1 + 2 t
    vp = velocity_profile(t, x, n_bins=8)
    assert vp.shape == (8, 2)
    t_mid = (-1.0 + np.sqrt(1.0 + 4.0 * (vp[:, 0] - 0.2))) / 2.0
    # a linear fit over a bin of a quadratic gives the velocity at the bin's mean time;
    # reported at the bin's mean position, which is not x(mean time) but larger by
    # var(t) of the bin (x'' = 2): up to 4e-3 m/s on this grid
    np.testing.assert_allclose(vp[:, 1], 1.0 + 2.0 * t_mid, atol=5e-3)
    assert velocity_profile(t, np.full_like(t, np.nan)).shape == (0, 2)


def test_sign_runs_skip_wiggles() -> None:
    d = np.array([0.0, 1.0, 1.0, 1.0, -0.05, 1.0, -1.0, -1.0, -1.0, 1.0, -1.0, -1.0, -1.0])
    assert _sign_runs(d) == [1, -1]


def test_design_quartic_family() -> None:
    dw = design_quartic(2237.6)
    np.testing.assert_allclose(dw.coeffs, PAPER, rtol=2e-5)
    f = design_quartic(3000.0).features
    assert abs(f.eps_s - 0.289) < 1e-4
    assert abs(f.chi_s - 3000.0) < 1.0
    with pytest.raises(ValueError, match="not bistable"):
        design_quartic(5000.0)  # open well above the barrier: no second well
    with pytest.raises(ValueError, match="not bistable"):
        design_quartic(8000.0)  # not even bounded below
