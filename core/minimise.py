r"""One Newton-type minimiser with plug-ins, shared by the cell's and the continuum's solvers.

:func:`minimise` runs the loop that every Newton solve of an energy ``E(x)`` in samm
shares; what differs between the solvers is passed in:

- ``converged(state, direction, k)``: the convergence test of iterate ``k``. It may ask
  for the iterate's Newton direction (``direction()``, computed once and kept), for a
  test on the Newton decrement; it raises :class:`MinimiseFailure` when the iterate is
  unusable (a non-finite residual);
- ``factorise(state, k)``: the descent :class:`Direction` at an iterate (factor the
  tangent, modify it where it is indefinite, solve);
- ``line_search(x, state, direction, k)``: the next iterate ``(x, state)`` along the
  direction, or ``None`` when no step lowers the energy any more and the plug-in judges
  the iterate converged;
- ``escape(x, state, direction, k)`` (optional): a move taken instead of the line search,
  such as a step along negative curvature off a saddle, or ``None``.

A plug-in that cannot go on raises :class:`MinimiseFailure`; :func:`minimise` returns a
:class:`MinimiseResult` in every case and raises nothing of its own. ``problem`` needs
one method, ``evaluate(x) -> state``; the state is whatever the plug-ins read (residual,
energy, tangent). The plug-ins are usually methods of one object that keeps what a solver
counts (line-search evaluations, factorisations, timings).

The cell (:mod:`cellfea.solver.newton`) and the continuum (:mod:`continuum.solve`) each build
their Newton from this loop.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Direction",
    "LazyDirection",
    "MinimiseFailure",
    "MinimiseResult",
    "Outcome",
    "Problem",
    "minimise",
]


class Problem(Protocol):
    """What :func:`minimise` needs of a problem: the state of an iterate."""

    def evaluate(self, x: NDArray) -> Any:
        """The state (residual, energy, tangent, as the plug-ins need) at ``x``."""
        ...


@dataclass(frozen=True)
class Direction:
    """A search direction of one iterate.

    Attributes
    ----------
    step
        The direction ``d`` in the unknowns.
    slope
        ``r . d``, the energy's directional derivative (negative: downhill).
    info
        What the ``factorise`` plug-in hands on with it (its factor, whether the tangent
        was modified).
    """

    step: NDArray
    slope: float
    info: Any = None


class MinimiseFailure(Exception):
    """Raised by a plug-in that cannot go on; :func:`minimise` turns it into its result.

    ``x`` and ``state``, when given, are the iterate the failure leaves (a trial state that
    was evaluated and rejected); otherwise the result holds the current iterate.
    """

    def __init__(self, message: str, *, x: NDArray | None = None, state: Any = None) -> None:
        super().__init__(message)
        self.x = x
        self.state = state


class Outcome(enum.Enum):
    """How :func:`minimise` ended."""

    CONVERGED = "converged"
    FAILED = "failed"  # a plug-in raised MinimiseFailure
    EXHAUSTED = "exhausted"  # max_iter iterations without convergence


@dataclass(frozen=True)
class MinimiseResult:
    """The outcome of :func:`minimise`.

    ``iterations``: the iterate's index when converged; the iteration that failed, counted
    from 1, when a plug-in raised; ``max_iter`` when exhausted.
    """

    x: NDArray
    state: Any
    iterations: int
    outcome: Outcome
    message: str = ""

    @property
    def converged(self) -> bool:
        """The iterate passed the convergence test."""
        return self.outcome is Outcome.CONVERGED


class LazyDirection:
    """The direction of one iterate, computed by ``factorise`` on the first call and kept."""

    def __init__(self, factorise: Callable[[Any, int], Direction], state: Any, k: int) -> None:
        self._factorise = factorise
        self._state = state
        self._k = k
        self._value: Direction | None = None

    def __call__(self) -> Direction:
        """The direction (factorises on the first call)."""
        if self._value is None:
            self._value = self._factorise(self._state, self._k)
        return self._value


ConvergedFn = Callable[[Any, LazyDirection, int], bool]
FactoriseFn = Callable[[Any, int], Direction]
MoveFn = Callable[[NDArray, Any, Direction, int], "tuple[NDArray, Any] | None"]


def minimise(
    problem: Problem,
    x0: NDArray,
    *,
    factorise: FactoriseFn,
    line_search: MoveFn,
    converged: ConvergedFn,
    max_iter: int,
    escape: MoveFn | None = None,
    state0: Any = None,
) -> MinimiseResult:
    """Minimise an energy from ``x0`` by descent steps with the given plug-ins.

    Iterate ``k`` (from 0) is tested first; unless it converged or ``k == max_iter``, its
    direction is taken (from the test when it asked for it, else from ``factorise``), then
    ``escape`` may move the iterate, else ``line_search`` does.

    Parameters
    ----------
    problem
        Has ``evaluate(x)``, the state at ``x`` (used for ``x0`` when ``state0`` is None).
    x0
        Start.
    factorise, line_search, converged, escape
        The plug-ins (see the module docstring).
    max_iter
        Iterations before giving up, ``>= 0``.
    state0
        The state at ``x0`` when the caller has it already.

    Returns
    -------
    MinimiseResult
    """
    if max_iter < 0:
        raise ValueError(f"minimise: max_iter must be >= 0, got {max_iter}")
    x = np.asarray(x0)
    state = problem.evaluate(x) if state0 is None else state0
    k = 0
    try:
        for k in range(max_iter + 1):
            direction = LazyDirection(factorise, state, k)
            if converged(state, direction, k):
                return MinimiseResult(x, state, k, Outcome.CONVERGED)
            if k == max_iter:
                break
            d = direction()
            moved = escape(x, state, d, k) if escape is not None else None
            if moved is None:
                moved = line_search(x, state, d, k)
                if moved is None:
                    return MinimiseResult(x, state, k + 1, Outcome.CONVERGED)
            x, state = moved
    except MinimiseFailure as exc:
        if exc.x is not None:
            x, state = exc.x, exc.state
        return MinimiseResult(x, state, k + 1, Outcome.FAILED, str(exc))
    return MinimiseResult(
        x, state, max_iter, Outcome.EXHAUSTED, f"no convergence in {max_iter} iterations"
    )
