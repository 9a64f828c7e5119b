"""Structures: gmsh meshes of scene geometries, and per-element regions and designs.

Regions are assigned by element centroid, so that a rule (a box, a polygon, a grading
along x or y) is evaluated once per element and the mesher needs no knowledge of the
designs.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import reverse_cuthill_mckee

from continuum.gradient import check_resolution, gradient_term
from continuum.lattice import Lattice, lattice_cells
from continuum.model import CSTMesh, ElementProperties
from continuum.scene import (
    DEFAULT_MAX_ELEMENTS,
    Geometry,
    Grading,
    Region,
    Scene,
    SceneError,
)
from continuum.scene_shapes import select
from core.gmsh_session import gmsh_session
from fitting import DoubleWell, DoubleWellError

__all__ = [
    "Segment",
    "build_mesh",
    "defect_bars",
    "design_lines",
    "element_properties",
    "quiet_gmsh_session",
    "rcm_order",
    "select",
    "straddling_elements",
]

logger = logging.getLogger(__name__)

DEFECT_STIFFNESS_FACTOR = 1000.0  # default bar EA = factor * mu * mesh_size [N/m]
ON_LINE_RTOL = 1e-6  # a node lies on an embedded line within this fraction of its edge

Segment = tuple[tuple[float, float], tuple[float, float]]


@contextlib.contextmanager
def quiet_gmsh_session() -> Iterator[object]:
    """:func:`core.gmsh_session.gmsh_session` with gmsh's terminal output off."""
    with gmsh_session(interruptible=False) as gmsh:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.Verbosity", 1)
        yield gmsh


def add_geometry(occ: Any, geom: Geometry, lines: tuple[Segment, ...] = ()) -> None:
    """The scene's shape in gmsh's OCC kernel (:meth:`Shape.add_to_gmsh`), synchronised.

    ``lines`` (:func:`design_lines`) are embedded: the surfaces are fragmented by them, so
    the mesh has element edges along every line; the parts of a line outside the shape
    (free curves after the fragment) are removed.
    """
    import gmsh

    geom.shape.add_to_gmsh(occ)
    if lines:
        surfaces = occ.getEntities(2)
        curves = [(1, occ.addLine(occ.addPoint(a[0], a[1], 0.0), occ.addPoint(b[0], b[1], 0.0)))
                  for a, b in lines]
        occ.fragment(surfaces, curves)
        occ.synchronize()
        free = [(1, c) for _, c in gmsh.model.getEntities(1)
                if len(gmsh.model.getAdjacencies(1, c)[0]) == 0]
        if free:
            occ.remove(free, recursive=True)
        free_pts = [(0, q) for _, q in gmsh.model.getEntities(0)
                    if len(gmsh.model.getAdjacencies(0, q)[0]) == 0]
        if free_pts:
            occ.remove(free_pts)
    occ.synchronize()


def read_triangles(gmsh: Any, what: str = "meshing") -> tuple[NDArray, NDArray]:
    """Nodes ``(2, n)`` and triangles ``(3, m)`` of gmsh's current 2D mesh, unused nodes dropped.

    Raises :class:`SceneError` (naming ``what``) when gmsh produced no triangles.
    """
    tags, coords, _ = gmsh.model.mesh.getNodes()
    etypes, _, enodes = gmsh.model.mesh.getElements(2)
    if 2 not in list(etypes):
        raise SceneError(f"geometry: gmsh produced no triangles while {what} (is the shape "
                         "degenerate?)")
    tri = np.asarray(enodes[list(etypes).index(2)], dtype=np.int64).reshape(-1, 3)
    index = np.full(int(np.max(tags)) + 1, -1, dtype=np.int64)
    index[np.asarray(tags, dtype=np.int64)] = np.arange(len(tags))
    p = np.asarray(coords).reshape(-1, 3)[:, :2].T.copy()
    t = index[tri].T
    used = np.unique(t)
    if used.size != p.shape[1]:  # drop geometry-only nodes
        remap = np.full(p.shape[1], -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        p, t = p[:, used], remap[t]
    return p, t


def _gmsh_mesh(geom: Geometry, lines: tuple[Segment, ...] = ()) -> tuple[NDArray, NDArray]:
    with quiet_gmsh_session() as gmsh:
        gmsh.model.add("structure")  # type: ignore[attr-defined]
        add_geometry(gmsh.model.occ, geom, lines)  # type: ignore[attr-defined]
        gmsh.option.setNumber("Mesh.MeshSizeMin", geom.mesh_size)  # type: ignore[attr-defined]
        gmsh.option.setNumber("Mesh.MeshSizeMax", geom.mesh_size)  # type: ignore[attr-defined]
        gmsh.option.setNumber("Mesh.Algorithm", 6)  # type: ignore[attr-defined]  # Frontal-Delaunay
        gmsh.model.mesh.generate(2)  # type: ignore[attr-defined]
        return read_triangles(gmsh)


def _crossed_mesh(length: float, width: float, h: float) -> tuple[NDArray, NDArray]:
    nx = max(1, round(length / h))
    ny = max(1, round(width / h))
    xs, ys = np.linspace(0.0, length, nx + 1), np.linspace(0.0, width, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    corner = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    cx, cy = np.meshgrid(0.5 * (xs[:-1] + xs[1:]), 0.5 * (ys[:-1] + ys[1:]), indexing="ij")
    centre = corner.size + np.arange(nx * ny).reshape(nx, ny)
    p = np.vstack([np.concatenate([X.ravel(), cx.ravel()]),
                   np.concatenate([Y.ravel(), cy.ravel()])])
    a, b = corner[:-1, :-1].ravel(), corner[1:, :-1].ravel()
    c, d = corner[1:, 1:].ravel(), corner[:-1, 1:].ravel()
    m = centre.ravel()
    t = np.hstack([np.vstack([a, b, m]), np.vstack([b, c, m]), np.vstack([c, d, m]),
                   np.vstack([d, a, m])])
    return p, t


def _crossed_union(rects: tuple[tuple[float, float, float, float], ...], h: float
                   ) -> tuple[NDArray, NDArray]:
    """Crossed meshes of grid-aligned rectangles, glued at their shared nodes."""
    ps, ts, off = [], [], 0
    for x0, y0, x1, y1 in rects:
        p, t = _crossed_mesh(x1 - x0, y1 - y0, h)
        p = p + np.array([[x0], [y0]])
        ps.append(p)
        ts.append(t + off)
        off += p.shape[1]
    p = np.hstack(ps)
    t = np.hstack(ts)
    key = np.round(p / (0.25 * h)).astype(np.int64)  # nodes sit on a quarter-h grid
    _, first, inv = np.unique(key.T, axis=0, return_index=True, return_inverse=True)
    p, t = p[:, first], inv.ravel()[t]
    cent = np.round(p[:, t].mean(axis=1) / (0.25 * h)).astype(np.int64)  # overlapping cells
    _, keep = np.unique(cent.T, axis=0, return_index=True)
    return p, t[:, np.sort(keep)]


def rcm_order(p: NDArray, t: NDArray) -> tuple[NDArray, NDArray]:
    """Renumber nodes by reverse Cuthill-McKee: gmsh's order makes SuperLU 2-3x slower."""
    n = p.shape[1]
    rows = np.repeat(t, 3, axis=0).reshape(-1)
    cols = np.tile(t, (3, 1)).reshape(-1)
    adj = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
    perm = reverse_cuthill_mckee(adj, symmetric_mode=True)
    inv = np.empty(n, dtype=np.int64)
    inv[perm] = np.arange(n)
    return p[:, perm], inv[t]


def build_mesh(geom: Geometry, max_elements: int | None = DEFAULT_MAX_ELEMENTS,
               lines: tuple[Segment, ...] = (), *, lattice: Lattice | None = None) -> CSTMesh:
    """Mesh a scene geometry with constant-strain triangles.

    ``max_elements``: refuse (:class:`SceneError`, before any allocation) a geometry whose
    estimated mesh (:meth:`Geometry.estimated_elements`) has more triangles; ``None``: no
    limit. ``lines``: segments the gmsh mesh must have element edges along (the scene's
    :func:`design_lines`); a crossed mesh ignores them (its designs are laid out on its
    cells). ``lattice``: the lattice model's cells (``scene.model.lattice``), required for
    a geometry whose mesher is ``"lattice"`` and refused for any other.
    """
    if (geom.mesher == "lattice") != (lattice is not None):
        raise SceneError("lattice: a geometry with mesher = 'lattice' is meshed by its "
                         "model's lattice and no other geometry is; pass "
                         "build_mesh(scene.geometry, lattice=scene.model.lattice)")
    if max_elements is not None and geom.estimated_elements() > max_elements:
        raise SceneError(f"geometry.mesh_size = {geom.mesh_size:g}: about "
                         f"{geom.estimated_elements():,} triangles, more than the limit "
                         f"{max_elements:,} ([solver] max_elements)")
    sites = None
    if lattice is not None:
        p, t, sites = lattice_cells(lattice, geom.bounds, geom.contains)
        if t.shape[1] == 0:
            raise SceneError(f"model.cell_size = {geom.mesh_size:g}: no whole "
                             f"{lattice.unit.value} of the lattice has its centroid in "
                             "the geometry; the cells are too large for the structure")
    elif geom.mesher == "crossed" and geom.kind == "union":
        p, t = _crossed_union(geom.rectangles or (), geom.mesh_size)  # type: ignore[arg-type]
    elif geom.mesher == "crossed":
        p, t = _crossed_mesh(float(geom.length), float(geom.width), geom.mesh_size)
    else:
        p, t = _gmsh_mesh(geom, lines)
    p, t = rcm_order(p, t)
    mesh = CSTMesh.from_arrays(p, t, sites)
    if lattice is not None:
        logger.info("lattice: %d cells (blocks of side L = %g m, R1 at %g deg, whole %s "
                    "units), %d nodes", mesh.n_elems, geom.mesh_size, lattice.orientation,
                    lattice.unit.value, mesh.n_nodes)
    else:
        logger.info("mesh: %d nodes, %d triangles (%s, h = %g m)", mesh.n_nodes,
                    mesh.n_elems, geom.mesher, geom.mesh_size)
    return mesh


def _extent(reg: Region, scene: Scene, axis: str) -> tuple[float, float]:
    """The region's extent along ``axis`` (its box clipped to the structure's bounds)."""
    x0, y0, x1, y1 = scene.geometry.bounds
    if reg.where is None:
        return (x0, x1) if axis == "x" else (y0, y1)
    w = reg.where
    if axis == "x":
        return max(w.x_min, x0), min(w.x_max, x1)
    return max(w.y_min, y0), min(w.y_max, y1)


def _section_mix(g: Grading, s: NDArray, other: NDArray, lo2: float, hi2: float,
                 layer_width: float) -> NDArray:
    """Grading parameter with ``g.sections`` alternating sections along the other axis."""
    n_sec = g.sections
    sec_len = (hi2 - lo2) / n_sec
    k = np.clip(np.floor((other - lo2) / sec_len), 0, n_sec - 1).astype(int)
    flip = (k % 2) == 1
    out = np.where(flip, 1.0 - s, s)
    if g.smoothing == 0:
        return out
    width = g.smoothing_width if g.smoothing_width is not None else g.smoothing * layer_width
    for b in range(1, n_sec):  # boundary between sections b - 1 and b
        xb = lo2 + b * sec_len
        z = (other - (xb - 0.5 * width)) / width
        inside = (z >= 0.0) & (z < 1.0)
        step = np.floor(z[inside] * g.smoothing)
        f = (np.clip(step, 0, g.smoothing - 1) + 1.0) / (g.smoothing + 1.0)
        left = s[inside] if (b - 1) % 2 == 0 else 1.0 - s[inside]
        right = 1.0 - left
        out[inside] = (1.0 - f) * left + f * right
    return out


def _graded_coeffs(reg: Region, scene: Scene, xy: NDArray, mask: NDArray) -> NDArray:
    g = reg.grading
    assert g is not None
    a, b = scene.designs[g.start], scene.designs[g.end]
    n = max(len(a.coeffs), len(b.coeffs))
    ca = np.pad(np.asarray(a.coeffs), (0, n - len(a.coeffs)))
    cb = np.pad(np.asarray(b.coeffs), (0, n - len(b.coeffs)))
    coord = xy[0] if g.along == "x" else xy[1]
    lo_d, hi_d = _extent(reg, scene, g.along)
    lo = g.lo if g.lo is not None else lo_d
    hi = g.hi if g.hi is not None else hi_d
    s = np.clip((coord[mask] - lo) / (hi - lo), 0.0, 1.0)
    if g.layers >= 2:
        s = np.minimum(np.floor(s * g.layers), g.layers - 1) / (g.layers - 1)
    if g.sections >= 2:
        other_axis = "y" if g.along == "x" else "x"
        lo2, hi2 = _extent(reg, scene, other_axis)
        other = (xy[1] if other_axis == "y" else xy[0])[mask]
        layer_width = (hi - lo) / max(g.layers, 1)
        s = _section_mix(g, s, other, lo2, hi2, layer_width)
    return ca[:, None] * (1.0 - s) + cb[:, None] * s


def _clip_segment(a: tuple[float, float], b: tuple[float, float],
                  bounds: tuple[float, float, float, float]) -> Segment | None:
    """The part of the segment ``a b`` inside the box ``bounds`` (Liang-Barsky), or ``None``."""
    x0, y0, x1, y1 = bounds
    dx, dy = b[0] - a[0], b[1] - a[1]
    t0, t1 = 0.0, 1.0
    for p, q in ((-dx, a[0] - x0), (dx, x1 - a[0]), (-dy, a[1] - y0), (dy, y1 - a[1])):
        if p == 0.0:
            if q < 0.0:
                return None
        elif p < 0.0:
            t0 = max(t0, q / p)
        else:
            t1 = min(t1, q / p)
    if t1 <= t0:
        return None
    return ((a[0] + t0 * dx, a[1] + t0 * dy), (a[0] + t1 * dx, a[1] + t1 * dy))


def _section_cuts(g: Grading, lo2: float, hi2: float, layer_width: float) -> list[float]:
    """Coordinates (along the other axis) where :func:`_section_mix` changes the design."""
    sec_len = (hi2 - lo2) / g.sections
    if g.smoothing == 0:
        return [lo2 + b * sec_len for b in range(1, g.sections)]
    width = g.smoothing_width if g.smoothing_width is not None else g.smoothing * layer_width
    return [lo2 + b * sec_len - 0.5 * width + j * width / g.smoothing
            for b in range(1, g.sections) for j in range(g.smoothing + 1)]


def design_lines(scene: Scene) -> tuple[Segment, ...]:
    """Every straight line across which the per-element properties can jump.

    The edges of each ``[[regions]]`` box (clipped to the structure's bounds) and of its
    polygon; the layer boundaries of a grading with ``layers``; the section boundaries of
    a grading with ``sections`` (with ``smoothing``: the boundaries of its smoothing
    steps instead, as :func:`_section_mix` assigns them); the defects' polylines. Lines on
    the bounds' edges are left out; parts outside the shape itself are dropped when the
    lines are embedded (:func:`add_geometry`). A gmsh mesh with these lines embedded
    assigns every element one design, as the crossed meshes whose cells the scenes align
    their designs with.

    Returns
    -------
    tuple of Segment
        ``((xa, ya), (xb, yb))`` per line [m], without duplicates.
    """
    bounds = scene.geometry.bounds
    bx0, by0, bx1, by1 = bounds
    segs: list[Segment] = []

    def add(a: tuple[float, float], b: tuple[float, float]) -> None:
        c = _clip_segment(a, b, bounds)
        if c is None:
            return
        (xa, ya), (xb, yb) = c
        on_edge = ((xa == xb and xa in (bx0, bx1)) or (ya == yb and ya in (by0, by1)))
        if not on_edge and math.hypot(xb - xa, yb - ya) > 0.0:
            segs.append(c)

    def across(axis: str, c: float, lo: float, hi: float) -> None:
        """A line ``axis = c`` from ``lo`` to ``hi`` along the other axis."""
        if math.isfinite(c):
            add((c, lo), (c, hi)) if axis == "x" else add((lo, c), (hi, c))

    for reg in (scene.material, *scene.regions):
        xa, xb = _extent(reg, scene, "x")
        ya, yb = _extent(reg, scene, "y")
        if reg.where is not None:
            w = reg.where
            across("x", w.x_min, ya, yb)
            across("x", w.x_max, ya, yb)
            across("y", w.y_min, xa, xb)
            across("y", w.y_max, xa, xb)
            if w.polygon is not None:
                for a, b in zip(w.polygon, (*w.polygon[1:], w.polygon[0]), strict=True):
                    add(a, b)
        g = reg.grading
        if g is None:
            continue
        other = "y" if g.along == "x" else "x"
        lo_d, hi_d = _extent(reg, scene, g.along)
        lo2, hi2 = _extent(reg, scene, other)
        lo = g.lo if g.lo is not None else lo_d
        hi = g.hi if g.hi is not None else hi_d
        if g.layers >= 2:
            for k in range(1, g.layers):
                across(g.along, lo + k * (hi - lo) / g.layers, lo2, hi2)
        if g.sections >= 2:
            for c in _section_cuts(g, lo2, hi2, (hi - lo) / max(g.layers, 1)):
                if lo2 < c < hi2:
                    across(other, c, lo_d, hi_d)
    for d in scene.defects:
        for a, b in itertools.pairwise(d.polyline):
            add(a, b)
    unique: dict[tuple[float, ...], Segment] = {}
    for a, b in segs:
        a, b = min(a, b), max(a, b)
        unique.setdefault(tuple(round(v, 12) for v in (*a, *b)), (a, b))
    return tuple(unique.values())


def straddling_elements(mesh: CSTMesh, lines: tuple[Segment, ...]) -> NDArray:
    """Boolean mask of the elements that a line crosses through their interior.

    An element straddles a segment when the segment's line cuts it into two parts and the
    cut overlaps the segment by more than round-off. A mesh conforms to ``lines``
    (:func:`design_lines`) when no element does.
    """
    p = mesh.p[:, mesh.t]  # (2, 3, n_elems)
    out = np.zeros(mesh.n_elems, dtype=bool)
    for a, b in lines:
        a_, d = np.asarray(a, dtype=float), np.subtract(b, a, dtype=float)
        length = float(np.hypot(*d))
        tang = d / length
        rel = p - a_[:, None, None]
        s = tang[0] * rel[1] - tang[1] * rel[0]  # signed distance from the line
        t = tang[0] * rel[0] + tang[1] * rel[1]  # position along it
        tol = 1e-9 * max(length, float(np.max(np.abs(mesh.p))))
        s = np.where(np.abs(s) <= tol, 0.0, s)
        cut = (s.max(axis=0) > 0.0) & (s.min(axis=0) < 0.0)
        lo = np.full(mesh.n_elems, np.inf)
        hi = np.full(mesh.n_elems, -np.inf)
        for i, j in ((0, 1), (1, 2), (2, 0)):
            cross = s[i] * s[j] < 0.0
            tc = np.where(cross, t[i] + (t[j] - t[i]) * s[i] / np.where(cross, s[i] - s[j], 1.0),
                          np.nan)
            at = np.where(s[i] == 0.0, t[i], np.nan)
            for v in (tc, at):
                lo = np.fmin(lo, v)
                hi = np.fmax(hi, v)
        out |= cut & (np.minimum(hi, length) - np.maximum(lo, 0.0) > tol)
    return out


def element_properties(scene: Scene, mesh: CSTMesh) -> ElementProperties:
    """Per-element coefficients, mu, beta, rho and open-well strain from the scene's regions.

    The base ``[material]`` covers every element; ``[[regions]]`` override it in order.
    Every distinct coefficient set is checked as a :class:`fitting.DoubleWell` (a graded
    blend that loses its second well is reported with the region that made it). With
    ``[model] length > 0`` the micromorphic term (:mod:`continuum.gradient`) is attached,
    and a length too small for the mesh warns (``ResolutionWarning``) here, before any step.
    """
    xy = mesh.selection_points
    n_e = mesh.n_elems
    n_pow = max(len(d.coeffs) for d in scene.designs.values())
    coeffs = np.zeros((n_pow, n_e))
    mu = np.zeros(n_e)
    beta = np.zeros(n_e)
    rho = np.zeros(n_e)
    origin = np.full(n_e, -1)
    for i, reg in enumerate((scene.material, *scene.regions)):
        mask = np.ones(n_e, dtype=bool) if reg.where is None else select(reg.where, xy)
        if not np.any(mask):
            logger.warning("regions[%d]: selects no element", i - 1)
            continue
        if reg.design is not None:
            c = np.asarray(scene.designs[reg.design].coeffs)
            coeffs[:, mask] = 0.0
            coeffs[: c.size, mask] = c[:, None]
        elif reg.grading is not None:
            cg = _graded_coeffs(reg, scene, xy, mask)
            coeffs[:, mask] = 0.0
            coeffs[: cg.shape[0], mask] = cg
        if reg.mu is not None:
            mu[mask] = reg.mu
        if reg.beta is not None:
            beta[mask] = reg.beta
        if reg.rho is not None:
            rho[mask] = reg.rho
        if reg.design is not None or reg.grading is not None:
            origin[mask] = i
    allow_mono = {tuple(d.coeffs) for d in scene.designs.values() if d.allow_monostable}
    uniq, inv = np.unique(coeffs.T, axis=0, return_inverse=True)
    eps_open_u = np.empty(len(uniq))
    for k, row in enumerate(uniq):
        trimmed = tuple(np.trim_zeros(row, "b"))
        try:
            dw = DoubleWell(trimmed, allow_monostable=trimmed in allow_mono)
        except DoubleWellError as exc:
            i = int(origin[np.flatnonzero(inv.ravel() == k)[0]])
            where = "material" if i == 0 else f"regions[{i - 1}]"
            raise SceneError(f"{where}: design of some elements is not admissible: {exc}") from exc
        eps_open_u[k] = dw.eps_open
    eps_open = eps_open_u[inv.ravel()]
    gradient = None
    if scene.model.length > 0.0:
        gradient = gradient_term(coeffs, eps_open, scene.model.length, scene.model.penalty)
        check_resolution(mesh, scene.model.length)
    return ElementProperties(coeffs=coeffs, mu=mu, beta=beta, eps_open=eps_open, rho=rho,
                             gradient=gradient)


def _segment_distance(pts: NDArray, a: NDArray, b: NDArray) -> NDArray:
    ab = b - a
    s = np.clip(((pts - a[:, None]).T @ ab) / float(ab @ ab), 0.0, 1.0)
    proj = a[:, None] + ab[:, None] * s
    return np.linalg.norm(pts - proj, axis=0)


def defect_bars(scene: Scene, mesh: CSTMesh, props: ElementProperties) -> tuple[NDArray, NDArray]:
    """Stiff bars along the defects' polylines.

    On a gmsh mesh (which embeds the polylines, :func:`design_lines`) the bars are the
    edges *on* a polyline: both nodes and the midpoint within :data:`ON_LINE_RTOL` of the
    edge's length, so that a refined mesh does not catch the parallel edges next to the
    line. On a crossed mesh (which cannot embed them) every edge whose two nodes lie
    within ``mesh_size / 2``. Each bar has the defect's ``EA``; bars in series along a
    line of length ``l`` have the stiffness ``EA / l`` however the line is subdivided.

    Returns ``(nodes (2, n_bars), EA (n_bars,))``; raises when a defect catches no edge.
    """
    edges = np.sort(np.hstack([mesh.t[[0, 1]], mesh.t[[1, 2]], mesh.t[[2, 0]]]), axis=0)
    edges = np.unique(edges, axis=1)
    embedded = scene.geometry.mesher == "gmsh"
    if embedded:
        tol = ON_LINE_RTOL * np.linalg.norm(mesh.p[:, edges[1]] - mesh.p[:, edges[0]], axis=0)
        mid = 0.5 * (mesh.p[:, edges[0]] + mesh.p[:, edges[1]])
    else:
        tol = np.full(edges.shape[1], 0.5 * scene.geometry.mesh_size)
    all_nodes, all_ea = [], []
    mu_ref = float(np.max(props.mu))
    for i, d in enumerate(scene.defects):
        line = np.asarray(d.polyline).T
        near = np.full(mesh.n_nodes, np.inf)
        near_mid = np.full(edges.shape[1], np.inf)
        for k in range(line.shape[1] - 1):
            near = np.minimum(near, _segment_distance(mesh.p, line[:, k], line[:, k + 1]))
            if embedded:
                near_mid = np.minimum(near_mid, _segment_distance(mid, line[:, k],
                                                                  line[:, k + 1]))
        on = (near[edges[0]] <= tol) & (near[edges[1]] <= tol)
        if embedded:
            on &= near_mid <= tol
        sel = edges[:, on]
        if sel.shape[1] == 0:
            what = "on it" if embedded else f"(tolerance {0.5 * scene.geometry.mesh_size:g} m)"
            raise SceneError(f"defects[{i}].polyline: no mesh edge lies along it {what}; is "
                             "it inside the structure?")
        ea = d.stiffness if d.stiffness is not None else (
            DEFECT_STIFFNESS_FACTOR * mu_ref * scene.geometry.mesh_size)
        all_nodes.append(sel)
        all_ea.append(np.full(sel.shape[1], ea))
    return np.hstack(all_nodes), np.concatenate(all_ea)
