"""What a run records as it goes: the time series, the solver's counts, coded notes.

:class:`History` holds the series ``summary.json`` and ``history.npz`` report (times, front
position and width, the probe profile, stored, dissipated and kinetic energy);
:class:`SolverStats` the Newton counts and timings (``summary.json``'s ``solver`` and
``timings``); :class:`Note` a plain-language warning with a code a program can test;
:func:`deferred_interrupts` keeps a step's records whole when Ctrl-C or SIGTERM arrives
while they are written.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum.observables import FrontState, Probe, front_state
from continuum.solve import NewtonRecord, Stepper

__all__ = ["History", "Note", "NoteCode", "SolverStats", "deferred_interrupts"]


class NoteCode(StrEnum):
    """What a :class:`Note` is about."""

    SCENE = "scene"  #: a mesh-free check of the scene (continuum.preflight)
    REGION_EMPTY = "region_empty"  #: a region selects no element
    VELOCITY_UNFITTED = "velocity_unfitted"  #: too few steady front positions for a speed
    FRONT_MESH_DOMINATED = "front_mesh_dominated"  #: the front spans too few elements
    FRONT_FEW_CELLS = "front_few_cells"  #: on the lattice, the front spans few cells
    EQ5_MESH_LIMIT = "eq5_mesh_limit"  #: Eq. 5 on a mesh: how far the speed is from its limit
    STEPS_SUB_STEPPED = "steps_sub_stepped"  #: Newton cut steps into sub-steps
    TIME_ERROR_UNESTIMATED = "time_error_unestimated"  #: no step's time error was estimated
    TIME_STEPS_FORCED = "time_steps_forced"  #: no step was chosen by the time error alone
    TIME_DT_REDUCED = "time_dt_reduced"  #: time.dt was too coarse for the error control
    ENERGY_GAP = "energy_gap"  #: the energy-balance gap exceeds its expected size


@dataclass(frozen=True)
class Note:
    """A result a user should not take at face value, in words and as a code."""

    code: NoteCode
    message: str
    data: dict[str, Any] = field(default_factory=dict)  # the numbers the message quotes

    def to_dict(self) -> dict[str, Any]:
        """``summary.json``'s ``notes_coded`` entry: ``{"code", "message", **data}``."""
        return {"code": self.code.value, "message": self.message, **self.data}


@dataclass
class SolverStats:
    """Newton's counts and the time spent per stage, summed over a run's steps."""

    min_dt: float  #: smallest sub-step [s] (starts at the scene's dt)
    t_mesh: float = 0.0  #: wall time of meshing [s]
    newton_iterations: int = 0
    modified_iterations: int = 0  #: iterations with the positive-definite modification
    factorisations: int = 0
    backtracks: int = 0
    cutbacks: int = 0
    steps_cut: int = 0  #: steps Newton took in sub-steps
    t_assemble: float = 0.0
    t_factor: float = 0.0
    t_solve: float = 0.0
    t_energy: float = 0.0
    time_control: dict[str, Any] | None = None  #: the error-controlled clock's report
    adapt: dict[str, Any] | None = None  #: the remeshing's report

    def add(self, rec: NewtonRecord, dt: float) -> None:
        """Count one accepted step of size ``dt`` [s] whose Newton record is ``rec``."""
        self.newton_iterations += rec.iterations
        self.t_assemble += rec.t_assemble
        self.t_factor += rec.t_factor
        self.t_solve += rec.t_solve
        self.t_energy += rec.t_energy
        self.modified_iterations += rec.modified
        self.factorisations += rec.factorisations
        self.backtracks += rec.backtracks
        self.cutbacks += rec.cutbacks
        self.steps_cut += int(rec.min_dt < dt * (1 - 1e-12))
        self.min_dt = min(self.min_dt, rec.min_dt)

    def to_dict(self) -> dict[str, Any]:
        """``summary.json``'s ``solver``."""
        d: dict[str, Any] = {
            "modified_iterations": self.modified_iterations,
            "factorisations": self.factorisations, "backtracks": self.backtracks,
            "cutbacks": self.cutbacks, "steps_cut": self.steps_cut, "min_dt": self.min_dt}
        if self.time_control is not None:
            d["time_control"] = self.time_control
        if self.adapt is not None:
            d["adapt"] = self.adapt
        return d

    def timings(self) -> dict[str, float]:
        """``summary.json``'s ``timings`` [s]."""
        return {"mesh": self.t_mesh, "assemble": self.t_assemble, "factor": self.t_factor,
                "solve": self.t_solve, "energy": self.t_energy}


@dataclass
class History:
    """The series of a run, one entry per recorded state (``t = 0`` and every step)."""

    times: list[float] = field(default_factory=list)
    positions: list[float] = field(default_factory=list)  #: front position on the probe [m]
    widths: list[float] = field(default_factory=list)  #: front width [m]
    profiles: list[NDArray] = field(default_factory=list)  #: eps_vol along the probe
    stored: list[float] = field(default_factory=list)  #: [J per thickness]
    dissipated: list[float] = field(default_factory=list)  #: cumulative [J per thickness]
    kinetic: list[float] = field(default_factory=list)  #: [J per thickness]

    def record(self, t: float, stepper: Stepper, probe: Probe, eo_probe: NDArray,
               ev: NDArray, dissipated: float) -> FrontState:
        """Append the state at ``t``; ``dissipated``: over the step that reached it."""
        prof = probe.sample(ev)
        fs = front_state(probe.s, prof, eo_probe)
        self.times.append(t)
        self.positions.append(fs.position)
        self.widths.append(fs.width)
        self.profiles.append(prof)
        self.stored.append(stepper.stored_energy())
        self.dissipated.append((self.dissipated[-1] if self.dissipated else 0.0) + dissipated)
        self.kinetic.append(stepper.kinetic_energy())
        return fs

    def arrays(self) -> dict[str, NDArray]:
        """The series as arrays (``profiles``: (n_times, n_samples))."""
        return {k: np.asarray(getattr(self, k)) for k in
                ("times", "positions", "widths", "profiles", "stored", "dissipated", "kinetic")}


_DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def deferred_interrupts() -> Iterator[None]:
    """SIGINT and SIGTERM that arrive inside are delivered when it ends.

    A step's records (history, monitors, frames) are appended to several series; an
    interrupt between two of them would leave series of different lengths. Inside, the
    two signals are held and, on leaving, raised again with their own handlers (Ctrl-C's
    ``KeyboardInterrupt``, the command's SIGTERM handler) after the records are whole.
    Off the main thread, or where a handler was not installed from Python, nothing is
    deferred.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum: int, frame: Any) -> None:
        pending.append(signum)

    old: dict[signal.Signals, Any] = {}
    try:
        for sig in _DEFERRED:
            handler = signal.getsignal(sig)
            if handler is not None:  # None: installed outside Python, leave it
                old[sig] = signal.signal(sig, hold)
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(pending):
            signal.raise_signal(sig)
