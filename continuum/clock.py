"""The run's clock: which step a scene run takes next and what it knows of the time error.

Two clocks share one protocol, :class:`Clock`. :class:`FixedClock` steps ``time.dt``
until ``t_end`` (or ``max_steps``); :class:`ControlledClock` (``[solver] accuracy``) lets
:class:`continuum.timestep.TimeController` choose each step, with ``time.dt`` the largest.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from continuum.adapt import settle_initial
from continuum.scene import Scene
from continuum.solve import NewtonRecord, Stepper
from continuum.timestep import RELAX_FIRST, TimeController, time_controller

__all__ = ["Clock", "ControlledClock", "FixedClock", "Tick", "clock_for"]

logger = logging.getLogger(__name__)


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


class FixedClock:
    """Steps of ``time.dt``: step ``n`` ends at ``n dt``."""

    variable = False
    x_prev = None

    def __init__(self, stepper: Stepper, dt: float, t_end: float, max_steps: int) -> None:
        self.stepper, self.dt = stepper, dt
        n_end = math.ceil(t_end / dt - 1e-9)
        self.n_steps = min(max_steps, n_end)
        self.capped = self.n_steps < n_end

    def done(self) -> bool:
        """Never before the loop's last step (``n_steps`` reaches ``t_end``)."""
        return False

    def step(self, n: int) -> Tick:
        """Step ``n``: ``(n - 1) dt -> n dt``."""
        rec, diss = self.stepper.step(self.dt)
        return Tick(t=n * self.dt, dt=self.dt, record=rec, dissipated=diss)

    def failed_at(self, n: int) -> float:
        """``n dt``."""
        return n * self.dt

    def rebind(self, stepper: Stepper) -> None:
        """Go on with ``stepper``."""
        self.stepper = stepper

    def report(self) -> dict[str, Any] | None:
        """``None``: no error control."""
        return None

    def missed(self) -> str | None:
        """``None``: no tolerance."""
        return None


class ControlledClock:
    """Error-controlled steps (:class:`continuum.timestep.TimeController`) up to ``t_end``."""

    variable = True
    capped = True  # n_steps is max_steps: taking them all stops short of t_end

    def __init__(self, controller: TimeController, t_end: float, max_steps: int) -> None:
        self.controller, self.t_end, self.n_steps = controller, t_end, max_steps
        self.t = 0.0
        self.rejected = self.failed = self.not_met = 0
        self.errors: list[float] = []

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
        return Tick(t=self.t, dt=oc.dt, record=oc.record, dissipated=oc.dissipated)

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
            "rejected": self.rejected, "failed": self.failed, "not_met": self.not_met,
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


def clock_for(scene: Scene, stepper: Stepper) -> Clock:
    """The scene's clock: controlled with ``[solver] accuracy``, else fixed.

    The controlled clock starts from the initial state settled by
    :func:`continuum.adapt.settle_initial` (no stiff initial transient to resolve).
    """
    tm = scene.time
    if scene.solver.accuracy is None:
        return FixedClock(stepper, tm.dt, tm.t_end, tm.max_steps)
    settle_initial(stepper)
    controller = time_controller(stepper, tm.dt, scene.solver.accuracy, RELAX_FIRST)
    assert controller is not None
    return ControlledClock(controller, tm.t_end, tm.max_steps)
