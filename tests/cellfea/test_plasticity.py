"""Verification of the J2 plane-stress integration point (cellfea.materials.plasticity)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from cellfea.materials.hardening import (
    ACETAL_HARDENING_ALPHA,
    ACETAL_HARDENING_TAU,
    IsotropicHardening,
)
from cellfea.materials.plasticity import J2Material, PlasticHistory, j2_response

MAT = J2Material.acetal()
TAB_A = np.array(ACETAL_HARDENING_ALPHA)
TAB_T = np.array(ACETAL_HARDENING_TAU)


def _uniaxial(lam1: NDArray, hist: PlasticHistory, lam2: NDArray | None = None):
    """Uniaxial stress along X1: F = diag(lam1, lam2) with P22 = 0 (Newton on lam2)."""
    lam1 = np.asarray(lam1, dtype=float)
    lam2 = np.ones_like(lam1) if lam2 is None else lam2
    for _ in range(50):
        F = np.zeros((2, 2, *lam1.shape))
        F[0, 0], F[1, 1] = lam1, lam2
        r = j2_response(F, hist, MAT)
        if np.all(np.abs(r.P[1, 1]) < 1e-13 * MAT.E):
            return r, lam2
        lam2 = lam2 - r.P[1, 1] / r.A[1, 1, 1, 1]
    raise AssertionError(f"uniaxial driver: P22 = {np.max(np.abs(r.P[1, 1])):.3e} Pa")


def _random_rotations(rng, n):
    th = rng.uniform(0, 2 * np.pi, n)
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])


def _random_path(rng, n_pts, n_steps, amp):
    """Random in-plane F at n_pts points along n_steps steps, starting near I."""
    steps = amp * rng.standard_normal((n_steps, 2, 2, n_pts))
    return np.eye(2)[None, :, :, None] + np.cumsum(steps, axis=0)


def _fd_tangent(F, hist, h=1e-6):
    A = np.zeros((2, 2, *F.shape))
    dW = np.zeros(F.shape)
    for k in range(2):
        for L in range(2):
            dF = np.zeros_like(F)
            dF[k, L] = h
            rp, rm = j2_response(F + dF, hist, MAT), j2_response(F - dF, hist, MAT)
            A[:, :, k, L] = (rp.P - rm.P) / (2 * h)
            dW[k, L] = (rp.psi + rp.dissipation - rm.psi - rm.dissipation) / (2 * h)
    return A, dW


# ------------------------------------------------------------------ input validation


@pytest.mark.parametrize(
    ("alpha", "tau", "match"),
    [
        ((0.0, 0.1, 0.1), (1.0, 2.0, 3.0), "alpha must be strictly increasing"),
        ((0.0, 0.2, 0.1), (1.0, 2.0, 3.0), "alpha must be strictly increasing"),
        ((0.01, 0.1), (1.0, 2.0), "alpha must be finite and start at 0"),
        ((0.0, 0.1), (1.0, -2.0), "tau_y must be finite and > 0"),
        ((0.0, 0.1), (2.0, 1.0), "tau_y must be non-decreasing"),
        ((0.0, 0.1), (1.0,), "tau_y must have as many points"),
    ],
)
def test_hardening_rejects_bad_tables(alpha, tau, match):
    with pytest.raises(ValueError, match=match):
        IsotropicHardening(alpha=alpha, tau_y=tau)


def test_material_rejects_bad_input():
    hard = IsotropicHardening(alpha=(0.0, 0.1), tau_y=(40e6, 50e6))
    with pytest.raises(ValueError, match="must equal yield_stress"):
        J2Material(E=2e9, nu=0.3, yield_stress=41e6, hardening=hard)
    # E given in MPa while the stresses are in Pa: a yield strain of 2e4
    with pytest.raises(ValueError, match="yield strain yield_stress / E"):
        J2Material(E=2306.0, nu=0.3, yield_stress=40e6, hardening=hard)
    with pytest.raises(ValueError, match="nu must lie"):
        J2Material(E=2e9, nu=0.5, yield_stress=40e6, hardening=hard)
    with pytest.raises(ValueError, match="history shapes"):
        j2_response(np.eye(2)[:, :, None], PlasticHistory.initial((2,)), MAT)


def test_acetal_preset_and_round_trip():
    assert MAT.E == 2306e6
    assert MAT.nu == 0.35
    assert MAT.yield_stress == 40.62e6
    assert len(MAT.hardening.alpha) == 15
    assert MAT.hardening.tau_y[-1] == 83.0e6
    assert J2Material.from_dict(MAT.to_dict()) == MAT


def test_hardening_closed_forms():
    h = MAT.hardening
    mid = 0.5 * (TAB_A[1:] + TAB_A[:-1])
    np.testing.assert_allclose(h.flow_stress(mid), 0.5 * (TAB_T[1:] + TAB_T[:-1]), rtol=1e-14)
    assert float(h.flow_stress(np.array(0.5))) == TAB_T[-1]  # constant past the last point
    # Phi is the trapezoid area (exact for a piecewise-linear table), then linear
    area = np.sum(0.5 * (TAB_T[1:] + TAB_T[:-1]) * np.diff(TAB_A))
    assert float(h.plastic_work(np.array(TAB_A[-1] + 0.1))) == pytest.approx(
        area + 0.1 * TAB_T[-1], rel=1e-14
    )
    # from_uniaxial_cauchy: tau = sigma exp((1 - 2 nu) tau / E)
    hc = IsotropicHardening.from_uniaxial_cauchy(h.alpha, h.tau_y, MAT.E, MAT.nu)
    tau = np.array(hc.tau_y)
    np.testing.assert_allclose(tau / np.exp(0.3 * tau / MAT.E), TAB_T, rtol=1e-14)


# ------------------------------------------------------------------ closed forms


def test_zero_stress_at_identity():
    r = j2_response(np.eye(2)[:, :, None], PlasticHistory.initial((1,)), MAT)
    assert np.all(r.P == 0.0)
    assert r.psi[0] == 0.0
    assert r.s[0] == 1.0
    assert not r.plastic[0]


def test_small_strain_limit_is_plane_stress_linear_elasticity():
    G, lam = MAT.mu, MAT.lam
    lam_ps = 2 * G * lam / (2 * G + lam)
    d = np.eye(2)
    C = (
        lam_ps * np.einsum("ij,kl->ijkl", d, d)
        + G * (np.einsum("ik,jl->ijkl", d, d) + np.einsum("il,jk->ijkl", d, d))
    )
    r = j2_response(np.eye(2)[:, :, None], PlasticHistory.initial((1,)), MAT)
    np.testing.assert_allclose(r.A[..., 0], C, rtol=0, atol=1e-12 * MAT.E)
    # at strain 1e-6 P = C : eps to relative O(strain) (geometric terms, log strain)
    H = 1e-6 * np.random.default_rng(3).standard_normal((2, 2))
    r = j2_response((np.eye(2) + H)[:, :, None], PlasticHistory.initial((1,)), MAT)
    P_lin = np.einsum("ijkl,kl->ij", C, 0.5 * (H + H.T))
    err = np.max(np.abs(r.P[..., 0] - P_lin)) / np.max(np.abs(P_lin))
    assert err < 1e-5, f"|P - C:eps| / |C:eps| = {err:.2e}"


def test_no_plastic_flow_below_yield():
    rng = np.random.default_rng(4)
    F = _random_path(rng, 50, 1, 0.2)[0]
    hist = PlasticHistory.initial((50,))
    assert np.all(j2_response(F, hist, MAT).plastic)  # at this amplitude every point yields
    n_el = 0
    for scale in (0.02, 0.05, 0.1):
        Fs = np.eye(2)[:, :, None] + scale * (F - np.eye(2)[:, :, None])
        rs = j2_response(Fs, hist, MAT)
        tau = rs.tau
        tr = tau[0, 0] + tau[1, 1]
        q = np.sqrt(1.5 * (np.sum(tau**2, axis=(0, 1)) - tr**2 / 3))  # tau33 = 0
        el = ~rs.plastic
        assert np.array_equal(el, q <= MAT.yield_stress), "plastic exactly where q > tau_y"
        assert np.all(rs.history.alpha[el] == 0.0)
        assert np.all(rs.dissipation[el] == 0.0)
        assert np.all(rs.history.Cp_inv[:, :, el] == hist.Cp_inv[:, :, el])
        n_el += el.sum()
    assert n_el > 20


def test_uniaxial_reproduces_the_table_exactly():
    # a loading step that lands on table point k: axial log strain tau_k / E + alpha_k;
    # the path is radial in principal log strains, so the exponential map is exact
    eps = TAB_T / MAT.E + TAB_A
    hist = PlasticHistory.initial((1,))
    lam2 = None
    for k in range(1, TAB_A.size):
        r, lam2 = _uniaxial(np.exp(eps[k : k + 1]), hist, lam2)
        assert r.plastic[0]
        tau11 = r.tau[0, 0, 0]
        assert tau11 == pytest.approx(TAB_T[k], rel=1e-12), f"point {k}: tau11 = {tau11:.8e}"
        assert r.history.alpha[0] == pytest.approx(TAB_A[k], rel=1e-11, abs=1e-15)
        # lateral and thickness log strains: -nu tau / E - alpha / 2 (isochoric flow)
        lat = -MAT.nu * TAB_T[k] / MAT.E - TAB_A[k] / 2
        assert np.log(lam2[0]) == pytest.approx(lat, rel=1e-11)
        assert np.log(r.s[0]) == pytest.approx(lat, rel=1e-11)
        J = np.exp(eps[k]) * lam2[0] * r.s[0]
        assert J == pytest.approx(np.exp((1 - 2 * MAT.nu) * TAB_T[k] / MAT.E), rel=1e-12)
        hist = r.history
    # one step from the virgin state to every point at once gives the same numbers
    r, _ = _uniaxial(np.exp(eps), PlasticHistory.initial(eps.shape))
    np.testing.assert_allclose(r.tau[0, 0], TAB_T, rtol=1e-12)
    # and past the last point the flow stress stays constant
    r, _ = _uniaxial(np.exp(np.array([0.3])), PlasticHistory.initial((1,)))
    assert r.tau[0, 0, 0] == pytest.approx(TAB_T[-1], rel=1e-12)


def test_unloading_slope_is_E():
    eps_load = 0.05
    r, lam2 = _uniaxial(np.exp([eps_load]), PlasticHistory.initial((1,)))
    tau0, alpha0 = r.tau[0, 0, 0], r.history.alpha[0]
    assert alpha0 > 0.02
    for d_eps in (-1e-3, -0.5 * tau0 / MAT.E, -1.9 * tau0 / MAT.E):  # down to near reverse yield
        ru, _ = _uniaxial(np.exp([eps_load + d_eps]), r.history, lam2)
        assert not ru.plastic[0]
        assert ru.history.alpha[0] == alpha0
        slope = (ru.tau[0, 0, 0] - tau0) / d_eps
        assert slope == pytest.approx(MAT.E, rel=1e-9), f"unloading slope {slope:.6e} Pa"


def test_pure_shear_yields_at_tau_y_over_sqrt3():
    G = MAT.mu
    c = np.sqrt(0.5)
    R = np.array([[c, -c], [c, c]])

    def shear(g, hist):  # F = R diag(l, 1/l) R^T: pure shear tau12 in the lab frame
        F = np.einsum("ik,k...,jk->ij...", R, np.stack([np.exp(g), np.exp(-g)]), R)
        return j2_response(F, hist, MAT)

    g_y = MAT.yield_stress / (2 * np.sqrt(3) * G)
    r = shear(np.array([0.999 * g_y, 1.001 * g_y]), PlasticHistory.initial((2,)))
    assert list(r.plastic) == [False, True]
    t = TAB_T / np.sqrt(3)
    g = t / (2 * G) + np.sqrt(3) / 2 * TAB_A  # elastic + plastic log shear strain
    r = shear(g, PlasticHistory.initial(g.shape))
    np.testing.assert_allclose(r.tau[0, 1], t, rtol=1e-12)
    np.testing.assert_allclose(r.tau[0, 0], 0.0, atol=1e-12 * MAT.yield_stress)
    np.testing.assert_allclose(r.s, 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.history.alpha, TAB_A, rtol=1e-11, atol=1e-15)


# ------------------------------------------------------------------ consistency


@pytest.mark.parametrize("regime", ["elastic", "plastic"])
def test_tangent_and_stress_against_finite_differences(regime):
    rng = np.random.default_rng(5)
    path = _random_path(rng, 40, 4, 0.02)
    hist = PlasticHistory.initial((40,))
    for F in path[:-1]:
        hist = j2_response(F, hist, MAT).history
    assert np.mean(hist.alpha > 0) > 0.5
    F = path[-1] if regime == "plastic" else path[-2] + 1e-3 * rng.standard_normal((2, 2, 40))
    r = j2_response(F, hist, MAT)
    sel = r.plastic if regime == "plastic" else ~r.plastic
    assert sel.sum() >= 10, f"{sel.sum()} points in the {regime} regime"
    A_fd, P_fd = _fd_tangent(F, hist)
    # central differences, h = 1e-6: truncation h^2 A'' ~ 1e-12 E, round-off 1e-16 P / h
    scale = np.max(np.abs(r.A), axis=(0, 1, 2, 3))
    err = np.max(np.abs(r.A - A_fd), axis=(0, 1, 2, 3))[sel] / scale[sel]
    assert np.max(err) < 1e-6, f"|A - FD| / |A| = {np.max(err):.2e}"
    err_P = np.max(np.abs(r.P - P_fd), axis=(0, 1))[sel] / np.max(np.abs(r.P), axis=(0, 1))[sel]
    assert np.max(err_P) < 1e-7, f"|P - d(psi + D)/dF| / |P| = {np.max(err_P):.2e}"
    # an incremental potential: the tangent is major-symmetric
    asym = np.max(np.abs(r.A - np.transpose(r.A, (2, 3, 0, 1, 4))), axis=(0, 1, 2, 3)) / scale
    assert np.max(asym) < 1e-12, f"major asymmetry {np.max(asym):.2e}"


def test_objectivity_under_superposed_rotations():
    rng = np.random.default_rng(6)
    path = _random_path(rng, 30, 6, 0.015)
    Q = _random_rotations(rng, 30)
    h, hq = PlasticHistory.initial((30,)), PlasticHistory.initial((30,))
    for F in path:
        r = j2_response(F, h, MAT)
        rq = j2_response(np.einsum("ij...,jK...->iK...", Q, F), hq, MAT)
        QP = np.einsum("ij...,jK...->iK...", Q, r.P)
        np.testing.assert_allclose(rq.P, QP, rtol=0, atol=1e-9 * MAT.yield_stress)
        np.testing.assert_allclose(rq.psi, r.psi, rtol=1e-10, atol=1e-12 * MAT.yield_stress)
        np.testing.assert_allclose(rq.history.alpha, r.history.alpha, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(rq.history.Cp_inv, r.history.Cp_inv, rtol=0, atol=1e-12)
        h, hq = r.history, rq.history
    assert np.mean(h.alpha > 0) > 0.5


def test_history_is_not_mutated_and_results_repeat():
    rng = np.random.default_rng(7)
    path = _random_path(rng, 10, 3, 0.03)
    hist = j2_response(path[0], PlasticHistory.initial((10,)), MAT).history
    Cp, al = hist.Cp_inv.copy(), hist.alpha.copy()
    r1 = j2_response(path[2], hist, MAT)  # a rejected trial ...
    r2 = j2_response(path[1], hist, MAT)  # ... then the cut-back from the same history
    r3 = j2_response(path[1], hist, MAT)
    assert np.array_equal(hist.Cp_inv, Cp)
    assert np.array_equal(hist.alpha, al)
    assert np.array_equal(r2.P, r3.P)
    assert np.array_equal(r2.history.alpha, r3.history.alpha)
    assert not np.array_equal(r1.P, r2.P)


def test_inverted_element_gives_nan_not_an_exception():
    F = np.array([[1.0, 0.0], [0.0, -0.5]])[:, :, None]
    r = j2_response(F, PlasticHistory.initial((1,)), MAT)
    assert np.isnan(r.P).all()
    assert np.isnan(r.psi).all()


# ------------------------------------------------------------------ energy


def _cycle_work(n_steps):
    """Work, stored energy and dissipation along a closed cycle F(t), F(0) = F(1) = I."""
    t = np.linspace(0.0, 1.0, n_steps + 1)
    G1 = np.array([[0.06, 0.02], [0.0, -0.03]])
    G2 = np.array([[0.0, 0.04], [0.05, 0.02]])
    F = (
        np.eye(2)[None]
        + np.sin(np.pi * t)[:, None, None] * G1
        + np.sin(2 * np.pi * t)[:, None, None] * G2
    )[..., None]
    hist = PlasticHistory.initial((1,))
    P_prev, work, diss = np.zeros((2, 2, 1)), 0.0, 0.0
    for k in range(1, n_steps + 1):
        r = j2_response(F[k], hist, MAT, tangent=False)
        work += float(np.sum(0.5 * (P_prev + r.P) * (F[k] - F[k - 1])))
        diss += float(r.dissipation[0])
        P_prev, hist = r.P, r.history
    return work, float(r.psi[0]), diss, float(hist.alpha[0])


def test_work_on_a_closed_cycle_is_stored_plus_dissipated():
    # the step from n to n+1 is exactly the work of the incremental potential's gradient
    # (P at both ends is that gradient), so the trapezoid rule errs by O(dF^3) per step:
    # the imbalance falls as n_steps^-2 (kinks at yield and table points only add O(dF^2)
    # each, a fixed number of them)
    w1, s1, d1, _a1 = _cycle_work(100)
    w2, s2, d2, a2 = _cycle_work(200)
    assert a2 > 0.02
    assert d2 > s2 > 0
    e1, e2 = abs(w1 - s1 - d1), abs(w2 - s2 - d2)
    assert e2 / w2 < 5e-4, f"imbalance {e2 / w2:.2e} of the work"
    assert e1 / e2 > 3.0, f"imbalance ratio {e1 / e2:.2f} on halving the step"


# ------------------------------------------------------------------ solver hook


def test_solver_kernels_residual_and_tangent_are_derivatives_of_the_energy():
    # the element kernels the cell solver uses (cellfea.fe.kernels) on a plastic history
    from cellfea.fe.kernels import plastic_element_energy, plastic_element_residual_tangent

    rng = np.random.default_rng(8)
    n_loc, n_e, n_q = 6, 3, 3
    G = rng.standard_normal((n_loc, 2, n_e, n_q))
    G -= G.mean(axis=0)  # partition of unity: sum_a dN_a = 0
    dx = rng.uniform(0.5, 1.0, (n_e, n_q))
    w0 = 0.01 * rng.standard_normal((2, n_loc, n_e))
    virgin = PlasticHistory.initial((n_e, n_q))
    zero = np.zeros((n_e, n_q))
    hist = plastic_element_residual_tangent(G, dx, w0, 1.02 * np.eye(2), MAT, virgin,
                                            zero)[-1].history
    assert np.mean(hist.alpha > 0) > 0.5
    Phi_n = MAT.hardening.plastic_work(hist.alpha)
    w = w0 + 0.004 * rng.standard_normal(w0.shape)
    eps = 0.025
    F1 = (1 + eps) * np.eye(2)
    energy, r, K, r_eps, _, _, resp = plastic_element_residual_tangent(G, dx, w, F1, MAT, hist,
                                                                       Phi_n)
    assert np.mean(resp.plastic) > 0.5
    assert np.allclose(energy, plastic_element_energy(G, dx, w, F1, MAT, hist, Phi_n)[0],
                       rtol=1e-14, atol=0.0)
    h = 1e-7
    r_fd = np.zeros_like(r)
    K_fd = np.zeros_like(K)
    for i in range(2):
        for a in range(n_loc):
            dw = np.zeros_like(w)
            dw[i, a] = h
            ep = plastic_element_residual_tangent(G, dx, w + dw, F1, MAT, hist, Phi_n)
            em = plastic_element_residual_tangent(G, dx, w - dw, F1, MAT, hist, Phi_n)
            r_fd[i, a] = (ep[0] - em[0]) / (2 * h)
            K_fd[:, :, i, a] = (ep[1] - em[1]) / (2 * h)
    ep = plastic_element_residual_tangent(G, dx, w, F1 + h * np.eye(2), MAT, hist, Phi_n)
    em = plastic_element_residual_tangent(G, dx, w, F1 - h * np.eye(2), MAT, hist, Phi_n)
    reps_fd = (ep[1] - em[1]) / (2 * h)
    # central differences at h = 1e-7 on dofs of size 1e-2: relative error ~1e-7
    for name, got, fd in (("r", r, r_fd), ("K", K, K_fd), ("r_eps", r_eps, reps_fd)):
        err = np.max(np.abs(got - fd)) / np.max(np.abs(got))
        assert err < 1e-6, f"{name}: |analytic - FD| / |analytic| = {err:.2e}"
