from __future__ import annotations

import json

import numpy as np
import pytest

from cellfea.curve import EnergyCurve
from pipelines.cli import main


@pytest.mark.gmsh
def test_samm_cell_writes_curve_plot_mesh_and_run_record(tmp_path):
    pytest.importorskip("gmsh")
    meshio = pytest.importorskip("meshio")
    out = tmp_path / "cell"
    rc = main(
        [
            "cell",
            "--out",
            str(out),
            "--h-hinge",
            "1.0",
            "--h-max",
            "0.2",
            "--order",
            "1",
            "--eps-max",
            "0.01",
            "--no-backward",
        ]
    )
    assert rc == 0
    for name in ("curve.npz", "curve.json", "curve.png", "mesh.vtu", "run.json"):
        assert (out / name).exists(), name
    curve = EnergyCurve.load(out / "curve")
    assert np.isclose(curve.eps_vol[-1], 0.01)
    assert np.all(np.diff(curve.W) > 0), "the closed branch rises from W = 0"
    assert curve.W[-1] > 0
    assert curve.material.name == "latex"
    assert curve.geometry["L"] == pytest.approx(0.027)
    run = json.loads((out / "run.json").read_text())
    assert run["settings"]["failure"] is None
    assert run["settings"]["n_points"] == curve.n
    m = meshio.read(out / "mesh.vtu")
    assert m.cells[0].data.shape[0] == run["settings"]["n_elems"]


def test_samm_cell_bad_input_exits_2(tmp_path):
    assert main(["cell", "--out", str(tmp_path), "--eps-max", "-0.1"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--E", "-5"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--nu", "0.5"]) == 2
