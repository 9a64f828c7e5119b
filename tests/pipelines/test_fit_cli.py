"""``samm fit`` and ``samm design-map`` run in-process on small inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fitting import DoubleWell
from fitting.maps import DesignMap
from pipelines.design_map import ConfigError, load_config
from pipelines.design_map import main as design_map_main
from pipelines.fit import main as fit_main

PAPER = DoubleWell((585000.0, -3677630.0, 6041910.0))  # Fig. 3 quartic [Pa]


def test_fit_cli_on_a_table(tmp_path):
    e = np.linspace(0.0, 0.36, 145)
    table = tmp_path / "curve.csv"
    np.savetxt(
        table, np.column_stack([e, 3.0 * PAPER.chi(e)]), delimiter=",", header="eps_vol, W [Pa]"
    )
    out = tmp_path / "out"
    assert fit_main([str(table), "--out", str(out), "--use", "features",
                     "--no-window", "--degree", "4", "--extra-degree", "6"]) == 0
    dw = DoubleWell.load(out / "double_well.json")
    # features from a local cubic at h = 2.5e-3: coefficients to ~1e-5
    np.testing.assert_allclose(dw.coeffs, PAPER.coeffs, rtol=1e-4)
    assert dw.fit["method"] == "features"
    report = json.loads((out / "fit.json").read_text())
    assert report["features_W"]["bistable"]
    lsq = report["fits"]["lsq"]
    np.testing.assert_allclose(lsq["coeffs"], PAPER.coeffs, rtol=1e-10)
    assert "exact_deg6" in report["fits"]
    rows = {r["name"]: r for r in report["candidates"]}
    assert set(rows) == {"features", "lsq", "exact_deg6"}
    # the paper's quartic is its own curve: every candidate within 5 %, the barrier
    # from the open well to the features' accuracy (the degree-6 fit with the closed well
    # exact has as many coefficients as conditions; its two terms past the quartic are the
    # features' round-off, 3e-5, and dropped: 3e-4 on the barrier)
    for r in rows.values():
        assert r["meets_tolerance"], r
        assert abs(r["rel_error"]["barrier"]) < (1e-3 if r["name"] == "exact_deg6" else 1e-4), r
    assert report["chosen"] == "features"
    assert (out / "fit.png").stat().st_size > 10_000
    assert json.loads((out / "run.json").read_text())["provenance"]["settings"]["command"] == "fit"


def test_fit_cli_on_an_energy_curve(tmp_path):
    curve_mod = pytest.importorskip("cellfea.curve")
    material_mod = pytest.importorskip("cellfea.materials.material")
    e_f = np.linspace(0.0, 0.34, 69)
    e_b = e_f[::-1]
    closed, opened = 1.0e5 * e_f**2, 40.0 + 3.0e4 * (e_b - 0.28) ** 2
    eps = np.concatenate([e_f, e_b])
    W = np.concatenate([closed, opened])
    n = eps.size
    curve = curve_mod.EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((n, 2, 2)),
        branch=np.repeat([0, 1], e_f.size),
        material=material_mod.Material.latex(),
    )
    curve.save(tmp_path / "cell" / "curve")  # as `samm cell --out cell` writes it
    out = tmp_path / "out"
    assert fit_main([str(tmp_path / "cell"), "--out", str(out)]) == 0
    assert fit_main([str(tmp_path / "cell" / "curve.npz"), "--out", str(tmp_path / "o2")]) == 0
    report = json.loads((out / "fit.json").read_text())
    f = report["features_W"]
    assert f["barrier_kink"]
    assert f["eps_s"] == pytest.approx(0.28, abs=1e-9)
    assert f["W_s"] == pytest.approx(40.0, rel=1e-9)
    assert report["source"]["kind"] == "EnergyCurve"


def test_fit_cli_ignores_a_contact_dip_of_an_energy_curve(tmp_path):
    # the default cell's curve at samm cell's mesh has a 0.006 Pa dip 0.005 left of its
    # open well (a contact event); samm fit reads an EnergyCurve with the FEA noise floor
    curve_mod = pytest.importorskip("cellfea.curve")
    material_mod = pytest.importorskip("cellfea.materials.material")
    e0 = np.linspace(0.0, 0.29, 34)
    e1 = np.union1d(np.linspace(0.22, 0.35, 53), [0.2639, 0.2642, 0.2646])[::-1]
    W1 = 8.9 + 3.0e3 * (e1 - 0.269) ** 2
    W1 = np.where(e1 < 0.2643, W1 - 0.02 + 30.0 * (0.2643 - e1), W1)
    eps = np.concatenate([e0, e1])
    n = eps.size
    curve = curve_mod.EnergyCurve(
        eps_vol=eps,
        W=np.concatenate([250.0 * e0**2, W1]),
        P=np.zeros((n, 2, 2)),
        branch=np.r_[np.zeros(e0.size, int), np.ones(e1.size, int)],
        material=material_mod.Material.latex(),
    )
    curve.save(tmp_path / "cell" / "curve")
    for extra, eps_s in (([], 0.269), (["--min-depth", "0"], 0.2642)):
        out = tmp_path / f"out{len(extra)}"
        assert fit_main([str(tmp_path / "cell"), "--out", str(out), *extra]) == 0
        f = json.loads((out / "fit.json").read_text())["features_W"]
        assert f["eps_s"] == pytest.approx(eps_s, abs=3e-4), extra


def test_fit_cli_monostable_and_bad_input(tmp_path):
    e = np.linspace(0.0, 0.4, 41)
    path = tmp_path / "mono.npz"
    np.savez(path, eps_vol=e, W=1.4e5 * e**2)
    assert fit_main([str(path), "--out", str(tmp_path / "o")]) == 1  # monostable: refused
    assert not (tmp_path / "o" / "double_well.json").exists()
    assert "monostable" in json.loads((tmp_path / "o" / "fit.json").read_text())["choice"]
    assert fit_main([str(path), "--out", str(tmp_path / "o"), "--allow-monostable",
                     "--no-window", "--degree", "4"]) == 0
    dw = DoubleWell.load(tmp_path / "o" / "double_well.json")
    assert not dw.bistable
    assert dw.coeffs[0] == pytest.approx(1.4e5 / 3, rel=1e-10)
    assert fit_main([str(tmp_path / "missing.csv"), "--out", str(tmp_path / "x")]) == 2


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_fit_cli_all_negative_strains_name_the_strain_column(tmp_path, capsys, suffix):
    # a compressed cell (or a column of the wrong sign): no strain above 0, where a well
    # is fitted; the message names the table's eps_vol and the range allowed, not an
    # eps_max the user never gave
    e = np.linspace(-0.3, -0.05, 11)
    path = tmp_path / f"neg{suffix}"
    if suffix == ".csv":
        np.savetxt(path, np.column_stack([e, 1.0e5 * e**2]), delimiter=",", header="eps, W")
    else:
        np.savez(path, eps_vol=e, W=1.0e5 * e**2)
    assert fit_main([str(path), "--out", str(tmp_path / "o")]) == 2
    msg = " ".join(capsys.readouterr().err.split())
    assert f"{path}: eps_vol: every strain is <= 0 (the largest is -0.05)" in msg
    assert "0 <= eps_vol < 1" in msg
    assert "eps_max" not in msg
    assert not (tmp_path / "o" / "double_well.json").exists()
    # one strain above 0 is enough to get past the check (to the fit's own rules)
    e2 = np.append(e, [0.0, 0.1, 0.2, 0.3])
    np.savez(tmp_path / "ok.npz", eps_vol=e2, W=1.0e5 * e2**2)
    fit_main([str(tmp_path / "ok.npz"), "--out", str(tmp_path / "o2")])
    assert "every strain is <= 0" not in capsys.readouterr().err


CONFIG = """
schema = 1
name = "tiny"
point = "analytic"
lengths = "L"
[fixed]
L = 0.027
c = 0.025
[x]
name = "a"
values = [0.45, 0.50, 0.55]
[y]
name = "b"
start = 0.06
stop = 0.22
num = 3
[executor]
kind = "thread"
workers = 2
[plot]
wells = [[0, 0], [2, 1]]
"""


def test_design_map_cli_and_resume(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "out"
    args = [str(cfg), "--out", str(out), "--no-progress", "--target", "eps_s=0.22"]
    assert design_map_main(args) == 0
    dm = DesignMap.load(out / "design_map")
    assert dm.shape == (3, 3)
    assert dm.fixed["c"] == pytest.approx(0.025 * 0.027)
    assert dm.y.values[-1] == pytest.approx(0.22 * 0.027)
    assert not dm.bistable[:, 2].any()
    for name in ("design_map.png", "wells.png", "trends.json", "inverse.json", "run.json"):
        assert (out / name).exists(), name
    trends = json.loads((out / "trends.json").read_text())
    assert trends["eps_s_slope_a"] == pytest.approx(0.3, rel=1e-3)
    inv = json.loads((out / "inverse.json").read_text())
    assert inv["predicted"]["eps_s"] == pytest.approx(0.22, abs=1e-6)
    assert design_map_main(args) == 0  # second run: everything from the cache
    run = json.loads((out / "run.json").read_text())
    assert run["provenance"]["settings"]["n_cached"] == 9
    assert run["provenance"]["settings"]["n_computed"] == 0
    assert DesignMap.load(out / "design_map").same_as(dm)


def test_design_map_config_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(CONFIG.replace('kind = "thread"', 'knid = "thread"'))
    with pytest.raises(ConfigError, match="knid"):
        load_config(bad)
    assert design_map_main([str(bad), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    bad.write_text(CONFIG.replace("schema = 1", "schema = 2"))
    with pytest.raises(ConfigError, match="schema"):
        load_config(bad)


@pytest.mark.parametrize(
    "name", ["small.toml", "paper_fig2c.toml", "paper_fig2e.toml", "analytic.toml"]
)
def test_shipped_configs_load(name):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "examples" / "design_maps"
    cfg = load_config(root / name)
    assert cfg.fixed["L"] == 0.027
    assert len(cfg.x[1]) >= 3
    assert len(cfg.y[1]) >= 3


def test_design_map_cli_on_a_dask_scheduler_address(tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(CONFIG)
    local = tmp_path / "local"
    assert design_map_main([str(cfg), "--out", str(local), "--no-progress"]) == 0
    with distributed.LocalCluster(
        n_workers=1, processes=False, threads_per_worker=1, dashboard_address=None
    ) as cluster:
        out = tmp_path / "dask"
        args = [str(cfg), "--out", str(out), "--no-progress"]
        assert design_map_main([*args, "--scheduler", cluster.scheduler_address]) == 0
    run = json.loads((out / "run.json").read_text())
    settings = run["provenance"]["settings"]
    assert settings["executor_config"]["address"] == cluster.scheduler_address
    assert settings["executor"] == "dask"
    assert DesignMap.load(out / "design_map").same_as(DesignMap.load(local / "design_map"))


def test_design_map_cli_dask_without_address_is_bad_input(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(CONFIG)
    args = [str(cfg), "--out", str(tmp_path / "o"), "--no-progress", "--executor", "dask"]
    assert design_map_main(args) == 2


def test_fit_cli_every_method_on_a_kinked_curve(tmp_path):
    """The issue-16 user's commands on a kinked envelope like the default cell's."""
    e = np.linspace(0.0, 0.34, 137)
    W = np.minimum(4.0e5 * e**2, 13850.0 + 0.5 * 1.4e7 * (e - 0.267) ** 2)
    table = tmp_path / "kinked.csv"
    np.savetxt(table, np.column_stack([e, W]), delimiter=",")
    out = tmp_path / "auto"
    assert fit_main([str(table), "--out", str(out)]) == 0
    rep = json.loads((out / "fit.json").read_text())
    chosen = {r["name"]: r for r in rep["candidates"]}[rep["chosen"]]
    assert rep["chosen"].startswith("exact_deg")
    assert abs(chosen["rel_error"]["barrier"]) < 0.05
    assert abs(chosen["rel_error"]["eps_s"]) < 0.05
    dw = DoubleWell.load(out / "double_well.json")
    assert dw.features.eps_s == pytest.approx(chosen["curve"]["eps_s"], abs=1e-6)
    assert abs(chosen["rel_error"]["closed"]) < 0.05  # chi''(0) = 2 * 4e5 / 3
    out8 = tmp_path / "exact8"
    assert fit_main([str(table), "--out", str(out8), "--use", "exact",
                     "--extra-degree", "8"]) == 0
    assert len(DoubleWell.load(out8 / "double_well.json").coeffs) == 7
    # a rejected fit is an error naming the fit the error on the curve would choose
    bad = tmp_path / "bad"
    assert fit_main([str(table), "--out", str(bad), "--use", "lsq", "--no-window",
                     "--degree", "10"]) == 1
    assert not (bad / "double_well.json").exists()
    assert "would be 'exact_deg" in json.loads((bad / "fit.json").read_text())["choice"]
