"""The geometry shapes: one class per ``geometry.kind`` behind :class:`Geometry`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from continuum.scene_readers import SceneError
from continuum.scene_shapes import SHAPES, Geometry, Polygon, Rectangle, RectUnion, Shape

TABLES = {
    "rectangle": {"kind": "rectangle", "length": 2.0, "width": 0.5, "mesh_size": 0.1},
    "polygon": {"kind": "polygon", "vertices": [[0, 0], [1, 0], [1.2, 0.5], [0.3, 0.6]],
                "mesh_size": 0.05},
    "union": {"kind": "union", "rectangles": [[0, 0, 1, 0.2], [0.8, 0, 1, 1]],
              "mesh_size": 0.1, "mesher": "crossed"},
}


def test_every_kind_has_one_shape_class():
    assert tuple(SHAPES) == ("rectangle", "polygon", "union")
    assert SHAPES == {"rectangle": Rectangle, "polygon": Polygon, "union": RectUnion}
    for kind, cls in SHAPES.items():
        assert issubclass(cls, Shape), cls
        assert cls.kind == kind, (kind, cls)


@pytest.mark.parametrize("kind", list(TABLES))
def test_geometry_answers_through_its_shape(kind):
    g = Geometry.from_table(dict(TABLES[kind]))
    shape = g.shape
    assert type(shape) is SHAPES[kind]
    assert g.bounds == shape.bounds
    assert g.area == shape.area
    assert g.estimated_elements() == shape.estimated_elements(g.mesh_size, g.mesher)
    x0, y0, x1, y1 = g.bounds
    rng = np.random.default_rng(0)
    xy = np.vstack([rng.uniform(x0 - 0.1, x1 + 0.1, 500), rng.uniform(y0 - 0.1, y1 + 0.1, 500)])
    np.testing.assert_array_equal(g.contains(xy, 0.01), shape.contains(xy, 0.01))
    assert Geometry.from_table(g.to_dict()) == g  # the table round trip


def test_shape_measures():
    r = Rectangle(2.0, 0.5)
    assert r.bounds == (0.0, 0.0, 2.0, 0.5)
    assert r.area == 1.0
    # a unit square as a polygon: area 1, the centre inside, a point 0.05 outside only
    # within a tolerance of 0.1
    sq = Polygon(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)))
    assert sq.area == pytest.approx(1.0, abs=1e-15)
    assert sq.contains([[0.5, 1.05], [0.5, 0.5]]).tolist() == [True, False]
    assert sq.contains([[1.05], [0.5]], 0.1).tolist() == [True]
    u = RectUnion(((0.0, 0.0, 1.0, 0.2), (0.8, 0.0, 1.0, 1.0)))
    assert u.bounds == (0.0, 0.0, 1.0, 1.0)
    assert u.area == pytest.approx(0.2 + 0.2, abs=1e-15)  # overlap counted twice
    # crossed estimate: 4 triangles per h x h square
    assert r.estimated_elements(0.1, "crossed") == 400
    assert r.estimated_elements(0.1, "gmsh") == math.ceil(4.0 / math.sqrt(3.0) * 100 * (1 - 1e-12))


def test_crossed_mesher_is_refused_where_the_shape_has_none():
    t = dict(TABLES["polygon"], mesher="crossed")
    with pytest.raises(SceneError, match="only available for kind = 'rectangle' or 'union'"):
        Geometry.from_table(t)
    t = dict(TABLES["union"], rectangles=[[0, 0, 1.05, 0.2]])
    with pytest.raises(SceneError, match="every corner must lie on the grid"):
        Geometry.from_table(t)
