"""Scenes: one continuum simulation described in a TOML file (SI units).

``load_scene(path)`` reads the file with :mod:`tomllib` into frozen dataclasses. Every
table accepts a fixed set of keys: an unknown key or a value out of range raises
:class:`SceneError` naming the key (as ``table.key``) and the allowed range, before any
mesh is built. ``Scene.to_dict()`` gives back a table that loads to an equal scene.

Minimal scene::

    schema = 1
    name = "strip"
    [geometry]
    kind = "rectangle"
    length = 3.0
    width = 0.3
    mesh_size = 0.025
    [designs.paper]
    quartic = [585000.0, -3677630.0, 6041910.0]
    [material]
    design = "paper"
    mu = 1.0e6
    beta = 200.0
    [impact]
    x_max = 0.3
    [time]
    dt = 1.0e-3
    t_end = 0.5
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from continuum.polygons import bounds as polygon_bounds
from continuum.polygons import check_polygon, signed_area
from continuum.solve import NewtonOptions
from fitting import DoubleWell, DoubleWellError
from fitting.io import check_keys

__all__ = [
    "DEFAULT_MAX_ELEMENTS",
    "SCHEMA",
    "Box",
    "Defect",
    "Geometry",
    "Grading",
    "Logic",
    "Model",
    "Monitor",
    "Output",
    "Region",
    "Scene",
    "SceneError",
    "Solver",
    "Stop",
    "TimeSpec",
    "load_scene",
    "scene_from_dict",
]

SCHEMA = 1
# the continuum's cost guard: meshes estimated beyond this many triangles are refused before
# gmsh runs ([solver] max_elements or samm simulate --max-elements raises it); 23x the largest
# shipped scene (timed_comb, 21 600 crossed triangles)
DEFAULT_MAX_ELEMENTS = 500_000


class SceneError(ValueError):
    """A scene file that cannot be run; the message names the key."""


# -- small checked readers ---------------------------------------------------------------
def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    check_keys(table, allowed, where, SceneError)


def _num(
    table: dict[str, Any],
    key: str,
    where: str,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    default: float | None = None,
    integer: bool = False,
) -> float:
    name = f"{where}.{key}" if where else key
    if key not in table:
        if default is None:
            raise SceneError(f"{name}: required")
        return default
    val = table[key]
    if isinstance(val, bool) or not isinstance(val, int | float):
        raise SceneError(f"{name}: expected a number, got {val!r}")
    if integer and int(val) != val:
        raise SceneError(f"{name}: expected an integer, got {val!r}")
    try:
        val = float(val)
    except OverflowError:  # an integer beyond the float range
        val = math.inf
    bad = not math.isfinite(val) or val > hi or (val <= lo if lo_open else val < lo)
    if bad:
        lb = "(" if lo_open or math.isinf(lo) else "["
        rb = ")" if math.isinf(hi) else "]"
        finite = "a finite number " if not math.isfinite(val) else ""
        raise SceneError(f"{name}: must be {finite}in {lb}{lo:g}, {hi:g}{rb}, got {val!r}")
    return int(val) if integer else val


def _str(table: dict[str, Any], key: str, where: str, choices: tuple[str, ...] | None = None,
         default: str | None = None) -> str:
    name = f"{where}.{key}"
    if key not in table:
        if default is None:
            raise SceneError(f"{name}: required")
        return default
    val = table[key]
    if not isinstance(val, str):
        raise SceneError(f"{name}: expected a string, got {val!r}")
    if choices is not None and val not in choices:
        raise SceneError(f"{name}: must be one of {list(choices)}, got {val!r}")
    return val


def _points(val: Any, name: str, min_len: int) -> tuple[tuple[float, float], ...]:
    try:
        pts = tuple((float(x), float(y)) for x, y in val)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{name}: expected a list of [x, y] pairs, got {val!r}") from exc
    if len(pts) < min_len or not all(math.isfinite(c) for pt in pts for c in pt):
        raise SceneError(f"{name}: need at least {min_len} finite [x, y] points, got {val!r}")
    return pts


def _drop_none(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if v is not None}


# -- the scene's parts -------------------------------------------------------------------------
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


@dataclass(frozen=True)
class Geometry:
    """The structure's shape and mesh.

    ``kind`` is ``"rectangle"`` (``length`` x ``width``, lower-left corner at the origin),
    ``"polygon"`` (``vertices``) or ``"union"`` (``rectangles = [[x0, y0, x1, y1], ...]``,
    fused by gmsh). ``mesher``: ``"gmsh"`` (unstructured, the default) or ``"crossed"``
    (rectangles, and unions of rectangles whose corners lie on a grid of spacing
    ``mesh_size``: each square cell of side ``mesh_size`` cut into four triangles by its
    diagonals; symmetric about both axes).
    """

    kind: str
    mesh_size: float
    length: float | None = None
    width: float | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    rectangles: tuple[tuple[float, float, float, float], ...] | None = None
    mesher: str = "gmsh"

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Geometry:
        """Read ``[geometry]``."""
        w = "geometry"
        _check_keys(t, {"kind", "length", "width", "mesh_size", "vertices", "rectangles",
                        "mesher"}, w)
        kind = _str(t, "kind", w, ("rectangle", "polygon", "union"))
        mesher = _str(t, "mesher", w, ("gmsh", "crossed"), default="gmsh")
        h = _num(t, "mesh_size", w, lo=0.0, lo_open=True)
        kw: dict[str, Any] = {"kind": kind, "mesh_size": h, "mesher": mesher}
        if kind == "rectangle":
            kw["length"] = _num(t, "length", w, lo=0.0, lo_open=True)
            kw["width"] = _num(t, "width", w, lo=0.0, lo_open=True)
            if h > min(kw["length"], kw["width"]):
                raise SceneError(
                    f"geometry.mesh_size: must be <= min(length, width) = "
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
                raise SceneError(f"geometry.mesh_size: must be <= the structure's smallest "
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
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d: dict[str, Any] = {"kind": self.kind, "mesh_size": self.mesh_size, "mesher": self.mesher}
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


MONITOR_KINDS = ("bend_angle", "arrival", "switched", "lateral", "profile")


@dataclass(frozen=True)
class Monitor:
    """A quantity to record every step (see :mod:`continuum.monitors`).

    ``kind`` is one of ``bend_angle``, ``arrival`` (needs ``at = [x, y]``), ``switched``
    (needs ``where``), ``lateral`` or ``profile`` (eps_vol along ``line = [[x0, y0],
    [x1, y1]]``, e.g. a right edge); ``name`` labels it in ``summary.json``.
    """

    kind: str
    name: str = ""
    at: tuple[float, float] | None = None
    where: Box | None = None
    line: tuple[tuple[float, float], ...] | None = None

    @classmethod
    def from_table(cls, t: dict[str, Any], where: str) -> Monitor:
        """Read one ``[[monitors]]`` entry."""
        _check_keys(t, {"kind", "name", "at", "where", "line"}, where)
        kind = _str(t, "kind", where, MONITOR_KINDS)
        line = None
        if kind == "profile":
            if "line" not in t:
                raise SceneError(f"{where}.line: required for kind = 'profile'")
            line = _points(t["line"], f"{where}.line", 2)
            if len(line) != 2:
                raise SceneError(f"{where}.line: expected exactly two points [[x0, y0], [x1, y1]]")
            if line[0] == line[1]:
                raise SceneError(f"{where}.line: the two points coincide; the line needs a "
                                 "length")
        at = None
        if kind == "arrival":
            if "at" not in t:
                raise SceneError(f"{where}.at: required for kind = 'arrival'")
            at = _points([t["at"]], f"{where}.at", 1)[0]
        box = None
        if kind == "switched":
            if "where" not in t:
                raise SceneError(f"{where}.where: required for kind = 'switched'")
            box = Box.from_table(t["where"], f"{where}.where")
        extra = {k for k, owner in (("at", "arrival"), ("where", "switched"), ("line", "profile"))
                 if k in t and kind != owner}
        if extra:
            raise SceneError(f"{where}: key(s) {sorted(extra)} do not apply to kind = {kind!r}")
        return cls(kind=kind, name=_str(t, "name", where, default=""), at=at, where=box,
                   line=line)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d: dict[str, Any] = {"kind": self.kind}
        if self.name:
            d["name"] = self.name
        if self.at is not None:
            d["at"] = list(self.at)
        if self.where is not None:
            d["where"] = self.where.to_dict()
        if self.line is not None:
            d["line"] = [list(p) for p in self.line]
        return d


@dataclass(frozen=True)
class Logic:
    """Named inputs of a logic structure and its output (``[logic]``, Fig. 4E-G).

    ``inputs`` maps an input's name to the selector of the cells an impact on it closes;
    ``output`` names the ``switched`` monitor that reads the result. A single run uses the
    scene's ``[impact]`` as usual; :func:`continuum.studies.logic_table` runs every subset
    of the inputs.
    """

    inputs: dict[str, Box]
    output: str

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Logic:
        """Read ``[logic]`` with ``output`` and ``[logic.inputs.NAME]`` selectors."""
        _check_keys(t, {"inputs", "output"}, "logic")
        output = _str(t, "output", "logic")
        ins = t.get("inputs")
        if not isinstance(ins, dict) or not ins:
            raise SceneError("logic.inputs: expected a table of named selectors "
                             "([logic.inputs.A], ...)")
        return cls(inputs={n: Box.from_table(b, f"logic.inputs.{n}") for n, b in ins.items()},
                   output=output)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"output": self.output,
                "inputs": {n: b.to_dict() for n, b in self.inputs.items()}}


@dataclass(frozen=True)
class TimeSpec:
    """Time step ``dt`` [s], end time ``t_end`` [s] and a cap on the number of steps."""

    dt: float
    t_end: float
    max_steps: int = 100000

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> TimeSpec:
        """Read ``[time]``."""
        _check_keys(t, {"dt", "t_end", "max_steps"}, "time")
        dt = _num(t, "dt", "time", lo=0.0, lo_open=True)
        t_end = _num(t, "t_end", "time", lo=0.0, lo_open=True)
        if dt > t_end:
            raise SceneError(f"time.dt: must be <= time.t_end = {t_end:g}, got {dt:g}")
        n = int(_num(t, "max_steps", "time", lo=1, hi=10**7, default=100000, integer=True))
        return cls(dt=dt, t_end=t_end, max_steps=n)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"dt": self.dt, "t_end": self.t_end, "max_steps": self.max_steps}


@dataclass(frozen=True)
class Stop:
    """Stop rules besides the end time and step cap (each optional).

    Attributes
    ----------
    front_reached
        Stop when the front passes this distance along the probe line [m]; ``"end"`` means
        two mesh sizes before the line's end.
    front_stalled
        Stop when the front has moved less than ``stall_distance`` over this many steps (or
        no front exists for that many steps).
    stall_distance
        [m]; default: a quarter of the mesh size.
    all_switched
        Stop when every element is closer to its closed well than to its open one.
    """

    front_reached: float | str | None = None
    front_stalled: int | None = None
    stall_distance: float | None = None
    all_switched: bool = False

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Stop:
        """Read ``[stop]``."""
        _check_keys(t, {"front_reached", "front_stalled", "stall_distance", "all_switched"},
                    "stop")
        fr = t.get("front_reached")
        if fr is not None and fr != "end":
            fr = _num(t, "front_reached", "stop", lo=0.0)
        if isinstance(fr, str) and fr != "end":
            raise SceneError(f"stop.front_reached: a distance [m] or 'end', got {fr!r}")
        fs = t.get("front_stalled")
        if fs is not None:
            fs = int(_num(t, "front_stalled", "stop", lo=1, hi=10**6, integer=True))
        sd = _num(t, "stall_distance", "stop", lo=0.0, lo_open=True) \
            if "stall_distance" in t else None
        al = t.get("all_switched", False)
        if not isinstance(al, bool):
            raise SceneError(f"stop.all_switched: expected true or false, got {al!r}")
        return cls(front_reached=fr, front_stalled=fs, stall_distance=sd, all_switched=al)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return _drop_none({"front_reached": self.front_reached,
                           "front_stalled": self.front_stalled,
                           "stall_distance": self.stall_distance,
                           "all_switched": self.all_switched})


@dataclass(frozen=True)
class Output:
    """What to write.

    Attributes
    ----------
    probe
        Line ``[[x0, y0], [x1, y1]]`` along which the profile, the front and the x-t diagram
        are measured; default: the centre line of the bounding box, left to right.
    every
        Write fields (VTU) every this many steps (0: no field output).
    snapshots
        Times [s] of PNG snapshots of eps_vol on the deformed mesh.
    xt
        Write the x-t diagram (PNG) of eps_vol along the probe.
    vtu
        Write a VTU time series (``fields.pvd``) that ParaView opens.
    """

    probe: tuple[tuple[float, float], ...] | None = None
    every: int = 0
    snapshots: tuple[float, ...] = ()
    xt: bool = True
    vtu: bool = False

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Output:
        """Read ``[output]``."""
        _check_keys(t, {"probe", "every", "snapshots", "xt", "vtu"}, "output")
        probe = _points(t["probe"], "output.probe", 2) if "probe" in t else None
        if probe is not None and len(probe) != 2:
            raise SceneError("output.probe: expected exactly two points [[x0, y0], [x1, y1]]")
        if probe is not None and probe[0] == probe[1]:
            raise SceneError(f"output.probe: the two points coincide ({list(probe[0])}); "
                             "the probe line needs a length")
        snaps = t.get("snapshots", [])
        try:
            snaps_t = tuple(float(s) for s in snaps)
        except (TypeError, ValueError) as exc:
            raise SceneError(f"output.snapshots: expected a list of times, got {snaps!r}") from exc
        if any(s < 0 or not math.isfinite(s) for s in snaps_t):
            raise SceneError(f"output.snapshots: times must be >= 0, got {snaps!r}")
        for k in ("xt", "vtu"):
            if not isinstance(t.get(k, True), bool):
                raise SceneError(f"output.{k}: expected true or false, got {t[k]!r}")
        every = int(_num(t, "every", "output", lo=0, hi=10**6, default=0, integer=True))
        vtu = bool(t.get("vtu", every > 0))
        if vtu and every == 0:
            every = 10
        return cls(probe=probe, every=every, snapshots=tuple(sorted(snaps_t)),
                   xt=bool(t.get("xt", True)), vtu=vtu)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d: dict[str, Any] = {"every": self.every, "snapshots": list(self.snapshots),
                             "xt": self.xt, "vtu": self.vtu}
        if self.probe is not None:
            d["probe"] = [list(p) for p in self.probe]
        return d


@dataclass(frozen=True)
class Solver:
    """Newton settings (see :class:`continuum.solve.NewtonOptions`)."""

    rtol: float = 1e-8
    max_iter: int = 30
    max_cutbacks: int = 6
    linear_solver: str = "superlu"
    newmark_beta: float = 0.25
    newmark_gamma: float = 0.5
    # issue 13 (continuum/timestep.py, continuum/adapt.py): None = fixed dt, uniform mesh
    accuracy: float | None = None
    adapt_mesh: bool = False
    front_size: float | None = None
    max_elements: int = DEFAULT_MAX_ELEMENTS

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Solver:
        """Read ``[solver]``; the Newton options check the ranges.

        ``accuracy`` (in (0, 0.5]) turns on the error-controlled step
        (:mod:`continuum.timestep`); ``adapt_mesh = true`` the front-following remeshing
        (:mod:`continuum.adapt`), with the front's element size ``front_size`` [m]
        (default from ``[model] length`` and the accuracy); ``max_elements`` caps the mesh
        (checked before meshing).
        """
        _check_keys(t, {"rtol", "max_iter", "max_cutbacks", "linear_solver", "newmark",
                        "accuracy", "adapt_mesh", "front_size", "max_elements"}, "solver")
        acc = t.get("accuracy")
        if acc is not None:
            acc = _num(t, "accuracy", "solver", lo=0.0, lo_open=True, hi=0.5)
        adapt = t.get("adapt_mesh", False)
        if not isinstance(adapt, bool):
            raise SceneError(f"solver.adapt_mesh: must be true or false, got {adapt!r}")
        fs = t.get("front_size")
        if fs is not None:
            fs = _num(t, "front_size", "solver", lo=0.0, lo_open=True)
        nm = t.get("newmark", {})
        _check_keys(nm, {"beta", "gamma"}, "solver.newmark")
        s = cls(
            rtol=_num(t, "rtol", "solver", lo=0.0, lo_open=True, default=1e-8),
            max_iter=int(_num(t, "max_iter", "solver", lo=1, hi=1000, default=30, integer=True)),
            max_cutbacks=int(_num(t, "max_cutbacks", "solver", lo=0, hi=20, default=6,
                                  integer=True)),
            linear_solver=_str(t, "linear_solver", "solver", default="superlu"),
            newmark_beta=_num(nm, "beta", "solver.newmark", default=0.25),
            newmark_gamma=_num(nm, "gamma", "solver.newmark", default=0.5),
            accuracy=acc, adapt_mesh=adapt, front_size=fs,
            max_elements=int(_num(t, "max_elements", "solver", lo=1, hi=1e9,
                                  default=DEFAULT_MAX_ELEMENTS, integer=True)),
        )
        try:
            s.options()
        except ValueError as exc:
            raise SceneError(str(exc)) from exc
        return s

    def options(self) -> NewtonOptions:
        """The :class:`continuum.solve.NewtonOptions` these settings describe."""
        return NewtonOptions(rtol=self.rtol, max_iter=self.max_iter,
                             max_cutbacks=self.max_cutbacks, linear_solver=self.linear_solver,
                             newmark_beta=self.newmark_beta, newmark_gamma=self.newmark_gamma)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d = {"rtol": self.rtol, "max_iter": self.max_iter, "max_cutbacks": self.max_cutbacks,
             "linear_solver": self.linear_solver,
             "newmark": {"beta": self.newmark_beta, "gamma": self.newmark_gamma}}
        if self.accuracy is not None:
            d["accuracy"] = self.accuracy
        if self.adapt_mesh:
            d["adapt_mesh"] = True
        if self.front_size is not None:
            d["front_size"] = self.front_size
        if self.max_elements != DEFAULT_MAX_ELEMENTS:
            d["max_elements"] = self.max_elements
        return d


@dataclass(frozen=True)
class Model:
    """``[model]``: the continuum's physical length (``docs/continuum_length.md``).

    Attributes
    ----------
    length
        ``ell`` [m] of the micromorphic volumetric strain; 0 (default) is the paper's
        Eq. 5 exactly (no auxiliary field). Its meaning is the cell size ``L``.
    penalty
        ``kappa``: the coupling penalty ``H = kappa max |Psi''|`` (default 100).
    """

    length: float = 0.0
    penalty: float = 100.0

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Model:
        """Read ``[model]``."""
        _check_keys(t, {"length", "penalty"}, "model")
        length = _num(t, "length", "model", lo=0.0, default=0.0)
        penalty = _num(t, "penalty", "model", lo=0.0, lo_open=True, default=100.0)
        return cls(length=length, penalty=penalty)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"length": self.length, "penalty": self.penalty}


@dataclass(frozen=True)
class Scene:
    """A continuum simulation: geometry, designs, material regions, impact, time, stops, output."""

    name: str
    geometry: Geometry
    designs: dict[str, DoubleWell]
    material: Region
    time: TimeSpec
    regions: tuple[Region, ...] = ()
    impact: tuple[Box, ...] = ()
    defects: tuple[Defect, ...] = ()
    monitors: tuple[Monitor, ...] = ()
    stop: Stop = field(default_factory=Stop)
    output: Output = field(default_factory=Output)
    solver: Solver = field(default_factory=Solver)
    logic: Logic | None = None
    model: Model = field(default_factory=Model)
    source: str = ""  # file the scene was read from ("" when built in code)

    def __post_init__(self) -> None:
        for i, reg in enumerate((self.material, *self.regions)):
            where = "material" if i == 0 else f"regions[{i - 1}]"
            names = [reg.design] if reg.design else []
            if reg.grading is not None:
                names += [reg.grading.start, reg.grading.end]
            for n in names:
                if n not in self.designs:
                    raise SceneError(
                        f"{where}.design: unknown design {n!r}; defined designs are "
                        f"{sorted(self.designs)}"
                    )
        seen: dict[str, int] = {}
        for i, m in enumerate(self.monitors):
            name = m.name or f"{m.kind}{i}"  # as continuum.monitors names it
            if name in seen:
                raise SceneError(f"monitors[{i}].name: {name!r} is already the name of "
                                 f"monitors[{seen[name]}]; monitor names must be unique")
            seen[name] = i
        if self.logic is not None:
            switched = [m.name for m in self.monitors if m.kind == "switched"]
            if self.logic.output not in switched:
                raise SceneError(f"logic.output: no switched monitor named "
                                 f"{self.logic.output!r}; switched monitors are {switched}")

    @property
    def rho_max(self) -> float:
        """Largest mass density of any region (0: overdamped everywhere)."""
        return max((r.rho or 0.0) for r in (self.material, *self.regions))

    def to_dict(self) -> dict[str, Any]:
        """A table that :func:`scene_from_dict` turns back into an equal scene."""
        d: dict[str, Any] = {
            "schema": SCHEMA,
            "name": self.name,
            "geometry": self.geometry.to_dict(),
            "designs": {k: _design_to_dict(v) for k, v in self.designs.items()},
            "material": self.material.to_dict(),
            "time": self.time.to_dict(),
            "stop": self.stop.to_dict(),
            "output": self.output.to_dict(),
            "solver": self.solver.to_dict(),
        }
        if self.regions:
            d["regions"] = [r.to_dict() for r in self.regions]
        if self.impact:
            d["impact"] = [b.to_dict() for b in self.impact]
        if self.defects:
            d["defects"] = [x.to_dict() for x in self.defects]
        if self.monitors:
            d["monitors"] = [m.to_dict() for m in self.monitors]
        if self.logic is not None:
            d["logic"] = self.logic.to_dict()
        if self.model != Model():
            d["model"] = self.model.to_dict()
        return d

    def dumps(self) -> str:
        """TOML text of :meth:`to_dict`."""
        import tomli_w

        return tomli_w.dumps(self.to_dict())


def _design_to_dict(dw: DoubleWell) -> dict[str, Any]:
    d: dict[str, Any] = {"coeffs": list(dw.coeffs)}
    if dw.allow_monostable:
        d["monostable"] = True
    return d


def _read_design(t: dict[str, Any], where: str, base_dir: Path | None) -> DoubleWell:
    _check_keys(t, {"quartic", "coeffs", "file", "monostable"}, where)
    mono = t.get("monostable", False)
    if not isinstance(mono, bool):
        raise SceneError(f"{where}.monostable: expected true or false, got {mono!r}")
    given = [k for k in ("quartic", "coeffs", "file") if k in t]
    if len(given) != 1:
        raise SceneError(f"{where}: give exactly one of 'quartic', 'coeffs', 'file'; got {given}")
    key = given[0]
    try:
        if key == "file":
            path = Path(t["file"])
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            if not path.is_file():
                raise SceneError(f"{where}.file: no such DoubleWell file {str(path)!r}")
            try:
                dw = DoubleWell.load(path)
            except (OSError, ValueError, TypeError, KeyError, IndexError) as exc:
                raise SceneError(f"{where}.file: {str(path)!r} is not a DoubleWell JSON file "
                                 f"(samm fit writes one): {type(exc).__name__}: {exc}") from exc
            if dw.allow_monostable != mono:  # the scene decides, not the file: a file's
                # allow_monostable (samm fit writes one for a monostable curve) is ignored
                try:
                    dw = DoubleWell(dw.coeffs, allow_monostable=mono, name=dw.name,
                                    fit=dw.fit, domain=dw.domain)
                except DoubleWellError as exc:
                    raise SceneError(f"{where}.file {str(path)!r}: {exc}; the file's own "
                                     "allow_monostable does not count") from exc
            return dw
        vals = t[key]
        if key == "quartic" and (not isinstance(vals, list) or len(vals) != 3):
            raise SceneError(f"{where}.quartic: expected [c2, c3, c4] in Pa, got {vals!r}")
        if not isinstance(vals, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in vals
        ):
            raise SceneError(f"{where}.{key}: expected a list of numbers [Pa], got {vals!r}")
        return DoubleWell(tuple(float(v) for v in vals), allow_monostable=mono,
                          name=where.split(".")[-1])
    except DoubleWellError as exc:
        raise SceneError(f"{where}: {exc}") from exc


def scene_from_dict(data: dict[str, Any], base_dir: Path | None = None, source: str = "") -> Scene:
    """Build a :class:`Scene` from a parsed TOML table (relative files resolve in ``base_dir``)."""
    _check_keys(data, {"schema", "name", "geometry", "designs", "material", "regions", "impact",
                       "defects", "monitors", "time", "stop", "output", "solver", "logic",
                       "model"},
                 "scene")
    if data.get("schema") != SCHEMA:
        raise SceneError(f"schema: this samm reads schema = {SCHEMA}, got {data.get('schema')!r}")
    for key in ("geometry", "designs", "material", "time"):
        if key not in data:
            raise SceneError(f"{key}: required table missing")
        if key == "geometry":  # check the geometry's own keys before the next table
            geometry = Geometry.from_table(data["geometry"])
    designs_t = data["designs"]
    _check_keys(designs_t, set(designs_t), "designs")
    if not designs_t:
        raise SceneError("designs: define at least one design")
    designs = {n: _read_design(t, f"designs.{n}", base_dir) for n, t in designs_t.items()}
    regions = data.get("regions", [])
    if not isinstance(regions, list):
        raise SceneError("regions: expected an array of tables [[regions]]")
    impact = data.get("impact", [])
    impact_list = [impact] if isinstance(impact, dict) else impact
    defects = data.get("defects", [])
    name = data.get("name", "scene")
    if not isinstance(name, str):
        raise SceneError(f"name: expected a string, got {name!r}")
    return Scene(
        name=name,
        geometry=geometry,
        designs=designs,
        material=Region.from_table(data["material"], "material", base=True),
        regions=tuple(Region.from_table(r, f"regions[{i}]", base=False)
                      for i, r in enumerate(regions)),
        impact=tuple(Box.from_table(b, f"impact[{i}]" if len(impact_list) > 1 else "impact")
                     for i, b in enumerate(impact_list)),
        defects=tuple(Defect.from_table(x, f"defects[{i}]") for i, x in enumerate(defects)),
        monitors=tuple(Monitor.from_table(m, f"monitors[{i}]")
                       for i, m in enumerate(data.get("monitors", []))),
        time=TimeSpec.from_table(data["time"]),
        stop=Stop.from_table(data.get("stop", {})),
        output=Output.from_table(data.get("output", {})),
        solver=Solver.from_table(data.get("solver", {})),
        logic=Logic.from_table(data["logic"]) if "logic" in data else None,
        model=Model.from_table(data.get("model", {})),
        source=source,
    )


def load_scene(path: str | Path) -> Scene:
    """Read a scene TOML file; raises :class:`SceneError` naming any bad key."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene: no such file {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise SceneError(f"scene {path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
                         ) from exc
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene {path}: not valid TOML: {exc}") from exc
    return scene_from_dict(data, base_dir=path.parent, source=str(path))

