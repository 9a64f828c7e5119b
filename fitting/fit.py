r"""Fits of the double well chi(eps) to a cell's energy curve W(eps).

The hand-over convention (docs/conventions.md, "chi = W / 3"): a homogeneous continuum at
strain eps stores :math:`\Psi = 3\chi(\varepsilon)` (three neighbour directions on the
triangular lattice), so the cell's energy density W maps to

.. math:: \chi = W / 3 .

:data:`CHI_PER_W` is that factor, and :func:`chi_from_W` / :func:`W_from_chi` are the only
places that apply it.

:func:`fit` takes the curve's :class:`~fitting.samples.EnvelopeSamples` and a
:class:`~fitting.spec.FitSpec` and returns a :class:`CurveFit`: the curve's features, the
paper's quartic through them, a least-squares fit and richer fits with the features exact
(the polynomial fits of :mod:`fitting.polynomial`, re-exported here), and the one the
specification hands on (:attr:`CurveFit.primary`).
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
from fitting.polynomial import (
    WINDOW_FLOOR,
    WINDOW_SAMPLES,
    Condition,
    FitResult,
    fit_polynomial,
    fit_quartic_to_features,
    fit_window,
)
from fitting.spec import FitSpec

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve
    from fitting.samples import EnvelopeSamples

__all__ = [
    "CHI_PER_W",
    "CONVENTION",
    "WINDOW_FLOOR",
    "WINDOW_SAMPLES",
    "Condition",
    "CurveFit",
    "FitError",
    "FitResult",
    "FitSpec",
    "W_from_chi",
    "chi_from_W",
    "fit",
    "fit_curve",
    "fit_energy_curve",
    "fit_polynomial",
    "fit_quartic_to_features",
    "fit_window",
]

logger = logging.getLogger(__name__)

CHI_PER_W = 1.0 / 3.0  # [-] chi = W / 3: Psi = 3 chi for the three lattice directions
#: what every fitted well's ``fit`` record says about the hand-over
CONVENTION = "chi = W / 3 (docs/conventions.md)"
_SHIFT_WARN = 0.5  # warn when the quartic's barrier moves by this fraction of eps_s - eps_b
_SAME_WELL_ATOL = 1e-6  # [-] a richer fit must keep its first open well at the curve's eps_s


class FitError(ValueError):
    """No admissible double well could be fitted."""


def chi_from_W(W: ArrayLike) -> NDArray:
    """Interaction energy chi [Pa] from the cell's energy density W [Pa]: ``chi = W / 3``."""
    return np.asarray(W, dtype=float) * CHI_PER_W


def W_from_chi(chi: ArrayLike) -> NDArray:
    """Energy density W [Pa] of a homogeneous state from chi [Pa]: ``W = 3 chi``."""
    return np.asarray(chi, dtype=float) / CHI_PER_W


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
        The least-squares fit of the specification (over the whole curve, or on its
        window); ``None`` if it is not an admissible well.
    extra
        Least-squares fits of higher degree with the features imposed exactly.
    failures
        Fit name -> why it gave no admissible well.
    spec
        The :class:`~fitting.spec.FitSpec` fitted, its window resolved (``eps_max`` set
        when ``window``).
    primary
        The fit ``spec`` hands on to the continuum.
    """

    eps: NDArray
    W: NDArray
    features: CurveFeatures
    quartic: FitResult | None
    lsq: FitResult | None
    extra: tuple[FitResult, ...] = ()
    failures: dict[str, str] = field(default_factory=dict)
    spec: FitSpec = field(default_factory=FitSpec)

    @property
    def primary(self) -> FitResult:
        """The fit handed to the continuum (:class:`FitError` when there is none).

        ``spec.method``'s fit (the quartic, the least-squares fit or the first fit with
        the features exact); with ``spec.fallback``, when it is missing, the quartic and
        then the least-squares fit.
        """
        chosen = {"features": self.quartic, "lsq": self.lsq,
                  "exact": self.extra[0] if self.extra else None}[self.spec.method]
        if chosen is not None:
            return chosen
        if self.spec.fallback:
            for r in (self.quartic, self.lsq):
                if r is not None:
                    return r
            raise FitError(f"no admissible double well fits this curve: {self.failures}")
        if self.spec.method == "features":
            raise FitError(
                f"no quartic through the features ({self.features.reason or self.failures})"
            )
        if self.spec.method == "lsq":
            raise FitError(self.failures.get("lsq", "no least-squares fit"))
        raise FitError(f"no fit with the features exact (degrees {list(self.spec.extra_degrees)}"
                       f"; {self.features.reason or self.failures})")

    def well(self, source: str = "") -> DoubleWell:
        """The primary DoubleWell with features, fit summary and residuals in ``fit``."""
        p = self.primary
        info: dict[str, Any] = {
            **p.summary(),
            "convention": CONVENTION,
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
            k: v
            for k, v in f.to_dict().items()
            if k not in ("domain", "reason", "reason_code")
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


def fit(samples: EnvelopeSamples, spec: FitSpec | None = None, *, name: str = "") -> CurveFit:
    """Features and double wells of a cell's energy curve, as ``spec`` says.

    Parameters
    ----------
    samples
        The curve's :class:`~fitting.samples.EnvelopeSamples` (W [Pa], its kinks and
        noise floor); ``EnvelopeSamples.from_curve(curve)`` for a cell FEA curve.
    spec
        The :class:`~fitting.spec.FitSpec` (default ``FitSpec()``: the paper's quartic,
        else the degree-4 least-squares fit over the whole curve).
    name
        Label of the wells.

    Returns
    -------
    CurveFit
        ``primary`` is the fit ``spec`` hands on.

    Examples
    --------
    >>> from fitting.samples import EnvelopeSamples
    >>> e = np.linspace(0.0, 0.4, 81)
    >>> W = 3 * (585000 * e**2 - 3677630 * e**3 + 6041910 * e**4)  # the paper's quartic
    >>> cf = fit(EnvelopeSamples.from_table(e, W))
    >>> cf.primary.method, [round(c / 1e6, 3) for c in cf.primary.well.coeffs]
    ('features', [0.585, -3.678, 6.042])
    >>> cf = fit(EnvelopeSamples.from_table(e, W), FitSpec("lsq", 8, window=True))
    >>> cf.spec.eps_max == cf.features.eps_s + (cf.features.eps_s - cf.features.eps_b)
    True
    """
    spec = FitSpec() if spec is None else spec
    feats = energy_features(samples.eps, samples.W, min_depth=samples.min_depth,
                            kinks=samples.kinks)
    return _fit_all(np.asarray(samples.eps), np.asarray(samples.W), feats, spec, name)


def _fit_all(e: NDArray, w: NDArray, feats: CurveFeatures, spec: FitSpec, name: str
             ) -> CurveFit:
    """The fits of ``spec`` to the samples ``e, w`` with features ``feats``."""
    chi = chi_from_W(w)  # the one hand-over from W to chi
    quartic, extra, failures = _feature_fits(e, chi, feats, spec.extra_degrees, name)
    eps_b = feats.eps_b if feats.bistable else None
    lsq = None
    if spec.window:
        em = spec.eps_max
        if em is None:
            em = feats.eps_s + (feats.eps_s - feats.eps_b) if feats.bistable else float(e.max())
        spec = replace(spec, eps_max=float(em))
        try:
            lsq = fit_window(e, chi, spec.degree, eps_max=spec.eps_max, weight=spec.weight,
                             eps_b=eps_b, name=name)
        except (DoubleWellError, ValueError) as exc:
            failures["lsq"] = str(exc)
            logger.warning("least-squares fit on the window failed: %s", exc)
    else:
        try:
            lsq = fit_polynomial(e, chi, spec.degree, eps_b=eps_b, name=name)
        except DoubleWellError as exc:
            failures["lsq"] = str(exc)
            logger.warning("least-squares degree-%d fit is not an admissible well: %s",
                           spec.degree, exc)
    return CurveFit(e, w, feats, quartic, lsq, tuple(extra), failures, spec)


def _feature_fits(e: NDArray, chi: NDArray, feats: CurveFeatures,
                  extra_degrees: tuple[int, ...], name: str
                  ) -> tuple[FitResult | None, list[FitResult], dict[str, str]]:
    """The quartic through the features and the fits with the features exact."""
    quartic = None
    extra: list[FitResult] = []
    failures: dict[str, str] = {}
    if not feats.bistable:
        return quartic, extra, failures
    eps_b = feats.eps_b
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
    return quartic, extra, failures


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

    :func:`fit` with ``FitSpec(degree=lsq_degree, extra_degrees=extra_degrees)``, for
    samples given as arrays.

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
    spec = FitSpec(degree=lsq_degree, extra_degrees=tuple(extra_degrees))
    feats = energy_features(e, w, **feature_kwargs)
    return _fit_all(e, w, feats, spec, name)


def fit_curve(curve: EnergyCurve, **kwargs: Any) -> CurveFit:
    """:func:`fit_energy_curve` of an :class:`cellfea.curve.EnergyCurve`'s lower envelope.

    Its kinks and noise floor are those of :meth:`EnvelopeSamples.from_curve
    <fitting.samples.EnvelopeSamples.from_curve>` unless ``kwargs`` give them.
    """
    from fitting.samples import EnvelopeSamples

    s = EnvelopeSamples.from_curve(curve)
    kwargs.setdefault("kinks", s.kinks)
    kwargs.setdefault("min_depth", s.min_depth)
    return fit_energy_curve(s.eps, s.W, **kwargs)
