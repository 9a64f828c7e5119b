r"""Error-controlled time stepping of the variational update (``[solver] accuracy``).

The variational update of an overdamped structure is backward Euler for the gradient flow
``beta-terms * x' = -grad W``. Its local error is ``-(dt^2/2) x'' + O(dt^3)``; with the last
two accepted states ``x_{n-1}, x_n`` (steps ``dt_p``) and the new one ``x_{n+1}`` (step
``dt``) the difference of the last two increments gives the embedded estimate

.. math:: \tau_{n+1} = \frac{1}{2}\Big[(x_{n+1} - x_n)
          - \frac{\Delta t}{\Delta t_p}(x_n - x_{n-1})\Big],

half the difference between backward Euler and the linear extrapolation of the last
increment. BE's difference quotients are the end-point slopes, ``(x_{n+1} - x_n)/dt =
f(x_{n+1})``, so the bracket is ``dt (f_{n+1} - f_n) = dt^2 x'' + O(dt^3)`` for any step
ratio and ``tau`` is the local error ``dt^2 x''/2`` at leading order (the textbook
factor ``dt/(dt + dt_p)`` of a second divided difference assumes midpoint slopes: it
under-estimates by ``2 dt/(dt + dt_p)`` after a cut and over-estimates after growth;
measured against the closed form in ``tests/continuum/test_timestep.py``). It costs no
solve: the extrapolation is the Newton guess the stepper already forms. Step doubling
would give an estimate of the same order at three solves per step
(``docs/continuum_adapt.md``).

The controlled quantity is the **relative error of the step's increment**, measured on the
element strains ``g`` with the area as weight,

.. math:: e_{n+1} = \|\tau_{n+1}\|_A \,/\, \|g_{n+1} - g_n\|_A ,

a dimensionless number that is the relative error of the rate over the step: for a
homogeneous relaxation with rate constant ``k`` it is ``k dt/2``, for a travelling front
of speed ``V`` and width ``w`` about ``V dt/(2 w)``; both are the relative errors of
backward Euler in the decay rate and in the front speed. So ``accuracy = 0.02`` asks
for rates (front speeds) within about 2 %. A step with ``e > tol`` is rejected and
repeated with a smaller step; the next step is ``dt * clip(0.8 tol/e, 0.2, 2)``, capped
by the scene's ``dt``. The first step has no history: it is tried at ``dt / 16`` and
estimated by step doubling (the two halves are kept). A step already at the smallest
allowed size (``dt_min``) that still misses the tolerance is accepted and counted; the
run's status says so.

``[solver] integrator = "bdf2"`` takes every step with a history as variable-step BDF2
(:mod:`continuum.bdf2`), the same minimisation from another reference state, and
estimates it by Milne's device against its quadratic predictor, on the same relative
increment norm; its estimate is ``O(dt^2)``, so the factor is
``clip(0.8 (tol/e)^(1/2), 0.2, 2)``. The first step and the restart after an uncontrolled
step are backward Euler, estimated as above.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from continuum import bdf2
from continuum.bdf2 import INTEGRATORS, ORDER
from continuum.solve import NewtonRecord, StepFailure, Stepper

__all__ = [
    "DT_MIN_FRACTION",
    "INTEGRATORS",
    "RELAX_FIRST",
    "SPEED_ERROR_PER_ESTIMATE",
    "SPEED_ERROR_PER_ESTIMATE_BDF2",
    "SPEED_ERROR_PER_TOLERANCE",
    "SPEED_ERROR_PER_TOLERANCE_BDF2",
    "TIME_SHARE",
    "StepOutcome",
    "TimeControl",
    "TimeController",
    "speed_error",
    "time_controller",
    "tolerance_for",
]

logger = logging.getLogger(__name__)

_SAFETY = 0.8
_GROW = 2.0
_SHRINK = 0.2


@dataclass(frozen=True)
class TimeControl:
    """Settings of the error-controlled step.

    Attributes
    ----------
    tolerance
        Allowed relative error of each step's increment, in (0, 0.5].
    dt_max
        Largest step [s] (the scene's ``dt``).
    dt_min
        Smallest step [s]; below it a step is accepted even when it misses the tolerance.
    first_fraction
        The first step is tried at ``first_fraction * dt_max`` (estimated by doubling).
    relax_first
        ``> 0``: the very first step is one uncontrolled backward-Euler step of
        ``relax_first * dt_max`` (the relaxation of an imposed initial state, whose stiff
        modes BE damps; :func:`time_controller`); ``0``: every step is controlled.
    integrator
        One of :data:`INTEGRATORS`: ``"backward_euler"`` (every step) or ``"bdf2"``
        (:mod:`continuum.bdf2`; backward Euler where there is no history).
    """

    tolerance: float
    dt_max: float
    dt_min: float
    first_fraction: float = 1.0 / 16.0
    relax_first: float = 0.0
    integrator: str = "backward_euler"

    def __post_init__(self) -> None:
        if not 0.0 < self.tolerance <= 0.5:
            raise ValueError(f"solver.accuracy: must be in (0, 0.5], got {self.tolerance}")
        if not 0.0 < self.dt_min <= self.dt_max:
            raise ValueError(f"time control: need 0 < dt_min <= dt_max, got {self.dt_min}, "
                             f"{self.dt_max}")
        if not 0.0 < self.first_fraction <= 1.0:
            raise ValueError(f"time control: first_fraction in (0, 1], got {self.first_fraction}")
        if not 0.0 <= self.relax_first <= 1.0:
            raise ValueError(f"time control: relax_first in [0, 1], got {self.relax_first}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"solver.integrator: one of {', '.join(INTEGRATORS)}, got "
                             f"{self.integrator!r}")


@dataclass(frozen=True)
class StepOutcome:
    """One accepted step of the controller."""

    dt: float  #: the accepted step [s]
    record: NewtonRecord  #: Newton's record of the accepted attempt
    dissipated: float  #: energy dissipated over the step [J per thickness]
    error: float  #: the estimate e of the accepted step (nan for the first)
    rejected: int  #: attempts rejected by the estimate before this one
    failed: int  #: attempts whose Newton failed (after the stepper's own cut-backs)
    met: bool  #: whether the accepted step meets the tolerance


def _merge(*recs: NewtonRecord) -> NewtonRecord:
    """One record of several Newton solves (counts and times added)."""
    out = NewtonRecord()
    summed = [f.name for f in fields(NewtonRecord)
              if f.name not in ("residual", "min_dt", "history")]  # counts and times
    for r in recs:
        for name in summed:
            setattr(out, name, getattr(out, name) + getattr(r, name))
        out.min_dt = min(out.min_dt, r.min_dt)
        out.residual = r.residual
    return out


def _norm(g: NDArray, area: NDArray) -> float:
    return float(np.sqrt(np.dot(area, np.sum(g * g, axis=0))))


REST_INCREMENT = 1e-6  # an increment below this fraction of the strain scale is "at rest"


def _floor(area: NDArray, eps_ref: float) -> float:
    """The increment below which the relative error is measured against a fixed scale.

    A structure at rest (every front arrived or pinned) still relaxes by increments of
    1e-11 to 1e-9 of its strain field per step, whose *relative* error stays near 5 %
    at any dt: the OR gate, after its output switched, held the step at ``dt_min`` for
    12 steps, and a strip that has closed took 335 steps of ~1.3e-5 s after its front
    left (``docs/continuum_adapt.md``). The scale is the problem's strain, the open well
    ``eps_ref`` over the whole area (the field itself tends to 0 as a strip closes). A
    front's increment is far larger (the shipped strip's: median 1.2e-2, smallest 9e-4
    of the field per accepted step), so measuring increments below
    :data:`REST_INCREMENT` of that scale against it changes no moving front.
    """
    return max(1e-12, REST_INCREMENT * eps_ref) * math.sqrt(float(area.sum()))


class TimeController:
    """Wraps a :class:`~continuum.solve.Stepper` and chooses each step by the estimate.

    Parameters
    ----------
    stepper
        The structure's stepper (overdamped or Newmark; backward Euler's estimate is used
        for both; BDF2, ``control.integrator``, is overdamped only).
    control
        Tolerance, step bounds and integrator.
    """

    def __init__(self, stepper: Stepper, control: TimeControl) -> None:
        self.stepper = stepper
        self.control = control
        self.dt_next = control.first_fraction * control.dt_max
        self.x_old: NDArray | None = None  # x_{n-1}
        self.dt_old = 0.0
        self.v_now: NDArray | None = None  # the slope at x_n (BDF2's predictor)
        self._order = ORDER[control.integrator]
        if self._order > 1 and stepper.dynamic:
            raise ValueError("solver.integrator = 'bdf2' needs an overdamped structure "
                             "(rho = 0)")
        self._node_area: NDArray | None = None
        self._relax = control.relax_first > 0.0  # an uncontrolled step is pending
        self._relax_dt = control.relax_first * control.dt_max
        self._relaxed = False  # the last step was uncontrolled
        eps_open = np.asarray(stepper.props.eps_open, dtype=float)
        self._eps_ref = float(np.max(np.abs(eps_open))) if eps_open.size else 1.0

    def rebind(self, stepper: Stepper, x_old: NDArray | None, relax: bool = False) -> None:
        """Continue on a new stepper (a new mesh) with the transferred ``x_{n-1}``.

        ``relax``: the next step is one uncontrolled step of the size the controller chose
        last (then a restart by doubling). A transfer leaves a small stiff transient (the
        interpolation's element-level strain errors, rate up to ``H / beta``) that the
        estimate would measure instead of the front's motion: restarting on it cut the
        step to 1/3 for 3-10 steps after every remesh, and to ``1e-7`` s twice in a strip
        run (``docs/continuum_adapt.md``). Backward Euler damps it in one step, whose
        error in the front's motion is that of any step of that size. Never two in a row:
        after an uncontrolled step the next one restarts by doubling, so a run that remeshes
        after every step is still estimated (and its steps cut to the tolerance).
        """
        self.stepper = stepper
        self.x_old, self.v_now = x_old, None
        if relax and not self._relaxed:
            self._relax, self._relax_dt = True, self.dt_next

    def _observed(self, x: NDArray) -> tuple[NDArray, NDArray]:
        """The field the estimate measures and its weights: ``(k, n)`` values, ``(n,)``.

        Without a length: the element strains, area-weighted. With one: the nodal ``phi``
        with the lumped nodal areas. ``phi`` is the smooth field that carries the front;
        the element strains also carry the stiff modes of the coupling (rate
        ``H / beta``, ``H = kappa max |Psi''|``) that a remesh excites at a tiny amplitude
        and backward Euler damps correctly, but whose *relative* increment error would
        hold the step at ``~ beta / H`` (measured in ``docs/continuum_adapt.md``).
        """
        st = self.stepper
        n_u = 2 * st.mesh.n_nodes
        if st.grad is None:
            return st.mesh.strain(x[:n_u]), st.mesh.area
        if self._node_area is None or self._node_area.size != st.mesh.n_nodes:
            self._node_area = np.bincount(st.mesh.t.reshape(-1),
                                          np.repeat(st.mesh.area / 3.0, 3).reshape(-1, 3)
                                          .T.reshape(-1), minlength=st.mesh.n_nodes)
        return x[n_u:][None, :], self._node_area

    def estimate(self, x_old: NDArray, x_now: NDArray, x_new: NDArray, dt_old: float,
                 dt: float) -> float:
        """The relative increment error ``e`` of the step ``x_now -> x_new``."""
        (g0, w), (g1, _), (g2, _) = (self._observed(x) for x in (x_old, x_now, x_new))
        inc = g2 - g1
        tau = 0.5 * (inc - (dt / dt_old) * (g1 - g0))
        return _norm(tau, w) / max(_norm(inc, w), _floor(w, self._eps_ref))

    def estimate_bdf2(self, x_pred: NDArray, x_now: NDArray, x_new: NDArray,
                      omega: float) -> float:
        """Milne's estimate of the BDF2 step ``x_now -> x_new`` (:mod:`continuum.bdf2`)."""
        (gp, w), (g1, _), (g2, _) = (self._observed(x) for x in (x_pred, x_now, x_new))
        tau = bdf2.error_factor(omega) * (g2 - gp)
        return _norm(tau, w) / max(_norm(g2 - g1, w), _floor(w, self._eps_ref))

    def _factor(self, err: float) -> float:
        """The step's change for the estimate ``err``: ``clip(0.8 (tol/e)^(1/p), 0.2, 2)``."""
        if not math.isfinite(err) or err <= 0.0:
            return _GROW
        return min(_GROW, max(_SHRINK, _SAFETY * (self.control.tolerance / err)
                              ** (1.0 / self._order)))

    def _halves(self, saved: tuple, dt: float) -> tuple[float, NDArray] | None:
        """Redo the step just taken as two halves; ``(e, midpoint x)``, ``None`` on failure.

        Backward Euler's error is ``C dt^2`` per step, so the full step and the two halves
        differ by ``C dt^2 / 2``, the halves' own error: ``e`` is that difference relative
        to the increment, the same measure as the embedded estimate.
        """
        st = self.stepper
        x_full = st.x
        st.x, st.v, st.a, st.g, st.u_prev, st.dt_prev = saved
        try:
            rec1, d1 = st.step(0.5 * dt)
            x_mid = st.x
            rec2, d2 = st.step(0.5 * dt)
        except StepFailure:
            st.x, st.v, st.a, st.g, st.u_prev, st.dt_prev = saved
            return None
        self._half_record = (rec1, rec2, d1 + d2)
        (g0, w), (gf, _), (g2, _) = (self._observed(x) for x in (saved[0], x_full, st.x))
        return _norm(gf - g2, w) / max(_norm(g2 - g0, w), _floor(w, self._eps_ref)), x_mid

    def _relax_step(self, t_left: float) -> StepOutcome:
        """An uncontrolled step (the first, ``relax_first``, or after a remesh, :meth:`rebind`).

        The next step restarts by doubling.

        An imposed initial state (a closed/open jump) relaxes through modes up to the
        length term's ``H / beta`` (``docs/continuum_adapt.md``): resolving them costs
        hundreds of steps at ``dt ~ beta / H`` at small tolerances and changes nothing
        the run reports (the velocity fit leaves out the front's formation). Backward
        Euler is L-stable: one step of ``relax_first * dt_max`` damps them, and the
        controller takes over from its end.
        """
        dt = min(self._relax_dt, t_left)
        rec, diss = self.stepper.step(dt)
        self.x_old, self.v_now, self.dt_next, self._relaxed = None, None, dt, True
        return StepOutcome(dt=dt, record=rec, dissipated=diss, error=float("nan"), rejected=0,
                           failed=0, met=True)

    def step(self, t_left: float) -> StepOutcome:
        """Take one accepted step of at most ``t_left`` seconds.

        Raises
        ------
        StepFailure
            When Newton fails even at ``dt_min``; the state is unchanged.
        """
        st, c = self.stepper, self.control
        if self._relax:
            self._relax = False
            return self._relax_step(t_left)
        self._relaxed = False
        rejected = failed = 0
        dt = min(self.dt_next, c.dt_max)
        while True:
            last = t_left <= dt * (1.0 + 1e-9)
            dt_try = t_left if last else dt
            saved = (st.x, st.v, st.a, st.g, st.u_prev, st.dt_prev)
            ref = None
            if self._order > 1 and self.x_old is not None:
                if self.v_now is None:  # a transferred history: the chord's slope
                    self.v_now = (st.x - self.x_old) / self.dt_old
                ref, x_hat = bdf2.reference(st, self.x_old, st.x, self.v_now, self.dt_old,
                                            dt_try)
            try:
                rec, diss = st.step(dt_try, ref)
            except StepFailure:
                if dt_try <= c.dt_min * (1.0 + 1e-9):
                    raise
                failed += 1
                dt = max(c.dt_min, 0.25 * dt_try)
                continue
            if self.x_old is None:  # no history: step doubling, the halves are kept
                half = self._halves(saved, dt_try)
                if half is None:
                    failed += 1
                    dt = max(c.dt_min, 0.25 * dt_try)
                    continue
                err, x_mid = half
                met = err <= c.tolerance
                if met or dt_try <= c.dt_min * (1.0 + 1e-9):
                    self.x_old, self.dt_old = x_mid, 0.5 * dt_try
                    self.v_now = bdf2.slope(st.x, x_mid, 0.5 * dt_try)
                    rec1, rec2, diss = self._half_record
                    rec = _merge(rec, rec1, rec2)
                    break
                st.x, st.v, st.a, st.g, st.u_prev, st.dt_prev = saved
                rejected += 1
                dt = max(c.dt_min, dt_try * max(_SHRINK, _SAFETY * c.tolerance / err))
                continue
            elif ref is not None:
                err = self.estimate_bdf2(ref.guess, saved[0], st.x, dt_try / self.dt_old)
                met = err <= c.tolerance
            else:
                err = self.estimate(self.x_old, saved[0], st.x, self.dt_old, dt_try)
                met = err <= c.tolerance
            if not met and dt_try > c.dt_min * (1.0 + 1e-9):
                st.x, st.v, st.a, st.g, st.u_prev, st.dt_prev = saved
                rejected += 1
                dt = max(c.dt_min, dt_try * self._factor(err))
                logger.debug("step %.3e s rejected (e = %.3g > %.3g)", dt_try, err, c.tolerance)
                continue
            if ref is not None and rec.cutbacks == 0 and rec.min_dt >= dt_try * (1 - 1e-12):
                self.v_now = bdf2.slope(st.x, x_hat, ref.dt)
            else:  # backward Euler (no history, or Newton's halves): the chord's slope
                self.v_now = bdf2.slope(st.x, saved[0], dt_try)
            self.x_old, self.dt_old = saved[0], dt_try
            break
        factor = self._factor(err)
        # a shortened last step says nothing about the size the error allows
        base = dt if last else dt_try
        self.dt_next = min(c.dt_max, max(c.dt_min, base * factor))
        return StepOutcome(dt=dt_try, record=rec, dissipated=diss, error=err,
                           rejected=rejected, failed=failed, met=met)


DT_MIN_FRACTION = 1e-4  # dt_min = DT_MIN_FRACTION * the scene's dt
TIME_SHARE = 1.0 / 3.0  # the share of [solver] accuracy given to the time step
# front-speed error of backward Euler per unit tolerance, measured with this controller
# (docs/continuum_adapt.md): exact Nagumo front 0.28-0.35 (tol 0.03-0.1), the 1 m strip
# 0.33 (tol 0.05 -> 0.025, extrapolated in tol); the homogeneous relaxation <= 1/3
SPEED_ERROR_PER_TOLERANCE = 0.35
# the same against the median per-step estimate e (the controller keeps e ~ 0.8 tol):
# Nagumo 0.36-0.43, strip 0.41
SPEED_ERROR_PER_ESTIMATE = 0.43
# the same two numbers of BDF2 (Milne's estimate), measured on the 3 m lattice strip
# against its dt -> 0 front speed (docs/continuum_adapt.md): -0.13 / -0.51 / -0.87 / -1.07 %
# at tol 0.017 / 0.05 / 0.1 / 0.15, i.e. 0.07-0.10 per tolerance and 0.11-0.17 per median
# estimate (BDF2's speed error is negative, backward Euler's positive)
SPEED_ERROR_PER_TOLERANCE_BDF2 = 0.10
SPEED_ERROR_PER_ESTIMATE_BDF2 = 0.17
_PER_TOLERANCE = {"backward_euler": SPEED_ERROR_PER_TOLERANCE,
                  "bdf2": SPEED_ERROR_PER_TOLERANCE_BDF2}
_PER_ESTIMATE = {"backward_euler": SPEED_ERROR_PER_ESTIMATE,
                 "bdf2": SPEED_ERROR_PER_ESTIMATE_BDF2}
RELAX_FIRST = 1.0 / 16.0  # the uncontrolled first step, as a fraction of the scene's dt


def tolerance_for(accuracy: float, integrator: str = "backward_euler") -> float:
    """The per-step tolerance that keeps the front-speed time error to ``TIME_SHARE`` of it."""
    return min(0.5, TIME_SHARE * accuracy / _PER_TOLERANCE[integrator])


def speed_error(error_median: float | None, integrator: str = "backward_euler"
                ) -> float | None:
    """Front-speed time error [relative] of a run whose median step estimate is given."""
    return None if error_median is None else _PER_ESTIMATE[integrator] * error_median


def time_controller(stepper: Stepper, dt: float, accuracy: float | None,
                    relax_first: float = 0.0, integrator: str = "backward_euler"
                    ) -> TimeController | None:
    """The scene's controller: ``None`` (fixed ``dt``) unless ``[solver] accuracy`` is set.

    The tolerance is :func:`tolerance_for` the accuracy and the integrator;
    ``relax_first``, ``integrator``: see :class:`TimeControl` (scene runs pass
    :data:`RELAX_FIRST`).
    """
    if accuracy is None:
        return None
    return TimeController(stepper, TimeControl(tolerance=tolerance_for(accuracy, integrator),
                                               dt_max=dt, dt_min=DT_MIN_FRACTION * dt,
                                               relax_first=relax_first,
                                               integrator=integrator))
