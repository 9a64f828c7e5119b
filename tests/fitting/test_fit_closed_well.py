"""The fitted well keeps the cell's closed well: chi''(0) of the fit against the curve's.

The cached curves are ``samm run``'s three built-in cells (the default latex cell with
c = 0.009, 0.010, 0.011 L, P2, forward to 0.34 and back to 0.15) and the tutorial's
coarse P1 cell (c = 0.012 L), in ``tests/data/curves``. Each carries the FEA's own
closed-state tangent (``homogenised["tangent"]["closed"]["D"]``, basis vol, shear,
shear): its volumetric entry is d^2 W / d eps_vol^2 at eps = 0 with the fluctuations
relaxed, the quantity the samples' estimate must give, measured independently of them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fitting.constrained import fit_shape_constrained
from fitting.features import closed_stiffness, energy_features
from fitting.fit import FitSpec, fit
from fitting.samples import EnvelopeSamples

DATA = Path(__file__).resolve().parents[1] / "data" / "curves"
CELLS = ("c009", "c010", "c011")  # samm run's cells, in increasing hinge thickness c


def _curve(name):
    from cellfea.curve import EnergyCurve

    return EnergyCurve.load(DATA / name)


def _tangent_closed(curve) -> float:
    """W''(0) [Pa] from the FEA's closed-state tangent."""
    return float(curve.homogenised["tangent"]["closed"]["D"][0][0])


@pytest.fixture(scope="module")
def cell_fits():
    out = {}
    for name in CELLS:
        curve = _curve(name)
        out[name] = (curve, fit(EnvelopeSamples.from_curve(curve), FitSpec()))
    return out


def test_closed_stiffness_of_a_polynomial_is_exact():
    e = np.linspace(0.0, 0.3, 61)
    W = 120.0 * e**2 - 900.0 * e**3 + 4.0e3 * e**4 + 1.0e4 * e**5
    assert closed_stiffness(e, W, 0.12) == pytest.approx(240.0, rel=1e-9)
    # one sample only: a parabola through it
    assert closed_stiffness([0.0, 0.1], [0.0, 0.5], 0.1) == pytest.approx(100.0, rel=1e-12)
    assert np.isnan(closed_stiffness(e, W, 0.0))  # no sample on (0, reach]


@pytest.mark.parametrize("name", [*CELLS, "tutorial"])
def test_closed_stiffness_of_the_cells_matches_the_fea_tangent(name):
    curve = _curve(name)
    f = energy_features(*curve.lower_envelope())
    # the samples' quartic on (0, eps_b / 2] against the FEA's own tangent: 0.2 % on the
    # P2 cells (0.0085 strain steps); the tutorial's P1 cell has 0.025 steps, 5 samples
    assert f.stiffness_closed == pytest.approx(_tangent_closed(curve), rel=0.01)


@pytest.mark.parametrize("name", CELLS)
def test_auto_fit_holds_the_closed_well_of_each_pipeline_cell(cell_fits, name):
    curve, cf = cell_fits[name]
    target = _tangent_closed(curve) / 3.0  # chi''(0) = W''(0) / 3 [Pa]
    well = cf.primary.well
    assert cf.chosen.startswith("exact_deg"), cf.choice
    assert 2.0 * well.coeffs[0] == pytest.approx(target, rel=0.05)
    # and the barrier from the open well and the open well's strain stay the curve's
    c = cf.candidate(cf.chosen)
    assert abs(c.rel_error["barrier"]) <= 0.05
    assert abs(c.rel_error["eps_s"]) <= 0.05
    # every candidate that meets the rules holds chi''(0) within the tolerance
    for cand in cf.candidates:
        if cand.meets:
            assert abs(cand.rel_error["closed"]) <= 0.05, cand.name


def test_closed_well_is_monotone_in_the_hinge_thickness(cell_fits):
    c2 = [cell_fits[n][1].primary.well.coeffs[0] for n in CELLS]
    curve_c2 = [_tangent_closed(cell_fits[n][0]) / 6.0 for n in CELLS]
    assert np.all(np.diff(c2) > 0.0), c2
    # c2 = W''(0) / 6 of the curves: 39.8, 52.0, 65.6 Pa (a thicker hinge is stiffer)
    assert curve_c2 == pytest.approx([39.8, 52.0, 65.6], rel=0.01)
    assert c2 == pytest.approx(curve_c2, rel=0.05)


def test_candidates_that_miss_the_closed_well_are_not_handed_on(cell_fits):
    _, cf = cell_fits["c010"]
    for name in ("features", "lsq"):
        c = cf.candidate(name)
        assert c is not None
        assert c.result is not None
        assert not c.meets
    # the paper's quartic through the features is 40 times too stiff at eps = 0
    q = cf.candidate("features")
    assert q.rel_error["closed"] > 10.0
    assert "closed" in q.reason


def test_shape_constrained_fit_with_the_closed_well_exact():
    # a kinked double well: closed branch 4e5 e^2, an open parabola about 0.267
    e = np.linspace(0.0, 0.34, 137)
    chi = np.minimum(4e5 * e**2, 13850.0 + 7e6 * (e - 0.267) ** 2) / 3
    f = energy_features(e, 3.0 * chi)
    free = fit_shape_constrained(
        e, chi, 10, eps_b=f.eps_b, chi_b=f.W_b / 3, eps_s=f.eps_s, chi_s=f.W_s / 3, eps_max=0.30
    )
    held = fit_shape_constrained(
        e,
        chi,
        10,
        eps_b=f.eps_b,
        chi_b=f.W_b / 3,
        eps_s=f.eps_s,
        chi_s=f.W_s / 3,
        eps_max=0.30,
        closed=8e5 / 3,
    )
    assert float(held.well.d2chi(0.0)) == pytest.approx(8e5 / 3, rel=1e-8)
    assert held.well.features.barrier == pytest.approx((f.W_b - f.W_s) / 3, rel=1e-6)
    assert held.well.features.eps_s == pytest.approx(f.eps_s, abs=1e-5)
    # left free, the closed well is whatever the misfit elsewhere makes it
    assert abs(float(free.well.d2chi(0.0)) / (8e5 / 3) - 1.0) > 0.05
    with pytest.raises(ValueError, match="closed"):
        fit_shape_constrained(
            e, chi, 10, eps_b=f.eps_b, chi_b=f.W_b / 3, eps_s=f.eps_s, chi_s=f.W_s / 3, closed=-1.0
        )


def test_the_tutorial_hands_on_a_fit_that_meets_its_own_rules():
    import importlib.util

    ex = Path(__file__).resolve().parents[2] / "examples" / "ex03_tutorial.py"
    spec = importlib.util.spec_from_file_location("ex03_tutorial", ex)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert "features" not in mod.FIT_ARGS  # the tutorial's samm fit keeps auto's choice
    cf = fit(EnvelopeSamples.from_curve(_curve("tutorial")), FitSpec())
    c = cf.candidate(cf.chosen)
    assert c is not None, cf.choice
    assert c.meets, cf.choice
    assert abs(c.rel_error["closed"]) <= 0.05


@pytest.mark.parametrize("name", CELLS)
def test_exact_fits_rise_in_compression(cell_fits, name):
    _, cf = cell_fits[name]
    for c in cf.candidates:
        if c.name.startswith("exact_deg") and c.result is not None:
            w = c.result.well
            e = np.linspace(-0.5 * cf.spec.eps_max, 0.0, 201)[:-1]
            assert np.all(w.dchi(e) < 0.0), c.name  # chi falls towards the closed state
            assert not [r for r in w.stationary_points() if -0.5 * cf.spec.eps_max <= r < 0]


def test_a_well_in_compression_is_not_admissible():
    from numpy.polynomial import Polynomial

    from fitting.candidates import evaluate
    from fitting.double_well import DoubleWell
    from fitting.polynomial import FitResult

    # chi' = k e (e + 0.02)(e - 0.2)(e - 0.3)(e + 2): barrier 0.2, open well 0.3, and a
    # maximum at eps = -0.02 in compression
    d = Polynomial.fromroots([0.0, -0.02, 0.2, 0.3, -2.0]) * 1.0e6
    chi = d.integ(lbnd=0.0)
    well = DoubleWell(tuple(chi.coef[2:]))
    e = np.linspace(0.0, 0.45, 181)
    feats = energy_features(e, 3.0 * well.chi(e))
    c = evaluate(
        "lsq", FitResult(well, "lsq", (), 0.0, 0.0, 0.0), "", feats, e, well.chi(e), 0.4, 0.05
    )
    assert not c.admissible
    assert "compression, at eps = -0.02" in c.reason
