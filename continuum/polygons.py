"""Plane polygons: area, bounds, and the check that an outline is simple (before gmsh).

Pure functions on vertex sequences ``[(x, y), ...]``, used by
:class:`continuum.scene.Geometry` when it reads a polygon (a self-intersecting outline
made gmsh's mesher hang) and by its cost estimate.
"""

from __future__ import annotations

from typing import Any

__all__ = ["MAX_POLYGON_VERTICES", "bounds", "check_polygon", "signed_area"]


def signed_area(v: Any) -> float:
    """Shoelace area of the closed polygon ``v`` (> 0 counter-clockwise)."""
    n = len(v)
    return 0.5 * sum(v[i][0] * v[(i + 1) % n][1] - v[(i + 1) % n][0] * v[i][1]
                     for i in range(n))


def bounds(vertices: Any, rectangles: Any) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` of a polygon's ``vertices``, or else of ``rectangles``."""
    if vertices is not None:
        xs = [v[0] for v in vertices]
        ys = [v[1] for v in vertices]
        return (min(xs), min(ys), max(xs), max(ys))
    rs = rectangles or ()
    return (min(r[0] for r in rs), min(r[1] for r in rs),
            max(r[2] for r in rs), max(r[3] for r in rs))


def _cross(o: Any, a: Any, b: Any) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _segments_meet(p1: Any, p2: Any, q1: Any, q2: Any, eps: float) -> bool:
    """Whether the closed segments p1-p2 and q1-q2 touch (``eps``: the collinearity slack)."""
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)) and \
            ((d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps)):
        return True

    def on(a: Any, b: Any, c: Any, d: float) -> bool:  # c on segment a-b, given collinear
        return abs(d) <= eps and min(a[0], b[0]) - 1e-15 <= c[0] <= max(a[0], b[0]) + 1e-15 \
            and min(a[1], b[1]) - 1e-15 <= c[1] <= max(a[1], b[1]) + 1e-15

    return on(q1, q2, p1, d1) or on(q1, q2, p2, d2) or on(p1, p2, q1, d3) or on(p1, p2, q2, d4)


MAX_POLYGON_VERTICES = 2000  # the simplicity check is O(n^2)


def check_polygon(vertices: tuple[tuple[float, float], ...], where: str
                  ) -> tuple[tuple[float, float], ...]:
    """A polygon gmsh can mesh: >= 3 distinct vertices, simple (no crossing), area > 0.

    A closing vertex equal to the first is dropped. Raises ``ValueError`` naming ``where``
    (a self-intersecting outline makes gmsh's mesher hang).
    """
    v = list(vertices)
    if len(v) > 1 and v[0] == v[-1]:
        v.pop()
    if len(v) > MAX_POLYGON_VERTICES:
        raise ValueError(f"{where}: at most {MAX_POLYGON_VERTICES} vertices, got {len(v)}")
    if len(set(v)) < 3 or len(set(v)) != len(v):
        raise ValueError(f"{where}: need at least 3 distinct vertices and no repeated vertex, "
                         f"got {[list(p) for p in vertices]}")
    x0, y0, x1, y1 = bounds(v, None)
    scale = max(x1 - x0, y1 - y0)
    n, eps = len(v), 1e-12 * scale**2
    for i in range(n):
        a, b, c = v[i], v[(i + 1) % n], v[(i + 2) % n]
        back = (b[0] - a[0]) * (c[0] - b[0]) + (b[1] - a[1]) * (c[1] - b[1]) < 0
        if abs(_cross(a, b, c)) <= eps and back:
            raise ValueError(f"{where}: the outline folds back on itself at vertex "
                             f"{(i + 1) % n} (a zero-width spike)")
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue  # adjacent edges share a vertex
            if _segments_meet(a, b, v[j], v[(j + 1) % n], eps):
                raise ValueError(f"{where}: the outline crosses itself (edge {i} meets edge "
                                 f"{j}); give the vertices in order around a simple polygon")
    if not abs(signed_area(v)) > 1e-12 * scale**2:
        raise ValueError(f"{where}: the polygon has zero area (collinear vertices)")
    return tuple(v)
