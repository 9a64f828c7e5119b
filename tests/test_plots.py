"""The figures mark the numbers their commands report, on the curves, on axes of the data.

Rendered from cached curves (``tests/data/curves``: the tutorial's coarse P1 cell and
``samm run``'s three built-in cells), so no FEA runs here. Marker coordinates are read back
from the matplotlib artists (``Line2D`` data, by ``gid``) and compared with the numbers the
commands print: ``samm cell``'s verdict line (``curve.json``'s ``features_W``), ``samm fit``'s
candidate lines, the fitted wells' own features. ``samm simulate``'s front, x-t and
snapshot figures are rendered from a short run of the shipped strip and read back against
its ``history.npz`` and ``summary.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fitting.fit import FitSpec, chi_from_W, fit
from fitting.samples import EnvelopeSamples
from pipelines import plots

DATA = Path(__file__).resolve().parent / "data" / "curves"
CELLS = ("c009", "c010", "c011")


def _curve(name):
    from cellfea.curve import EnergyCurve

    return EnergyCurve.load(DATA / name)


def _line(fig_or_ax, gid):
    from matplotlib.figure import Figure

    axes = fig_or_ax.axes if isinstance(fig_or_ax, Figure) else [fig_or_ax]
    found = [ln for ax in axes for ln in ax.get_lines() if ln.get_gid() == gid]
    assert found, f"no line with gid {gid!r}"
    return found


def _xy(line):
    return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)


@pytest.fixture(scope="module")
def tutorial_fit():
    return fit(EnvelopeSamples.from_curve(_curve("tutorial")), FitSpec())


def test_curve_png_marks_the_reported_barrier_on_the_curve(tmp_path):
    curve = _curve("tutorial")
    reported = json.loads((DATA / "tutorial.json").read_text())["features_W"]
    fig = plots.curve_figure(curve)
    for ax in fig.axes:  # both panels
        (b,) = _line(ax, "barrier")
        x, y = _xy(b)
        # the verdict's numbers: eps_b = 0.238, W_b = 43.46 Pa (a kink)
        assert x[0] == pytest.approx(reported["eps_b"], rel=1e-12)
        assert y[0] == pytest.approx(reported["W_b"], rel=1e-12)
        assert f"W_b = {reported['W_b']:.4g} Pa" in b.get_label()
        assert reported["W_b"] == pytest.approx(43.46, abs=0.01)
        # on the drawn envelope: its corner is the marker (the chord between the samples
        # on either side of the kink lies lower)
        (env,) = _line(ax, "envelope")
        ex, ey = _xy(env)
        assert np.interp(x[0], ex, ey) == pytest.approx(y[0], rel=1e-12)
        e_s, W_s = curve.lower_envelope()
        assert np.interp(x[0], e_s, W_s) < y[0] - 1.0  # what a marker on the chord shows
        # and on both branches as drawn: the crossing is that of local quadratics, the
        # branches are drawn linear between samples 0.025 apart (0.65 % here)
        for gid in ("branch0", "branch1"):
            (br,) = _line(ax, gid)
            bx, by = _xy(br)
            order = np.argsort(bx)
            assert np.interp(x[0], bx[order], by[order]) == pytest.approx(y[0], rel=0.01)
        (o,) = _line(ax, "open_well")
        assert _xy(o)[0][0] == pytest.approx(reported["eps_s"], rel=1e-12)
        assert _xy(o)[1][0] == pytest.approx(reported["W_s"], rel=1e-12)
        assert np.interp(reported["eps_s"], ex, ey) == pytest.approx(reported["W_s"], rel=1e-12)
    # the zoom shows the well: both markers inside its limits
    lo, hi = fig.axes[1].get_ylim()
    assert lo < reported["W_s"] < reported["W_b"] < hi
    fig.savefig(tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 5_000


def test_fit_png_names_and_rms_are_the_logs(tutorial_fit, tmp_path):
    from pipelines.fit import _candidate_line

    cf = tutorial_fit
    fig = plots.fit_figure(cf, title="t")
    for c in cf.candidates:
        if c.result is None:
            continue
        label = plots.candidate_label(c)
        assert _candidate_line(c).startswith(label)  # the log line starts with the label
        (res,) = _line(fig, f"residual:{c.name}")
        assert res.get_label().startswith(label)
        # the residuals drawn are those of the rms: chi_fit - chi over the window
        rx, ry = _xy(res)
        assert rx.max() <= cf.spec.eps_max
        assert np.sqrt(np.mean(ry**2)) == pytest.approx(c.rms, rel=1e-9)
        for line in _line(fig, f"fit:{c.name}"):
            assert line.get_label().startswith(label)
    # the chosen fit is named as chosen; the axes span the samples, not the candidates
    (chosen, _) = _line(fig, f"fit:{cf.chosen}")
    assert "(chosen" in chosen.get_label()
    chi = chi_from_W(cf.W)
    lo, hi = fig.axes[0].get_ylim()
    span = chi.max() - chi.min()
    assert chi.min() - 0.1 * span < lo <= chi.min()
    assert chi.max() <= hi < chi.max() + 0.1 * span
    for c in cf.candidates:
        if c.result is not None:
            (line, _) = _line(fig, f"fit:{c.name}")
            y = _xy(line)[1]
            leaves = y.min() < lo or y.max() > hi
            assert ("leaves the axes" in line.get_label()) == leaves, c.name
    # the curve's features, in chi units
    f = cf.features
    (b, _) = _line(fig, "barrier")
    assert _xy(b)[1][0] == pytest.approx(f.W_b / 3.0, rel=1e-12)
    (o, _) = _line(fig, "open_well")
    assert _xy(o)[1][0] == pytest.approx(f.W_s / 3.0, rel=1e-12)
    fig.savefig(tmp_path / "fit.png")
    assert (tmp_path / "fit.png").stat().st_size > 5_000


def test_samm_fit_logs_what_fit_png_shows(tmp_path, capsys):
    from pipelines.cli import main

    cell = tmp_path / "cell"
    cell.mkdir()
    for suffix in (".npz", ".json"):
        (cell / f"curve{suffix}").write_bytes((DATA / f"tutorial{suffix}").read_bytes())
    assert main(["fit", str(cell), "--out", str(tmp_path / "fit")]) == 0
    log = capsys.readouterr().err  # samm's handlers write the log to stderr
    report = json.loads((tmp_path / "fit" / "fit.json").read_text())
    for row in report["candidates"]:
        if row["rms_window"] is not None:
            assert f"candidate {row['name']}: rms {row['rms_window']:.3g} Pa" in log
    assert (tmp_path / "fit" / "fit.png").stat().st_size > 5_000


def _cells():
    """samm run's cells with their auto fits, and the paper's quartic given directly."""
    from fitting import DoubleWell

    out = []
    for name in CELLS:
        s = EnvelopeSamples.from_curve(_curve(name))
        cf = fit(s, FitSpec())
        out.append({"name": name, "well": cf.well(), "samples": s, "features": cf.features})
    out.append({"name": "paper", "well": DoubleWell((585000.0, -3677630.0, 6041910.0))})
    return out


def test_chi_png_draws_the_cells_wells_on_their_own_axis(tmp_path):
    cells = _cells()
    fig = plots.wells_figure(cells)
    axes = {c["name"]: ln.axes for c in cells for ln in _line(fig, f"well:{c['name']}")}
    # the 2-6 Pa cell wells on one axis, the paper's 3.9 kPa quartic on another
    assert axes["c009"] is axes["c010"] is axes["c011"]
    assert axes["paper"] is not axes["c010"]
    for c in cells:
        f = c["well"].features
        ax = axes[c["name"]]
        (b,) = _line(ax, f"barrier:{c['name']}")
        (o,) = _line(ax, f"open_well:{c['name']}")
        assert _xy(b)[0][0] == pytest.approx(f.eps_b, rel=1e-12)
        assert _xy(b)[1][0] == pytest.approx(f.chi_b, rel=1e-12)
        assert _xy(o)[1][0] == pytest.approx(f.chi_s, rel=1e-12)
        lo, hi = ax.get_ylim()
        # each well fills its axis: its barrier from the open well is >= 5 % of the span
        assert lo <= 0.0 < f.chi_s < f.chi_b < hi
        assert (f.chi_b - f.chi_s) / (hi - lo) > 0.05, c["name"]
    fig.savefig(tmp_path / "chi.png")
    assert (tmp_path / "chi.png").stat().st_size > 5_000


def test_samm_run_cell_curve_png_marks_the_curve_and_the_fit(tmp_path):
    for c in _cells()[:3]:
        s = c["samples"]
        # the curve's features as the fit reports them (cell.json's curve_features_W)
        f = c["features"]
        fig = plots.cell_fit_figure(c["name"], s.eps, s.W, c["well"], f)
        (b,) = _line(fig, "barrier")
        assert _xy(b)[0][0] == pytest.approx(f.eps_b, rel=1e-12)
        assert _xy(b)[1][0] == pytest.approx(f.W_b, rel=1e-12)
        (o,) = _line(fig, "open_well")
        assert _xy(o)[1][0] == pytest.approx(f.W_s, rel=1e-12)
        # the barrier marker sits on the samples' kink: between the two samples around it
        i = np.searchsorted(s.eps, f.eps_b)
        assert min(s.W[i - 1], s.W[i]) < f.W_b < 1.1 * max(s.W[i - 1], s.W[i])
        wf = c["well"].features
        (bf,) = _line(fig, "barrier:fit")
        (of,) = _line(fig, "open_well:fit")
        assert _xy(bf)[1][0] == pytest.approx(3.0 * wf.chi_b, rel=1e-12)
        assert _xy(of)[1][0] == pytest.approx(3.0 * wf.chi_s, rel=1e-12)
        (fl,) = _line(fig, "fit")
        fx, fy = _xy(fl)
        assert np.interp(wf.eps_b, fx, fy) == pytest.approx(3.0 * wf.chi_b, rel=1e-3)
        # the axis spans the samples (W up to 100-170 Pa at 0.34), the fit's rise clipped
        lo, hi = fig.axes[0].get_ylim()
        assert lo < 0.0 < hi < 1.1 * float(np.max(s.W))
        fig.savefig(tmp_path / f"{c['name']}.png")
        assert (tmp_path / f"{c['name']}.png").stat().st_size > 5_000


# -- samm simulate's front, x-t and snapshot plots ---------------------------------------------
SNAP_TIMES = (0.04, 0.08)  # [s]


@pytest.fixture(scope="module")
def strip_run(tmp_path_factory):
    """The shipped Fig. 3A strip (the lattice of cells) to t = 0.1 s, with its files."""
    from dataclasses import replace

    from continuum.scene import load_scene
    from continuum.simulate import simulate

    scene = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "strip.toml")
    scene = replace(scene, time=replace(scene.time, t_end=0.1),
                    output=replace(scene.output, snapshots=SNAP_TIMES, vtu=False))
    out = tmp_path_factory.mktemp("strip")
    res = simulate(scene, out, progress=False)
    with np.load(out / "history.npz") as h:
        hist = {k: h[k] for k in h.files}
    return {"res": res, "scene": scene, "out": out, "history": hist,
            "summary": json.loads((out / "summary.json").read_text())}


def test_front_png_draws_the_runs_positions_and_its_fitted_velocity(strip_run, tmp_path):
    from continuum.observables import steady_mask
    from continuum.output import front_figure

    res, h, summ = strip_run["res"], strip_run["history"], strip_run["summary"]
    v = summ["front"]["velocity"]
    assert v == res.velocity
    assert 5.0 < v < 15.0  # the lattice strip's front, about 9 m/s at this dt
    fig = front_figure(res.times, res.front_positions, res.velocity, "front")
    (pos,) = _line(fig, "positions")
    x, y = _xy(pos)
    np.testing.assert_array_equal(x, h["t"])  # the history's times and positions
    np.testing.assert_array_equal(y, h["front"])
    (fl,) = _line(fig, "velocity_fit")
    fx, fy = _xy(fl)
    assert (fy[-1] - fy[0]) / (fx[-1] - fx[0]) == pytest.approx(v, rel=1e-9)
    ok = np.isfinite(h["front"])
    assert np.interp(np.mean(h["t"][ok]), fx, fy) == pytest.approx(np.mean(h["front"][ok]),
                                                                   rel=1e-9)
    assert f"v = {v:.3g} m/s" in fl.get_label()
    # the line is the positions' steady part: a least-squares line through the steady
    # window, whose positions lie on it to within one cell (the lattice's front moves
    # cell by cell, L = 0.027 m)
    steady = steady_mask(h["front"])
    assert steady.sum() >= 10
    slope, _ = np.polyfit(h["t"][steady], h["front"][steady], 1)
    assert slope == pytest.approx(v, rel=0.02)
    assert np.max(np.abs(np.interp(h["t"][steady], fx, fy) - h["front"][steady])) < 0.027
    fig.savefig(tmp_path / "front.png")
    assert (tmp_path / "front.png").stat().st_size > 5_000


def test_xt_png_maps_the_probe_profiles_with_the_front_on_them(strip_run, tmp_path):
    from continuum.observables import SWITCH_LEVEL
    from continuum.output import xt_figure

    res, h = strip_run["res"], strip_run["history"]
    fig = xt_figure(res.probe_s, res.times, res.profiles, "xt", front=res.front_positions)
    (qm,) = [c for c in fig.axes[0].collections if c.get_gid() == "eps_vol"]
    np.testing.assert_array_equal(np.asarray(qm.get_array()).ravel(), h["profiles"].ravel())
    xy = qm.get_coordinates()  # cell edges; "nearest": halfway between the samples
    s, t = h["probe_s"], h["t"]
    np.testing.assert_allclose(xy[0, 1:-1, 0], 0.5 * (s[1:] + s[:-1]), rtol=1e-12)
    np.testing.assert_allclose(xy[1:-1, 0, 1], 0.5 * (t[1:] + t[:-1]), rtol=1e-12)
    (front,) = _line(fig, "front")
    fx, ft = _xy(front)
    np.testing.assert_array_equal(ft, h["t"])
    np.testing.assert_array_equal(fx, h["front"])
    # each front marker sits where its profile crosses the switch level (SWITCH_LEVEL of
    # the open well eps_s, uniform on this strip): a linear crossing of the samples
    eps_s = float(np.max(res.props.eps_open))
    inside = np.isfinite(fx) & (fx < h["probe_s"][-1])
    assert inside.sum() >= 50
    for k in np.flatnonzero(inside):
        at = np.interp(fx[k], h["probe_s"], h["profiles"][k])
        assert at == pytest.approx(SWITCH_LEVEL * eps_s, rel=1e-9), k
    fig.savefig(tmp_path / "xt.png")
    assert (tmp_path / "xt.png").stat().st_size > 5_000


def test_snapshots_png_panels_are_the_runs_frames(strip_run, tmp_path):
    from continuum.output import snapshots_figure

    res, scene, out = strip_run["res"], strip_run["scene"], strip_run["out"]
    assert (out / "snapshots.png").is_file()
    frames = res.snapshots
    assert len(frames) == len(SNAP_TIMES)
    fig = snapshots_figure(res.mesh, frames, 0.3, "snaps")
    panels = [ax for ax in fig.axes if any(c.get_gid() == "snapshot" for c in ax.collections)]
    assert len(panels) == len(SNAP_TIMES)
    closed = []
    for ax, frame, t_req in zip(panels, frames, SNAP_TIMES, strict=True):
        t, u, ev, mesh = frame
        # the first accepted step at or past the requested time: at most the largest dt
        assert t_req - 1e-12 <= t <= t_req + scene.time.dt
        assert t in set(res.times.tolist())
        assert ax.get_title() == f"t = {t:.4g} s"
        (col,) = [c for c in ax.collections if c.get_gid() == "snapshot"]
        np.testing.assert_array_equal(np.asarray(col.get_array()), ev)
        # the triangles drawn at the deformed nodes, element by element
        xd, yd = mesh.p[0] + u[0::2], mesh.p[1] + u[1::2]
        for e in (0, mesh.n_elems // 2, mesh.n_elems - 1):
            verts = col.get_paths()[e].vertices[:3]
            np.testing.assert_allclose(verts[:, 0], xd[mesh.t[:, e]], rtol=1e-12)
            np.testing.assert_allclose(verts[:, 1], yd[mesh.t[:, e]], rtol=1e-12)
        closed.append(float(np.mean(ev < 0.5 * float(np.max(res.props.eps_open)))))
    # the closed part (eps_vol below half the open well) grows as the front runs
    assert 0.0 < closed[0] < closed[1] < 1.0
    fig.savefig(tmp_path / "snapshots.png")
    assert (tmp_path / "snapshots.png").stat().st_size > 5_000
