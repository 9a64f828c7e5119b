from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from cellfea.handover import HandoverRecord
from continuum.scene import ModelKind
from fitting import DoubleWell
from fitting.samples import EnvelopeSamples
from pipelines import fit_and_simulate as fas
from pipelines import run_report as rr
from pipelines.cli import main
from pipelines.run_config import (
    CellSource,
    HandoverSpec,
    MuState,
    Pipeline,
    check_fit,
    load_pipeline,
)
from pipelines.run_handover import CellResult, build_scene, with_mu_state

FEA_CELLS = ("c009", "c010", "c011")  # the default's FEA cells, hinge c = 0.009 ... 0.011 L


def _kinked_curve(W_s: float = 13850.0) -> tuple[np.ndarray, np.ndarray]:
    """Lower envelope of a closed and an open branch, like a bistable cell's FEA curve.

    Closed branch 4e5 eps^2 (W = 21.6 kPa at 0.232), open branch a parabola about
    eps_s = 0.267 with its minimum W_s; they cross (a kink) near eps = 0.232.
    """
    e = np.linspace(0.0, 0.34, 137)
    closed = 4.0e5 * e**2
    opened = W_s + 0.5 * 1.4e7 * (e - 0.267) ** 2
    return e, np.minimum(closed, opened)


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
    """The built-in pipeline with --smoke: three P1 cell FEAs (2 processes, ~40-60 s)."""
    pytest.importorskip("gmsh")
    out = tmp_path_factory.mktemp("run") / "out"
    assert main(["run", "--out", str(out), "--smoke"]) == 0
    return out


@pytest.mark.slow
@pytest.mark.gmsh
def test_default_pipeline_writes_every_report_file(smoke_run):
    rep = json.loads((smoke_run / "report.json").read_text())
    for f in rep["files"]:
        assert (smoke_run / f).is_file(), f
    for f in ("report.md", "report.json", "run.json", "scene.toml", "chi.png", "cells.png",
              "simulation/summary.json", "simulation/xt.png", "simulation/velocity.png",
              "simulation_closed/summary.json", "scene_closed.toml",
              *(f"cells/{n}/{f}" for n in FEA_CELLS
                for f in ("curve.npz", "mesh.vtu", "double_well.json")),
              "cells/paper/double_well.json"):
        assert f in rep["files"], f
    assert {c["name"]: c["source"] for c in rep["cells"]} == {
        **dict.fromkeys(FEA_CELLS, "fea"), "paper": "quartic"}
    cells = {c["name"]: c for c in rep["cells"]}
    for n in FEA_CELLS:  # every FEA cell is bistable, fitted with the features exact
        c = cells[n]
        assert c["bistable"], (n, c.get("fit_failure"))
        assert c["fit"]["method"] == "auto", c["fit"]
        assert c["fit_chosen"].startswith("exact_deg"), c["fit_choice"]
        # the handed-on well holds the curve's barrier (from the open well) and open well
        # (exact by construction; 5 % is the pipeline's tolerance)
        assert abs(c["barrier_error"]) < 0.05
        assert abs(c["eps_s_error"]) < 0.05
        # each FEA cell hands over mu (closed, open) and its size L; latex
        # stays elastic (margin < 1)
        h = c["handover"]
        assert h["L"] == pytest.approx(0.027)
        assert h["mu_closed"] > 0
        assert h["mu_open"] > 0
        assert h["elastic_limit_exceeded"] is False
    chi_s = [cells[n]["chi_s"] for n in FEA_CELLS]
    assert chi_s == sorted(chi_s), f"chi_s not graded by c: {chi_s}"
    # the scene's mu is the cells' open-state mu per region (graded: the mean of the two
    # end cells) and its length the cells' L: nothing tuned
    sh = rep["scene_handover"]
    mu = {n: cells[n]["handover"]["mu_open"] for n in FEA_CELLS}
    assert [r["mu"] for r in sh["regions"]] == pytest.approx(
        [mu["c009"], (mu["c009"] + mu["c010"]) / 2, (mu["c010"] + mu["c011"]) / 2], rel=1e-12)
    assert sh["length"] == pytest.approx(0.027)
    assert sh["compare"]["mu_state"] == "closed"
    assert sh["compare"]["simulation"]["status"] == "completed"
    sim = rep["simulation"]
    assert sim["status"] == "completed", sim["stop_reason"]
    # the strip is graded from the thinnest hinge (lowest chi_s) to the thickest: the
    # front runs through all three and accelerates
    x = [p[0] for p in sim["velocity_profile"]]
    v = [p[1] for p in sim["velocity_profile"]]
    assert x[0] < 1.0, x
    assert x[-1] > 2.5, x
    assert v[-1] > v[0], v


@pytest.mark.slow
@pytest.mark.gmsh
def test_report_md_numbers_equal_report_json(smoke_run):
    rep = json.loads((smoke_run / "report.json").read_text())
    md = (smoke_run / "report.md").read_text()
    rows = {r[0]: r[1:] for r in _table(md, "| cell |")}
    assert set(rows) == {c["name"] for c in rep["cells"]}
    for c in rep["cells"]:
        assert rows[c["name"]] == [rr.format_value(c.get(k)) for k in rr.CELL_COLUMNS], c["name"]
        co = re.search(rf"^- {c['name']}: (.*)$", md, re.M).group(1)
        assert co.split(" (")[0] == ", ".join(rr.format_value(x) for x in c["coeffs"])
    sim = {r[0]: r[1] for r in _table(md, "| quantity |")}
    assert sim == {k: rr.format_value(rep["simulation"].get(k)) for k in rr.SIM_KEYS}
    vel = _table(md, "| x [m] | v [m/s] |")
    assert vel == [[rr.format_value(x), rr.format_value(v)]
                   for x, v in rep["simulation"]["velocity_profile"]]
    # and report.json's simulation numbers are those of the simulation's own summary
    summ = json.loads((smoke_run / "simulation" / "summary.json").read_text())
    assert rep["simulation"]["velocity"] == summ["front"]["velocity"]
    assert rep["simulation"]["steps"] == summ["steps"]
    well = json.loads((smoke_run / "cells" / "c010" / "double_well.json").read_text())
    assert next(c["coeffs"] for c in rep["cells"] if c["name"] == "c010") == well["coeffs"]
    c010 = next(c for c in rep["cells"] if c["name"] == "c010")
    assert well["handover"] == c010["handover"]  # mu and L travel beside chi
    chain = {r[0]: r[1:] for r in _table(md, "| cell | c |")}
    assert chain["c010"] == [rr.format_value(v) for v in rr.chain_row(c010)]
    fits = {r[0]: r[1:] for r in _table(md, "| cell | fit |")}
    assert set(fits) == set(FEA_CELLS)
    for c in rep["cells"]:
        if c["name"] in fits:
            assert fits[c["name"]] == [rr.fit_text(c["fit"], c.get("fit_chosen")) if k == "fit"
                                       else rr.format_value(c.get(k)) for k in rr.FIT_COLUMNS]


@pytest.mark.slow
@pytest.mark.gmsh
def test_rerun_reuses_the_cell_fea(smoke_run, tmp_path, monkeypatch):
    import cellfea.solver.solve

    def _no_fea(*args, **kwargs):
        raise AssertionError("the cell FEA ran again")

    monkeypatch.setattr(cellfea.solver.solve, "solve_cell", _no_fea)
    out = tmp_path / "again"
    assert fas.main(["--out", str(out), "--smoke", "--cache", str(smoke_run / "cache")]) == 0
    rep = json.loads((out / "report.json").read_text())
    first = {c["name"]: c for c in json.loads((smoke_run / "report.json").read_text())["cells"]}
    assert first["c009"]["cached"] is False  # the first run computed them ...
    assert json.loads((smoke_run / "report.json").read_text())["fea_parallel"]["computed"] == 3
    assert rep["fea_parallel"]["computed"] == 0
    for fea in (c for c in rep["cells"] if c["source"] == "fea"):  # ... this one did not
        assert fea["cached"] is True, fea["name"]
        assert fea["cache_key"] == first[fea["name"]]["cache_key"]


_NO_FEA = """schema = 1
[[cells]]
name = "paper"
quartic = [585000.0, -3677630.0, 6041910.0]
[[cells]]
name = "kinked"
curve = "kinked.csv"
{fit}
[scene]
schema = 1
name = "strip"
[scene.geometry]
kind = "rectangle"
length = 3.0
width = 0.3
mesh_size = 0.075
[scene.designs.paper]
cell = "paper"
[scene.designs.kinked]
cell = "kinked"
[scene.material]
design = "paper"
mu = 1.0e7
beta = 2000.0
[[scene.regions]]
where = {{ x_min = 1.5 }}
design = "kinked"
[scene.impact]
x_max = 0.3
[scene.time]
dt = 1.0e-3
t_end = 1.0
[scene.stop]
front_reached = "end"
front_stalled = 100
"""


def _no_fea_pipeline(tmp_path, fit: str = ""):
    e, W = _kinked_curve()
    np.savetxt(tmp_path / "kinked.csv", np.column_stack([e, W]), delimiter=",")
    p = tmp_path / "p.toml"
    p.write_text(_NO_FEA.format(fit=fit))
    return p


def test_curve_cells_with_the_auto_fit_run_without_a_cut(tmp_path):
    # auto with the curvature bound: before it, auto handed on a degree-12/14 polynomial
    # whose sharp barrier stopped the strip's Newton at t = 0.26 s (docs/fitting.md)
    rep = fas.run_pipeline(_no_fea_pipeline(tmp_path), tmp_path / "out")
    k = rep["cells"][1]
    assert k["fit"]["method"] == "auto"
    assert k["fit_chosen"].startswith("exact_deg"), k["fit_choice"]
    assert abs(k["barrier_error"]) < 0.05
    assert abs(k["eps_s_error"]) < 0.05
    sm = json.loads((tmp_path / "out" / "simulation" / "summary.json").read_text())
    assert sm["status"] == "completed", sm["stop_reason"]
    assert "front reached" in sm["stop_reason"]
    # no step needed a smaller dt (measured: none, no line-search backtrack either)
    assert sm["solver"]["steps_cut"] == 0
    assert sm["solver"]["cutbacks"] == 0


def test_curve_cells_with_the_lsq_fit(tmp_path):
    # the windowed lsq fit, asked for
    rep = fas.run_pipeline(_no_fea_pipeline(tmp_path, 'fit = { method = "lsq" }'),
                           tmp_path / "out")
    assert [c["name"] for c in rep["cells"]] == ["paper", "kinked"]
    assert all(c["bistable"] for c in rep["cells"])
    k = rep["cells"][1]
    assert k["fit"]["eps_max"] == pytest.approx(2 * k["curve_eps_s"] - k["curve_eps_b"])
    assert (k["fit"]["method"], k["fit"]["degree"], k["fit_chosen"]) == ("lsq", 8, "lsq")
    # its barrier from the open well is ~45 % low: reported against the curve's
    assert -0.6 < k["barrier_error"] < -0.3, k["barrier_error"]
    # the degree-8 fit keeps the open well near the curve's: a smooth polynomial through
    # a kinked envelope puts it up to ~0.01 further out (0.008 on the FEA curves) and
    # within 3 % in chi_s; and it has a real barrier
    assert abs(k["eps_s"] - k["curve_eps_s"]) < 0.012, (k["eps_s"], k["curve_eps_s"])
    assert abs(k["chi_s"] / k["curve_chi_s"] - 1.0) < 0.03, (k["chi_s"], k["curve_chi_s"])
    assert k["eps_b"] == pytest.approx(k["curve_eps_b"], abs=0.01)
    assert k["barrier"] > 0.3 * (k["curve_chi_b"] - k["curve_chi_s"]), k
    # rms misfit ~6 % of chi_s, most of it at the kink (5-7 % on the FEA curves)
    assert 0.0 < k["fit_residual_rms"] < 0.08 * k["curve_chi_s"], k["fit_residual_rms"]
    assert rep["simulation"]["status"] == "completed", rep["simulation"]["stop_reason"]
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| kinked | lsq, eps <= " in md


def test_fit_option_features_and_degree(tmp_path):
    s = EnvelopeSamples.from_table(*_kinked_curve())
    w, info = fas.fit_cell(s, check_fit({}, "fit"))  # auto: the exact fit, within 5 %
    assert info["fit_chosen"].startswith("exact_deg"), info["fit_choice"]
    assert abs(info["barrier_error"]) < 1e-6
    assert abs(info["eps_s_error"]) < 1e-6
    assert w.features.barrier == pytest.approx(info["curve_barrier"], rel=1e-6)
    q, info = fas.fit_cell(s, check_fit({"method": "features"}, "fit"))
    f = q.features
    # the paper's quartic is exact at eps_s but its own barrier lands far below the kink
    assert f.bistable
    assert f.eps_s == pytest.approx(info["curve_eps_s"], abs=1e-9)
    assert f.eps_b < info["curve_eps_b"] - 0.05, (f.eps_b, info["curve_eps_b"])
    assert info["fit_residual_rms"] > 10 * fas.fit_cell(s, check_fit(
        {"method": "lsq"}, "fit"))[1]["fit_residual_rms"]
    for deg in (6, 8):
        w, info = fas.fit_cell(s, check_fit({"method": "lsq", "degree": deg}, "fit"))
        assert w.features.bistable, deg
        assert abs(w.features.eps_s - info["curve_eps_s"]) < 0.01, (deg, w.features.eps_s)
        assert len(w.coeffs) == deg - 1
    w, info = fas.fit_cell(s, check_fit({"method": "lsq", "eps_max": 0.3}, "fit"))
    assert (info["fit"]["method"], info["fit"]["degree"], info["fit"]["weight"],
            info["fit"]["eps_max"]) == ("lsq", 8, "relative", 0.3)
    assert w.features.bistable
    # uniform weights follow the large energies and lose the closed well (c2 < 0) here:
    # no well, and the record says why
    w, info = fas.fit_cell(s, check_fit({"method": "lsq", "weight": "uniform"}, "fit"))
    assert w is None
    assert "c2 must be > 0" in info["fit_failure"], info
    assert "would be 'exact_deg" in info["fit_failure"]  # no silent fallback


@pytest.mark.parametrize(("fit", "match"), [
    ('fit = { method = "lsq", degre = 8 }', r"cells\[1\]\.fit: unknown key\(s\) \['degre'\]"),
    ('fit = { method = "spline" }',
     r"cells\[1\]\.fit\.method: one of \['auto', 'features', 'lsq', 'exact'\]"),
    ('fit = { extra_degrees = [5] }', r"cells\[1\]\.fit\.extra_degrees: even integers"),
    ('fit = { method = "lsq", degree = 7 }', r"cells\[1\]\.fit\.degree: an even integer"),
    ('fit = { method = "lsq", degree = 2 }', r"cells\[1\]\.fit\.degree: an even integer"),
    ('fit = { method = "lsq", eps_max = -0.1 }', r"cells\[1\]\.fit\.eps_max: a strain > 0"),
    ('fit = { method = "lsq", weight = "log" }', r"cells\[1\]\.fit\.weight: one of"),
    ('fit = { method = "features", tolerance = 1.5 }',
     r"cells\[1\]\.fit\.tolerance: a fraction in \(0, 1\)"),
    ('fit = "lsq"', r"cells\[1\]\.fit: expected a table"),
])
def test_bad_fit_option_names_the_key(tmp_path, fit, match):
    p = _no_fea_pipeline(tmp_path, fit)
    with pytest.raises(fas.PipelineError, match=match):
        load_pipeline(p)


def test_fit_option_only_on_fitted_cells(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('schema = 1\n[[cells]]\nname = "x"\nquartic = [585000.0, -3677630.0, '
                 '6041910.0]\nfit = { method = "lsq" }\n[scene]\n')
    with pytest.raises(fas.PipelineError, match=r"cells\[0\]\.fit: applies only to cells "
                       r"with 'geometry' or 'curve'"):
        load_pipeline(p)


def test_bad_pipelines_name_the_key(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('schema = 1\n[[cells]]\nname = "x"\nquartic = [1.0, -3.0, 3.0]\nmesh = {}\n'
                 '[scene]\n')
    assert fas.main([str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "cells[0]: key(s) ['mesh'] apply only to cells with 'geometry'" in err
    p.write_text('schema = 1\n[[cells]]\nname = "x"\nquartc = [1.0]\n[scene]\n')
    with pytest.raises(fas.PipelineError, match=r"cells\[0\]: unknown key\(s\) \['quartc'\]"):
        load_pipeline(p)
    p.write_text('schema = 1\n[[cells]]\nname = "x"\nquartic = [585000.0, -3677630.0, '
                 '6041910.0]\n[scene.designs.d]\ncell = "y"\n')
    with pytest.raises(fas.PipelineError, match=r"scene\.designs\.d\.cell: unknown cell 'y'"):
        load_pipeline(p)


# -- the cells' mu and L into the scene ---------------------------------------------------
PAPER = (585000.0, -3677630.0, 6041910.0)  # a bistable quartic [Pa]


def _cells(L_b: float = 0.027, handover: bool = True) -> dict[str, CellResult]:
    """Two FEA-like cells A, B with mu closed / open 100 / 110 and 300 / 330 Pa."""
    h = {"A": HandoverRecord(100.0, 110.0, 0.027), "B": HandoverRecord(300.0, 330.0, L_b)}
    return {n: CellResult(n, CellSource.GEOMETRY, DoubleWell(PAPER, name=n),
                          h[n] if handover else None, {"name": n}) for n in "AB"}


def _pipeline(mesh_size: float | None = None, scene_model: dict | None = None,
              base_design: str = "a", q_mu: float | None = 7.0, **handover) -> Pipeline:
    """A pipeline whose scene has designs a, b (cells A, B) and q (a quartic).

    Base a, a graded region a -> b, a region q (mu 7 Pa unless ``q_mu`` is None) and a
    region with beta only.
    """
    geometry = {"kind": "rectangle", "length": 3.0, "width": 0.3}
    if mesh_size is not None:
        geometry["mesh_size"] = mesh_size
    q_region = {"where": {"x_min": 2.0}, "design": "q"}
    if q_mu is not None:
        q_region["mu"] = q_mu
    scene = {"schema": 1, "name": "s", "geometry": geometry,
             "designs": {"a": {"cell": "A"}, "b": {"cell": "B"}, "q": {"coeffs": list(PAPER)}},
             "material": {"design": base_design, "beta": 1.0},
             "regions": [{"where": {"x_min": 1.0}, "grading": {"start": "a", "end": "b"}},
                         q_region, {"where": {"x_min": 2.5}, "beta": 2.0}],
             "impact": {"x_max": 0.3}, "time": {"dt": 1e-3, "t_end": 0.1}}
    if scene_model is not None:
        scene["model"] = scene_model
    return Pipeline(path=Path("p.toml"), name="p", cells=(), scene=scene,
                    handover=HandoverSpec.from_table(handover))


@pytest.mark.parametrize(("state", "mu_a", "mu_ab"), [("open", 110.0, 220.0),
                                                      ("closed", 100.0, 200.0)])
def test_scene_gets_the_cells_mu_per_region_and_their_length(state, mu_a, mu_ab):
    pipe = _pipeline(mu=state)
    scene, rec = build_scene(pipe, _cells())
    # a design: its cell's mu; a grading: the mean of its end cells' (exact arithmetic);
    # a given mu is kept; a region that names no design keeps the base's (no mu)
    assert scene.material.mu == mu_a
    assert [r.mu for r in scene.regions] == [mu_ab, 7.0, None]
    assert [r.source for r in rec.regions] == ["cell", "cell", "given", "base"]
    # the default model: the lattice of the cells (samm's 2L x L supercell, rows along x)
    assert scene.model.to_dict() == {"kind": "lattice", "cell_size": 0.027,
                                     "orientation": 0.0, "unit": "supercell"}
    assert (rec.model, rec.length_source) == (ModelKind.LATTICE, "cell L")
    # the designs that name cells are the cells' wells
    assert scene.designs["a"].coeffs == PAPER
    # the other state's scene: the same scene with the other mu where the cells gave it
    other = MuState(state).other
    scene2, rec2 = with_mu_state(scene, pipe, _cells(), rec, other)
    mu2 = {"open": (110.0, 220.0), "closed": (100.0, 200.0)}[other.value]
    assert scene2.material.mu == mu2[0]
    assert [r.mu for r in scene2.regions] == [mu2[1], 7.0, None]
    assert rec2.mu_state is other
    assert scene2.regions[1:] == scene.regions[1:]
    assert (scene2.geometry, scene2.model, scene2.designs) == (
        scene.geometry, scene.model, scene.designs)


def test_handover_to_the_continuum_gives_the_length_model():
    scene, rec = build_scene(_pipeline(mesh_size=0.025, model="continuum"), _cells())
    assert scene.model.to_dict() == {"length": 0.027, "penalty": 100.0}
    assert (rec.model, rec.length_source) == (ModelKind.CONTINUUM, "cell L")
    # the scene's own kind wins over [handover] model
    scene, _ = build_scene(_pipeline(mesh_size=0.025, scene_model={"kind": "continuum"}), _cells())
    assert scene.model.length == 0.027
    # and a scene that gives a mesh is meshed
    scene, rec = build_scene(_pipeline(mesh_size=0.025), _cells())
    assert (rec.model, scene.model.length) == (ModelKind.CONTINUUM, 0.027)
    # --smoke: a 3x coarser mesh, at most ell
    scene, _ = build_scene(_pipeline(mesh_size=0.025), _cells(), smoke=True)
    assert scene.geometry.mesh_size == pytest.approx(0.027)
    with pytest.raises(fas.PipelineError, match=r"handover\.model"):
        HandoverSpec.from_table({"model": "fem"})


def test_lattice_handover_needs_a_cell_size():
    pipe = _pipeline()
    pipe.scene["material"]["mu"] = pipe.scene["regions"][0]["mu"] = 1.0e6
    with pytest.raises(fas.PipelineError, match=r"scene\.model\.cell_size"):
        build_scene(pipe, _cells(handover=False))


def test_handover_keeps_a_given_length_and_refuses_mixed_sizes():
    scene, rec = build_scene(_pipeline(mesh_size=0.025, scene_model={"length": 0.05}), _cells())
    assert scene.model.length == 0.05
    assert rec.length_source == "given"
    lattice = {"kind": "lattice", "cell_size": 0.03}
    scene, rec = build_scene(_pipeline(scene_model=lattice), _cells())
    assert scene.model.lattice.cell_size == 0.03
    assert rec.length_source == "given"
    with pytest.raises(fas.PipelineError, match="different sizes L"):
        build_scene(_pipeline(), _cells(L_b=0.03))
    # a quartic design has no cell mu: the region keeps the base's
    scene, rec = build_scene(_pipeline(q_mu=None), _cells())
    assert scene.regions[1].mu is None
    assert rec.regions[2].source == "base"  # [0] is the base material
    with pytest.raises(fas.PipelineError, match=r"scene.material.*design 'q'"):
        build_scene(_pipeline(base_design="q"), _cells())  # ... but the base needs one
    with pytest.raises(fas.PipelineError, match=r"handover\.mu"):
        HandoverSpec.from_table({"mu": "middle"})


def test_a_design_naming_a_cell_without_a_bistable_well_is_refused():
    cells = _cells()
    cells["B"] = CellResult("B", CellSource.CURVE, None, None, {"name": "B"},
                            fit_failure="c2 must be > 0")
    with pytest.raises(fas.PipelineError, match=r"scene\.designs\.b: cell 'B' has no bistable "
                       r"double well \(c2 must be > 0\)"):
        build_scene(_pipeline(), cells)


def test_handover_record_round_trips_and_reads_the_older_name():
    h = HandoverRecord(6074.0, 6225.0, 0.027, 0.5, False)
    assert HandoverRecord.from_dict(h.to_dict()) == h
    old = {**h.to_dict(), "elastic_limit_margin": 0.5}
    old.pop("elastic_limit_used")
    assert HandoverRecord.from_dict(old) == h
    assert (h.mu("open"), h.mu("closed")) == (6225.0, 6074.0)
    with pytest.raises(ValueError, match="state"):
        h.mu("middle")


def test_double_well_carries_the_handover_and_reads_old_files(tmp_path):
    from fitting import DoubleWell

    h = {"mu_closed": 6074.0, "mu_open": 6225.0, "L": 0.027}
    w = DoubleWell((585000.0, -3677630.0, 6041910.0), handover=h)
    w.save(tmp_path / "w.json")
    assert DoubleWell.load(tmp_path / "w.json").handover == h
    old = w.to_dict()
    old.pop("handover")  # a file written before the hand-over existed
    assert "handover" not in DoubleWell((585000.0, -3677630.0, 6041910.0)).to_dict()
    assert DoubleWell.from_dict(old).handover is None


def test_an_interrupt_in_the_simulation_keeps_the_cells_report(tmp_path, monkeypatch):
    """Ctrl-C during the simulation: report.json with the cells' fits, complete false."""
    from pipelines.errors import Interrupted

    def stop(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(fas, "_simulate", stop)
    out = tmp_path / "out"
    with pytest.raises(Interrupted, match="interrupted in the simulation"):
        fas.run_pipeline(_no_fea_pipeline(tmp_path), out)
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False
    assert rep["interrupted"] is True
    assert rep["interrupted_in"] == "simulation"
    assert rep["simulation"]["status"] == fas.NO_RESULT
    assert [c["name"] for c in rep["cells"]] == ["paper", "kinked"]
    assert rep["cells"][1]["fit_chosen"].startswith("exact_deg")
    md = (out / "report.md").read_text()
    assert "**Interrupted** in the simulation (complete: false)" in md
    assert "| kinked |" in md  # the cells' table
    assert f"Status: {fas.NO_RESULT}." in md
    assert json.loads((out / "run.json").read_text())["complete"] is False


def test_an_interrupt_in_the_time_loop_reports_the_history_so_far(tmp_path, monkeypatch):
    """Ctrl-C after some steps: report.md and report.json carry the simulation so far."""
    from continuum import simulate as sim_mod
    from pipelines.errors import Interrupted

    real = sim_mod._march
    calls = []

    def march(scene, run, state, progress):  # interrupt the clock's fourth step
        step = run.clock.step

        def interrupted_step(k):
            if k == 4:
                raise KeyboardInterrupt
            calls.append(k)
            return step(k)

        run.clock.step = interrupted_step
        return real(scene, run, state, progress)

    monkeypatch.setattr(sim_mod, "_march", march)
    out = tmp_path / "out"
    with pytest.raises(Interrupted, match="interrupted in the simulation"):
        fas.run_pipeline(_no_fea_pipeline(tmp_path), out)
    assert calls == [1, 2, 3]
    rep = json.loads((out / "report.json").read_text())
    assert (rep["complete"], rep["interrupted"]) == (False, True)
    sim = rep["simulation"]
    assert sim["status"].startswith("interrupted: at step 4 (t = "), sim["status"]
    assert sim["steps"] == 3
    summ = json.loads((out / "simulation" / "summary.json").read_text())
    assert sim["t_final"] == summ["t_final"] > 0.0
    assert summ["status"] == sim["status"]
    md = (out / "report.md").read_text()
    assert "**Interrupted** in the simulation" in md
    assert f"| steps | {sim['steps']} |" in md
    assert f"| status | {sim['status']} |" in md


def test_an_interrupt_in_the_cells_reports_those_finished_and_missing(tmp_path, monkeypatch):
    """Ctrl-C while the second cell is computed: the first in the report, the second missing."""
    from pipelines.errors import Interrupted

    real = fas._cell

    def cell(c, *a, **k):
        if c.name == "kinked":
            raise KeyboardInterrupt
        return real(c, *a, **k)

    monkeypatch.setattr(fas, "_cell", cell)
    out = tmp_path / "out"
    with pytest.raises(Interrupted, match=r"interrupted in the cell FEAs: .*1 cell\(s\) "
                                          r"finished and the 1 missing \(kinked\)"):
        fas.run_pipeline(_no_fea_pipeline(tmp_path), out)
    rep = json.loads((out / "report.json").read_text())
    assert (rep["complete"], rep["interrupted"], rep["interrupted_in"]) == (
        False, True, "cell FEA")
    assert [c["name"] for c in rep["cells"]] == ["paper"]
    assert rep["cells_missing"] == [{"name": "kinked", "source": "curve"}]
    assert not (out / "simulation").exists()
    md = (out / "report.md").read_text()
    assert "**Interrupted** in the cell FEA (complete: false)" in md
    assert "- kinked (curve)" in md
    assert "| paper |" in md
    listed = re.findall(r"^- `([^`]+)`$", md, re.M)
    assert listed == rep["files"]
    assert {"report.json", "report.md", "run.json", "cells/paper/cell.json"} <= set(listed)
    for f in listed:
        assert (out / f).is_file(), f
