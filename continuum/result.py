"""A run's result: how it ended, what it produced, the files it writes.

:class:`RunStatus` says how a run ended, :class:`SimulationResult` holds what it
produced, and :func:`write_outputs` writes ``summary.json``, ``history.npz`` and the
plots.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum.history import Note, SolverStats
from continuum.model import CSTMesh, ElementProperties
from continuum.monitors import MONITORS
from continuum.output import (
    energy_balance,
    plot_front,
    plot_monitors,
    plot_snapshots,
    plot_velocity_profile,
    plot_xt,
)
from continuum.scene import Scene
from core.jsonio import write_json
from core.provenance import samm_version

__all__ = [
    "RunStatus",
    "SimulationInterrupted",
    "SimulationResult",
    "SimulationStatus",
    "write_outputs",
]


class SimulationStatus(StrEnum):
    """How a run ended."""

    COMPLETED = "completed"  #: a stop rule or t_end / max_steps was reached
    STALLED = "stalled"  #: the front stopped moving (the scene's ``front_stalled`` rule)
    FAILED = "failed"  #: a step could not be solved
    INTERRUPTED = "interrupted"  #: Ctrl-C / SIGTERM: the history so far is kept and written


@dataclass(frozen=True)
class RunStatus:
    """A run's :class:`SimulationStatus` and, for a failed run, what failed.

    ``str(status)`` is the text ``summary.json`` carries: ``"completed"``, ``"stalled"``
    or ``"failed: <message>"``; :meth:`parse` reads it back.

    Examples
    --------
    >>> s = RunStatus(SimulationStatus.FAILED, "step 3 (t = 0.003 s) could not be solved")
    >>> str(s)
    'failed: step 3 (t = 0.003 s) could not be solved'
    >>> RunStatus.parse(str(s)) == s, RunStatus.parse("stalled").failed
    (True, False)
    """

    code: SimulationStatus
    message: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "code", SimulationStatus(self.code))

    @property
    def failed(self) -> bool:
        """Whether the run failed (a step could not be solved)."""
        return self.code is SimulationStatus.FAILED

    def __str__(self) -> str:
        return f"{self.code.value}: {self.message}" if self.message else self.code.value

    @classmethod
    def parse(cls, text: str) -> RunStatus:
        """Inverse of ``str()``: ``"failed: ..."`` -> ``RunStatus(FAILED, "...")``."""
        code, sep, message = str(text).partition(": ")
        try:
            return cls(SimulationStatus(code), message if sep else "")
        except ValueError:
            raise ValueError(
                f"status: one of {[s.value for s in SimulationStatus]} (optionally "
                f"followed by ': message'), got {text!r}"
            ) from None


class SimulationInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM under ``samm``) in the time loop, after the history so far.

    ``result`` is the :class:`SimulationResult` of the steps taken (status
    ``"interrupted: ..."``), for a caller that reports it.
    """

    def __init__(self, message: str, result: SimulationResult) -> None:
        super().__init__(message)
        self.result = result


@dataclass
class SimulationResult:
    """Everything a run produced (also written to ``summary.json`` when an out dir is given).

    ``outcome`` is how the run ended; ``status`` is its text (``str(outcome)``).
    """

    outcome: RunStatus
    stop_reason: str
    mesh: CSTMesh
    props: ElementProperties
    u: NDArray
    eps_vol: NDArray
    times: NDArray
    front_positions: NDArray
    front_widths: NDArray
    probe_s: NDArray
    profiles: NDArray
    stored_energy: NDArray
    dissipated: NDArray
    kinetic: NDArray
    steps: int
    wall_s: float
    velocity: float
    width: float
    solver: SolverStats
    info: dict[str, Any] = field(default_factory=dict)
    monitors: dict[str, Any] = field(default_factory=dict)
    monitor_series: dict[str, NDArray] = field(default_factory=dict)
    velocity_profile: NDArray = field(default_factory=lambda: np.zeros((0, 2)))
    notes_coded: list[Note] = field(default_factory=list)
    velocity_error_estimate: dict[str, Any] | None = None  #: continuum.error_estimate
    energy_check: dict[str, Any] = field(default_factory=dict)  #: output.energy_check
    #: the snapshot frames ``(t, u, eps_vol, mesh)`` drawn in ``snapshots.png``
    snapshots: list[tuple[Any, ...]] = field(default_factory=list)

    @property
    def status(self) -> str:
        """``"completed"``, ``"stalled"`` or ``"failed: ..."`` (as ``summary.json`` says)."""
        return str(self.outcome)

    @property
    def notes(self) -> list[str]:
        """The notes' messages (``summary.json``'s ``notes``)."""
        return [n.message for n in self.notes_coded]

    @property
    def newton_iterations(self) -> int:
        """Newton iterations of all accepted steps."""
        return self.solver.newton_iterations

    @property
    def solver_stats(self) -> dict[str, Any]:
        """``summary.json``'s ``solver``."""
        return self.solver.to_dict()

    @property
    def timings(self) -> dict[str, float]:
        """``summary.json``'s ``timings`` [s]."""
        return self.solver.timings()

    def summary(self, scene: Scene) -> dict[str, Any]:
        """The ``summary.json`` content."""
        return {
            "status": self.status,
            "stop_reason": self.stop_reason,
            "front": {
                "velocity": self.velocity,
                "velocity_error_estimate": self.velocity_error_estimate,
                "width": self.width,
                "velocity_profile": self.velocity_profile.tolist(),
                "positions": [
                    [float(t), float(x)]
                    for t, x in zip(self.times, self.front_positions, strict=True)
                ],
            },
            "notes": self.notes,
            "notes_coded": [n.to_dict() for n in self.notes_coded],
            "steps": self.steps,
            "newton_iterations": self.newton_iterations,
            "solver": self.solver_stats,
            "wall_s": self.wall_s,
            "t_final": float(self.times[-1]) if self.times.size else 0.0,
            "energy": {
                "unit": "J per unit thickness (J/m)",
                "stored_initial": float(self.stored_energy[0]),
                "stored_final": float(self.stored_energy[-1]),
                "dissipated": float(self.dissipated[-1]),
                "kinetic_final": float(self.kinetic[-1]),
                "balance": energy_balance(
                    self.stored_energy,
                    self.dissipated,
                    self.kinetic,
                    scene.time.dt,
                    self.velocity,
                    self.width,
                ),
                "check": self.energy_check,
            },
            "monitors": self.monitors,
            "timings": self.timings,
            "mesh": self.info,
            "model": _model_record(scene, self.mesh.n_elems),
            "scene": scene.to_dict(),
            "version": samm_version(),
        }


def _model_record(scene: Scene, n_elems: int) -> dict[str, Any]:
    """``summary["model"]``: which structure model ran, on how many cells or elements."""
    rec: dict[str, Any] = {"kind": scene.model.kind.value, "description": scene.model.describe()}
    if scene.model.lattice is not None:
        rec.update(scene.model.lattice.to_dict(), cells=n_elems)
    else:
        rec.update(length=scene.model.length, elements=n_elems)
    return rec


def write_outputs(out: Path, scene: Scene, res: SimulationResult) -> None:
    """Write ``summary.json``, ``history.npz`` and the plots the scene asks for into ``out``."""
    write_json(out / "summary.json", res.summary(scene))
    np.savez_compressed(
        out / "history.npz",
        t=res.times,
        front=res.front_positions,
        width=res.front_widths,
        probe_s=res.probe_s,
        profiles=res.profiles,
        stored=res.stored_energy,
        dissipated=res.dissipated,
        kinetic=res.kinetic,
        **{f"monitor_{k}": v for k, v in res.monitor_series.items()},
    )
    vmax = float(max(np.max(res.props.eps_open), 1e-12)) * 1.1
    if scene.output.xt:
        plot_xt(
            out / "xt.png",
            res.probe_s,
            res.times,
            res.profiles,
            f"{scene.name}: eps_vol along the probe line",
            front=res.front_positions,
        )
        plot_front(
            out / "front.png",
            res.times,
            res.front_positions,
            res.velocity,
            f"{scene.name}: front position",
        )
        if res.velocity_profile.shape[0] >= 2:
            plot_velocity_profile(
                out / "velocity.png",
                res.velocity_profile,
                f"{scene.name}: front velocity along the probe",
            )
    panel = {k: MONITORS[res.monitors[k]["kind"]].panel for k in res.monitor_series}
    plain = {k: v for k, v in res.monitor_series.items() if panel[k]}
    if plain:
        plot_monitors(
            out / "monitors.png", res.times, plain, res.monitors, f"{scene.name}: monitors"
        )
    for k, v in res.monitor_series.items():
        if not panel[k]:  # a profile along a line: its own x-t map
            plot_xt(
                out / f"profile_{k}.png",
                np.asarray(res.monitors[k]["s"]),
                res.times,
                v,
                f"{scene.name}: eps_vol along monitor {k!r}",
            )
    if res.snapshots:
        plot_snapshots(
            out / "snapshots.png",
            res.mesh,
            res.snapshots,
            vmax,
            f"{scene.name}: eps_vol on the deformed structure",
        )
