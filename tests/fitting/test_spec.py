"""EnvelopeSamples, FitSpec, fit(samples, spec) and the typed reasons and errors."""

from __future__ import annotations

import numpy as np
import pytest

from continuum.simulate import RunStatus, SimulationStatus
from fitting import DoubleWell, DoubleWellError, FeatureReason, MonostableError
from fitting.features import CurveFeatures, energy_features
from fitting.fit import FitError, chi_from_W, fit, fit_energy_curve, fit_window
from fitting.samples import EnvelopeSamples
from fitting.spec import FitSpec

E = np.linspace(0.0, 0.34, 137)
KINKED = np.minimum(4.0e5 * E**2, 13850.0 + 0.5 * 1.4e7 * (E - 0.267) ** 2)


def test_envelope_samples_are_validated_before_any_fit():
    with pytest.raises(ValueError, match="eps, W: every sample must be finite"):
        EnvelopeSamples(np.array([0.0, 0.1]), np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="eps: need non-decreasing"):
        EnvelopeSamples(np.array([0.1, 0.0]), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="min_depth"):
        EnvelopeSamples(E, KINKED, min_depth=-1.0)
    s = EnvelopeSamples.from_table(E[::-1], KINKED[::-1], kinks=[(0.232, 21500.0)])
    assert np.array_equal(s.eps, E)
    assert np.array_equal(s.W, KINKED)
    assert s.kinks == ((0.232, 21500.0),)
    with pytest.raises(ValueError, match="read-only"):
        s.eps[0] = 1.0  # frozen arrays


def test_fit_spec_round_trips_and_names_bad_keys():
    s = FitSpec("lsq", 8, window=True, eps_max=0.3, weight="relative", fallback=False)
    assert FitSpec.from_dict(s.to_dict()) == s
    for bad, match in [({"method": "spline"}, "method"), ({"degree": 5}, "degree"),
                       ({"window": True, "degree": 2}, "degree: an even integer >= 4"),
                       ({"eps_max": -0.1}, "eps_max"), ({"degre": 4}, "unknown key")]:
        with pytest.raises(ValueError, match=match):
            FitSpec.from_dict(bad)


def test_fit_is_fit_energy_curve_and_the_window_fit():
    s = EnvelopeSamples.from_table(E, KINKED)
    legacy = FitSpec("features", 4, window=False, weight="uniform", fallback=True,
                     allow_monostable=True)
    a, b = fit(s, legacy), fit_energy_curve(E, KINKED)
    assert a.primary.well.coeffs == b.primary.well.coeffs
    cf = fit(s, FitSpec("lsq", 8, window=True, weight="relative", fallback=False))
    f = cf.features
    assert cf.spec.eps_max == f.eps_s + (f.eps_s - f.eps_b)
    ref = fit_window(E, chi_from_W(KINKED), 8, eps_max=cf.spec.eps_max, eps_b=f.eps_b)
    assert cf.primary.well.coeffs == ref.well.coeffs  # the same fit, to the bit


def test_strict_and_fallback_policies_on_a_monostable_curve():
    s = EnvelopeSamples.from_table(E, 1.4e5 * E**2)  # a mechanism: hinge bending only
    with pytest.raises(FitError, match=r"the curve is monostable.*allow_monostable"):
        _ = fit(s).primary
    p = fit(s, FitSpec(degree=4, window=False, allow_monostable=True)).primary  # parabola
    assert p.method == "lsq"
    assert p.well.coeffs == pytest.approx((1.4e5 / 3,), rel=1e-9)


def test_feature_reason_codes_and_their_json():
    f = energy_features(E, 1.4e5 * E**2)
    assert f.reason_code is FeatureReason.NO_MAXIMUM
    assert "no maximum" in f.reason
    rising = energy_features(E[:60], KINKED[:60])  # cut before the open well
    assert rising.reason_code in (FeatureReason.NO_MAXIMUM,
                                  FeatureReason.OPEN_WELL_UNRESOLVED)
    d = f.to_dict()
    assert d["reason_code"] == "no_maximum"
    assert d["reason"] == f.reason
    assert CurveFeatures.from_dict(d) == f
    legacy = {k: v for k, v in d.items() if k != "reason_code"}
    assert CurveFeatures.from_dict(legacy).reason_code is FeatureReason.UNKNOWN
    assert energy_features(E, KINKED).reason_code is FeatureReason.NONE


def test_monostable_error_is_a_double_well_error_of_its_own():
    with pytest.raises(MonostableError):
        DoubleWell((1.0e5, 0.0, 1.0e6))  # convex: no second well
    with pytest.raises(DoubleWellError) as info:
        DoubleWell((-1.0, 0.0, 1.0))  # c2 < 0: not admissible at all
    assert not isinstance(info.value, MonostableError)


def test_run_status_text_round_trips():
    for text in ("completed", "stalled", "failed: step 3 (t = 0.003 s): residual 1e-2"):
        s = RunStatus.parse(text)
        assert str(s) == text
        assert s.failed == text.startswith("failed")
    assert RunStatus.parse("failed: x").code is SimulationStatus.FAILED
    with pytest.raises(ValueError, match="status: one of"):
        RunStatus.parse("crashed")
