"""SIGINT and SIGTERM after gmsh: status 130, the partial result written, the line true.

gmsh's initialize replaces SIGINT's handler and its C++ library installs its own SIGTERM
handler (invisible to ``signal.getsignal``); ``core.gmsh_session`` reinstalls the
commands' handlers after every session. The commands run here as subprocesses and get
the signal once their log shows the solve running (after meshing).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cellfea.curve import EnergyCurve
from core.gmsh_session import gmsh_session
from pipelines.errors import SignalInterrupt, sigterm_as_interrupt

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.gmsh


def _term_self() -> None:
    os.kill(os.getpid(), signal.SIGTERM)  # gmsh's C++ handler would end the process
    time.sleep(5.0)  # the handler raises before this ends


def test_sigterm_after_a_gmsh_session_raises_in_python():
    pytest.importorskip("gmsh")
    with sigterm_as_interrupt():
        with gmsh_session(readConfigFiles=False) as g:
            g.model.add("probe")
        with pytest.raises(SignalInterrupt):
            _term_self()


def _run_until(argv: list[str], marker: str, sig: int, delay: float = 0.0,
               timeout: float = 120.0) -> tuple[int, str]:
    """Run ``samm argv``; send ``sig`` once stderr shows ``marker`` (+ ``delay``)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    lines: list[str] = []
    seen = threading.Event()
    with subprocess.Popen([sys.executable, "-m", "pipelines.cli", *argv], cwd=ROOT, env=env,
                          stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                          text=True) as proc:

        def read() -> None:
            assert proc.stderr is not None
            for line in proc.stderr:
                lines.append(line)
                if marker in line:
                    seen.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            assert seen.wait(timeout), f"{marker!r} never logged:\n{''.join(lines)}"
            time.sleep(delay)
            proc.send_signal(sig)
            rc = proc.wait(timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            reader.join(10.0)
    return rc, "".join(lines)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_samm_cell_interrupted_writes_its_curve_so_far(tmp_path, sig):
    out = tmp_path / "cell"
    # the forward sweep's third converged step: meshed, solving
    rc, log = _run_until(["cell", "--out", str(out), "--no-backward"], "step 3 branch 0", sig)
    assert rc == 130, log
    assert "Traceback" not in log
    assert "interrupted: the curve so far (" in log
    curve = EnergyCurve.load(out / "curve")
    assert curve.n >= 4  # the rest state and at least the three logged steps
    assert np.all(np.diff(curve.eps_vol) > 0)  # a forward sweep, in order
    assert float(curve.eps_vol[-1]) < 0.35  # stopped before its end
    meta = json.loads((out / "curve.json").read_text())
    assert (meta["complete"], meta["interrupted"]) == (False, True)
    run = json.loads((out / "run.json").read_text())
    assert (run["complete"], run["interrupted"]) == (False, True)
    assert run["settings"]["n_points"] == curve.n
    assert (out / "mesh.vtu").is_file()


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT,
                                                               marks=pytest.mark.slow)])
def test_samm_simulate_interrupted_writes_its_history(tmp_path, sig):
    out = tmp_path / "sim"
    rc, log = _run_until(["simulate", str(ROOT / "scenes" / "strip.toml"), "--out", str(out),
                          "--no-progress"], "closed elements at t = 0", sig, delay=2.0)
    assert rc == 130, log
    assert "Traceback" not in log
    assert "the history so far is written" in log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("interrupted"), summary["status"]
    assert (out / "history.npz").is_file()
    with np.load(out / "history.npz") as h:
        assert h["t"].size >= 2  # steps were taken and kept


_RUN_PIPELINE = """schema = 1
[[cells]]
name = "paper"
quartic = [585000.0, -3677630.0, 6041910.0]
[[cells]]
name = "fea"
geometry = {}
eps_max = 0.34
backward = false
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
[scene.material]
design = "paper"
mu = 1.0e6
beta = 200.0
[scene.impact]
x_max = 0.3
[scene.time]
dt = 1.0e-3
t_end = 1.0
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_samm_run_interrupted_in_a_cell_fea_writes_its_partial_report(tmp_path, sig):
    # a quartic cell (finished at once) and one FEA cell, interrupted in its solve (in
    # this process: a single uncached FEA does not go to a pool)
    p = tmp_path / "p.toml"
    p.write_text(_RUN_PIPELINE)
    out = tmp_path / "run"
    rc, log = _run_until(["run", str(p), "--out", str(out), "--smoke"], "step 3 branch 0",
                         sig)
    assert rc == 130, log
    assert "Traceback" not in log
    assert "interrupted: samm run interrupted in the cell FEAs" in log
    assert "1 cell(s) finished and the 1 missing (fea)" in log
    rep = json.loads((out / "report.json").read_text())
    assert (rep["complete"], rep["interrupted"], rep["interrupted_in"]) == (
        False, True, "cell FEA")
    assert [c["name"] for c in rep["cells"]] == ["paper"]
    (miss,) = rep["cells_missing"]
    assert (miss["name"], miss["source"], miss["fea_in_cache"]) == ("fea", "geometry", False)
    part = miss["fea_interrupted"]
    assert part["points"] >= 4  # the rest state and the three logged steps
    assert 0.0 < part["eps_reached"] < part["eps_max"] == 0.34
    curve = EnergyCurve.load(out / part["curve_so_far"])
    assert curve.n == part["points"]
    assert float(curve.eps_vol.max()) == pytest.approx(part["eps_reached"], rel=1e-12)
    md = (out / "report.md").read_text()
    assert "**Interrupted** in the cell FEA (complete: false)" in md
    assert (f"- fea (geometry; its FEA is not in the cache; its FEA was interrupted after "
            f"{part['points']} points") in md
    assert json.loads((out / "run.json").read_text())["complete"] is False


def test_samm_run_interrupted_in_the_simulation_writes_its_report(tmp_path):
    p = tmp_path / "p.toml"
    # no FEA; 10 000 steps of about 1 ms each: the signal, sent once the tenth of them
    # is logged, arrives in the time loop
    p.write_text(_RUN_PIPELINE.replace('geometry = {}', 'quartic = [585000.0, -3677630.0, '
                                       '6041910.0]').replace("eps_max = 0.34\nbackward = "
                                                             "false\n", "")
                 .replace("dt = 1.0e-3", "dt = 1.0e-4"))
    out = tmp_path / "run"
    rc, log = _run_until(["run", str(p), "--out", str(out)], "step 1000/10000",
                         signal.SIGINT)
    assert rc == 130, log
    assert "Traceback" not in log
    assert "interrupted: samm run interrupted in the simulation" in log
    rep = json.loads((out / "report.json").read_text())
    assert (rep["complete"], rep["interrupted"], rep["interrupted_in"]) == (
        False, True, "simulation")
    sim = rep["simulation"]
    assert sim["status"].startswith("interrupted: "), sim["status"]
    assert " step " in sim["status"]  # at (in its solve) or after (in its records) a step
    summary = json.loads((out / "simulation" / "summary.json").read_text())
    assert (sim["steps"], sim["t_final"]) == (summary["steps"], summary["t_final"])
    assert sim["steps"] >= 1
    md = (out / "report.md").read_text()
    assert "**Interrupted** in the simulation (complete: false)" in md
    assert f"| steps | {sim['steps']} |" in md


def test_samm_run_interrupted_in_its_parallel_cell_feas_names_what_the_cache_holds(tmp_path):
    # two FEA cells in two processes: a short path on a tiny P1 mesh (to eps 0.05, about a
    # second) and the default P2 cell's whole path (minutes); the interrupt comes once the
    # short one is done, while the other still runs
    p = tmp_path / "p.toml"
    short = ('name = "short"\ngeometry = {}\neps_max = 0.05\nbackward = false\n'
             'mesh = { h_hinge = 2.0, h_max = 0.3 }\nsolver = { order = 1 }')
    p.write_text(_RUN_PIPELINE.replace('name = "paper"\nquartic = [585000.0, -3677630.0, '
                                       '6041910.0]', short)
                 .replace('cell = "paper"', 'cell = "fea"').replace("[scene.designs.paper]",
                                                                  "[scene.designs.fea]")
                 .replace('design = "paper"', 'design = "fea"'))
    out = tmp_path / "run"
    rc, log = _run_until(["run", str(p), "--out", str(out), "--jobs", "2"], "(1 of 2 done",
                         signal.SIGINT)
    assert rc == 130, log
    assert "Traceback" not in log
    assert "interrupted: samm run interrupted in the cell FEAs" in log
    assert "the cell cache holds the FEA of short" in log
    rep = json.loads((out / "report.json").read_text())
    assert rep["interrupted_in"] == "cell FEA"
    assert rep["cells"] == []  # the fits come after every FEA
    miss = {m["name"]: m for m in rep["cells_missing"]}
    assert miss["short"]["fea_in_cache"] is True
    assert miss["fea"]["fea_in_cache"] is False
    md = (out / "report.md").read_text()
    assert "- short (geometry; its FEA is in the cache)" in md
    assert "- fea (geometry; its FEA is not in the cache)" in md
