r"""Overdamped motion of a cell or patch: backward-Euler steps of the Kelvin-Voigt dynamics.

With rho = 0 the motion is a gradient flow: each step minimises the incremental energy
:math:`\Pi(\mathbf w) + \frac{\eta}{\Delta t}\int|\mathbf E - \mathbf E_n|^2 dA`
(:mod:`cellfea.post.viscous`) by :func:`cellfea.solver.newton.newton` from the last state. The
step's
energy never exceeds the last one's (the dissipation is non-negative), so the sequence
descends to a local minimiser of ``Pi``; :func:`relax_overdamped` uses this as a robust
path to the static state from a far seed (the time step grows while Newton converges
quickly, shrinks when it does not), and :func:`overdamped_step` is the step of a
time-resolved run (:mod:`cellfea.sheet.sheet_front`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from cellfea.fe.options import CellSolveError
from cellfea.fe.problem import CellProblem
from cellfea.post.viscous import check_eta
from cellfea.solver.newton import NewtonResult, energy_line_search, newton

__all__ = [
    "RelaxRecord",
    "capped_line_search",
    "minimise_by_proximal_path",
    "overdamped_step",
    "proximal_step",
    "relax_overdamped",
]

logger = logging.getLogger(__name__)


def capped_line_search(cap: float):
    """:func:`solver.newton.energy_line_search` with the step's largest nodal move <= ``cap`` [m].

    A patch with a free outline has nearly floppy modes (pieces hanging by one ligament):
    there the Newton direction is long and the energy far from quadratic along it, and
    the plain backtracking from ``alpha = 1`` gives up. Starting from the capped step
    keeps the trial within the range where the model of the energy holds.
    """

    def search(problem: CellProblem, q, d, eps, Pi0, gd) -> tuple[float, int]:
        big = float(np.max(np.abs(d))) if d.size else 0.0
        scale = min(1.0, cap / big) if big > 0 else 1.0
        alpha, k = energy_line_search(problem, q, scale * d, eps, Pi0, scale * gd)
        return alpha * scale, k

    return search


def overdamped_step(problem: CellProblem, q_n: NDArray, eps: float, eta: float, dt: float,
                    max_iter: int = 40, cap: float | None = None,
                    fallback: bool = True) -> NewtonResult:
    r"""One backward-Euler step of length ``dt`` [s] from ``q_n`` at the strain ``eps``.

    The step's state is the local minimiser of the incremental energy
    :math:`I(\mathbf w) = \Pi(\mathbf w) + \frac{\eta}{\Delta t}\int|\mathbf E -
    \mathbf E_n|^2 dA` reached by descent from ``q_n``. Newton finds it first
    (``cap``: the largest nodal move of a Newton step [m], :func:`capped_line_search`;
    ``None``: the plain energy line search). ``I`` need not be convex however small
    ``dt``: the Kelvin-Voigt term damps only the strain rate, and a piece of a patch that
    turns nearly rigidly (its hinges are much smaller than the piece) while it carries
    compression has negative curvature that no viscosity offsets (the seed of a front, a
    cell snapping). Newton then crawls along negative-curvature steps; with ``fallback``
    the same minimisation is finished by :func:`minimise_by_proximal_path` (proximal
    steps on ``I`` from ``q_n``, then Newton on ``I`` alone), which converges to the
    same kind of point: the physics of the step is unchanged, only the solver.
    """
    eta = check_eta(eta)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"overdamped_step: dt must be > 0 [s], got {dt!r}")
    problem.set_viscous(eta / dt, q_n, eps)
    ls = energy_line_search if cap is None else capped_line_search(cap)
    try:
        res = newton(problem, q_n, eps, max_iter, line_search=ls)
        if res.converged or not fallback or res.ev is None:
            return res
        logger.info("backward-Euler step (dt %.3g s): Newton %s after %d iterations "
                    "(|r|/f_ref %.2e, %d negative pivots seen); finishing by a proximal path",
                    dt, res.message, res.iters, res.residual, res.n_neg_seen)
        path = minimise_by_proximal_path(problem, q_n, eps, c0=problem.material.E)
        return replace(path, iters=path.iters + res.iters)
    finally:
        problem.set_viscous(0.0)


def minimise_by_proximal_path(problem: CellProblem, q0: NDArray, eps: float, c0: float,
                              max_steps: int = 60, final_iter: int = 20) -> NewtonResult:
    """A local minimiser of the problem's energy (with any viscous term set) below ``q0``.

    :func:`relax_overdamped` with ``eta / dt0 = c0`` [Pa] (the proximal metric starts at
    ``c0 int |grad dw|^2``, convex for ``c0`` above the compressive stresses; ``E`` is
    safe) and halves ``c`` after every easy step; ``final_iter``: the Newton iterations of
    each try to finish without the proximal term. Returns an unconverged
    :class:`cellfea.solver.newton.NewtonResult` (with the message) when the path gives up.
    """
    try:
        res, rec = relax_overdamped(problem, q0, eps, c0, 1.0, max_steps=max_steps,
                                    final_iter=final_iter)
    except CellSolveError as exc:
        ev = problem.evaluate(q0, eps)
        return NewtonResult(q0, ev, max_steps, 0, 0, float(np.linalg.norm(ev.r)) / problem.f_ref,
                            False, str(exc))
    return replace(res, iters=rec.newton_iterations)


@dataclass(frozen=True)
class RelaxRecord:
    """How :func:`relax_overdamped` reached the static state."""

    steps: int
    rejected: int
    time: float  # the pseudo-time reached [s]
    newton_iterations: int
    wall_s: float


def proximal_step(problem: CellProblem, q_n: NDArray, eps: float, c: float,
                  max_iter: int = 40) -> NewtonResult:
    """One proximal step: minimise ``Pi + c int |grad (w - w_n)|^2`` from ``q_n``."""
    problem.set_proximal(c, q_n)
    try:
        return newton(problem, q_n, eps, max_iter)
    finally:
        problem.set_proximal(0.0)


def relax_overdamped(problem: CellProblem, q0: NDArray, eps: float, eta: float, dt0: float,
                     max_steps: int = 400, final_iter: int = 60, on_step=None,
                     proximal: bool = True) -> tuple[NewtonResult, RelaxRecord]:
    """The static state below the seed ``q0``: relaxation steps, then Newton alone.

    With ``proximal`` (the default) a step adds ``(eta / dt) int |grad (w - w_n)|^2``
    (:meth:`cellfea.fe.problem.CellProblem.set_proximal`), which also resists the pieces'
    rigid rotations, so every step is convex for small ``dt``; otherwise the Kelvin-Voigt
    dissipation (a physical overdamped path, soft to rotations).

    Parameters
    ----------
    problem
        The cell or patch.
    q0, eps
        The seed and the (fixed) mean strain.
    eta
        Viscosity [Pa s] (the path's time scale only; the end state does not depend on it).
    dt0
        First step [s]; doubled after a step that converged in at most 6 iterations,
        quartered after one that did not converge.
    max_steps
        Steps before giving up.
    final_iter
        Newton iterations of the final, inviscid solve tried after every accepted step
        whose elastic residual is below ``100 rtol``.
    on_step
        ``on_step(step, t, q, Pi)`` after every accepted step (progress, output).

    Raises
    ------
    CellSolveError
        No static state within ``max_steps`` (the message gives the residual).
    """
    t0 = time.perf_counter()
    q, dt, t = np.asarray(q0, dtype=float), float(dt0), 0.0
    n_it = rejected = 0
    tol = problem.options.rtol * problem.f_ref
    for step in range(1, max_steps + 1):
        res = (proximal_step(problem, q, eps, eta / dt) if proximal
               else overdamped_step(problem, q, eps, eta, dt))
        n_it += res.iters
        if not res.converged:
            rejected += 1
            logger.info("overdamped step %d rejected at dt=%.3g: %s (|r|/f_ref %.3e)", step, dt,
                        res.message, res.residual)
            dt *= 0.25
            if dt < 1e-12 * dt0:
                break
            continue
        q, t = res.q, t + dt
        ev = problem.evaluate(q, eps)
        rn = float(np.linalg.norm(ev.r))
        logger.info("overdamped step %d t=%.4g dt=%.3g Pi=%.8g |r|/f_ref=%.3e (%d it)", step, t,
                    dt, ev.Pi, rn / problem.f_ref, res.iters)
        if on_step is not None:
            on_step(step, t, q, ev.Pi)
        if rn < 100 * tol:
            final = newton(problem, q, eps, final_iter)
            n_it += final.iters
            if final.converged and final.ev.Pi <= ev.Pi + 1e-12 * abs(ev.Pi):
                return final, RelaxRecord(step, rejected, t, n_it, time.perf_counter() - t0)
        if res.iters <= 6:
            dt *= 2.0
    ev = problem.evaluate(q, eps)
    raise CellSolveError(f"relax_overdamped: no static state in {max_steps} steps (t = {t:.4g} "
                         f"s, |r|/f_ref = {np.linalg.norm(ev.r) / problem.f_ref:.3e})")
