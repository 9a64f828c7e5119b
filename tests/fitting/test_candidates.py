"""The fit handed on holds the curve's open well and barrier.

The curve is a kinked envelope like the default cell's FEA curve (docs/fitting.md): a
closed branch ``4e5 eps^2`` and an open parabola about ``eps_s = 0.267`` cross at
``eps_b = 0.2333`` (a kink), with a contact-stiffened tail past 0.29. Its features are
known in closed form: ``W_s = 13850 Pa``, ``W_b = 4e5 eps_b^2``.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from fitting.constrained import fit_shape_constrained, lsi
from fitting.fit import FitError, FitSpec, chi_from_W, fit
from fitting.samples import EnvelopeSamples

E = np.linspace(0.0, 0.34, 137)
K_C, K_O, W_S, EPS_S = 4.0e5, 1.4e7, 13850.0, 0.267
W = np.minimum(K_C * E**2, W_S + 0.5 * K_O * (E - EPS_S) ** 2)
W = W + 2.0e9 * np.clip(E - 0.29, 0.0, None) ** 3
# the crossing: K_C e^2 = W_S + K_O/2 (e - EPS_S)^2, the root left of EPS_S
_a, _b, _c = K_C - K_O / 2, K_O * EPS_S, -(W_S + K_O / 2 * EPS_S**2)
EPS_B = (-_b + np.sqrt(_b**2 - 4 * _a * _c)) / (2 * _a)
BARRIER = (K_C * EPS_B**2 - W_S) / 3.0  # chi_b - chi_s [Pa]
SAMPLES = EnvelopeSamples.from_table(E, W, kinks=[(EPS_B, K_C * EPS_B**2)])


def test_lsi_against_the_projection_onto_a_box():
    # min |x - y| with x >= 0 and x0 + x1 = 1: the projection, known in closed form
    y = np.array([2.0, -1.0, 0.5])
    x = lsi(np.eye(3), y, np.array([[1.0, 1.0, 0.0]]), np.array([1.0]), np.eye(3),
            np.zeros(3))
    np.testing.assert_allclose(x, [1.0, 0.0, 0.5], atol=1e-12)
    with pytest.raises(ValueError, match="cannot all hold"):
        lsi(np.eye(2), y[:2], np.array([[1.0, 1.0]]), np.array([-1.0]), np.eye(2),
            np.zeros(2))


def test_auto_holds_the_kinked_barrier_and_open_well_within_5_percent():
    cf = fit(SAMPLES)
    assert cf.features.eps_b == pytest.approx(EPS_B, abs=1e-9)  # the known kink
    assert cf.chosen.startswith("exact_deg"), cf.choice
    f = cf.primary.well.features
    # exact by construction (to the root finder), far inside the 5 % criterion
    assert f.barrier == pytest.approx(BARRIER, rel=1e-6)
    assert f.eps_s == pytest.approx(EPS_S, abs=1e-6)
    assert f.chi_s == pytest.approx(W_S / 3, rel=1e-6)
    # one barrier, no spurious well on the fitted domain, chi'' < 0 at the barrier
    sp = [r for r in cf.primary.well.stationary_points() if 0 < r <= E.max()]
    assert len(sp) == 2
    assert cf.primary.well.d2chi(f.eps_b) < 0 < cf.primary.well.d2chi(f.eps_s)
    # its barrier strain lies left of the kink (a smooth fit cannot turn at a kink):
    # 8.7 % here with degree 10 (degree 10 on samm run's FEA cells: 6.1-6.4 %)
    assert -0.10 < f.eps_b / EPS_B - 1.0 < 0.0, f.eps_b
    c = cf.candidate(cf.chosen)
    assert c.meets
    assert c.rms < 0.15 * W_S / 3, c.rms  # 14.5 % of chi_s, most of it at the kink


def test_auto_bounds_the_spinodal_curvature():
    cf = fit(SAMPLES)
    ok = [c for c in cf.candidates if c.meets]
    kappa = {c.name: c.curvature["spinodal"] for c in cf.candidates if c.result is not None}
    ref = min(c.curvature["spinodal"] for c in ok)
    # the chosen fit is at most SPINODAL_FACTOR = 1.5 times as sharp as the smoothest that
    # holds the curve (degree 10 here, 1.20 times degree 8's); degrees 12 and 14 (1.8 and
    # 2.3 times, with the smaller rms) are not
    assert kappa[cf.chosen] <= 1.5 * ref
    for name in ("exact_deg12", "exact_deg14"):
        c = cf.candidate(name)
        assert c.admissible
        assert not c.meets
        assert "too sharp for the continuum" in c.reason
        assert c.rms < cf.candidate(cf.chosen).rms
    # the bound behind it: chi' falls from 0 at the barrier eps_b^ and returns to 0 at the
    # open well, so chi_b - chi_s <= kappa (eps_s - eps_b^)^2 / 2 for every smooth fit;
    # the closer to the kink the barrier, the sharper (measured 1.8-2.1 times the bound)
    for c in cf.candidates:
        if c.name.startswith("exact_deg") and c.result is not None:
            lower = 2 * c.fitted["barrier"] / (c.fitted["eps_s"] - c.fitted["eps_b"]) ** 2
            assert lower <= kappa[c.name] <= 3 * lower
    # chi'' sampled over the window, FD check of the recorded minimum
    w = cf.primary.well
    e = np.linspace(0.0, cf.spec.eps_max, 2001)
    h = 1e-5
    fd = (w.chi(e + h) - 2 * w.chi(e) + w.chi(e - h)) / h**2
    assert -np.min(fd) == pytest.approx(kappa[cf.chosen], rel=1e-4)


def test_candidate_table_lists_every_fit_with_its_error_and_reason():
    cf = fit(SAMPLES)
    rows = {c.name: c.to_dict() for c in cf.candidates}
    assert {"features", "lsq", "exact_deg6", "exact_deg14"} <= set(rows)
    for r in rows.values():
        assert r["curve"]["barrier"] == pytest.approx(BARRIER, rel=1e-9)
        assert r["curve"]["eps_s"] == pytest.approx(EPS_S, abs=1e-9)
    # the paper's quartic: exact open well, barrier from it about 4x too high
    q = rows["features"]
    assert q["admissible"]
    assert not q["meets_tolerance"]
    assert q["rel_error"]["barrier"] > 2.0
    assert "outside the 5 % tolerance" in q["reason"]
    assert abs(q["rel_error"]["eps_s"]) < 1e-9
    # samm run's former default, windowed degree-8 least squares: the barrier ~45 % low
    lsq = rows["lsq"]
    assert lsq["admissible"]
    assert not lsq["meets_tolerance"]
    assert -0.6 < lsq["rel_error"]["barrier"] < -0.3, lsq["rel_error"]
    chosen = rows[cf.chosen]
    assert chosen["rms_window"] == min(r["rms_window"] for r in rows.values()
                                       if r["meets_tolerance"])
    assert chosen["curvature"]["spinodal"] > 0  # reported: -min chi'' over the window


def test_exact_of_one_degree_works_or_is_refused_with_its_reason():
    cf = fit(SAMPLES, FitSpec("exact", extra_degrees=(8,)))
    assert cf.chosen == "exact_deg8"
    well = cf.primary.well
    assert len(well.coeffs) == 7
    assert well.features.barrier == pytest.approx(BARRIER, rel=1e-6)
    assert well.features.eps_s == pytest.approx(EPS_S, abs=1e-6)
    assert float(well.d2chi(0.0)) == pytest.approx(2 * K_C / 3, rel=1e-9)  # chi''(0)
    # degree 6 has as many coefficients as conditions (q quadratic: the barrier, the open
    # well, chi''(0)), and no barrier strain gives it a positive q on this curve; with
    # its barrier pinned at the kink (barrier_at = "curve") neither has degree 8
    # (docs/fitting.md): rejected, with the reason
    for deg, at in ((6, "free"), (8, "curve")):
        with pytest.raises(FitError, match=r"exact fit was rejected.*closed well.*cannot all "
                           "hold"):
            _ = fit(SAMPLES, FitSpec("exact", extra_degrees=(deg,), barrier_at=at)).primary
    with pytest.raises(ValueError, match="degree: an even integer >= 6"):
        fit_shape_constrained(E, chi_from_W(W), 4, eps_b=0.23, chi_b=7000.0, eps_s=0.267,
                              chi_s=4600.0)


def test_no_silent_fallback(caplog):
    bad = FitSpec("lsq", 10, window=False)  # whole-curve degree 10: c2 < 0 on this curve
    with pytest.raises(FitError, match=r"lsq fit was rejected \(lsq: coeffs: c2 must be > 0"
                       r".*would be 'exact_deg"):
        _ = fit(SAMPLES, bad).primary
    with caplog.at_level(logging.WARNING, logger="fitting.fit"):
        cf = fit(SAMPLES, FitSpec("lsq", 10, window=False, fallback=True))
    assert cf.chosen.startswith("exact_deg")
    assert "lsq fit was rejected" in caplog.text
    assert cf.chosen in caplog.text
    # an admissible fit outside the tolerance is handed on when asked for, loudly
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="fitting.fit"):
        cf = fit(SAMPLES, FitSpec("features"))
    assert cf.chosen == "features"
    assert "outside the tolerance" in caplog.text
    assert "'auto' would hand on" in caplog.text


def test_monostable_is_an_error_unless_allowed():
    s = EnvelopeSamples.from_table(E, K_C * E**2)
    with pytest.raises(FitError, match="monostable"):
        _ = fit(s).primary
    assert not fit(s, FitSpec(allow_monostable=True)).primary.well.bistable
