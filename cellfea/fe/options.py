"""Settings and the failure of the cell solve.

:class:`SolverOptions`, the increments of a sweep :class:`StepSizes` and
:class:`CellSolveError`. They sit below every stage of the solve
(:mod:`cellfea.fe.problem`, :mod:`cellfea.solver.newton`,
:mod:`cellfea.solver.path`) and are re-exported by :mod:`cellfea.solver.solve`, whose
:func:`cellfea.solver.solve.solve_cell` takes and raises them.
"""

from __future__ import annotations

from dataclasses import dataclass

from numpy.typing import NDArray

from cellfea.curve import EnergyCurve
from core.ldl import BACKENDS

__all__ = ["FORWARD_MAX_DIVISOR", "CellSolveError", "SolverOptions", "StepSizes"]

# the largest default increment of an elastic cell's forward sweep is its span over this:
# the closed branch is smooth (2-3 Newton iterations and a Hill-Mandel miss near 1e-4 of
# W at span / 40, so about 8e-4 at twice that, below the branch-switch threshold 2e-3);
# the other sweeps (the open branch, elastoplastic paths) keep span / 40
FORWARD_MAX_DIVISOR = 20.0


class CellSolveError(RuntimeError):
    """The cell solve could not continue (step, eps and residual are in the message).

    Attributes
    ----------
    curve
        The :class:`EnergyCurve` of the converged points up to the failure (set by
        :func:`cellfea.solver.solve.solve_cell`; ``None`` if the failure came before the first
        point).
    """

    curve: EnergyCurve | None = None
    state: tuple[NDArray, float] | None = None  # last converged (q, eps), for diagnosis


@dataclass(frozen=True)
class SolverOptions:
    """Settings of :func:`cellfea.solver.solve.solve_cell`.

    Attributes
    ----------
    order
        Element order, 1 or 2.
    intorder
        Quadrature order; default ``2 (order - 1)`` (exact linearised stiffness), at least 1.
    rtol
        Newton tolerance on ``|r| / (mu sqrt(cell_area))``, a residual in strain units.
    etol
        Newton tolerance on the decrement ``-r . dq`` relative to the energy ``|Pi|``.
        The energy's error is half the decrement, so the defaults (1e-6, 1e-7) leave W
        within 1e-7 of converged: the default cell's features agree with those at
        (1e-9, 1e-10) to all five digits, with 24 % fewer Newton iterations.
    max_iter
        Newton iterations per increment before a cut-back (four times as many once the
        increment is at or below ``d_eps_fold``, where a snap may need them).
    d_eps0, d_eps_max, d_eps_min
        First, largest and smallest increment; defaults ``span / 20``, ``span / 40``
        and ``span * 1e-6`` with ``span`` the strain range of the sweep, except the
        largest increment of an elastic cell's first (forward) sweep, ``span / 20``
        (:meth:`StepSizes.for_span`). The first increment is at most ``d_eps_max``:
        ``span / 40`` when both are defaults.
    d_eps_fold
        Increments at or below this size accept an energy jump as a branch switch;
        default ``span / 400``.
    jump_rtol
        Branch-switch threshold: ``|W - W_trapezoid| > jump_rtol * (|W| + |dW|)``.
    penalty
        Dimensionless contact penalty: ``kappa = penalty * E / h_c`` with ``h_c`` the
        median contact segment length.
    linear_solver
        Factorisation of the tangent: ``"auto"`` (qdldl's LDL^T when installed, else
        SuperLU), ``"qdldl"`` or ``"superlu"`` (:mod:`core.ldl`).
    gap_max_factor
        Penetrations beyond ``gap_max_factor * h_c`` are not contact (the penalty tapers
        to zero, C1, from half of that). Real penetrations reach about ``0.25 h_c``
        (82 um at ``h_c`` = 0.34 mm, P1, in the compressed open state).
    """

    order: int = 2
    intorder: int | None = None
    rtol: float = 1e-6
    etol: float = 1e-7
    max_iter: int = 40
    d_eps0: float | None = None
    d_eps_max: float | None = None
    d_eps_min: float | None = None
    d_eps_fold: float | None = None
    jump_rtol: float = 2e-3
    penalty: float = 10.0
    gap_max_factor: float = 3.0
    linear_solver: str = "auto"

    def __post_init__(self) -> None:
        if self.linear_solver not in BACKENDS:
            raise ValueError(
                f"SolverOptions: linear_solver must be one of {BACKENDS}, "
                f"got {self.linear_solver!r}"
            )
        if self.order not in (1, 2):
            raise ValueError(f"SolverOptions: order must be 1 or 2, got {self.order!r}")
        if not self.rtol > 0:
            raise ValueError(f"SolverOptions: rtol must be > 0, got {self.rtol!r}")
        if not self.penalty > 0:
            raise ValueError(f"SolverOptions: penalty must be > 0, got {self.penalty!r}")
        if self.max_iter < 1:
            raise ValueError(f"SolverOptions: max_iter must be >= 1, got {self.max_iter!r}")


@dataclass(frozen=True)
class StepSizes:
    """Strain increments of one sweep (see :class:`SolverOptions`).

    Attributes
    ----------
    d_eps0
        First increment (at most ``d_eps_max``).
    d_eps_max, d_eps_min
        Largest and smallest increment.
    d_eps_fold
        Increments at or below this size accept an energy jump as a branch switch.
    """

    d_eps0: float
    d_eps_max: float
    d_eps_min: float
    d_eps_fold: float

    @classmethod
    def for_span(cls, opts: SolverOptions, span: float, max_divisor: float = 40.0) -> StepSizes:
        """Increments of one sweep over ``span`` (option values win over the defaults).

        The defaults are ``d_eps0 = span / 20``, ``d_eps_max = span / max_divisor``,
        ``d_eps_min = span * 1e-6`` and ``d_eps_fold = span / 400``; ``d_eps0`` is capped
        at ``d_eps_max`` and, unless ``d_eps_max`` is given, at ``span / 40``, so the
        default first increment is ``span / 40``. :func:`cellfea.solver.solve.solve_cell` passes
        ``max_divisor = 20`` (:data:`FORWARD_MAX_DIVISOR`) for an elastic cell's forward
        sweep.

        >>> s = StepSizes.for_span(SolverOptions(), 0.4)
        >>> s.d_eps0, s.d_eps_max
        (0.01, 0.01)
        >>> StepSizes.for_span(SolverOptions(), 0.4, FORWARD_MAX_DIVISOR).d_eps_max
        0.02
        """
        if not max_divisor >= 1.0:
            raise ValueError(f"StepSizes.for_span: max_divisor must be >= 1, got {max_divisor!r}")
        d_eps_max = opts.d_eps_max or span / max_divisor
        return cls(
            d_eps0=min(opts.d_eps0 or span / 20.0, opts.d_eps_max or span / 40.0, d_eps_max),
            d_eps_max=d_eps_max,
            d_eps_min=opts.d_eps_min or span * 1e-6,
            d_eps_fold=opts.d_eps_fold or span / 400.0,
        )
