"""Search of the constructed bistable designs for small hinge rotations.

The family of :func:`cellfea.geom.pattern.place_hinges_at_poles` at a fixed open-state stretch:
the open-state piece rotations fix the pins, and :func:`search_open_state` samples them
and polishes the best, scored by the rigid-unit kinematics of :mod:`cellfea.geom.kinematics`
(largest hinge rotation, barrier proxy from :func:`~cellfea.geom.kinematics.frustration`,
overlap of the rigid pieces). See docs/cell_design.md, "Searching for smaller hinge
rotations".
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from cellfea.geom.kinematics import RigidState, frustration, overlap_area
from cellfea.geom.pattern import CutPattern, hinge_rotations, place_hinges_at_poles

__all__ = ["DesignCandidate", "search_open_state"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DesignCandidate:
    """A constructed bistable design and its kinematic figures of merit.

    Attributes
    ----------
    pattern
        The pattern with pins at the open-state poles.
    lam
        Open-state stretch ``1 + eps_s``.
    theta
        Open-state piece rotations [rad].
    max_rotation
        Largest ``|theta_a - theta_b|`` over the hinges [rad].
    g_peak
        Largest frustration found on ``eps in (0, eps_s)`` (barrier proxy).
    overlap
        Rigid-piece overlap in the open state over the cell area (notch cost).
    """

    pattern: CutPattern
    lam: float
    theta: NDArray
    max_rotation: float
    g_peak: float
    overlap: float


def _g_peak(pattern: CutPattern, lam: float, n: int = 5) -> float:
    eps = (lam - 1.0) * np.linspace(0.2, 0.9, n)
    prev, gmax = None, 0.0
    for e in eps:
        st = frustration(pattern, float(e), theta0=prev, n_starts=2)
        prev, gmax = st.theta, max(gmax, st.mismatch)
    return gmax


def _candidate(base: CutPattern, lam: float, theta: NDArray) -> DesignCandidate | None:
    try:
        pat, w = place_hinges_at_poles(base, lam, theta)
    except ValueError:
        return None
    rot = float(np.abs(hinge_rotations(pat, theta)).max())
    ov = overlap_area(pat, RigidState(lam, np.asarray(theta), w)) / pat.cell_area
    return DesignCandidate(pat, lam, np.asarray(theta, dtype=float), rot, _g_peak(pat, lam), ov)


def search_open_state(
    base: CutPattern,
    lam: float,
    g_min: float,
    f_bounds: tuple[float, float] = (0.12, 0.88),
    n_samples: int = 20000,
    seed: int = 0,
    theta0: NDArray | None = None,
    maxfev: int = 400,
) -> DesignCandidate | None:
    """Search the constructed designs for the smallest largest hinge rotation.

    The family of :func:`cellfea.geom.pattern.place_hinges_at_poles` at a fixed ``lam``:
    the open-state rotations (one per piece) fix the pins. Seeded random rotations in
    ``(-1.6, 1.6)`` rad are kept when every pin lies within ``f_bounds`` of its slit
    and the barrier proxy (largest frustration before ``eps_s``) is at least ``g_min``
    (this excludes the near-mechanisms, whose barrier vanishes); the best is polished
    by Nelder-Mead with penalties.

    Parameters
    ----------
    base
        Pieces and slits (e.g. :func:`cellfea.geom.pattern.triangle_supercell`).
    lam
        Open-state stretch ``1 + eps_s``.
    g_min
        Least acceptable barrier proxy (the default design has about 2.1e-4).
    f_bounds
        Allowed pin fractions (room for the ligament window).
    n_samples
        Random rotation sets tried.
    seed
        Seed of ``np.random.default_rng``.
    theta0
        An extra start (e.g. the default design's rotations) [rad].
    maxfev
        Objective evaluations of the Nelder-Mead polish (0: no polish).

    Returns
    -------
    DesignCandidate or None
        The best design found, or ``None`` when no sample is admissible.
    """
    rng = np.random.default_rng(seed)
    starts = [] if theta0 is None else [np.asarray(theta0, dtype=float)]
    starts += [rng.uniform(-1.6, 1.6, base.n_pieces) for _ in range(n_samples)]
    best = _best_sample(base, lam, g_min, f_bounds, starts)
    if best is None:
        return None
    if maxfev <= 0:
        return best
    best = _polish(base, best, g_min, f_bounds, maxfev)
    logger.info(
        "search lam = %.3f, g_min = %.2g: max hinge rotation %.1f deg, g_peak %.2e, overlap %.3f",
        lam,
        g_min,
        np.rad2deg(best.max_rotation),
        best.g_peak,
        best.overlap,
    )
    return best


def _best_sample(
    base: CutPattern,
    lam: float,
    g_min: float,
    f_bounds: tuple[float, float],
    starts: list[NDArray],
) -> DesignCandidate | None:
    """The admissible start with the smallest largest hinge rotation (None: none is)."""
    lo, hi = f_bounds
    best: DesignCandidate | None = None
    for th in starts:
        try:
            pat, _ = place_hinges_at_poles(base, lam, th)
        except ValueError:
            continue
        f = np.array([h.fraction for h in pat.hinges])
        if f.min() < lo or f.max() > hi:
            continue
        rot = float(np.abs(hinge_rotations(pat, th)).max())
        if best is not None and rot >= best.max_rotation:
            continue
        cand = _candidate(base, lam, th)
        if cand is not None and cand.g_peak >= g_min:
            best = cand
    return best


def _polish(
    base: CutPattern,
    best: DesignCandidate,
    g_min: float,
    f_bounds: tuple[float, float],
    maxfev: int,
) -> DesignCandidate:
    """Nelder-Mead from ``best`` on the rotation with penalties; the better admissible one."""
    lo, hi = f_bounds
    lam = best.lam

    def objective(th: NDArray) -> float:
        try:
            pat, _ = place_hinges_at_poles(base, lam, th)
        except ValueError:
            return 1e3
        f = np.array([h.fraction for h in pat.hinges])
        viol = float(np.sum(np.maximum(0, lo - f)) + np.sum(np.maximum(0, f - hi)))
        rot = float(np.abs(hinge_rotations(pat, th)).max())
        gp = _g_peak(pat, lam) if viol == 0 else 0.0
        return rot + 20.0 * viol + 5.0 * max(0.0, (g_min - gp) / g_min)

    res = minimize(
        objective,
        best.theta,
        method="Nelder-Mead",
        options={"maxfev": maxfev, "xatol": 1e-5, "fatol": 1e-7},
    )
    polished = _candidate(base, lam, res.x)
    if polished is not None:
        f = np.array([h.fraction for h in polished.pattern.hinges])
        ok = f.min() >= lo - 1e-9 and f.max() <= hi + 1e-9 and polished.g_peak >= g_min
        if ok and polished.max_rotation < best.max_rotation:
            best = polished
    return best
