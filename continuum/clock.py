"""The run's clock: which step a scene run takes next and what it knows of the time error.

Two clocks share one protocol, :class:`Clock`. :class:`FixedClock` steps ``time.dt``
until ``t_end`` (or ``max_steps``); :class:`ControlledClock` (``[solver] accuracy``) lets
:class:`continuum.timestep.TimeController` choose each step, with ``time.dt`` the largest.
Both take ``[solver] integrator``: backward Euler, or BDF2 (:mod:`continuum.bdf2`) from the
second step on.

The error control cannot be skipped unnoticed. The controlled run's first step is an
uncontrolled step of ``dt / 16`` (:data:`continuum.timestep.RELAX_FIRST`); when the first
step the estimate chose is more than :data:`COARSE_FIRST_STEP` times shorter, or no step
was ever chosen by the estimate, ``time.dt`` was too coarse for the control and the clock
raises :class:`CoarseTimeStep` (or :meth:`ControlledClock.retry` returns it) with a
reduced ``time.dt``; :func:`continuum.simulate.simulate` reruns with it and notes it.
A run whose steps were none chosen by the estimate (uncontrolled, accepted at
``dt_min``, or cut into sub-steps by Newton) carries a coded note
(:meth:`ControlledClock.notes`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from continuum import bdf2
from continuum.adapt import settle_initial
from continuum.history import Note, NoteCode
from continuum.scene import Scene, SceneError
from continuum.solve import NewtonRecord, Stepper
from continuum.timestep import RELAX_FIRST, TimeController, time_controller

__all__ = [
    "COARSE_FIRST_STEP",
    "Clock",
    "CoarseTimeStep",
    "ControlledClock",
    "FixedClock",
    "Tick",
    "clock_for",
]

logger = logging.getLogger(__name__)


# the uncontrolled first step may be this many times the first step the estimate chooses:
# its error in the front's formation is about that many tolerances (the shipped scenes at
# their dt: 0.9 to 3.8; the adaptive strip at 100 x its dt: 52)
COARSE_FIRST_STEP = 8.0
FIRST_CHECK_STEPS = 8  # the first chosen step is compared only within this many steps
DT_REDUCTIONS = 3  # at most this many reruns with a reduced time.dt


class CoarseTimeStep(Exception):
    """``time.dt`` is too coarse for the error control; rerun with ``dt`` [s]."""

    def __init__(self, dt_given: float, dt: float, why: str) -> None:
        self.dt_given, self.dt = dt_given, dt
        self.message = (f"time.dt = {dt_given:.3g} s is too coarse for the error control: "
                        f"{why}; the run restarted with time.dt = {dt:.3g} s")
        super().__init__(self.message)

    def note(self) -> Note:
        """The note the rerun carries."""
        return Note(NoteCode.TIME_DT_REDUCED, self.message,
                    {"dt_given": self.dt_given, "dt_used": self.dt})


@dataclass(frozen=True)
class Tick:
    """One accepted step."""

    t: float  #: time at the end of the step [s]
    dt: float  #: the step [s]
    record: NewtonRecord  #: Newton's record of the step
    dissipated: float  #: energy dissipated over the step [J per thickness]


class Clock(Protocol):
    """What the run loop asks of a clock."""

    n_steps: int  #: the most steps the run takes
    capped: bool  #: whether taking all ``n_steps`` stops the run before ``t_end``
    variable: bool  #: whether steps differ in size (stall windows are then spans of time)
    x_prev: NDArray | None  #: the state before the last step, when the clock keeps it

    def done(self) -> bool:
        """Whether ``t_end`` is reached."""
        ...

    def step(self, n: int) -> Tick:
        """Take step ``n`` (from 1); raises :class:`~continuum.solve.StepFailure`."""
        ...

    def failed_at(self, n: int) -> float:
        """The time [s] step ``n`` was to reach, when it failed."""
        ...

    def rebind(self, stepper: Stepper) -> None:
        """Go on with ``stepper`` (a new mesh)."""
        ...

    def report(self) -> dict[str, Any] | None:
        """``solver.time_control`` of the summary (``None``: no error control)."""
        ...

    def missed(self) -> str | None:
        """What the run's status must say about a missed tolerance, else ``None``."""
        ...

    def notes(self) -> list[Note]:
        """What the run's notes must say about the time error."""
        ...

    def retry(self) -> CoarseTimeStep | None:
        """A rerun with a finer ``time.dt`` that the finished run calls for, else ``None``."""
        ...


class FixedClock:
    """Steps of ``time.dt``: step ``n`` ends at ``n dt``.

    ``integrator``: ``"backward_euler"``, or ``"bdf2"`` (constant-step BDF2 from the
    second step on, and after every :meth:`rebind`; :mod:`continuum.bdf2`).
    """

    variable = False
    x_prev = None

    def __init__(self, stepper: Stepper, dt: float, t_end: float, max_steps: int,
                 integrator: str = "backward_euler") -> None:
        if integrator not in bdf2.INTEGRATORS:
            raise ValueError(f"solver.integrator: one of {', '.join(bdf2.INTEGRATORS)}, got "
                             f"{integrator!r}")
        if integrator == "bdf2" and stepper.dynamic:
            raise ValueError("solver.integrator = 'bdf2' needs an overdamped structure "
                             "(rho = 0)")
        self.stepper, self.dt = stepper, dt
        n_end = math.ceil(t_end / dt - 1e-9)
        self.n_steps = min(max_steps, n_end)
        self.capped = self.n_steps < n_end
        self._multistep = integrator == "bdf2"
        self._x_old: NDArray | None = None  # x_{n-1} and the slope at x_n, for BDF2
        self._v_now: NDArray | None = None

    def done(self) -> bool:
        """Never before the loop's last step (``n_steps`` reaches ``t_end``)."""
        return False

    def step(self, n: int) -> Tick:
        """Step ``n``: ``(n - 1) dt -> n dt``."""
        st, dt = self.stepper, self.dt
        if not self._multistep:
            rec, diss = st.step(dt)
            return Tick(t=n * dt, dt=dt, record=rec, dissipated=diss)
        x_now, ref = st.x, None
        if self._x_old is not None and self._v_now is not None:
            ref, x_hat = bdf2.reference(st, self._x_old, x_now, self._v_now, dt, dt)
        rec, diss = st.step(dt, ref)
        if ref is not None and rec.cutbacks == 0 and rec.min_dt >= dt * (1.0 - 1e-12):
            self._v_now = bdf2.slope(st.x, x_hat, ref.dt)
        else:  # backward Euler (the first step, Newton's halves): the chord's slope
            self._v_now = bdf2.slope(st.x, x_now, dt)
        self._x_old = x_now
        return Tick(t=n * dt, dt=dt, record=rec, dissipated=diss)

    def failed_at(self, n: int) -> float:
        """``n dt``."""
        return n * self.dt

    def rebind(self, stepper: Stepper) -> None:
        """Go on with ``stepper`` (BDF2 restarts with a backward-Euler step)."""
        self.stepper = stepper
        self._x_old = self._v_now = None

    def report(self) -> dict[str, Any] | None:
        """``None``: no error control."""
        return None

    def missed(self) -> str | None:
        """``None``: no tolerance."""
        return None

    def notes(self) -> list[Note]:
        """None: a fixed step states no time error."""
        return []

    def retry(self) -> CoarseTimeStep | None:
        """``None``: a fixed step is the user's choice."""
        return None


class ControlledClock:
    """Error-controlled steps (:class:`continuum.timestep.TimeController`) up to ``t_end``."""

    variable = True
    capped = True  # n_steps is max_steps: taking them all stops short of t_end

    def __init__(self, controller: TimeController, t_end: float, max_steps: int,
                 check: bool = True) -> None:
        self.controller, self.t_end, self.n_steps = controller, t_end, max_steps
        self.check = check  # raise CoarseTimeStep on a too coarse time.dt
        self.t = 0.0
        self.rejected = self.failed = self.not_met = 0
        self.errors: list[float] = []
        self.chosen = 0  # steps estimated, within the tolerance, not cut by Newton
        self.first_dt: float | None = None  # the uncontrolled first step [s]

    @property
    def x_prev(self) -> NDArray | None:
        """The controller's ``x_{n-1}``."""
        return self.controller.x_old

    def done(self) -> bool:
        """Whether ``t_end`` is reached (to a relative ``1e-12``)."""
        return self.t >= self.t_end * (1.0 - 1e-12)

    def step(self, n: int) -> Tick:
        """The controller's next accepted step, at most to ``t_end``."""
        oc = self.controller.step(self.t_end - self.t)
        self.t += oc.dt
        self.rejected += oc.rejected
        self.failed += oc.failed
        self.not_met += int(not oc.met)
        self.errors.append(oc.error)
        if n == 1 and not math.isfinite(oc.error):
            self.first_dt = oc.dt
        cut = oc.record.min_dt < oc.dt * (1.0 - 1e-12)
        if math.isfinite(oc.error) and oc.met and not cut:
            self.chosen += 1
            if self.chosen == 1 and n <= FIRST_CHECK_STEPS and not self.done():
                self._check_first(oc.dt)
        return Tick(t=self.t, dt=oc.dt, record=oc.record, dissipated=oc.dissipated)

    def _check_first(self, dt_chosen: float) -> None:
        """Raise :class:`CoarseTimeStep` when the first step was too long for the estimate."""
        c = self.controller.control
        if not self.check or self.first_dt is None:
            return
        ratio = self.first_dt / dt_chosen
        if ratio > COARSE_FIRST_STEP:
            raise CoarseTimeStep(c.dt_max, dt_chosen / c.relax_first,
                                 f"its uncontrolled first step ({self.first_dt:.3g} s) is "
                                 f"{ratio:.3g} times the first step the estimate chose "
                                 f"({dt_chosen:.3g} s, allowed {COARSE_FIRST_STEP:g} times)")

    def failed_at(self, n: int) -> float:
        """The time the controller's next step would have reached."""
        return self.t + self.controller.dt_next

    def rebind(self, stepper: Stepper) -> None:
        """Go on with ``stepper``: one uncontrolled step, then a restart by doubling."""
        self.controller.rebind(stepper, None, relax=True)

    def _estimates(self) -> NDArray:
        err = np.asarray(self.errors, dtype=float)
        return err[np.isfinite(err)]

    def report(self) -> dict[str, Any] | None:
        """Tolerance, step bounds, rejections and the largest and median estimates."""
        fin, c = self._estimates(), self.controller.control
        return {
            "tolerance": c.tolerance, "dt_max": c.dt_max, "dt_min": c.dt_min,
            "relax_first": c.relax_first * c.dt_max,
            "integrator": c.integrator, "rejected": self.rejected, "failed": self.failed,
            "not_met": self.not_met,
            "error_max": float(fin.max()) if fin.size else None,
            "error_median": float(np.median(fin)) if fin.size else None,
        }

    def missed(self) -> str | None:
        """Steps accepted at ``dt_min`` that miss the tolerance, in words."""
        if not self.not_met:
            return None
        c, e_max = self.controller.control, float(self._estimates().max())
        return (f"{self.not_met} steps at dt_min = {c.dt_min:.3g} s missed the time "
                f"tolerance {c.tolerance:g} (largest estimate {e_max:.3g})")

    def notes(self) -> list[Note]:
        """A run none of whose steps the estimate chose: unestimated, or all forced."""
        n, n_est = len(self.errors), int(self._estimates().size)
        if n == 0 or self.chosen:
            return []
        if n_est == 0:
            return [Note(NoteCode.TIME_ERROR_UNESTIMATED, f"the time error was never "
                         f"estimated: all {n} steps were uncontrolled (time.dt = "
                         f"{self.controller.control.dt_max:.3g} s); front.velocity's time "
                         "error is unknown", {"steps": n})]
        return [Note(NoteCode.TIME_STEPS_FORCED, f"no step of {n} was chosen by the time "
                     f"error: {n - n_est} uncontrolled, {self.not_met} at dt_min missing the "
                     "tolerance, the rest cut into sub-steps by Newton; front.velocity's time "
                     "error is not controlled", {"steps": n, "estimated": n_est,
                                                 "not_met": self.not_met})]

    def retry(self) -> CoarseTimeStep | None:
        """A run that was its uncontrolled first step (no step estimated): ``dt / 16``."""
        if not self.check or self.first_dt is None or self._estimates().size:
            return None
        c = self.controller.control
        return CoarseTimeStep(c.dt_max, c.dt_max * c.relax_first,
                              f"its uncontrolled first step ({self.first_dt:.3g} s) left no "
                              "step to estimate")


def clock_for(scene: Scene, stepper: Stepper, check: bool = True) -> Clock:
    """The scene's clock: controlled with ``[solver] accuracy``, else fixed.

    The controlled clock starts from the initial state settled by
    :func:`continuum.adapt.settle_initial` (no stiff initial transient to resolve);
    ``check``: it raises :class:`CoarseTimeStep` on a too coarse ``time.dt``.
    """
    tm, integrator = scene.time, scene.solver.integrator
    if integrator == "bdf2" and stepper.dynamic:
        raise SceneError("solver.integrator = 'bdf2': the overdamped structures only "
                         "(material.rho = 0); use 'backward_euler' with a mass")
    if scene.solver.accuracy is None:
        return FixedClock(stepper, tm.dt, tm.t_end, tm.max_steps, integrator)
    settle_initial(stepper)
    controller = time_controller(stepper, tm.dt, scene.solver.accuracy, RELAX_FIRST,
                                 integrator)
    assert controller is not None
    return ControlledClock(controller, tm.t_end, tm.max_steps, check)
