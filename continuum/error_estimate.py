"""The front velocity's error estimate: its time part, its mesh part, and how each was found.

``summary.json``'s ``front.velocity_error_estimate`` (relative errors of the front
velocity):

``time``
    From the run: :func:`continuum.timestep.speed_error` of the median per-step error
    estimate of the error-controlled clock (``None`` without ``[solver] accuracy``, or
    when no step was estimated).
``mesh``, ``mesh_method``, ``mesh_measured``, ``mesh_basis``
    How far the mesh puts the velocity from its mesh limit, found as ``[solver]
    mesh_error`` says:

    - the lattice of cells: 0, ``mesh_method = "lattice"``: the elements are the cells,
      there is no finer mesh whose limit the run approximates (the model's own error
      against a resolved sheet is not part of it);
    - ``"model"`` (default): the convergence law of :func:`space_error_estimate`
      at the run's front element size, measured on a strip (``docs/continuum_adapt.md``,
      ``docs/eq5_limit.md``), **not on this run** (``mesh_measured = false``). On a
      front-following mesh whose ``front_size`` was derived from the accuracy it is
      :data:`SPACE_SHARE` of the accuracy by construction, and
      ``mesh_basis`` says so;
    - ``"replay"``: measured on this scene. It runs again with the front's element size
      doubled (``geometry.mesh_size`` on a uniform mesh, ``solver.front_size`` on a
      front-following one, at most ``mesh_size``), the same time control, stop rules and
      end; with the two velocities ``v`` (size ``h``) and ``v_c`` (size ``r h``) and the
      convergence order ``p`` of the law above (the one number taken from the strip), the
      Richardson extrapolation ``v_0 = v - d``, ``d = (v_c - v) / (r^p - 1)``, is the
      mesh limit, and ``|d / v_0|`` this run's mesh error (relative to the limit, as the
      law's). ``mesh_replay`` holds both runs' numbers, ``velocity_limit``, the order and
      the replay's wall time. A replay that fails, stalls without a velocity or
      cannot coarsen gives ``mesh = None`` and says why (``mesh_basis``).
``mesh_model``
    The law's value at ``h`` (``None`` where it has none), beside a measured one.
``total``
    ``time + mesh`` when both are known, else ``None``; ``accuracy`` is the request.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from continuum.scene import Geometry, Scene
from continuum.timestep import speed_error

__all__ = [
    "EQ5_SPACE_ERROR_MODEL",
    "REPLAY_FACTOR",
    "SPACE_ERROR_MODEL",
    "SPACE_SHARE",
    "coarse_scene",
    "convergence_order",
    "mesh_dependence_note",
    "mesh_replay",
    "space_error_estimate",
    "structure_width",
    "velocity_error_estimate",
]

SPACE_SHARE = 2.0 / 3.0  # the share of [solver] accuracy given to the mesh
# front-speed error of the mesh ~ COEFF (h / ell)^ORDER, measured on the 1 m strip
# (docs/continuum_adapt.md): gmsh meshes (adaptive: fitted to eight accuracy runs at
# h = 0.32-0.79 ell, each run's error less its time estimate, COEFF the bound of all
# eight), crossed meshes
SPACE_ERROR_MODEL = {"gmsh": (0.053, 1.35), "crossed": (0.026, 2.0)}
# Eq. 5 without a length: the front speed has a mesh limit v0, approached like
# v = v0 (1 + COEFF (h / w)^ORDER), w the strip's width (Eq. 5's only length). Measured on
# the Fig. 3A strip (docs/eq5_limit.md): gmsh front-following meshes at h_front = 0.025 ..
# 0.003125 m (w / 12 .. w / 96), dt under error control; v0 = 4.100 m/s, order 1.223 (the
# crossed and the lattice's meshes, refined everywhere, extrapolate to 3.4-3.7 m/s: the
# limit is known to 12-16 %)
EQ5_SPACE_ERROR_MODEL = {"gmsh": (17.4, 1.223)}


def structure_width(geometry: Geometry) -> float | None:
    """The width ``w`` of :data:`EQ5_SPACE_ERROR_MODEL`: a rectangle's shorter side [m].

    ``None`` for polygons and unions: the model is measured on a strip, whose width is
    the only length of Eq. 5 there; a branched shape has several.
    """
    if geometry.kind != "rectangle":
        return None
    return float(min(geometry.length, geometry.width))  # type: ignore[type-var]


def space_error_estimate(h_front: float, length: float, mesher: str = "gmsh",
                         width: float | None = None) -> float | None:
    """Relative front-speed error of the mesh, ``COEFF (h / ell)^ORDER``.

    :data:`SPACE_ERROR_MODEL` of the mesher, measured on the 1 m strip at ``h = 0.32 ..
    0.79 ell`` (``docs/continuum_adapt.md``). Without a length (Eq. 5) the speed's mesh
    limit is approached like ``COEFF (h / w)^ORDER`` (:data:`EQ5_SPACE_ERROR_MODEL`, the
    Fig. 3A strip at ``h = w / 12 .. w / 96`` on gmsh meshes, ``docs/eq5_limit.md``) with
    ``width`` the strip's width ``w`` (:func:`structure_width`); ``None`` without a width
    or on another mesher (unmeasured). On the lattice of cells (``mesher = "lattice"``)
    it is 0: the elements are the cells, there is no finer mesh whose limit the run
    approximates (the model's own error against a resolved sheet is not part of this
    estimate).

    >>> round(space_error_estimate(0.025, 0.0, "gmsh", width=0.3), 3)  # 12 across: +83 %
    0.833
    >>> space_error_estimate(0.025, 0.0, "gmsh") is None
    True
    """
    if mesher == "lattice":
        return 0.0
    if length <= 0.0:
        if width is None or mesher not in EQ5_SPACE_ERROR_MODEL:
            return None
        coeff, order = EQ5_SPACE_ERROR_MODEL[mesher]
        return coeff * (h_front / width) ** order
    coeff, order = SPACE_ERROR_MODEL.get(mesher, SPACE_ERROR_MODEL["gmsh"])
    return coeff * (h_front / length) ** order


def mesh_dependence_note(scene: Scene, h_front: float | None) -> str | None:
    """A run's note on how far Eq. 5's front speed is from its mesh limit.

    Only for Eq. 5 on a mesh (``[model] length = 0``, kind ``"continuum"``); ``None``
    for the lattice of cells and the length model. ``h_front``: the front's element size
    of an adaptive run, ``None`` for a uniform mesh (``geometry.mesh_size``). The speed
    converges to a limit like ``h^1.22`` (:data:`EQ5_SPACE_ERROR_MODEL`), so a run on a
    practical mesh is tens of percent above it; the note says by how much where the
    model applies (a strip on a gmsh mesh), and that the error is unmeasured elsewhere.
    """
    if scene.model.lattice is not None or scene.model.length > 0.0:
        return None
    g = scene.geometry
    h = g.mesh_size if h_front is None else h_front
    w = structure_width(g)
    err = space_error_estimate(h, 0.0, g.mesher, w)
    if err is None:
        return (f"Eq. 5 (model.length = 0): the front speed depends on the mesh (it falls "
                f"like h^1.22 towards its limit on a strip, docs/eq5_limit.md); at h = "
                f"{h:g} m on this {g.kind} ({g.mesher}) the mesh part is not estimated: "
                "halve the element size to measure it")
    return (f"Eq. 5 (model.length = 0): the front speed at h = {h:g} m (w / {w / h:.0f}, w = "
            f"{w:g} m) is about {100.0 * err:.0f} % above its mesh limit (17.4 (h / w)^1.223 "
            "on gmsh meshes, the limit known to 12-16 %, docs/eq5_limit.md); set [solver] "
            "accuracy with adapt_mesh to approach it, or report the speed with its mesh")

logger = logging.getLogger(__name__)

REPLAY_FACTOR = 2.0  #: the replay's front element size over the run's


def convergence_order(scene: Scene) -> tuple[float, str]:
    """The mesh convergence order ``p`` of the front velocity, and where it was measured."""
    mesher = scene.geometry.mesher
    if scene.model.length > 0.0:
        _, p = SPACE_ERROR_MODEL.get(mesher, SPACE_ERROR_MODEL["gmsh"])
        return p, (f"the length model's order on {mesher} meshes (1 m strip, "
                   "docs/continuum_adapt.md)")
    _, p = EQ5_SPACE_ERROR_MODEL.get(mesher, EQ5_SPACE_ERROR_MODEL["gmsh"])
    return p, "Eq. 5's order on gmsh meshes (Fig. 3A strip, docs/eq5_limit.md)"


def coarse_scene(scene: Scene, h: float) -> tuple[Scene, float] | None:
    """The scene with its front element size ``h`` doubled, and that size.

    A uniform mesh doubles ``geometry.mesh_size``; a front-following one doubles
    ``solver.front_size``, at most ``geometry.mesh_size`` (``None`` when it cannot grow).
    The replay writes nothing and estimates no mesh error of its own.
    """
    g, s = scene.geometry, scene.solver
    quiet = replace(scene.output, vtu=False, snapshots=())
    if s.adapt_mesh:
        hc = min(REPLAY_FACTOR * h, g.mesh_size)
        if not hc > h * (1.0 + 1e-9):
            return None
        solver = replace(s, front_size=hc, mesh_error="model")
        return replace(scene, solver=solver, output=quiet), hc
    hc = REPLAY_FACTOR * g.mesh_size
    return (replace(scene, geometry=replace(g, mesh_size=hc),
                    solver=replace(s, mesh_error="model"), output=quiet), hc)


def mesh_replay(scene: Scene, h: float, velocity: float, run: Callable[[Scene], Any]
                ) -> dict[str, Any]:
    """Measure the run's mesh error by a replay on a coarser mesh (module docstring).

    ``run(scene)`` simulates a scene (no files) and returns its result (``velocity``,
    ``status``, ``steps``, ``mesh``, ``outcome``). Returns ``mesh_replay``'s record, with
    ``estimate`` (``None`` when nothing was measured) and ``reason`` then.
    """
    t0 = time.perf_counter()
    rec: dict[str, Any] = {"h": h, "velocity": velocity, "estimate": None}
    if not math.isfinite(velocity) or velocity == 0.0:
        return {**rec, "reason": "the run measured no front velocity"}
    coarse = coarse_scene(scene, h)
    if coarse is None:
        return {**rec, "reason": f"the front's size {h:g} m is already the mesh size: no "
                                 "coarser front-following mesh"}
    sc, hc = coarse
    p, where = convergence_order(scene)
    logger.info("mesh error: replaying the scene with the front's element size %g m (twice "
                "the run's %g m)", hc, h)
    quiet = logging.getLogger("continuum")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # the replay's own notes are not the run's
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = run(sc)
    finally:
        quiet.setLevel(level)
    vc = float(res.velocity)
    rec.update(h_coarse=hc, velocity_coarse=vc, order=p, order_from=where,
               status_coarse=str(res.status), steps_coarse=int(res.steps),
               elements_coarse=int(res.mesh.n_elems),
               warnings_coarse=sorted({str(w.message) for w in caught}),
               wall_s=time.perf_counter() - t0)
    if res.outcome.failed or not math.isfinite(vc):
        return {**rec, "reason": f"the replay measured no velocity ({res.status})"}
    r = hc / h
    d = (vc - velocity) / (r**p - 1.0)  # v_h - v_0, Richardson
    limit = velocity - d
    rec["velocity_limit"] = limit
    if not limit * velocity > 0.0:
        return {**rec, "reason": f"the extrapolated mesh limit {limit:.4g} m/s has not the "
                                 "run's sign: the meshes are outside the asymptotic range"}
    rec["estimate"] = abs(d / limit)
    logger.info("mesh error: v = %.4g m/s at h = %g m, %.4g m/s at %g m: %.2g %% (order %g)",
                velocity, h, vc, hc, 100.0 * rec["estimate"], p)
    return rec


def velocity_error_estimate(scene: Scene, time_control: dict[str, Any] | None, h: float,
                            replay: dict[str, Any] | None = None
                            ) -> dict[str, Any] | None:
    """``summary.json``'s ``front.velocity_error_estimate`` (module docstring).

    ``time_control``: the error-controlled clock's report (``None``: fixed dt); ``h``:
    the front's element size (the mesh size, or the front size when adapting);
    ``replay``: :func:`mesh_replay`'s record when ``[solver] mesh_error = "replay"``.
    ``None`` with neither error control nor a replay.
    """
    if time_control is None and replay is None:
        return None
    tc = time_control or {}
    time_part = (None if time_control is None else
                 speed_error(tc.get("error_median"), tc.get("integrator", "backward_euler")))
    g = scene.geometry
    model = space_error_estimate(h, scene.model.length, g.mesher, structure_width(g))
    if scene.model.lattice is not None:
        mesh, method, measured = 0.0, "lattice", False
        basis = "the lattice of cells: the elements are the cells, no mesh error"
    elif replay is not None:
        mesh, method = replay.get("estimate"), "replay"
        measured = mesh is not None
        basis = (f"measured: this scene replayed at h = {replay['h_coarse']:g} m against "
                 f"h = {h:g} m, Richardson with order {replay['order']:g} ("
                 f"{replay['order_from']})" if measured else
                 f"not measured: {replay.get('reason', 'the replay failed')}")
    else:
        mesh, method, measured = model, "model", False
        derived = scene.solver.adapt_mesh and scene.solver.front_size is None
        basis = ("not measured on this run: the convergence law of a strip at the run's "
                 f"front element size {h:g} m" + (
                     f", whose front size was chosen from it to meet {SPACE_SHARE:.3g} of "
                     "the accuracy: this part is that share by construction" if derived
                     else "") if model is not None else
                 f"not measured: no convergence law for this {g.kind} ({g.mesher}) "
                 "(set [solver] mesh_error = \"replay\" to measure it)")
    total = None if mesh is None or time_part is None else mesh + time_part
    return {"time": time_part, "mesh": mesh, "total": total,
            "accuracy": scene.solver.accuracy, "mesh_method": method,
            "mesh_measured": measured, "mesh_basis": basis, "mesh_model": model,
            "mesh_replay": replay}
