"""Design lines: gmsh meshes and remeshes conform to the scenes' design boundaries and defects."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from continuum.adapt import (
    AdaptSettings,
    MeshAdapter,
    adapt,
    adapted_properties,
    for_scene,
    remesh,
)
from continuum.mesh import (
    ON_LINE_RTOL,
    build_mesh,
    defect_bars,
    design_lines,
    element_properties,
    straddling_elements,
)
from continuum.model import CSTMesh
from continuum.scene import load_scene, scene_from_dict
from continuum.solve import Stepper

SCENES = Path(__file__).parents[2] / "scenes" / "length"  # the adaptive length-model scenes
PAPER = [585000.0, -3677630.0, 6041910.0]


def _gmsh(name: str, h: float):
    """A shipped scene on a gmsh mesh of size ``h``."""
    sc = load_scene(SCENES / f"{name}.toml")
    return dataclasses.replace(sc, geometry=dataclasses.replace(sc.geometry, mesher="gmsh",
                                                                mesh_size=h))


def _sorted(lines):
    return sorted(tuple(round(v, 9) for v in (*a, *b)) for a, b in lines)


def test_design_lines_of_the_layered_scenes():
    # bending: 4 layers over the 0.3 m width -> 3 boundaries across the whole length
    assert _sorted(design_lines(_gmsh("bending", 0.075))) == [
        (0.0, y, 2.4, y) for y in (0.075, 0.15, 0.225)]
    # serpentine: 6 layers of 0.05 m (5 boundaries), 4 sections of 0.6 m; each of the 3
    # section boundaries has a 0.15 m smoothing zone of 3 steps -> 4 cuts, none at the
    # section boundary itself (the zone's blend has no jump there)
    lines = _sorted(design_lines(_gmsh("serpentine", 0.05)))
    horiz = [s for s in lines if s[1] == s[3]]
    vert = [s for s in lines if s[0] == s[2]]
    assert horiz == [(0.0, y, 2.4, y) for y in (0.05, 0.1, 0.15, 0.2, 0.25)]
    xs = [s[0] for s in vert]
    want = [xb + d for xb in (0.6, 1.2, 1.8) for d in (-0.075, -0.025, 0.025, 0.075)]
    np.testing.assert_allclose(xs, want, atol=1e-12)
    assert all(s[1] == 0.0 and s[3] == 0.3 for s in vert)
    # OR gate: the barrier band's two edges across the bounds (y in [0, 0.9]; the parts
    # between the inputs lie outside the shape and are dropped when embedded) + the defect
    assert _sorted(design_lines(_gmsh("or_gate", 0.05))) == [
        (1.6, 0.0, 1.6, 0.9), (1.7, 0.0, 1.7, 0.9), (1.8, 0.35, 1.8, 0.55)]


def test_box_and_polygon_selectors_clipped_to_the_bounds():
    t = {"schema": 1, "name": "p",
         "geometry": {"kind": "rectangle", "length": 1.0, "width": 0.4, "mesh_size": 0.1},
         "designs": {"p": {"quartic": PAPER}},
         "material": {"design": "p", "mu": 1e6, "beta": 200.0},
         "regions": [{"design": "p", "where": {"x_min": 0.5, "y_max": 0.2}},
                     {"design": "p", "where": {"polygon": [[0.2, -0.1], [0.3, 0.3],
                                                           [0.1, 0.3]]}}],
         "time": {"dt": 1e-3, "t_end": 1e-2}}
    lines = _sorted(design_lines(scene_from_dict(t)))
    assert (0.5, 0.0, 0.5, 0.2) in lines  # x_min edge, from the bounds' y_min up to y_max
    assert (0.5, 0.2, 1.0, 0.2) in lines  # y_max edge, from x_min to the bounds' x_max
    assert (0.1, 0.3, 0.3, 0.3) in lines  # polygon top edge
    # the polygon's edge from (0.2, -0.1) is clipped at y = 0: (0.225, 0) to (0.3, 0.3)
    assert (0.225, 0.0, 0.3, 0.3) in lines
    assert all(min(s[1], s[3]) >= 0.0 for s in lines)


@pytest.mark.parametrize(("name", "h"), [("serpentine", 0.1), ("or_gate", 0.1)])
def test_gmsh_mesh_and_remesh_conform_to_the_lines(name, h):
    sc = _gmsh(name, h)
    lines = design_lines(sc)
    area = sc.geometry.area
    plain = build_mesh(sc.geometry)
    assert np.any(straddling_elements(plain, lines))  # the check sees a cut layer
    m = build_mesh(sc.geometry, lines=lines)
    st = AdaptSettings(h_front=0.02, h_max=h, pad=0.08)
    r = remesh(sc.geometry, np.array([[0.9, 1.7], [0.2, 0.45]]), st, lines)
    for mesh in (m, r):
        assert not np.any(straddling_elements(mesh, lines))
        assert mesh.area.sum() == pytest.approx(area, rel=1e-12)  # nothing added outside
        # every element's design is that of the points just inside each of its edges
        props = adapted_properties(sc, mesh).coeffs
        c = mesh.centroids
        for i, j in ((0, 1), (1, 2), (2, 0)):
            mid = 0.5 * (mesh.p[:, mesh.t[i]] + mesh.p[:, mesh.t[j]])
            pc = _coeffs_at(sc, mid + 1e-3 * (c - mid))
            np.testing.assert_array_equal(pc, props)


def _coeffs_at(sc, xy):
    """Coefficients the scene assigns at points ``xy`` (2, n): tiny triangles there."""
    d = 1e-9
    n = xy.shape[1]
    dx, dy = np.array([[d], [0.0]]), np.array([[0.0], [d]])
    p = np.hstack([xy, xy + dx, xy + dy]) - d / 3.0
    t = np.vstack([np.arange(n), n + np.arange(n), 2 * n + np.arange(n)])
    return adapted_properties(sc, CSTMesh.from_arrays(p, t)).coeffs


def _or_gate(h: float = 0.1):
    return _gmsh("or_gate", h)


def _bar_geometry(mesh, nodes):
    x = mesh.p[:, nodes]  # (2, 2, n_bars)
    return x, np.linalg.norm(x[:, 1] - x[:, 0], axis=0)


@pytest.mark.parametrize("front", [np.array([[1.8], [0.45]]), np.zeros((2, 0))])
def test_defect_bars_lie_exactly_on_the_polyline_after_a_remesh(front):
    """Refined at the defect or coarsened away from it: the bars are the edges on it."""
    sc = _or_gate()
    lines = design_lines(sc)
    st = AdaptSettings(h_front=0.01, h_max=0.1, pad=0.05)
    mesh = remesh(sc.geometry, front, st, lines)
    props = adapted_properties(sc, mesh)
    nodes, ea = defect_bars(sc, mesh, props)
    x, length = _bar_geometry(mesh, nodes)
    np.testing.assert_allclose(x[0], 1.8, atol=1e-12)  # no parallel edge next to the line
    assert np.all((x[1] >= 0.35 - 1e-12) & (x[1] <= 0.55 + 1e-12))
    assert length.sum() == pytest.approx(0.2, rel=1e-12)  # the whole polyline, once
    # a chain: count = polyline length / edge size
    h = 0.01 if front.size else 0.1
    assert nodes.shape[1] == pytest.approx(0.2 / h, rel=0.5)
    assert np.all(np.bincount(nodes.ravel())[np.unique(nodes)] <= 2)
    np.testing.assert_allclose(ea, 1000.0 * 1e6 * 0.1)
    if front.size:  # the old rule (nodes within mesh_size / 2) catches a band of edges
        near = np.abs(mesh.p[0] - 1.8) <= 0.05
        band = np.sum(near[mesh.t[[0, 1, 2]]].sum(axis=0) >= 2)
        assert band > 3 * nodes.shape[1]
    assert ON_LINE_RTOL < 1e-3


def test_bar_stiffness_and_rest_state_survive_a_remesh():
    """A strained defect keeps its energy EA l eps^2 / 2 over a remesh (not reset to zero)."""
    t = {"schema": 1, "name": "d",
         "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.2, "mesh_size": 0.05},
         "designs": {"p": {"quartic": PAPER}},
         "material": {"design": "p", "mu": 1e6, "beta": 200.0},
         "defects": [{"polyline": [[0.45, 0.05], [0.45, 0.15]], "stiffness": 1e5}],
         "time": {"dt": 1e-4, "t_end": 2e-3},
         "solver": {"adapt_mesh": True, "front_size": 0.01}}
    sc = scene_from_dict(t)
    adapter = for_scene(sc)
    assert isinstance(adapter, MeshAdapter)  # defects are accepted with adapt_mesh
    assert ((0.45, 0.05), (0.45, 0.15)) in adapter.lines
    mesh0 = build_mesh(sc.geometry, lines=adapter.lines)
    props0 = element_properties(sc, mesh0)
    u0 = np.zeros(2 * mesh0.n_nodes)
    stepper = Stepper(mesh0, props0, 0.0, u0, bars=defect_bars(sc, mesh0, props0))
    adapter.bar_rest = (mesh0, u0)
    eps = 0.01  # uniform stretch along y: the line's bars all strained by eps
    u = np.zeros_like(u0)
    u[1::2] = eps * mesh0.p[1]
    stepper.x = u
    want = 0.5 * 1e5 * 0.1 * eps**2  # EA l eps^2 / 2, independent of the subdivision
    assert stepper._bar_terms(u)[0] == pytest.approx(want, rel=1e-10)
    _, _, new, _ = adapt(adapter, 0.0, np.array([[0.45], [0.1]]), stepper, None)
    assert new.bars[0].shape[1] > stepper.bars[0].shape[1]  # refined: more, shorter bars
    assert new._bar_terms(new.x)[0] == pytest.approx(want, rel=1e-9)


def test_or_gate_scene_with_adapt_is_accepted():
    sc = _or_gate(0.05)
    sc = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, accuracy=0.05,
                                                            adapt_mesh=True))
    adapter = for_scene(sc)
    assert adapter is not None
    assert len(adapter.lines) == 3
