"""The one result cache: keys on inputs and source code; typed, validated point records."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from cellfea.curve import EnergyCurve
from cellfea.geom.cellmesh import CellMesh
from cellfea.geom.meshspec import MeshSpec
from cellfea.job import CellJob, CellRun, SweepSpec
from cellfea.materials.material import Material
from cellfea.solver.solve import SolverOptions
from fitting.maps import (
    CellCache,
    LocalExecutor,
    PointCache,
    PointRecord,
    PointStatus,
    axis,
    cache_key,
    code_version,
    sweep,
)
from fitting.maps.map_points import analytic_point

L = 0.027


def test_code_version_follows_the_sources(tmp_path, monkeypatch):
    pkg = tmp_path / "samm_probe_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    v1 = code_version(("samm_probe_pkg",))
    assert code_version(("samm_probe_pkg",)) == v1  # deterministic
    (pkg / "__init__.py").write_text("X = 2\n")
    v2 = code_version(("samm_probe_pkg",))
    assert v2 != v1
    assert v1.split("+")[0] == v2.split("+")[0]  # the same installed version
    sys.modules.pop("samm_probe_pkg", None)


def test_cache_key_is_canonical():
    a = cache_key("f", {"x": 1.0, "y": [1, 2], "z": math.nan}, "v")
    assert a == cache_key("f", {"z": None, "y": (1, 2), "x": 1.0}, "v")  # order, nan, tuple
    assert a != cache_key("f", {"x": 1.0, "y": [1, 2], "z": math.nan}, "w")
    assert a != cache_key("g", {"x": 1.0, "y": [1, 2], "z": math.nan}, "v")
    assert len(a) == 24


def _job(c: float = 2.7e-4) -> CellJob:
    return CellJob.from_dict({"geometry": {"c": c}, "mesh": {"h_hinge": 1.0},
                              "solver": {"order": 1},
                              "sweep": {"eps_max": 0.05, "backward": False}})


def _fake_run(job: CellJob, complete: bool = True) -> CellRun:
    e = np.linspace(0.0, job.sweep.eps_max, 6)
    curve = EnergyCurve(eps_vol=e, W=100.0 * e**2, P=np.zeros((6, 2, 2)),
                        branch=np.zeros(6, dtype=int), material=job.material)
    mesh = CellMesh(p=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), t=np.array([[0], [1], [2]]),
                    lattice=np.eye(2))
    return CellRun(job, curve, mesh, complete, None if complete else "stopped (fold)",
                   0.25, 1.0)


def test_cell_cache_round_trip_and_keys(tmp_path):
    pytest.importorskip("meshio")
    cache = CellCache(tmp_path, version="v1")
    job = _job()
    assert cache.get(job) is None
    entry = cache.put(_fake_run(job, complete=False))
    hit = cache.get(job)
    assert hit.path == entry
    assert hit.failure == "stopped (fold)"
    assert hit.wall_s == 1.25
    assert hit.n_elems == 1
    np.testing.assert_array_equal(hit.curve.W, _fake_run(job).curve.W)
    # another job, or the same job under other code, is another entry
    assert cache.path(_job(3.0e-4)) != entry
    assert CellCache(tmp_path, version="v2").get(job) is None
    # the default version hashes the cell FEA's sources
    assert CellCache(tmp_path).version == code_version(("cellfea",))
    # a damaged entry is recomputed, not served
    (entry / "fea.json").write_text(json.dumps({"job": job.to_dict(), "wall_s": "x",
                                                "failure": None, "n_elems": 1}))
    assert cache.get(job) is None


def _cell_entry(**table):
    """A samm run [[cells]] entry named "c"."""
    from pipelines.run_config import CellEntry

    return CellEntry.from_table({"name": "c", **table}, "cells[0]")


def test_samm_run_recomputes_a_cell_after_a_code_change(tmp_path, monkeypatch):
    # the bug this cache fixes: samm run keyed its curves on the version string only, so
    # a changed solver served the old curves. Same code: served; other code: recomputed.
    pytest.importorskip("meshio")
    import pipelines.fit_and_simulate as fas

    calls = []

    def fake_run_cell(job):
        calls.append(job)
        return _fake_run(job)

    monkeypatch.setattr(fas, "run_cell", fake_run_cell)
    job = fas.fea_job(_cell_entry(geometry={}), smoke=True)
    cell_dir = tmp_path / "cell"
    cell_dir.mkdir()
    infos = []
    for version in ("samm+aaaa", "samm+aaaa", "samm+bbbb"):
        _, info = fas.run_fea(job, cell_dir, CellCache(tmp_path / "cache", version))
        infos.append(info)
    assert [i["cached"] for i in infos] == [False, True, False]
    assert len(calls) == 2
    assert infos[0]["cache_key"] == infos[1]["cache_key"] != infos[2]["cache_key"]


def test_samm_run_keeps_its_own_cell_defaults():
    import pipelines.fit_and_simulate as fas

    job = fas.fea_job(_cell_entry(geometry={"c": 3e-4}, eps_max=0.34), smoke=False)
    # latex, as the cells hand over mu and L: acetal-elastic exceeds its
    # elastic limit in the ligaments, and the J2 acetal cell is not bistable
    assert job.material == Material.latex()
    assert job.sweep == SweepSpec(eps_max=0.34, backward=True, eps_min_backward=0.0)
    assert job.mesh == MeshSpec(h_hinge=0.25, h_max=0.06, h_corner=None)
    assert job.solver == SolverOptions()
    smoke = fas.fea_job(_cell_entry(geometry={}, mesh={"h_corner": 0.1}), smoke=True)
    assert (smoke.mesh.h_hinge, smoke.mesh.h_max, smoke.mesh.h_corner) == (2.0, 0.3, None)
    assert smoke.solver.order == 1
    with pytest.raises(fas.PipelineError, match=r"cells.c: .*h_hinge must be > 0"):
        fas.fea_job(_cell_entry(geometry={}, mesh={"h_hinge": 0}), False)


def test_design_map_cell_points_keep_their_defaults():
    from fitting.maps.map_points import cell_job

    job, settings = cell_job({"L": L, "h_corner": 0.2, "rtol": 1e-7})
    assert job.mesh == MeshSpec(h_hinge=0.25, h_max=0.06, h_corner=0.2)
    # a map point records features, not mu: no hand-over solves
    assert job.sweep == SweepSpec(eps_max=0.34, backward=True, eps_min_backward=0.15,
                                  handover=False)
    assert job.material == Material.latex()
    assert job.solver == SolverOptions(rtol=1e-7)
    assert settings == {"timeout_s": 0.0, "on_solver_error": "fail"}
    with pytest.raises(ValueError, match="on_solver_error"):
        cell_job({"on_solver_error": "ignore"})


def test_point_record_round_trip_and_validation():
    ok = PointRecord(PointStatus.OK, {"eps_s": 0.27}, wall_s=1.5)
    assert PointRecord.from_dict(json.loads(json.dumps(ok.to_dict()))) == ok
    bad = PointRecord(PointStatus.FAILED, error="ValueError: x", traceback="tb", wall_s=0.1)
    assert PointRecord.from_dict(bad.to_dict()) == bad
    infra = PointRecord(PointStatus.INFRASTRUCTURE, error="BrokenProcessPool: gone")
    back = PointRecord.from_dict(infra.to_dict())
    assert back.status is PointStatus.INFRASTRUCTURE
    assert not back.cacheable
    for d in ({}, {"ok": "yes"}, {"ok": True}, {"ok": True, "result": [1]},
              {"ok": False}, {"ok": False, "error": ""}, {"ok": True, "result": {},
                                                         "wall_s": "1"}):
        with pytest.raises(ValueError, match="point record"):
            PointRecord.from_dict(d)
    with pytest.raises(ValueError, match="needs its error"):
        PointRecord(PointStatus.FAILED)


def test_a_malformed_cache_file_is_recomputed(tmp_path):
    x, y = axis("a", [0.5 * L]), axis("b", [0.1 * L])
    fixed = {"L": L, "c": 0.025 * L}
    kw = {"fixed": fixed, "cache_dir": tmp_path, "executor": LocalExecutor("serial"),
          "version": "t"}
    ref = sweep(analytic_point, x, y, **kw)
    cache = PointCache(tmp_path, "fitting.maps.map_points.analytic_point", "t")
    params = {**fixed, "a": 0.5 * L, "b": 0.1 * L}
    rec = cache.get(params)
    assert rec.ok
    assert rec.result["eps_s"] == pytest.approx(float(ref.fields["eps_s"][0, 0]))
    data = json.loads(cache.path(params).read_text())
    data["result"] = "not a table"
    cache.path(params).write_text(json.dumps(data))
    assert cache.get(params) is None
    again = sweep(analytic_point, x, y, **kw)
    assert again.provenance["settings"]["n_computed"] == 1
    assert again.same_as(ref)
    assert cache.get(params).ok  # rewritten
