r"""Each candidate double well's error on the curve, and the choice among them.

A candidate (the paper's quartic, the least-squares fit, the fits with the features
exact) is measured against the curve it was fitted to, in chi units
(:math:`\chi = W / 3`, docs/conventions.md):

- the barrier strain :math:`\varepsilon_b` and its height **seen from the open well**,
  :math:`\chi_b - \chi_s` (what a front must overcome to leave the open state);
- the open well's strain :math:`\varepsilon_s` and level :math:`\chi_s`;
- the rms of :math:`\chi_{fit} - \chi` over the samples in the window
  :math:`[0, \varepsilon_{max}]` (the same window for every candidate).

- the closed well's curvature :math:`\chi''(0)` against the curve's
  (:func:`fitting.features.closed_stiffness`, ``closed`` in the tables);
- the **spinodal curvature** :math:`\kappa = -\min \chi''` over the window (the
  steepest negative curvature, at the barrier).

A candidate is *admissible* when it is a double well whose only stationary points on
:math:`[-\varepsilon_{max} / 2, \varepsilon_{max}]` are the closed well, one barrier and
one open well (no well or barrier in compression); it *meets the
tolerance* when, besides, the barrier height from the open well, the open-well strain and
the closed well's curvature are within ``tolerance`` (relative) of the curve's, and it is
*smooth enough* (:func:`limit_curvature`): its spinodal curvature at most
``SPINODAL_FACTOR`` times the smallest among the candidates within the tolerance.
:func:`choose` picks the candidate that meets both with the smallest rms.

Why the closed well counts: every front starts there (the impact closes a region, and
the front runs into the closed state), so :math:`\chi''(0)` sets how the closed region
pulls on its open neighbours, and the length model's gradient modulus is
:math:`6 c_2 \ell^2`. A fit that holds the barrier and the open well but not the closed
well hands the continuum a cell 8-14 times stiffer there than the one computed (the
shape-constrained fits with :math:`\chi''(0)` left to the misfit, on the default latex
cells); the fits with the closed well exact (:mod:`fitting.constrained`) hold it.

Why the curvature bound (docs/fitting.md, "Why auto bounds the curvature"): the FEA
barrier is a kink, so a smooth fit that puts its barrier closer to the kink must turn
faster, :math:`\kappa \ge 2 (\chi_b - \chi_s) / (\varepsilon_s - \hat\varepsilon_b)^2`,
and the high-degree fits that win on rms do (degree 14 on ``samm run``'s cells: 2.2 times
the degree-8 fit's :math:`\kappa`). The continuum's implicit step is convex only for
:math:`\Delta t \lesssim \beta / \kappa` (overdamped), so such a fit cuts the scene's
time step. On ``samm run``'s strip (the lattice, accuracy 0.05) the fits of degree 8 and
10 (auto's choice, 1.14-1.15 times as sharp) run to the end without a cut-back or a
line-search backtrack; degree 14 fails at its fourth step (2815 backtracks, dt halved six
times).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fitting.features import CurveFeatures
from fitting.polynomial import FitResult

__all__ = ["COMPRESSION", "SPINODAL_FACTOR", "Candidate", "choose", "evaluate",
           "limit_curvature"]

_KEYS = ("eps_b", "barrier", "eps_s", "chi_s", "closed")
_CHECKED = ("barrier", "eps_s", "closed")  # what the tolerance is on
SPINODAL_FACTOR = 1.5  # most kappa of a candidate over the smoothest one within the tolerance
#: no stationary point on [-COMPRESSION eps_max, 0): the closed state is a well in compression
#: too (the continuum's strains dip below 0 next to a closed region)
COMPRESSION = 0.5
_N_CURV = 2001  # strains on which chi'' is sampled over the window


@dataclass(frozen=True)
class Candidate:
    r"""A candidate fit, its error on the curve and whether it may be handed on.

    Attributes
    ----------
    name
        ``"features"``, ``"lsq"`` or ``"exact_degN"``.
    result
        The fit (``None`` when it could not be made).
    reason
        Why it is not admissible, or why it misses the tolerance; ``""`` when it meets it.
    curve, fitted
        ``eps_b, barrier, eps_s, chi_s, closed`` of the curve and of the fit (chi units
        [Pa]); ``barrier = chi_b - chi_s``, ``closed = chi''(0)``.
    rel_error
        ``fitted / curve - 1`` of each.
    rms
        rms of ``chi_fit - chi`` over the window's samples [Pa].
    admissible, meets
        A double well with one barrier and one open well in the window; and within the
        tolerance on ``barrier``, ``eps_s`` and ``closed`` and smooth enough
        (:func:`limit_curvature`).
    curvature
        ``spinodal`` (:math:`-\min \chi''` over the window), ``max`` (:math:`\max
        \chi''` there) and ``closed`` (:math:`\chi''(0)`) [Pa].
    """

    name: str
    result: FitResult | None
    reason: str
    curve: dict[str, float] = field(default_factory=dict)
    fitted: dict[str, float] = field(default_factory=dict)
    rel_error: dict[str, float] = field(default_factory=dict)
    rms: float = math.nan
    admissible: bool = False
    meets: bool = False
    curvature: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable row of the candidate table (``None`` for ``nan``)."""

        def _f(d: dict[str, float]) -> dict[str, float | None]:
            return {k: None if math.isnan(v) else float(v) for k, v in d.items()}

        r = self.result
        return {
            "name": self.name,
            "admissible": self.admissible,
            "meets_tolerance": self.meets,
            "reason": self.reason,
            "curve": _f(self.curve),
            "fit": _f(self.fitted),
            "rel_error": _f(self.rel_error),
            "rms_window": None if math.isnan(self.rms) else float(self.rms),
            "curvature": _f(self.curvature),
            "coeffs": None if r is None else list(r.well.coeffs),
            "summary": None if r is None else r.summary(),
        }


def evaluate(name: str, result: FitResult | None, reason: str, feats: CurveFeatures,
             eps: NDArray, chi: NDArray, eps_max: float, tolerance: float) -> Candidate:
    """The :class:`Candidate` of ``result`` against the curve ``eps, chi`` (chi units).

    ``reason`` says why ``result`` is ``None``; ``feats`` are the curve's (W units).
    """
    nan = math.nan
    curve = {"eps_b": feats.eps_b, "barrier": (feats.W_b - feats.W_s) / 3.0,
             "eps_s": feats.eps_s, "chi_s": feats.W_s / 3.0,
             "closed": feats.stiffness_closed / 3.0} if feats.bistable else {
        k: nan for k in _KEYS}
    if result is None:
        return Candidate(name, None, reason or "not fitted", curve)
    well = result.well
    m = eps <= eps_max
    rms = float(np.sqrt(np.mean((well.chi(eps[m]) - chi[m]) ** 2))) if m.any() else nan
    f = well.features
    fitted = {"eps_b": f.eps_b, "barrier": f.barrier, "eps_s": f.eps_s, "chi_s": f.chi_s,
              "closed": float(well.d2chi(0.0))}
    rel = {k: fitted[k] / curve[k] - 1.0 if curve[k] else nan for k in _KEYS}
    k2 = well.d2chi(np.linspace(0.0, eps_max, _N_CURV))
    curv = {"spinodal": float(-np.min(k2)), "max": float(np.max(k2)),
            "closed": float(well.d2chi(0.0))}
    base = Candidate(name, result, "", curve, fitted, rel, rms, curvature=curv)
    if not f.bistable:
        return _with(base, f"monostable: {well.describe()}")
    roots = [float(r) for r in well.stationary_points()]
    squeezed = [r for r in roots if -COMPRESSION * eps_max <= r < 0.0]
    if squeezed:
        return _with(base, f"a stationary point in compression, at eps = {squeezed[0]:.4g}: "
                           "chi must rise on both sides of the closed state (on "
                           f"[-{COMPRESSION:g} eps_max, 0))")
    sp = [r for r in roots if 0.0 < r <= eps_max]
    if len(sp) != 2:
        return _with(base, f"{len(sp)} stationary points on (0, {eps_max:.4g}] "
                           f"({np.round(sp, 4).tolist()}), not one barrier and one open well")
    if not feats.bistable:
        return _with(base, "", admissible=True)
    # a curve without samples on its closed branch's near half has no closed curvature
    # to hold (nan): that one is not checked
    worst = [k for k in _CHECKED if not (abs(rel[k]) <= tolerance
                                         or (k == "closed" and math.isnan(curve[k])))]
    if worst:
        why = "; ".join(f"{k} {fitted[k]:.4g} against the curve's {curve[k]:.4g} "
                        f"({100 * rel[k]:+.1f} %)" for k in worst)
        return _with(base, f"outside the {100 * tolerance:.3g} % tolerance: {why}",
                     admissible=True)
    return _with(base, "", admissible=True, meets=True)


def _with(c: Candidate, reason: str, *, admissible: bool = False, meets: bool = False
          ) -> Candidate:
    return replace(c, reason=reason, admissible=admissible, meets=meets)


def limit_curvature(candidates: tuple[Candidate, ...], factor: float = SPINODAL_FACTOR
                    ) -> tuple[Candidate, ...]:
    """``candidates`` with those too sharp for the continuum no longer meeting the tolerance.

    Among the candidates that meet the tolerance, the smallest spinodal curvature
    ``kappa_ref`` is the smoothest way to hold the curve; one with ``kappa > factor
    kappa_ref`` would need a time step ``factor`` times smaller in the continuum's
    implicit step (module doc) and is kept admissible, with the reason, but not met.
    """
    ok = [c for c in candidates if c.meets]
    if not ok:
        return candidates
    smoothest = min(ok, key=lambda c: c.curvature["spinodal"])
    ref, ref_name = smoothest.curvature["spinodal"], smoothest.name
    out = []
    for c in candidates:
        k = c.curvature.get("spinodal", math.nan)
        if c.meets and ref > 0.0 and k > factor * ref:
            why = (f"too sharp for the continuum: spinodal curvature -min chi'' {k:.4g} Pa, "
                   f"{k / ref:.2f} times the smoothest fit within the tolerance ({ref_name}, "
                   f"{ref:.4g} Pa; at most {factor:g}): the continuum's implicit step would "
                   f"need a {k / ref:.2f} times smaller time step")
            c = _with(c, why, admissible=True)
        out.append(c)
    return tuple(out)


def choose(candidates: tuple[Candidate, ...], names: tuple[str, ...] | None = None
           ) -> Candidate | None:
    """The candidate meeting the tolerance with the smallest rms (``None``: none does).

    Apply :func:`limit_curvature` first for the curvature bound.

    ``names`` restricts the choice (default: every candidate).
    """
    ok = [c for c in candidates if c.meets and (names is None or c.name in names)]
    return min(ok, key=lambda c: c.rms) if ok else None
