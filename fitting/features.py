r"""Features of a sampled energy curve W(eps_vol): the wells and the barrier between them.

A bistable cell's energy density (docs/conventions.md, "States and fronts") has

- the closed well at :math:`\varepsilon = 0`, :math:`W(0) = 0`;
- the barrier, a maximum at :math:`\varepsilon_b` with :math:`W_b = W(\varepsilon_b)`;
- the open well, a second minimum at :math:`\varepsilon_s > \varepsilon_b` with
  :math:`W_s = W(\varepsilon_s)`;
- past the open well the curve rises again with the stiffness
  :math:`k_s = W''(\varepsilon_s)` (the paper's "stiffness upon straining past the open
  configuration").

Samples are what the cell FEA gives, so the extrema are located by local interpolation
(a least-squares cubic through the neighbouring samples, exact for a cubic), not at the
nearest sample. The lower envelope of the FEA's two branches (closed branch swept forward,
open branch swept backward) has a kink where they cross, and that kink is its maximum: a
kinked maximum is recognised by a jump of the discrete slope and located as the
intersection of the two one-sided local fits. A curve without a resolved second minimum
(no maximum, or still falling at the last sample) is reported as monostable, never as a
fake well.

Reference: Khajehtourian & Kochmann, Front. Robot. AI 8:673478 (2021),
doi 10.3389/frobt.2021.673478, Fig. 2B.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve

__all__ = [
    "BranchFeatures",
    "CurveFeatures",
    "FeatureReason",
    "branch_crossings",
    "branch_features",
    "curve_branch_features",
    "curve_features",
    "curve_kinks",
    "cut_off_well",
    "energy_features",
    "envelope_min_depth",
    "sweep_segments",
]

logger = logging.getLogger(__name__)

_DEPTH_RTOL = 1e-8  # extrema pairs shallower than this times the W range are sampling noise
#: noise floor of an FEA envelope's extrema, relative to its range of W: contact events
#: leave steps in the branches, and a step where W drops and then rises faster is a dip:
#: 0.006 Pa (5e-5 of the range) 0.005 left of the default cell's open well, and 99 Pa
#: (5.7e-4 of the range) just past the crossing on the tiny P1 mesh of `samm run --smoke`,
#: each taken for the open well. The default cell's barrier is 4 % of the range, the
#: thickest hinge's of the stress set (c = 0.025 L) 0.25 %
FEA_DEPTH_RTOL = 1e-3


def envelope_min_depth(W: ArrayLike) -> float:
    """``min_depth`` [Pa] for the features of an FEA lower envelope (``FEA_DEPTH_RTOL``)."""
    w = np.asarray(W, dtype=float)
    return FEA_DEPTH_RTOL * float(np.max(w) - np.min(w)) if w.size else 0.0
_KINK_FACTOR = 5.0  # a second difference this many times its neighbours' marks a kink
_SAME_EPS_RTOL = 1e-9  # samples closer than this times the strain range are one strain
_WINDOW = 2  # half-width (samples) of the local cubic around a discrete extremum
_NAN = float("nan")


class FeatureReason(StrEnum):
    """Why a curve's features are not those of a double well (its value goes to JSON).

    The text beside it (:attr:`CurveFeatures.reason`) says it with the curve's numbers.
    """

    NONE = ""  #: bistable: a barrier and a resolved open well
    NO_MAXIMUM = "no_maximum"  #: W rises or falls monotonically on eps > 0
    OPEN_WELL_UNRESOLVED = "open_well_unresolved"  #: W still falls at the last sample
    BARRIER_ORDER = "barrier_order"  #: the refined barrier is not left of the open well
    NO_BARRIER = "no_barrier"  #: W_b - W_s is not above the noise floor
    CUT_OFF = "cut_off"  #: the open "well" is where a backward sweep was cut off
    HIDDEN_OPEN_WELL = "hidden_open_well"  #: a branch's own well lies above another branch
    UNKNOWN = "unknown"  #: read from a record that predates the codes


@dataclass(frozen=True)
class CurveFeatures:
    """Wells and barrier of a sampled W(eps) (energy densities in Pa).

    Attributes
    ----------
    bistable
        Whether an open well (a resolved second minimum) exists.
    W0
        W at eps = 0 (interpolated) [Pa]; 0 for a curve referred to the closed state.
    eps_b, W_b
        Barrier strain and energy density there [Pa]; ``nan`` when monostable.
    eps_s, W_s
        Open-state strain and energy density there [Pa]; ``nan`` when monostable.
    barrier
        ``W_b - W_s``, the barrier seen from the open state [Pa] (the paper's
        ``chi(eps_b) - chi(eps_s)`` up to the factor chi = W/3).
    barrier_closed
        ``W_b - W0``, the barrier seen from the closed state [Pa].
    stiffness_open
        ``W''(eps_s)`` from the local cubic [Pa].
    stiffness_past
        Secant stiffness past the open state: least-squares ``k`` in
        ``W(e) = W_s + k (e - eps_s)^2 / 2`` over the samples with ``e > eps_s`` [Pa];
        ``nan`` when fewer than two such samples exist.
    barrier_kink
        Whether the barrier is a kink (two branches crossing) rather than a smooth maximum.
    n_wells
        Minima found on eps > 0 after noise filtering (1 for the usual double well; more
        for a multistable curve, whose first open well is reported).
    domain
        ``(eps_min, eps_max)`` of the samples.
    reason
        Why the curve is monostable, in words with the curve's numbers ("" when
        bistable).
    reason_code
        The same as a :class:`FeatureReason` (``NONE`` when bistable), for control flow.
    """

    bistable: bool
    W0: float
    eps_b: float
    W_b: float
    eps_s: float
    W_s: float
    barrier: float
    barrier_closed: float
    stiffness_open: float
    stiffness_past: float
    barrier_kink: bool
    n_wells: int
    domain: tuple[float, float]
    reason: str = ""
    reason_code: FeatureReason = FeatureReason.NONE

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict, ``None`` for the missing (``nan``) features."""

        def _f(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        return {
            "bistable": self.bistable,
            "W0": _f(self.W0),
            "eps_b": _f(self.eps_b),
            "W_b": _f(self.W_b),
            "eps_s": _f(self.eps_s),
            "W_s": _f(self.W_s),
            "barrier": _f(self.barrier),
            "barrier_closed": _f(self.barrier_closed),
            "stiffness_open": _f(self.stiffness_open),
            "stiffness_past": _f(self.stiffness_past),
            "barrier_kink": self.barrier_kink,
            "n_wells": self.n_wells,
            "domain": list(self.domain),
            "reason": self.reason,
            "reason_code": self.reason_code.value,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CurveFeatures:
        """Inverse of :meth:`to_dict`."""

        def _g(key: str) -> float:
            v = data.get(key)
            return _NAN if v is None else float(v)

        bistable = bool(data["bistable"])
        if "reason_code" in data:
            code = FeatureReason(data["reason_code"])
        else:  # a record written before the codes: its text is all there is
            code = FeatureReason.NONE if bistable else FeatureReason.UNKNOWN
        return cls(
            bistable=bistable,
            W0=_g("W0"),
            eps_b=_g("eps_b"),
            W_b=_g("W_b"),
            eps_s=_g("eps_s"),
            W_s=_g("W_s"),
            barrier=_g("barrier"),
            barrier_closed=_g("barrier_closed"),
            stiffness_open=_g("stiffness_open"),
            stiffness_past=_g("stiffness_past"),
            barrier_kink=bool(data.get("barrier_kink", False)),
            n_wells=int(data.get("n_wells", 0)),
            domain=(float(data["domain"][0]), float(data["domain"][1])),
            reason=str(data.get("reason", "")),
            reason_code=code,
        )


def _prepare(eps: ArrayLike, W: ArrayLike) -> tuple[NDArray, NDArray]:
    e = np.asarray(eps, dtype=float).ravel()
    w = np.asarray(W, dtype=float).ravel()
    if e.shape != w.shape:
        raise ValueError(f"eps and W: need the same length, got {e.size} and {w.size}")
    keep = np.isfinite(e) & np.isfinite(w)
    if not keep.all():
        logger.warning("dropping %d non-finite samples of W(eps)", int((~keep).sum()))
    e, w = e[keep], w[keep]
    order = np.argsort(e, kind="stable")
    e, w = e[order], w[order]
    tol = _SAME_EPS_RTOL * max(float(e[-1] - e[0]), 1e-300) if e.size else 0.0
    uniq = np.concatenate([[True], np.diff(e) > tol])
    if not uniq.all():
        # repeated strains (two branches sampled at the same strain up to round-off, a
        # turning point sampled twice): keep the lower W
        idx = np.cumsum(uniq) - 1
        w_min = np.full(int(uniq.sum()), np.inf)
        np.minimum.at(w_min, idx, w)
        e, w = e[uniq], w_min
    if e.size < 4:
        raise ValueError(f"eps, W: need at least 4 distinct samples, got {e.size}")
    return e, w


def _alternating_extrema(w: NDArray, tol: float) -> list[tuple[int, str]]:
    """Interior discrete extrema as ``(index, 'max'|'min')``, alternating, noise removed."""
    dw = np.diff(w)
    sign = np.sign(dw)
    # carry the last nonzero sign over flat steps so that a plateau is one extremum
    for k in range(1, sign.size):
        if sign[k] == 0:
            sign[k] = sign[k - 1]
    ext: list[tuple[int, str]] = []
    for k in range(1, sign.size):
        if sign[k - 1] > 0 and sign[k] < 0:
            ext.append((k, "max"))
        elif sign[k - 1] < 0 and sign[k] > 0:
            ext.append((k, "min"))
    # drop the shallowest adjacent max/min pair until every pair is deeper than tol
    while len(ext) >= 2:
        gaps = [abs(w[ext[j + 1][0]] - w[ext[j][0]]) for j in range(len(ext) - 1)]
        j = int(np.argmin(gaps))
        if gaps[j] > tol:
            break
        del ext[j : j + 2]
    # a leading minimum (the curve first falls below W(0)) or repeated kinds are merged
    merged: list[tuple[int, str]] = []
    for i, kind in ext:
        if merged and merged[-1][1] == kind:
            keep_new = (w[i] > w[merged[-1][0]]) if kind == "max" else (w[i] < w[merged[-1][0]])
            if keep_new:
                merged[-1] = (i, kind)
            continue
        merged.append((i, kind))
    return merged


def _local_cubic(e: NDArray, w: NDArray, i: int, half: int = _WINDOW) -> tuple[NDArray, float]:
    """Least-squares cubic around sample ``i`` in ``t = e - e[i]``; returns (coeffs, h)."""
    lo, hi = max(0, i - half), min(e.size, i + half + 1)
    if hi - lo < 4:  # widen to four samples at the ends
        lo, hi = max(0, min(lo, hi - 4)), min(e.size, max(hi, lo + 4))
    h = float(np.median(np.diff(e[lo:hi])))
    t = (e[lo:hi] - e[i]) / h
    deg = min(3, hi - lo - 1)
    p = np.polynomial.polynomial.polyfit(t, w[lo:hi], deg)
    return p, h


def _quadratic_roots(c0: float, c1: float, c2: float) -> list[float]:
    """Real roots of ``c0 + c1 t + c2 t^2``, stable for a vanishing ``c2`` (Numerical Recipes)."""
    if c2 == 0.0:
        return [] if c1 == 0.0 else [-c0 / c1]
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc < 0.0:
        return []
    q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
    roots = [q / c2]
    if q != 0.0:
        roots.append(c0 / q)
    return roots


def _refine_smooth(e: NDArray, w: NDArray, i: int, kind: str) -> tuple[float, float, float]:
    """Extremum near sample ``i`` from the local cubic: (eps, W, W'')."""
    P = np.polynomial.Polynomial
    p, h = _local_cubic(e, w, i)
    poly = P(p)
    d1, d2 = poly.deriv(1), poly.deriv(2)
    t_lo, t_hi = (e[max(i - 1, 0)] - e[i]) / h, (e[min(i + 1, e.size - 1)] - e[i]) / h
    best: tuple[float, float] | None = None
    for t in _quadratic_roots(*[*d1.coef, 0.0, 0.0, 0.0][:3]):
        if not t_lo <= t <= t_hi:
            continue
        curv = float(d2(t))
        if (kind == "max" and curv < 0.0) or (kind == "min" and curv > 0.0):
            val = float(poly(t))
            if best is None or abs(t) < abs(best[0]):
                best = (t, val)
    if best is None:  # no stationary point in the bracket: the nearest sample it is
        logger.debug("local cubic at eps = %.6g has no %s in its bracket", e[i], kind)
        return float(e[i]), float(w[i]), float(d2(0.0)) / h**2
    t, val = best
    return float(e[i] + t * h), val, float(d2(t)) / h**2


def _second_differences(e: NDArray, w: NDArray) -> NDArray:
    """Second divided differences at the interior samples (index j -> sample j + 1)."""
    s = np.diff(w) / np.diff(e)
    return 2.0 * np.diff(s) / (e[2:] - e[:-2])


def _is_kink(d2: NDArray, i: int) -> bool:
    """Whether the maximum at sample ``i`` is a kink rather than a resolved smooth maximum.

    Either the curvature near ``i`` spikes (``_KINK_FACTOR`` times the curvature three
    and four samples away), or the concave region around the maximum is narrower than
    three samples on either side (convex further out on both sides): the two one-sided
    fits are then the better local model, for a kink and an unresolved maximum alike.
    """
    n = d2.size

    def at(js: tuple[int, ...]) -> list[float]:
        return [float(d2[j - 1]) for j in js if 1 <= j <= n]

    near = at((i - 1, i, i + 1))
    left, right = at((i - 4, i - 3)), at((i + 3, i + 4))
    if not near or not left or not right:
        return False
    far = [abs(v) for v in left + right]
    if max(abs(v) for v in near) > _KINK_FACTOR * max(max(far), 1e-300):
        return True
    return min(near) < 0.0 and min(left) > 0.0 and min(right) > 0.0


def _refine_kink(e: NDArray, w: NDArray, i: int) -> tuple[float, float] | None:
    """Kinked maximum near ``i``: intersection of one-sided quadratics, or ``None``."""
    best: tuple[float, float] | None = None
    for s in (i - 1, i):  # the kink lies in [e[s], e[s + 1]]
        left = np.arange(max(0, s - 2), s + 1)
        right = np.arange(s + 1, min(e.size, s + 4))
        if left.size < 2 or right.size < 2:
            continue
        x0, h = e[s], e[s + 1] - e[s]
        fit = np.polynomial.polynomial.polyfit
        cl = fit((e[left] - x0) / h, w[left], min(2, left.size - 1))
        cr = fit((e[right] - x0) / h, w[right], min(2, right.size - 1))
        diff = np.zeros(3)
        diff[: cl.size] += cl
        diff[: cr.size] -= cr
        for t in _quadratic_roots(*diff):
            if 0.0 <= t <= 1.0:
                val = float(np.polynomial.polynomial.polyval(t, cl))
                if best is None or val > best[1]:
                    best = (float(x0 + t * h), val)
    return best


def branch_crossings(
    branches: Sequence[tuple[ArrayLike, ArrayLike]],
) -> list[tuple[float, float]]:
    """Strains and energies where two sampled branches W_k(eps) cross.

    On the overlap of each pair of branches, a sign change of their difference
    (linear interpolation on the union of their strains) brackets a crossing; it is then
    located as the root of the difference of two local quadratics, one per branch,
    through each branch's three samples nearest the bracket.

    Parameters
    ----------
    branches
        ``(eps, W)`` per branch, any order.

    Returns
    -------
    list of tuple
        ``(eps, W)`` of each crossing, sorted by strain.
    """
    prepared = [_prepare(e, w) for e, w in branches]
    out: list[tuple[float, float]] = []
    fit = np.polynomial.polynomial.polyfit
    for a in range(len(prepared)):
        for b in range(a + 1, len(prepared)):
            (ea, wa), (eb, wb) = prepared[a], prepared[b]
            lo, hi = max(ea[0], eb[0]), min(ea[-1], eb[-1])
            if not lo < hi:
                continue
            grid = np.unique(np.concatenate([ea, eb]))
            grid = grid[(grid >= lo) & (grid <= hi)]
            d = np.interp(grid, ea, wa) - np.interp(grid, eb, wb)
            for j in np.flatnonzero(np.sign(d[:-1]) * np.sign(d[1:]) < 0):
                x0, h = grid[j], grid[j + 1] - grid[j]
                polys = []
                for e, w in ((ea, wa), (eb, wb)):
                    near = np.sort(np.argsort(np.abs(e - (x0 + 0.5 * h)))[:3])
                    polys.append(fit((e[near] - x0) / h, w[near], min(2, near.size - 1)))
                diff = np.zeros(3)
                diff[: polys[0].size] += polys[0]
                diff[: polys[1].size] -= polys[1]
                roots = [t for t in _quadratic_roots(*diff) if -1e-9 <= t <= 1.0 + 1e-9]
                if roots:
                    t = min(roots, key=lambda r: abs(r - 0.5))
                    val = float(np.polynomial.polynomial.polyval(t, polys[0]))
                else:  # the quadratics disagree with the bracket: linear crossing
                    t = float(d[j] / (d[j] - d[j + 1]))
                    val = float(np.interp(x0 + t * h, ea, wa))
                out.append((float(x0 + t * h), val))
    return sorted(out)


def energy_features(
    eps: ArrayLike,
    W: ArrayLike,
    *,
    min_depth: float = 0.0,
    kink: bool | None = None,
    kinks: Sequence[tuple[float, float]] = (),
) -> CurveFeatures:
    """Wells and barrier of the sampled energy density W(eps).

    Parameters
    ----------
    eps
        Volumetric strains of the samples, any order, shape ``(n,)``.
    W
        Energy density at the samples [Pa], shape ``(n,)``. A lower envelope of two
        branches (with a kink at their crossing) is accepted.
    min_depth
        Maxima/minima pairs whose energy difference is below
        ``max(min_depth, 1e-8 * (max W - min W))`` [Pa] are treated as sampling noise.
    kink
        Force (``True``) or forbid (``False``) the kinked-barrier model; ``None`` detects
        a kink from a spike of the discrete curvature.
    kinks
        Known kinks ``(eps, W)`` of the curve, e.g. the crossings of an FEA curve's
        branches (:func:`branch_crossings`); a barrier within two samples of one is
        taken to be that kink (unless ``kink = False``).

    Returns
    -------
    CurveFeatures
        ``bistable = False`` (and ``nan`` features, with a ``reason``) when no second
        minimum is resolved by the samples.

    Examples
    --------
    >>> e = np.linspace(0.0, 0.4, 81)
    >>> energy_features(e, 1.4e5 * e**2).bistable  # a mechanism: hinge bending only
    False
    >>> W = 3 * (585000 * e**2 - 3677630 * e**3 + 6041910 * e**4)  # the paper's quartic
    >>> f = energy_features(e, W)
    >>> round(f.eps_b, 4), round(f.eps_s, 4), round(f.W_s / 3, 1)
    (0.1675, 0.289, 2237.6)
    """
    e, w = _prepare(eps, W)
    span = float(w.max() - w.min())
    tol = max(float(min_depth), _DEPTH_RTOL * span)
    W0 = float(np.interp(0.0, e, w)) if e[0] <= 0.0 <= e[-1] else _NAN
    domain = (float(e[0]), float(e[-1]))
    nan = _NAN

    def _mono(code: FeatureReason, reason: str, n_wells: int = 0) -> CurveFeatures:
        logger.debug("monostable: %s", reason)
        return CurveFeatures(
            False, W0, nan, nan, nan, nan, nan, nan, nan, nan, False, n_wells, domain, reason,
            code,
        )

    ext = [(i, k) for i, k in _alternating_extrema(w, tol) if e[i] > 0.0]
    while ext and ext[0][1] == "min":  # a minimum before any barrier is not the open well
        ext.pop(0)
    n_wells = sum(1 for _, k in ext if k == "min")
    if not ext:
        return _mono(
            FeatureReason.NO_MAXIMUM, "W has no maximum on eps > 0 (rises or falls monotonically)"
        )
    if len(ext) < 2:
        return _mono(
            FeatureReason.OPEN_WELL_UNRESOLVED,
            f"W has a maximum near eps = {e[ext[0][0]]:.4g} but still falls at the last "
            f"sample eps = {e[-1]:.4g}: the open well is not resolved"
        )
    (ib, _), (i_s, _) = ext[0], ext[1]

    d2 = _second_differences(e, w)
    eps_b = W_b = nan
    lo, hi = e[max(ib - 2, 0)], e[min(ib + 2, e.size - 1)]
    known = [k for k in kinks if lo <= k[0] <= hi] if kink is not False else []
    use_kink = _is_kink(d2, ib) if kink is None else kink
    if known:
        eps_b, W_b = max(known, key=lambda k: k[1])
        use_kink = True
    elif use_kink:
        found = _refine_kink(e, w, ib)
        if found is not None:
            eps_b, W_b = found
        else:
            use_kink = False
    if not use_kink:
        eps_b, W_b, _ = _refine_smooth(e, w, ib, "max")
    eps_s, W_s, k_open = _refine_smooth(e, w, i_s, "min")
    if not eps_b < eps_s:
        return _mono(
            FeatureReason.BARRIER_ORDER,
            f"refined barrier {eps_b:.4g} is not left of the open well {eps_s:.4g}",
        )
    if W_b - W_s <= tol:
        return _mono(
            FeatureReason.NO_BARRIER,
            f"barrier W_b - W_s = {W_b - W_s:.3g} Pa is not positive",
            n_wells,
        )

    past = e > eps_s
    if past.sum() >= 2:
        x = 0.5 * (e[past] - eps_s) ** 2
        k_past = float(np.dot(x, w[past] - W_s) / np.dot(x, x))
    else:
        k_past = nan
    return CurveFeatures(
        bistable=True,
        W0=W0,
        eps_b=float(eps_b),
        W_b=float(W_b),
        eps_s=float(eps_s),
        W_s=float(W_s),
        barrier=float(W_b - W_s),
        barrier_closed=float(W_b - (0.0 if math.isnan(W0) else W0)),
        stiffness_open=float(k_open),
        stiffness_past=k_past,
        barrier_kink=bool(use_kink),
        n_wells=n_wells,
        domain=domain,
    )


def cut_off_well(curve: EnergyCurve, eps_s: float) -> str:
    """Why the envelope's open "well" at ``eps_s`` is a cut, or ``""`` if it is not.

    A backward sweep stopped short (``eps_min_backward``) ends inside the closed branch's
    range; where its end lies below the closed branch the envelope steps down there, and
    the minimum found at that step is a cut, not a well. Shared by
    :func:`curve_features` and the design-map points
    (:func:`fitting.maps.map_points.cell_point`).
    """
    e_all = np.asarray(curve.eps_vol)
    for b in (int(v) for v in np.unique(np.asarray(curve.branch)) if v != 0):
        e_b = e_all[np.asarray(curve.branch) == b]
        end = float(e_b.min())
        gap = float(np.median(np.abs(np.diff(np.sort(e_b))))) if e_b.size > 2 else 0.0
        if end > e_all.min() + 1e-12 and abs(eps_s - end) <= 1.5 * gap:
            return (
                f"the envelope's open 'well' at eps = {eps_s:.4g} is where branch {b} was "
                f"cut off (its sweep ended at eps = {end:.4g}): extend the backward sweep "
                "(eps_min_backward) to see the open well"
            )
    return ""


def curve_features(curve: EnergyCurve, **kwargs: Any) -> CurveFeatures:
    """:func:`energy_features` of an :class:`cellfea.curve.EnergyCurve`'s lower envelope.

    Parameters
    ----------
    curve
        The cell's energy curve; both branches are combined by its ``lower_envelope()``,
        and the crossings of the branches are passed as known ``kinks``.
    **kwargs
        Passed on to :func:`energy_features`.

    Returns
    -------
    CurveFeatures
    """
    eps, W = curve.lower_envelope()
    kwargs.setdefault("kinks", curve_kinks(curve))
    kwargs.setdefault("min_depth", envelope_min_depth(W))
    f = energy_features(eps, W, **kwargs)
    if f.bistable:
        cut = cut_off_well(curve, f.eps_s)
        if cut:
            f = replace(f, bistable=False, reason=cut, reason_code=FeatureReason.CUT_OFF)
            logger.warning("%s", f.reason)
    if not f.bistable and f.reason_code is not FeatureReason.CUT_OFF:
        bf = curve_branch_features(curve, min_depth=kwargs.get("min_depth", 0.0))
        if bf.hidden_open_well:
            hidden = ", ".join(
                f"branch {b} at eps = {e:.4g} (W = {w:.4g} Pa)"
                for b, (e, w) in bf.branch_minima.items()
            )
            f = replace(
                f,
                reason_code=FeatureReason.HIDDEN_OPEN_WELL,
                reason=f"{f.reason}; but a branch has its own strict minimum below which "
                f"another branch lies ({hidden}; crossings {list(bf.crossings)}): the open "
                "well is hidden under the lower envelope",
            )
            logger.warning("%s", f.reason)
    return f


def curve_kinks(curve: EnergyCurve) -> list[tuple[float, float]]:
    """Crossings of an EnergyCurve's branches (the kinks of its lower envelope)."""
    branches = [curve.branch_curve(int(b)) for b in np.unique(np.asarray(curve.branch))]
    return branch_crossings(branches) if len(branches) > 1 else []


@dataclass(frozen=True)
class BranchFeatures:
    """What each equilibrium branch of a cell FEA says, beyond the lower envelope.

    Attributes
    ----------
    branch_minima
        ``branch -> (eps, W)`` of each branch's first strict interior minimum on
        eps > 0 (local cubic), for the branches that have one [Pa].
    branch_ends
        ``branch -> (eps_min, eps_max)`` strain range of each branch; the end of the
        forward (closed) branch is its fold when the solver stopped there.
    crossings
        ``(eps, W)`` where two branches cross (the envelope's kinks).
    hidden_open_well
        A branch has a strict minimum that the lower envelope does not show (another
        branch lies below it there): the cell is bistable as a set of branches, but the
        single-valued envelope is not.
    """

    branch_minima: dict[int, tuple[float, float]]
    branch_ends: dict[int, tuple[float, float]]
    crossings: tuple[tuple[float, float], ...]
    hidden_open_well: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict."""
        return {
            "branch_minima": {str(k): list(v) for k, v in self.branch_minima.items()},
            "branch_ends": {str(k): list(v) for k, v in self.branch_ends.items()},
            "crossings": [list(c) for c in self.crossings],
            "hidden_open_well": self.hidden_open_well,
        }


def branch_features(
    branches: dict[int, tuple[ArrayLike, ArrayLike]], *, min_depth: float = 0.0
) -> BranchFeatures:
    """Per-branch minima, strain ranges and crossings of a multi-branch W(eps).

    Parameters
    ----------
    branches
        ``branch id -> (eps, W)``.
    min_depth
        Noise floor of :func:`energy_features` [Pa].

    Returns
    -------
    BranchFeatures
    """
    minima: dict[int, tuple[float, float]] = {}
    ends: dict[int, tuple[float, float]] = {}
    env_e: list[NDArray] = []
    for b, (eps, W) in branches.items():
        e, w = _prepare(eps, W) if np.size(eps) >= 4 else (np.asarray(eps), np.asarray(W))
        if e.size == 0:
            continue
        ends[b] = (float(np.min(e)), float(np.max(e)))
        env_e.append(e)
        if e.size < 4:
            continue
        tol = max(float(min_depth), _DEPTH_RTOL * float(w.max() - w.min()))
        mins = [i for i, k in _alternating_extrema(w, tol) if k == "min" and e[i] > 0.0]
        if mins:
            es, ws, _ = _refine_smooth(e, w, mins[0], "min")
            minima[b] = (es, ws)
    crossings = tuple(branch_crossings(list(branches.values()))) if len(branches) > 1 else ()
    hidden = False
    for b, (es, ws) in minima.items():
        others = [
            float(np.interp(es, *_prepare(*branches[o])))
            for o in branches
            if o != b and np.size(branches[o][0]) >= 4 and ends[o][0] <= es <= ends[o][1]
        ]
        if others and min(others) < ws:
            hidden = True
    return BranchFeatures(minima, ends, crossings, hidden)


def curve_branch_features(curve: EnergyCurve, **kwargs: Any) -> BranchFeatures:
    """:func:`branch_features` of an :class:`cellfea.curve.EnergyCurve`.

    Each sweep is cut at its first branch switch: the forward sweep before it is the
    closed branch (after the fold it runs on the open branch, which the backward sweep
    covers), the backward sweep before it is the open branch (after a snap back it runs
    on the closed branch again, whose low energies are not the open well).
    """
    eps, W = np.asarray(curve.eps_vol), np.asarray(curve.W)
    parts = {}
    for b, idx in sweep_segments(curve).items():
        order = np.argsort(eps[idx], kind="stable")
        parts[b] = (eps[idx][order], W[idx][order])
    return branch_features(parts, **kwargs)


def sweep_segments(curve: EnergyCurve) -> dict[int, NDArray]:
    """Indices (in sweep order) of each sweep of ``curve`` up to its first branch switch.

    The forward sweep's segment is the closed branch up to its fold, the backward
    sweep's the open branch down to its snap back; a sweep without a switch (or a curve
    without a switch record) is kept whole, and a switch at a sweep's first point does
    not cut it.
    """
    branch = np.asarray(curve.branch)
    switch = np.asarray(curve.branch_switch, dtype=bool)
    if switch.shape != branch.shape:  # no switch record: whole sweeps
        switch = np.zeros(branch.shape, dtype=bool)
    out = {}
    for b in (int(v) for v in np.unique(branch)):
        idx = np.nonzero(branch == b)[0]
        sw = np.nonzero(switch[idx])[0]
        sw = sw[sw > 0]
        out[b] = idx[: sw[0]] if sw.size else idx
    return out
