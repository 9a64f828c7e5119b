r"""Features of a sampled energy curve W(eps_vol): the wells and the barrier between them.

A bistable cell's energy density (docs/conventions.md, "States and fronts") has

- the closed well at :math:`\varepsilon = 0`, :math:`W(0) = 0`;
- the barrier, a maximum at :math:`\varepsilon_b` with :math:`W_b = W(\varepsilon_b)`;
- the open well, a second minimum at :math:`\varepsilon_s > \varepsilon_b` with
  :math:`W_s = W(\varepsilon_s)`;
- past the open well the curve rises again with the stiffness
  :math:`k_s = W''(\varepsilon_s)` (the paper's "stiffness upon straining past the open
  configuration");
- the closed well's curvature :math:`k_0 = W''(0)` (:func:`closed_stiffness`), which sets
  how a front leaves the closed state and what a fitted well must keep there.

Samples are what the cell FEA gives, so the extrema are located by local interpolation
(a least-squares cubic through the neighbouring samples, exact for a cubic), not at the
nearest sample. The lower envelope of the FEA's two branches (closed branch swept forward,
open branch swept backward) has a kink where they cross, and that kink is its maximum: a
kinked maximum is recognised by a jump of the discrete slope and located as the
intersection of the two one-sided local fits. A curve without a resolved second minimum
(no maximum, or still falling at the last sample) is reported as monostable, never as a
fake well.

The interpolation of sampled extrema is :mod:`fitting.extrema`; the features of the
separate branches of an FEA curve (their own minima, crossings, sweep segments) are
:mod:`fitting.branches`, whose names are re-exported here.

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

from fitting.branches import (
    BranchFeatures,
    branch_crossings,
    branch_features,
    curve_branch_features,
    curve_kinks,
    sweep_segments,
)
from fitting.extrema import (
    DEPTH_RTOL,
    alternating_extrema,
    is_kink,
    prepare_samples,
    refine_kink,
    refine_smooth,
    second_differences,
)

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve

__all__ = [
    "BranchFeatures",
    "CurveFeatures",
    "FeatureReason",
    "branch_crossings",
    "branch_features",
    "closed_stiffness",
    "curve_branch_features",
    "curve_features",
    "curve_kinks",
    "cut_off_well",
    "energy_features",
    "envelope_min_depth",
    "exact_open_well",
    "sweep_segments",
]

logger = logging.getLogger(__name__)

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
    open_well_exact
        ``eps_s``, ``W_s``, ``barrier`` and ``stiffness_open`` are those of the open well
        the cell stage found as an equilibrium (:func:`exact_open_well`), not
        interpolated between samples.
    stiffness_closed
        ``W''(0)``, the closed well's curvature [Pa] (:func:`closed_stiffness`); ``nan``
        when no sample lies on the closed branch's near half, ``(0, eps_b / 2]``.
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
    open_well_exact: bool = False
    stiffness_closed: float = _NAN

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
            "open_well_exact": self.open_well_exact,
            "stiffness_closed": _f(self.stiffness_closed),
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
            open_well_exact=bool(data.get("open_well_exact", False)),
            stiffness_closed=_g("stiffness_closed"),
        )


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
    e, w = prepare_samples(eps, W)
    span = float(w.max() - w.min())
    tol = max(float(min_depth), DEPTH_RTOL * span)
    W0 = float(np.interp(0.0, e, w)) if e[0] <= 0.0 <= e[-1] else _NAN
    domain = (float(e[0]), float(e[-1]))
    ext, n_wells = _well_extrema(e, w, tol)
    unresolved = _unresolved(e, ext)
    if unresolved is not None:
        return _monostable(W0, domain, *unresolved)
    (ib, _), (i_s, _) = ext[0], ext[1]
    eps_b, W_b, use_kink = _refine_barrier(e, w, ib, kink, kinks)
    k0 = closed_stiffness(e, w, CLOSED_REACH * eps_b)
    eps_s, W_s, k_open = refine_smooth(e, w, i_s, "min")
    if not eps_b < eps_s:
        return _monostable(
            W0,
            domain,
            FeatureReason.BARRIER_ORDER,
            f"refined barrier {eps_b:.4g} is not left of the open well {eps_s:.4g}",
        )
    if W_b - W_s <= tol:
        return _monostable(
            W0,
            domain,
            FeatureReason.NO_BARRIER,
            f"barrier W_b - W_s = {W_b - W_s:.3g} Pa is not positive",
            n_wells,
        )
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
        stiffness_past=_stiffness_past(e, w, eps_s, W_s),
        barrier_kink=bool(use_kink),
        n_wells=n_wells,
        domain=domain,
        stiffness_closed=k0,
    )


def _monostable(
    W0: float, domain: tuple[float, float], code: FeatureReason, reason: str, n_wells: int = 0
) -> CurveFeatures:
    """The features of a curve without a resolved double well (``nan`` wells, a reason)."""
    logger.debug("monostable: %s", reason)
    nan = _NAN
    return CurveFeatures(
        False, W0, nan, nan, nan, nan, nan, nan, nan, nan, False, n_wells, domain, reason, code
    )


def _well_extrema(e: NDArray, w: NDArray, tol: float) -> tuple[list[tuple[int, str]], int]:
    """Discrete extrema on eps > 0 from the first maximum on, and the number of minima."""
    ext = [(i, k) for i, k in alternating_extrema(w, tol) if e[i] > 0.0]
    while ext and ext[0][1] == "min":  # a minimum before any barrier is not the open well
        ext.pop(0)
    return ext, sum(1 for _, k in ext if k == "min")


def _unresolved(e: NDArray, ext: list[tuple[int, str]]) -> tuple[FeatureReason, str] | None:
    """Why the extrema ``ext`` hold no barrier and open well, or None when they do."""
    if not ext:
        return (
            FeatureReason.NO_MAXIMUM,
            "W has no maximum on eps > 0 (rises or falls monotonically)",
        )
    if len(ext) < 2:
        return (
            FeatureReason.OPEN_WELL_UNRESOLVED,
            f"W has a maximum near eps = {e[ext[0][0]]:.4g} but still falls at the last "
            f"sample eps = {e[-1]:.4g}: the open well is not resolved",
        )
    return None


def _refine_barrier(
    e: NDArray,
    w: NDArray,
    ib: int,
    kink: bool | None,
    kinks: Sequence[tuple[float, float]],
) -> tuple[float, float, bool]:
    """Barrier ``(eps_b, W_b, kinked)`` near sample ``ib``.

    A known kink within two samples (unless ``kink = False``), else the intersection of
    one-sided quadratics when the maximum is kinked (``kink``, or detected by
    :func:`~fitting.extrema.is_kink`), else the local cubic's maximum.
    """
    eps_b = W_b = _NAN
    lo, hi = e[max(ib - 2, 0)], e[min(ib + 2, e.size - 1)]
    known = [k for k in kinks if lo <= k[0] <= hi] if kink is not False else []
    use_kink = is_kink(second_differences(e, w), ib) if kink is None else kink
    if known:
        eps_b, W_b = max(known, key=lambda k: k[1])
        use_kink = True
    elif use_kink:
        found = refine_kink(e, w, ib)
        if found is not None:
            eps_b, W_b = found
        else:
            use_kink = False
    if not use_kink:
        eps_b, W_b, _ = refine_smooth(e, w, ib, "max")
    return eps_b, W_b, use_kink


#: the closed well's curvature is fitted on (0, CLOSED_REACH eps_b]: the closed branch's
#: near half, where W is its Taylor series (its fit to e^5 is within 0.2 % of the FEA's
#: own closed-state tangent on the default latex cells, c = 0.009-0.011 L)
CLOSED_REACH = 0.5
_CLOSED_TERMS = 4  # most terms of W - W0 = a2 e^2 + a3 e^3 + ... fitted there


def closed_stiffness(eps: ArrayLike, W: ArrayLike, reach: float) -> float:
    """The closed well's curvature ``W''(0)`` [Pa] from the samples on ``(0, reach]``.

    Least squares of ``W - W(0) = a2 e^2 + a3 e^3 + a4 e^4 + a5 e^5`` (as many terms as
    there are samples, at most four) over the samples with ``0 < e <= reach``; returns
    ``2 a2``. ``nan`` when no sample lies there.

    Examples
    --------
    >>> e = np.linspace(0.0, 0.3, 31)
    >>> round(closed_stiffness(e, 3 * (585000 * e**2 - 3677630 * e**3), 0.1))
    3510000
    """
    e = np.asarray(eps, dtype=float).ravel()
    w = np.asarray(W, dtype=float).ravel()
    order = np.argsort(e, kind="stable")
    e, w = e[order], w[order]
    m = (e > 0.0) & (e <= reach) & np.isfinite(w)
    n = int(m.sum())
    if n == 0:
        return _NAN
    w0 = float(np.interp(0.0, e, w)) if e[0] <= 0.0 else 0.0
    A = np.column_stack([e[m] ** k for k in range(2, 2 + min(n, _CLOSED_TERMS))])
    a = np.linalg.lstsq(A, w[m] - w0, rcond=None)[0]
    return float(2.0 * a[0])


def _stiffness_past(e: NDArray, w: NDArray, eps_s: float, W_s: float) -> float:
    """Least-squares ``k`` of ``W - W_s = k (eps - eps_s)^2 / 2`` past the open well."""
    past = e > eps_s
    if past.sum() < 2:
        return _NAN
    x = 0.5 * (e[past] - eps_s) ** 2
    return float(np.dot(x, w[past] - W_s) / np.dot(x, x))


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


def exact_open_well(f: CurveFeatures, well: dict[str, Any] | None) -> CurveFeatures:
    """``f`` with the open well the cell stage found as an equilibrium, where there is one.

    ``well`` is the hand-over's ``open_well`` record (:class:`cellfea.post.well.OpenWell`:
    the stable state with ``tr P = 0`` between the two samples that bracket it). Its
    ``eps_s``, ``W_s`` and ``W''`` replace the interpolated ones, and the barrier from the
    open state follows, when the interpolated ``eps_s`` lies within one sample spacing of
    that bracket (the same well); otherwise ``f`` is returned as it is, with a warning.
    """
    if not f.bistable or not well or well.get("eps_s") is None:
        return f
    lo, hi = (float(v) for v in well["bracket"])
    if not lo - (hi - lo) <= f.eps_s <= hi + (hi - lo):
        logger.warning(
            "the open well found as an equilibrium (eps_s %.6g, bracket [%.6g, %.6g]) is not "
            "the sampled envelope's (eps_s %.6g): the interpolated one is kept",
            well["eps_s"], lo, hi, f.eps_s,
        )  # fmt: skip
        return f
    W_s = float(well["W_s"])
    return replace(
        f,
        eps_s=float(well["eps_s"]),
        W_s=W_s,
        barrier=f.W_b - W_s,
        stiffness_open=float(well["stiffness"]),
        open_well_exact=True,
    )


def curve_features(curve: EnergyCurve, **kwargs: Any) -> CurveFeatures:
    """:func:`energy_features` of an :class:`cellfea.curve.EnergyCurve`'s lower envelope.

    A bistable curve whose hand-over holds the open well found as an equilibrium
    (``curve.homogenised["open_well"]``) reports that well (:func:`exact_open_well`).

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
        else:
            f = exact_open_well(f, curve.homogenised.get("open_well"))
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
