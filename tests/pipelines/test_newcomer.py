"""What a newcomer meets first: verdicts, help, units, lazy start-up, plots, outputs."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from pipelines.cli import main

ROOT = Path(__file__).resolve().parents[2]


def _two_branch_curve():
    """Closed 1e5 e^2, open 40 + 3e4 (e - 0.28)^2 [Pa]: open well at 0.28, W_s = 40 Pa."""
    from cellfea.curve import EnergyCurve
    from cellfea.materials.material import Material

    e_f = np.linspace(0.0, 0.34, 69)
    e_b = e_f[::-1]
    eps = np.concatenate([e_f, e_b])
    W = np.concatenate([1.0e5 * e_f**2, 40.0 + 3.0e4 * (e_b - 0.28) ** 2])
    return EnergyCurve(eps_vol=eps, W=W, P=np.zeros((eps.size, 2, 2)),
                       branch=np.repeat([0, 1], e_f.size), material=Material.latex())


# -- samm cell: verdict, help, lengths --------------------------------------------------------
def test_verdict_line_of_a_bistable_curve_gives_the_features_with_units():
    from fitting.features import curve_features
    from pipelines.cell import verdict_line

    f = curve_features(_two_branch_curve())
    # the kink: 1e5 e^2 = 40 + 3e4 (e - 0.28)^2, the root below 0.28
    a, b, c = 1.0e5 - 3.0e4, 2 * 3.0e4 * 0.28, -(40.0 + 3.0e4 * 0.28**2)
    e_b = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert f.eps_b == pytest.approx(e_b, abs=2e-3)  # a kink refined from samples 0.005 apart
    line = verdict_line(f, "latex")
    assert line.startswith("samm cell (latex): BISTABLE: ")
    assert "eps_s = 0.28," in line
    assert "W_s = 40 Pa" in line
    assert f"W_b = {f.W_b:.4g} Pa" in line
    assert "fold" in line


def test_verdict_line_of_a_monostable_curve_says_so_and_why():
    from fitting.features import energy_features
    from pipelines.cell import verdict_line

    e = np.linspace(0.0, 0.35, 50)
    f = energy_features(e, 1.0e3 * e**2)
    line = verdict_line(f)
    assert "NOT BISTABLE (monostable)" in line
    assert f.reason in line
    assert "monostable = true" in line


def test_store_verdict_adds_features_to_curve_json_and_the_curve_still_loads(tmp_path):
    from cellfea.curve import EnergyCurve
    from pipelines.cell import _features, _store_verdict

    curve = _two_branch_curve()
    curve.save(tmp_path / "curve")
    assert _store_verdict(tmp_path / "curve.json", _features(curve)) == "bistable"
    meta = json.loads((tmp_path / "curve.json").read_text())
    assert meta["verdict"] == "bistable"
    assert meta["features_W"]["W_s"] == pytest.approx(40.0, rel=1e-9)
    assert EnergyCurve.load(tmp_path / "curve") == curve


def test_cell_lengths_in_metres_or_fractions_of_L():
    from pipelines.cell import _geometry, _length

    assert _length("0.012L") == (0.012, True)
    assert _length("0.012 L") == (0.012, True)
    assert _length("3.24e-4") == (3.24e-4, False)
    for bad in ("L", "abc"):
        with pytest.raises(argparse.ArgumentTypeError, match="length"):
            _length(bad)
    # a number of the right form parses; its range is checked by the command, which names
    # the option (tests/pipelines/test_hostile.py: "--L: must be > 0")
    assert _length("-0.01L") == (-0.01, True)
    ns = argparse.Namespace(L=(0.054, False), a=None, b=(0.1, True), c=(3.0e-4, False),
                            kerf=None)
    g = _geometry(ns)
    assert g.L == 0.054
    assert g.b == pytest.approx(0.1 * 0.054, rel=1e-15)  # fractions of the L given
    assert g.c == 3.0e-4
    assert g.kerf == pytest.approx(0.01 * 0.054, rel=1e-12)  # the default, scaled with L
    with pytest.raises(ValueError, match="--L"):
        _geometry(argparse.Namespace(L=(0.5, True), a=None, b=None, c=None, kerf=None))


@pytest.mark.parametrize("command", ["cell", "fit", "design-map", "simulate", "run"])
def test_every_option_of_every_command_states_its_default(command, capsys):
    from pipelines.cli import build_parser

    parser = build_parser([command])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    p = sub.choices[command]
    text = p.format_help()
    for action in p._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS:
            continue
        empty = action.default is None or action.default is False or action.default in ("", [])
        if not empty and action.dest != "help":  # an empty default (none given) says nothing
            assert "default" in (action.help or "") or f"(default: {action.default})" in text, (
                command, action.dest)
    if command == "cell":
        for words in ("27 mm", "hinge thickness", "hinge length", "fraction of L",
                      "0.6 c", "0.1 L"):
            assert words in " ".join(text.split()), words


def test_samm_cell_rejects_a_bad_length_naming_the_option(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["cell", "--c", "thin"])
    assert exc.value.code == 2
    assert "--c" in capsys.readouterr().err


# -- start-up -------------------------------------------------------------------------------------
@pytest.mark.parametrize("args", [["--version"], ["--help"]])
def test_version_and_help_import_no_solver(args):
    code = "\n".join([
        "import sys", "from pipelines.cli import main", "try:", f"    main({args!r})",
        "except SystemExit:", "    pass",
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'skfem', "
        "'gmsh', 'matplotlib', 'cellfea', 'continuum', 'fitting'))", "print('HEAVY', heavy)"])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=60, check=True).stdout
    assert "HEAVY []" in out, out


# -- scenes: the scene decides monostability ---------------------------------------------------
def test_a_monostable_file_design_needs_the_scenes_own_opt_in(tmp_path, strip):
    from continuum.scene import SceneError, scene_from_dict
    from fitting import DoubleWell

    mono = DoubleWell((1.0e4, 0.0, 1.0e4), allow_monostable=True, name="mono")
    mono.save(tmp_path / "mono.json")
    assert json.loads((tmp_path / "mono.json").read_text())["allow_monostable"] is True
    t = strip(designs={"paper": {"file": "mono.json"}})
    with pytest.raises(SceneError, match=r"designs\.paper.*monostable"):
        scene_from_dict(t, base_dir=tmp_path)
    t = strip(designs={"paper": {"file": "mono.json", "monostable": True}})
    assert scene_from_dict(t, base_dir=tmp_path).designs["paper"].allow_monostable


# -- outputs ------------------------------------------------------------------------------------
def test_quantity_and_energy_balance():
    from continuum.output import energy_balance, quantity

    assert quantity(8.574123, "m/s") == "8.574 m/s"
    assert quantity(None, "m") == "null"
    assert quantity(float("nan")) == "null"
    b = energy_balance(np.array([10.0, 4.0]), np.array([0.0, 5.7]), np.array([0.0, 0.0]),
                       dt=1e-3, velocity=8.0, width=0.16)
    assert b["released"] == 6.0
    assert b["relative_gap"] == pytest.approx(0.05, rel=1e-12)
    assert b["expected_gap_scale"] == pytest.approx(0.05, rel=1e-12)
    assert energy_balance(np.array([1.0, 1.0]), np.zeros(2), np.zeros(2), 1e-3, math.nan,
                          0.1)["expected_gap_scale"] is None


def test_final_state_is_the_last_vtu_frame_and_the_summary_has_the_balance(tmp_path, strip):
    from continuum.scene import scene_from_dict
    from continuum.simulate import simulate

    t = strip(time={"dt": 1.0e-3, "t_end": 0.013}, stop={},
              output={"xt": False, "vtu": True, "every": 5},
              geometry={"kind": "rectangle", "length": 0.6, "width": 0.2,
                        "mesh_size": 0.05, "mesher": "crossed"}, impact={"x_max": 0.15})
    res = simulate(scene_from_dict(t), tmp_path, progress=False)
    times = [float(d.get("timestep")) for d in
             ET.parse(tmp_path / "fields.pvd").getroot().iter("DataSet")]
    assert times == pytest.approx([0.0, 0.005, 0.010, 0.013], abs=1e-12)
    assert times[-1] == pytest.approx(float(res.times[-1]), abs=1e-12)
    summ = json.loads((tmp_path / "summary.json").read_text())
    bal = summ["energy"]["balance"]
    released = summ["energy"]["stored_initial"] - summ["energy"]["stored_final"]
    assert bal["released"] == pytest.approx(released, rel=1e-12)
    assert bal["dissipated"] == pytest.approx(summ["energy"]["dissipated"], rel=1e-12)


# -- every figure function runs ---------------------------------------------------------------
def test_every_figure_function_runs(tmp_path, strip):
    from continuum.mesh import build_mesh
    from continuum.output import (
        plot_front,
        plot_monitors,
        plot_snapshots,
        plot_velocity_profile,
        plot_xt,
    )
    from continuum.scene import scene_from_dict
    from fitting import DoubleWell
    from fitting.fit import FitSpec, fit
    from fitting.maps.map_plots import plot_fit
    from fitting.samples import EnvelopeSamples
    from pipelines import fit_and_simulate as fas
    from pipelines.cell import plot_curve
    from pipelines.plots import plot_wells
    from pipelines.run_config import CellSource
    from pipelines.run_handover import CellResult

    curve = _two_branch_curve()
    plot_curve(curve, tmp_path / "curve.png")
    cf = fit(EnvelopeSamples.from_curve(curve), FitSpec())
    plot_fit(cf, title="t").savefig(tmp_path / "fit.png")
    mesh = build_mesh(scene_from_dict(strip()).geometry)
    u = np.zeros(2 * mesh.n_nodes)
    ev = np.full(mesh.n_elems, 0.2)
    plot_snapshots(tmp_path / "snap.png", mesh, [(0.1, u, ev), (0.2, u, ev)], 0.3, "t")
    ts = np.linspace(0.0, 0.3, 31)
    s = np.linspace(0.0, 1.5, 40)
    plot_xt(tmp_path / "xt.png", s, ts, (s[None, :] > 5.0 * ts[:, None]) * 0.3, "t")
    plot_front(tmp_path / "front.png", ts, 5.0 * ts, 5.0, "t")
    plot_monitors(tmp_path / "mon.png", ts, {"sw": ts / 0.3}, {"sw": {"kind": "switched"}},
                  "t")
    plot_velocity_profile(tmp_path / "vel.png", np.column_stack([s[:5], 5.0 + s[:5]]), "t")
    well = DoubleWell((585000.0, -3677630.0, 6041910.0), name="paper")
    e = np.linspace(0.0, 0.35, 30)
    samples = EnvelopeSamples.from_table(e, 3.0 * well.chi(e))
    plot_wells(tmp_path / "chi.png", [{"name": "paper", "well": well}])
    fas.plot_cell_curves(tmp_path / "cells.png", [CellResult(
        "paper", CellSource.CURVE, well, None, {"source": "curve"}, samples=samples)])
    for name in ("curve.png", "fit.png", "snap.png", "xt.png", "front.png", "mon.png",
                 "vel.png", "chi.png", "cells.png"):
        assert (tmp_path / name).stat().st_size > 5_000, name


def test_chi_plot_starts_at_its_lowest_value_not_below():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fitting import DoubleWell
    from pipelines.plots import plot_wells

    well = DoubleWell((585000.0, -3677630.0, 6041910.0), name="paper")
    seen = {}
    orig = plt.Figure.savefig

    def grab(fig, *a, **k):
        seen["ylim"] = fig.axes[0].get_ylim()
        return orig(fig, *a, **k)

    plt.Figure.savefig = grab
    try:
        plot_wells(Path("/dev/null"), [{"name": "p", "well": well}])
    finally:
        plt.Figure.savefig = orig
    lo, hi = seen["ylim"]
    # chi >= 0 on [0, 0.36]: the axis may dip 4 % of its span below 0 for the margin only
    assert -0.05 * hi < lo <= 0.0
    assert hi == pytest.approx(2.0 * well.features.chi_b, rel=1e-12)


@pytest.mark.gmsh
def test_cell_drawings_run(tmp_path):
    pytest.importorskip("gmsh")
    from cellfea.geom.drawing import save_drawings

    paths = save_drawings(tmp_path)
    assert sorted(p.name for p in paths) == ["cell_dimensions.png", "cell_states.png"]
    assert all(p.stat().st_size > 20_000 for p in paths)
