"""`samm run`'s report agrees with the run behind it, for every shipped scene.

Each shipped scene (scenes/*.toml, a short t_end) runs as a pipeline's [scene]; the
report's numbers are then read back against the simulation's summary.json, the summary's
energy balance against its history.npz, and its links and accuracy text against the files
and the model and solver that ran.
"""

from __future__ import annotations

import json
import re
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from continuum.output import GAP_FACTOR, energy_check
from pipelines import fit_and_simulate as fas
from pipelines import run_report as rr

SCENES = [pytest.param(p, marks=pytest.mark.slow) if p.stem in ("or_gate", "timed_comb")
          else p  # 40-65 s each to T_END (unions of many cells); the others 10-15 s
          for p in sorted((Path(__file__).resolve().parents[2] / "scenes").glob("*.toml"))]
T_END = 0.05  # [s]: the fronts form and move a few widths (8-17 m/s, widths ~0.13 m)


@pytest.fixture(scope="module", params=SCENES, ids=lambda p: p.stem)
def scene_run(request, tmp_path_factory):
    """The scene as a pipeline's [scene] (one unused quartic cell), run to T_END."""
    scene = tomllib.loads(request.param.read_text())
    scene["time"]["t_end"] = T_END
    d = tmp_path_factory.mktemp(request.param.stem)
    p = d / "p.toml"
    p.write_text(tomli_w.dumps({"schema": 1, "name": request.param.stem, "scene": scene,
                                "cells": [{"name": "paper",
                                           "quartic": [585000.0, -3677630.0, 6041910.0]}]}))
    rep = fas.run_pipeline(p, d / "out")
    out = d / "out"
    return {"rep": rep, "out": out, "md": (out / "report.md").read_text(),
            "summary": json.loads((out / "simulation" / "summary.json").read_text()),
            "history": np.load(out / "simulation" / "history.npz"),
            "written": json.loads((out / "report.json").read_text())}


def _table(md: str, header: str) -> dict[str, list[str]]:
    lines = md.splitlines()
    i = lines.index(header)
    rows = {}
    for ln in lines[i + 2:]:
        if not ln.startswith("|"):
            break
        cells = [c.strip() for c in ln.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def test_report_numbers_are_the_summarys(scene_run):
    rep, summ, md = scene_run["rep"], scene_run["summary"], scene_run["md"]
    assert scene_run["written"] == rep  # report.json is the report returned
    sim = rep["simulation"]
    for k in ("status", "stop_reason", "steps", "newton_iterations", "wall_s", "t_final",
              "notes", "monitors", "model"):
        assert sim[k] == summ[k], k
    for k in ("velocity", "width", "velocity_profile", "velocity_error_estimate"):
        assert sim[k] == summ["front"][k], k
    assert sim["energy_balance"] == summ["energy"]["balance"]
    f = rr.format_value
    table = _table(md, "| quantity | value | unit |")
    assert {k: v[0] for k, v in table.items()} == {
        k: f(summ[k] if k in summ else summ["front"][k]) for k in rr.SIM_KEYS}
    bal = summ["energy"]["balance"]
    assert (f"released {f(bal['released'])}, dissipated {f(bal['dissipated'])}, relative gap "
            f"{f(bal['relative_gap'])}" in md)
    assert f"of order {f(bal['expected_gap_scale'])} here" in md
    for n in summ["notes"]:
        assert f"Note: {n}" in md
    vel = _table(md, "| x [m] | v [m/s] |")
    assert list(vel.items()) == [(f(x), [f(v)]) for x, v in summ["front"]["velocity_profile"]]


def test_summary_energy_balance_is_the_history(scene_run):
    summ, h, md = scene_run["summary"], scene_run["history"], scene_run["md"]
    stored, diss, kin, t = h["stored"], h["dissipated"], h["kinetic"], h["t"]
    assert len(t) == summ["steps"] + 1  # t = 0 and every accepted step
    assert summ["t_final"] == pytest.approx(t[-1], rel=1e-15)
    bal = summ["energy"]["balance"]
    released = stored[0] - stored[-1] - kin[-1]
    # the same float operations on the same history: equal to rounding
    assert bal["released"] == pytest.approx(released, rel=1e-12)
    assert bal["dissipated"] == pytest.approx(diss[-1], rel=1e-12)
    gap = (released - diss[-1]) / released
    assert bal["relative_gap"] == pytest.approx(gap, rel=1e-9, abs=1e-15)
    v, w, dt = summ["front"]["velocity"], summ["front"]["width"], summ["scene"]["time"]["dt"]
    scale = dt * v / w if v and w else None
    assert bal["expected_gap_scale"] == pytest.approx(scale, rel=1e-12)
    # the report's check: the gap against dt_mean v / w, the run's mean step; its note
    # appears exactly when the gap exceeds GAP_FACTOR x that
    check = scene_run["rep"]["simulation"]["energy_check"]
    dt_mean = t[-1] / summ["steps"]
    assert check["dt_mean"] == pytest.approx(dt_mean, rel=1e-12)
    expected = dt_mean * v / w if v and w else None
    assert check["expected_gap"] == pytest.approx(expected, rel=1e-12)
    exceeded = bool(expected is not None and abs(gap) > GAP_FACTOR * expected)
    assert check["exceeded"] is exceeded
    assert (check["note"] is not None) is exceeded
    assert ("Note: energy balance: the relative gap" in md) is exceeded
    # summary.json carries the same check, and its note with a code
    assert summ["energy"]["check"] == check
    coded = [n for n in summ["notes_coded"] if n["code"] == "energy_gap"]
    assert bool(coded) is exceeded
    if exceeded:
        assert coded[0]["message"] == check["note"] in summ["notes"]
        assert coded[0]["ratio"] == pytest.approx(abs(gap) / expected, rel=1e-9)
    if expected is not None:
        f = rr.format_value
        assert f"{f(expected)} at the run's mean step {f(dt_mean)} s" in md
    first = ((stored[0] - stored[1] - kin[1]) - diss[1]) / released
    assert check["first_step_gap"] == pytest.approx(first, rel=1e-9, abs=1e-15)


def test_report_links_only_files_that_exist(scene_run):
    out, md = scene_run["out"], scene_run["md"]
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert "chi.png" in links  # the fitted wells are always drawn
    for link in links:
        assert (out / link).is_file(), link
    listed = re.findall(r"^- `([^`]+)`$", md, re.M)
    assert listed == scene_run["rep"]["files"]
    for f in listed:
        assert (out / f).is_file(), f
    on_disk = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()
               and "cache" not in p.relative_to(out).parts}
    assert set(listed) == on_disk  # and every file is listed
    snaps = [s for s in scene_run["summary"]["scene"]["output"].get("snapshots", [])
             if s <= scene_run["summary"]["t_final"]]
    assert ("simulation/snapshots.png" in links) is bool(snaps)


def test_accuracy_text_is_the_model_and_solver_that_ran(scene_run):
    summ, md = scene_run["summary"], scene_run["md"]
    (acc,) = [ln for ln in md.splitlines() if ln.startswith("Accuracy:")]
    model, solver = summ["model"], summ["scene"]["solver"]
    assert model["description"] in acc
    assert ("no mesh error" in acc) is (model["kind"] == "lattice")
    assert ("belong to the scene's mesh" in acc) is (model["kind"] != "lattice")
    est = summ["front"]["velocity_error_estimate"]
    f = rr.format_value
    if solver.get("accuracy") is None:
        assert "dt was fixed" in acc
    else:
        assert f"[solver] accuracy {f(solver['accuracy'])}" in acc
        assert solver.get("integrator", "backward_euler") in acc
        assert (est["time"] is None) == ("could not be estimated" in acc)
        if est["time"] is not None:
            assert f"error estimate is {f(est['time'])}" in acc


def test_energy_check_notes_a_gap_beyond_its_expected_size():
    # a made-up run: 10 steps to 0.01 s (mean step 1e-3 s), v = 10 m/s, w = 0.1 m: the
    # expected gap is 0.1; released 10 J/m of which 8 dissipated: gap 0.2 (2x, no note)
    stored = np.linspace(20.0, 10.0, 11)
    kinetic = np.zeros(11)
    bal = {"released": 10.0, "dissipated": 8.0, "relative_gap": 0.2}
    dissipated = np.linspace(0.0, 8.0, 11)
    check = energy_check(bal, 10, 0.01, 10.0, 0.1, stored, dissipated, kinetic)
    assert check["expected_gap"] == pytest.approx(0.1, rel=1e-12)
    assert check["ratio"] == pytest.approx(2.0, rel=1e-12)
    assert (check["exceeded"], check["note"]) == (False, None)
    # the first step releases 1 J/m and dissipates 0.8: 0.02 of the released energy
    assert check["first_step_gap"] == pytest.approx(0.02, rel=1e-12)
    # 4 J/m undissipated, 3 of them in the first step (5 released, 2 dissipated): 4x its
    # size, and the note says so
    stored = np.concatenate([[20.0], np.linspace(15.0, 10.0, 10)])
    dissipated = np.concatenate([[0.0], np.linspace(2.0, 6.0, 10)])
    check = energy_check({**bal, "dissipated": 6.0, "relative_gap": 0.4}, 10, 0.01, 10.0, 0.1,
                         stored, dissipated, kinetic)
    assert check["exceeded"] is True
    assert check["first_step_gap"] == pytest.approx(0.3, rel=1e-12)
    assert "the relative gap 0.4 is 4x its expected size 0.1" in check["note"]
    assert "first step alone leaves 0.3 of the released energy undissipated (75 %" in (
        check["note"])
    # no front measured: no expected size, no verdict
    check = energy_check(bal, 10, 0.01, None, None, stored, dissipated, kinetic)
    assert (check["expected_gap"], check["exceeded"]) == (None, False)


def test_summary_in_memory_is_the_written_one_after_a_reduced_dt(tmp_path):
    # dt 100x the shipped largest step: the error control reduces it and restarts; the
    # summary rebuilt from the result (as samm run and samm simulate report it) is the
    # written summary.json, energy balance at the reduced dt included
    from continuum.scene import load_scene
    from continuum.simulate import simulate
    from pipelines.simulate import scene_that_ran, summary_of

    scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / "strip.toml")
    scene = replace(scene, time=replace(scene.time, dt=0.1, t_end=0.01))
    res = simulate(scene, tmp_path, progress=False)
    assert any(n.code.value == "time_dt_reduced" for n in res.notes_coded)
    assert scene_that_ran(scene, res).time.dt < scene.time.dt
    assert summary_of(scene, res) == json.loads((tmp_path / "summary.json").read_text())


def test_summary_json_notes_an_energy_gap_beyond_its_factor(tmp_path, monkeypatch):
    # with the factor at 0 every measured gap exceeds it: summary.json's notes carry the
    # check's words under the code energy_gap, with the numbers it quotes
    import continuum.output as output
    from continuum.scene import load_scene
    from continuum.simulate import simulate

    monkeypatch.setattr(output, "GAP_FACTOR", 0.0)
    scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / "strip.toml")
    scene = replace(scene, time=replace(scene.time, t_end=0.03),
                    output=replace(scene.output, snapshots=()))
    simulate(scene, tmp_path, progress=False)
    summ = json.loads((tmp_path / "summary.json").read_text())
    check = summ["energy"]["check"]
    assert check["exceeded"] is True
    assert check["expected_gap"] > 0.0
    (note,) = [n for n in summ["notes_coded"] if n["code"] == "energy_gap"]
    assert note["message"] == check["note"]
    assert note["message"] in summ["notes"]
    assert note["relative_gap"] == summ["energy"]["balance"]["relative_gap"]
    assert note["ratio"] == pytest.approx(abs(check["relative_gap"]) / check["expected_gap"],
                                          rel=1e-12)


def test_accuracy_text_says_how_the_mesh_part_was_found():
    sim = {"model": {"kind": "continuum", "description": "length model"},
           "time_stepping": {"accuracy": 0.05, "integrator": "backward_euler"},
           "velocity_error_estimate": {
               "time": 0.0164, "mesh": 0.0272, "mesh_method": "replay",
               "mesh_basis": "measured: this scene replayed at h = 0.0383 m against h = "
                             "0.0192 m"}}
    acc = rr.accuracy_text(sim)
    assert ("the estimate's mesh part: 0.0272, relative; measured: this scene replayed at "
            "h = 0.0383 m against h = 0.0192 m") in acc
    sim["velocity_error_estimate"].update(mesh=None, mesh_basis="not measured: x")
    assert "the estimate's mesh part: -, relative; not measured: x" in rr.accuracy_text(sim)
