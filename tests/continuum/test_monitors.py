from __future__ import annotations

import math

import numpy as np
import pytest

from continuum.mesh import _crossed_mesh
from continuum.model import CSTMesh, ElementProperties
from continuum.monitors import MonitorSet
from continuum.observables import Probe
from continuum.scene import Monitor, SceneError, scene_from_dict


def _setup(monitors):
    mesh = CSTMesh.from_arrays(*_crossed_mesh(2.0, 0.4, 0.1))
    n = mesh.n_elems
    props = ElementProperties(np.tile([[585000.0], [-3677630.0], [6041910.0]], n),
                              np.full(n, 1e6), np.full(n, 200.0), np.full(n, 0.289))
    probe = Probe(mesh, (0.0, 0.2), (2.0, 0.2), 0.05)
    return mesh, MonitorSet(tuple(monitors), mesh, props, probe)


def test_bend_angle_of_a_circular_bend():
    mesh, ms = _setup([Monitor("bend_angle", name="b")])
    # small-strain pure bending: faces x = 0 and x = 2 rotate by -/+ kappa x
    kappa = 0.05
    x, y = mesh.p
    u = np.empty(2 * mesh.n_nodes)
    u[0::2] = -kappa * (x - 1.0) * (y - 0.2)
    u[1::2] = 0.5 * kappa * (x - 1.0) ** 2
    ms.record(mesh, u, np.zeros(mesh.n_elems), 0.0)
    got = ms.summary(np.array([0.0]))["b"]["signed_deg"]
    # face normals turn by atan(kappa * 1) each way
    assert got == pytest.approx(math.degrees(2 * math.atan(kappa)), rel=1e-9)


def test_bend_angle_ignores_the_rigid_rotation_of_the_frame():
    # the overdamped continuum holds no rigid rotation; a face stretched by eps_s = 0.289
    # (the open state) must not turn the frame's rotation into a bend. The angle between
    # the lines through the deformed nodes x + u would: omega (1 - 1/1.289) = 0.45 deg here
    mesh, ms = _setup([Monitor("bend_angle", name="b")])
    kappa, eps_s, omega = 0.05, 0.289, 0.035
    x, y = mesh.p
    u = np.empty(2 * mesh.n_nodes)
    u[0::2] = -kappa * (x - 1.0) * (y - 0.2)
    u[1::2] = 0.5 * kappa * (x - 1.0) ** 2 + eps_s * (y - 0.2) * x / 2.0  # right face open
    rigid = np.empty_like(u)
    rigid[0::2], rigid[1::2] = -omega * y, omega * x
    for w in (u, u + rigid):
        ms.record(mesh, w, np.zeros(mesh.n_elems), 0.0)
    a, b = ms.series()["b"]
    assert a == pytest.approx(math.degrees(2 * math.atan(kappa)), rel=1e-9)
    # second order in omega only: atan(kappa - omega) - atan(-kappa - omega) = 2 atan(kappa)
    # (1 - 1.2e-3); 0.01 deg against the deformed-node angle's 0.45 deg
    assert abs(b - a) < 0.01, (a, b)


def test_arrival_and_switched_and_lateral():
    mesh, ms = _setup([Monitor("arrival", name="a", at=(1.9, 0.2)),
                       Monitor("switched", name="s",
                               where=scene_from_dict_box({"x_min": 1.0})),
                       Monitor("lateral", name="l")])
    x = mesh.centroids[0]
    u = np.zeros(2 * mesh.n_nodes)
    u[1::2] = 0.01 * np.cos(2 * np.pi * mesh.p[0] / 2.0)  # symmetric: no rigid part
    for k, t in enumerate((0.0, 0.1, 0.2)):
        front = (0.1, 1.05, 1.95)[k]
        ev = np.where(x < front, 0.0, 0.289)
        ms.record(mesh, u, ev, t)
    out = ms.summary(np.array([0.0, 0.1, 0.2]))
    assert out["a"]["time"] == pytest.approx(0.2)
    assert out["s"]["final_fraction"] > 0.9
    # front at 1.05: of the column of cells [1.0, 1.1] only the left quarter triangles switched
    assert ms.series()["s"][1] == pytest.approx(0.025, abs=1e-12)
    assert out["s"]["switched"]
    assert out["l"]["sign_changes"] == 2


def scene_from_dict_box(table):
    from continuum.scene import Box

    return Box.from_table(table, "where")


def test_monitor_keys_are_checked(strip):
    t = strip()
    t["monitors"] = [{"kind": "arrival"}]
    with pytest.raises(SceneError, match=r"monitors\[0\]\.at: required"):
        scene_from_dict(t)
    t["monitors"] = [{"kind": "bend_angle", "at": [0.0, 0.0]}]
    with pytest.raises(SceneError, match="do not apply"):
        scene_from_dict(t)
    t["monitors"] = [{"kind": "bend", "name": "x"}]
    with pytest.raises(SceneError, match=r"monitors\[0\]\.kind: must be one of"):
        scene_from_dict(t)


def test_every_kind_has_one_recorder_class():
    from continuum.monitors import MONITOR_KINDS, MONITORS, Recorder

    assert MONITOR_KINDS == ("bend_angle", "arrival", "switched", "lateral", "profile")
    for kind, cls in MONITORS.items():
        assert issubclass(cls, Recorder), cls
        assert cls.kind == kind, (kind, cls)
    # each TOML key belongs to one kind
    keys = [c.key for c in MONITORS.values() if c.key is not None]
    assert sorted(keys) == ["at", "line", "where"]


@pytest.mark.parametrize("table", [
    {"kind": "bend_angle", "name": "b"},
    {"kind": "arrival", "at": [1.9, 0.2]},
    {"kind": "switched", "name": "s", "where": {"x_min": 1.0}},
    {"kind": "lateral"},
    {"kind": "profile", "line": [[2.0, 0.0], [2.0, 0.4]]},
])
def test_monitor_table_round_trips(table):
    m = Monitor.from_table(table, "monitors[0]")
    assert m.to_dict() == table
    assert Monitor.from_table(m.to_dict(), "monitors[0]") == m


def test_monitor_set_carries_histories_to_a_new_mesh():
    from continuum.monitors import Arrival, Lateral, Profile

    specs = [Monitor("arrival", name="a", at=(1.9, 0.2)), Monitor("lateral", name="l"),
             Monitor("profile", name="p", line=((2.0, 0.0), (2.0, 0.4)))]
    mesh, ms = _setup(specs)
    u = np.zeros(2 * mesh.n_nodes)
    u[1::2] = 0.01 * np.cos(2 * np.pi * mesh.p[0] / 2.0)
    ms.record(mesh, u, np.zeros(mesh.n_elems), 0.3)
    fine = CSTMesh.from_arrays(*_crossed_mesh(2.0, 0.4, 0.05))
    n = fine.n_elems
    props = ElementProperties(np.tile([[585000.0], [-3677630.0], [6041910.0]], n),
                              np.full(n, 1e6), np.full(n, 200.0), np.full(n, 0.289))
    new = MonitorSet(tuple(specs), fine, props, Probe(fine, (0.0, 0.2), (2.0, 0.2), 0.05))
    new.carry(ms, fine)
    a, lat, p = new.items
    assert isinstance(a, Arrival)
    assert a.arrived == pytest.approx(0.3)
    assert isinstance(lat, Lateral)
    assert lat.deflection == ms.items[1].deflection
    old_p = ms.items[2]
    assert isinstance(p, Profile)
    assert isinstance(old_p, Profile)
    # the profile keeps its samples (the old spacing) and their thresholds
    np.testing.assert_allclose(p.probe.s, old_p.probe.s, atol=1e-12)
    assert p.threshold is old_p.threshold
    assert all(b.values is c.values for b, c in zip(new.items, ms.items, strict=True))
