from __future__ import annotations

import json
import re

import pytest

from pipelines import fit_and_simulate as fas
from pipelines.cli import main


def _table(md: str, header_start: str) -> list[list[str]]:
    """Rows (cells split on '|') of the Markdown table whose header starts so."""
    lines = md.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(header_start))
    rows = []
    for ln in lines[i + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip("|").split("|")])
    return rows


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    pytest.importorskip("gmsh")
    out = tmp_path_factory.mktemp("run") / "out"
    assert main(["run", "--out", str(out), "--smoke"]) == 0
    return out


@pytest.mark.gmsh
def test_default_pipeline_writes_every_report_file(smoke_run):
    rep = json.loads((smoke_run / "report.json").read_text())
    for f in rep["files"]:
        assert (smoke_run / f).is_file(), f
    for f in ("report.md", "report.json", "run.json", "scene.toml", "chi.png", "cells.png",
              "simulation/summary.json", "simulation/xt.png", "simulation/velocity.png",
              "cells/fea/curve.npz", "cells/fea/mesh.vtu", "cells/fea/double_well.json",
              "cells/mid/curve.json", "cells/mid/double_well.json",
              "cells/paper/double_well.json"):
        assert f in rep["files"], f
    assert {c["name"]: c["source"] for c in rep["cells"]} == {
        "fea": "fea", "paper": "quartic", "mid": "curve", "fast": "curve"}
    sim = rep["simulation"]
    assert sim["status"] == "completed", sim["stop_reason"]
    # the strip is graded from chi_s = 2237.6 to 3400 Pa: the front accelerates
    v = [p[1] for p in sim["velocity_profile"]]
    assert v[-1] > v[0]


@pytest.mark.gmsh
def test_report_md_numbers_equal_report_json(smoke_run):
    rep = json.loads((smoke_run / "report.json").read_text())
    md = (smoke_run / "report.md").read_text()
    rows = {r[0]: r[1:] for r in _table(md, "| cell |")}
    assert set(rows) == {c["name"] for c in rep["cells"]}
    for c in rep["cells"]:
        assert rows[c["name"]] == [fas._fmt(c.get(k)) for k in fas.CELL_COLUMNS], c["name"]
        co = re.search(rf"^- {c['name']}: (.*)$", md, re.M).group(1)
        assert co.split(" (")[0] == ", ".join(fas._fmt(x) for x in c["coeffs"])
    sim = {r[0]: r[1] for r in _table(md, "| quantity |")}
    assert sim == {k: fas._fmt(rep["simulation"].get(k)) for k in fas.SIM_KEYS}
    vel = _table(md, "| x | v |")
    assert vel == [[fas._fmt(x), fas._fmt(v)] for x, v in rep["simulation"]["velocity_profile"]]
    # and report.json's simulation numbers are those of the simulation's own summary
    summ = json.loads((smoke_run / "simulation" / "summary.json").read_text())
    assert rep["simulation"]["velocity"] == summ["front"]["velocity"]
    assert rep["simulation"]["steps"] == summ["steps"]
    well = json.loads((smoke_run / "cells" / "mid" / "double_well.json").read_text())
    assert next(c["coeffs"] for c in rep["cells"] if c["name"] == "mid") == well["coeffs"]


@pytest.mark.gmsh
def test_rerun_reuses_the_cell_fea(smoke_run, tmp_path, monkeypatch):
    import cellfea.solve

    def _no_fea(*args, **kwargs):
        raise AssertionError("the cell FEA ran again")

    monkeypatch.setattr(cellfea.solve, "solve_cell", _no_fea)
    out = tmp_path / "again"
    assert fas.main(["--out", str(out), "--smoke", "--cache", str(smoke_run / "cache")]) == 0
    rep = json.loads((out / "report.json").read_text())
    fea = next(c for c in rep["cells"] if c["name"] == "fea")
    assert fea["cached"] is True
    first = json.loads((smoke_run / "report.json").read_text())
    assert fea["cache_key"] == next(c for c in first["cells"] if c["name"] == "fea")["cache_key"]


def test_curves_and_quartics_without_fea(tmp_path):
    data = fas.default_pipeline_path().parent
    p = tmp_path / "p.toml"
    text = fas.default_pipeline_path().read_text()
    text = text.replace('curve = "curves/', f'curve = "{data}/curves/')
    start = text.index("[[cells]]\nname = \"fea\"")
    end = text.index("[[cells]]\nname = \"paper\"")
    text = text[:start] + text[end:]
    text = text.replace("mesh_size = 0.025", "mesh_size = 0.075")
    p.write_text(text)
    rep = fas.run_pipeline(p, tmp_path / "out")
    assert [c["name"] for c in rep["cells"]] == ["paper", "mid", "fast"]
    assert all(c["bistable"] for c in rep["cells"])
    mid = next(c for c in rep["cells"] if c["name"] == "mid")
    assert abs(mid["chi_s"] - 2800.0) < 1.0  # the fitter recovers the sampled quartic


def test_bad_pipelines_name_the_key(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('schema = 1\n[[cells]]\nname = "x"\nquartic = [1.0, -3.0, 3.0]\nmesh = {}\n'
                 '[scene]\n')
    assert fas.main([str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "cells[0]: key(s) ['mesh'] apply only to cells with 'geometry'" in err
    p.write_text('schema = 1\n[[cells]]\nname = "x"\nquartc = [1.0]\n[scene]\n')
    with pytest.raises(fas.PipelineError, match=r"cells\[0\]: unknown key\(s\) \['quartc'\]"):
        fas.load_pipeline(p)
    p.write_text('schema = 1\n[[cells]]\nname = "x"\nquartic = [585000.0, -3677630.0, '
                 '6041910.0]\n[scene.designs.d]\ncell = "y"\n')
    with pytest.raises(fas.PipelineError, match=r"scene\.designs\.d\.cell: unknown cell 'y'"):
        fas.load_pipeline(p)
