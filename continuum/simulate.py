"""Run a scene: mesh, initial state, time stepping with stop rules, observables, files.

The initial state. Every element starts in the open well ``eps_s`` of its own design,
except the elements of the impact region (selected by centroid), which start closed
(``eps = 0``). Such a target strain field is incompatible wherever designs change, so
the initial displacement is its least-squares fit,

    u0 = argmin_u  sum_e A_e |eps(u)_e - eps*_e|^2,   eps*_e = eps_open,e I  or  0,

a linear solve with the rigid-body modes supported. Nothing is held afterwards: from
t = 0 the closed region evolves freely, and a front forms if the released energy
suffices. A homogeneous open structure without impact is exactly an equilibrium.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from continuum.adapt import adapt as adapt_mesh
from continuum.adapt import (
    adapt_summary,
    adapted_properties,
    rebuild_monitors,
    settle_initial,
    space_error_estimate,
)
from continuum.adapt import for_scene as adapt_for_scene
from continuum.mesh import build_mesh, defect_bars, design_lines, element_properties, select
from continuum.model import CSTMesh, ElementProperties, SparsityPattern
from continuum.monitors import MonitorSet
from continuum.observables import (
    Probe,
    fit_velocity,
    front_state,
    remove_rigid_motion,
    steady_mask,
    velocity_profile,
)
from continuum.output import (
    VtuSeries,
    energy_balance,
    plot_front,
    plot_monitors,
    plot_snapshots,
    plot_xt,
    quantity,
)
from continuum.preflight import preflight
from continuum.scene import Scene, SceneError
from continuum.solve import StepFailure, Stepper, rigid_supports
from continuum.timestep import (
    RELAX_FIRST,
    StepOutcome,
    TimeController,
    speed_error,
    time_controller,
)
from core.jsonio import write_json
from core.provenance import samm_version

__all__ = [
    "RunStatus",
    "SimulationResult",
    "SimulationStatus",
    "initial_displacement",
    "simulate",
]

logger = logging.getLogger(__name__)


class SimulationStatus(StrEnum):
    """How a run ended."""

    COMPLETED = "completed"  #: a stop rule or t_end / max_steps was reached
    STALLED = "stalled"  #: the front stopped moving (the scene's ``front_stalled`` rule)
    FAILED = "failed"  #: a step could not be solved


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
    newton_iterations: int
    steps: int
    wall_s: float
    velocity: float
    width: float
    timings: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    monitors: dict[str, Any] = field(default_factory=dict)
    monitor_series: dict[str, NDArray] = field(default_factory=dict)
    velocity_profile: NDArray = field(default_factory=lambda: np.zeros((0, 2)))
    solver_stats: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    velocity_error_estimate: dict[str, float | None] | None = None

    @property
    def status(self) -> str:
        """``"completed"``, ``"stalled"`` or ``"failed: ..."`` (as ``summary.json`` says)."""
        return str(self.outcome)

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
            },
            "monitors": self.monitors,
            "timings": self.timings,
            "mesh": self.info,
            "scene": scene.to_dict(),
            "version": samm_version(),
        }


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


def _initial_target(scene: Scene, mesh: CSTMesh, graded: bool = False
                    ) -> tuple[NDArray, NDArray, ElementProperties]:
    """Target eps_vol per element (0 in the impact, the open well elsewhere).

    Returns the target, the impact mask and the element properties (``graded``: of an
    adapted mesh, whose resolution :mod:`continuum.adapt` checks).
    """
    props = adapted_properties(scene, mesh) if graded else element_properties(scene, mesh)
    xy = mesh.centroids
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
    """The scene's stop rules, evaluated after every step."""

    def __init__(self, scene: Scene, probe: Probe, h: float | None = None) -> None:
        st = scene.stop
        h = scene.geometry.mesh_size if h is None else h  # the front's size when adapting
        self.reach = None
        if st.front_reached == "end":
            self.reach = float(probe.s[-1]) - 2.0 * h
        elif st.front_reached is not None:
            self.reach = float(st.front_reached)
        self.stall_n = st.front_stalled
        self.stall_d = st.stall_distance if st.stall_distance is not None else 0.25 * h
        self.all_switched = st.all_switched
        self.dt = scene.time.dt

    def check(self, positions: list[float], switched_all: bool,
              times: list[float] | None = None) -> tuple[SimulationStatus, str] | None:
        """A stop rule that holds after this step, else ``None``.

        ``times`` (with ``[solver] accuracy``): the stall window is the last
        ``front_stalled`` scene steps of *time* (at least as many steps), so a run of short
        controlled steps (an initial transient) is not taken for a stall.
        """
        x = positions[-1]
        if self.reach is not None and math.isfinite(x) and x >= self.reach:
            return SimulationStatus.COMPLETED, f"front reached {self.reach:.4g} m"
        if self.all_switched and switched_all:
            return SimulationStatus.COMPLETED, "all elements switched"
        n = self.stall_n
        k = None if n is None or len(positions) <= n else len(positions) - (n + 1)
        if k is not None and times is not None:  # the window spans n scene steps of time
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


def simulate(scene: Scene, out_dir: str | Path | None = None, progress: bool = True
             ) -> SimulationResult:
    """Run ``scene``; write its files into ``out_dir`` (when given) as the run goes.

    A step that cannot be solved ends the run with ``status = "failed: ..."`` (naming
    the step, the time and the residual); everything computed so far is returned and
    written.
    """
    t_start = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    pre_notes = preflight(scene)  # mesh-free checks (cost, selectors, lines) first
    t0 = time.perf_counter()
    adapter = adapt_for_scene(scene)  # issue 13: None unless [solver] adapt_mesh
    lines = design_lines(scene) if scene.geometry.mesher == "gmsh" else ()
    mesh = build_mesh(scene.geometry, max_elements=scene.solver.max_elements, lines=lines)
    if adapter is not None:
        def target_of(m: CSTMesh) -> tuple[NDArray, NDArray]:
            # the front of the initial state itself (the least-squares fit smears the
            # imposed jump over about the strip's width), not that of the target
            target, _, pr = _initial_target(scene, m, True)
            g = m.strain(initial_displacement(m, target))
            return 0.5 * (g[0] + g[1]), pr.eps_open

        mesh = adapter.initial_mesh(mesh, target_of)
    t_mesh = time.perf_counter() - t0
    target, closed, props = _initial_target(scene, mesh, adapter is not None)
    pre_notes += [f"regions[{i}]: selects no element, so it changes nothing"
                  for i, r in enumerate(scene.regions)
                  if r.where is not None and not np.any(select(r.where, mesh.centroids))]
    u0 = initial_displacement(mesh, target)
    rho = props.rho if props.rho is not None else 0.0
    bars = defect_bars(scene, mesh, props) if scene.defects else None
    stepper = Stepper(mesh, props, rho, u0, scene.solver.options(), bars=bars)
    if adapter is not None and bars is not None:
        adapter.bar_rest = (mesh, u0)
    if scene.solver.accuracy is not None:  # issue 13: no stiff initial transient to resolve
        settle_initial(stepper)
    info = stepper.info()
    logger.info("scene %r: %d dofs, %s, %d closed elements at t = 0", scene.name,
                info["n_dofs"], "Newmark" if stepper.dynamic else "overdamped (no mass)",
                int(closed.sum()))
    probe_h = 0.5 * (scene.geometry.mesh_size if adapter is None else adapter.settings.h_front)
    probe = Probe(mesh, *_probe_line(scene), spacing=probe_h)
    eo_probe = probe.sample(props.eps_open)
    stops = _Stops(scene, probe, None if adapter is None else adapter.settings.h_front)
    bistable = props.eps_open > 0
    monitors = MonitorSet(scene.monitors, mesh, props, probe)

    def ev_of(g: NDArray) -> NDArray:
        return 0.5 * (g[0] + g[1])

    times, positions, widths, profiles = [0.0], [], [], []
    stored, dissipated, kinetic = [stepper.stored_energy()], [0.0], [stepper.kinetic_energy()]
    ev = ev_of(stepper.g)
    prof = probe.sample(ev)
    fs = front_state(probe.s, prof, eo_probe)
    positions.append(fs.position)
    widths.append(fs.width)
    profiles.append(prof)
    monitors.record(mesh, stepper.u, ev, 0.0)
    vtu = VtuSeries(out) if (out is not None and scene.output.vtu) else None
    snap_times = list(scene.output.snapshots)
    frames: list[tuple[Any, ...]] = []  # (t, u, eps_vol, mesh): meshes change when adapting

    def write_frame(t: float) -> None:
        cells = {"eps_vol": ev, "eps_open": props.eps_open}
        if adapter is not None:
            cells["element_size"] = np.sqrt(2.0 * mesh.area)
        vtu.write(t, mesh, remove_rigid_motion(mesh, stepper.u), cells)  # type: ignore[union-attr]

    def maybe_output(n: int, t: float) -> None:
        if vtu is not None and n % scene.output.every == 0:
            write_frame(t)
        while snap_times and t >= snap_times[0] - 1e-9 * scene.time.dt:
            snap_times.pop(0)
            frames.append((t, remove_rigid_motion(mesh, stepper.u), ev.copy(), mesh))

    maybe_output(0, 0.0)
    dt, t_end = scene.time.dt, scene.time.t_end
    n_steps = min(scene.time.max_steps, math.ceil(t_end / dt - 1e-9))
    # issue 13: error-controlled dt ([solver] accuracy) and front-following remeshing
    clock = time_controller(stepper, dt, scene.solver.accuracy, RELAX_FIRST)
    if clock is not None:
        n_steps = scene.time.max_steps
    t_now = 0.0
    tc_stats = {"rejected": 0, "failed": 0, "not_met": 0, "errors": []}
    status, reason = RunStatus(SimulationStatus.COMPLETED), f"reached t_end = {t_end:g} s"
    newton_total = 0
    timing = {"mesh": t_mesh, "assemble": 0.0, "factor": 0.0, "solve": 0.0, "energy": 0.0}
    stats: dict[str, Any] = {"modified_iterations": 0, "factorisations": 0, "backtracks": 0,
                             "cutbacks": 0, "steps_cut": 0, "min_dt": dt}
    step = 0
    bar = tqdm(total=n_steps, desc=scene.name, unit="step", disable=None if progress else True,
               leave=False)
    try:
        with threadpool_limits(limits=1):
            for step in range(1, n_steps + 1):
                if clock is None:
                    t = step * dt
                elif t_now >= t_end * (1.0 - 1e-12):
                    step -= 1
                    break
                try:
                    if clock is None:
                        rec, diss = stepper.step(dt)
                    else:
                        oc = clock.step(t_end - t_now)
                        rec, diss = oc.record, oc.dissipated
                        t = t_now = t_now + oc.dt
                        _count(tc_stats, oc)
                except StepFailure as exc:
                    if clock is not None:
                        t = t_now + clock.dt_next
                    status = RunStatus(SimulationStatus.FAILED,
                                       f"step {step} (t = {t:.6g} s) could not be solved: "
                                       f"{exc} (residual {exc.residual:.3e})")
                    reason = "solver failure"
                    logger.error("%s", status)
                    step -= 1
                    break
                newton_total += rec.iterations
                timing["assemble"] += rec.t_assemble
                timing["factor"] += rec.t_factor
                timing["solve"] += rec.t_solve
                timing["energy"] += rec.t_energy
                stats["modified_iterations"] += rec.modified
                stats["factorisations"] += rec.factorisations
                stats["backtracks"] += rec.backtracks
                stats["cutbacks"] += rec.cutbacks
                stats["steps_cut"] += int(rec.min_dt < (dt if clock is None else oc.dt)
                                          * (1 - 1e-12))
                stats["min_dt"] = min(stats["min_dt"], rec.min_dt)
                ev = ev_of(stepper.g)
                prof = probe.sample(ev)
                fs = front_state(probe.s, prof, eo_probe)
                times.append(t)
                positions.append(fs.position)
                widths.append(fs.width)
                profiles.append(prof)
                stored.append(stepper.stored_energy())
                dissipated.append(dissipated[-1] + diss)
                kinetic.append(stepper.kinetic_energy())
                monitors.record(mesh, stepper.u, ev, t)
                maybe_output(step, t)
                front_xy = None if adapter is None else adapter.due(mesh, ev, props)
                if front_xy is not None:  # issue 13: remesh, transfer, rebuild the probes
                    mesh, props, stepper, _hist = adapt_mesh(
                        adapter, t, front_xy, stepper, None if clock is None else clock.x_old)
                    if clock is not None:
                        clock.rebind(stepper, None, relax=True)  # relax, then doubling
                    ev = ev_of(stepper.g)
                    probe = Probe(mesh, *_probe_line(scene), spacing=probe_h)
                    eo_probe = probe.sample(props.eps_open)
                    bistable = props.eps_open > 0
                    monitors = rebuild_monitors(monitors, scene, mesh, props, probe)
                bar.update(1)
                if n_steps >= 10 and step % max(1, n_steps // 10) == 0:
                    logger.info("step %d/%d t = %.4g s front at %s, %d Newton its",
                                step, n_steps, t, quantity(fs.position, "m"), rec.iterations)
                switched_all = bool(np.all(ev[bistable] < 0.5 * props.eps_open[bistable]))
                hit = stops.check(positions, switched_all, None if clock is None else times)
                if hit is not None:
                    status, reason = RunStatus(hit[0]), hit[1]
                    break
            else:
                if n_steps < math.ceil(t_end / dt - 1e-9) or clock is not None:
                    reason = f"reached max_steps = {scene.time.max_steps}"
    finally:
        bar.close()
    if vtu is not None and (not vtu.entries or vtu.entries[-1][0] < times[-1]):
        write_frame(times[-1])  # the final state, always
    if clock is not None:
        status = _time_control_summary(clock, tc_stats, stats, status)
    if adapter is not None:
        stats["adapt"] = adapt_summary(adapter, info["n_elems"])
    v_err = _velocity_error_estimate(scene, stats, adapter)
    T = np.asarray(times)
    X = np.asarray(positions)
    Wd = np.asarray(widths)
    velocity, n_fit = fit_velocity(T, X)
    steady = steady_mask(X)
    width = float(np.nanmedian(Wd[steady])) if np.any(steady & np.isfinite(Wd)) else float("nan")
    notes = pre_notes + _diagnose(velocity, n_fit, width, stats, scene,
                                  None if adapter is None else adapter.settings.h_front)
    for note in notes:
        logger.warning("%s", note)
    result = SimulationResult(
        outcome=status, stop_reason=reason, mesh=mesh, props=props, u=stepper.u.copy(),
        eps_vol=ev, times=T, front_positions=X, front_widths=Wd, probe_s=probe.s,
        profiles=np.asarray(profiles), stored_energy=np.asarray(stored),
        dissipated=np.asarray(dissipated), kinetic=np.asarray(kinetic),
        newton_iterations=newton_total, steps=step, wall_s=time.perf_counter() - t_start,
        velocity=velocity, width=width, timings=timing, info=info,
        monitors=monitors.summary(T), monitor_series=monitors.series(),
        velocity_profile=velocity_profile(T, X), solver_stats=stats, notes=notes,
        velocity_error_estimate=v_err,
    )
    logger.info("%s after %d steps (%s): v = %s, width = %s, %.3g s wall", status, step,
                reason, quantity(velocity, "m/s"), quantity(width, "m"), result.wall_s)
    if out is not None:
        _write_outputs(out, scene, result, frames)
    return result


def _velocity_error_estimate(scene: Scene, stats: dict[str, Any], adapter: Any
                             ) -> dict[str, float | None] | None:
    """Relative error estimate of ``front.velocity``: time part, mesh part, their sum.

    Time: :func:`continuum.timestep.speed_error` of the median per-step estimate (the
    front-speed error per estimate measured in ``docs/continuum_adapt.md``). Mesh:
    :func:`continuum.adapt.space_error_estimate` with a length (``h``: the front size
    when adapting, else the mesh size); ``None`` parts are unknown. ``None`` without
    accuracy control.
    """
    tc = stats.get("time_control")
    if tc is None:
        return None
    h = scene.geometry.mesh_size if adapter is None else adapter.settings.h_front
    space = space_error_estimate(h, scene.model.length, scene.geometry.mesher)
    time_part = speed_error(tc.get("error_median"))
    total = None if space is None or time_part is None else space + time_part
    return {"time": time_part, "mesh": space, "total": total, "accuracy": scene.solver.accuracy}


def _count(tc: dict[str, Any], oc: StepOutcome) -> None:
    tc["rejected"] += oc.rejected
    tc["failed"] += oc.failed
    tc["not_met"] += int(not oc.met)
    tc["errors"].append(oc.error)


def _time_control_summary(clock: TimeController, tc: dict[str, Any], stats: dict[str, Any],
                          status: RunStatus) -> RunStatus:
    """``solver.time_control`` in the summary; a missed tolerance is told in the status."""
    err = np.asarray(tc["errors"], dtype=float)
    fin = err[np.isfinite(err)]
    c = clock.control
    stats["time_control"] = {
        "tolerance": c.tolerance, "dt_max": c.dt_max, "dt_min": c.dt_min,
        "relax_first": c.relax_first * c.dt_max,
        "rejected": tc["rejected"], "failed": tc["failed"], "not_met": tc["not_met"],
        "error_max": float(fin.max()) if fin.size else None,
        "error_median": float(np.median(fin)) if fin.size else None,
    }
    if tc["not_met"] and not status.failed:
        msg = (f"{tc['not_met']} steps at dt_min = {c.dt_min:.3g} s missed the time "
               f"tolerance {c.tolerance:g} (largest estimate {float(fin.max()):.3g})")
        logger.warning("%s", msg)
        status = RunStatus(status.code, (status.message + "; " if status.message else "") + msg)
    return status


FRONT_MIN_ELEMENTS = 3.0  # a front narrower than this many elements is mesh-dominated


def _diagnose(velocity: float, n_fit: int, width: float, stats: dict[str, Any],
              scene: Scene, h_front: float | None = None) -> list[str]:
    """Plain-language notes on numbers a user should not take at face value."""
    notes = []
    if not math.isfinite(velocity):
        notes.append(f"front.velocity is null: only {n_fit} front positions lie in the steady "
                     "window (the front crossed too fast for dt, never formed, or stopped)")
    h = scene.geometry.mesh_size if h_front is None else h_front
    if math.isfinite(width) and width < FRONT_MIN_ELEMENTS * h:
        notes.append(f"the front spans {width / h:.1f} elements (< {FRONT_MIN_ELEMENTS:g}): its "
                     "velocity is mesh-dominated and a stall may be mesh pinning; refine the mesh")
    if stats["steps_cut"]:
        notes.append(f"{stats['steps_cut']} steps needed sub-steps (smallest dt "
                     f"{stats['min_dt']:.3g} s): the scene's dt is too large for Newton there")
    return notes


def _write_outputs(out: Path, scene: Scene, res: SimulationResult,
                   frames: list[tuple[Any, ...]]) -> None:
    write_json(out / "summary.json", res.summary(scene))
    np.savez_compressed(out / "history.npz", t=res.times, front=res.front_positions,
                        width=res.front_widths, probe_s=res.probe_s, profiles=res.profiles,
                        stored=res.stored_energy, dissipated=res.dissipated, kinetic=res.kinetic,
                        **{f"monitor_{k}": v for k, v in res.monitor_series.items()})
    vmax = float(max(np.max(res.props.eps_open), 1e-12)) * 1.1
    if scene.output.xt:
        plot_xt(out / "xt.png", res.probe_s, res.times, res.profiles,
                f"{scene.name}: eps_vol along the probe line")
        plot_front(out / "front.png", res.times, res.front_positions, res.velocity,
                   f"{scene.name}: front position")
        if res.velocity_profile.shape[0] >= 2:
            _plot_velocity_profile(out / "velocity.png", res.velocity_profile,
                                  f"{scene.name}: front velocity along the probe")
    plain = {k: v for k, v in res.monitor_series.items()
             if res.monitors[k]["kind"] != "profile"}
    if plain:
        plot_monitors(out / "monitors.png", res.times, plain, res.monitors,
                      f"{scene.name}: monitors")
    for k, v in res.monitor_series.items():
        if res.monitors[k]["kind"] == "profile":
            plot_xt(out / f"profile_{k}.png", np.asarray(res.monitors[k]["s"]), res.times, v,
                    f"{scene.name}: eps_vol along monitor {k!r}")
    if frames:
        plot_snapshots(out / "snapshots.png", res.mesh, frames, vmax,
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
