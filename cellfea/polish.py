r"""A stress as good as the energy: one extra Newton step at each converged point.

Newton stops at ``|r| <= rtol mu sqrt(A)`` with a small decrement. The energy's error is
second order in the residual, ``Pi(q) - Pi(q*) = r^T K^{-1} r / 2``, but the homogenised
stress is first order: with the exact equilibrium ``q* = q - K^{-1} r``,

.. math:: \frac{d\Pi(\mathbf q^*)}{d\bar F_{iJ}} = \frac{\partial\Pi}{\partial\bar F_{iJ}}
          - \Big(\frac{\partial\mathbf r}{\partial\bar F_{iJ}}\Big)^T \mathbf K^{-1}\mathbf r
          + O(|\mathbf r|^2),

and the reduced tangent of a cell near a mechanism is ill-conditioned (about 3e7 on the
default cell), so the recorded ``P`` missed ``dW/deps`` by about 1e-3 while ``W`` was good
to 1e-8. :func:`polish` takes up to two full Newton steps ``q <- q - K^{-1} r`` with the
factor Newton already holds and evaluates there: ``P`` (and ``W``) then carry the
second-order error only (``tr P`` within 8e-8 of ``dW/deps`` along the default cell's path
on a coarse mesh, against 2e-3 before; tests/cellfea/test_polish.py and
tests/cellfea/test_cell_checks.py). The path (:func:`cellfea.path.sweep`) polishes every
converged increment.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cellfea.newton import NewtonResult
    from cellfea.problem import CellProblem

__all__ = ["polish"]

logger = logging.getLogger(__name__)


def polish(problem: CellProblem, res: NewtonResult, eps: float, steps: int = 2) -> NewtonResult:
    """Up to ``steps`` full Newton steps from the converged ``res`` at ``eps``.

    The steps use the factor ``res`` hands on (of the unshifted tangent where that was
    indefinite). A step is kept only if the residual falls and the energy does not rise
    beyond round-off; the polishing stops at the first step that does not (``res``
    unchanged if the first does not) or that gains less than a factor 10 on the residual.

    Parameters
    ----------
    problem
        The discretised cell.
    res
        A converged :class:`cellfea.newton.NewtonResult` (others are returned as they are).
    eps
        Its strain.
    steps
        Most Newton steps (the second takes the residual that the factor of a slightly
        different tangent left: 1.5e-6 -> below 1e-6 on the default cell's stress).

    Returns
    -------
    NewtonResult
        With the polished ``q``, ``ev`` and ``residual`` (the factor stays that of ``res``).
    """
    if not res.converged or res.ev is None:
        return res
    lu = res.lu_K if (res.n_neg and res.lu_K is not None) else res.lu
    if lu is None:
        return res
    for _ in range(steps):
        rn0 = float(np.linalg.norm(res.ev.r))
        if rn0 == 0.0:
            break
        q1 = res.q - lu.solve(res.ev.r)
        try:
            ev1 = problem.evaluate(q1, eps)
        except FloatingPointError:
            break
        rn1 = float(np.linalg.norm(ev1.r))
        roundoff = 1e-12 * max(abs(res.ev.Pi), 1e-300)
        if not (np.isfinite(rn1) and rn1 < rn0 and ev1.Pi <= res.ev.Pi + roundoff):
            logger.debug("polish at eps %.6g rejected: |r| %.3e -> %.3e", eps, rn0, rn1)
            break
        res = replace(res, q=q1, ev=ev1, residual=rn1 / problem.f_ref)
        if rn1 > 0.1 * rn0:
            break
    return res
