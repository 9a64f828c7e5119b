"""CellJob: validation, the to_dict/from_dict round trip, run_cell's partial curves."""

from __future__ import annotations

import dataclasses
import json
import types

import numpy as np
import pytest

from cellfea import job as job_mod
from cellfea.curve import EnergyCurve
from cellfea.geom.geometry import CellGeometry
from cellfea.geom.meshspec import MeshSpec
from cellfea.job import CellJob, SweepSpec, run_cell
from cellfea.materials.material import Material
from cellfea.materials.plasticity import J2Material
from cellfea.solver import solve
from cellfea.solver.solve import SolverOptions


def _job() -> CellJob:
    return CellJob(
        geometry=CellGeometry.default(L=0.03),
        material=Material(E=2.0e6, nu=0.4, name="user"),
        mesh=MeshSpec(h_hinge=1.0, h_max=0.2, h_corner=None),
        solver=SolverOptions(order=1, d_eps_max=0.01, linear_solver="superlu"),
        sweep=SweepSpec(eps_max=0.3, backward=False, eps_min_backward=0.0),
    )


def test_job_round_trips_through_json():
    job = _job()
    text = json.dumps(job.to_dict(), sort_keys=True)
    back = CellJob.from_dict(json.loads(text))
    assert back == job
    assert json.dumps(back.to_dict(), sort_keys=True) == text
    assert isinstance(back.geometry.fractions, tuple)


def test_job_defaults_are_samm_cells():
    # one documented set: latex, the benchmarked mesh, 0.35 and back to 0.15
    job = CellJob.from_dict({})
    assert job == CellJob()
    assert job.material == Material.latex()
    assert (job.mesh.h_hinge, job.mesh.h_max, job.mesh.h_corner) == (0.6, 0.1, 0.06)
    assert job.sweep == SweepSpec(0.35, True, 0.15, True)
    assert job.solver == SolverOptions()
    # partial tables keep the other defaults; a preset name is a material
    j2 = CellJob.from_dict(
        {"material": "acetal-elastic", "mesh": {"h_hinge": 1.0}, "geometry": {"c": 3e-4}}
    )
    assert j2.material == Material.acetal()
    # "acetal" is the elastoplastic J2 acetal (docs/plasticity.md)
    assert CellJob.from_dict({"material": "acetal"}).material == J2Material.acetal()
    assert j2.mesh == dataclasses.replace(MeshSpec(), h_hinge=1.0)
    assert j2.geometry == dataclasses.replace(CellGeometry(), c=3e-4)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"meshes": {}}, r"unknown key\(s\) \['meshes'\]"),
        ({"mesh": {"h_hinge": 0.5, "hh": 1}}, r"CellJob.mesh: unknown key\(s\) \['hh'\]"),
        ({"mesh": {"h_hinge": -1.0}}, "h_hinge must be > 0"),
        ({"mesh": {"h_hinge": 0.5, "h_corner": 0.6}}, "h_corner"),
        ({"mesh": {"hinge_zone": 0.5}}, r"hinge_zone = 0.5 \(x c\): need >= 1"),
        ({"mesh": {"hinge_zone": float("inf")}}, "hinge_zone must be a finite number"),
        ({"sweep": {"eps_max": 0.0}}, "eps_max must be > 0"),
        ({"sweep": {"eps_max": float("nan")}}, "eps_max must be a finite number"),
        ({"sweep": {"eps_max": 0.3, "eps_min_backward": 0.3}}, "eps_min_backward"),
        ({"sweep": {"backward": 1}}, "backward must be true or false"),
        ({"solver": {"order": 3}}, "order must be 1 or 2"),
        ({"material": "steel"}, "preset"),
        ({"geometry": {"hinge": 1.0}}, "unknown parameters"),
        ({"geometry": {"c": -1.0}}, "c = -1.0"),
    ],
)
def test_bad_jobs_raise_naming_the_parameter(table, match):
    with pytest.raises(ValueError, match=match):
        CellJob.from_dict(table)


def test_backward_end_is_only_checked_with_a_backward_sweep():
    assert SweepSpec(eps_max=0.1, backward=False, eps_min_backward=0.5).eps_min_backward == 0.5


def _partial_curve(n: int) -> EnergyCurve:
    e = np.linspace(0.0, 0.1, n)
    return EnergyCurve(
        eps_vol=e,
        W=50.0 * e**2,
        P=np.zeros((n, 2, 2)),
        branch=np.zeros(n, dtype=int),
        material=Material.latex(),
    )


def test_run_cell_returns_a_partial_curve_as_a_result(monkeypatch):
    partial = _partial_curve(12)
    mesh = types.SimpleNamespace(t=np.zeros((3, 7)), meta={"geometry": {"L": 1.0}})
    seen = {}

    def fake_mesh(geometry, **kw):
        seen["mesh"] = kw
        return mesh

    def fake_solve(m, material, eps_max, **kw):
        seen["solve"] = (m, material, eps_max, kw)
        err = solve.CellSolveError("increment below d_eps_min at eps = 0.1 (fold)")
        err.curve = partial
        raise err

    monkeypatch.setattr(job_mod._meshing, "build_cell_mesh", fake_mesh)
    monkeypatch.setattr(job_mod._solve, "solve_cell", fake_solve)
    job = _job()
    run = run_cell(job)
    assert not run.complete
    assert not run.forward_complete
    assert run.failure.endswith("(fold)")
    assert run.curve is partial
    assert run.mesh is mesh
    assert run.job is job
    assert run.wall_s == pytest.approx(run.mesh_s + run.solve_s)
    # the job reaches the mesher and the solver unchanged
    assert seen["mesh"] == dataclasses.asdict(job.mesh)
    m, material, eps_max, kw = seen["solve"]
    assert (m, material, eps_max) == (mesh, job.material, 0.3)
    assert kw.pop("on_point") is run.states  # the states kept for the hand-over
    assert run.handover is None  # a partial curve without its states: skipped, logged
    assert kw == {"options": job.solver, "backward": False, "eps_min_backward": 0.0,
                  "stop_past_crossing": True, "reload": False, "geometry": {"L": 1.0}}

    def no_point(*a, **kw):
        raise solve.CellSolveError("first increment failed")

    monkeypatch.setattr(job_mod._solve, "solve_cell", no_point)
    with pytest.raises(RuntimeError, match="first increment"):
        run_cell(job)
