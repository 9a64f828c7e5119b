"""The tutorial (docs/tutorial.md, examples/ex03_tutorial.py) runs end to end.

Tiny meshes: the cell is a coarse P1 mesh and the strip has 4 elements across, so the
numbers are checked against what the stages must give at any resolution (the verdict,
the kinematic range of the open well, a front that crosses, the final VTU frame, the
energy balance against its first-order scale), not against converged values.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ex03_tutorial.py"
DOC = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def _module():
    spec = importlib.util.spec_from_file_location("ex03_tutorial", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.gmsh
def test_tutorial_chain_runs_and_says_what_it_found(tmp_path):
    pytest.importorskip("gmsh")
    tut = _module()
    found = tut.run_tutorial(tmp_path)
    c, s = found["cell"], found["summary"]
    # the default design is bistable and c = 0.012 L keeps it so; its open well lies past
    # the rigid-unit open state eps_s = 0.25 (the hinges resist) and below the end 0.33
    assert c["verdict"] == "bistable"
    assert 0.25 < c["eps_s"] < 0.30, c
    assert c["eps_b"] < c["eps_s"], c
    assert c["W_b"] > c["W_s"] > 0.0, c
    # the quartic goes through the curve's open well exactly (chi = W / 3)
    w = found["well"]["features"]
    assert w["bistable"]
    assert w["eps_s"] == pytest.approx(c["eps_s"], abs=1e-6)
    assert w["chi_s"] == pytest.approx(c["W_s"] / 3.0, rel=1e-6)
    # the front crosses the strip: completed by reaching the end, with a positive velocity
    assert s["status"] == "completed", s["stop_reason"]
    assert s["stop_reason"].startswith("front reached")
    assert s["front"]["velocity"] is not None
    assert s["front"]["velocity"] > 0.0
    # the last ParaView frame is the final state
    assert found["vtu_times"][-1] == pytest.approx(s["t_final"], abs=1e-12)
    # dissipated energy matches the released energy to within the backward-Euler
    # scale dt v / width (first order in dt; the gap is a fraction of that scale)
    bal = s["energy"]["balance"]
    assert bal["released"] > 0.0
    assert abs(bal["relative_gap"]) < bal["expected_gap_scale"], bal
    text = tut.describe(found)
    assert "cell: bistable" in text
    assert "nan" not in text
    assert "None" not in text


def test_tutorial_page_shows_the_example_commands():
    """The page's commands are the script's: same cell options, same scene keys."""
    doc = DOC.read_text()
    tut = _module()
    assert " ".join(tut.CELL_ARGS) in doc
    assert "samm fit out/tutorial/cell --out out/tutorial/fit " + " ".join(tut.FIT_ARGS) in doc
    assert tut.SCENE in doc, "the page's scene block is the script's SCENE"
