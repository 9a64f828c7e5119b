"""The scene's shapes: geometry, selector boxes, gradings, material regions and defects.

Parts of :class:`continuum.scene.Scene` (re-exported there); each reads its TOML table with
``from_table`` and gives it back with ``to_dict``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from matplotlib.path import Path as MplPath
from numpy.typing import NDArray

from continuum.lattice import Lattice
from continuum.polygons import bounds as polygon_bounds
from continuum.polygons import check_polygon, signed_area
from continuum.scene_readers import SceneError, _check_keys, _drop_none, _num, _points, _str

__all__ = ["Box", "Defect", "Geometry", "Grading", "Region", "select"]


@dataclass(frozen=True)
class Box:
    """Axis-aligned selector (any bound may be omitted) or a polygon; elements by centroid."""

    x_min: float = -math.inf
    x_max: float = math.inf
    y_min: float = -math.inf
    y_max: float = math.inf
    polygon: tuple[tuple[float, float], ...] | None = None

    @classmethod
    def from_table(cls, table: dict[str, Any], where: str) -> Box:
        """Read ``{x_min, x_max, y_min, y_max}`` and/or ``polygon``."""
        _check_keys(table, {"x_min", "x_max", "y_min", "y_max", "polygon"}, where)
        kw: dict[str, Any] = {}
        for k in ("x_min", "x_max", "y_min", "y_max"):
            if k in table:
                kw[k] = _num(table, k, where)
        poly = table.get("polygon")
        if poly is not None:
            kw["polygon"] = _points(poly, f"{where}.polygon", 3)
        box = cls(**kw)
        if box.x_min >= box.x_max or box.y_min >= box.y_max:
            raise SceneError(f"{where}: empty box (need x_min < x_max and y_min < y_max)")
        if not kw:
            raise SceneError(f"{where}: give at least one of x_min, x_max, y_min, y_max, polygon")
        return box

    def to_dict(self) -> dict[str, Any]:
        """Table form, infinite bounds left out."""
        d: dict[str, Any] = {
            k: getattr(self, k)
            for k in ("x_min", "x_max", "y_min", "y_max")
            if math.isfinite(getattr(self, k))
        }
        if self.polygon is not None:
            d["polygon"] = [list(p) for p in self.polygon]
        return d


def select(box: Box, xy: NDArray) -> NDArray:
    """Boolean mask of the points ``xy`` (2, n) inside a selector."""
    x, y = xy
    inside = (x >= box.x_min) & (x <= box.x_max) & (y >= box.y_min) & (y <= box.y_max)
    if box.polygon is not None:
        inside &= MplPath(np.asarray(box.polygon)).contains_points(xy.T)
    return inside


@dataclass(frozen=True)
class Geometry:
    """The structure's shape and mesh.

    ``kind`` is ``"rectangle"`` (``length`` x ``width``, lower-left corner at the origin),
    ``"polygon"`` (``vertices``) or ``"union"`` (``rectangles = [[x0, y0, x1, y1], ...]``,
    fused by gmsh). ``mesher``: ``"gmsh"`` (unstructured, the default) or ``"crossed"``
    (rectangles, and unions of rectangles whose corners lie on a grid of spacing
    ``mesh_size``: each square cell of side ``mesh_size`` cut into four triangles by its
    diagonals; symmetric about both axes). With ``[model] kind = "lattice"`` the mesher is
    ``"lattice"`` and ``lattice`` holds the cells (:mod:`continuum.lattice`): the elements
    are the cells, ``mesh_size`` is their side ``L`` and is not read from the table.
    """

    kind: str
    mesh_size: float
    length: float | None = None
    width: float | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    rectangles: tuple[tuple[float, float, float, float], ...] | None = None
    mesher: str = "gmsh"
    lattice: Lattice | None = None

    @classmethod
    def from_table(cls, t: dict[str, Any], lattice: Lattice | None = None) -> Geometry:
        """Read ``[geometry]``; ``lattice``: the scene's lattice of cells (no mesh keys)."""
        w = "geometry"
        _check_keys(t, {"kind", "length", "width", "mesh_size", "vertices", "rectangles",
                        "mesher"}, w)
        kind = _str(t, "kind", w, ("rectangle", "polygon", "union"))
        if lattice is not None:
            for key in ("mesh_size", "mesher"):
                if key in t:
                    raise SceneError(
                        f"geometry.{key}: a lattice structure has no mesh to choose (its "
                        f"elements are the cells, model.cell_size = {lattice.cell_size:g} m); "
                        "remove it, or use [model] kind = 'continuum'")
        mesher = "lattice" if lattice is not None else _str(t, "mesher", w, ("gmsh", "crossed"),
                                                            default="gmsh")
        h = (lattice.cell_size if lattice is not None
             else _num(t, "mesh_size", w, lo=0.0, lo_open=True))
        what = "model.cell_size" if lattice is not None else "geometry.mesh_size"
        kw: dict[str, Any] = {"kind": kind, "mesh_size": h, "mesher": mesher}
        if kind == "rectangle":
            kw["length"] = _num(t, "length", w, lo=0.0, lo_open=True)
            kw["width"] = _num(t, "width", w, lo=0.0, lo_open=True)
            if h > min(kw["length"], kw["width"]):
                raise SceneError(
                    f"{what}: must be <= min(geometry.length, geometry.width) = "
                    f"{min(kw['length'], kw['width']):g}, got {h:g}"
                )
        elif kind == "polygon":
            try:
                kw["vertices"] = check_polygon(_points(t.get("vertices"), "geometry.vertices",
                                                       3), "geometry.vertices")
            except ValueError as exc:
                raise SceneError(str(exc)) from exc
        else:
            rects = t.get("rectangles")
            try:
                rs = tuple(tuple(float(v) for v in r) for r in rects)  # type: ignore[union-attr]
            except (TypeError, ValueError) as exc:
                raise SceneError("geometry.rectangles: expected [[x0, y0, x1, y1], ...]") from exc
            if not rs or any(len(r) != 4 or r[0] >= r[2] or r[1] >= r[3] for r in rs):
                raise SceneError(
                    "geometry.rectangles: each must be [x0, y0, x1, y1] with x0 < x1, y0 < y1"
                )
            kw["rectangles"] = rs
        if kind != "rectangle":
            x0, y0, x1, y1 = polygon_bounds(kw.get("vertices"), kw.get("rectangles"))
            if h > min(x1 - x0, y1 - y0):
                raise SceneError(f"{what}: must be <= the structure's smallest "
                                 f"extent {min(x1 - x0, y1 - y0):g}, got {h:g}")
        if mesher == "crossed" and kind == "polygon":
            raise SceneError("geometry.mesher: 'crossed' is only available for kind = "
                             "'rectangle' or 'union'")
        if mesher == "crossed" and kind == "union":
            for r in kw["rectangles"]:
                q = [v / h for v in r]
                if any(abs(v - round(v)) > 1e-6 for v in q):
                    raise SceneError(
                        f"geometry.rectangles: with mesher = 'crossed' every corner must lie on "
                        f"the grid of spacing mesh_size = {h:g}; {list(r)} does not")
        geom = cls(**kw)
        if lattice is not None:  # a lattice node at the lower-left corner of the bounds
            geom = replace(geom, lattice=replace(lattice, origin=geom.bounds[:2]))
        return geom

    def to_dict(self) -> dict[str, Any]:
        """Table form (a lattice geometry's cells are in ``[model]``)."""
        d: dict[str, Any] = {"kind": self.kind}
        if self.lattice is None:
            d.update(mesh_size=self.mesh_size, mesher=self.mesher)
        if self.length is not None:
            d["length"], d["width"] = self.length, self.width
        if self.vertices is not None:
            d["vertices"] = [list(v) for v in self.vertices]
        if self.rectangles is not None:
            d["rectangles"] = [list(r) for r in self.rectangles]
        return d

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x0, y0, x1, y1)`` of the structure."""
        if self.kind == "rectangle":
            return (0.0, 0.0, float(self.length), float(self.width))  # type: ignore[arg-type]
        return polygon_bounds(self.vertices, self.rectangles)

    @property
    def area(self) -> float:
        """Area of the structure [m^2] (of a union: the sum of its rectangles, an upper bound)."""
        if self.kind == "rectangle":
            return float(self.length) * float(self.width)  # type: ignore[arg-type]
        if self.kind == "polygon":
            return abs(signed_area(self.vertices or ()))
        return sum((r[2] - r[0]) * (r[3] - r[1]) for r in self.rectangles or ())

    def contains(self, xy: Any, tol: float = 0.0) -> Any:
        """Boolean mask: which points ``xy`` (shape ``(2, n)``) lie in the structure (+ ``tol``)."""
        import numpy as np

        x, y = np.asarray(xy, dtype=float)
        if self.kind == "polygon":
            from matplotlib.path import Path as MplPath

            path = MplPath(np.asarray(self.vertices))
            pts = np.column_stack([x, y])
            # a radius of either sign: matplotlib's sign convention follows the orientation
            return path.contains_points(pts, radius=tol) | path.contains_points(pts, radius=-tol)
        rects = ([(0.0, 0.0, float(self.length), float(self.width))]  # type: ignore[arg-type]
                 if self.kind == "rectangle" else list(self.rectangles or ()))
        inside = np.zeros(x.shape, dtype=bool)
        for x0, y0, x1, y1 in rects:
            inside |= (x >= x0 - tol) & (x <= x1 + tol) & (y >= y0 - tol) & (y <= y1 + tol)
        return inside

    def estimated_elements(self) -> int:
        """Triangles the mesher will make, from the area and ``mesh_size`` (before meshing).

        gmsh's Frontal-Delaunay makes near-equilateral triangles of side ``mesh_size``
        (area ``sqrt(3) / 4 h^2``); the crossed mesh cuts each ``h x h`` square into four.
        """
        if self.lattice is not None:
            return self.lattice.estimated_cells(self.area)
        per = 4.0 if self.mesher == "crossed" else 4.0 / math.sqrt(3.0)
        n = per * self.area / self.mesh_size / self.mesh_size  # h^2 could underflow to 0
        return min(math.ceil(n * (1 - 1e-12)), 10**18) if math.isfinite(n) else 10**18


@dataclass(frozen=True)
class Grading:
    """Designs interpolated over a region: coefficients blend linearly from ``start`` to ``end``.

    Along ``along`` ("x" or "y") between ``lo`` and ``hi`` (default: the region's or the
    structure's extent), continuously or in ``layers`` equal steps (the paper's layers).

    ``sections >= 2`` splits the region into that many equal sections along the *other*
    axis (x when ``along = "y"``), and the grading alternates between them: it runs from
    ``start`` to ``end`` in the first, third, ... section and from ``end`` to ``start`` in
    the second, fourth, ... (the serpentine of Fig. 4L). Across each section boundary a
    zone of width ``smoothing_width`` [m] (centred on the boundary; default: ``smoothing``
    times the thickness of one grading layer) blends the two sections' gradings in
    ``smoothing`` equal steps, fractions ``1/(n+1), ..., n/(n+1)`` of the way from one
    section to the next (``smoothing = 0``: abrupt).
    """

    start: str
    end: str
    along: str = "x"
    layers: int = 0
    lo: float | None = None
    hi: float | None = None
    sections: int = 0
    smoothing: int = 0
    smoothing_width: float | None = None

    @classmethod
    def from_table(cls, t: dict[str, Any], where: str) -> Grading:
        """Read ``grading = {start, end, along, layers, lo, hi, sections, smoothing, ...}``."""
        _check_keys(t, {"start", "end", "along", "layers", "lo", "hi", "sections", "smoothing",
                        "smoothing_width"}, where)
        g = cls(
            start=_str(t, "start", where),
            end=_str(t, "end", where),
            along=_str(t, "along", where, ("x", "y"), default="x"),
            layers=int(_num(t, "layers", where, lo=0, hi=10000, default=0, integer=True)),
            lo=_num(t, "lo", where) if "lo" in t else None,
            hi=_num(t, "hi", where) if "hi" in t else None,
            sections=int(_num(t, "sections", where, lo=0, hi=10000, default=0, integer=True)),
            smoothing=int(_num(t, "smoothing", where, lo=0, hi=10000, default=0, integer=True)),
            smoothing_width=_num(t, "smoothing_width", where, lo=0.0, lo_open=True)
            if "smoothing_width" in t else None,
        )
        if g.layers == 1:
            raise SceneError(f"{where}.layers: must be 0 (continuous) or >= 2, got 1")
        if g.sections == 1:
            raise SceneError(f"{where}.sections: must be 0 (none) or >= 2, got 1")
        if g.lo is not None and g.hi is not None and not g.lo < g.hi:
            raise SceneError(f"{where}: need lo < hi, got lo = {g.lo}, hi = {g.hi}")
        if g.sections == 0 and (g.smoothing or g.smoothing_width is not None):
            raise SceneError(f"{where}.smoothing: only with sections >= 2")
        if g.smoothing_width is not None and g.smoothing == 0:
            raise SceneError(f"{where}.smoothing_width: needs smoothing >= 1")
        if g.smoothing and g.smoothing_width is None and g.layers < 2:
            raise SceneError(f"{where}.smoothing_width: required when layers is 0 (continuous)")
        return g

    def to_dict(self) -> dict[str, Any]:
        """Table form (section keys only when used)."""
        d = _drop_none({"start": self.start, "end": self.end, "along": self.along,
                        "layers": self.layers, "lo": self.lo, "hi": self.hi})
        if self.sections:
            d.update(_drop_none({"sections": self.sections, "smoothing": self.smoothing,
                                 "smoothing_width": self.smoothing_width}))
        return d


@dataclass(frozen=True)
class Region:
    """Material of a set of elements: a design or grading, mu [Pa], beta [Pa s], rho.

    The base ``[material]`` table is a region that covers everything; each ``[[regions]]``
    entry overrides it where its selector ``where`` holds (later entries win).
    """

    where: Box | None = None
    design: str | None = None
    grading: Grading | None = None
    mu: float | None = None
    beta: float | None = None
    rho: float | None = None
    name: str = ""

    @classmethod
    def from_table(cls, t: dict[str, Any], where: str, base: bool) -> Region:
        """Read ``[material]`` (``base``) or one ``[[regions]]`` entry."""
        keys = {"design", "grading", "mu", "beta", "rho", "name"} | (set() if base else {"where"})
        _check_keys(t, keys, where)
        r = cls(
            where=None if base else Box.from_table(t.get("where", {}), f"{where}.where"),
            design=_str(t, "design", where) if "design" in t else None,
            grading=Grading.from_table(t["grading"], f"{where}.grading") if "grading" in t
            else None,
            mu=_num(t, "mu", where, lo=0.0, lo_open=True) if "mu" in t else None,
            beta=_num(t, "beta", where, lo=0.0, lo_open=True) if "beta" in t else None,
            rho=_num(t, "rho", where, lo=0.0) if "rho" in t else None,
            name=_str(t, "name", where, default=""),
        )
        if r.design == "":
            raise SceneError(f"{where}.design: the name of a design, got ''")
        if r.design is not None and r.grading is not None:
            raise SceneError(f"{where}: give either 'design' or 'grading', not both")
        if base:
            missing = [k for k in ("mu", "beta") if getattr(r, k) is None]
            if r.design is None and r.grading is None:
                missing.insert(0, "design")
            if missing:
                raise SceneError(f"material: required key(s) {missing}")
        return r

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d = _drop_none({"design": self.design, "mu": self.mu, "beta": self.beta,
                        "rho": self.rho})
        if self.name:
            d["name"] = self.name
        if self.where is not None:
            d["where"] = self.where.to_dict()
        if self.grading is not None:
            d["grading"] = self.grading.to_dict()
        return d


@dataclass(frozen=True)
class Defect:
    """Stiff bars along a polyline (a rigid defect): every mesh edge within ``mesh_size / 2``.

    ``stiffness`` is the bars' axial stiffness per unit thickness ``EA`` [N/m]; the default,
    ``1000 mu h``, makes them rigid next to the continuum.
    """

    polyline: tuple[tuple[float, float], ...]
    stiffness: float | None = None

    @classmethod
    def from_table(cls, t: dict[str, Any], where: str) -> Defect:
        """Read one ``[[defects]]`` entry."""
        _check_keys(t, {"polyline", "stiffness"}, where)
        line = _points(t.get("polyline"), f"{where}.polyline", 2)
        if any(a == b for a, b in itertools.pairwise(line)):
            raise SceneError(f"{where}.polyline: two consecutive points coincide (a segment "
                             "of zero length)")
        return cls(
            polyline=line,
            stiffness=_num(t, "stiffness", where, lo=0.0, lo_open=True)
            if "stiffness" in t else None,
        )

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return _drop_none({"polyline": [list(p) for p in self.polyline],
                           "stiffness": self.stiffness})
