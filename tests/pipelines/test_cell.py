from __future__ import annotations

import json

import numpy as np
import pytest

from cellfea.curve import EnergyCurve
from pipelines.cli import main


def _check_outputs(out, meshio):
    for name in ("curve.npz", "curve.json", "curve.png", "mesh.vtu", "run.json"):
        assert (out / name).exists(), name
        assert (out / name).stat().st_size > 0, name
    curve = EnergyCurve.load(out / "curve")
    run = json.loads((out / "run.json").read_text())
    assert run["settings"]["n_points"] == curve.n
    m = meshio.read(out / "mesh.vtu")
    assert m.cells[0].data.shape[0] == run["settings"]["n_elems"]
    assert curve.material.name == "latex"
    assert curve.geometry["L"] == pytest.approx(0.027)
    return curve, run


def _hill_mandel_gap(curve) -> float:
    """|W(end) - int tr(P) deps| / W(end) along the forward branch (dFbar/deps = I)."""
    fwd = curve.branch == 0
    trP = np.trace(curve.P[fwd], axis1=1, axis2=2)
    W = curve.W[fwd]
    return abs(W[-1] - np.trapezoid(trP, curve.eps_vol[fwd])) / W[-1]


@pytest.mark.gmsh
def test_samm_cell_writes_curve_plot_mesh_and_run_record(tmp_path):
    # coarsest mesh (803 P1 elements), closed branch to eps = 0.01 only: seconds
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
    curve, run = _check_outputs(out, meshio)
    assert run["settings"]["failure"] is None
    assert np.isclose(curve.eps_vol[-1], 0.01)
    assert np.all(np.diff(curve.W) > 0), "the closed branch rises from W = 0"
    assert curve.W[-1] > 0
    # Hill-Mandel on the written curve: W = int P : dFbar = int tr(P) deps. W is close to
    # quadratic here and tr(P) close to linear, so the trapezoid rule over >= 20 increments
    # is exact up to a relative O(d_eps^2) ~ 1e-6 (d_eps <= 2.5e-4); 1e-4 leaves room for
    # the Newton tolerance. A wrong stress (or a wrong dPi/dFbar of contact) misses by O(1).
    gap = _hill_mandel_gap(curve)
    assert gap < 1e-4, f"W(0.01) = {curve.W[-1]:.4g} Pa, |W - int tr P deps| / W = {gap:.2e}"


@pytest.mark.slow
@pytest.mark.gmsh
def test_samm_cell_default_resolution_finds_fold_and_open_branch(tmp_path):
    # the shipped defaults (P2, h_hinge 0.5 c, h_max 0.1 L, eps to 0.35 and back): minutes
    pytest.importorskip("gmsh")
    meshio = pytest.importorskip("meshio")
    out = tmp_path / "cell"
    assert main(["cell", "--out", str(out)]) == 0
    curve, run = _check_outputs(out, meshio)
    assert run["settings"]["failure"] is None, run["settings"]["failure"]
    # the closed branch folds (snaps open) once, near eps = 0.31 at this resolution
    sw = np.nonzero(curve.branch_switch & (curve.branch == 0))[0]
    assert sw.size >= 1, "no fold on the forward sweep"
    eps_fold = curve.eps_vol[sw[0] - 1]
    assert 0.28 < eps_fold < 0.34, f"fold at eps = {eps_fold:.4f}"
    # the open branch's minimum (benchmarks/README.md, cell mechanics: eps_s ~ 0.29,
    # W_s ~ 81 Pa for latex); 5 % covers this mesh's distance from the Richardson limit
    e1, W1 = curve.branch_curve(1)
    m = (e1 > 0.2) & (e1 < 0.34)
    k = int(np.argmin(np.where(m, W1, np.inf)))
    assert e1[k] == pytest.approx(0.29, abs=0.015), f"open minimum at eps = {e1[k]:.4f}"
    assert W1[k] == pytest.approx(81.0, rel=0.05), f"open minimum W = {W1[k]:.2f} Pa"
    # the backward sweep is complete (it stalled at eps ~ 0.14 before the contact fix)
    assert e1[0] == pytest.approx(0.0, abs=1e-9), f"backward sweep ends at {e1[0]:.4f}"


def test_samm_cell_bad_input_exits_2(tmp_path):
    assert main(["cell", "--out", str(tmp_path), "--eps-max", "-0.1"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--E", "-5"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--nu", "0.5"]) == 2
    # corner size above the hinge size, backward end past the forward end: before gmsh
    assert main(["cell", "--out", str(tmp_path), "--h-corner", "2.0"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--eps-min-backward", "0.4"]) == 2
