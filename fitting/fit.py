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

from fitting.candidates import Candidate, choose, evaluate, limit_curvature
from fitting.constrained import EXACT_DEGREES, fit_shape_constrained
from fitting.double_well import DoubleWell, DoubleWellError
from fitting.features import CurveFeatures, energy_features, exact_open_well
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
    "Candidate",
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
        The shape-constrained fits with the open well and the barrier height exact
        (:func:`~fitting.constrained.fit_shape_constrained`), one per degree that has one.
    failures
        Fit name -> why it gave no admissible well.
    spec
        The :class:`~fitting.spec.FitSpec` fitted, its window resolved (``eps_max`` set).
    candidates
        Every candidate with its error on the curve (:class:`~fitting.candidates.Candidate`).
    chosen
        Name of the candidate handed on (``""``: none, see ``choice``).
    choice
        Why that one (or why none): the text of the warning or error, if any.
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
    candidates: tuple[Candidate, ...] = ()
    chosen: str = ""
    choice: str = ""

    def candidate(self, name: str) -> Candidate | None:
        """The candidate called ``name`` (``None`` if there is none)."""
        return next((c for c in self.candidates if c.name == name), None)

    @property
    def primary(self) -> FitResult:
        """The fit handed to the continuum (:class:`FitError` when there is none).

        The candidate ``chosen`` by :func:`fit` (``spec.method``'s fit, or by error on the
        curve for ``auto``; see :mod:`fitting.spec`).
        """
        c = self.candidate(self.chosen) if self.chosen else None
        if c is None or c.result is None:
            raise FitError(self.choice or "no admissible double well fits this curve")
        return c.result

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
    feats = exact_open_well(feats, samples.open_well)  # the cell's own equilibrium
    return _fit_all(np.asarray(samples.eps), np.asarray(samples.W), feats, spec, name)


def _fit_all(e: NDArray, w: NDArray, feats: CurveFeatures, spec: FitSpec, name: str,
             *, exact_default: bool = True) -> CurveFit:
    """The fits of ``spec`` to the samples ``e, w`` with features ``feats``, and the choice."""
    chi = chi_from_W(w)  # the one hand-over from W to chi
    em = spec.eps_max
    if em is None:
        em = feats.eps_s + (feats.eps_s - feats.eps_b) if feats.bistable else float(e.max())
    spec = replace(spec, eps_max=float(em))
    quartic, failures = _quartic(e, chi, feats, name)
    degrees = spec.extra_degrees or (EXACT_DEGREES if exact_default else ())
    by_degree = _exact_fits(e, chi, feats, spec, degrees, name, failures)
    extra = [r for _, r in by_degree]
    eps_b = feats.eps_b if feats.bistable else None
    lsq = None
    try:
        if spec.window:
            lsq = fit_window(e, chi, spec.degree, eps_max=spec.eps_max, weight=spec.weight,
                             eps_b=eps_b, name=name)
        else:
            lsq = fit_polynomial(e, chi, spec.degree, eps_b=eps_b, name=name)
    except (DoubleWellError, ValueError) as exc:
        failures["lsq"] = str(exc)
        logger.info("least-squares degree-%d fit is not an admissible well: %s",
                    spec.degree, exc)
    named = [("features", quartic), ("lsq", lsq)]
    named += [(f"exact_deg{deg}", r) for deg, r in by_degree]  # by the degree asked for
    named += [(k.replace("lsq_features_exact_deg", "exact_deg"), None) for k in failures
              if k.startswith("lsq_features_exact_deg")]
    reasons = {"features": failures.get("quartic_features", feats.reason),
               "lsq": failures.get("lsq", "")}
    reasons.update({k.replace("lsq_features_exact_deg", "exact_deg"): v
                    for k, v in failures.items() if k.startswith("lsq_features_exact_deg")})
    cands = limit_curvature(tuple(evaluate(n, r, reasons.get(n, ""), feats, e, chi,
                                           spec.eps_max, spec.tolerance) for n, r in named))
    chosen, choice = _choose(cands, feats, spec)
    return CurveFit(e, w, feats, quartic, lsq, tuple(extra), failures, spec, cands, chosen,
                    choice)


def _choose(cands: tuple[Candidate, ...], feats: CurveFeatures, spec: FitSpec
            ) -> tuple[str, str]:
    """``(name of the candidate handed on, why)``; logs the warnings (module spec)."""
    by = {c.name: c for c in cands}
    table = "; ".join(f"{c.name}: {c.reason or 'ok'}" for c in cands)
    if not feats.bistable:
        lsq = by.get("lsq")
        if spec.allow_monostable and lsq is not None and lsq.result is not None:
            logger.warning("the curve is monostable (%s); handing on the monostable "
                           "least-squares fit (allow_monostable)", feats.reason)
            return "lsq", f"monostable curve ({feats.reason}); allow_monostable"
        return "", (f"the curve is monostable ({feats.reason}): no double well to hand on "
                    "(allow_monostable hands on the monostable least-squares fit)")
    auto = choose(cands)
    if spec.method == "auto":
        if auto is not None:
            return auto.name, (f"auto: {auto.name}, the smallest rms within the tolerance "
                               "and the curvature bound")
        return "", (f"no candidate holds the barrier height from the open well and the open "
                    f"well's strain within {100 * spec.tolerance:.3g} % of the curve's: "
                    f"{table}. The FEA barrier is a kink where the closed and the open branch "
                    "cross, which a polynomial reaches only by a shape constraint "
                    "(method 'exact', docs/fitting.md)")
    asked = [c for c in cands if c.name == spec.method or (
        spec.method == "exact" and c.name.startswith("exact_deg"))]
    ok = [c for c in asked if c.admissible]
    if ok:
        best = min(ok, key=lambda c: (not c.meets, c.rms))
        if not best.meets:
            logger.warning("the %s fit handed on is outside the tolerance: %s%s", best.name,
                           best.reason, "" if auto is None else
                           f" ('auto' would hand on {auto.name})")
        return best.name, f"{spec.method}: {best.name}" + ("" if best.meets else
                                                          f" ({best.reason})")
    why = "; ".join(f"{c.name}: {c.reason}" for c in asked) or "not fitted"
    alt = (auto.name if auto is not None else
           next((c.name for c in cands if c.admissible), ""))
    if spec.fallback and alt:
        logger.warning("the %s fit was rejected (%s); handing on %s instead (fallback)",
                       spec.method, why, alt)
        return alt, f"{spec.method} rejected ({why}); fallback: {alt}"
    hint = (f"; the fit chosen by its error on the curve would be {alt!r}" if auto else
            f"; no candidate is within the tolerance (admissible: {alt!r})" if alt else "")
    return "", f"the {spec.method} fit was rejected ({why}){hint}"


def _quartic(e: NDArray, chi: NDArray, feats: CurveFeatures, name: str
             ) -> tuple[FitResult | None, dict[str, str]]:
    """The paper's quartic through the features (``None`` when monostable), failures."""
    failures: dict[str, str] = {}
    if not feats.bistable:
        return None, failures
    chi_b = float(chi_from_W(feats.W_b))
    try:
        quartic = fit_quartic_to_features(feats.eps_b, chi_b, feats.eps_s,
                                          float(chi_from_W(feats.W_s)), eps=e, chi=chi,
                                          name=name)
    except DoubleWellError as exc:
        failures["quartic_features"] = str(exc)
        logger.info("no admissible quartic through the features: %s", exc)
        return None, failures
    if quartic.well.bistable and abs(quartic.eps_b_shift) > _SHIFT_WARN * (
            feats.eps_s - feats.eps_b):
        own = quartic.well.features
        logger.info("the paper's quartic puts its own barrier at eps = %.4f (curve: %.4f) "
                    "with chi = %.4g Pa (curve: %.4g Pa at eps_b)", own.eps_b, feats.eps_b,
                    own.chi_b, chi_b)
    return quartic, failures


def _exact_fits(e: NDArray, chi: NDArray, feats: CurveFeatures, spec: FitSpec,
                degrees: tuple[int, ...], name: str, failures: dict[str, str]
                ) -> list[tuple[int, FitResult]]:
    """``(degree, fit)`` of the shape-constrained fits of ``degrees`` that exist.

    Failures are recorded in ``failures``. A fit's polynomial can be of lower degree than
    asked for (a quartic curve fitted with degree 6); it keeps the degree asked for.
    """
    out: list[tuple[int, FitResult]] = []
    if not feats.bistable:
        return out
    k0 = float(chi_from_W(feats.stiffness_closed))  # the curve's chi''(0), held exactly
    closed = k0 if math.isfinite(k0) and k0 > 0.0 else None
    for deg in degrees:
        try:
            out.append((deg, fit_shape_constrained(
                e, chi, deg, eps_b=feats.eps_b, chi_b=float(chi_from_W(feats.W_b)),
                eps_s=feats.eps_s, chi_s=float(chi_from_W(feats.W_s)),
                eps_max=spec.eps_max, weight=spec.weight, barrier_at=spec.barrier_at,
                closed=closed, name=name)))
        except (DoubleWellError, ValueError) as exc:
            failures[f"lsq_features_exact_deg{deg}"] = str(exc)
            logger.info("degree-%d fit with exact features failed: %s", deg, exc)
    return out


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
    spec = FitSpec(method="features", degree=lsq_degree, window=False, weight="uniform",
                   extra_degrees=tuple(extra_degrees), fallback=True, allow_monostable=True)
    feats = energy_features(e, w, **feature_kwargs)
    return _fit_all(e, w, feats, spec, name, exact_default=False)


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
