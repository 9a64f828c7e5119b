"""Run a scene: mesh, initial state, time stepping with stop rules, observables, files.

The initial state. Every element starts in the open well ``eps_s`` of its own design,
except the elements of the impact region (selected by centroid), which start closed
(``eps = 0``). Such a target strain field is incompatible wherever designs change, so
the initial displacement is its least-squares fit,

    u0 = argmin_u  sum_e A_e |eps(u)_e - eps*_e|^2,   eps*_e = eps_open,e I  or  0,

a linear solve with the rigid-body modes supported. Nothing is held afterwards: from
t = 0 the closed region evolves freely, and a front forms if the released energy
suffices. A homogeneous open structure without impact is exactly an equilibrium.

The run is one loop over a :class:`continuum.clock.Clock` (fixed or error-controlled
steps) on a :class:`MeshState` (mesh, stepper, probe, monitors), which
:func:`mesh_state` builds at the start and after each remesh of a front-following mesh.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import scipy.sparse.linalg as spla
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from continuum.adapt import (
    MeshAdapter,
    adapt_summary,
    adapted_properties,
    mesh_dependence_note,
    rebuild_monitors,
)
from continuum.adapt import adapt as adapt_mesh
from continuum.adapt import for_scene as adapt_for_scene
from continuum.clock import DT_REDUCTIONS, Clock, CoarseTimeStep, clock_for
from continuum.error_estimate import mesh_replay, velocity_error_estimate
from continuum.history import History, Note, NoteCode, SolverStats, deferred_interrupts
from continuum.mesh import build_mesh, defect_bars, design_lines, element_properties, select
from continuum.model import CSTMesh, ElementProperties, SparsityPattern
from continuum.monitors import MONITORS, MonitorSet
from continuum.observables import (
    Probe,
    fit_velocity,
    remove_rigid_motion,
    steady_mask,
    velocity_profile,
)
from continuum.output import (
    VtuSeries,
    energy_balance,
    energy_check,
    plot_front,
    plot_monitors,
    plot_snapshots,
    plot_xt,
    quantity,
)
from continuum.preflight import preflight
from continuum.scene import Scene, SceneError
from continuum.solve import StepFailure, Stepper, rigid_supports
from core.jsonio import write_json
from core.provenance import samm_version

__all__ = [
    "MeshState",
    "RunStatus",
    "SimulationInterrupted",
    "SimulationResult",
    "SimulationStatus",
    "initial_displacement",
    "mesh_state",
    "simulate",
]

logger = logging.getLogger(__name__)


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
                "positions": [[float(t), float(x)] for t, x in
                              zip(self.times, self.front_positions, strict=True)],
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
                "balance": energy_balance(self.stored_energy, self.dissipated, self.kinetic,
                                          scene.time.dt, self.velocity, self.width),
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


def initial_displacement(mesh: CSTMesh, target_vol: NDArray) -> NDArray:
    """Least-squares displacement whose strain is closest to ``target_vol * I`` per element."""
    fixed = rigid_supports(mesh.p)
    pat = SparsityPattern(mesh.dofs, 2 * mesh.n_nodes, fixed)
    B = mesh.bmatrix()
    ke = np.einsum("mie,mje,e->ije", B, B, mesh.area)
    g_star = np.vstack([target_vol, target_vol, np.zeros_like(target_vol)])
    fe = np.einsum("mie,me,e->ie", B, g_star, mesh.area)
    k = pat.matrix(ke).tocsc()
    u = np.zeros(2 * mesh.n_nodes)
    u[pat.free] = spla.splu(k, permc_spec="MMD_AT_PLUS_A").solve(pat.vector(fe))
    return u


def _initial_target(scene: Scene, mesh: CSTMesh, meshing: _Meshing
                    ) -> tuple[NDArray, NDArray, ElementProperties]:
    """Target eps_vol per element (0 in the impact, the open well elsewhere).

    Returns the target, the impact mask and the element properties (``meshing``'s: an
    adapted mesh's resolution is checked, :func:`continuum.adapt.adapted_properties`).
    """
    props = meshing.properties(scene, mesh)
    xy = mesh.selection_points
    closed = np.zeros(mesh.n_elems, dtype=bool)
    for i, box in enumerate(scene.impact):
        hit = select(box, xy)
        if not np.any(hit):
            where = f"impact[{i}]" if len(scene.impact) > 1 else "impact"
            raise SceneError(f"{where}: the box {box.to_dict()} selects no element (by "
                             "centroid); widen it or refine the mesh")
        closed |= hit
    return np.where(closed, 0.0, props.eps_open), closed, props


def _probe_line(scene: Scene) -> tuple[tuple[float, float], tuple[float, float]]:
    if scene.output.probe is not None:
        return scene.output.probe[0], scene.output.probe[1]
    x0, y0, x1, y1 = scene.geometry.bounds
    ym = 0.5 * (y0 + y1)
    return (x0, ym), (x1, ym)


class _Stops:
    """The scene's stop rules, evaluated after every step.

    ``h``: the front's element size (the mesh size, or the front size when adapting).
    """

    def __init__(self, scene: Scene, probe: Probe, h: float, by_time: bool) -> None:
        st = scene.stop
        self.reach = None
        if st.front_reached == "end":
            self.reach = float(probe.s[-1]) - 2.0 * h
        elif st.front_reached is not None:
            self.reach = float(st.front_reached)
        self.stall_n = st.front_stalled
        self.stall_d = st.stall_distance if st.stall_distance is not None else 0.25 * h
        self.all_switched = st.all_switched
        self.dt = scene.time.dt
        self.by_time = by_time

    def check(self, positions: list[float], switched_all: bool,
              times: list[float]) -> tuple[SimulationStatus, str] | None:
        """A stop rule that holds after this step, else ``None``.

        ``by_time`` (steps of varying size): the stall window is the last ``front_stalled``
        scene steps of *time* (at least as many steps), so a run of short controlled steps
        (an initial transient) is not taken for a stall.
        """
        x = positions[-1]
        if self.reach is not None and math.isfinite(x) and x >= self.reach:
            return SimulationStatus.COMPLETED, f"front reached {self.reach:.4g} m"
        if self.all_switched and switched_all:
            return SimulationStatus.COMPLETED, "all elements switched"
        n = self.stall_n
        k = None if n is None or len(positions) <= n else len(positions) - (n + 1)
        if k is not None and self.by_time:  # the window spans n scene steps of time
            t = np.asarray(times)
            k = min(k, int(np.searchsorted(t, t[-1] - n * self.dt * (1.0 - 1e-9), "right")) - 1)
            k = None if k < 0 else k
        if n is not None and k is not None:
            window = np.asarray(positions[k:])
            if not np.all(np.isfinite(window)):
                if not np.any(np.isfinite(window)):
                    return SimulationStatus.STALLED, f"no front for {n} steps"
            elif float(window.max() - window.min()) < self.stall_d:
                return SimulationStatus.STALLED, f"front moved < {self.stall_d:.3g} m in {n} steps"
        return None



class _Meshing(Protocol):
    """The scene's mesh over a run: fixed, or following the front (:mod:`continuum.adapt`)."""

    h: float  #: element size in the front [m]

    def initial(self, scene: Scene) -> CSTMesh:
        """The mesh at ``t = 0``."""
        ...

    def properties(self, scene: Scene, mesh: CSTMesh) -> ElementProperties:
        """The element properties on ``mesh``."""
        ...

    def keep_rest(self, mesh: CSTMesh, u0: NDArray) -> None:
        """Remember the state at which the defects' bars are unstrained."""
        ...

    def due(self, state: MeshState, ev: NDArray) -> NDArray | None:
        """The front's points when a remesh is due, else ``None``."""
        ...

    def remesh(self, t: float, front_xy: NDArray, stepper: Stepper, x_prev: NDArray | None
               ) -> tuple[CSTMesh, ElementProperties, Stepper]:
        """A new mesh around ``front_xy`` and the state transferred to it."""
        ...

    def cells(self, mesh: CSTMesh) -> dict[str, NDArray]:
        """Extra VTU cell fields."""
        ...

    def report(self, n_elems: int) -> dict[str, Any] | None:
        """``solver.adapt`` of the summary (``None``: a fixed mesh)."""
        ...


class _FixedMesh:
    """The scene's mesh, kept for the whole run."""

    def __init__(self, scene: Scene) -> None:
        self.h = scene.geometry.mesh_size

    def initial(self, scene: Scene) -> CSTMesh:
        lines = design_lines(scene) if scene.geometry.mesher == "gmsh" else ()
        return build_mesh(scene.geometry, max_elements=scene.solver.max_elements, lines=lines)

    def properties(self, scene: Scene, mesh: CSTMesh) -> ElementProperties:
        return element_properties(scene, mesh)

    def keep_rest(self, mesh: CSTMesh, u0: NDArray) -> None:
        return None

    def due(self, state: MeshState, ev: NDArray) -> NDArray | None:
        return None

    def remesh(self, t: float, front_xy: NDArray, stepper: Stepper, x_prev: NDArray | None
               ) -> tuple[CSTMesh, ElementProperties, Stepper]:
        raise AssertionError("a fixed mesh is never remeshed")

    def cells(self, mesh: CSTMesh) -> dict[str, NDArray]:
        return {}

    def report(self, n_elems: int) -> dict[str, Any] | None:
        return None


class _AdaptiveMesh(_FixedMesh):
    """A mesh refined around the front and rebuilt when the front leaves the refined zone."""

    def __init__(self, scene: Scene, adapter: MeshAdapter) -> None:
        self.adapter = adapter

    @property
    def h(self) -> float:  # type: ignore[override]
        """The front's size (a remesh coarsened to stay within max_elements keeps it)."""
        return self.adapter.settings.h_front

    def initial(self, scene: Scene) -> CSTMesh:
        def target_of(m: CSTMesh) -> tuple[NDArray, NDArray]:
            # the front of the initial state itself (the least-squares fit smears the
            # imposed jump over about the strip's width), not that of the target
            target, _, pr = _initial_target(scene, m, self)
            g = m.strain(initial_displacement(m, target))
            return 0.5 * (g[0] + g[1]), pr.eps_open

        return self.adapter.initial_mesh(super().initial(scene), target_of)

    def properties(self, scene: Scene, mesh: CSTMesh) -> ElementProperties:
        return adapted_properties(scene, mesh)  # checks the resolution

    def keep_rest(self, mesh: CSTMesh, u0: NDArray) -> None:
        self.adapter.bar_rest = (mesh, u0)

    def due(self, state: MeshState, ev: NDArray) -> NDArray | None:
        return self.adapter.due(state.mesh, ev, state.props)

    def remesh(self, t: float, front_xy: NDArray, stepper: Stepper, x_prev: NDArray | None
               ) -> tuple[CSTMesh, ElementProperties, Stepper]:
        mesh, props, new, _ = adapt_mesh(self.adapter, t, front_xy, stepper, x_prev)
        return mesh, props, new

    def cells(self, mesh: CSTMesh) -> dict[str, NDArray]:
        return {"element_size": np.sqrt(2.0 * mesh.area)}

    def report(self, n_elems: int) -> dict[str, Any] | None:
        return adapt_summary(self.adapter, n_elems)


def _meshing_for(scene: Scene) -> _Meshing:
    adapter = adapt_for_scene(scene)  # None unless [solver] adapt_mesh
    return _FixedMesh(scene) if adapter is None else _AdaptiveMesh(scene, adapter)


@dataclass(frozen=True)
class MeshState:
    """What lives on one mesh: the stepper and the probes built on that mesh."""

    mesh: CSTMesh
    props: ElementProperties
    stepper: Stepper
    probe: Probe  #: the front probe line
    eo_probe: NDArray  #: eps_open along the probe
    bistable: NDArray  #: elements with an open well (bool, n_elems)
    monitors: MonitorSet

    def eps_vol(self) -> NDArray:
        """``eps_vol = tr(eps) / 2`` per element of the stepper's state."""
        g = self.stepper.g
        return 0.5 * (g[0] + g[1])

    def switched_all(self, ev: NDArray) -> bool:
        """Whether every bistable element is past half its open well towards closed."""
        b = self.bistable
        return bool(np.all(ev[b] < 0.5 * self.props.eps_open[b]))


def mesh_state(scene: Scene, mesh: CSTMesh, props: ElementProperties, stepper: Stepper,
               probe_h: float, monitors: MonitorSet | None = None) -> MeshState:
    """The probe and monitors on ``mesh``; ``monitors``: those of the last mesh (kept)."""
    probe = Probe(mesh, *_probe_line(scene), spacing=probe_h)
    mon = (MonitorSet(scene.monitors, mesh, props, probe) if monitors is None
           else rebuild_monitors(monitors, scene, mesh, props, probe))
    return MeshState(mesh=mesh, props=props, stepper=stepper, probe=probe,
                     eo_probe=probe.sample(props.eps_open), bistable=props.eps_open > 0,
                     monitors=mon)


class _Frames:
    """VTU frames (every ``output.every`` steps and the last) and the snapshots to plot."""

    def __init__(self, scene: Scene, out: Path | None, meshing: _Meshing) -> None:
        self.vtu = VtuSeries(out) if (out is not None and scene.output.vtu) else None
        self.every, self.dt, self.meshing = scene.output.every, scene.time.dt, meshing
        self.snap_times = list(scene.output.snapshots)
        self.snaps: list[tuple[Any, ...]] = []  # (t, u, eps_vol, mesh): meshes change

    def _write(self, t: float, state: MeshState, ev: NDArray) -> None:
        assert self.vtu is not None
        cells = {"eps_vol": ev, "eps_open": state.props.eps_open,
                 **self.meshing.cells(state.mesh)}
        self.vtu.write(t, state.mesh, remove_rigid_motion(state.mesh, state.stepper.u), cells)

    def step(self, n: int, t: float, state: MeshState, ev: NDArray) -> None:
        """After step ``n`` (0: the initial state), at time ``t``."""
        if self.vtu is not None and n % self.every == 0:
            self._write(t, state, ev)
        while self.snap_times and t >= self.snap_times[0] - 1e-9 * self.dt:
            self.snap_times.pop(0)
            self.snaps.append((t, remove_rigid_motion(state.mesh, state.stepper.u), ev.copy(),
                               state.mesh))

    def close(self, t: float, state: MeshState, ev: NDArray) -> None:
        """The final state at ``t``, always."""
        if self.vtu is not None and (not self.vtu.entries or self.vtu.entries[-1][0] < t):
            self._write(t, state, ev)


@dataclass
class _Run:
    """A run's parts that outlive a mesh."""

    meshing: _Meshing
    clock: Clock
    stops: _Stops
    history: History
    stats: SolverStats
    frames: _Frames
    info: dict[str, Any]  # the initial mesh's sizes
    notes: list[Note]


def simulate(scene: Scene, out_dir: str | Path | None = None, progress: bool = True
             ) -> SimulationResult:
    """Run ``scene``; write its files into ``out_dir`` (when given) as the run goes.

    A step that cannot be solved ends the run with ``status = "failed: ..."`` (naming
    the step, the time and the residual); everything computed so far is returned and
    written. Ctrl-C (or SIGTERM under the ``samm`` command) during the time loop ends the
    run as ``"interrupted: ..."``: the history so far is written (``summary.json``,
    ``history.npz``, the plots), then :class:`SimulationInterrupted` (a
    :class:`KeyboardInterrupt` that holds the result so far) is raised. A
    ``time.dt`` too coarse for the error control
    (:class:`continuum.clock.CoarseTimeStep`) is reduced, at most
    :data:`continuum.clock.DT_REDUCTIONS` times: the run restarts with it, and a note
    (code ``time_dt_reduced``) and the summary's scene say so.
    """
    t_start = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    reduced: list[Note] = []
    for attempt in range(DT_REDUCTIONS + 1):
        try:
            run, state = _start(scene, out, check=attempt < DT_REDUCTIONS)
            ended = _march(scene, run, state, progress)
        except CoarseTimeStep as exc:
            retry: CoarseTimeStep | None = exc
        else:
            stopped = ended[2].failed or ended[2].code is SimulationStatus.INTERRUPTED
            retry = None if stopped else run.clock.retry()
            if retry is None:
                break
        logger.info("restarting: %s", retry)
        reduced.append(retry.note())
        scene = replace(scene, time=replace(scene.time, dt=retry.dt))
    run.notes += reduced
    result = _finish(scene, run, ended, t_start, out)
    if result.outcome.code is SimulationStatus.INTERRUPTED:
        raise SimulationInterrupted(
            f"simulation interrupted {result.outcome.message}; the history so far is "
            + ("written" if out is not None else "in the result (no out_dir given)"), result)
    return result


def _march(scene: Scene, run: _Run, state: MeshState, progress: bool
           ) -> tuple[MeshState, NDArray, RunStatus, str, int]:
    """The time loop: step, record, remesh when due, stop by rule, ``t_end`` or ``max_steps``.

    Returns the last mesh state, its ``eps_vol``, the status, the stop reason and the
    number of steps taken.
    """
    clock, hist, n_steps = run.clock, run.history, run.clock.n_steps
    ev = state.eps_vol()
    status = RunStatus(SimulationStatus.COMPLETED)
    reason = f"reached t_end = {scene.time.t_end:g} s"
    step = 0
    bar = tqdm(total=n_steps, desc=scene.name, unit="step", disable=None if progress else True,
               leave=False)
    with bar, threadpool_limits(limits=1):
        for step in range(1, n_steps + 1):
            if clock.done():
                step -= 1
                break
            recorded = False
            try:
                tick = clock.step(step)
                with deferred_interrupts():  # the step's records whole, or not at all
                    run.stats.add(tick.record, tick.dt)
                    ev = state.eps_vol()
                    fs = hist.record(tick.t, state.stepper, state.probe, state.eo_probe, ev,
                                     tick.dissipated)
                    state.monitors.record(state.mesh, state.stepper.u, ev, tick.t)
                    run.frames.step(step, tick.t, state, ev)
                    recorded = True
                front_xy = run.meshing.due(state, ev)
                if front_xy is not None:  # remesh, transfer, rebuild the probes
                    state = _remeshed(scene, run, state, tick.t, front_xy)
                    ev = state.eps_vol()
                bar.update(1)
                if n_steps >= 10 and step % max(1, n_steps // 10) == 0:
                    logger.info("step %d/%d t = %.4g s front at %s, %d Newton its", step,
                                n_steps, tick.t, quantity(fs.position, "m"),
                                tick.record.iterations)
                hit = run.stops.check(hist.positions, state.switched_all(ev), hist.times)
            except KeyboardInterrupt:
                where = (f"after step {step} (t = {tick.t:.6g} s)" if recorded else
                         f"at step {step} (t = {clock.failed_at(step):.6g} s)")
                status = RunStatus(SimulationStatus.INTERRUPTED, where)
                reason = "interrupted"
                logger.error("interrupted %s: writing the history so far", where)
                step -= 0 if recorded else 1
                break
            except StepFailure as exc:
                status = RunStatus(SimulationStatus.FAILED,
                                   f"step {step} (t = {clock.failed_at(step):.6g} s) could not "
                                   f"be solved: {exc} (residual {exc.residual:.3e})")
                reason = "solver failure"
                logger.error("%s", status)
                step -= 1
                break
            if hit is not None:
                status, reason = RunStatus(hit[0]), hit[1]
                break
        else:
            if clock.capped:
                reason = f"reached max_steps = {scene.time.max_steps}"
    return state, ev, status, reason, step


def _start(scene: Scene, out: Path | None, check: bool) -> tuple[_Run, MeshState]:
    """Mesh, initial state, stepper, probes, clock and the first record (``t = 0``).

    ``check``: the clock raises :class:`continuum.clock.CoarseTimeStep` on a coarse dt.
    """
    notes = [Note(NoteCode.SCENE, n) for n in preflight(scene)]  # mesh-free checks first
    meshing = _meshing_for(scene)
    t0 = time.perf_counter()
    mesh = meshing.initial(scene)
    t_mesh = time.perf_counter() - t0
    target, closed, props = _initial_target(scene, mesh, meshing)
    notes += [Note(NoteCode.REGION_EMPTY, f"regions[{i}]: selects no element, so it changes "
                   "nothing", {"region": i}) for i, r in enumerate(scene.regions)
              if r.where is not None and not np.any(select(r.where, mesh.selection_points))]
    u0 = initial_displacement(mesh, target)
    rho = props.rho if props.rho is not None else 0.0
    bars = defect_bars(scene, mesh, props) if scene.defects else None
    stepper = Stepper(mesh, props, rho, u0, scene.solver.options(), bars=bars)
    if bars is not None:
        meshing.keep_rest(mesh, u0)
    info = stepper.info()
    logger.info("scene %r, %s: %d dofs, %s, %d closed elements at t = 0", scene.name,
                scene.model.describe(), info["n_dofs"],
                "Newmark" if stepper.dynamic else "overdamped (no mass)", int(closed.sum()))
    state = mesh_state(scene, mesh, props, stepper, 0.5 * meshing.h)
    clock = clock_for(scene, stepper, check)
    run = _Run(meshing=meshing, clock=clock,
               stops=_Stops(scene, state.probe, meshing.h, clock.variable),
               history=History(), stats=SolverStats(min_dt=scene.time.dt, t_mesh=t_mesh),
               frames=_Frames(scene, out, meshing), info=info, notes=notes)
    ev = state.eps_vol()
    run.history.record(0.0, stepper, state.probe, state.eo_probe, ev, 0.0)
    state.monitors.record(mesh, stepper.u, ev, 0.0)
    run.frames.step(0, 0.0, state, ev)
    return run, state


def _remeshed(scene: Scene, run: _Run, state: MeshState, t: float, front_xy: NDArray
              ) -> MeshState:
    """Remesh around ``front_xy``, transfer the state, rebuild what lives on the mesh."""
    mesh, props, stepper = run.meshing.remesh(t, front_xy, state.stepper, run.clock.x_prev)
    run.clock.rebind(stepper)
    return mesh_state(scene, mesh, props, stepper, 0.5 * run.meshing.h, state.monitors)


def _finish(scene: Scene, run: _Run, ended: tuple[MeshState, NDArray, RunStatus, str, int],
            t_start: float, out: Path | None) -> SimulationResult:
    """Reports, fits and the result (written to ``out`` when given)."""
    state, ev, status, reason, step = ended
    h = run.history.arrays()
    run.frames.close(float(h["times"][-1]), state, ev)
    missed = run.clock.missed()
    if missed is not None and not status.failed:
        logger.warning("%s", missed)
        status = RunStatus(status.code, (status.message + "; " if status.message else "")
                           + missed)
    run.stats.time_control = run.clock.report()
    run.stats.adapt = run.meshing.report(run.info["n_elems"])
    T, X, Wd = h["times"], h["positions"], h["widths"]
    velocity, n_fit = fit_velocity(T, X)
    replay = None
    if (scene.solver.mesh_error == "replay" and scene.model.lattice is None
            and not status.failed and status.code is not SimulationStatus.INTERRUPTED):
        replay, status = _replay(scene, run.meshing.h, velocity, status)
    v_err = velocity_error_estimate(scene, run.stats.time_control, run.meshing.h, replay)
    steady = steady_mask(X)
    width = float(np.nanmedian(Wd[steady])) if np.any(steady & np.isfinite(Wd)) else float("nan")
    notes = (run.notes + run.clock.notes()
             + _diagnose(velocity, n_fit, width, run.stats, run.meshing.h,
                         lattice=scene.model.lattice is not None)
             + [Note(NoteCode.EQ5_MESH_LIMIT, m)
                for m in [mesh_dependence_note(scene, run.meshing.h)] if m])
    check = energy_check(energy_balance(h["stored"], h["dissipated"], h["kinetic"],
                                        scene.time.dt, velocity, width),
                         step, float(T[-1]), velocity, width, h["stored"], h["dissipated"],
                         h["kinetic"])
    if check["note"] is not None:
        notes.append(Note(NoteCode.ENERGY_GAP, check["note"],
                          {k: check[k] for k in ("relative_gap", "expected_gap", "ratio",
                                                 "factor", "dt_mean", "first_step_gap")}))
    for note in notes:
        logger.warning("%s", note.message)
    mon = state.monitors
    result = SimulationResult(
        outcome=status, stop_reason=reason, mesh=state.mesh, props=state.props,
        u=state.stepper.u.copy(), eps_vol=ev, times=T, front_positions=X, front_widths=Wd,
        probe_s=state.probe.s, profiles=h["profiles"], stored_energy=h["stored"],
        dissipated=h["dissipated"], kinetic=h["kinetic"], steps=step,
        wall_s=time.perf_counter() - t_start, velocity=velocity, width=width,
        solver=run.stats, info=run.info, monitors=mon.summary(T), monitor_series=mon.series(),
        velocity_profile=velocity_profile(T, X), notes_coded=notes,
        velocity_error_estimate=v_err, energy_check=check, snapshots=run.frames.snaps,
    )
    logger.info("%s after %d steps (%s): v = %s, width = %s, %.3g s wall", status, step,
                reason, quantity(velocity, "m/s"), quantity(width, "m"), result.wall_s)
    if out is not None:
        _write_outputs(out, scene, result)
    return result


def _replay(scene: Scene, h: float, velocity: float, status: RunStatus
            ) -> tuple[dict[str, Any], RunStatus]:
    """The mesh-error replay (:func:`continuum.error_estimate.mesh_replay`) and the status.

    An interrupt during the replay keeps the run's own result, its status
    ``"interrupted: ..."`` saying where; a replay that cannot run says why in its record.
    """
    try:
        return mesh_replay(scene, h, velocity,
                           lambda sc: simulate(sc, None, progress=False)), status
    except KeyboardInterrupt:
        logger.error("interrupted in the mesh-error replay: writing the run's own results")
        return ({"h": h, "velocity": velocity, "estimate": None,
                 "reason": "the replay was interrupted"},
                RunStatus(SimulationStatus.INTERRUPTED,
                          "in the mesh-error replay (the run itself had ended: "
                          f"{status})"))
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        logger.warning("mesh-error replay failed: %s", exc)
        return ({"h": h, "velocity": velocity, "estimate": None,
                 "reason": f"the replay failed: {type(exc).__name__}: {exc}"}, status)


FRONT_MIN_ELEMENTS = 3.0  # a front narrower than this many elements is mesh-dominated


def _diagnose(velocity: float, n_fit: int, width: float, stats: SolverStats, h: float,
              lattice: bool = False) -> list[Note]:
    """Plain-language notes on numbers a user should not take at face value.

    ``h``: the front's element size (the mesh size, or the front size when adapting; on
    the lattice the cell size, where a narrow front is the sheet's, not a mesh's).
    """
    notes = []
    if not math.isfinite(velocity):
        notes.append(Note(NoteCode.VELOCITY_UNFITTED, f"front.velocity is null: only {n_fit} "
                          "front positions lie in the steady window (the front crossed too "
                          "fast for dt, never formed, or stopped)", {"n_fit": n_fit}))
    if math.isfinite(width) and width < FRONT_MIN_ELEMENTS * h and lattice:
        notes.append(Note(NoteCode.FRONT_FEW_CELLS, f"the front spans {width / h:.1f} cells "
                          f"(< {FRONT_MIN_ELEMENTS:g}): a property of the sheet on the lattice, "
                          "but one where the discreteness of the cells can pin the front and "
                          "each cell's Eq. 5 energy (a homogenised cell) is least certain",
                          {"cells": width / h}))
    elif math.isfinite(width) and width < FRONT_MIN_ELEMENTS * h:
        notes.append(Note(NoteCode.FRONT_MESH_DOMINATED, f"the front spans {width / h:.1f} "
                          f"elements (< {FRONT_MIN_ELEMENTS:g}): its velocity is mesh-dominated "
                          "and a stall may be mesh pinning; refine the mesh",
                          {"elements": width / h}))
    if stats.steps_cut:
        notes.append(Note(NoteCode.STEPS_SUB_STEPPED, f"{stats.steps_cut} steps needed "
                          f"sub-steps (smallest dt {stats.min_dt:.3g} s): the scene's dt is too "
                          "large for Newton there",
                          {"steps_cut": stats.steps_cut, "min_dt": stats.min_dt}))
    return notes


def _write_outputs(out: Path, scene: Scene, res: SimulationResult) -> None:
    write_json(out / "summary.json", res.summary(scene))
    np.savez_compressed(out / "history.npz", t=res.times, front=res.front_positions,
                        width=res.front_widths, probe_s=res.probe_s, profiles=res.profiles,
                        stored=res.stored_energy, dissipated=res.dissipated, kinetic=res.kinetic,
                        **{f"monitor_{k}": v for k, v in res.monitor_series.items()})
    vmax = float(max(np.max(res.props.eps_open), 1e-12)) * 1.1
    if scene.output.xt:
        plot_xt(out / "xt.png", res.probe_s, res.times, res.profiles,
                f"{scene.name}: eps_vol along the probe line", front=res.front_positions)
        plot_front(out / "front.png", res.times, res.front_positions, res.velocity,
                   f"{scene.name}: front position")
        if res.velocity_profile.shape[0] >= 2:
            _plot_velocity_profile(out / "velocity.png", res.velocity_profile,
                                  f"{scene.name}: front velocity along the probe")
    panel = {k: MONITORS[res.monitors[k]["kind"]].panel for k in res.monitor_series}
    plain = {k: v for k, v in res.monitor_series.items() if panel[k]}
    if plain:
        plot_monitors(out / "monitors.png", res.times, plain, res.monitors,
                      f"{scene.name}: monitors")
    for k, v in res.monitor_series.items():
        if not panel[k]:  # a profile along a line: its own x-t map
            plot_xt(out / f"profile_{k}.png", np.asarray(res.monitors[k]["s"]), res.times, v,
                    f"{scene.name}: eps_vol along monitor {k!r}")
    if res.snapshots:
        plot_snapshots(out / "snapshots.png", res.mesh, res.snapshots, vmax,
                       f"{scene.name}: eps_vol on the deformed structure")


def _plot_velocity_profile(path: Path, profile: NDArray, title: str) -> None:
    """Local front velocity against front position (``[[x, v], ...]``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.6), constrained_layout=True)
    ax.plot(profile[:, 0], profile[:, 1], "o-", ms=4)
    ax.set_xlabel("front position along probe [m]")
    ax.set_ylabel("front velocity [m/s]")
    ax.set_title(title)
    fig.savefig(path, dpi=130)
    plt.close(fig)
