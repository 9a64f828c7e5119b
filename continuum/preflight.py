"""Checks of a scene that need no mesh, run before meshing (cost, selectors, lines).

:func:`preflight` is what ``samm simulate`` (and :func:`continuum.simulate.simulate`)
runs after :func:`continuum.scene.load_scene` and before gmsh: the mesh's size from the
geometry's area and ``mesh_size`` against the limit (``[solver] max_elements``), and
the impact boxes, monitor points and lines, the probe line and the defect polylines
against the structure's outline. What would otherwise be found after meshing (or never:
an impact that closes no element) is a :class:`continuum.scene.SceneError` here.
"""

from __future__ import annotations

import itertools

import numpy as np

from continuum.scene import Box, Geometry, Scene, SceneError

__all__ = ["MIN_ACCURACY", "MIN_LENGTH_RESOLUTION", "preflight"]

# the smallest [solver] accuracy accepted: backward Euler's steps grow like 1 / accuracy
# (the 3 m lattice strip took 4216 steps at 0.03, docs/continuum_adapt.md), so 1e-3 is
# about 130 000 steps, past the default time.max_steps; below it a run would only spend
# its max_steps at the smallest step and stop short of t_end
MIN_ACCURACY = 1e-3
# the smallest [model] length accepted, as a fraction of the element size that carries the
# front (front_size, or the uniform mesh_size): a length model 100x finer than its mesh
# has no resolved gradient term, yet its coupled phi field still changes the front: it
# is neither the length model nor Eq. 5 (length = 0)
MIN_LENGTH_RESOLUTION = 0.01


def _line_hits(geom: Geometry, pts: tuple[tuple[float, float], ...], tol: float) -> bool:
    """Whether the polyline ``pts`` passes through the structure (within ``tol``)."""
    s = np.linspace(0.0, 1.0, 401)
    for a, b in itertools.pairwise(pts):
        xy = np.vstack([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])])
        if np.any(geom.contains(xy, tol)):
            return True
    return False


def _box_hits(geom: Geometry, box: Box) -> bool:
    """Whether the selector's box overlaps the structure's bounding box."""
    x0, y0, x1, y1 = geom.bounds
    return not (box.x_max < x0 or box.x_min > x1 or box.y_max < y0 or box.y_min > y1)


def _check_time(scene: Scene) -> list[str]:
    """The accuracy's lower bound (:class:`SceneError`); a note when steps run out."""
    acc, tm = scene.solver.accuracy, scene.time
    if acc is not None and acc < MIN_ACCURACY:
        raise SceneError(
            f"solver.accuracy: must be in [{MIN_ACCURACY:g}, 0.5], got {acc:g} (the error "
            f"control's steps grow like 1 / accuracy: at {MIN_ACCURACY:g} a front run takes "
            f"of order 1e5 steps)")
    if acc is None and tm.t_end / tm.dt > tm.max_steps:
        return [f"time.max_steps = {tm.max_steps}: t_end / dt = {tm.t_end / tm.dt:.4g} steps "
                f"are needed to reach time.t_end = {tm.t_end:g} s; the run stops at t = "
                f"{tm.max_steps * tm.dt:.4g} s"]
    return []


def _check_length(scene: Scene) -> None:
    """Refuse a ``[model] length`` far below the element size in the front."""
    ell, s = scene.model.length, scene.solver
    if not ell > 0.0:
        return
    if s.front_size is not None:
        h, what = s.front_size, "solver.front_size"
    elif not s.adapt_mesh:
        h, what = scene.geometry.mesh_size, "geometry.mesh_size"
    else:  # the front's size follows from the length itself
        return
    if ell < MIN_LENGTH_RESOLUTION * h:
        raise SceneError(
            f"model.length: {ell:g} m is below {MIN_LENGTH_RESOLUTION:g} x {what} = {h:g} m: "
            "the gradient term cannot be resolved on this mesh (the run would be neither "
            "the length model nor Eq. 5); use length = 0 for Eq. 5, or an element size "
            "of order the length (adapt_mesh takes it from the length)")


def preflight(scene: Scene, max_elements: int | None = None) -> list[str]:
    """The checks that need no mesh, run before meshing; returns warnings for the summary.

    Raises :class:`SceneError` when the mesh would exceed ``max_elements`` (default the
    scene's ``[solver] max_elements``), when ``[solver] accuracy`` is below
    :data:`MIN_ACCURACY`, when ``[model] length`` is below :data:`MIN_LENGTH_RESOLUTION`
    times the element size in the front, or when an impact, a monitor point, the probe,
    a profile line or a defect lies outside the structure. Snapshot times past ``t_end``
    are a warning (harmless, but likely a typo), and so is a fixed ``dt`` whose ``t_end / dt`` steps
    exceed ``time.max_steps`` (the run would stop short of ``t_end``); regions that
    select nothing are noted by :func:`continuum.simulate.simulate` once the mesh exists.
    """
    g, notes = scene.geometry, []
    notes += _check_time(scene)
    _check_length(scene)
    limit = scene.solver.max_elements if max_elements is None else int(max_elements)
    n = g.estimated_elements()
    if n > limit and scene.model.lattice is not None:
        raise SceneError(
            f"model.cell_size = {g.mesh_size:g}: the lattice would have about {n:,} cells "
            f"(area {g.area:.4g} m^2), more than the limit {limit:,}; raise [solver] "
            f"max_elements (samm simulate --max-elements) if you mean it")
    if n > limit:
        raise SceneError(
            f"geometry.mesh_size = {g.mesh_size:g}: the mesh would have about {n:,} triangles "
            f"(area {g.area:.4g} m^2), more than the limit {limit:,}; coarsen mesh_size or "
            f"raise [solver] max_elements (samm simulate --max-elements) if you mean it")
    h = g.mesh_size
    for i, box in enumerate(scene.impact):
        if not _box_hits(g, box):
            where = f"impact[{i}]" if len(scene.impact) > 1 else "impact"
            raise SceneError(f"{where}: the box {box.to_dict()} lies outside the structure "
                             f"(bounds {list(g.bounds)}); it would close no element")
    for i, m in enumerate(scene.monitors):
        if m.at is not None and not bool(g.contains([[m.at[0]], [m.at[1]]], h)[0]):
            raise SceneError(f"monitors[{i}].at: point {list(m.at)} lies outside the structure "
                             f"(bounds {list(g.bounds)})")
        if m.line is not None and not _line_hits(g, m.line, 0.5 * h):
            raise SceneError(f"monitors[{i}].line: the line does not run through the structure")
    if scene.output.probe is not None and not _line_hits(g, scene.output.probe, 0.5 * h):
        raise SceneError(f"output.probe: the line {[list(p) for p in scene.output.probe]} does "
                         "not run through the structure")
    for i, d in enumerate(scene.defects):
        if not _line_hits(g, d.polyline, 0.5 * h):
            raise SceneError(f"defects[{i}].polyline: it does not pass through the structure")
    late = [t for t in scene.output.snapshots if t > scene.time.t_end]
    if late:
        notes.append(f"output.snapshots: times {late} lie past time.t_end = "
                     f"{scene.time.t_end:g} s and are never drawn")
    return notes
