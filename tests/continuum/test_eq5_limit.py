"""Eq. 5's mesh limit: the space-error model without a length, the run's note, the front size."""

from __future__ import annotations

import pytest

from continuum.adapt import AdaptSettings
from continuum.error_estimate import (
    EQ5_SPACE_ERROR_MODEL,
    mesh_dependence_note,
    space_error_estimate,
    structure_width,
)
from continuum.scene import SceneError, scene_from_dict

PAPER = [585000.0, -3677630.0, 6041910.0]
# the strip's measured speeds (docs/eq5_limit.md, gmsh adaptive, accuracy 0.02) and the
# fitted limit: the model must reproduce each run's distance to it
MEASURED = {0.025: 7.505, 0.0125: 5.557, 0.00625: 4.727, 0.003125: 4.366}
V0 = 4.100  # [m/s]


def _table(model: dict | None = None, geometry: dict | None = None, **solver: object) -> dict:
    g = {"kind": "rectangle", "length": 1.2, "width": 0.3, "mesh_size": 0.025}
    return {"schema": 1, "name": "eq5",
            "geometry": {**g, **(geometry or {})},
            "designs": {"p": {"quartic": PAPER}},
            "material": {"design": "p", "mu": 1e6, "beta": 200.0},
            "impact": {"x_max": 0.3}, "time": {"dt": 1e-3, "t_end": 0.1},
            "model": model or {}, "output": {"xt": False}, "solver": solver}


@pytest.mark.parametrize(("h", "v"), sorted(MEASURED.items()))
def test_eq5_model_reproduces_the_measured_distance_to_the_limit(h, v):
    # the fit's rms was 0.03 % of v; 1 % of the error itself (0.07-0.8) is the check's slack
    est = space_error_estimate(h, 0.0, "gmsh", width=0.3)
    assert est == pytest.approx(v / V0 - 1.0, rel=0.01, abs=2e-3), f"estimate {est:.4f}"


def test_eq5_estimate_needs_a_width_and_a_measured_mesher():
    assert space_error_estimate(0.01, 0.0, "gmsh") is None
    assert space_error_estimate(0.01, 0.0, "crossed", width=0.3) is None
    assert space_error_estimate(0.01, 0.0, "lattice", width=0.3) == 0.0
    # the length model keeps its own model (h / ell)
    assert space_error_estimate(0.027, 0.027, "gmsh", width=0.3) == pytest.approx(0.053)


def test_structure_width_is_the_rectangle_shorter_side():
    assert structure_width(scene_from_dict(_table()).geometry) == 0.3
    poly = {"kind": "polygon", "vertices": [[0, 0], [1, 0], [1, 0.3], [0, 0.3]]}
    assert structure_width(scene_from_dict(_table(geometry=poly)).geometry) is None


def test_accuracy_alone_sets_the_eq5_front_size():
    sc = scene_from_dict(_table(accuracy=0.05, adapt_mesh=True))
    st = AdaptSettings.from_scene(sc)
    coeff, order = EQ5_SPACE_ERROR_MODEL["gmsh"]
    # 2/3 of the accuracy to the mesh: the model at that size gives exactly the share
    assert coeff * (st.h_front / 0.3) ** order == pytest.approx(2.0 / 3.0 * 0.05, rel=1e-12)
    assert 0.3 / st.h_front == pytest.approx(167.0, rel=0.01), f"w / h = {0.3 / st.h_front}"
    # a given front size wins; without accuracy or on a polygon, Eq. 5 needs one
    sc = scene_from_dict(_table(accuracy=0.05, adapt_mesh=True, front_size=0.01))
    assert AdaptSettings.from_scene(sc).h_front == 0.01
    with pytest.raises(SceneError, match="front_size"):
        AdaptSettings.from_scene(scene_from_dict(_table(adapt_mesh=True)))
    poly = {"kind": "polygon", "vertices": [[0, 0], [1, 0], [1, 0.3], [0, 0.3]]}
    with pytest.raises(SceneError, match="front_size"):
        AdaptSettings.from_scene(scene_from_dict(_table(geometry=poly, accuracy=0.05,
                                                        adapt_mesh=True)))


def _note(table: dict, h_front: float | None) -> str:
    note = mesh_dependence_note(scene_from_dict(table), h_front)
    assert note is not None
    return note


def test_mesh_dependence_note_of_an_eq5_run():
    note = _note(_table(), None)  # uniform 0.025 m: w / 12, +83 % (measured +83.1 %)
    assert "83 %" in note, note
    assert "w / 12" in note, note
    note = _note(_table(adapt_mesh=True, front_size=0.003125), 0.003125)  # measured +6.5 %
    assert "7 %" in note, note
    assert "not estimated" in _note(_table(geometry={"mesher": "crossed"}), None)


def test_no_mesh_note_for_the_lattice_or_the_length_model():
    assert mesh_dependence_note(scene_from_dict(_table(model={"length": 0.027})), None) is None
    t = _table(model={"kind": "lattice", "cell_size": 0.027})
    del t["geometry"]["mesh_size"]
    assert mesh_dependence_note(scene_from_dict(t), None) is None
