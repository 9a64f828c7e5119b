"""The lattice of cells: geometry of the blocks, Eq. 5 on them, selection by unit, bad input."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from continuum.lattice import Lattice, LatticeUnit, lattice_cells
from continuum.mesh import build_mesh, element_properties
from continuum.model import CSTMesh, energy_density
from continuum.scene import SceneError, scene_from_dict
from continuum.simulate import initial_displacement
from continuum.solve import Stepper

L = 0.027  # [m] the paper's cell size
QUARTIC = [585000.0, -3677630.0, 6041910.0]

BASE = {
    "schema": 1,
    "name": "lattice-test",
    "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.15},
    "designs": {"paper": {"quartic": QUARTIC}},
    "material": {"design": "paper", "mu": 1.0e6, "beta": 200.0},
    "impact": {"x_max": 0.1},
    "time": {"dt": 1.0e-3, "t_end": 0.01},
    "model": {"kind": "lattice", "cell_size": L},
}


def _scene(geometry=None, model=None, **tables):
    d = copy.deepcopy(BASE)
    if geometry is not None:
        d["geometry"] = geometry
    if model is not None:
        d["model"].update(model)
    d.update(tables)
    return scene_from_dict(d)


def _mesh(scene):
    """The lattice scene's cells as a mesh."""
    return build_mesh(scene.geometry, lattice=scene.model.lattice)


def _key(xy: np.ndarray) -> np.ndarray:
    """Points ``(2, n)`` as complex numbers in units of L, rounded (for sets and sorting)."""
    return np.round(xy[0] / L, 9) + 1j * np.round(xy[1] / L, 9)


def _edges(mesh: CSTMesh) -> np.ndarray:
    e = np.sort(np.hstack([mesh.t[[0, 1]], mesh.t[[1, 2]], mesh.t[[2, 0]]]), axis=0)
    return np.unique(e, axis=1)


@pytest.mark.parametrize("theta", [0.0, 15.0, 30.0, -42.0])
def test_blocks_are_equilateral_with_edges_along_the_lattice_directions(theta):
    mesh = _mesh(_scene(model={"orientation": theta}))
    e = _edges(mesh)
    d = mesh.p[:, e[1]] - mesh.p[:, e[0]]
    np.testing.assert_allclose(np.hypot(*d), L, rtol=1e-12)
    ang = np.degrees(np.arctan2(d[1], d[0])) - theta
    ang = np.mod(ang, 60.0)  # R1, R2, R3 are 60 degrees apart
    assert np.all((np.abs(ang) < 1e-9) | (np.abs(ang - 60.0) < 1e-9)), "edge off the lattice"
    np.testing.assert_allclose(mesh.area, math.sqrt(3.0) / 4.0 * L**2, rtol=1e-12)


def test_affine_patch_test_is_exact():
    """An affine displacement gives the same strain in every cell (to round-off)."""
    mesh = _mesh(_scene(model={"orientation": 15.0}))
    H = np.array([[0.03, -0.01], [0.02, 0.05]])
    u = (H @ mesh.p).T.ravel()
    g = mesh.strain(u)
    expect = np.array([H[0, 0], H[1, 1], H[0, 1] + H[1, 0]])
    np.testing.assert_allclose(g, np.broadcast_to(expect[:, None], g.shape), atol=1e-13)


@pytest.mark.parametrize(("ev", "shear"), [(0.12, 0.0), (0.289, 0.0), (0.05, 0.02)])
def test_homogeneous_energy_is_area_times_3chi_plus_deviatoric(ev, shear):
    scene = _scene()
    mesh = build_mesh(scene.geometry, lattice=scene.model.lattice)
    props = element_properties(scene, mesh)
    F = np.array([[ev + shear, 0.0], [0.0, ev - shear]])
    g = mesh.strain((F @ mesh.p).T.ravel())
    total = float(mesh.area @ energy_density(props, g))
    c2, c3, c4 = QUARTIC
    chi = c2 * ev**2 + c3 * ev**3 + c4 * ev**4
    dev = 0.375 * 1.0e6 * 2.0 * shear**2  # (3/8) mu eps_dev : eps_dev
    area = mesh.n_elems * math.sqrt(3.0) / 4.0 * L**2
    assert total == pytest.approx(area * (3.0 * chi + dev), rel=1e-12)


def test_rhombus_and_supercell_units_are_whole():
    for unit, blocks in (("rhombus", 2), ("supercell", 4)):
        mesh = _mesh(_scene(model={"unit": unit, "orientation": 30.0}))
        _, counts = np.unique(_key(mesh.sites), return_counts=True)
        assert np.all(counts == blocks), f"{unit}: units with {set(counts.tolist())} blocks"
        assert LatticeUnit(unit).blocks == blocks


def test_strip_rows_are_straight_and_counted():
    """R1 along x: 0.15 m / (sqrt(3)/2 L) = 6.4 rows; whole rhombi by centroid keep 6."""
    mesh = _mesh(_scene())
    row = math.sqrt(3.0) / 2.0 * L
    y = mesh.p[1]
    np.testing.assert_allclose(np.unique(np.round(y / row, 9)), np.arange(7), atol=1e-9)
    assert y.min() == pytest.approx(0.0, abs=1e-15)
    assert y.max() == pytest.approx(6 * row, rel=1e-12)


def test_lattice_equals_eq5_on_the_same_triangles_built_by_hand():
    """The same blocks written out by hand give the same mesh and the same steps."""
    scene = _scene(geometry={"kind": "rectangle", "length": 0.2, "width": 0.05})
    mesh = build_mesh(scene.geometry, lattice=scene.model.lattice)
    # by hand: rows j = 0, 1 (centroids at 0.25 and 0.75 row heights < 0.05 m)
    a1, a2 = np.array([L, 0.0]), np.array([0.5 * L, math.sqrt(3.0) / 2.0 * L])
    tris = []
    for j in range(2):
        for i in range(-3, 10):
            c = (i + 0.5) * a1 + (j + 0.5) * a2
            if 0.0 <= c[0] <= 0.2 and 0.0 <= c[1] <= 0.05:
                n = [i * a1 + j * a2, (i + 1) * a1 + j * a2, i * a1 + (j + 1) * a2,
                     (i + 1) * a1 + (j + 1) * a2]
                tris += [(n[0], n[1], n[2]), (n[1], n[3], n[2])]
    pts = np.unique(np.round(np.array([q for tri in tris for q in tri]), 12), axis=0)
    index = {tuple(q): k for k, q in enumerate(pts)}
    t = np.array([[index[tuple(np.round(q, 12))] for q in tri] for tri in tris]).T
    hand = CSTMesh.from_arrays(pts.T.copy(), t, sites=None)
    np.testing.assert_array_equal(np.sort(_key(mesh.centroids)), np.sort(_key(hand.centroids)))

    def run(m: CSTMesh) -> tuple[float, float]:
        props = element_properties(scene, m)
        target = np.where(m.centroids[0] < 0.05, 0.0, props.eps_open)
        st = Stepper(m, props, 0.0, initial_displacement(m, target), scene.solver.options())
        for _ in range(5):
            st.step(1.0e-3)
        ev = 0.5 * (st.g[0] + st.g[1])
        return st.stored_energy(), float(m.area @ ev)

    np.testing.assert_allclose(run(mesh), run(hand), rtol=1e-9)


def test_cells_selected_by_polygon_and_union():
    poly = _scene(geometry={"kind": "polygon", "vertices": [[0, 0], [0.4, 0], [0.0, 0.2]]})
    mesh = build_mesh(poly.geometry, lattice=poly.model.lattice)
    assert poly.geometry.contains(mesh.sites, 1e-12).all()
    area = 0.5 * 0.4 * 0.2
    assert mesh.n_elems * math.sqrt(3.0) / 4.0 * L**2 == pytest.approx(area, rel=0.15)
    union = _scene(geometry={"kind": "union",
                             "rectangles": [[0, 0, 0.6, 0.1], [0.4, 0.0, 0.6, 0.4]]})
    um = build_mesh(union.geometry, lattice=union.model.lattice)
    inside = union.geometry.contains(um.sites, 1e-12)
    assert inside.all()
    arm = um.sites[1] > 0.15
    assert np.all(um.sites[0, arm] >= 0.4 - 1e-12), "cells of the arm outside its rectangle"


def test_designs_and_impact_follow_the_unit():
    """A region edge through a rhombus never splits it: both blocks get the same design."""
    scene = _scene(regions=[{"where": {"x_max": 0.3}, "design": "soft"}],
                   designs={"paper": {"quartic": QUARTIC},
                            "soft": {"quartic": [0.5 * c for c in QUARTIC]}})
    mesh = build_mesh(scene.geometry, lattice=scene.model.lattice)
    props = element_properties(scene, mesh)
    split = (mesh.centroids[0] <= 0.3) != (mesh.sites[0] <= 0.3)
    assert np.any(split), "the region edge cuts no rhombus: the test checks nothing"
    site = _key(mesh.sites)
    for s in np.unique(site):
        assert np.unique(props.coeffs[0, site == s]).size == 1


@pytest.mark.parametrize(("model", "geometry", "solver", "match"), [
    ({"cell_size": 0.0}, None, None, "model.cell_size"),
    ({"cell_size": -0.01}, None, None, "model.cell_size"),
    ({"orientation": 200.0}, None, None, "model.orientation"),
    ({"unit": "hexagon"}, None, None, "model.unit"),
    ({"length": 0.027}, None, None, "model.length"),
    ({"cell_size": 1.0}, None, None, "model.cell_size"),
    (None, {"kind": "rectangle", "length": 0.6, "width": 0.15, "mesh_size": 0.02}, None,
     "geometry.mesh_size"),
    (None, {"kind": "rectangle", "length": 0.6, "width": 0.15, "mesher": "crossed"}, None,
     "geometry.mesher"),
    (None, None, {"adapt_mesh": True, "accuracy": 0.05}, "solver.adapt_mesh"),
    (None, None, {"front_size": 0.01}, "solver.front_size"),
])
def test_bad_lattice_input_is_refused(model, geometry, solver, match):
    kw = {} if solver is None else {"solver": solver}
    with pytest.raises(SceneError, match=match):
        _scene(geometry=geometry, model=model, **kw)


def test_continuum_model_refuses_lattice_keys():
    d = copy.deepcopy(BASE)
    d["model"] = {"kind": "continuum", "cell_size": L}
    d["geometry"]["mesh_size"] = 0.02
    with pytest.raises(SceneError, match="model: unknown key"):
        scene_from_dict(d)


def test_lattice_scene_round_trips():
    scene = _scene(model={"orientation": 15.0, "unit": "supercell"})
    again = scene_from_dict(scene.to_dict())
    assert again == scene
    assert "mesh_size" not in scene.to_dict()["geometry"]
    assert scene.to_dict()["model"] == {"kind": "lattice", "cell_size": L, "orientation": 15.0,
                                        "unit": "supercell"}


def test_the_model_owns_the_lattice_and_build_mesh_takes_it():
    import dataclasses

    scene = _scene(model={"orientation": 15.0})
    g = scene.geometry
    assert not hasattr(g, "lattice")  # one owner: Model.lattice
    assert (g.mesher, g.mesh_size) == ("lattice", L)
    with pytest.raises(SceneError, match="lattice: a geometry with mesher = 'lattice'"):
        build_mesh(g)  # the cells need the model's lattice
    meshed = dataclasses.replace(g, mesher="gmsh", mesh_size=0.05)
    with pytest.raises(SceneError, match="lattice: a geometry with mesher = 'lattice'"):
        build_mesh(meshed, lattice=scene.model.lattice)  # a mesh takes no lattice
    with pytest.raises(SceneError, match="geometry: a lattice model's geometry"):
        dataclasses.replace(scene, geometry=meshed)
    with pytest.raises(SceneError, match=r"mesh_size = model\.cell_size"):
        dataclasses.replace(scene, geometry=dataclasses.replace(g, mesh_size=2 * L))


def test_lattice_cells_of_nothing_is_empty():
    p, t, s = lattice_cells(Lattice(1.0), (0.0, 0.0, 1.0, 1.0),
                            lambda xy, tol: np.zeros(xy.shape[1], dtype=bool))
    assert t.shape == (3, 0)
    assert s.shape == (2, 0)
    assert p.shape == (2, 0)


def test_summary_says_which_model_ran_on_how_many_cells(tmp_path):
    import json

    from continuum.simulate import simulate

    scene = _scene(time={"dt": 1.0e-3, "t_end": 0.003})
    res = simulate(scene, tmp_path, progress=False)
    model = json.loads((tmp_path / "summary.json").read_text())["model"]
    assert model["kind"] == "lattice"
    assert model["cells"] == res.mesh.n_elems == _mesh(scene).n_elems
    assert (model["cell_size"], model["orientation"], model["unit"]) == (L, 0.0, "rhombus")
    assert "lattice of cells" in model["description"]
