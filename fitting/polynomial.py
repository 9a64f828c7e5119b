r"""Polynomial double wells fitted to samples of chi(eps).

Every fit here is of :math:`\chi(\varepsilon) = \sum_{k=2}^n c_k \varepsilon^k`, so
:math:`\chi(0) = \chi'(0) = 0` hold exactly by construction:

- :func:`fit_quartic_to_features`, the paper's quartic (Front. Robot. AI 8:673478 (2021),
  doi 10.3389/frobt.2021.673478, Sec. 2): three linear conditions for three coefficients,
  :math:`\chi(\varepsilon_b) = \chi_b`, :math:`\chi(\varepsilon_s) = \chi_s`,
  :math:`\chi'(\varepsilon_s) = 0`; all three are exact. :math:`\chi'(\varepsilon_b) = 0`
  is *not* imposed, so the polynomial's own maximum lands at some
  :math:`\hat\varepsilon_b \ne \varepsilon_b`; the fit reports the shift.
- :func:`fit_polynomial`, least squares over the whole curve, of any even degree, with
  optional exact (equality) conditions at chosen strains, e.g. a degree-6 well that has
  exactly the curve's barrier and open well *and* follows the curve in between.
- :func:`fit_window`, least squares of chosen degree on a strain window
  :math:`[0, \varepsilon_{max}]`, the curve resampled on uniform strains, with relative
  weights: it follows a cell-FEA curve whose stiff tail past the open well and kinked
  barrier (a branch crossing) defeat the two above.

Each returns a :class:`FitResult` whose ``well`` is a :class:`~fitting.DoubleWell`, so the
continuum consumes any of them the same way. :mod:`fitting.fit` puts them together for an
energy curve (chi = W / 3, docs/conventions.md).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fitting.double_well import DoubleWell, MonostableError

__all__ = [
    "WINDOW_FLOOR",
    "WINDOW_SAMPLES",
    "Condition",
    "FitResult",
    "fit_polynomial",
    "fit_quartic_to_features",
    "fit_window",
]

logger = logging.getLogger(__name__)

_TRIM_RTOL = 1e-9  # leading terms below this fraction of the largest one are round-off
WINDOW_FLOOR = 0.1  # [-] relative weights 1 / (chi + floor max chi)^2 in fit_window
WINDOW_SAMPLES = 200  # uniform strains the curve is resampled on in fit_window


@dataclass(frozen=True)
class Condition:
    """An exact linear condition ``d^order chi / d eps^order (eps) = value``.

    Attributes
    ----------
    eps
        Strain where it holds.
    value
        Target value [Pa] (for ``order = 1``: Pa per unit strain).
    order
        0 for chi itself, 1 for chi'.
    """

    eps: float
    value: float
    order: int = 0

    def row(self, powers: NDArray) -> NDArray:
        """Coefficients of ``(c2, ..., cn)`` in this condition."""
        k = powers.astype(float)
        if self.order == 0:
            return self.eps**k
        if self.order == 1:
            return k * self.eps ** (k - 1)
        raise ValueError(f"order: 0 or 1, got {self.order}")

    def describe(self) -> str:
        """``"chi(0.289) = 2237.6"`` style text."""
        name = "chi" if self.order == 0 else "chi'"
        return f"{name}({self.eps:.6g}) = {self.value:.6g}"


@dataclass(frozen=True)
class FitResult:
    """A fitted double well with how it was fitted and how well it matches.

    Attributes
    ----------
    well
        The fitted :class:`~fitting.DoubleWell` (``allow_monostable`` if the fit is one).
    method
        ``"features"`` (the paper's quartic), ``"lsq"`` or ``"lsq+features"`` (least
        squares with the features exact).
    exact
        The conditions the polynomial meets exactly (to round-off), as text.
    eps_b_shift
        The polynomial's own barrier strain minus the curve's eps_b (``nan`` when either
        is missing).
    residual_rms, residual_max
        RMS and largest ``|chi_fit - chi_data|`` over the samples [Pa] (``nan`` without
        samples).
    cov_unit
        ``(A^T W A)^{-1}`` of the least-squares problem (the coefficient covariance per unit
        sample variance), shape ``(n_coef, n_coef)``; ``None`` for the feature fit.
    """

    well: DoubleWell
    method: str
    exact: tuple[str, ...]
    eps_b_shift: float
    residual_rms: float
    residual_max: float
    cov_unit: NDArray | None = field(default=None, compare=False)

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable summary (goes into ``DoubleWell.fit``)."""

        def _f(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        return {
            "method": self.method,
            "exact": list(self.exact),
            "eps_b_shift": _f(self.eps_b_shift),
            "residual_rms": _f(self.residual_rms),
            "residual_max": _f(self.residual_max),
        }


def _make_well(coeffs: NDArray, *, eps_max: float | None = None, **kwargs: Any) -> DoubleWell:
    """DoubleWell, falling back to ``allow_monostable`` for a monostable polynomial.

    Leading coefficients whose term is round-off over ``|eps| <= eps_max`` (below
    ``1e-9`` of the largest term) are set to zero, so that e.g. a quartic fitted to a
    parabola is a parabola rather than a polynomial with a tiny negative ``c4``.
    """
    c = np.array(coeffs, dtype=float)
    if eps_max is not None and eps_max > 0:
        terms = np.abs(c) * eps_max ** np.arange(2, c.size + 2, dtype=float)
        while c.size > 1 and terms[c.size - 1] < _TRIM_RTOL * terms.max():
            c = c[:-1]
    try:
        return DoubleWell(tuple(c), **kwargs)
    except MonostableError:
        well = DoubleWell(tuple(c), allow_monostable=True, **kwargs)
        logger.info("fitted polynomial is monostable: %s", well.describe())
        return well


def _residuals(well: DoubleWell, eps: NDArray | None, chi: NDArray | None) -> tuple[float, float]:
    if eps is None or chi is None or eps.size == 0:
        return math.nan, math.nan
    r = well.chi(eps) - chi
    return float(np.sqrt(np.mean(r**2))), float(np.max(np.abs(r)))


def fit_quartic_to_features(
    eps_b: float,
    chi_b: float,
    eps_s: float,
    chi_s: float,
    *,
    eps: ArrayLike | None = None,
    chi: ArrayLike | None = None,
    name: str = "",
) -> FitResult:
    r"""The paper's quartic through the barrier and the open well.

    Solves for :math:`(c_2, c_3, c_4)` in

    .. math::
        \chi(\varepsilon_b) = \chi_b, \quad \chi(\varepsilon_s) = \chi_s,
        \quad \chi'(\varepsilon_s) = 0,

    three linear equations, all met exactly; :math:`\chi(0) = \chi'(0) = 0` hold by the
    form of the polynomial. The polynomial's own maximum :math:`\hat\varepsilon_b` is
    free, and ``eps_b_shift`` reports :math:`\hat\varepsilon_b - \varepsilon_b`.

    Parameters
    ----------
    eps_b, chi_b
        Barrier strain and chi there [Pa].
    eps_s, chi_s
        Open-state strain and chi there [Pa].
    eps, chi
        Optional samples of the curve (chi units [Pa]) for the residuals.
    name
        Label of the well.

    Returns
    -------
    FitResult

    Examples
    --------
    >>> r = fit_quartic_to_features(0.16752, 3886.1, 0.28900, 2237.6)
    >>> [round(c / 1e6, 3) for c in r.well.coeffs]
    [0.585, -3.678, 6.042]
    """
    if not 0.0 < eps_b < eps_s:
        raise ValueError(f"eps_b, eps_s: need 0 < eps_b < eps_s, got {eps_b}, {eps_s}")
    powers = np.arange(2, 5)
    conds = (Condition(eps_b, chi_b), Condition(eps_s, chi_s), Condition(eps_s, 0.0, 1))
    A = np.array([c.row(powers) for c in conds])
    b = np.array([c.value for c in conds])
    coeffs = np.linalg.solve(A, b)
    e = None if eps is None else np.asarray(eps, dtype=float)
    x = None if chi is None else np.asarray(chi, dtype=float)
    well = _make_well(coeffs, eps_max=eps_s, name=name)
    f = well.features
    shift = f.eps_b - eps_b if f.bistable else math.nan
    rms, rmax = _residuals(well, e, x)
    result = FitResult(
        well=well,
        method="features",
        exact=("chi(0) = 0", "chi'(0) = 0", *(c.describe() for c in conds)),
        eps_b_shift=shift,
        residual_rms=rms,
        residual_max=rmax,
    )
    logger.debug("quartic through features: %s, eps_b shift %.3g", well.describe(), shift)
    return result


def fit_polynomial(
    eps: ArrayLike,
    chi: ArrayLike,
    degree: int = 4,
    *,
    conditions: tuple[Condition, ...] = (),
    weights: ArrayLike | None = None,
    eps_b: float | None = None,
    name: str = "",
) -> FitResult:
    r"""Least-squares polynomial double well over the whole curve.

    Minimises :math:`\sum_i w_i (\chi(\varepsilon_i) - \chi_i)^2` over
    :math:`(c_2, \dots, c_n)`, ``n = degree``, subject to the exact ``conditions``
    (solved by the null-space method). Columns are scaled by
    :math:`\max|\varepsilon|^k` for conditioning.

    Parameters
    ----------
    eps, chi
        Samples, chi in Pa (apply :func:`chi_from_W` to a cell's W first).
    degree
        Even degree ``n >= 2`` (an odd degree is unbounded below; DoubleWell refuses it).
    conditions
        Exact linear conditions, fewer than ``degree - 1``.
    weights
        Per-sample weights ``w_i`` (default 1).
    eps_b
        The curve's barrier strain, to report ``eps_b_shift``.
    name
        Label of the well.

    Returns
    -------
    FitResult
        ``cov_unit`` is the coefficient covariance per unit sample variance: with
        independent noise of standard deviation sigma on chi_i (and unit weights), the
        coefficients scatter with covariance ``sigma^2 cov_unit``.
    """
    if degree < 2 or degree % 2:
        raise ValueError(f"degree: an even integer >= 2, got {degree}")
    e = np.asarray(eps, dtype=float).ravel()
    x = np.asarray(chi, dtype=float).ravel()
    if e.shape != x.shape:
        raise ValueError(f"eps and chi: need the same length, got {e.size} and {x.size}")
    powers = np.arange(2, degree + 1)
    n_coef = powers.size
    if len(conditions) >= n_coef:
        raise ValueError(
            f"conditions: {len(conditions)} exact conditions leave nothing to fit with "
            f"{n_coef} coefficients (degree {degree})"
        )
    if e.size < n_coef - len(conditions):
        raise ValueError(f"eps: need at least {n_coef - len(conditions)} samples, got {e.size}")
    w = np.ones_like(e) if weights is None else np.asarray(weights, dtype=float).ravel()
    scale = float(np.max(np.abs(e))) or 1.0
    colscale = scale ** powers.astype(float)
    A = (e[:, None] / scale) ** powers[None, :]  # columns c_k * scale^k
    sw = np.sqrt(w)
    Aw, xw = A * sw[:, None], x * sw
    if conditions:
        C = np.array([c.row(powers) for c in conditions]) / colscale  # acts on y = c scale^k
        d = np.array([c.value for c in conditions])
        # particular solution and null space of C (acting on scaled coefficients)
        y0 = np.linalg.lstsq(C, d, rcond=None)[0]
        _, sv, vt = np.linalg.svd(C)
        rank = int(np.sum(sv > sv[0] * 1e-12))
        N = vt[rank:].T
        z, *_ = np.linalg.lstsq(Aw @ N, xw - Aw @ y0, rcond=None)
        y = y0 + N @ z
        M = Aw @ N
        cov_y = N @ np.linalg.inv(M.T @ M) @ N.T
    else:
        y, *_ = np.linalg.lstsq(Aw, xw, rcond=None)
        cov_y = np.linalg.inv(Aw.T @ Aw)
    coeffs = y / colscale
    cov = cov_y / np.outer(colscale, colscale)
    domain = (float(e.min()), float(e.max())) if e.min() < e.max() else None
    well = _make_well(coeffs, eps_max=scale, name=name, domain=domain)
    rms, rmax = _residuals(well, e, x)
    f = well.features
    shift = f.eps_b - eps_b if (eps_b is not None and f.bistable) else math.nan
    exact = ("chi(0) = 0", "chi'(0) = 0", *(c.describe() for c in conditions))
    logger.debug("least-squares degree %d: %s, rms %.3g Pa", degree, well.describe(), rms)
    return FitResult(well, "lsq", exact, shift, rms, rmax, cov)


def fit_window(
    eps: ArrayLike,
    chi: ArrayLike,
    degree: int = 8,
    *,
    eps_max: float | None = None,
    weight: str = "relative",
    n_samples: int = WINDOW_SAMPLES,
    eps_b: float | None = None,
    name: str = "",
) -> FitResult:
    r"""Least-squares double well on the window :math:`[0, \varepsilon_{max}]` of a curve.

    The samples with :math:`\varepsilon \le \varepsilon_{max}` are interpolated
    linearly onto ``n_samples`` uniform strains (so that densely sampled stretches, e.g.
    the FEA's cut-backs near a fold, do not dominate) and fitted by :func:`fit_polynomial`
    with weights

    .. math:: w_i = (\chi_i + f \max_j \chi_j)^{-2}, \quad f = 0.1

    (``weight = "relative"``: the relative error counts, so the small energies near the
    closed state are followed too and the polynomial grows no spurious well there) or
    :math:`w_i = 1` (``"uniform"``). A window that ends a little past the open well
    keeps the steep rise beyond it (contact, stretched ligaments) from pulling the
    polynomial off the wells.

    Parameters
    ----------
    eps, chi
        Samples, chi in Pa (apply :func:`chi_from_W` to a cell's W first).
    degree
        Even degree ``>= 4``.
    eps_max
        Upper end of the window (default: the largest sample).
    weight
        ``"relative"`` or ``"uniform"``.
    n_samples
        Number of uniform strains of the resampled curve.
    eps_b
        The curve's barrier strain, to report ``eps_b_shift``.
    name
        Label of the well.

    Returns
    -------
    FitResult
        ``method = "lsq"``; the residuals are over the resampled window [Pa].

    Examples
    --------
    >>> e = np.linspace(0.0, 0.4, 801)
    >>> chi = 585000 * e**2 - 3677630 * e**3 + 6041910 * e**4
    >>> r = fit_window(e, chi, 8, eps_max=0.35)
    >>> round(r.well.features.eps_s, 3), round(r.well.features.chi_s)
    (0.289, 2238)
    """
    if degree < 4 or degree % 2:
        raise ValueError(f"degree: an even integer >= 4, got {degree}")
    if weight not in ("relative", "uniform"):
        raise ValueError(f"weight: 'relative' or 'uniform', got {weight!r}")
    e = np.asarray(eps, dtype=float).ravel()
    x = np.asarray(chi, dtype=float).ravel()
    order = np.argsort(e, kind="stable")
    e, x = e[order], x[order]
    hi = float(e.max()) if eps_max is None else float(eps_max)
    if not e.min() < hi:
        raise ValueError(f"eps_max: need a window above the smallest strain {e.min():.4g}, "
                         f"got {hi:.4g}")
    hi = min(hi, float(e.max()))
    g = np.linspace(float(e.min()), hi, int(n_samples))
    y = np.interp(g, e, x)
    w = None
    if weight == "relative":
        w = 1.0 / (np.abs(y) + WINDOW_FLOOR * float(np.max(np.abs(y)))) ** 2
    r = fit_polynomial(g, y, degree, weights=w, eps_b=eps_b, name=name)
    return replace(r, exact=(*r.exact, f"window [{g[0]:.4g}, {hi:.4g}], {weight} weights"))
