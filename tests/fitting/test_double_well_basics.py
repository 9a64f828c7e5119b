"""DoubleWell: the paper's quartic, derivatives, validation, JSON round trip."""

from __future__ import annotations

import numpy as np
import pytest

from fitting import DoubleWell, DoubleWellError

PAPER = (585000.0, -3677630.0, 6041910.0)


def test_paper_quartic_features_match_the_quoted_numbers():
    f = DoubleWell(PAPER).features
    # docs/conventions.md quotes 5 significant figures
    assert f.eps_b == pytest.approx(0.16752, abs=5e-6)
    assert f.chi_b == pytest.approx(3886.1, abs=0.05)
    assert f.eps_s == pytest.approx(0.28900, abs=5e-6)
    assert f.chi_s == pytest.approx(2237.6, abs=0.05)
    assert f.barrier == pytest.approx(f.chi_b - f.chi_s)


def test_derivatives_match_finite_differences():
    dw = DoubleWell(PAPER)
    e = np.linspace(-0.1, 0.45, 23)
    h = 1e-6
    np.testing.assert_allclose(dw.dchi(e), (dw.chi(e + h) - dw.chi(e - h)) / (2 * h),
                               rtol=1e-7, atol=1e-3)
    np.testing.assert_allclose(dw.d2chi(e), (dw.dchi(e + h) - dw.dchi(e - h)) / (2 * h),
                               rtol=1e-6, atol=1.0)
    assert dw.chi(0.0) == 0.0
    assert dw.dchi(0.0) == 0.0


def test_monostable_rejected_or_accepted():
    with pytest.raises(DoubleWellError, match="monostable"):
        DoubleWell((1.0, 0.0, 1.0))
    dw = DoubleWell((1.0, 0.0, 1.0), allow_monostable=True)
    assert not dw.bistable
    assert dw.eps_open == 0.0


@pytest.mark.parametrize(
    ("coeffs", "match"),
    [((-1.0, 0.0, 1.0), "c2 must be > 0"), ((1.0, 1.0), "bounded below"),
     ((1.0, 0.0, -1.0), "bounded below"), ((1.0, float("nan"), 1.0), "finite")],
)
def test_inadmissible_polynomials(coeffs, match):
    with pytest.raises(DoubleWellError, match=match):
        DoubleWell(coeffs)


def test_json_round_trip(tmp_path):
    dw = DoubleWell(PAPER, name="paper", fit={"method": "given"}, domain=(0.0, 0.4))
    dw.save(tmp_path / "d.json")
    again = DoubleWell.load(tmp_path / "d.json")
    assert again == dw
    assert again.coeffs == dw.coeffs
    assert again.fit == dw.fit


def test_sextic_double_well_has_features():
    # chi = e^2 (e - 0.1)^2 (e - 0.3)^2-like shape: wells at 0 and near 0.3 after expansion
    poly = np.poly1d([1.0, 0.0]) ** 2 * np.poly1d([1.0, -0.3]) ** 2 * np.poly1d([1.0, 0.5])
    # make it even degree with positive leading coefficient: multiply by (e + 0.5) again
    poly = poly * np.poly1d([1.0, 0.5])
    c = poly.coeffs[::-1][2:] * 1e6  # powers 2..6
    dw = DoubleWell(tuple(c))
    assert dw.features.eps_s == pytest.approx(0.3, abs=1e-9)
