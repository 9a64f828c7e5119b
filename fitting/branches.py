"""Features of the separate branches of a cell FEA curve, beyond its lower envelope.

Where two branches W_k(eps) cross (:func:`branch_crossings`: the kinks of the lower
envelope), each branch's own first minimum, its strain range, and whether a branch's
minimum lies above another branch there (:class:`BranchFeatures`: an open well hidden
under the envelope). An :class:`cellfea.curve.EnergyCurve`'s sweeps are cut at their
first branch switch (:func:`sweep_segments`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fitting.extrema import (
    DEPTH_RTOL,
    alternating_extrema,
    prepare_samples,
    quadratic_roots,
    refine_smooth,
)

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve

__all__ = [
    "BranchFeatures",
    "branch_crossings",
    "branch_features",
    "curve_branch_features",
    "curve_kinks",
    "sweep_segments",
]

logger = logging.getLogger(__name__)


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
    prepared = [prepare_samples(e, w) for e, w in branches]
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
                roots = [t for t in quadratic_roots(*diff) if -1e-9 <= t <= 1.0 + 1e-9]
                if roots:
                    t = min(roots, key=lambda r: abs(r - 0.5))
                    val = float(np.polynomial.polynomial.polyval(t, polys[0]))
                else:  # the quadratics disagree with the bracket: linear crossing
                    t = float(d[j] / (d[j] - d[j + 1]))
                    val = float(np.interp(x0 + t * h, ea, wa))
                out.append((float(x0 + t * h), val))
    return sorted(out)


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
        e, w = prepare_samples(eps, W) if np.size(eps) >= 4 else (np.asarray(eps), np.asarray(W))
        if e.size == 0:
            continue
        ends[b] = (float(np.min(e)), float(np.max(e)))
        env_e.append(e)
        if e.size < 4:
            continue
        tol = max(float(min_depth), DEPTH_RTOL * float(w.max() - w.min()))
        mins = [i for i, k in alternating_extrema(w, tol) if k == "min" and e[i] > 0.0]
        if mins:
            es, ws, _ = refine_smooth(e, w, mins[0], "min")
            minima[b] = (es, ws)
    crossings = tuple(branch_crossings(list(branches.values()))) if len(branches) > 1 else ()
    hidden = False
    for b, (es, ws) in minima.items():
        others = [
            float(np.interp(es, *prepare_samples(*branches[o])))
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
