from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from continuum.adapt import AdaptSettings
from continuum.scene import ModelKind, SceneError, load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_strip_scene_loads():
    sc = load_scene(ROOT / "scenes" / "strip.toml")
    assert sc.geometry.length == 3.0
    assert sc.geometry.width == 0.3
    assert sc.material.mu == 1.0e6
    assert sc.material.beta / sc.time.dt == pytest.approx(0.2e6)  # the paper's beta/dt
    f = sc.designs["paper"].features
    assert f.eps_s == pytest.approx(0.28900, abs=5e-6)
    assert f.chi_b == pytest.approx(3886.1, abs=0.05)
    # the lattice of the paper's cells (docs/structure_models.md), dt under error control
    assert sc.model.kind is ModelKind.LATTICE
    assert sc.model.lattice is not None
    assert sc.model.lattice.cell_size == 0.027
    assert sc.model.lattice.orientation == 0.0
    assert sc.solver.accuracy is not None
    assert not sc.solver.adapt_mesh
    # the same strip as the length model (docs/continuum_length.md), resolved in the front
    # by the adaptive mesh (docs/continuum_adapt.md), and as the paper's Eq. 5 on a mesh
    ln = load_scene(ROOT / "scenes" / "length" / "strip.toml")
    assert ln.model.kind is ModelKind.CONTINUUM
    assert ln.model.length == 0.027
    assert ln.solver.adapt_mesh
    assert AdaptSettings.from_scene(ln).h_front <= ln.model.length
    eq5 = load_scene(ROOT / "scenes" / "eq5" / "strip.toml")  # the paper's Eq. 5
    assert eq5.model.length == 0.0
    for other in (ln, eq5):
        for key in ("kind", "length", "width"):
            assert other.to_dict()["geometry"][key] == sc.to_dict()["geometry"][key]


def test_round_trip_load_dump_load(tmp_path):
    sc = load_scene(ROOT / "scenes" / "strip.toml")
    path = tmp_path / "again.toml"
    path.write_text(sc.dumps())
    again = load_scene(path)
    assert again.to_dict() == sc.to_dict()
    assert again.designs["paper"].coeffs == sc.designs["paper"].coeffs


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"geometry__lenght": 3.0}, r"geometry: unknown key\(s\) \['lenght'\]"),
        ({"colour": "red"}, r"scene: unknown key\(s\) \['colour'\]"),
        ({"material__mu": -1.0}, r"material.mu: must be in \(0, inf\)"),
        ({"time__dt": 0.0}, r"time.dt: must be in \(0"),
        ({"time__dt": 1.0}, r"time.dt: must be <= time.t_end"),
        ({"geometry__mesh_size": 0.5}, r"geometry.mesh_size: must be <="),
        ({"geometry__kind": "circle"}, r"geometry.kind: must be one of"),
        ({"material__design": "nope"}, r"material.design: unknown design 'nope'"),
        ({"designs__paper": {"quartic": [1.0, 2.0]}}, r"designs.paper.quartic: expected"),
        ({"designs__paper": {"quartic": [585000.0, -1.0, 6041910.0]}}, r"monostable"),
        ({"schema": 2}, r"schema: this samm reads schema = 1"),
        ({"solver": {"linear_solver": "x"}}, r"solver.linear_solver: must be one of"),
        ({"stop__front_stalled": 0}, r"stop.front_stalled: must be in \[1"),
        ({"impact": {"x_maximum": 1.0}}, r"impact: unknown key"),
    ],
)
def test_bad_scenes_name_the_key(strip, over, match):
    with pytest.raises(SceneError, match=match):
        scene_from_dict(strip(**over))


def test_monostable_design_accepted_when_asked(strip):
    t = strip(designs__paper={"quartic": [585000.0, -1.0, 6041910.0], "monostable": True})
    sc = scene_from_dict(t)
    assert not sc.designs["paper"].bistable
    assert sc.designs["paper"].eps_open == 0.0


def test_design_from_file(strip, tmp_path):
    from fitting import DoubleWell

    DoubleWell.quartic(585000.0, -3677630.0, 6041910.0, name="fitted").save(tmp_path / "d.json")
    t = strip(designs__paper={"file": "d.json"})
    sc = scene_from_dict(t, base_dir=tmp_path)
    assert sc.designs["paper"].coeffs == (585000.0, -3677630.0, 6041910.0)
    with pytest.raises(SceneError, match=r"designs\.paper\.file: no such DoubleWell file"):
        scene_from_dict(strip(designs__paper={"file": "missing.json"}), base_dir=tmp_path)


def test_invalid_toml_is_reported(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("schema = = 1")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(p)
    assert tomllib  # the loader is tomllib


def test_regions_and_grading(strip):
    import numpy as np

    from continuum.mesh import build_mesh, element_properties

    t = strip(designs__soft={"quartic": [585000.0, -3677630.0, 6100000.0]})
    t["regions"] = [{"where": {"y_min": 0.15}, "mu": 2.0e6},
                    {"where": {"x_min": 0.75}, "grading": {"start": "paper", "end": "soft",
                                                           "along": "x", "layers": 3}}]
    sc = scene_from_dict(t)
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    x, y = mesh.centroids
    assert np.all(props.mu[y > 0.15] == 2.0e6)
    assert np.all(props.mu[y < 0.15] == 1.0e6)
    c4 = props.coeffs[2]
    assert np.all(c4[x < 0.75] == 6041910.0)
    levels = np.unique(c4[x > 0.75])
    np.testing.assert_allclose(levels, [6041910.0, 6070955.0, 6100000.0])
