"""The scene's shapes: geometry, selector boxes, gradings, material regions and defects.

Parts of :class:`continuum.scene.Scene` (re-exported there); each reads its TOML table with
``from_table`` and gives it back with ``to_dict``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from matplotlib.path import Path as MplPath
from numpy.typing import NDArray

from continuum.polygons import bounds as polygon_bounds
from continuum.polygons import check_polygon, signed_area
from continuum.scene_readers import SceneError, check_keys, drop_none, num, points, text

__all__ = [
    "SHAPES",
    "Box",
    "Defect",
    "Geometry",
    "Grading",
    "Polygon",
    "RectUnion",
    "Rectangle",
    "Region",
    "Shape",
    "select",
]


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
        check_keys(table, {"x_min", "x_max", "y_min", "y_max", "polygon"}, where)
        kw: dict[str, Any] = {}
        for k in ("x_min", "x_max", "y_min", "y_max"):
            if k in table:
                kw[k] = num(table, k, where)
        poly = table.get("polygon")
        if poly is not None:
            kw["polygon"] = points(poly, f"{where}.polygon", 3)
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


class Shape:
    """A structure's outline: one class per ``geometry.kind``, listed in :data:`SHAPES`.

    Each kind reads its keys (``read``, which also checks the mesh size against the
    outline), gives them back (``fields``: the :class:`Geometry` fields it sets), and
    answers what the meshers and selectors ask: ``bounds``, ``area``, ``contains``,
    ``add_to_gmsh`` and ``estimated_elements``. ``crossed``: whether the crossed mesher
    can mesh it (``check_crossed`` checks a given ``mesh_size``).
    """

    kind: ClassVar[str]
    keys: ClassVar[tuple[str, ...]]
    crossed: ClassVar[bool] = False

    @classmethod
    def read(cls, t: dict[str, Any], h: float, what: str) -> Shape:
        """The shape of a ``[geometry]`` table; ``h``: the element size ``what`` names."""
        raise NotImplementedError

    @classmethod
    def of(cls, g: Geometry) -> Shape:
        """The shape a :class:`Geometry`'s fields describe."""
        raise NotImplementedError

    def fields(self) -> dict[str, Any]:
        """The :class:`Geometry` fields of this shape."""
        raise NotImplementedError

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x0, y0, x1, y1)``."""
        raise NotImplementedError

    @property
    def area(self) -> float:
        """Area [m^2]."""
        raise NotImplementedError

    def contains(self, xy: Any, tol: float = 0.0) -> NDArray:
        """Boolean mask: which points ``xy`` (shape ``(2, n)``) lie in the shape (+ ``tol``)."""
        raise NotImplementedError

    def add_to_gmsh(self, occ: Any) -> None:
        """Add the outline's surface(s) to gmsh's OCC kernel (not synchronised)."""
        raise NotImplementedError

    def check_crossed(self, h: float) -> None:
        """Raise :class:`SceneError` unless the crossed mesher meshes it at size ``h``."""
        raise SceneError(f"geometry.mesher: 'crossed' is only available for kind = "
                         f"{' or '.join(repr(k) for k, c in SHAPES.items() if c.crossed)}")

    def estimated_elements(self, h: float, mesher: str) -> int:
        """Triangles ``mesher`` makes of the area at element size ``h`` (before meshing).

        gmsh's Frontal-Delaunay makes near-equilateral triangles of side ``h`` (area
        ``sqrt(3) / 4 h^2``); the crossed mesh cuts each ``h x h`` square into four.
        """
        per = 4.0 if mesher == "crossed" else 4.0 / math.sqrt(3.0)
        n = per * self.area / h / h  # h^2 could underflow to 0
        return min(math.ceil(n * (1 - 1e-12)), 10**18) if math.isfinite(n) else 10**18


def _rects_contain(rects: list[tuple[float, float, float, float]], xy: Any, tol: float
                   ) -> NDArray:
    x, y = np.asarray(xy, dtype=float)
    inside = np.zeros(x.shape, dtype=bool)
    for x0, y0, x1, y1 in rects:
        inside |= (x >= x0 - tol) & (x <= x1 + tol) & (y >= y0 - tol) & (y <= y1 + tol)
    return inside


def _check_extent(bounds: tuple[float, float, float, float], h: float, what: str) -> None:
    x0, y0, x1, y1 = bounds
    if h > min(x1 - x0, y1 - y0):
        raise SceneError(f"{what}: must be <= the structure's smallest "
                         f"extent {min(x1 - x0, y1 - y0):g}, got {h:g}")


@dataclass(frozen=True)
class Rectangle(Shape):
    """``length`` x ``width`` [m], lower-left corner at the origin."""

    kind: ClassVar[str] = "rectangle"
    keys: ClassVar[tuple[str, ...]] = ("length", "width")
    crossed: ClassVar[bool] = True

    length: float
    width: float

    @classmethod
    def read(cls, t: dict[str, Any], h: float, what: str) -> Rectangle:
        """``length`` and ``width`` > 0, both at least ``h``."""
        r = cls(num(t, "length", "geometry", lo=0.0, lo_open=True),
                num(t, "width", "geometry", lo=0.0, lo_open=True))
        if h > min(r.length, r.width):
            raise SceneError(f"{what}: must be <= min(geometry.length, geometry.width) = "
                             f"{min(r.length, r.width):g}, got {h:g}")
        return r

    @classmethod
    def of(cls, g: Geometry) -> Rectangle:
        """From ``g.length``, ``g.width``."""
        return cls(float(g.length), float(g.width))  # type: ignore[arg-type]

    def fields(self) -> dict[str, Any]:
        """``length``, ``width``."""
        return {"length": self.length, "width": self.width}

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(0, 0, length, width)``."""
        return (0.0, 0.0, self.length, self.width)

    @property
    def area(self) -> float:
        """``length * width``."""
        return self.length * self.width

    def contains(self, xy: Any, tol: float = 0.0) -> NDArray:
        """Inside the rectangle grown by ``tol``."""
        return _rects_contain([self.bounds], xy, tol)

    def add_to_gmsh(self, occ: Any) -> None:
        """One OCC rectangle."""
        occ.addRectangle(0.0, 0.0, 0.0, self.length, self.width)

    def check_crossed(self, h: float) -> None:
        """Any ``h``: the crossed grid rounds to whole cells."""


@dataclass(frozen=True)
class Polygon(Shape):
    """A simple polygon ``vertices = [[x, y], ...]`` [m]."""

    kind: ClassVar[str] = "polygon"
    keys: ClassVar[tuple[str, ...]] = ("vertices",)

    vertices: tuple[tuple[float, float], ...]

    @classmethod
    def read(cls, t: dict[str, Any], h: float, what: str) -> Polygon:
        """At least 3 vertices, simple (:func:`continuum.polygons.check_polygon`)."""
        try:
            v = check_polygon(points(t.get("vertices"), "geometry.vertices", 3),
                              "geometry.vertices")
        except ValueError as exc:
            raise SceneError(str(exc)) from exc
        shape = cls(v)
        _check_extent(shape.bounds, h, what)
        return shape

    @classmethod
    def of(cls, g: Geometry) -> Polygon:
        """From ``g.vertices``."""
        return cls(tuple(g.vertices or ()))

    def fields(self) -> dict[str, Any]:
        """``vertices``."""
        return {"vertices": self.vertices}

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """The vertices' bounding box."""
        return polygon_bounds(self.vertices, None)

    @property
    def area(self) -> float:
        """The shoelace area."""
        return abs(signed_area(self.vertices))

    def contains(self, xy: Any, tol: float = 0.0) -> NDArray:
        """Inside the outline, or within ``tol`` of it."""
        x, y = np.asarray(xy, dtype=float)
        path = MplPath(np.asarray(self.vertices))
        pts = np.column_stack([x, y])
        # a radius of either sign: matplotlib's sign convention follows the orientation
        return path.contains_points(pts, radius=tol) | path.contains_points(pts, radius=-tol)

    def add_to_gmsh(self, occ: Any) -> None:
        """One plane surface bounded by the polygon's edges."""
        pts = [occ.addPoint(x, y, 0.0) for x, y in self.vertices]
        edges = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
        occ.addPlaneSurface([occ.addCurveLoop(edges)])


@dataclass(frozen=True)
class RectUnion(Shape):
    """A union of rectangles ``rectangles = [[x0, y0, x1, y1], ...]`` [m], fused by gmsh."""

    kind: ClassVar[str] = "union"
    keys: ClassVar[tuple[str, ...]] = ("rectangles",)
    crossed: ClassVar[bool] = True

    rectangles: tuple[tuple[float, float, float, float], ...]

    @classmethod
    def read(cls, t: dict[str, Any], h: float, what: str) -> RectUnion:
        """Each rectangle with ``x0 < x1``, ``y0 < y1``."""
        rects = t.get("rectangles")
        try:
            rs = tuple(tuple(float(v) for v in r) for r in rects)  # type: ignore[union-attr]
        except (TypeError, ValueError) as exc:
            raise SceneError("geometry.rectangles: expected [[x0, y0, x1, y1], ...]") from exc
        if not rs or any(len(r) != 4 or r[0] >= r[2] or r[1] >= r[3] for r in rs):
            raise SceneError(
                "geometry.rectangles: each must be [x0, y0, x1, y1] with x0 < x1, y0 < y1"
            )
        shape = cls(rs)  # type: ignore[arg-type]
        _check_extent(shape.bounds, h, what)
        return shape

    @classmethod
    def of(cls, g: Geometry) -> RectUnion:
        """From ``g.rectangles``."""
        return cls(tuple(g.rectangles or ()))

    def fields(self) -> dict[str, Any]:
        """``rectangles``."""
        return {"rectangles": self.rectangles}

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """The rectangles' bounding box."""
        return polygon_bounds(None, self.rectangles)

    @property
    def area(self) -> float:
        """The sum of the rectangles' areas (an upper bound where they overlap)."""
        return sum((r[2] - r[0]) * (r[3] - r[1]) for r in self.rectangles)

    def contains(self, xy: Any, tol: float = 0.0) -> NDArray:
        """Inside any rectangle grown by ``tol``."""
        return _rects_contain(list(self.rectangles), xy, tol)

    def add_to_gmsh(self, occ: Any) -> None:
        """One OCC rectangle each, fused."""
        tags = [occ.addRectangle(x0, y0, 0.0, x1 - x0, y1 - y0)
                for x0, y0, x1, y1 in self.rectangles]
        if len(tags) > 1:
            occ.fuse([(2, tags[0])], [(2, t) for t in tags[1:]])
            occ.removeAllDuplicates()

    def check_crossed(self, h: float) -> None:
        """Every corner on the grid of spacing ``h``."""
        for r in self.rectangles:
            q = [v / h for v in r]
            if any(abs(v - round(v)) > 1e-6 for v in q):
                raise SceneError(
                    f"geometry.rectangles: with mesher = 'crossed' every corner must lie on "
                    f"the grid of spacing mesh_size = {h:g}; {list(r)} does not")


SHAPES: dict[str, type[Shape]] = {c.kind: c for c in (Rectangle, Polygon, RectUnion)}


@dataclass(frozen=True)
class Geometry:
    """The structure's shape and mesh.

    ``kind`` names the outline's class in :data:`SHAPES`: ``"rectangle"``
    (:class:`Rectangle`: ``length`` x ``width``, lower-left corner at the origin),
    ``"polygon"`` (:class:`Polygon`: ``vertices``) or ``"union"`` (:class:`RectUnion`:
    ``rectangles = [[x0, y0, x1, y1], ...]``, fused by gmsh); :attr:`shape` is that
    object. ``mesher``: ``"gmsh"`` (unstructured, the default) or ``"crossed"``
    (rectangles, and unions of rectangles whose corners lie on a grid of spacing
    ``mesh_size``: each square cell of side ``mesh_size`` cut into four triangles by its
    diagonals; symmetric about both axes). With ``[model] kind = "lattice"`` the mesher is
    ``"lattice"``: the elements are the cells of the model's lattice (``Model.lattice``,
    the lattice's one owner, handed to :func:`continuum.mesh.build_mesh` as ``lattice``),
    placed with a node at the lower-left corner of the bounds (:mod:`continuum.lattice`);
    ``mesh_size`` is their side ``L`` (``model.cell_size``) and is not read from the table.
    """

    kind: str
    mesh_size: float
    length: float | None = None
    width: float | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    rectangles: tuple[tuple[float, float, float, float], ...] | None = None
    mesher: str = "gmsh"

    @classmethod
    def from_table(cls, t: dict[str, Any], cell_size: float | None = None) -> Geometry:
        """Read ``[geometry]``; ``cell_size``: a lattice model's ``L`` (then no mesh keys)."""
        w = "geometry"
        check_keys(t, {"kind", "mesh_size", "mesher"}
                    | {k for c in SHAPES.values() for k in c.keys}, w)
        kind = text(t, "kind", w, tuple(SHAPES))
        if cell_size is not None:
            for key in ("mesh_size", "mesher"):
                if key in t:
                    raise SceneError(
                        f"geometry.{key}: a lattice structure has no mesh to choose (its "
                        f"elements are the cells, model.cell_size = {cell_size:g} m); "
                        "remove it, or use [model] kind = 'continuum'")
        mesher = "lattice" if cell_size is not None else text(t, "mesher", w,
                                                              ("gmsh", "crossed"),
                                                              default="gmsh")
        h = (float(cell_size) if cell_size is not None
             else num(t, "mesh_size", w, lo=0.0, lo_open=True))
        what = "model.cell_size" if cell_size is not None else "geometry.mesh_size"
        shape = SHAPES[kind].read(t, h, what)
        if mesher == "crossed":
            shape.check_crossed(h)
        return cls(kind=kind, mesh_size=h, mesher=mesher, **shape.fields())

    def to_dict(self) -> dict[str, Any]:
        """Table form (a lattice geometry's cells are in ``[model]``)."""
        d: dict[str, Any] = {"kind": self.kind}
        if self.mesher != "lattice":
            d.update(mesh_size=self.mesh_size, mesher=self.mesher)
        if self.length is not None:
            d["length"], d["width"] = self.length, self.width
        if self.vertices is not None:
            d["vertices"] = [list(v) for v in self.vertices]
        if self.rectangles is not None:
            d["rectangles"] = [list(r) for r in self.rectangles]
        return d

    @property
    def shape(self) -> Shape:
        """The outline as its :data:`SHAPES` class (built from the fields)."""
        return SHAPES[self.kind].of(self)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x0, y0, x1, y1)`` of the structure."""
        return self.shape.bounds

    @property
    def area(self) -> float:
        """Area of the structure [m^2] (of a union: the sum of its rectangles, an upper bound)."""
        return self.shape.area

    def contains(self, xy: Any, tol: float = 0.0) -> Any:
        """Boolean mask: which points ``xy`` (shape ``(2, n)``) lie in the structure (+ ``tol``)."""
        return self.shape.contains(xy, tol)

    def estimated_elements(self) -> int:
        """Triangles the mesher will make, from the area and ``mesh_size`` (before meshing).

        :meth:`Shape.estimated_elements`; a lattice's cells are its equilateral triangles of
        side ``mesh_size = L``, which that count of near-equilateral triangles is exactly.
        """
        return self.shape.estimated_elements(self.mesh_size, self.mesher)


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
        check_keys(t, {"start", "end", "along", "layers", "lo", "hi", "sections", "smoothing",
                        "smoothing_width"}, where)
        g = cls(
            start=text(t, "start", where),
            end=text(t, "end", where),
            along=text(t, "along", where, ("x", "y"), default="x"),
            layers=int(num(t, "layers", where, lo=0, hi=10000, default=0, integer=True)),
            lo=num(t, "lo", where) if "lo" in t else None,
            hi=num(t, "hi", where) if "hi" in t else None,
            sections=int(num(t, "sections", where, lo=0, hi=10000, default=0, integer=True)),
            smoothing=int(num(t, "smoothing", where, lo=0, hi=10000, default=0, integer=True)),
            smoothing_width=num(t, "smoothing_width", where, lo=0.0, lo_open=True)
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
        d = drop_none({"start": self.start, "end": self.end, "along": self.along,
                        "layers": self.layers, "lo": self.lo, "hi": self.hi})
        if self.sections:
            d.update(drop_none({"sections": self.sections, "smoothing": self.smoothing,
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
        check_keys(t, keys, where)
        r = cls(
            where=None if base else Box.from_table(t.get("where", {}), f"{where}.where"),
            design=text(t, "design", where) if "design" in t else None,
            grading=Grading.from_table(t["grading"], f"{where}.grading") if "grading" in t
            else None,
            mu=num(t, "mu", where, lo=0.0, lo_open=True) if "mu" in t else None,
            beta=num(t, "beta", where, lo=0.0, lo_open=True) if "beta" in t else None,
            rho=num(t, "rho", where, lo=0.0) if "rho" in t else None,
            name=text(t, "name", where, default=""),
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
        d = drop_none({"design": self.design, "mu": self.mu, "beta": self.beta,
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
        check_keys(t, {"polyline", "stiffness"}, where)
        line = points(t.get("polyline"), f"{where}.polyline", 2)
        if any(a == b for a, b in itertools.pairwise(line)):
            raise SceneError(f"{where}.polyline: two consecutive points coincide (a segment "
                             "of zero length)")
        return cls(
            polyline=line,
            stiffness=num(t, "stiffness", where, lo=0.0, lo_open=True)
            if "stiffness" in t else None,
        )

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return drop_none({"polyline": [list(p) for p in self.polyline],
                           "stiffness": self.stiffness})
