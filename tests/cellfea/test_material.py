from __future__ import annotations

import numpy as np
import pytest

from cellfea.materials.material import (
    Material,
    neo_hookean_P,
    neo_hookean_psi,
    neo_hookean_tangent,
    out_of_plane_stretch,
)

MATERIALS = [Material.latex(), Material.acetal(), Material(E=1.0, nu=-0.5), Material(E=1.0, nu=0.0)]


def _random_F(rng, n=20, amp=0.3):
    F = np.eye(2)[:, :, None] + amp * rng.standard_normal((2, 2, n))
    J = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    # J > 0.6: with nu = -0.5 no plane-stress state exists below J2 = 0.447
    return F[:, :, J > 0.6]


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: f"{m.name}-{m.nu}")
def test_s33_is_zero(mat):
    rng = np.random.default_rng(0)
    F = _random_F(rng)
    J2 = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    s = out_of_plane_stretch(J2, mat.mu, mat.lam)
    # S33 = mu (1 - 1/s^2) + lam ln(J2 s) / s^2, relative to mu
    S33 = mat.mu * (1 - 1 / s**2) + mat.lam * np.log(J2 * s) / s**2
    assert np.max(np.abs(S33)) / mat.mu < 1e-12, f"S33/mu = {np.max(np.abs(S33)) / mat.mu:.2e}"


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: f"{m.name}-{m.nu}")
def test_P_is_derivative_of_psi(mat):
    rng = np.random.default_rng(1)
    F = _random_F(rng)
    P = neo_hookean_P(F, mat.mu, mat.lam)
    h = 1e-6
    P_fd = np.zeros_like(P)
    for i in range(2):
        for J in range(2):
            dF = np.zeros_like(F)
            dF[i, J] = h
            P_fd[i, J] = (
                neo_hookean_psi(F + dF, mat.mu, mat.lam) - neo_hookean_psi(F - dF, mat.mu, mat.lam)
            ) / (2 * h)
    # central differences: error ~ h^2 psi''' ~ 1e-12 mu, round-off ~ 1e-16 psi / h
    err = np.max(np.abs(P - P_fd)) / mat.mu
    assert err < 1e-7, f"|P - FD| / mu = {err:.2e}"


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: f"{m.name}-{m.nu}")
def test_tangent_is_derivative_of_P(mat):
    rng = np.random.default_rng(2)
    F = _random_F(rng)
    A = neo_hookean_tangent(F, mat.mu, mat.lam)
    h = 1e-6
    A_fd = np.zeros_like(A)
    for k in range(2):
        for L in range(2):
            dF = np.zeros_like(F)
            dF[k, L] = h
            A_fd[:, :, k, L] = (
                neo_hookean_P(F + dF, mat.mu, mat.lam) - neo_hookean_P(F - dF, mat.mu, mat.lam)
            ) / (2 * h)
    err = np.max(np.abs(A - A_fd)) / (mat.mu + abs(mat.lam))
    assert err < 1e-7, f"|A - FD| = {err:.2e}"
    # major symmetry
    assert np.allclose(A, np.transpose(A, (2, 3, 0, 1, 4)), rtol=1e-12, atol=1e-12 * mat.mu)


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: f"{m.name}-{m.nu}")
def test_zero_stress_and_energy_at_identity(mat):
    F = np.eye(2)[:, :, None]
    assert abs(neo_hookean_psi(F, mat.mu, mat.lam)[0]) < 1e-15 * mat.mu
    assert np.max(np.abs(neo_hookean_P(F, mat.mu, mat.lam))) < 1e-13 * mat.mu


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: f"{m.name}-{m.nu}")
def test_frame_invariance(mat):
    rng = np.random.default_rng(3)
    F = _random_F(rng)
    th = rng.uniform(0, 2 * np.pi, F.shape[2])
    Q = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    QF = np.einsum("ij...,jk...->ik...", Q, F)
    psi, psiQ = neo_hookean_psi(F, mat.mu, mat.lam), neo_hookean_psi(QF, mat.mu, mat.lam)
    assert np.allclose(psiQ, psi, rtol=1e-12, atol=1e-14 * mat.mu), np.max(np.abs(psiQ - psi))
    # P(QF) = Q P(F)
    PQ = neo_hookean_P(QF, mat.mu, mat.lam)
    assert np.allclose(
        PQ,
        np.einsum("ij...,jk...->ik...", Q, neo_hookean_P(F, mat.mu, mat.lam)),
        atol=1e-12 * mat.mu,
    )


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: f"{m.name}-{m.nu}")
def test_small_strain_limit_is_plane_stress_elasticity(mat):
    A = neo_hookean_tangent(np.eye(2)[:, :, None], mat.mu, mat.lam)[..., 0]
    E, nu = mat.E, mat.nu
    c = E / (1 - nu**2)
    # plane-stress stiffness: C1111 = E/(1-nu^2), C1122 = nu E/(1-nu^2), C1212 = mu
    assert np.isclose(A[0, 0, 0, 0], c, rtol=1e-12), A[0, 0, 0, 0] / c
    assert np.isclose(A[0, 0, 1, 1], nu * c, rtol=1e-12, atol=1e-12 * c), A[0, 0, 1, 1]
    assert np.isclose(A[0, 1, 0, 1], mat.mu, rtol=1e-12)
    assert np.isclose(A[0, 1, 1, 0], mat.mu, rtol=1e-12)


def test_presets():
    a, latex = Material.acetal(), Material.latex()
    assert (a.E, a.nu) == (2.306e9, 0.35)
    assert (latex.E, latex.nu) == (1.5e6, 0.45)
    assert Material.preset("latex") == latex
    assert Material.from_dict(a.to_dict()) == a
    with pytest.raises(ValueError, match="name must be one of"):
        Material.preset("steel")


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"E": -1.0, "nu": 0.3}, r"E must be a finite value > 0"),
        ({"E": 0.0, "nu": 0.3}, r"E must be"),
        ({"E": float("nan"), "nu": 0.3}, r"E must be"),
        ({"E": 1.0, "nu": 0.5}, r"nu must lie in the open range \(-1, 0.5\)"),
        ({"E": 1.0, "nu": -1.0}, r"nu must lie"),
        ({"E": 1.0, "nu": 0.7}, r"nu must lie"),
    ],
)
def test_bad_parameters(kw, match):
    with pytest.raises(ValueError, match=match):
        Material(**kw)


def test_batch_shapes():
    F = np.broadcast_to(1.1 * np.eye(2)[:, :, None, None], (2, 2, 3, 4)).copy()
    m = Material.latex()
    assert m.psi(F).shape == (3, 4)
    assert m.P(F).shape == (2, 2, 3, 4)
    assert m.tangent(F).shape == (2, 2, 2, 2, 3, 4)


def test_no_plane_stress_state_is_nan():
    # nu = -0.5 (mu = 1, lam = -0.5): S33 = 0 has no root for J2 < exp(-0.806) = 0.447
    m = Material(E=1.0, nu=-0.5)
    s = out_of_plane_stretch(np.array([0.3, 0.9]), m.mu, m.lam)
    assert np.isnan(s[0])
    assert np.isfinite(s[1])


def test_response_is_the_three_functions_at_once():
    from cellfea.materials.material import neo_hookean_response

    mat = Material.latex()
    rng = np.random.default_rng(7)
    F = np.eye(2)[:, :, None] + 0.3 * rng.uniform(-1, 1, (2, 2, 50))
    psi, P, A = neo_hookean_response(F, mat.mu, mat.lam)
    assert np.array_equal(psi, neo_hookean_psi(F, mat.mu, mat.lam))
    assert np.array_equal(P, neo_hookean_P(F, mat.mu, mat.lam))
    assert np.array_equal(A, neo_hookean_tangent(F, mat.mu, mat.lam))
