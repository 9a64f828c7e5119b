"""Fits: the paper's quartic, least squares, error propagation, the W -> chi convention."""

from __future__ import annotations

import numpy as np
import pytest

from fitting import DoubleWell
from fitting.double_well import OutsideDomainWarning
from fitting.fit import (
    CHI_PER_W,
    Condition,
    W_from_chi,
    chi_from_W,
    fit_energy_curve,
    fit_polynomial,
    fit_quartic_to_features,
    fit_window,
)

C_PAPER = np.array([585000.0, -3677630.0, 6041910.0])  # Fig. 3 quartic [Pa]
PAPER = DoubleWell(tuple(C_PAPER))


def test_convention_is_one_third():
    assert CHI_PER_W == 1.0 / 3.0
    W = np.array([0.0, 3.0, 300.0])
    np.testing.assert_allclose(chi_from_W(W), [0.0, 1.0, 100.0], rtol=1e-15)
    np.testing.assert_allclose(W_from_chi(chi_from_W(W)), W, rtol=1e-15)


def test_known_quartic_recovered_by_least_squares():
    e = np.linspace(0.0, 0.36, 73)
    r = fit_polynomial(e, PAPER.chi(e), 4)
    rel = np.abs(np.asarray(r.well.coeffs) - C_PAPER) / np.abs(C_PAPER)
    assert rel.max() < 1e-10, f"relative coefficient error {rel}"
    assert r.residual_max < 1e-10 * PAPER.features.chi_b


def test_known_quartic_recovered_from_its_features():
    g = PAPER.features
    r = fit_quartic_to_features(g.eps_b, g.chi_b, g.eps_s, g.chi_s)
    rel = np.abs(np.asarray(r.well.coeffs) - C_PAPER) / np.abs(C_PAPER)
    assert rel.max() < 1e-10, f"relative coefficient error {rel}"
    # its own barrier lands on eps_b since the features came from a quartic
    assert abs(r.eps_b_shift) < 1e-10
    assert r.exact[:2] == ("chi(0) = 0", "chi'(0) = 0")
    assert len(r.exact) == 5


def test_feature_quartic_meets_its_conditions_exactly_and_reports_barrier_shift():
    # targets that no quartic with a maximum at eps_b can meet
    eps_b, chi_b, eps_s, chi_s = 0.12, 3000.0, 0.30, 1000.0
    r = fit_quartic_to_features(eps_b, chi_b, eps_s, chi_s)
    dw = r.well
    assert float(dw.chi(eps_b)) == pytest.approx(chi_b, rel=1e-12)
    assert float(dw.chi(eps_s)) == pytest.approx(chi_s, rel=1e-12)
    assert abs(float(dw.dchi(eps_s))) < 1e-9 * chi_s / eps_s
    assert dw.bistable
    assert r.eps_b_shift == pytest.approx(dw.features.eps_b - eps_b, abs=1e-15)
    assert abs(r.eps_b_shift) > 1e-3, f"shift {r.eps_b_shift}"


def test_noise_moves_coefficients_by_linear_error_propagation():
    e = np.linspace(0.0, 0.36, 61)
    chi = PAPER.chi(e)
    sigma = 5.0  # Pa, on chi ~ 4e3 Pa
    rng = np.random.default_rng(0)
    base = fit_polynomial(e, chi, 4)
    # (1) the fit is linear in the data: Delta c = (A^T A)^{-1} A^T delta, exactly
    delta = rng.normal(0.0, sigma, e.size)
    moved = fit_polynomial(e, chi + delta, 4)
    A = e[:, None] ** np.arange(2, 5)[None, :]
    dc = np.linalg.solve(A.T @ A, A.T @ delta)
    np.testing.assert_allclose(
        np.subtract(moved.well.coeffs, base.well.coeffs), dc, rtol=1e-7, atol=1e-9 * C_PAPER.max()
    )
    # (2) the scatter over realisations matches sigma^2 cov_unit
    n_real = 400
    cs = np.array(
        [
            fit_polynomial(e, chi + rng.normal(0.0, sigma, e.size), 4).well.coeffs
            for _ in range(n_real)
        ]
    )
    std_pred = sigma * np.sqrt(np.diag(base.cov_unit))
    std_obs = cs.std(axis=0, ddof=1)
    # standard error of a std estimate from 400 samples: 1/sqrt(2 * 399) = 3.5 %; allow 4x
    np.testing.assert_allclose(std_obs, std_pred, rtol=0.14)


def test_constrained_sextic_meets_features_exactly():
    e = np.linspace(0.0, 0.36, 73)
    rng = np.random.default_rng(2)
    chi = PAPER.chi(e) + 100.0 * np.sin(40 * e) * e**2 + rng.normal(0, 1.0, e.size)
    g = PAPER.features
    conds = (
        Condition(g.eps_b, g.chi_b),
        Condition(g.eps_b, 0.0, 1),
        Condition(g.eps_s, g.chi_s),
        Condition(g.eps_s, 0.0, 1),
    )
    r = fit_polynomial(e, chi, 6, conditions=conds)
    dw = r.well
    assert len(dw.coeffs) == 5
    assert float(dw.chi(g.eps_b)) == pytest.approx(g.chi_b, rel=1e-9)
    assert float(dw.chi(g.eps_s)) == pytest.approx(g.chi_s, rel=1e-9)
    assert abs(float(dw.dchi(g.eps_b))) < 1e-6 * g.chi_b
    assert dw.features.eps_b == pytest.approx(g.eps_b, abs=1e-9)
    assert dw.features.eps_s == pytest.approx(g.eps_s, abs=1e-9)
    # the free coefficient is least squares: no worse than the constrained quartic
    q = fit_quartic_to_features(g.eps_b, g.chi_b, g.eps_s, g.chi_s, eps=e, chi=chi)
    assert r.residual_rms <= q.residual_rms * (1 + 1e-9)


def test_odd_degree_refused():
    with pytest.raises(ValueError, match="even"):
        fit_polynomial([0.1, 0.2, 0.3], [1.0, 2.0, 3.0], 3)


def test_fit_energy_curve_homogeneous_round_trip():
    """A fitted design in a homogeneous continuum (Psi = 3 chi) returns the cell's W."""
    e = np.linspace(0.0, 0.36, 145)
    W = 3.0 * PAPER.chi(e) * 1.0  # the cell's W [Pa]
    cf = fit_energy_curve(e, W, extra_degrees=(6,))
    dw = cf.well(source="synthetic")
    np.testing.assert_allclose(W_from_chi(dw.chi(e)), W, atol=1e-4 * W.max())
    np.testing.assert_allclose(W_from_chi(cf.lsq.well.chi(e)), W, atol=1e-8 * W.max())
    assert dw.fit["method"] == "features"
    assert dw.fit["convention"].startswith("chi = W / 3")
    assert dw.domain == (0.0, 0.36)
    back = DoubleWell.from_dict(dw.to_dict())
    assert back == dw
    rec = cf.point_record()
    assert rec["bistable"]
    assert rec["eps_s"] == pytest.approx(PAPER.features.eps_s, abs=1e-5)
    assert len(cf.extra) == 1
    assert cf.extra[0].well.bistable


def test_homogeneous_continuum_returns_cell_energy():
    """The fitted design in the continuum's energy (Eq. 2) at equi-biaxial strain gives W."""
    model = pytest.importorskip("continuum.model")
    if not hasattr(model, "energy_density") or not hasattr(model, "ElementProperties"):
        pytest.skip("continuum.model has no energy_density/ElementProperties yet")
    e = np.linspace(0.0, 0.36, 145)
    W = 3.0 * PAPER.chi(e)  # the cell's W [Pa]
    dw = fit_energy_curve(e, W).primary.well
    n = e.size
    props = model.ElementProperties(
        np.repeat(np.asarray(dw.coeffs)[:, None], n, axis=1),
        np.full(n, 1.0e6),
        np.zeros(n),
        np.full(n, dw.eps_open),
    )
    g = np.stack([e, e, np.zeros(n)])  # e11 = e22 = eps_vol, no shear: e_dev = 0
    # feature quartic of a sampled quartic, h = 2.5e-3: local-cubic features good to ~1e-7
    np.testing.assert_allclose(model.energy_density(props, g), W, rtol=0, atol=1e-5 * W.max())


def test_monostable_curve_fits_lsq_only():
    e = np.linspace(0.0, 0.5, 51)
    cf = fit_energy_curve(e, 1.4e5 * e**2)
    assert cf.quartic is None
    assert cf.primary is cf.lsq
    assert not cf.well().bistable
    assert cf.lsq.well.coeffs[0] == pytest.approx(1.4e5 / 3, rel=1e-10)


def test_outside_domain_warns():
    e = np.linspace(0.0, 0.36, 37)
    dw = fit_polynomial(e, PAPER.chi(e), 4).well
    assert dw.check_domain([0.0, 0.2, 0.36])
    with pytest.warns(OutsideDomainWarning, match="outside the fitted domain"):
        assert not dw.check_domain([0.5])
    assert DoubleWell(tuple(C_PAPER)).check_domain([5.0])  # no domain: nothing to check


def test_shallow_kinked_fea_like_curve_fits_and_reports_the_barrier_shift(caplog):
    """The paper's quartic keeps the well but moves the barrier of a shallow kinked curve.

    The curve is that of the unnotched cell (docs/cell_design.md, "The first FEA").
    """
    e = np.linspace(0.0, 0.34, 69)
    k_closed, k_open = 52.4 / 0.268**2, 2.0 * 1.2 / 0.012**2
    W = np.minimum(k_closed * e**2, 51.2 + 0.5 * k_open * (e - 0.28) ** 2)
    with caplog.at_level("WARNING", logger="fitting.fit"):
        cf = fit_energy_curve(e, W, extra_degrees=(6, 8))
    q = cf.quartic
    assert q is not None
    assert q.well.bistable
    assert float(q.well.chi(0.268)) == pytest.approx(52.4 / 3, rel=1e-10)  # exact condition
    assert q.well.features.eps_s == pytest.approx(0.28, abs=1e-10)
    # the quartic's own barrier lands near 0.17, far from the kink at 0.268
    assert q.eps_b_shift < -0.05, q.eps_b_shift
    assert "outside the tolerance" in caplog.text  # asked for, handed on, but loudly
    assert cf.primary is q
    # the shape-constrained fits (fitting.constrained) hold the open well and the barrier
    # height from it exactly where the unconstrained null-space fits of degree 6 / 8 had
    # their own first wells at 0.06 / 0.16 or c2 < 0; at degree 6 (q quadratic) no
    # positive q falls 1.2 Pa within 0.012 and rises 52.4 Pa before: reported, not raised
    assert [(r.method, r.well.powers[-1]) for r in cf.extra] == [("exact", 8)]
    assert "cannot all hold" in cf.failures["lsq_features_exact_deg6"]
    for r in cf.extra:
        f = r.well.features
        assert f.eps_s == pytest.approx(0.28, abs=1e-6)
        assert f.barrier == pytest.approx((52.4 - 51.2) / 3, rel=1e-6)
    assert cf.candidate("exact_deg8").meets
    assert not cf.candidate("features").meets


def test_point_record_without_an_admissible_fit_keeps_the_features():
    e = np.linspace(0.0, 0.3, 31)
    W = 300.0 * e**2 - 2400.0 * e**4  # a maximum at 0.25, still falling at 0.3
    cf = fit_energy_curve(e, W)
    assert cf.quartic is None  # monostable: the open well is not resolved
    assert cf.lsq is None  # the exact quartic has c4 < 0: not a well
    rec = cf.point_record()
    assert rec["coeffs"] == []
    assert rec["fit_method"] == "none"
    assert "monostable" in rec["fit_error"]
    assert rec["bistable"] is False
    assert "not resolved" in rec["reason"]


def test_window_fit_follows_a_kinked_curve_with_a_stiff_tail():
    """An FEA-like envelope: a kink at the crossing, a steep rise past the open well.

    The windowed, relatively weighted degree-8 fit keeps both wells near the curve's;
    the whole-curve least squares of the same degree (uniform weights) is pulled off by
    the tail.
    """
    e = np.linspace(0.0, 0.34, 137)
    W = np.minimum(4.0e5 * e**2, 13850.0 + 0.5 * 1.4e7 * (e - 0.267) ** 2)
    W = W + 2.0e9 * np.clip(e - 0.29, 0.0, None) ** 3  # contact: a stiff tail past the well
    chi = chi_from_W(W)
    r = fit_window(e, chi, 8, eps_max=0.30)
    f = r.well.features
    assert f.bistable
    # 0.012 in strain and 3 % in chi_s: a smooth polynomial through a kinked envelope
    assert abs(f.eps_s - 0.267) < 0.012, f.eps_s
    assert f.chi_s == pytest.approx(13850.0 / 3, rel=0.03)
    assert "relative weights" in r.exact[-1]
    whole = fit_polynomial(e, chi, 8).well.features  # eps_s 0.281, chi_s 4289 Pa
    assert abs(whole.eps_s - 0.267) > abs(f.eps_s - 0.267), (whole.eps_s, f.eps_s)
    assert abs(whole.chi_s / f.chi_s - 1.0) > 0.05, (whole.chi_s, f.chi_s)
    with pytest.raises(ValueError, match="degree: an even integer >= 4"):
        fit_window(e, chi, 5)
    with pytest.raises(ValueError, match="weight: 'relative' or 'uniform'"):
        fit_window(e, chi, 8, weight="log")
