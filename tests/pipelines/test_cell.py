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
    _check_states_and_handover(out, curve, meshio)


def _check_states_and_handover(out, curve, meshio):
    """states.pvd / states.json and the hand-over record of a closed-branch-only run."""
    # the hand-over ran: a closed-state mu, no open one (no backward sweep)
    h = curve.homogenised
    assert h["mu_closed"] > 0
    assert h["mu_open"] is None
    assert h["elastic_limit"]["exceeded"] is False
    meta = json.loads((out / "states.json").read_text())
    idx = [r["index"] for r in meta["states"]]
    # every 5th sample plus the last one (tagged) and the rest state
    assert idx == sorted({*range(0, curve.n, 5), curve.n - 1})
    assert "rest" in meta["states"][0]["tags"]
    assert "sweep_end" in meta["states"][-1]["tags"]
    pvd = (out / "states.pvd").read_text()
    assert pvd.count("<DataSet") == len(idx)
    rest = meshio.read(out / meta["states"][0]["file"])
    assert np.all(rest.point_data["displacement"] == 0.0)  # q = 0, eps = 0: no motion
    assert np.all(rest.cell_data["von_mises_kirchhoff"][0] == 0.0)
    end = meshio.read(out / meta["states"][-1]["file"])
    eps = meta["states"][-1]["eps_vol"]
    assert eps == pytest.approx(curve.eps_vol[-1])
    # u = (Fbar - I) X + w with Fbar = (1 + eps) I: displacement - fluctuation = eps X
    du = end.point_data["displacement"] - end.point_data["fluctuation"]
    np.testing.assert_allclose(du[:, :2], eps * end.points[:, :2], rtol=0, atol=1e-14)
    ps = end.cell_data["principal_strain"][0]
    # the largest element strain is the elastic-limit record's maximum at that state
    # (both: max over the quadrature points of max |lambda_i - 1|)
    assert ps.max() == pytest.approx(meta["states"][-1]["max_principal_strain"], rel=1e-12)
    assert ps.max() <= h["elastic_limit"]["max_value"] * (1 + 1e-12)
    assert ps.max() >= eps  # the ligaments strain more than the mean dilation
    # contact: a gap on the contact faces' nodes, nan elsewhere; at eps 0.01 every slit is
    # open (closed-branch sweeps touch from about 0.2275 on), so no node presses
    for st in (rest, end):
        gap, p = st.point_data["contact_gap"], st.point_data["contact_pressure"]
        assert np.isfinite(gap).any()
        assert np.all(gap[np.isfinite(gap)] > 0.0)
        assert np.all(p == 0.0)
    assert meta["states"][-1]["max_contact_pressure"] == 0.0
    assert meta["states"][-1]["min_contact_gap"] > 0.0
    assert "contact_gap [m]" in meta["fields"]["point"]


@pytest.mark.slow
@pytest.mark.gmsh
def test_samm_cell_default_resolution_finds_barrier_and_open_well(tmp_path):
    # the shipped defaults (P2, h_hinge 0.6 c, h_max 0.1 L, corners 0.06 c, eps to 0.35
    # and back past the branch crossing): under a minute. benchmarks/cell.md (cell
    # mechanics) measured on this mesh: fold at 0.283, barrier (branch crossing)
    # eps_b = 0.2329, open well eps_s = 0.2691 with W_s = 8.922 Pa (latex), 5.15 Pa deep;
    # the extrapolated limits are 0.2331, 0.2690, 8.895 Pa, and W_s moves by 0.2 - 0.5 %
    # per mesh level, so 3 % and 0.005 hold any rerun.
    pytest.importorskip("gmsh")
    meshio = pytest.importorskip("meshio")
    from fitting.features import curve_features

    out = tmp_path / "cell"
    assert main(["cell", "--out", str(out)]) == 0
    curve, run = _check_outputs(out, meshio)
    assert run["settings"]["failure"] is None, run["settings"]["failure"]
    sw = np.nonzero(curve.branch_switch & (curve.branch == 0))[0]
    assert sw.size >= 1, "no fold on the forward sweep"
    eps_fold = curve.eps_vol[sw[0] - 1]
    assert 0.27 < eps_fold < 0.31, f"fold at eps = {eps_fold:.4f}"
    f = curve_features(curve)
    assert f.bistable, f.reason
    assert f.eps_b == pytest.approx(0.2331, abs=0.005), f.eps_b
    assert f.eps_s == pytest.approx(0.2690, abs=0.005), f.eps_s
    assert f.W_s == pytest.approx(8.895, rel=0.03), f.W_s
    assert f.barrier > 0.4 * f.W_s, (f.barrier, f.W_s)
    # the backward sweep ends two points (increments of 0.005 or less) past the crossing
    e1, _ = curve.branch_curve(1)
    assert f.eps_b - 0.011 <= e1[0] < f.eps_b, f"backward sweep ends at {e1[0]:.4f}"


def test_samm_cell_bad_input_exits_2(tmp_path):
    assert main(["cell", "--out", str(tmp_path), "--eps-max", "-0.1"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--E", "-5"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--nu", "0.5"]) == 2
    # corner size above the hinge size, backward end past the forward end: before gmsh
    assert main(["cell", "--out", str(tmp_path), "--h-corner", "2.0"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--eps-min-backward", "0.4"]) == 2
    # the thin-ligament mesh options: a zone narrower than the ligament, a zero grading
    assert main(["cell", "--out", str(tmp_path), "--hinge-zone", "0.5"]) == 2
    assert main(["cell", "--out", str(tmp_path), "--grading", "0"]) == 2


@pytest.mark.gmsh
def test_samm_cell_linear_solvers_give_the_same_curve(tmp_path):
    # the same coarse closed-branch run with qdldl's LDL^T and with SciPy's SuperLU: the
    # same increments, and W to the Newton tolerance (decrement 1e-7 of the energy)
    pytest.importorskip("gmsh")
    common = ["--h-hinge", "1.0", "--h-max", "0.2", "--order", "1", "--eps-max", "0.01"]
    curves = {}
    for solver in ("qdldl", "superlu"):
        out = tmp_path / solver
        args = ["cell", "--out", str(out), *common, "--no-backward", "--linear-solver", solver]
        assert main(args) == 0
        curves[solver] = EnergyCurve.load(out / "curve")
    a, b = curves["qdldl"], curves["superlu"]
    assert np.array_equal(a.eps_vol, b.eps_vol)
    np.testing.assert_allclose(a.W, b.W, rtol=1e-6, atol=1e-12)


@pytest.mark.gmsh
def test_states_pvd_holds_the_exact_open_well(tmp_path):
    """states.pvd writes the open well found exactly, not its nearest sample.

    A coarse P2 cell (~10 s): the exact state's strain and energy are the reported
    eps_s and W_s to round-off, it sits in the series right after the sample nearest it
    (tagged ``open_well_sample``), and the VTU exists.
    """
    pytest.importorskip("gmsh")
    meshio = pytest.importorskip("meshio")
    out = tmp_path / "cell"
    assert main(["cell", "--out", str(out), "--h-hinge", "1.0", "--h-max", "0.2"]) == 0
    f = json.loads((out / "curve.json").read_text())["features_W"]
    states = json.loads((out / "states.json").read_text())["states"]
    k = next(i for i, r in enumerate(states) if "exact" in r["tags"])
    well = states[k]
    assert well["index"] is None
    assert "open_well" in well["tags"]
    assert well["eps_vol"] == pytest.approx(f["eps_s"], rel=1e-12)
    assert well["W"] == pytest.approx(f["W_s"], rel=1e-12)
    assert "open_well_sample" in states[k - 1]["tags"]
    assert sum("open_well" in r["tags"] for r in states) == 1
    m = meshio.read(out / well["file"])
    assert np.allclose(m.cell_data["eps_vol"][0], f["eps_s"], rtol=1e-12)
    assert well["file"] in (out / "states.pvd").read_text()
