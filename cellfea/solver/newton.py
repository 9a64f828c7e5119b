r"""One Newton solve of the cell at fixed strain, with its plug-ins.

:func:`newton` minimises :math:`\Pi(\mathbf q, \varepsilon)` over the reduced fluctuation
``q`` by modified Newton, the loop of :func:`core.minimise.minimise` with the cell's
plug-ins. Three of them are arguments, each with the default the path uses:

- the **PD modification** (``factorise``, default :func:`factor_pd`): an indefinite
  tangent (negative pivots of a symmetric factorisation, Sylvester's law of inertia) is
  shifted by ``tau diag|K|`` until positive definite, so each step descends;
- the **line search** (``line_search``, default :func:`energy_line_search`):
  backtracking on the energy, rejecting any trial state with ``J <= 0``;
- the **convergence test** (``test``, default :class:`DecrementTest`): residual and Newton
  decrement.

Where the tangent is indefinite, the iteration first moves along a direction of negative
curvature as far as the energy keeps falling (:func:`curvature_step`). :func:`relax` is
:func:`newton` with its defaults that raises when it does not converge.

The problem is any object with the interface of :class:`cellfea.fe.problem.CellProblem`
(``evaluate``, ``energy``, ``factor``, ``options``, ``material``, ``cell_area``,
``f_ref``, ``timing``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from cellfea.fe.options import CellSolveError
from core.ldl import SUPERLU_SYMMETRIC_NARROW, Factor, KeptPatternLDL
from core.minimise import Direction, LazyDirection, MinimiseFailure, minimise

if TYPE_CHECKING:
    from cellfea.fe.problem import CellProblem, Evaluation

__all__ = [
    "DecrementTest",
    "Factorisation",
    "NewtonResult",
    "energy_line_search",
    "factor_pd",
    "negative_curvature_direction",
    "newton",
    "relax",
]

logger = logging.getLogger(__name__)

_CURVATURE_STEP = 1e-4  # first negative-curvature step: largest nodal move / sqrt(cell area)


# --------------------------------------------------------------------------- PD modification


@dataclass(frozen=True)
class Factorisation:
    """:func:`factor_pd` of one tangent."""

    lu: Factor  # the factor used: of K, or of the shifted K when K is indefinite
    n_neg: int  # negative pivots of the unshifted K
    tau: float  # the shift, 0 when K is positive definite
    lu_K: Factor | None  # the factor of the unshifted K when indefinite, else None


def _shift_ladder() -> tuple[float, ...]:
    """The diagonal shifts tried on an indefinite tangent: 1e-4, 1e-3, ..., 1e7."""
    taus = [1e-4]
    for _ in range(11):
        taus.append(taus[-1] * 10.0)
    return tuple(taus)


_SHIFTS = _shift_ladder()


def factor_pd(ev: Evaluation, factor: KeptPatternLDL) -> Factorisation:
    """Factor ``K``; if indefinite, shift by ``tau diag|K|`` until positive definite.

    ``tau`` is the smallest of ``1e-4, 1e-3, ..., 1e7`` that makes ``K + tau diag|K|``
    positive definite (the negative pivots of ``K + tau D``, ``D >= 0``, do not grow with
    ``tau``). The search starts one below the shift that the last indefinite tangent of
    this factoriser needed (``factor.shift_index``) and walks up or down from there: the
    same ``tau`` as walking up from ``1e-4``, found in fewer factorisations where
    successive tangents need about the same shift. The factor of the unshifted,
    indefinite ``K`` is kept too: its negative-curvature direction
    (:meth:`Factor.negative_curvature_direction`) serves the saddle escape.
    """
    lu = factor(parts=ev.parts)
    n_neg = lu.n_neg
    if n_neg == 0:
        return Factorisation(lu, 0, 0.0, None)
    d = np.abs(ev.K.diagonal())
    d = np.where(d > 0, d, np.max(d) if d.size and np.max(d) > 0 else 1.0)

    def shifted(i: int) -> Factor:
        return factor(parts=ev.parts, diag_shift=_SHIFTS[i] * d)

    i = max(0, min(factor.shift_index, len(_SHIFTS) - 1) - 1)
    lu_s = shifted(i)
    if lu_s.n_neg == 0:  # definite: walk down while the next smaller shift is definite too
        while i > 0:
            lower = shifted(i - 1)
            if lower.n_neg > 0:
                lu_s = shifted(i)  # the last factor made is the one that solves
                break
            i, lu_s = i - 1, lower
    else:  # indefinite: walk up
        while lu_s.n_neg > 0:
            i += 1
            if i == len(_SHIFTS):
                raise np.linalg.LinAlgError(
                    "tangent stays indefinite after shifting by 1e8 diag|K|"
                )
            lu_s = shifted(i)
    factor.shift_index = i
    return Factorisation(lu_s, n_neg, _SHIFTS[i], lu)


def negative_curvature_direction(K: sp.csc_matrix, lu: Factor | None = None) -> NDArray | None:
    """A direction ``x`` with ``x^T K x < 0`` from the factorisation ``lu`` of ``K``.

    ``None`` if ``K`` is positive definite or the factorisation pivoted off the diagonal;
    ``lu`` defaults to a fresh SuperLU factorisation of ``K``.
    """
    if lu is None:
        lu = KeptPatternLDL("superlu", SUPERLU_SYMMETRIC_NARROW)(K)
    return lu.negative_curvature_direction(K)


def curvature_step(
    problem: CellProblem, q: NDArray, ev: Evaluation, eps: float, lu_K: Factor | None = None
) -> NDArray | None:
    """Expanding search along a downhill negative-curvature direction; None if no descent."""
    x = negative_curvature_direction(ev.K, lu_K)
    if x is None:
        return None
    if float(ev.r @ x) > 0:
        x = -x
    x = x / np.max(np.abs(x)) * _CURVATURE_STEP * np.sqrt(problem.cell_area)
    best, Pi_best = 0.0, ev.Pi
    a = 1.0
    for _ in range(16):
        Pi, J_min = problem.energy(q + a * x, eps)
        if not (np.isfinite(Pi) and J_min > 0 and Pi < Pi_best):
            break
        best, Pi_best = a, Pi
        a *= 2.0
    return q + best * x if best > 0 else None


# --------------------------------------------------------------------------- line search


def energy_line_search(problem: CellProblem, q, d, eps, Pi0, gd) -> tuple[float, int]:
    """Backtracking on the energy with ``J > 0``; returns (alpha, evaluations), alpha 0 = fail.

    Armijo test with a round-off allowance, quadratic interpolation clipped to
    ``[0.1, 0.5] alpha``; an inadmissible trial (``J <= 0``) halves the step.
    """
    alpha = 1.0
    roundoff = 1e-11 * max(abs(Pi0), 1e-300)
    for k in range(1, 25):
        Pi, J_min = problem.energy(q + alpha * d, eps)
        if np.isfinite(Pi) and J_min > 0:
            if Pi <= Pi0 + 1e-4 * alpha * gd + roundoff:
                return alpha, k
            denom = 2.0 * (Pi - Pi0 - gd * alpha)
            a_new = -gd * alpha**2 / denom if denom > 0 else 0.5 * alpha
            alpha = float(np.clip(a_new, 0.1 * alpha, 0.5 * alpha))
        else:
            alpha *= 0.5
    return 0.0, 24


# --------------------------------------------------------------------------- convergence


@dataclass(frozen=True)
class DecrementTest:
    """Converged when ``|r| <= rtol mu sqrt(A)`` and the decrement is small.

    The Newton decrement ``-r . dq`` (twice the remaining energy error) must be below
    ``etol max(|Pi|, 1e-12 mu A)``; the decrement test keeps soft mechanisms (W many
    orders below mu) accurate.
    """

    tol: float  # on |r| [N/m]
    etol: float
    e_floor: float  # [J/m]

    @classmethod
    def of(cls, problem: CellProblem) -> DecrementTest:
        """The test with the problem's tolerances (:class:`cellfea.fe.options.SolverOptions`)."""
        opts = problem.options
        return cls(
            tol=opts.rtol * problem.f_ref,
            etol=opts.etol,
            e_floor=1e-12 * problem.material.mu * problem.cell_area,
        )

    def residual_ok(self, rn: float) -> bool:
        """The residual norm ``rn`` is small enough."""
        return rn <= self.tol

    def decrement_ok(self, gd: float, Pi: float) -> bool:
        """The decrement ``|gd|`` is small against the energy ``Pi``."""
        return abs(gd) <= self.etol * max(abs(Pi), self.e_floor)


# --------------------------------------------------------------------------- Newton


@dataclass(frozen=True)
class NewtonResult:
    """Outcome of :func:`newton` (``ev`` is None when the start could not be evaluated)."""

    q: NDArray
    ev: Evaluation
    iters: int
    n_ls: int
    n_neg_seen: int
    residual: float  # |r| / f_ref
    converged: bool
    message: str = ""
    lu: Any = None
    n_neg: int = 0
    lu_K: Any = None  # factor of the unshifted tangent when indefinite (for the saddle escape)


class _CellNewton:
    """The plug-ins of one :func:`newton` solve for :func:`core.minimise.minimise`.

    It keeps what the cell's Newton counts and remembers between iterations: line-search
    evaluations, the most negative pivots seen, the decrements, the factor of the last
    full step (a converged step is tested with it before refactoring) and the factor at
    the solution.
    """

    def __init__(
        self,
        problem: CellProblem,
        eps: float,
        factorise: FactoriseFn,
        line_search: LineSearchFn,
        test: DecrementTest,
        Pi_abort: float | None,
    ) -> None:
        self.problem = problem
        self.eps = eps
        self._factorise = factorise
        self._line_search = line_search
        self.test = test
        self.Pi_abort = Pi_abort
        self.n_ls = 0
        self.n_neg_seen = 0
        self.decrements: list[float] = []
        self.small_steps = 0
        self.last_was_curvature = False
        self.fac_full: Factorisation | None = None  # factor of the last full step's PD tangent
        self.solution: Factorisation | None = None  # the factor at the converged state

    def evaluate(self, q: NDArray) -> Evaluation:
        """The cell's state at ``q`` and the fixed strain."""
        return self.problem.evaluate(q, self.eps)

    def converged(self, ev: Evaluation, direction: LazyDirection, k: int) -> bool:
        """Residual and decrement test (:class:`DecrementTest`); every iterate is factored.

        After a full Newton step from a positive definite tangent, convergence is tested
        with that factor before refactoring: the states differ by the last (tiny) update,
        and a converged step saves one factorisation. The decrement stops falling at the
        round-off floor of an ill-conditioned tangent (``stalled``), which counts as
        converged too.
        """
        rn = float(np.linalg.norm(ev.r))
        if not np.isfinite(rn):
            raise MinimiseFailure("non-finite residual")
        test, timing = self.test, self.problem.timing
        if test.residual_ok(rn) and self.fac_full is not None:
            t0 = time.perf_counter()
            gd = -float(ev.r @ self.fac_full.lu.solve(ev.r))
            timing["linear_solve_s"] += time.perf_counter() - t0
            if test.decrement_ok(gd, ev.Pi):
                self.solution = self.fac_full
                return True
        self.fac_full = None
        d = direction()
        dec = self.decrements
        stalled = len(dec) > 3 and min(dec[-3:]) >= 0.5 * dec[-4]
        if test.residual_ok(rn) and (test.decrement_ok(d.slope, ev.Pi) or stalled):
            self.solution = d.info
            return True
        return False

    def factorise(self, ev: Evaluation, k: int) -> Direction:
        """The Newton step of the PD-modified tangent, ``info`` its :class:`Factorisation`."""
        t0 = time.perf_counter()
        try:
            fac = self._factorise(ev, self.problem.factor)
            d = -fac.lu.solve(ev.r)  # a checked solve: its SuperLU fallback may find K singular
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            raise MinimiseFailure(str(exc)) from exc
        self.problem.timing["linear_solve_s"] += time.perf_counter() - t0
        gd = float(ev.r @ d)
        self.decrements.append(abs(gd))
        return Direction(d, gd, fac)

    def escape(
        self, q: NDArray, ev: Evaluation, d: Direction, k: int
    ) -> tuple[NDArray, Evaluation] | None:
        """At an indefinite tangent, first move along negative curvature (not twice running).

        The shifted Newton step crawls along the unstable mode, so the iterate first moves
        along a direction of negative curvature as far as the energy keeps falling.
        """
        fac: Factorisation = d.info
        self.n_neg_seen = max(self.n_neg_seen, fac.n_neg)
        if fac.n_neg > 0 and not self.last_was_curvature:
            q_nc = curvature_step(self.problem, q, ev, self.eps, fac.lu_K)
            if q_nc is not None:
                ev_nc = self.problem.evaluate(q_nc, self.eps)
                logger.debug(
                    "newton eps=%.6g iter %d negative-curvature step, |r|=%.3e",
                    self.eps,
                    k + 1,
                    float(np.linalg.norm(ev_nc.r)),
                )
                self.last_was_curvature = True
                return q_nc, ev_nc
        self.last_was_curvature = False
        return None

    def descend(
        self, q: NDArray, ev: Evaluation, d: Direction, k: int
    ) -> tuple[NDArray, Evaluation] | None:
        """Line search along ``d`` (steepest descent if ``d`` is not downhill).

        ``None`` when the line search finds no lower energy at a converged residual (the
        energy cannot resolve the remaining decrease).
        """
        problem, fac = self.problem, d.info
        rn = float(np.linalg.norm(ev.r))
        step, gd = d.step, d.slope
        if not gd < 0:
            step, gd = -ev.r, -float(ev.r @ ev.r)
        alpha, n = self._line_search(problem, q, step, self.eps, ev.Pi, gd)
        self.n_ls += n
        self.small_steps = self.small_steps + 1 if 0.0 < alpha < 1e-3 else 0
        if self.small_steps >= 4:
            raise MinimiseFailure("line search stagnates (4 steps with alpha < 1e-3)")
        if alpha == 0.0:
            if self.test.residual_ok(rn):
                self.solution = fac
                return None
            raise MinimiseFailure("line search failed")
        du = alpha * step
        q_new = q + du
        self.fac_full = fac if (alpha == 1.0 and fac.n_neg == 0) else None
        ev_new = problem.evaluate(q_new, self.eps)
        rn_new = float(np.linalg.norm(ev_new.r))
        if self.Pi_abort is not None and ev_new.Pi < self.Pi_abort:
            msg = "energy jump (the iterate fell below the branch's extrapolation), localising"
            raise MinimiseFailure(msg, x=q_new, state=ev_new)
        logger.debug(
            "newton eps=%.6g iter %d |r|=%.3e |r|/f_ref=%.3e |du|=%.3e "
            "decrement=%.3e alpha=%.3g neg=%d tau=%.1e contacts=%d",
            self.eps,
            k + 1,
            rn_new,
            rn_new / problem.f_ref,
            float(np.linalg.norm(du)),
            -gd,
            alpha,
            fac.n_neg,
            fac.tau,
            ev_new.n_contacts,
        )
        return q_new, ev_new


FactoriseFn = Callable[["Evaluation", KeptPatternLDL], Factorisation]
LineSearchFn = Callable[..., tuple[float, int]]


def newton(
    problem: CellProblem,
    q: NDArray,
    eps: float,
    max_iter: int,
    Pi_abort: float | None = None,
    *,
    line_search: LineSearchFn = energy_line_search,
    factorise: FactoriseFn = factor_pd,
    test: DecrementTest | None = None,
) -> NewtonResult:
    """Minimise Pi(., eps) from ``q`` by modified Newton with an energy line search.

    The loop is :func:`core.minimise.minimise`; this function supplies the cell's
    plug-ins.

    Parameters
    ----------
    problem
        The discretised cell (:class:`cellfea.fe.problem.CellProblem`).
    q, eps
        Start and the fixed strain.
    max_iter
        Newton iterations before giving up.
    Pi_abort
        Give up as soon as an iterate's energy falls below it. The line search only ever
        lowers the energy, so the converged state would lie below it too; the path uses it
        to reject a snap on a too-large increment without converging it.
    line_search, factorise, test
        The plug-ins (see the module docstring); ``test`` defaults to
        ``DecrementTest.of(problem)``.

    Returns
    -------
    NewtonResult
    """
    test = test if test is not None else DecrementTest.of(problem)
    try:
        ev = problem.evaluate(q, eps)
    except FloatingPointError as exc:
        return NewtonResult(q, None, 0, 0, 0, np.inf, False, str(exc))  # type: ignore[arg-type]
    cn = _CellNewton(problem, eps, factorise, line_search, test, Pi_abort)
    res = minimise(
        cn,
        q,
        factorise=cn.factorise,
        line_search=cn.descend,
        converged=cn.converged,
        escape=cn.escape,
        max_iter=max_iter,
        state0=ev,
    )
    residual = float(np.linalg.norm(res.state.r)) / problem.f_ref
    if not res.converged:
        return NewtonResult(
            res.x, res.state, res.iterations, cn.n_ls, cn.n_neg_seen, residual, False, res.message
        )
    fac = cn.solution
    assert fac is not None
    return NewtonResult(
        res.x,
        res.state,
        res.iterations,
        cn.n_ls,
        cn.n_neg_seen,
        residual,
        True,
        lu=fac.lu,
        n_neg=fac.n_neg,
        lu_K=fac.lu_K,
    )


def relax(
    problem: CellProblem, q: NDArray, eps: float, max_iter: int | None = None
) -> tuple[NDArray, Evaluation]:
    """Relax the fluctuation at fixed ``eps`` from ``q``: :func:`newton` with its defaults.

    Parameters
    ----------
    problem
        The discretised cell.
    q, eps
        Start and the fixed strain.
    max_iter
        Newton iterations (default ``problem.options.max_iter``).

    Returns
    -------
    tuple
        ``(q, Evaluation)`` of the converged state.

    Raises
    ------
    CellSolveError
        Newton did not converge.
    """
    n_iter = max_iter or problem.options.max_iter
    res = newton(problem, np.asarray(q, dtype=float), float(eps), n_iter)
    if not res.converged:
        raise CellSolveError(
            f"relax: eps = {eps:.6g}, residual |r|/f_ref = {res.residual:.3e}: {res.message}"
        )
    return res.q, res.ev
