"""Invariants of the front-following remesher: conformity, area, exact transfer, no front.

Refinement and coarsening are the same operation here (a new gmsh mesh from a size field
around the front, ``continuum/adapt.py``), so each invariant is checked on a sequence of
meshes whose front moves: refined around the new front, coarsened where it has left.
"""

from __future__ import annotations

import numpy as np
import pytest

from continuum.adapt import (
    AdaptSettings,
    MeshAdapter,
    adapted_properties,
    front_elements,
    interpolate_nodal,
    interpolation_weights,
    projector,
    remesh,
    transfer,
)
from continuum.model import CSTMesh
from continuum.scene import scene_from_dict
from continuum.solve import NewtonOptions, Stepper

PAPER = [585000.0, -3677630.0, 6041910.0]
L, W = 0.6, 0.2
ST = AdaptSettings(h_front=0.015, h_max=0.05, pad=0.04)


def _scene():
    return scene_from_dict({
        "schema": 1, "name": "inv",
        "geometry": {"kind": "rectangle", "length": L, "width": W, "mesh_size": 0.05},
        "designs": {"p": {"quartic": PAPER}},
        "material": {"design": "p", "mu": 1e6, "beta": 200.0},
        "impact": {"x_max": 0.1}, "time": {"dt": 1e-4, "t_end": 1e-3},
        "model": {"length": 0.027}, "output": {"xt": False},
        "solver": {"adapt_mesh": True, "front_size": 0.015}})


def _line(x: float, slope: float = 0.0) -> np.ndarray:
    """Front points on the line x + slope (y - W/2) = x, across the strip."""
    y = np.linspace(0.0, W, 21)
    return np.vstack([x + slope * (y - 0.5 * W), y])


# a front that is absent, then runs right (refine ahead, coarsen behind), then turns
FRONTS = [np.zeros((2, 0)), _line(0.15), _line(0.45), _line(0.3, slope=1.0)]


@pytest.fixture(scope="module")
def meshes() -> list[CSTMesh]:
    return [remesh(_scene().geometry, f, ST) for f in FRONTS]


def _assert_conforming(m: CSTMesh) -> None:
    """Every interior edge in exactly two triangles, once in each direction; no hanging node.

    The triangles are counter-clockwise (``CSTMesh.from_arrays``), so an interior edge of a
    conforming mesh appears as (a, b) in one triangle and (b, a) in its neighbour. An edge
    without a twin must lie on the rectangle's boundary: a hanging node (a vertex inside
    a neighbour's edge) would leave that long edge twinless in the interior. Euler's
    V - E + F = 1 of a disc rules out overlaps and holes.
    """
    t = m.t
    a = np.hstack([t[0], t[1], t[2]])
    b = np.hstack([t[1], t[2], t[0]])
    n = m.n_nodes
    directed = a * n + b
    assert np.unique(directed).size == directed.size  # each directed edge once
    twin = np.isin(b * n + a, directed)
    lone_a, lone_b = a[~twin], b[~twin]
    pa, pb = m.p[:, lone_a], m.p[:, lone_b]
    tol = 1e-12
    on_side = ((np.abs(pa[0]) < tol) & (np.abs(pb[0]) < tol)) | \
        ((np.abs(pa[0] - L) < tol) & (np.abs(pb[0] - L) < tol)) | \
        ((np.abs(pa[1]) < tol) & (np.abs(pb[1]) < tol)) | \
        ((np.abs(pa[1] - W) < tol) & (np.abs(pb[1] - W) < tol))
    assert np.all(on_side), f"{int(np.sum(~on_side))} twinless edges inside the domain"
    # the boundary edges cover the perimeter exactly once
    assert np.linalg.norm(pb - pa, axis=0).sum() == pytest.approx(2 * (L + W), rel=1e-12)
    n_edges = np.unique(np.sort(np.vstack([a, b]), axis=0), axis=1).shape[1]
    assert np.unique(t).size == n  # no unused node
    assert n - n_edges + m.n_elems == 1


@pytest.mark.parametrize("k", range(len(FRONTS)))
def test_every_mesh_of_a_moving_front_is_conforming(meshes, k):
    _assert_conforming(meshes[k])


@pytest.mark.parametrize("k", range(len(FRONTS)))
def test_area_is_conserved_to_round_off(meshes, k):
    """Straight boundaries: the triangles tile the rectangle, sum of areas = L W to 1e-14."""
    assert meshes[k].area.sum() == pytest.approx(L * W, rel=1e-13)
    assert np.all(meshes[k].area > 0.0)


def test_refinement_follows_the_front_and_coarsening_what_it_left(meshes):
    """Moving the front 0.15 -> 0.45 m refines around 0.45 and coarsens around 0.15.

    Target sizes: h_front = 0.015 within pad = 0.04 of the front, 0.05 beyond 0.18 m;
    gmsh meets a background size within ~25 % (median element, sqrt(2 A)).
    """
    _, m15, m45, _ = meshes

    def h_near(m: CSTMesh, x: float) -> float:
        return float(np.median(np.sqrt(2 * m.area)[np.abs(m.centroids[0] - x) < 0.02]))

    assert h_near(m15, 0.15) == pytest.approx(0.015, rel=0.25)
    assert h_near(m45, 0.45) == pytest.approx(0.015, rel=0.25)
    assert h_near(m15, 0.45) > 2.0 * h_near(m45, 0.45)  # refined ahead
    assert h_near(m45, 0.15) > 2.0 * h_near(m15, 0.15)  # coarsened behind
    n_behind = [np.sum(np.abs(m.centroids[0] - 0.15) < 0.05) for m in (m15, m45)]
    assert n_behind[1] < 0.3 * n_behind[0]


def _affine(m: CSTMesh, F: np.ndarray) -> np.ndarray:
    u = np.zeros(2 * m.n_nodes)
    u[0::2], u[1::2] = F[0] @ m.p, F[1] @ m.p
    return u


F_HOM = np.array([[0.21, 0.03], [-0.01, 0.19]])


@pytest.mark.parametrize("k", [1, 2, 3])
def test_interpolation_of_an_affine_field_is_exact(meshes, k):
    """Barycentric interpolation reproduces affine u and phi to round-off (1e-15 m)."""
    old, new = meshes[k - 1], meshes[k]
    w = interpolation_weights(old, new.p)
    np.testing.assert_allclose(interpolate_nodal(w, _affine(old, F_HOM), 2),
                               _affine(new, F_HOM), rtol=0, atol=1e-14)
    phi_old = 0.2 + 0.1 * old.p[0] - 0.3 * old.p[1]
    np.testing.assert_allclose(interpolate_nodal(w, phi_old, 1),
                               0.2 + 0.1 * new.p[0] - 0.3 * new.p[1], rtol=0, atol=1e-14)


def test_projection_keeps_a_homogeneous_state(meshes):
    """Affine u with phi = eps_vol(u): every term of the projection's functional is 0 at u.

    So the projection returns u up to the linear solve's round-off (1e-12 of |u|).
    """
    m = meshes[2]
    props = adapted_properties(_scene(), m)
    H = np.full(m.n_elems, 3.5e8)  # the coupling's size (kappa max |Psi''|)
    u = _affine(m, F_HOM)
    phi = np.full(m.n_nodes, 0.5 * (F_HOM[0, 0] + F_HOM[1, 1]))
    out = projector(m, H, props.mu)(u, phi)
    assert np.max(np.abs(out - u)) < 1e-12 * np.max(np.abs(u))


@pytest.mark.parametrize("F", [F_HOM, np.zeros((2, 2))], ids=["strained", "closed"])
def test_transfer_of_a_homogeneous_state_is_exact(meshes, F):
    """Through the whole transfer (interpolate phi, project u, rebuild the stepper).

    The old stepper's phi is the balanced one, a sparse solve (round-off ~1e-12 of
    eps_vol); u follows it to the same relative accuracy. The energy is area x W of one
    homogeneous state, area conserved: equal to 1e-10 relative.
    """
    sc = _scene()
    old, new = meshes[1], meshes[2]
    a = Stepper(old, adapted_properties(sc, old), 0.0, _affine(old, F))
    b, _ = transfer(a, new, adapted_properties(sc, new), 0.0, NewtonOptions(), None)
    scale = max(1.0, float(np.max(np.abs(F)))) * 1e-10
    np.testing.assert_allclose(b.u, _affine(new, F), rtol=0, atol=scale)
    np.testing.assert_allclose(b.phi, 0.5 * (F[0, 0] + F[1, 1]), rtol=0, atol=scale)
    np.testing.assert_allclose(b.g[2], F[0, 1] + F[1, 0], rtol=0, atol=scale)
    assert b.stored_energy() == pytest.approx(a.stored_energy(), rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("well", ["open", "closed"])
def test_a_state_in_one_well_is_not_remeshed(meshes, well):
    """No front anywhere: the indicator marks nothing and the adapter never asks to remesh.

    The state is an equilibrium (homogeneous, in a well, free boundary): a step leaves it
    in place, and it is still not remeshed.
    """
    sc = _scene()
    m = meshes[2]
    props = adapted_properties(sc, m)
    e_open = float(props.eps_open[0])
    ev = e_open if well == "open" else 0.0
    ad = MeshAdapter(sc, ST, front_xy=FRONTS[2])
    st = Stepper(m, props, 0.0, _affine(m, ev * np.eye(2)))
    for _ in range(2):
        g = st.g
        e_vol = 0.5 * (g[0] + g[1])
        assert not np.any(front_elements(m, e_vol, props.eps_open))
        assert ad.due(m, e_vol, props) is None
        st.step(1e-3)
    np.testing.assert_allclose(0.5 * (st.g[0] + st.g[1]), ev, atol=1e-9)
