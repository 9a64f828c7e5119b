r"""Fits of the double well chi(eps) to a cell's energy curve W(eps).

The hand-over convention (DESIGN.md, "Conventions every stage shares"): a homogeneous
continuum at strain eps stores :math:`\Psi = 3\chi(\varepsilon)` (three neighbour
directions on the triangular lattice), so the cell's energy density W maps to

.. math:: \chi = W / 3 .

:data:`CHI_PER_W` is that factor, and :func:`chi_from_W` / :func:`W_from_chi` are the only
places that apply it.

Two fits are offered, both of :math:`\chi(\varepsilon) = \sum_{k=2}^n c_k \varepsilon^k`
(so :math:`\chi(0) = \chi'(0) = 0` hold exactly by construction):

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

Both return a :class:`FitResult` whose ``well`` is a :class:`~fitting.DoubleWell`, so the
continuum consumes any of them the same way.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fitting.double_well import DoubleWell, DoubleWellError
from fitting.features import CurveFeatures, energy_features

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve

__all__ = [
    "CHI_PER_W",
    "Condition",
    "CurveFit",
    "FitError",
    "FitResult",
    "W_from_chi",
    "chi_from_W",
    "fit_curve",
    "fit_energy_curve",
    "fit_polynomial",
    "fit_quartic_to_features",
    "fit_window",
]

logger = logging.getLogger(__name__)

CHI_PER_W = 1.0 / 3.0  # [-] chi = W / 3: Psi = 3 chi for the three lattice directions
_SHIFT_WARN = 0.5  # warn when the quartic's barrier moves by this fraction of eps_s - eps_b
_SAME_WELL_ATOL = 1e-6  # [-] a richer fit must keep its first open well at the curve's eps_s
_TRIM_RTOL = 1e-9  # leading terms below this fraction of the largest one are round-off
WINDOW_FLOOR = 0.1  # [-] relative weights 1 / (chi + floor max chi)^2 in fit_window
WINDOW_SAMPLES = 200  # uniform strains the curve is resampled on in fit_window


class FitError(ValueError):
    """No admissible double well could be fitted."""


def chi_from_W(W: ArrayLike) -> NDArray:
    """Interaction energy chi [Pa] from the cell's energy density W [Pa]: ``chi = W / 3``."""
    return np.asarray(W, dtype=float) * CHI_PER_W


def W_from_chi(chi: ArrayLike) -> NDArray:
    """Energy density W [Pa] of a homogeneous state from chi [Pa]: ``W = 3 chi``."""
    return np.asarray(chi, dtype=float) / CHI_PER_W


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
    except DoubleWellError as exc:
        if "monostable" not in str(exc):
            raise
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


@dataclass(frozen=True)
class CurveFit:
    """Features of a cell's W(eps) and the double wells fitted to it.

    Attributes
    ----------
    eps, W
        The samples fitted (a lower envelope), W in Pa.
    features
        :class:`~fitting.features.CurveFeatures` of W (energies in W units, Pa).
    quartic
        The paper's quartic through the features (``None`` when monostable).
    lsq
        Least-squares fit over the whole curve (degree ``lsq_degree``); ``None`` if it is
        not an admissible well.
    extra
        Least-squares fits of higher degree with the features imposed exactly.
    failures
        Fit name -> why it gave no admissible well.
    primary
        ``quartic`` when bistable, else ``lsq``: the one handed to the continuum.
    """

    eps: NDArray
    W: NDArray
    features: CurveFeatures
    quartic: FitResult | None
    lsq: FitResult | None
    extra: tuple[FitResult, ...] = ()
    failures: dict[str, str] = field(default_factory=dict)

    @property
    def primary(self) -> FitResult:
        """The fit handed to the continuum (raises :class:`FitError` when there is none)."""
        if self.quartic is not None:
            return self.quartic
        if self.lsq is not None:
            return self.lsq
        raise FitError(f"no admissible double well fits this curve: {self.failures}")

    def well(self, source: str = "") -> DoubleWell:
        """The primary DoubleWell with features, fit summary and residuals in ``fit``."""
        p = self.primary
        info: dict[str, Any] = {
            **p.summary(),
            "convention": "chi = W / 3 (DESIGN.md)",
            "curve_features_W": self.features.to_dict(),
            "lsq": None
            if self.lsq is None
            else self.lsq.summary() | {"coeffs": list(self.lsq.well.coeffs)},
        }
        if self.failures:
            info["failures"] = dict(self.failures)
        if source:
            info["source"] = source
        return DoubleWell(
            p.well.coeffs,
            allow_monostable=p.well.allow_monostable,
            name=p.well.name,
            fit=info,
            domain=(float(self.eps.min()), float(self.eps.max())),
        )

    def point_record(self) -> dict[str, Any]:
        """Flat dict of the features and coefficients (what a design-map point returns).

        Without an admissible fit the features are still returned, with ``coeffs = []``
        and ``fit_error``.
        """
        f = self.features
        rec: dict[str, Any] = {
            k: v for k, v in f.to_dict().items() if k not in ("domain", "reason")
        }
        rec = {k: (math.nan if v is None else v) for k, v in rec.items()}
        rec["bistable"] = bool(f.bistable)
        rec["reason"] = f.reason
        rec["lsq_residual_rms"] = math.nan if self.lsq is None else self.lsq.residual_rms
        try:
            p = self.primary
        except FitError as exc:  # the features still count; there is just no chi to hand on
            rec.update(coeffs=[], fit_method="none", fit_error=str(exc))
            rec.update(eps_b_shift=math.nan, residual_rms=math.nan)
            return rec
        rec["coeffs"] = [float(c) for c in p.well.coeffs]
        rec["fit_method"] = p.method
        rec["eps_b_shift"] = p.eps_b_shift
        rec["residual_rms"] = p.residual_rms
        return rec


def fit_energy_curve(
    eps: ArrayLike,
    W: ArrayLike,
    *,
    lsq_degree: int = 4,
    extra_degrees: tuple[int, ...] = (),
    name: str = "",
    **feature_kwargs: Any,
) -> CurveFit:
    """Features, the paper's quartic and a least-squares fit of a sampled W(eps).

    Parameters
    ----------
    eps, W
        Samples of the cell's energy density [Pa] (a lower envelope is fine).
    lsq_degree
        Degree of the least-squares fit over the whole curve.
    extra_degrees
        Further even degrees fitted by least squares with the features imposed exactly
        (chi and chi' = 0 at eps_b and eps_s); richer double wells for the continuum.
    name
        Label of the wells.
    **feature_kwargs
        Passed on to :func:`~fitting.features.energy_features`.

    Returns
    -------
    CurveFit
    """
    e = np.asarray(eps, dtype=float).ravel()
    w = np.asarray(W, dtype=float).ravel()
    feats = energy_features(e, w, **feature_kwargs)
    chi = chi_from_W(w)  # the one hand-over from W to chi
    quartic = None
    extra: list[FitResult] = []
    failures: dict[str, str] = {}
    eps_b = feats.eps_b if feats.bistable else None
    if feats.bistable:
        chi_b, chi_s = float(chi_from_W(feats.W_b)), float(chi_from_W(feats.W_s))
        try:
            quartic = fit_quartic_to_features(
                feats.eps_b, chi_b, feats.eps_s, chi_s, eps=e, chi=chi, name=name
            )
        except DoubleWellError as exc:
            failures["quartic_features"] = str(exc)
            logger.warning("no admissible quartic through the features: %s", exc)
        if quartic is not None and quartic.well.bistable:
            own = quartic.well.features
            if abs(quartic.eps_b_shift) > _SHIFT_WARN * (feats.eps_s - feats.eps_b):
                logger.warning(
                    "the paper's quartic puts its own barrier at eps = %.4f (curve: %.4f) with "
                    "chi = %.4g Pa (curve: %.4g Pa at eps_b); a richer well "
                    "(extra_degrees) may follow the curve better",
                    own.eps_b,
                    feats.eps_b,
                    own.chi_b,
                    chi_b,
                )
        conds = (
            Condition(feats.eps_b, chi_b),
            Condition(feats.eps_b, 0.0, 1),
            Condition(feats.eps_s, chi_s),
            Condition(feats.eps_s, 0.0, 1),
        )
        for deg in extra_degrees:
            try:
                r = fit_polynomial(e, chi, deg, conditions=conds, eps_b=eps_b, name=name)
                own = r.well.features
                if not (own.bistable and abs(own.eps_s - feats.eps_s) < _SAME_WELL_ATOL):
                    raise DoubleWellError(
                        f"the degree-{deg} polynomial meets the features but its own first "
                        f"wells are elsewhere ({r.well.describe()})"
                    )
                extra.append(replace(r, method="lsq+features"))
            except (DoubleWellError, ValueError) as exc:
                failures[f"lsq_features_exact_deg{deg}"] = str(exc)
                logger.warning("degree-%d fit with exact features failed: %s", deg, exc)
    lsq = None
    try:
        lsq = fit_polynomial(e, chi, lsq_degree, eps_b=eps_b, name=name)
    except DoubleWellError as exc:
        failures["lsq"] = str(exc)
        logger.warning("least-squares degree-%d fit is not an admissible well: %s", lsq_degree, exc)
    return CurveFit(e, w, feats, quartic, lsq, tuple(extra), failures)


def fit_curve(curve: EnergyCurve, **kwargs: Any) -> CurveFit:
    """:func:`fit_energy_curve` of an :class:`cellfea.curve.EnergyCurve`'s lower envelope."""
    from fitting.features import curve_kinks, envelope_min_depth

    eps, W = curve.lower_envelope()
    kwargs.setdefault("kinks", curve_kinks(curve))
    kwargs.setdefault("min_depth", envelope_min_depth(W))
    return fit_energy_curve(eps, W, **kwargs)
