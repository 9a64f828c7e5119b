"""Front-following remeshing: conformity, area, exact transfer, no front -> no change."""

from __future__ import annotations

import numpy as np
import pytest

from continuum.adapt import (
    AdaptSettings,
    adapted_properties,
    for_scene,
    front_elements,
    interpolate_nodal,
    interpolation_weights,
    remesh,
    size_field,
    transfer,
)
from continuum.mesh import build_mesh
from continuum.scene import SceneError, scene_from_dict
from continuum.simulate import simulate
from continuum.solve import NewtonOptions, Stepper

PAPER = [585000.0, -3677630.0, 6041910.0]


def _table(**solver: object) -> dict:
    return {"schema": 1, "name": "ad",
            "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.2, "mesh_size": 0.05},
            "designs": {"p": {"quartic": PAPER}},
            "material": {"design": "p", "mu": 1e6, "beta": 200.0},
            "impact": {"x_max": 0.1}, "time": {"dt": 1e-4, "t_end": 2e-3},
            "model": {"length": 0.027}, "output": {"xt": False},
            "solver": {"adapt_mesh": True, "front_size": 0.02, **solver}}


def _edges_conforming(t: np.ndarray) -> bool:
    """Every edge is shared by at most two triangles and boundary edges form closed loops."""
    e = np.sort(np.hstack([t[[0, 1]], t[[1, 2]], t[[2, 0]]]), axis=0)
    _, counts = np.unique(e, axis=1, return_counts=True)
    if np.any(counts > 2):
        return False
    b = np.unique(e, axis=1)[:, counts == 1]
    deg = np.bincount(b.ravel())
    return bool(np.all(deg[deg > 0] == 2))  # no hanging node on the boundary


def test_remesh_is_conforming_conserves_area_and_follows_the_front():
    sc = scene_from_dict(_table())
    st = AdaptSettings(h_front=0.02, h_max=0.05, pad=0.05)
    front = np.vstack([np.full(11, 0.3), np.linspace(0.0, 0.2, 11)])
    m = remesh(sc.geometry, front, st)
    assert _edges_conforming(m.t)
    assert m.area.sum() == pytest.approx(0.6 * 0.2, rel=1e-12)  # straight boundary: exact
    h = np.sqrt(2.0 * m.area)
    c = m.centroids
    near, far = np.abs(c[0] - 0.3) < 0.04, np.abs(c[0] - 0.3) > 0.2
    # size field: h_front near, h_max far (gmsh meets a target within ~25 %)
    assert np.median(h[near]) == pytest.approx(0.02, rel=0.25)
    assert np.median(h[far]) == pytest.approx(0.05, rel=0.25)
    np.testing.assert_allclose(size_field(front[:, :1], front, st), 0.02)


def test_homogeneous_state_is_transferred_exactly():
    """An affine u (any homogeneous strain) is carried to the new mesh to round-off."""
    sc = scene_from_dict(_table())
    st = AdaptSettings(h_front=0.02, h_max=0.05, pad=0.05)
    old = remesh(sc.geometry, np.zeros((2, 0)), st)
    new = remesh(sc.geometry, np.array([[0.2], [0.1]]), st)
    F = np.array([[0.21, 0.03], [-0.01, 0.19]])
    u0 = np.zeros(2 * old.n_nodes)
    u0[0::2], u0[1::2] = F[0] @ old.p, F[1] @ old.p
    props_old, props_new = adapted_properties(sc, old), adapted_properties(sc, new)
    a = Stepper(old, props_old, 0.0, u0)
    b, _ = transfer(a, new, props_new, 0.0, NewtonOptions(), None)
    # u follows the interpolated phi, which is the old balanced phi (a solve, 1e-9 of
    # eps_vol = 0.2 here): u is exact to that, ~1e-9 m on a 0.6 m strip
    np.testing.assert_allclose(b.u[0::2], F[0] @ new.p, atol=1e-8)
    np.testing.assert_allclose(b.u[1::2], F[1] @ new.p, atol=1e-8)
    g = b.g
    np.testing.assert_allclose(g[0], 0.21, atol=1e-8)
    np.testing.assert_allclose(g[2], 0.02, atol=1e-8)
    # energy per area unchanged: a homogeneous state's energy is area * W, area conserved
    assert b.stored_energy() == pytest.approx(a.stored_energy(), rel=1e-10)
    np.testing.assert_allclose(b.phi, 0.5 * (0.21 + 0.19), atol=1e-9)


def test_state_without_a_front_triggers_no_refinement():
    """No impact: the open strip is an equilibrium, no element is in a front, no remesh."""
    t = _table()
    del t["impact"]
    res = simulate(scene_from_dict(t), progress=False)
    ad = res.solver_stats["adapt"]
    assert ad["remeshes"] == 0
    assert ad["n_elems_final"] == build_mesh(scene_from_dict(t).geometry).n_elems
    assert not np.any(front_elements(res.mesh, res.eps_vol, res.props.eps_open))


def test_front_run_remeshes_and_reports():
    """A front from the impact: refined where it runs, energy change per remesh recorded."""
    res = simulate(scene_from_dict(_table()), progress=False)
    assert not res.outcome.failed
    ad = res.solver_stats["adapt"]
    assert ad["n_elems_initial"] > build_mesh(scene_from_dict(_table()).geometry).n_elems
    assert len(ad["transfers"]) == ad["remeshes"]
    for r in ad["transfers"]:
        assert np.isfinite(r["energy_change"])
    assert np.all(np.isfinite(res.front_positions[1:]))


def test_adapt_needs_a_front_size_or_a_length():
    t = _table()
    del t["model"]
    del t["solver"]["front_size"]
    with pytest.raises(SceneError, match="front_size"):
        for_scene(scene_from_dict(t))
    t = _table()
    t["geometry"]["mesher"] = "crossed"
    with pytest.raises(SceneError, match="mesher"):
        for_scene(scene_from_dict(t))
    with pytest.raises(SceneError, match="front_size"):
        for_scene(scene_from_dict(_table(front_size=0.5)))


def test_transfer_energy_change_is_bounded():
    """A running front remeshed mid-run changes the stored energy by < 0.5 % per remesh.

    The bound: phi interpolated, u projected onto it (``project_displacement``); measured
    +0.05 to +0.23 % per remesh on the 1 m strip at h_front = ell/2 (plain interpolation of
    u with phi rebalanced: +1.4 %, ``docs/continuum_adapt.md``). The initial transient is
    not remeshed: the initial mesh is refined around the initial state's own front.
    """
    t = _table(accuracy=0.05)
    t["time"].update(dt=1e-3, t_end=8e-3)
    res = simulate(scene_from_dict(t), progress=False)
    assert not res.outcome.failed
    ad = res.solver_stats["adapt"]
    assert ad["remeshes"] >= 1
    assert ad["transfers"][0]["t"] > 5e-4  # not in the initial transient
    for r in ad["transfers"]:
        assert abs(r["energy_change_rel"]) < 5e-3


def test_projection_beats_interpolation_on_a_front():
    """Projecting u onto the interpolated phi beats interpolating u (the former transfer).

    Both on the same front state and new mesh; the stored energy is the measure.
    """
    t = _table()
    t["time"]["t_end"] = 1.5e-3
    sc = scene_from_dict(t)
    res = simulate(sc, progress=False)
    old = Stepper(res.mesh, res.props, 0.0, res.u)
    st = AdaptSettings(h_front=0.02, h_max=0.05, pad=0.1)
    mask = front_elements(res.mesh, res.eps_vol, res.props.eps_open)
    new_mesh = remesh(sc.geometry, res.mesh.centroids[:, mask] + np.array([[0.013], [0.0]]), st)
    props = adapted_properties(sc, new_mesh)
    e0 = old.stored_energy()
    proj, _ = transfer(old, new_mesh, props, 0.0, NewtonOptions(), None)
    w = interpolation_weights(old.mesh, new_mesh.p)
    interp = Stepper(new_mesh, props, 0.0, interpolate_nodal(w, old.u, 2))  # phi rebalanced
    d_proj = abs(proj.stored_energy() / e0 - 1.0)
    d_interp = abs(interp.stored_energy() / e0 - 1.0)
    assert d_proj < 0.5 * d_interp
    assert d_proj < 5e-3


def test_outputs_across_remeshes(tmp_path):
    """Snapshots and VTU frames of an adaptive run are each drawn on their own mesh.

    (The snapshot figure used the final mesh for every frame: a shape error after the
    first remesh.)
    """
    t = _table(accuracy=0.05)
    t["time"].update(dt=1e-3, t_end=8e-3)
    t["output"] = {"xt": True, "vtu": True, "every": 5, "snapshots": [1e-3, 8e-3]}
    res = simulate(scene_from_dict(t), tmp_path, progress=False)
    assert res.solver_stats["adapt"]["remeshes"] >= 1
    assert (tmp_path / "snapshots.png").stat().st_size > 0
    pvd = (tmp_path / "fields.pvd").read_text()
    assert pvd.count("<DataSet") >= 2


def test_arrival_time_survives_remeshes():
    """An arrival monitor reports the first step its point switched, not the last remesh.

    (Rebuilding the monitors on a new mesh reset the arrival: every branch of the adaptive
    comb reported the time of the last remesh after it had switched.)
    """
    t = _table(accuracy=0.1)
    t["time"].update(dt=1e-3, t_end=0.02)
    t["monitors"] = [{"kind": "arrival", "name": "mid", "at": [0.3, 0.1]}]
    res = simulate(scene_from_dict(t), progress=False)
    ad = res.solver_stats["adapt"]
    arrived = res.monitors["mid"]["time"]
    assert arrived is not None
    # the paper quartic's open well: the larger root of chi'(e) / e = 2 c2 + 3 c3 e + 4 c4 e^2
    eps_open = max(np.roots([4.0 * PAPER[2], 3.0 * PAPER[1], 2.0 * PAPER[0]]).real)
    first = int(np.argmax(res.monitor_series["mid"] < 0.5 * eps_open))
    assert first > 0
    assert arrived == res.times[first]
    # remeshes happened after the arrival (the case that reset it)
    assert max(r["t"] for r in ad["transfers"]) > arrived
