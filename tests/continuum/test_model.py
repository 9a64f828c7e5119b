"""Eq. 5 kernels: exact homogeneous energy, finite-difference residual and tangent."""

from __future__ import annotations

import numpy as np
import pytest

from continuum.model import (
    CSTMesh,
    ElementProperties,
    SparsityPattern,
    dissipation_density,
    energy_density,
    make_psd,
    stress_and_tangent,
)
from continuum.solve import Stepper
from fitting import DoubleWell

PAPER = DoubleWell.quartic(585000.0, -3677630.0, 6041910.0)


def _square_mesh(n: int = 4) -> CSTMesh:
    from continuum.mesh import _crossed_mesh

    p, t = _crossed_mesh(1.0, 0.5, 0.5 / n)
    return CSTMesh.from_arrays(p, t)


def _props(mesh: CSTMesh, mu: float = 1.0e6, beta: float = 200.0) -> ElementProperties:
    n = mesh.n_elems
    c = np.repeat(np.asarray(PAPER.coeffs)[:, None], n, axis=1)
    return ElementProperties(c, np.full(n, mu), np.full(n, beta), np.full(n, PAPER.eps_open))


def test_homogeneous_state_stores_3chi_plus_deviatoric():
    mesh = _square_mesh()
    props = _props(mesh)
    e11, e22, e12 = 0.21, 0.13, 0.04
    F = np.array([[e11, e12], [e12, e22]])
    u = (F @ mesh.p).T.reshape(-1)  # u_i = eps_ij x_j, interleaved (ux, uy)
    st = Stepper(mesh, props, 0.0, u)
    ev = 0.5 * (e11 + e22)
    dev = F - ev * np.eye(2)
    expected = 3.0 * PAPER.chi(ev) + 0.375 * 1.0e6 * np.sum(dev * dev)
    area = 0.5
    got = st.stored_energy() / area
    assert got == pytest.approx(expected, rel=1e-12), f"W = {got}, expected {expected}"


def test_stress_is_eq5_bracket():
    """sigma = 3/8 beta (2 rate + I tr rate) + 3/2 chi' I + 3/4 mu eps_dev, per component."""
    mesh = _square_mesh(1)
    props = _props(mesh)
    rng = np.random.default_rng(0)
    g = rng.uniform(-0.1, 0.3, (3, mesh.n_elems))
    dg = rng.uniform(-0.01, 0.01, (3, mesh.n_elems))
    dt = 1e-3
    s, _ = stress_and_tangent(props, g, dg, dt)
    eps = np.array([[g[0], 0.5 * g[2]], [0.5 * g[2], g[1]]])
    rate = np.array([[dg[0], 0.5 * dg[2]], [0.5 * dg[2], dg[1]]]) / dt
    ev = 0.5 * (eps[0, 0] + eps[1, 1])
    eye = np.eye(2)[:, :, None]
    dev = eps - ev * eye
    tr_rate = rate[0, 0] + rate[1, 1]
    sig = (0.375 * 200.0 * (2 * rate + eye * tr_rate) + 1.5 * PAPER.dchi(ev) * eye
           + 0.75 * 1.0e6 * dev)
    np.testing.assert_allclose(s[0], sig[0, 0], rtol=1e-12)
    np.testing.assert_allclose(s[1], sig[1, 1], rtol=1e-12)
    np.testing.assert_allclose(s[2], sig[0, 1], rtol=1e-12)


def test_stress_and_tangent_are_derivatives_of_the_energy():
    mesh = _square_mesh(1)
    props = _props(mesh)
    rng = np.random.default_rng(1)
    g_n = rng.uniform(0.0, 0.3, (3, mesh.n_elems))
    g = g_n + rng.uniform(-0.02, 0.02, g_n.shape)
    dt = 1e-3

    def energy(gg):
        return energy_density(props, gg) + dissipation_density(props, gg - g_n, dt)

    s, D = stress_and_tangent(props, g, g - g_n, dt)
    h = 1e-6
    for k in range(3):
        e = np.zeros_like(g)
        e[k] = h
        fd = (energy(g + e) - energy(g - e)) / (2 * h)
        np.testing.assert_allclose(s[k], fd, rtol=1e-6, atol=1e-3)
        sp_, _ = stress_and_tangent(props, g + e, g + e - g_n, dt)
        sm_, _ = stress_and_tangent(props, g - e, g - e - g_n, dt)
        np.testing.assert_allclose(D[:, k], (sp_ - sm_) / (2 * h), rtol=1e-6, atol=1.0)


def test_global_residual_and_tangent_match_finite_differences():
    mesh = _square_mesh(3)
    props = _props(mesh)
    rng = np.random.default_rng(2)
    # a state inside the spinodal region, where the tangent is indefinite
    u0 = (0.15 * mesh.p).T.reshape(-1) + 1e-3 * rng.standard_normal(2 * mesh.n_nodes)
    st = Stepper(mesh, props, 0.0, u0)
    dt = 1e-3
    u = u0 + 2e-3 * rng.standard_normal(u0.size)
    u[st.fixed] = u0[st.fixed]
    free = st.pattern.free
    r, _, D, _ = st._residual(u, dt, None, with_tangent=True)
    K = st._tangent(D, dt, modified=False)
    v = np.zeros_like(u)
    v[free] = rng.standard_normal(free.size)
    h = 1e-7
    e_p = st.incremental_energy(u + h * v, dt, None)
    e_m = st.incremental_energy(u - h * v, dt, None)
    fd = (e_p - e_m) / (2 * h)
    assert float(r @ v[free]) == pytest.approx(fd, rel=1e-6)
    r_p = st._residual(u + h * v, dt, None, False)[0]
    r_m = st._residual(u - h * v, dt, None, False)[0]
    np.testing.assert_allclose(K @ v[free], (r_p - r_m) / (2 * h), rtol=1e-5,
                               atol=1e-6 * np.abs(K @ v[free]).max())
    lam = np.linalg.eigvalsh(np.moveaxis(D, -1, 0))
    assert lam.min() < 0, "the test state should make some element tangent indefinite"


def test_rigid_motion_gives_no_stress():
    mesh = _square_mesh(2)
    props = _props(mesh)
    theta, tx, ty = 1e-3, 0.3, -0.2
    x, y = mesh.p
    u = np.empty(2 * mesh.n_nodes)
    u[0::2] = tx - theta * y
    u[1::2] = ty + theta * x
    g = mesh.strain(u)
    np.testing.assert_allclose(g, 0.0, atol=1e-14)
    s, _ = stress_and_tangent(props, g, g, 1e-3)
    np.testing.assert_allclose(s, 0.0, atol=1e-8)


def test_make_psd_floors_negative_eigenvalues_only():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((3, 3, 5))
    D = a + np.transpose(a, (1, 0, 2))
    floor = np.full(5, 1e-3)
    Dm = make_psd(D, floor)
    lam = np.linalg.eigvalsh(np.moveaxis(Dm, -1, 0))
    assert lam.min() >= 1e-3 * (1 - 1e-12)
    spd = np.repeat(np.eye(3)[:, :, None], 5, axis=2)
    assert make_psd(spd, floor) is spd


def test_sparsity_pattern_matches_coo_assembly():
    import scipy.sparse as sp

    mesh = _square_mesh(2)
    rng = np.random.default_rng(4)
    ke = rng.standard_normal((6, 6, mesh.n_elems))
    fixed = np.array([0, 1, 5])
    pat = SparsityPattern(mesh.dofs, 2 * mesh.n_nodes, fixed)
    rows = np.broadcast_to(mesh.dofs[:, None, :], ke.shape).reshape(-1)
    cols = np.broadcast_to(mesh.dofs[None, :, :], ke.shape).reshape(-1)
    full = sp.coo_matrix((ke.reshape(-1), (rows, cols))).tocsr()
    ref = full[pat.free][:, pat.free].toarray()
    np.testing.assert_allclose(pat.matrix(ke).toarray(), ref, atol=1e-12)


def test_mesh_rejects_degenerate_triangles():
    p = np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="degenerate"):
        CSTMesh.from_arrays(p, np.array([[0], [1], [2]]))
