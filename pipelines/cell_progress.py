"""Progress of a cell FEA's strain path on the log: the strain reached of its target, an ETA.

A cell's path (:func:`cellfea.solver.solve.solve_cell`) runs forward from the closed state
``eps = 0`` to ``eps_max`` (branch 0), then, with ``backward``, back to
``eps_min_backward`` (branch 1) and, with ``reload``, forward again to ``eps_max``
(branch 2). Its length in strain is the sum of the sweeps' spans; the path has travelled
the spans of the sweeps before the current one plus the current one's distance from its
start. :class:`PathProgress` reads each converged step as ``cellfea.solver.path`` logs it (the
step's branch and strain: the path's only per-step channel besides its ``on_point``
callback, which :func:`cellfea.job.run_cell` keeps for its own states) and logs, every
``every_s`` seconds, one line::

    cell c010: eps 0.212 of 0.35 (forward sweep), 31 % of the path, 62 s so far,
    about 140 s left at the mean rate so far (at most: the backward sweep may stop early)

The estimate of the time left extrapolates the mean rate (strain per second) of the path
so far over the strain still to go. It is rough: the increments shrink where the cell
snaps, and an elastoplastic (acetal) cell's steps cost more once it yields. With
``stop_past_crossing`` the backward sweep ends two points past its crossing with the
forward branch, before ``eps_min_backward``: the estimate is then an upper bound, and
the line says so.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["PathProgress", "path_progress"]

logger = logging.getLogger(__name__)

#: the logger whose step records :class:`PathProgress` reads, and the function that logs
#: one record per converged step with ``(step, branch, eps, ...)`` as its arguments
PATH_LOGGER, STEP_RECORD = "cellfea.solver.path", "_log_step"
SWEEP_NAMES = ("forward sweep", "backward sweep", "reload sweep")


class PathProgress(logging.Handler):
    """A handler on ``cellfea.solver.path`` that logs the path's progress (module docstring).

    Parameters
    ----------
    sweep
        The job's :class:`cellfea.job.SweepSpec` (``eps_max``, ``backward``,
        ``eps_min_backward``, ``stop_past_crossing``, ``reload``).
    name
        The cell's name in the line (``"cell"`` by default).
    every_s
        Seconds between two lines (the first after ``every_s`` seconds of solving).
    clock
        Seconds, monotonic (``time.monotonic``; a test passes its own).
    """

    def __init__(self, sweep: Any, name: str = "cell", every_s: float = 30.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(level=logging.INFO)
        if not every_s > 0:
            raise ValueError(f"every_s: must be > 0, got {every_s!r}")
        self.name, self.every_s, self.clock = name, float(every_s), clock
        self.eps_max = float(sweep.eps_max)
        self.eps_min = float(sweep.eps_min_backward)
        span = self.eps_max - self.eps_min
        self.starts = [0.0, self.eps_max, self.eps_max + span]  # path length at each start
        self.total = self.eps_max + (span if sweep.backward else 0.0) + (
            span if sweep.backward and sweep.reload else 0.0)
        self.may_stop_early = bool(sweep.backward and sweep.stop_past_crossing)
        self.t0: float | None = None
        self.last = 0.0
        self.lines: list[str] = []  #: the lines logged

    def travelled(self, branch: int, eps: float) -> float:
        """Path length [strain] from ``eps = 0`` to ``eps`` on sweep ``branch``."""
        b = min(max(int(branch), 0), 2)
        start = self.starts[b]
        return start + (eps if b == 0 else self.eps_max - eps if b == 1 else eps - self.eps_min)

    def update(self, branch: int, eps: float) -> str | None:
        """Take one converged step; returns the line when one is due (and logs it)."""
        now = self.clock()
        if self.t0 is None:  # the first step: the solve's start (meshing excluded)
            self.t0 = self.last = now
            return None
        if now - self.last < self.every_s:
            return None
        self.last = now
        done = min(max(self.travelled(branch, eps), 0.0), self.total)
        elapsed = now - self.t0
        target = self.eps_min if branch == 1 else self.eps_max
        sweep = SWEEP_NAMES[min(max(int(branch), 0), 2)]
        line = (f"{self.name}: eps {eps:.4g} of {target:.4g} ({sweep}), "
                f"{100.0 * done / self.total:.0f} % of the path, {elapsed:.0f} s so far")
        if done > 0.0:
            left = elapsed * (self.total - done) / done
            line += f", about {left:.0f} s left at the mean rate so far"
            if self.may_stop_early and branch < 2:
                line += " (at most: the backward sweep may stop early)"
        self.lines.append(line)
        logger.info("%s", line)
        return line

    def emit(self, record: logging.LogRecord) -> None:
        """Read a converged step's ``(step, branch, eps, ...)`` from its log record."""
        args = record.args
        if record.funcName != STEP_RECORD or not isinstance(args, tuple) or len(args) < 3:
            return
        try:
            branch, eps = int(args[1]), float(args[2])
        except (TypeError, ValueError):
            return
        self.update(branch, eps)


@contextmanager
def path_progress(sweep: Any, name: str = "cell", every_s: float = 30.0
                  ) -> Iterator[PathProgress]:
    """While inside, the cell path's progress is logged (:class:`PathProgress`)."""
    handler = PathProgress(sweep, name, every_s)
    path_log = logging.getLogger(PATH_LOGGER)
    path_log.addHandler(handler)
    try:
        yield handler
    finally:
        path_log.removeHandler(handler)
