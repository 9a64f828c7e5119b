"""Design-map sweeps: analytic family, resume after a kill, failures, Dask, IO, inverse."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pytest

from fitting import DoubleWell
from fitting.maps.design_map import (
    FIELDS,
    DaskExecutor,
    DesignMap,
    DesignMapError,
    LocalExecutor,
    PointCache,
    axis,
    sweep,
)
from fitting.maps.map_points import analytic_point, analytic_well

L = 0.027  # [m], the paper's cell
FIXED = {"L": L, "c": 0.025 * L}
AX_A = axis("a", np.array([0.40, 0.45, 0.50, 0.55]) * L)
AX_B = axis("b", np.array([0.06, 0.10, 0.14, 0.22]) * L)  # b = 0.22 L: monostable
SERIAL = LocalExecutor("serial")


class Killed(BaseException):
    """Stands in for SIGKILL: not an Exception, so it is not recorded as a failed point."""


class Counting:
    """analytic_point that counts its calls and can be 'killed' after some of them."""

    point_name = "tests.analytic"

    def __init__(self, kill_after: int | None = None) -> None:
        self.calls = 0
        self.kill_after = kill_after

    def __call__(self, params):
        if self.kill_after is not None and self.calls >= self.kill_after:
            raise Killed
        self.calls += 1
        return analytic_point(params)


def _map(fn=analytic_point, **kw):
    kw.setdefault("executor", SERIAL)
    kw.setdefault("version", "test")
    return sweep(fn, AX_A, AX_B, fixed=FIXED, **kw)


def test_analytic_map_matches_closed_form():
    dm = _map()
    assert dm.shape == (4, 4)
    assert (dm.status == 0).all()
    assert dm.bistable[:, :3].all()
    assert not dm.bistable[:, 3].any()
    for i in range(4):
        for j in range(3):
            g = DoubleWell(analytic_well(dm.params(i, j))).features
            # 81 samples, local cubic: features to ~1e-5 (see test_features)
            assert dm.fields["eps_s"][i, j] == pytest.approx(g.eps_s, abs=1e-4)
            assert dm.fields["W_s"][i, j] / 3 == pytest.approx(g.chi_s, rel=1e-4)
            assert dm.fields["barrier"][i, j] / 3 == pytest.approx(g.barrier, rel=1e-3)
            np.testing.assert_allclose(dm.coeffs[i, j], dm.well(i, j).coeffs)
    assert np.isnan(dm.fields["eps_s"][:, 3]).all()
    # trend of the family: eps_s linear in a (slope 0.3 / L)
    slope = np.polyfit(AX_A.array / L, dm.fields["eps_s"][:, 1], 1)[0]
    assert slope == pytest.approx(0.3, rel=1e-3)


def test_killed_sweep_resumes_without_recomputing(tmp_path):
    fresh = _map(cache_dir=tmp_path / "fresh")
    cache = tmp_path / "cache"
    k = 7
    with pytest.raises(Killed):
        _map(Counting(kill_after=k), cache_dir=cache)
    assert len(PointCache(cache, "tests.analytic", "test")) == k
    assert not list(cache.glob(".*.tmp")), "a temporary file was left behind"
    again = Counting()
    dm = _map(again, cache_dir=cache)
    assert again.calls == 16 - k, f"recomputed {again.calls} points"
    assert dm.provenance["settings"]["n_cached"] == k
    assert dm.same_as(dataclasses.replace(fresh, point="tests.analytic"))
    third = Counting()
    assert _map(third, cache_dir=cache).same_as(dm)
    assert third.calls == 0


def test_prepopulated_cache_from_a_smaller_grid(tmp_path):
    part = sweep(
        Counting(),
        axis("a", AX_A.values[:2]),
        AX_B,
        fixed=FIXED,
        executor=SERIAL,
        version="test",
        cache_dir=tmp_path,
    )
    assert (part.status == 0).all()
    fn = Counting()
    dm = _map(fn, cache_dir=tmp_path)
    assert fn.calls == 8
    assert dm.same_as(_map(Counting()))


def test_code_version_is_part_of_the_key(tmp_path):
    _map(Counting(), cache_dir=tmp_path, version="v1")
    fn = Counting()
    _map(fn, cache_dir=tmp_path, version="v2")
    assert fn.calls == 16


def test_failed_point_is_recorded_and_the_rest_go_on(tmp_path):
    def flaky(params):
        if abs(params["a"] - AX_A.values[1]) < 1e-12 and abs(params["b"] - AX_B.values[2]) < 1e-12:
            raise RuntimeError("Newton diverged at eps = 0.21")
        return analytic_point(params)

    dm = _map(flaky, cache_dir=tmp_path)
    assert dm.status[1, 2] == 1
    assert (dm.status == 0).sum() == 15
    assert dm.errors == {"1,2": "RuntimeError: Newton diverged at eps = 0.21"}
    assert np.isnan(dm.fields["eps_s"][1, 2])
    assert dm.well(1, 2) is None
    # cached as failed: not retried by default, retried on request
    calls = []

    def counting_ok(params):
        calls.append(params)
        return analytic_point(params)

    counting_ok.point_name = flaky.__module__ + "." + flaky.__qualname__
    assert _map(counting_ok, cache_dir=tmp_path).status[1, 2] == 1
    assert calls == []
    dm3 = _map(counting_ok, cache_dir=tmp_path, retry_failed=True)
    assert len(calls) == 1
    assert (dm3.status == 0).all()
    assert dm3.errors == {}


def test_thread_executor_gives_the_same_map():
    assert _map(executor=LocalExecutor("thread", workers=2)).same_as(_map())


def test_process_executor_and_dask_give_the_same_map(tmp_path):
    distributed = pytest.importorskip("distributed")
    ref = _map()
    proc = _map(executor=LocalExecutor("process", workers=2))
    assert proc.same_as(ref)
    with (
        distributed.LocalCluster(
            n_workers=1, processes=False, threads_per_worker=1, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        ex = DaskExecutor(client=client)
        dm = _map(executor=ex, cache_dir=tmp_path)
        ex.close()
    assert dm.provenance["settings"]["executor"] == "dask"
    assert dm.same_as(ref)
    # and the Dask-filled cache serves a local sweep
    fn = Counting()
    fn.point_name = "fitting.maps.map_points.analytic_point"
    assert _map(fn, cache_dir=tmp_path).same_as(ref)
    assert fn.calls == 0


def test_save_load_round_trip(tmp_path):
    dm = _map(name="small")
    npz, js = dm.save(tmp_path / "map")
    assert npz.exists()
    assert js.exists()
    back = DesignMap.load(tmp_path / "map")
    assert back.same_as(dm, compare_timing=True)
    assert back.name == "small"
    assert set(back.fields) == set(FIELDS)
    meta = json.loads(js.read_text())
    meta["schema"] = 99
    js.write_text(json.dumps(meta))
    with pytest.raises(DesignMapError, match="schema"):
        DesignMap.load(tmp_path / "map")


def test_inverse_finds_the_cell_for_target_features():
    a_grid = axis("a", np.linspace(0.40, 0.60, 6) * L)
    c_grid = axis("c", np.linspace(0.015, 0.035, 6) * L)
    dm = sweep(
        analytic_point,
        a_grid,
        c_grid,
        fixed={"L": L, "b": 0.1 * L},
        executor=SERIAL,
        version="test",
    )
    want = {"a": 0.513 * L, "c": 0.0277 * L}
    g = DoubleWell(analytic_well({**want, "L": L, "b": 0.1 * L})).features
    m = dm.inverse({"eps_s": g.eps_s, "W_s": 3.0 * g.chi_s})
    # W_s ~ c^3 is interpolated bilinearly over c-steps of 0.004 L: ~1 % in c
    assert m.params["a"] == pytest.approx(want["a"], rel=1e-2)
    assert m.params["c"] == pytest.approx(want["c"], rel=2e-2)
    assert m.error < 1e-6, m
    assert m.params["b"] == 0.1 * L
    # an unreachable target: best effort with a reported error
    far = dm.inverse({"eps_s": 0.5, "W_s": 3.0 * g.chi_s})
    assert far.error > 0.1
    assert far.rel_error["eps_s"] < 0


def test_bad_specs_raise():
    with pytest.raises(DesignMapError, match="increase"):
        axis("a", [0.2, 0.1])
    with pytest.raises(DesignMapError, match="also swept"):
        sweep(analytic_point, AX_A, AX_B, fixed={"a": 1.0}, executor=SERIAL, version="t")
    with pytest.raises(DesignMapError, match="kind"):
        LocalExecutor("gpu")
    with pytest.raises(DesignMapError, match="unknown fields"):
        _map().inverse({"eps_q": 1.0})


def test_plots(tmp_path):
    from fitting.fit import fit_energy_curve
    from fitting.maps.map_plots import plot_design_map, plot_fit, plot_map_wells

    def flaky(params):
        if params["a"] == AX_A.values[0] and params["b"] == AX_B.values[0]:
            raise RuntimeError("no convergence")
        return analytic_point(params)

    dm = _map(flaky)
    assert dm.status[0, 0] == 1
    plot_design_map(dm, marks=[(1, 0), (3, 2)]).savefig(tmp_path / "map.png")
    plot_map_wells(dm, [(0, 0), (3, 2), (1, 3)]).savefig(tmp_path / "wells.png")  # (0, 0) failed
    e = np.linspace(0.0, 0.36, 73)
    cf = fit_energy_curve(e, 3.0 * DoubleWell((585000.0, -3677630.0, 6041910.0)).chi(e))
    plot_fit(cf, title="paper").savefig(tmp_path / "fit.png")
    for name in ("map.png", "wells.png", "fit.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_kinematic_point_of_the_default_cell():
    pytest.importorskip("cellfea.geom.geometry")
    from fitting.maps.map_points import kinematic_point

    rec = kinematic_point({"L": L})
    # the default design's pins make eps = 0.25 exactly compatible; sampled every 0.01
    assert rec["bistable"]
    assert rec["eps_s"] == pytest.approx(0.25, abs=2e-3)
    assert 0.0 < rec["eps_b"] < rec["eps_s"]


def test_cell_point_rejects_unknown_parameters_before_meshing():
    pytest.importorskip("cellfea.geom.geometry")
    from fitting.maps.map_points import cell_point

    with pytest.raises(ValueError, match="unknown parameter 'hinge_len'"):
        cell_point({"L": L, "hinge_len": 0.1})


@pytest.mark.slow
@pytest.mark.gmsh
def test_cell_point_of_the_default_cell_is_bistable():
    # the default cell on the design maps' coarse mesh (benchmarks/cell.md: envelope
    # barrier 0.2326, open well 0.2676, W_s 8.99 Pa on this mesh, latex)
    pytest.importorskip("gmsh")
    from fitting.maps.map_points import cell_point

    rec = cell_point(
        {"L": L, "h_hinge": 1.0, "h_max": 0.12, "h_corner": 0.2, "eps_min_backward": 0.15}
    )
    assert rec["bistable"], rec
    assert rec["fea_complete"], rec
    # docs/cell_design.md: the open well of this design family lies near its kinematic
    # eps_s = 0.25
    assert 0.25 < rec["eps_s"] < 0.29, rec
    assert rec["eps_b"] < rec["eps_s"], rec
    assert rec["W_s"] == pytest.approx(8.99, rel=0.03), rec


def test_point_time_limit_records_a_failed_point():
    from fitting.maps.map_points import PointTimeoutError, _time_limit

    def slow(params):
        with _time_limit(0.05):
            time.sleep(2.0)
        return analytic_point(params)

    t0 = time.perf_counter()
    dm = sweep(
        slow,
        axis("a", [0.5 * L]),
        axis("b", [0.1 * L]),
        fixed=FIXED,
        executor=SERIAL,
        version="t",
    )
    assert time.perf_counter() - t0 < 1.0
    assert dm.status[0, 0] == 1
    assert dm.errors["0,0"].startswith(PointTimeoutError.__name__)


def test_trends_of_the_analytic_family():
    from fitting.maps.design_map import map_trends

    dm = sweep(
        analytic_point,
        axis("a", np.array([0.45, 0.50, 0.55]) * L),
        axis("c", np.array([0.015, 0.020, 0.025, 0.030]) * L),
        fixed={"L": L, "b": 0.1 * L},
        executor=SERIAL,
        version="test",
    )
    t = map_trends(dm)
    assert t["n_bistable"] == 12
    # built in: chi_s ~ c^3 at b = 0.1 L, eps_s = 0.05 + 0.3 a/L + const
    assert t["W_s_loglog_slope_c"] == pytest.approx(3.0, abs=1e-3)
    assert t["eps_s_slope_a"] == pytest.approx(0.3, rel=1e-3)
    assert t["eps_s_linearity_a"] > 0.9999
    assert t["W_s_rel_spread_along_a"] < 1e-3  # W_s independent of a at b = 0.1 L


def test_trends_of_the_cell_pin_model():
    """eps_s of the real cell's pin model over the tuning-hinge position a (no FEA)."""
    pytest.importorskip("cellfea.geom.geometry")
    from fitting.maps.design_map import map_trends
    from fitting.maps.map_points import kinematic_point

    dm = sweep(
        kinematic_point,
        axis("a", np.array([0.45, 0.525, 0.60]) * L),
        axis("c", np.array([0.02, 0.025]) * L),
        fixed={"L": L, "b": 0.1 * L},
        executor=SERIAL,
        version="test",
    )
    t = map_trends(dm)
    assert t["n_bistable"] == 6, dm.errors
    # the paper: eps_s grows about linearly with a; the pin model: about 0.68 per unit
    # a/L over 0.45 ... 0.60 L (measured on 0.01-spaced strain samples, hence the band)
    assert 0.6 < t["eps_s_slope_a"] < 0.75, t
    assert t["eps_s_linearity_a"] > 0.99, t
    assert t["W_s_rel_spread_along_c"] == 0.0  # pins: the hinge thickness does not enter


def test_cell_point_fails_or_keeps_a_partial_curve(monkeypatch):
    """A solve stopped at the closed branch's fold: a failed point, or its partial curve."""
    import types

    solve = pytest.importorskip("cellfea.solver.solve")
    geo = pytest.importorskip("cellfea.geom.meshing")
    from cellfea.curve import EnergyCurve
    from cellfea.materials.material import Material
    from fitting.maps.map_points import IncompleteCurveError, cell_point

    e = np.linspace(0.0, 0.3157, 40)
    partial = EnergyCurve(
        eps_vol=e,
        W=88.3 * (e / 0.3157) ** 2,
        P=np.zeros((e.size, 2, 2)),
        branch=np.zeros(e.size, dtype=int),
        material=Material.latex(),
    )

    def fake_solve(*args, **kwargs):
        err = solve.CellSolveError("increment below d_eps_min at eps = 0.3157 (fold)")
        err.curve = partial
        raise err

    monkeypatch.setattr(solve, "solve_cell", fake_solve)
    monkeypatch.setattr(
        geo,
        "build_cell_mesh",
        lambda g, **kw: types.SimpleNamespace(t=np.zeros((3, 10)), meta={}),
    )
    with pytest.raises(IncompleteCurveError, match="fold"):
        cell_point({"L": L})
    rec = cell_point({"L": L, "on_solver_error": "keep"})
    assert rec["fea_complete"] is False
    assert rec["eps_fold"] == pytest.approx(0.3157)
    assert rec["W_fold"] == pytest.approx(88.3)
    assert not rec["bistable"]
    assert rec["reason"].startswith("FEA incomplete")


def test_recorded_small_cell_map_shows_the_paper_trends():
    """The shipped small map as computed by the cell FEA (examples/design_maps/results)."""
    from pathlib import Path

    from fitting.maps.design_map import map_trends

    stem = Path(__file__).resolve().parents[2] / "examples/design_maps/results/small/design_map"
    if not stem.with_suffix(".json").exists():
        pytest.skip("no recorded small map")
    dm = DesignMap.load(stem)
    t = map_trends(dm)
    # the default cell family (b = 0.06 L, c = 0.008 ... 0.012 L): every point bistable
    assert t["n_bistable"] == t["n_points"] == 9, t
    # the paper: W(eps_s) grows with the hinge thickness c (here ~c^3: hinge bending)
    assert 2.5 < t["W_s_loglog_slope_c"] < 3.5, t
    # ... and eps_s grows about linearly with a (recorded 0.755 per a/L, R^2 0.99999;
    # the pin model's near states give 0.65)
    assert 0.6 < t["eps_s_slope_a"] < 0.9, t
    assert t["eps_s_linearity_a"] > 0.99, t
    # W(eps_s) "nearly constant" over a: within a third here (recorded 24 %)
    assert t["W_s_rel_spread_along_a"] < 0.35, t


@pytest.mark.parametrize("name", ["paper_fig2c", "paper_fig2e"])
def test_recorded_paper_map_analogues_show_the_trends(name):
    """The two recorded 4 x 4 paper-map analogues (examples/design_maps/results)."""
    from pathlib import Path

    from fitting.maps.design_map import map_trends

    root = Path(__file__).resolve().parents[2] / "examples/design_maps/results"
    stem = root / name / "design_map"
    if not stem.with_suffix(".json").exists():
        pytest.skip(f"no recorded {name} map")
    dm = DesignMap.load(stem)
    t = map_trends(dm)
    # 13 of 16 bistable: a = 0.65 L folds only for the thinnest / shortest hinge below 0.34
    assert t["n_bistable"] == 13, t
    assert dm.bistable[:3].all()
    # eps_s linear in a (recorded 0.759 and 0.788 per a/L, R^2 0.998 / 0.993)
    assert 0.6 < t["eps_s_slope_a"] < 0.95, t
    assert t["eps_s_linearity_a"] > 0.98, t
    if name == "paper_fig2e":  # W_s ~ c^3 (recorded 2.95)
        assert 2.5 < t["W_s_loglog_slope_c"] < 3.5, t
    else:  # W_s falls with the hinge length (bending ~ 1/b; recorded b^-0.83)
        assert -1.2 < t["W_s_loglog_slope_b"] < -0.5, t
