"""Hostile-but-fair input: one clear line and exit 2, no traceback.

Never a write outside ``--out``; each test is one class of the issue's 41 failures.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import tomli_w

from pipelines.cli import main

PAPER = [585000.0, -3677630.0, 6041910.0]


def _scene(tmp_path, strip, name="s.toml", **over):
    p = tmp_path / name
    p.write_text(tomli_w.dumps(strip(**over)))
    return p


def _sim(tmp_path, scene, *extra):
    out = tmp_path / "out"
    return main(["simulate", str(scene), "--out", str(out), "--no-progress", *extra]), out


def _no_traceback(err: str) -> None:
    assert "Traceback" not in err


# -- the output folder -----------------------------------------------------------------------
def _commands(tmp_path, strip):
    scene = _scene(tmp_path, strip)
    table = tmp_path / "t.csv"
    table.write_text("0,0\n0.1,100\n0.2,50\n0.3,400\n")
    cfg = tmp_path / "m.toml"
    cfg.write_text('schema = 1\npoint = "analytic"\n[fixed]\nL = 0.027\nc = 0.025\n'
                   '[x]\nname = "a"\nvalues = [0.5]\n[y]\nname = "b"\nvalues = [0.1]\n')
    return {
        "simulate": ["simulate", str(scene), "--no-progress"],
        "cell": ["cell"],
        "fit": ["fit", str(table)],
        "design-map": ["design-map", str(cfg), "--no-progress"],
        "run": ["run", "--smoke"],
    }


@pytest.mark.parametrize("command", ["simulate", "cell", "fit", "design-map", "run"])
def test_out_that_is_a_file_is_refused_before_any_work(tmp_path, strip, capsys, command):
    argv = _commands(tmp_path, strip)[command]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main([*argv, "--out", str(blocker)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err
    assert "is an existing file" in err
    assert main([*argv, "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "lies under the file" in err
    _no_traceback(err)
    assert blocker.read_text() == "x"


# -- samm simulate: checks that used to run inside the work -----------------------------------
@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"defects": [{"polyline": [[5.0, 5.0], [6.0, 5.0]]}]},
         "defects[0].polyline: it does not pass through the structure"),
        ({"defects": [{"polyline": [[0.5, 0.1], [0.5, 0.1]]}]},
         "defects[0].polyline: two consecutive points coincide"),
        ({"monitors": [{"kind": "arrival", "at": [9.0, 0.1]}]},
         "monitors[0].at: point [9.0, 0.1] lies outside the structure"),
        ({"output": {"probe": [[0.0, 5.0], [1.0, 5.0]]}},
         "output.probe: the line [[0.0, 5.0], [1.0, 5.0]] does not run through"),
        ({"output": {"probe": [[0.2, 0.1], [0.2, 0.1]]}}, "output.probe: the two points coincide"),
        ({"monitors": [{"kind": "profile", "line": [[0.2, 0.1], [0.2, 0.1]]}]},
         "monitors[0].line: the two points coincide"),
        ({"impact": {"x_min": 4.0}}, "impact: the box"),
        ({"monitors": [{"kind": "lateral", "name": "m"}, {"kind": "bend_angle", "name": "m"}]},
         "monitors[1].name: 'm' is already the name of monitors[0]"),
        ({"material__mu": math.inf}, "material.mu: must be a finite number in (0, inf), got inf"),
        ({"geometry": {"kind": "polygon", "mesh_size": 0.1,
                       "vertices": [[0, 0], [1, 1], [1, 0], [0, 1]]}},
         "geometry.vertices: the outline crosses itself"),
        ({"geometry": {"kind": "polygon", "mesh_size": 0.1,
                       "vertices": [[0, 0], [1, 0], [2, 0]]}},
         "geometry.vertices: the outline folds back on itself at vertex 2"),
        ({"geometry": {"kind": "polygon", "mesh_size": 0.1,
                       "vertices": [[0, 0], [1, 0], [1, 0], [0, 1]]}},
         "geometry.vertices: need at least 3 distinct vertices"),
        ({"geometry": {"kind": "polygon", "mesh_size": 0.1,
                       "vertices": [[0, 0], [1, 0], [1, 1], [1, 0.5]]}},
         "geometry.vertices: the outline folds back"),
        ({"geometry__mesh_size": 1e-300}, "about 1,000,000,000,000,000,000 triangles"),
        # found by the fuzz suite: an empty design name reached the mesh (KeyError: '')
        ({"material__design": ""}, "material.design: the name of a design, got ''"),
        ({"material__mu": 10**400}, "material.mu: must be a finite number"),
        ({"geometry__mesh_size": 1e-6, "geometry__mesher": "gmsh"},
         "the mesh would have about 1,039,230,484,541 triangles"),
    ],
)
def test_simulate_refuses_before_meshing(tmp_path, strip, capsys, over, message):
    code, out = _sim(tmp_path, _scene(tmp_path, strip, **over))
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err
    _no_traceback(err)
    assert not any(out.iterdir())  # refused before scene.toml / run.json


def test_max_elements_limit_and_override(tmp_path, strip, capsys):
    # the 1.5 x 0.3 m strip at h = 0.05, crossed: 4 * 0.45 / 0.0025 = 720 triangles
    scene = _scene(tmp_path, strip, time__t_end=0.002)
    assert _sim(tmp_path, scene, "--max-elements", "719")[0] == 2
    assert "about 720 triangles (area 0.45 m^2), more than the limit 719" in capsys.readouterr().err
    assert _sim(tmp_path, scene, "--max-elements", "720")[0] == 0
    assert _sim(tmp_path, scene, "--max-elements", "0")[0] == 2
    assert "--max-elements: must be >= 1" in capsys.readouterr().err


def test_impact_that_selects_no_element_is_an_error(tmp_path, strip, capsys):
    # inside the bounding box but between the centroids of the crossed mesh
    code, _ = _sim(tmp_path, _scene(tmp_path, strip, impact={
        "x_min": 0.5, "x_max": 0.5001, "y_min": 0.1, "y_max": 0.1001}))
    err = capsys.readouterr().err
    assert code == 2
    assert "impact: the box" in err
    assert "selects no element" in err


def test_defect_on_no_mesh_edge_found_after_meshing_is_exit_2(tmp_path, strip, capsys):
    # inside the strip, but a 2 mm segment far from any edge of the 0.3 m crossed mesh
    # (a gmsh mesh embeds the polyline, so it always has edges on it)
    code, _ = _sim(tmp_path, _scene(
        tmp_path, strip, geometry={"kind": "rectangle", "length": 1.5, "width": 0.3,
                                   "mesh_size": 0.3, "mesher": "crossed"},
        defects=[{"polyline": [[0.75, 0.15], [0.752, 0.15]]}]))
    err = capsys.readouterr().err
    assert code == 2
    assert "defects[0].polyline: no mesh edge lies along it" in err
    _no_traceback(err)


def test_empty_region_and_late_snapshots_are_notes_in_the_summary(tmp_path, strip):
    code, out = _sim(tmp_path, _scene(
        tmp_path, strip, time__t_end=0.002, output={"snapshots": [0.0, 7.0], "xt": False},
        regions=[{"where": {"x_min": 0.5, "x_max": 0.5001, "y_min": 0.1, "y_max": 0.1001},
                  "mu": 2e6}]))
    assert code == 0
    notes = json.loads((out / "summary.json").read_text())["notes"]
    assert any("regions[0]: selects no element" in n for n in notes)
    assert any("output.snapshots: times [7.0] lie past time.t_end" in n for n in notes)


def test_malformed_scene_files(tmp_path, strip, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'name = "caf\xe9"\n')
    assert _sim(tmp_path, bad)[0] == 2
    assert "not UTF-8 text" in capsys.readouterr().err
    for i, text in enumerate(["not json", "[1, 2]", '{"schema": 1}']):
        f = tmp_path / f"w{i}.json"
        f.write_text(text)
        scene = _scene(tmp_path, strip, f"f{i}.toml", designs={"paper": {"file": f.name}})
        assert _sim(tmp_path, scene)[0] == 2
        err = capsys.readouterr().err
        assert "designs.paper.file" in err
        assert "is not a DoubleWell JSON file" in err
        _no_traceback(err)


# -- samm cell ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--d-eps-max", "-0.01"], "--d-eps-max: must be > 0"),
        (["--eps-max", "inf"], "--eps-max: must be a finite number"),
        (["--penalty", "inf"], "--penalty: must be a finite number"),
        (["--L", "nan"], "--L: must be a finite number"),
        (["--h-hinge", "0.05"], "the cell mesh would have about 381,700 triangles"),
        (["--h-max", "0.005", "--max-elements", "500000"], "about 682,639 triangles"),
        # found by the fuzz suite: h^2 underflowed to 0 in the estimate (internal error)
        (["--h-hinge", "1e-300"], "about 1,000,000,000,000,000,000 triangles"),
        (["--L", "0"], "--L: must be > 0"),
        (["--L", "1e-300"], "an input value is far out of scale"),  # fuzz: ZeroDivisionError
    ],
)
def test_cell_refuses_before_meshing(tmp_path, capsys, argv, message):
    out = tmp_path / "cell"
    assert main(["cell", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err
    _no_traceback(err)
    assert not any(out.iterdir())


# -- samm fit -----------------------------------------------------------------------------------
def _well_table(path, swap=False, nan_row=None, shift=0.0):
    e = np.linspace(0.0, 0.35, 36)
    W = 3.0 * (PAPER[0] * e**2 + PAPER[1] * e**3 + PAPER[2] * e**4) + shift
    if nan_row is not None:
        W[nan_row] = np.nan
    cols = (W, e) if swap else (e, W)
    np.savetxt(path, np.column_stack(cols), delimiter=",")
    return path


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"swap": True}, "The columns look swapped"),
        ({"nan_row": 5}, "1 row(s) with a non-finite value (NaN or inf), the first at row 5"),
        ({"shift": -5000.0}, "W = -5000 Pa < 0 at eps = 0"),
    ],
)
def test_fit_refuses_implausible_tables(tmp_path, capsys, kw, message):
    table = _well_table(tmp_path / "t.csv", **kw)
    for use in ("features", "lsq"):
        assert main(["fit", str(table), "--out", str(tmp_path / "o"), "--use", use]) == 2
        err = capsys.readouterr().err
        assert message in err
        _no_traceback(err)


def test_fit_writes_standard_json_and_rejects_nan_min_depth(tmp_path, capsys):
    table = _well_table(tmp_path / "t.csv")
    out = tmp_path / "o"
    assert main(["fit", str(table), "--out", str(out), "--min-depth", "nan"]) == 2
    assert "--min-depth: a finite energy density >= 0" in capsys.readouterr().err
    assert main(["fit", str(table), "--out", str(out), "--use", "lsq", "--degree", "4",
                 "--no-window"]) == 0

    def refuse(token):
        raise AssertionError(f"non-standard JSON constant {token}")

    for f in out.glob("*.json"):
        json.loads(f.read_text(), parse_constant=refuse)
    well = json.loads((out / "double_well.json").read_text())
    # the paper's quartic is in the table, so its least squares fit recovers it
    np.testing.assert_allclose(well["coeffs"][:3], PAPER, rtol=1e-6)


def test_fit_malformed_curve_files(tmp_path, capsys):
    (tmp_path / "c.json").write_text("[1, 2]")
    assert main(["fit", str(tmp_path / "c.json"), "--out", str(tmp_path / "o")]) == 2
    assert "expected a JSON object" in capsys.readouterr().err
    np.savez(tmp_path / "z.npz", eps_vol=np.linspace(0, 0.3, 10), W=np.arange(10.0))
    data = (tmp_path / "z.npz").read_bytes()
    (tmp_path / "z.npz").write_bytes(data[: len(data) // 2])
    assert main(["fit", str(tmp_path / "z.npz"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "not a readable .npz file" in err
    _no_traceback(err)


# -- samm design-map ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('[x]\nname = "a"\nvalues = [0.5]\n[y]\nname = "a"\nvalues = [0.4]\n',
         "the two swept parameters must differ, both are 'a'"),
        ('[x]\nname = "c"\nvalues = [0.5]\n[y]\nname = "b"\nvalues = [0.1]\n',
         "fixed: ['c'] also swept"),
        ('[x]\nname = "a"\nvalues = 3\n[y]\nname = "b"\nvalues = [0.1]\n',
         "x.values: a list of numbers, got 3"),
        ('[x]\nname = "a"\nstart = 0.4\nstop = 0.5\nnum = 1000000000\n'
         '[y]\nname = "b"\nvalues = [0.1]\n', "x.num: an integer in [1, 1000]"),
        ('[x]\nname = "a"\nvalues = [0.5, 0.4]\n[y]\nname = "b"\nvalues = [0.1]\n',
         "x: values must increase strictly"),
        ('[x]\nname = "a"\nvalues = [0.5]\n[y]\nname = "b"\nvalues = [0.1]\n'
         '[executor]\nworkers = "two"\n', "executor.workers: an integer >= 1"),
        ('[x]\nname = "a"\nvalues = [0.5]\n[y]\nname = "b"\nvalues = [0.1]\n'
         '[plot]\nfields = ["nope"]\n', "plot.fields: a list of map fields"),
        # found by the fuzz suite: an integer beyond int64 failed np.isfinite (TypeError);
        # 1e400 also overflows float()
        ('[x]\nname = "a"\nvalues = [1' + "0" * 400 + ']\n'
         '[y]\nname = "b"\nvalues = [0.1]\n', "x.values: expected finite numbers"),
        ('[x]\nname = 0\nvalues = [0.5]\n[y]\nname = "b"\nvalues = [0.1]\n',
         "x.name: a parameter name (text), got 0"),
    ],
)
def test_design_map_config_refused_before_any_point(tmp_path, capsys, body, message):
    cfg = tmp_path / "m.toml"
    cfg.write_text('schema = 1\npoint = "analytic"\n[fixed]\nL = 0.027\nc = 0.025\n' + body)
    out = tmp_path / "o"
    assert main(["design-map", str(cfg), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err
    _no_traceback(err)
    assert not any(out.iterdir())


def test_design_map_cell_cost_guard(tmp_path, capsys):
    cfg = tmp_path / "m.toml"
    cfg.write_text('schema = 1\npoint = "cell"\n[fixed]\nL = 0.027\n[cell]\nh_hinge = 0.01\n'
                   '[x]\nname = "a"\nvalues = [0.5]\n[y]\nname = "b"\nvalues = [0.1]\n')
    assert main(["design-map", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "the cell mesh would have about 9,504,722 triangles" in capsys.readouterr().err


# -- samm run: names are folder names --------------------------------------------------------
@pytest.mark.parametrize("name", ["../../x", "/tmp/samm-abs", "a/b", "..", "x y"])
def test_run_refuses_cell_names_that_leave_out(tmp_path, capsys, name):
    p = tmp_path / "deep" / "p.toml"
    p.parent.mkdir()
    p.write_text(tomli_w.dumps({
        "schema": 1, "cells": [{"name": name, "quartic": PAPER}],
        "scene": {"geometry": {"kind": "rectangle", "length": 1.0, "width": 0.2,
                               "mesh_size": 0.05}}}))
    before = set(tmp_path.rglob("*"))
    assert main(["run", str(p), "--out", str(tmp_path / "deep" / "o")]) == 2
    err = capsys.readouterr().err
    assert "cells[0].name" in err
    assert "may hold only letters" in err
    assert {q for q in set(tmp_path.rglob("*")) - before if "deep" not in q.parts} == set()
    assert not os.path.exists("/tmp/samm-abs/cell.json")


# -- internal errors are reported as such ---------------------------------------------------------
def test_internal_error_names_the_log(tmp_path, capsys, monkeypatch):
    import pipelines.fit

    def boom(*a, **k):
        raise KeyError("synthetic bug")

    monkeypatch.setattr(pipelines.fit, "load_curve_samples", boom)
    out = tmp_path / "o"
    assert main(["fit", "x.csv", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "internal error" in err
    assert str(out / "error.log") in err
    assert "KeyError: 'synthetic bug'" in (out / "error.log").read_text()
