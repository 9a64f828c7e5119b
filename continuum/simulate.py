"""Run a scene: mesh, initial state, time stepping with stop rules, observables, files.

The run is one loop over a :class:`continuum.clock.Clock` (fixed or error-controlled
steps) on a :class:`continuum.mesh_state.MeshState` (mesh, stepper, probe, monitors),
which :func:`continuum.mesh_state.mesh_state` builds at the start and after each remesh
of a front-following mesh; the initial state is described in :mod:`continuum.mesh_state`.
What a run returns and writes (:class:`continuum.result.SimulationResult`,
:func:`continuum.result.write_outputs`) is in :mod:`continuum.result`; this module
exports those names too.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from continuum.clock import DT_REDUCTIONS, Clock, CoarseTimeStep, clock_for
from continuum.error_estimate import mesh_dependence_note, mesh_replay, velocity_error_estimate
from continuum.history import History, Note, NoteCode, SolverStats, deferred_interrupts
from continuum.mesh import defect_bars, select
from continuum.mesh_state import (
    Meshing,
    MeshState,
    initial_displacement,
    initial_target,
    mesh_state,
    meshing_for,
)
from continuum.observables import (
    Probe,
    fit_velocity,
    remove_rigid_motion,
    steady_mask,
    velocity_profile,
)
from continuum.output import VtuSeries, energy_balance, energy_check, quantity
from continuum.preflight import preflight
from continuum.result import (
    RunStatus,
    SimulationInterrupted,
    SimulationResult,
    SimulationStatus,
    write_outputs,
)
from continuum.scene import Scene
from continuum.solve import StepFailure, Stepper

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


class _Frames:
    """VTU frames (every ``output.every`` steps and the last) and the snapshots to plot."""

    def __init__(self, scene: Scene, out: Path | None, meshing: Meshing) -> None:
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

    meshing: Meshing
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
    meshing = meshing_for(scene)
    t0 = time.perf_counter()
    mesh = meshing.initial(scene)
    t_mesh = time.perf_counter() - t0
    target, closed, props = initial_target(scene, mesh, meshing)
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
        write_outputs(out, scene, result)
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
