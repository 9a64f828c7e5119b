r"""Path following in the strain: sweeps of increments, cut-backs and branch switches.

Each increment :math:`\Delta\varepsilon` enters the linearised system (tangent predictor
:math:`\mathbf K \Delta\mathbf q = -\partial_\varepsilon \mathbf r\, \Delta\varepsilon`)
instead of moving the boundary first; Newton (:func:`cellfea.solver.newton.newton`) corrects.
Failed increments are cut back; a jump in energy (the trapezoidal Hill-Mandel estimate of
``W`` misses the converged one) marks a branch switch, which is localised by halving the
increment until it is at or below ``d_eps_fold``. A converged saddle (negative pivots) is
left downhill along negative curvature.

With an elastoplastic material each :class:`PathPoint` carries the history committed at
it. Every attempt of an increment from ``pt`` (predictor, Newton iterates, line-search
trials, cut-backs, snap aborts, saddle escapes) first makes ``pt.history`` the problem's
committed history, so a rejected attempt leaves no trace; the converged state's trial
history becomes the next point's history only when the increment is accepted. A sweep
starts from its start point's history (``docs/plasticity.md``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.fe.options import CellSolveError, StepSizes
from cellfea.solver.newton import NewtonResult, negative_curvature_direction, newton
from cellfea.solver.polish import polish
from cellfea.solver.records import PathRecord, StepRecord

if TYPE_CHECKING:
    from cellfea.fe.problem import CellProblem, Evaluation

__all__ = ["PathPoint", "past_crossing", "sweep"]

logger = logging.getLogger(__name__)

# an iterate this far (relative) below the first-order extrapolation of W is a snap; on a
# smooth branch W - W_lin = W'' d^2 / 2 is ~1e-3 of W at the largest default increment
_SNAP_DROP = 0.05


@dataclass(frozen=True)
class PathPoint:
    """A converged state of the path: unknowns, strain, evaluation and the PD factor."""

    q: NDArray
    eps: float
    ev: Evaluation
    lu: Any  # factor of the tangent at the point (shifted to positive definite if it was not)
    history: Any = None  # committed plastic history at the point (None: elastic)


def _predict(q: NDArray, ev: Evaluation, lu: Any, d_eps: float) -> NDArray:
    """Tangent predictor: the increment of Fbar enters ``K dq = -dr/deps d_eps``.

    ``lu`` factors the converged tangent (shifted to positive definite if it was not).
    """
    return q - lu.solve(ev.r_eps * d_eps)


def _scaled_predictor(problem: CellProblem, q: NDArray, q_pred: NDArray, eps: float) -> NDArray:
    """The admissible point of lowest energy among ``q + a (q_pred - q)``, a = 1, 1/2, .., 0.

    Near a mechanism the tangent is almost singular and the full predictor can overshoot
    far; a trial that inverts an element (``J <= 0``) is never taken. The search stops
    when the full step is admissible and lower than the half step: where the energy is
    convex along the ray that makes the full step the lowest of all five, and it saves
    three energy evaluations on most steps.
    """
    dq = q_pred - q
    best, Pi_best = q, np.inf
    for a in (1.0, 0.5, 0.25, 0.125, 0.0):
        Pi, J_min = problem.energy(q + a * dq, eps)
        if np.isfinite(Pi) and J_min > 0 and Pi < Pi_best:
            best, Pi_best = q + a * dq, Pi
        elif a == 0.5 and Pi_best < np.inf:
            return best  # the full step is admissible and lower than the half step
    return best


def _escape_saddle(problem: CellProblem, res: NewtonResult, eps: float) -> NDArray | None:
    """Step off an unstable equilibrium along negative curvature, downhill in energy."""
    x = negative_curvature_direction(res.ev.K, res.lu_K)
    if x is None:
        return None
    # scale: largest nodal move 1e-3 of the cell size, then halve until the energy drops
    x = x / np.max(np.abs(x)) * 1e-3 * np.sqrt(problem.cell_area)
    Pi0 = res.ev.Pi
    for _ in range(12):
        for sgn in (1.0, -1.0):
            Pi, J_min = problem.energy(res.q + sgn * x, eps)
            if np.isfinite(Pi) and J_min > 0 and Pi < Pi0:
                return res.q + sgn * x
        x = 0.5 * x
    return None


def _leave_unstable(problem: CellProblem, res: NewtonResult, eps: float) -> NewtonResult:
    """From a converged saddle (past a fold), up to three escapes downhill and re-solves."""
    A = problem.cell_area
    for _ in range(3):
        q_esc = _escape_saddle(problem, res, eps)
        if q_esc is None:
            break
        res2 = newton(problem, q_esc, eps, 4 * problem.options.max_iter)
        if not (res2.converged and res2.ev.Pi < res.ev.Pi):
            break
        logger.info(
            "left an unstable state at eps %.6g (%d neg pivots): W %.6g -> %.6g Pa",
            eps,
            res.n_neg,
            res.ev.Pi / A,
            res2.ev.Pi / A,
        )
        res = res2
        if res.n_neg == 0:
            break
    return res


def _attempt(
    problem: CellProblem, pt: PathPoint, eps_t: float, d: float, sizes: StepSizes
) -> NewtonResult:
    """Predict and correct one increment from ``pt`` to ``eps_t`` (size ``d``).

    Starts from ``pt``'s committed history, whatever an earlier attempt evaluated.
    """
    problem.set_history(pt.history)
    q, ev, eps = pt.q, pt.ev, pt.eps
    A = problem.cell_area
    try:
        q_pred = _scaled_predictor(problem, q, _predict(q, ev, pt.lu, eps_t - eps), eps_t)
        # a snap to another branch needs more iterations than a step along one
        n_it = problem.options.max_iter
        Pi_abort = None
        if d <= sizes.d_eps_fold:
            n_it *= 4
        else:
            # a snap on this increment is rejected (localised) anyway: stop Newton
            # once it is clear, far below the first-order extrapolation
            W0 = ev.Pi / A
            dW = np.trace(ev.dPi_dFbar) / A * (eps_t - eps)
            Pi_abort = A * (W0 + dW - _SNAP_DROP * (abs(W0) + abs(dW)))
        res = newton(problem, q_pred, eps_t, n_it, Pi_abort)
    except (np.linalg.LinAlgError, RuntimeError, FloatingPointError) as exc:
        res = NewtonResult(q, ev, 0, 0, 0, np.inf, False, str(exc))
    if res.converged and res.n_neg > 0:
        # an unstable equilibrium (saddle past a fold): leave it downhill
        res = _leave_unstable(problem, res, eps_t)
    return res


def _energy_mismatch(
    problem: CellProblem, pt: PathPoint, res: NewtonResult, eps_t: float, d: float, sizes
) -> tuple[NewtonResult, float]:
    """The Hill-Mandel miss ``|W - W_trapezoid| / (|W| + |dW|)`` of a converged increment.

    Above ``jump_rtol`` on an increment larger than ``d_eps_fold`` the result is marked
    not converged (a jump to be localised by halving).
    """
    if not res.converged:
        return res, 0.0
    A = problem.cell_area
    ev = pt.ev
    W0, W1 = ev.Pi / A, res.ev.Pi / A
    tr0, tr1 = np.trace(ev.dPi_dFbar) / A, np.trace(res.ev.dPi_dFbar) / A
    W_trap = W0 + 0.5 * (tr0 + tr1) * (eps_t - pt.eps)
    mismatch = abs(W1 - W_trap) / (abs(W1) + abs(W1 - W0) + 1e-30)
    if mismatch > problem.options.jump_rtol and d > sizes.d_eps_fold:
        msg = f"energy jump (mismatch {mismatch:.2e}), localising"
        res = replace(res, converged=False, message=msg)
    return res, mismatch


def _increment(
    problem: CellProblem,
    pt: PathPoint,
    direction: float,
    d: float,
    sizes: StepSizes,
    step: int,
    branch: int,
) -> tuple[NewtonResult, float, float, int, float]:
    """Increment ``step`` of ``branch``: one converged increment from ``pt``, halving ``d``.

    Returns ``(result, eps, mismatch, cut-backs, d)``; raises :class:`CellSolveError`
    below ``d_eps_min``.
    """
    cut = 0
    while True:
        eps_t = pt.eps + direction * d
        res = _attempt(problem, pt, eps_t, d, sizes)
        res, mismatch = _energy_mismatch(problem, pt, res, eps_t, d, sizes)
        if res.converged:
            return res, eps_t, mismatch, cut, d
        cut += 1
        d *= 0.5
        logger.info(
            "cut-back: step %d eps %.6g -> %.6g failed (%s); new increment %.3g",
            step,
            pt.eps,
            eps_t,
            res.message,
            d,
        )
        if d < sizes.d_eps_min:
            err = CellSolveError(
                f"solve_cell: increment below d_eps_min = {sizes.d_eps_min:.3g} at step "
                f"{step} (branch {branch}), eps = {pt.eps:.6g} -> {eps_t:.6g}, "
                f"residual |r|/f_ref = {res.residual:.3e}: {res.message}"
            )
            err.state = (pt.q.copy(), pt.eps)
            raise err


def sweep(
    problem: CellProblem,
    start: PathPoint,
    eps1: float,
    branch: int,
    rec: PathRecord,
    sizes: StepSizes,
    stop: Callable[[float, float], bool] | None = None,
    on_point: Callable[[PathPoint], None] | None = None,
) -> PathPoint:
    """Follow the path from ``start`` to ``eps1``, one record per converged increment.

    Parameters
    ----------
    problem
        The discretised cell.
    start
        The converged state to start from.
    eps1
        End strain (either side of ``start.eps``).
    branch
        Branch label of the records (0 forward, 1 backward).
    rec
        Where the converged points are appended.
    sizes
        Increment sizes of this sweep.
    stop
        ``stop(eps, W)`` ends the sweep early when true (:func:`past_crossing`).
    on_point
        Called with each converged :class:`PathPoint` after its record is appended (to
        keep the states, e.g. for :mod:`cellfea.post.limits` or :mod:`cellfea.post.homogenise`).

    Returns
    -------
    PathPoint
        The last converged state.

    Raises
    ------
    CellSolveError
        An increment failed even at ``d_eps_min`` (``state`` holds the last converged one).
    """
    direction = 1.0 if eps1 > start.eps else -1.0
    pt = start
    d = sizes.d_eps0
    step = 0
    A = problem.cell_area
    while direction * (eps1 - pt.eps) > 1e-12 * max(1.0, abs(eps1)):
        d = min(d, abs(eps1 - pt.eps))
        res, eps, mismatch, cut, d = _increment(problem, pt, direction, d, sizes, step + 1, branch)
        pol = polish(problem, res, eps)  # the stress as good as the energy (cellfea.solver.polish)
        res = pol.result
        step += 1
        pt = PathPoint(q=res.q, eps=eps, ev=res.ev, lu=res.lu, history=res.ev.history)
        problem.set_history(pt.history)  # the accepted step commits its history
        switch = mismatch > problem.options.jump_rtol
        rec.add(
            StepRecord.at(
                A,
                eps,
                res.ev,
                branch,
                iters=res.iters,
                residual=res.residual,
                cutbacks=cut,
                line_search=res.n_ls,
                n_neg=res.n_neg,
                switch=switch,
                mismatch=mismatch,
                polish=int(pol.status),
            )
        )
        _log_step(step, branch, pt, res, switch, A)
        if on_point is not None:
            on_point(pt)
        if stop is not None and stop(eps, res.ev.Pi / A):
            logger.info(
                "step %d eps %.6g: past the crossing with the forward branch, stop", step, eps
            )
            break
        if cut == 0 and res.iters <= 5:
            d = min(1.5 * d, sizes.d_eps_max)
        elif res.iters > 12:
            d = max(0.7 * d, sizes.d_eps_min)
    return pt


def _log_step(step: int, branch: int, pt: PathPoint, res: NewtonResult, switch: bool, A: float):
    logger.info(
        "step %d branch %d eps %.6g W %.6g Pa iters %d |r|/f_ref %.2e pen %.2e%s%s",
        step,
        branch,
        pt.eps,
        pt.ev.Pi / A,
        res.iters,
        res.residual,
        pt.ev.penetration,
        " BRANCH SWITCH" if switch else "",
        f" unstable ({res.n_neg} neg pivots)" if res.n_neg else "",
    )


def past_crossing(rec: PathRecord, n_past: int = 2) -> Callable[[float, float], bool] | None:
    """A stop test for the backward sweep: ``n_past`` points beyond its crossing.

    The forward sweep up to its first branch switch is the closed branch ``W_c``. Once the
    backward (open) branch has been below ``W_c`` and then lies above it for ``n_past``
    consecutive points, the rest of it is above the lower envelope: no feature reads it.
    ``None`` (never stop) when the forward sweep did not switch.
    """
    sw = np.flatnonzero(rec.switch)
    if not sw.size or sw[0] < 2:
        return None
    e_c = rec.eps[: sw[0]]
    W_c = rec.W[: sw[0]]
    seen = {"below": False, "above": 0}

    def stop(eps: float, W: float) -> bool:
        if not e_c[0] <= eps <= e_c[-1]:
            return False
        Wc = float(np.interp(eps, e_c, W_c))
        tol = 1e-3 * max(abs(Wc), 1e-300)
        if W < Wc - tol:
            seen["below"], seen["above"] = True, 0
        elif W > Wc + tol and seen["below"]:
            seen["above"] += 1
        return seen["above"] >= n_past

    return stop
