r"""A stress as good as the energy: extra Newton steps at each converged point.

Newton stops at ``|r| <= rtol mu sqrt(A)`` with a small decrement. The energy's error is
second order in the residual, ``Pi(q) - Pi(q*) = r^T K^{-1} r / 2``, but the homogenised
stress is first order: with the exact equilibrium ``q* = q - K^{-1} r``,

.. math:: \frac{d\Pi(\mathbf q^*)}{d\bar F_{iJ}} = \frac{\partial\Pi}{\partial\bar F_{iJ}}
          - \Big(\frac{\partial\mathbf r}{\partial\bar F_{iJ}}\Big)^T \mathbf K^{-1}\mathbf r
          + O(|\mathbf r|^2),

and the reduced tangent of a cell near a mechanism is ill-conditioned (about 3e7 on the
default cell), so the recorded ``P`` missed ``dW/deps`` by about 1e-3 while ``W`` was good
to 1e-8. :func:`polish` takes full Newton steps ``q <- q - K^{-1} r`` until the residual
is at most :data:`POLISH_RTOL` ``f_ref`` and the stress has settled (the next step would
move ``P`` by at most :data:`STRESS_RTOL` of ``|P|``); ``P`` (and ``W``) then carry the
second-order error only. A residual below the target alone is not enough where the
stress is small: at eps 0.00875 on the default cell's path Newton stopped at 4.4e-11
``f_ref`` with ``tr P`` 3.7e-6 off (2.7 Pa); one more step takes it to 5e-11.

The first step uses the factor Newton hands on. That factor is of the tangent of the
last full Newton step, not of the converged state: it gains a factor 10 to 1000 per
step, and near a fold or a contact change less than 10 (residuals left at 4e-8 to 6e-8
on the default cell's coarse path), or the step raises the energy. Where a step with it
is rejected or gains less than a factor 100 short of the target, the tangent is
factored afresh at the current state, once, and the steps go on with that factor (a
fresh factor takes a residual of 1e-7 to 1e-12 in one step). The outcome is a
:class:`PolishStatus` per point, which the path records (``EnergyCurve.polish``): a
point is either polished, or the record says why not.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from cellfea.fe.problem import CellProblem
    from cellfea.solver.newton import NewtonResult

__all__ = ["POLISH_RTOL", "STRESS_RTOL", "PolishStatus", "Polished", "polish"]

logger = logging.getLogger(__name__)

POLISH_RTOL = 1e-10  # [-] residual |r| / f_ref at which a point counts as polished
STRESS_RTOL = 1e-9  # [-] ... and the last step changed |P| by at most this, relatively
_ROUNDOFF = 1e-12  # a step may raise the energy by this much relative to |Pi| (round-off)


class PolishStatus(IntEnum):
    """The outcome of :func:`polish` at one point (the curve records the integer)."""

    POLISHED = 0  #: residual at or below POLISH_RTOL f_ref, last step moved P <= STRESS_RTOL
    FLOOR = 1  #: the steps lowered the residual but stopped above the target (round-off)
    ENERGY_ROSE = 2  #: a step with a fresh factor raised the energy beyond round-off
    RESIDUAL_ROSE = 3  #: a step with a fresh factor did not lower the residual
    INADMISSIBLE = 4  #: a step with a fresh factor inverted an element (J <= 0)
    NOT_CONVERGED = 5  #: the point was not converged: nothing done
    NO_FACTOR = 6  #: no factor at hand and none could be made

    @property
    def reason(self) -> str:
        """The outcome in words."""
        return _REASONS[self]


_REASONS = {
    PolishStatus.POLISHED: f"residual at or below {POLISH_RTOL:g} f_ref and the stress "
    f"settled to {STRESS_RTOL:g}",
    PolishStatus.FLOOR: "the residual or the stress still moved at the last step: the "
    "round-off floor of the tangent",
    PolishStatus.ENERGY_ROSE: "a Newton step with a fresh factor raised the energy",
    PolishStatus.RESIDUAL_ROSE: "a Newton step with a fresh factor did not lower the residual",
    PolishStatus.INADMISSIBLE: "a Newton step with a fresh factor inverted an element",
    PolishStatus.NOT_CONVERGED: "the point was not converged",
    PolishStatus.NO_FACTOR: "no factor of the tangent",
}


@dataclass(frozen=True)
class Polished:
    """What :func:`polish` did at one point.

    Attributes
    ----------
    result
        The polished Newton result (``q``, ``ev``, ``residual``; its factor stays the one
        Newton handed on).
    status
        The outcome.
    residual0
        ``|r| / f_ref`` before polishing.
    steps
        Newton steps taken.
    refactored
        The tangent was factored afresh at a polished state.
    """

    result: NewtonResult
    status: PolishStatus
    residual0: float
    steps: int
    refactored: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (without the result)."""
        return {
            "status": self.status.name.lower(),
            "reason": self.status.reason,
            "residual0": self.residual0,
            "residual": float(self.result.residual),
            "steps": self.steps,
            "refactored": self.refactored,
        }


def _step(problem: CellProblem, res: NewtonResult, lu: Any, eps: float):
    """One Newton step with ``lu``: ``(evaluation, q, failure status or None)``."""
    q1 = res.q - lu.solve(res.ev.r)
    try:
        ev1 = problem.evaluate(q1, eps)
    except FloatingPointError:
        return None, q1, PolishStatus.INADMISSIBLE
    if not (np.isfinite(ev1.Pi) and ev1.J_min > 0):
        return None, q1, PolishStatus.INADMISSIBLE
    rn0, rn1 = float(np.linalg.norm(res.ev.r)), float(np.linalg.norm(ev1.r))
    if not (np.isfinite(rn1) and rn1 < rn0):
        return ev1, q1, PolishStatus.RESIDUAL_ROSE
    if ev1.Pi > res.ev.Pi + _ROUNDOFF * max(abs(res.ev.Pi), 1e-300):
        return ev1, q1, PolishStatus.ENERGY_ROSE
    return ev1, q1, None


def _done(problem: CellProblem, res: NewtonResult, rn: float, dP: float, rtol: float) -> bool:
    """Residual at the target and the stress's next change ``dP`` below STRESS_RTOL."""
    P = float(np.linalg.norm(res.ev.dPi_dFbar)) / problem.cell_area
    return rn <= rtol * problem.f_ref and dP <= STRESS_RTOL * P + 1e-14 * problem.material.mu


def polish(
    problem: CellProblem,
    res: NewtonResult,
    eps: float,
    steps: int = 4,
    rtol: float = POLISH_RTOL,
) -> Polished:
    """Newton steps from the converged ``res`` at ``eps`` until the stress has settled.

    Settled: ``|r| <= rtol f_ref`` and the change of ``P`` a next step would make (the
    last step's, times that step's gain on the residual) at most :data:`STRESS_RTOL` of
    ``|P|`` (so at least one step is taken: a residual below the target can still leave a
    first-order error in a small stress). A step is kept only if
    the residual falls and the energy does not rise beyond round-off; a step that is not
    kept but moves ``P`` by less than that is the round-off floor, and the state counts as
    polished. The first steps use the factor ``res`` hands on (of the unshifted tangent
    where that was indefinite); when a step with it is rejected or gains less than a
    factor 100 short of the target, the tangent is factored afresh at the current state
    (once) and the steps go on with that factor.

    Parameters
    ----------
    problem
        The discretised cell.
    res
        A converged :class:`cellfea.solver.newton.NewtonResult` (others are returned as they are,
        ``NOT_CONVERGED``).
    eps
        Its strain.
    steps
        Most Newton steps kept.
    rtol
        The target ``|r| / f_ref`` (default :data:`POLISH_RTOL`).

    Returns
    -------
    Polished
    """
    if not res.converged or res.ev is None:
        return Polished(res, PolishStatus.NOT_CONVERGED, float(res.residual), 0, False)
    r0 = float(np.linalg.norm(res.ev.r)) / problem.f_ref
    lu = res.lu_K if (res.n_neg and res.lu_K is not None) else res.lu
    fresh = False
    n = 0
    status = PolishStatus.FLOOR
    dP = np.inf  # change of the stress the next step would make, estimated [Pa]
    while n < steps:
        rn0 = float(np.linalg.norm(res.ev.r))
        if rn0 == 0.0 or _done(problem, res, rn0, dP, rtol):
            status = PolishStatus.POLISHED
            break
        fail = PolishStatus.NO_FACTOR
        if lu is not None:
            ev1, q1, fail = _step(problem, res, lu, eps)
            if ev1 is not None:
                dP = float(np.linalg.norm(ev1.dPi_dFbar - res.ev.dPi_dFbar)) / problem.cell_area
        if fail is None:
            n += 1
            rn1 = float(np.linalg.norm(ev1.r))
            dP *= rn1 / rn0  # what the next step would move: the step's gain times this one
            res = replace(res, q=q1, ev=ev1, residual=rn1 / problem.f_ref)
            if fresh or rn1 <= max(0.01 * rn0, rtol * problem.f_ref):
                continue
        elif _done(problem, res, rn0, dP, rtol):
            # at the round-off floor: the step moves nothing that matters, keep the state
            status = PolishStatus.POLISHED
            break
        elif fresh:
            status = fail
            break
        # the held factor is of another tangent: factor the one of the current state
        try:
            lu, fresh = problem.factor(parts=res.ev.parts), True
        except (RuntimeError, np.linalg.LinAlgError):
            status = PolishStatus.NO_FACTOR
            break
    else:
        rn = float(np.linalg.norm(res.ev.r))
        if _done(problem, res, rn, dP, rtol):
            status = PolishStatus.POLISHED
    out = Polished(res, status, r0, n, fresh)
    if status is not PolishStatus.POLISHED:
        logger.info("polish at eps %.6g: %s (|r|/f_ref %.2e -> %.2e, %d steps)", eps,
                    status.reason, r0, res.residual, n)
    return out
