from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from testmeshes import RHOMBUS, block_cell

from cellfea.materials.material import Material
from cellfea.solver.solve import CellProblem, SolverOptions
from core.periodic import build_periodic_map, periodic_pairs


@pytest.mark.parametrize("lattice", [np.eye(2), RHOMBUS], ids=["square", "rhombus"])
def test_classes_of_a_periodic_grid(lattice):
    n = 4
    mesh = block_cell(n, lattice=lattice)
    pm = build_periodic_map(mesh.p, mesh.lattice)
    # (n+1)^2 vertices -> n^2 classes; one pinned
    assert pm.n_classes == n * n - 1, pm.n_classes
    # corners are one class
    corners = [0, n, n * (n + 1), (n + 1) ** 2 - 1]
    X = mesh.p
    idx = [
        int(np.argmin(np.sum((X - (lattice @ np.array(c))[:, None]) ** 2, axis=0)))
        for c in ([0, 0], [1, 0], [0, 1], [1, 1])
    ]
    assert len({int(pm.node_class[i]) for i in idx}) == 1, corners


def test_pairs_match_translations():
    mesh = block_cell(3, lattice=RHOMBUS, size=0.027)
    pairs = periodic_pairs(mesh.p, mesh.lattice)
    d = mesh.p[:, pairs[:, 1]] - mesh.p[:, pairs[:, 0]]
    n = np.linalg.solve(mesh.lattice, d)
    assert np.allclose(n, np.round(n), atol=1e-9)
    assert np.all(np.abs(np.round(n)).sum(axis=0) > 0)


def test_constraint_matrix_and_expand():
    mesh = block_cell(3)
    pm = build_periodic_map(mesh.p, mesh.lattice, pinned=0)
    T = pm.matrix()
    assert T.shape == (2 * mesh.p.shape[1], pm.n_dofs)
    rng = np.random.default_rng(0)
    q = rng.standard_normal(pm.n_dofs)
    w = pm.expand(q)
    assert np.array_equal((T @ q).reshape(-1, 2).T, w)
    # paired nodes carry the same fluctuation, the pinned node none
    i, j = pm.pairs.T
    assert np.array_equal(w[:, i], w[:, j])
    assert np.all(w[:, 0] == 0.0)
    # every row of T holds at most one 1
    assert set(np.unique(T.sum(axis=1).A1)) <= {0.0, 1.0}


def test_reduced_assembly_equals_PtKP():
    mesh = block_cell(3, lattice=RHOMBUS, hole_radius=0.2)
    prob = CellProblem(mesh, Material.latex(), SolverOptions(order=2))
    rng = np.random.default_rng(1)
    q = 1e-3 * rng.standard_normal(prob.n_dofs)
    ev = prob.evaluate(q, 0.05)
    # full (unconstrained) assembly from the element kernels
    from cellfea.solver.solve import element_residual_tangent

    _, r_e, K_e, _, _, _ = element_residual_tangent(
        prob.G, prob.dx, prob.element_values(q), prob.Fbar(0.05), prob.material
    )
    n_full = 2 * prob.X.shape[1]
    dofs = np.stack([2 * prob.edofs + i for i in range(2)])  # (2, n_loc, ne)
    ne = K_e.shape[-1]
    d = dofs.reshape(-1, ne)
    rows = np.broadcast_to(d[:, None, :], (d.shape[0], d.shape[0], ne))
    cols = np.broadcast_to(d[None, :, :], rows.shape)
    K_full = sp.csr_matrix(
        (K_e.reshape(d.shape[0], d.shape[0], ne).ravel(), (rows.ravel(), cols.ravel())),
        shape=(n_full, n_full),
    )
    r_full = np.bincount(d.ravel(), weights=r_e.reshape(-1, ne).ravel(), minlength=n_full)
    T = prob.pmap.matrix()
    assert np.allclose((T.T @ K_full @ T).toarray(), ev.K.toarray(), rtol=1e-12, atol=1e-9)
    assert np.allclose(T.T @ r_full, ev.r, rtol=1e-12, atol=1e-9)


def test_no_pairs_warns(caplog):
    X = np.array([[0.0, 0.3], [0.0, 0.2]])
    pm = build_periodic_map(X, np.eye(2))
    assert pm.n_classes == 1
    assert "no periodic node pairs" in caplog.text


def test_pinned_map_holds_one_more_dof_and_aligned_rigid_motions_fit_it():
    """A free body's pins: one class and one y; an aligned rigid motion vanishes exactly."""
    from core.periodic import PinnedMap, align_to_pins, rotation_pin

    rng = np.random.default_rng(5)
    X = rng.uniform(0.0, 1.0, (2, 30)) * np.array([[3.0], [1.0]])
    base = build_periodic_map(X, 100.0 * np.eye(2), free=True)  # no pairs: a free body
    dof = rotation_pin(X, base.pinned)
    pm = PinnedMap(base, [dof])
    assert pm.n_dofs == base.n_dofs - 1
    assert pm.dof_map[dof] == -1
    assert np.array_equal(np.sort(pm.dof_map[pm.dof_map >= 0]), np.arange(pm.n_dofs))
    th = 0.3
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    w = R @ X + np.array([[0.2], [-0.1]]) - X
    wa = align_to_pins(X, w, base.pinned, dof)
    assert np.max(np.abs(wa)) < 1e-12  # a rigid motion aligns back to rest
    q = np.arange(1.0, pm.n_dofs + 1.0)
    T = pm.matrix()  # the base's matrix from the pinned map's dof_map and n_dofs
    assert T.shape == (60, pm.n_dofs)
    assert np.array_equal((T @ q).reshape(-1, 2).T, pm.expand(q))
    assert pm.expand(q)[1, dof // 2] == 0.0


def test_reduce_inverts_expand_and_drops_the_pinned_shift():
    """``reduce(expand(q)) == q`` exactly; a uniform shift of ``w`` does not change ``q``."""
    X = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0), indexing="ij")).reshape(2, -1)
    pmap = build_periodic_map(X, np.diag([4.0, 3.0]))
    q = np.random.default_rng(3).standard_normal(pmap.n_dofs)
    w = pmap.expand(q)
    assert np.array_equal(pmap.reduce(w), q)
    assert np.allclose(pmap.reduce(w + np.array([[0.3], [-1.2]])), q, rtol=0, atol=1e-15)
