"""Extrema of a sampled curve by local interpolation (the kernels of :mod:`fitting.features`).

Samples are what the cell FEA gives: the discrete extrema (:func:`alternating_extrema`,
noise pairs removed) are refined by a least-squares cubic through the neighbouring samples
(:func:`refine_smooth`, exact for a cubic), and a kinked maximum (:func:`is_kink`, a
spike of the discrete curvature) as the intersection of two one-sided quadratics
(:func:`refine_kink`).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DEPTH_RTOL",
    "alternating_extrema",
    "is_kink",
    "local_cubic",
    "prepare_samples",
    "quadratic_roots",
    "refine_kink",
    "refine_smooth",
    "second_differences",
]

logger = logging.getLogger(__name__)

DEPTH_RTOL = 1e-8  # extrema pairs shallower than this times the W range are sampling noise
KINK_FACTOR = 5.0  # a second difference this many times its neighbours' marks a kink
SAME_EPS_RTOL = 1e-9  # samples closer than this times the strain range are one strain
WINDOW = 2  # half-width (samples) of the local cubic around a discrete extremum


def prepare_samples(eps: ArrayLike, W: ArrayLike) -> tuple[NDArray, NDArray]:
    """Finite samples sorted by strain, repeated strains merged to the lower W (>= 4 left)."""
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
    tol = SAME_EPS_RTOL * max(float(e[-1] - e[0]), 1e-300) if e.size else 0.0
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


def alternating_extrema(w: NDArray, tol: float) -> list[tuple[int, str]]:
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


def local_cubic(e: NDArray, w: NDArray, i: int, half: int = WINDOW) -> tuple[NDArray, float]:
    """Least-squares cubic around sample ``i`` in ``t = e - e[i]``; returns (coeffs, h)."""
    lo, hi = max(0, i - half), min(e.size, i + half + 1)
    if hi - lo < 4:  # widen to four samples at the ends
        lo, hi = max(0, min(lo, hi - 4)), min(e.size, max(hi, lo + 4))
    h = float(np.median(np.diff(e[lo:hi])))
    t = (e[lo:hi] - e[i]) / h
    deg = min(3, hi - lo - 1)
    p = np.polynomial.polynomial.polyfit(t, w[lo:hi], deg)
    return p, h


def quadratic_roots(c0: float, c1: float, c2: float) -> list[float]:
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


def refine_smooth(e: NDArray, w: NDArray, i: int, kind: str) -> tuple[float, float, float]:
    """Extremum near sample ``i`` from the local cubic: (eps, W, W'')."""
    P = np.polynomial.Polynomial
    p, h = local_cubic(e, w, i)
    poly = P(p)
    d1, d2 = poly.deriv(1), poly.deriv(2)
    t_lo, t_hi = (e[max(i - 1, 0)] - e[i]) / h, (e[min(i + 1, e.size - 1)] - e[i]) / h
    best: tuple[float, float] | None = None
    for t in quadratic_roots(*[*d1.coef, 0.0, 0.0, 0.0][:3]):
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


def second_differences(e: NDArray, w: NDArray) -> NDArray:
    """Second divided differences at the interior samples (index j -> sample j + 1)."""
    s = np.diff(w) / np.diff(e)
    return 2.0 * np.diff(s) / (e[2:] - e[:-2])


def is_kink(d2: NDArray, i: int) -> bool:
    """Whether the maximum at sample ``i`` is a kink rather than a resolved smooth maximum.

    Either the curvature near ``i`` spikes (``KINK_FACTOR`` times the curvature three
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
    if max(abs(v) for v in near) > KINK_FACTOR * max(max(far), 1e-300):
        return True
    return min(near) < 0.0 and min(left) > 0.0 and min(right) > 0.0


def refine_kink(e: NDArray, w: NDArray, i: int) -> tuple[float, float] | None:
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
        for t in quadratic_roots(*diff):
            if 0.0 <= t <= 1.0:
                val = float(np.polynomial.polynomial.polyval(t, cl))
                if best is None or val > best[1]:
                    best = (float(x0 + t * h), val)
    return best
