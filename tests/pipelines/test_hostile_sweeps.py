"""Caches that survive and sweeps that stop.

Malformed cache entries are recomputed, two sweeps on one cache share the points, and
Ctrl-C / SIGTERM / SIGKILL stop a sweep within seconds, keep its finished points and
leave no worker behind.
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

import pytest

from cellfea.job import CellJob
from fitting.maps import CellCache
from fitting.maps.design_map import Axis, LocalExecutor, PointCache, sweep
from fitting.maps.map_points import analytic_point

ROOT = Path(__file__).resolve().parents[2]
FIXED = {"L": 0.027, "c": 0.025 * 0.027}
X = Axis("a", (0.45 * 0.027, 0.5 * 0.027, 0.55 * 0.027))
Y = Axis("b", (0.06 * 0.027, 0.1 * 0.027))


def _params(i, j, **extra):
    return {**FIXED, **extra, "a": X.values[i], "b": Y.values[j]}


@pytest.mark.parametrize(
    "content",
    [
        "[1, 2, 3]",  # a list
        '{"ok": true}',  # ok without a result
        '{"ok": "yes", "result": {}}',  # wrong type of ok
        '{"ok": true, "result": {"eps_b": "abc"}, "wall_s": 1.0}',  # a field of wrong type
        '{"ok": true, "result": {"coeffs": "c2"}, "wall_s": 1.0}',
        '{"ok": false}',  # a failure without its error
        "{ truncated",
    ],
)
def test_malformed_point_cache_entries_are_recomputed(tmp_path, content):
    dm = sweep(analytic_point, X, Y, fixed=FIXED, cache_dir=tmp_path,
               executor=LocalExecutor("serial"))
    assert dm.provenance["settings"]["n_computed"] == 6
    cache = PointCache(tmp_path, "fitting.maps.map_points.analytic_point",
                       dm.provenance["settings"]["code_version"])
    path = cache.path(_params(1, 1))
    assert path.is_file()
    good = json.loads(path.read_text())
    if '"eps_b"' in content or '"coeffs"' in content:  # keep the params: only types are wrong
        bad = json.loads(content)
        content = json.dumps({**good, **bad, "result": {**good["result"], **bad["result"]}})
    path.write_text(content)
    again = sweep(analytic_point, X, Y, fixed=FIXED, cache_dir=tmp_path,
                  executor=LocalExecutor("serial"))
    s = again.provenance["settings"]
    assert (s["n_computed"], s["n_cached"]) == (1, 5)
    assert again.same_as(dm)
    assert json.loads(path.read_text())["ok"] is True


def test_corrupt_cell_cache_entries_are_ignored(tmp_path, caplog):
    job = CellJob()
    cache = CellCache(tmp_path, version="test")
    entry = cache.path(job)
    entry.mkdir(parents=True)
    assert cache.get(job) is None  # no fea.json
    (entry / "fea.json").write_text("[]")
    assert cache.get(job) is None
    (entry / "fea.json").write_text(json.dumps(
        {"job": json.loads(json.dumps(job.to_dict())), "failure": None, "wall_s": 1.0,
         "n_elems": 10}))
    assert cache.get(job) is None  # its files are missing
    for f in ("curve.json", "mesh.vtu"):
        (entry / f).write_text("{}")
    (entry / "curve.npz").write_bytes(b"PK\x03\x04 truncated")
    assert cache.get(job) is None  # a truncated curve.npz: recomputed, not a traceback
    assert "ignoring cache entry" in caplog.text


def test_two_sweeps_on_one_cache_share_the_points(tmp_path):
    """Two sweeps started together: every point computed once, by one of them."""
    fixed = {**FIXED, "sleep_s": 0.25}
    results = {}

    def one(k):
        results[k] = sweep(analytic_point, X, Y, fixed=fixed, cache_dir=tmp_path,
                           executor=LocalExecutor("serial"))

    t0 = time.perf_counter()
    threads = [threading.Thread(target=one, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    wall = time.perf_counter() - t0
    s0, s1 = (results[k].provenance["settings"] for k in range(2))
    assert s0["n_computed"] + s1["n_computed"] == 6  # no point computed twice
    assert s0["n_shared"] == s1["n_computed"]
    assert s1["n_shared"] == s0["n_computed"]
    assert results[0].same_as(results[1])
    assert wall < 6 * 0.25 * 2  # faster than both computing everything
    assert not list(tmp_path.glob("*.claim"))  # every claim released


def test_stale_claims_are_taken_over(tmp_path):
    cache = PointCache(tmp_path, "p", "v")
    p = {"a": 1.0}
    cache.claim_path(p).parent.mkdir(parents=True, exist_ok=True)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    import socket

    cache.claim_path(p).write_text(json.dumps(
        {"host": socket.gethostname(), "pid": int(dead.stdout), "time": 0.0}))
    assert cache.claim(p)  # its process is gone
    assert not PointCache(tmp_path, "p", "v").claim(p, stale_s=3600)  # ours, alive
    cache.release(p)
    assert not cache.claim_path(p).exists()


# -- interrupts ---------------------------------------------------------------------------------
CONFIG = """schema = 1
point = "analytic"
[fixed]
L = 0.027
c = 0.025
sleep_s = {sleep}
[x]
name = "a"
values = [0.40, 0.45, 0.50, 0.55]
[y]
name = "b"
values = [0.06, 0.10]
[executor]
kind = "process"
workers = 2
"""


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out.append(int(d.name))
    return out


def _alive(pids: list[int]) -> list[int]:
    live = []
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            live.append(p)
    return live


def _start(tmp_path, sleep):
    cfg = tmp_path / "m.toml"
    cfg.write_text(CONFIG.format(sleep=sleep))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "pipelines.cli", "design-map", str(cfg), "--out",
         str(tmp_path / "o"), "--no-progress"], env=env, stderr=subprocess.PIPE, text=True)


def _wait_for_points(tmp_path, n, timeout=60.0):
    cache = tmp_path / "o" / "cache"
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cache.is_dir() and len(list(cache.glob("*.json"))) >= n:
            return
        time.sleep(0.1)
    raise AssertionError("no point finished")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT,
                                 pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_interrupt_stops_within_seconds_and_keeps_finished_points(tmp_path, sig):
    proc = _start(tmp_path, sleep=4.0)
    try:
        _wait_for_points(tmp_path, 2)  # the first two points (one per worker) are cached
        workers = _children(proc.pid)
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
        stop_s = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert stop_s < 3.0  # not the 4 s of the running points
    assert "Traceback" not in err
    assert "interrupted" in err
    time.sleep(0.5)
    assert _alive(workers) == []
    n_kept = len(list((tmp_path / "o" / "cache").glob("*.json")))
    assert n_kept >= 2
    assert not list((tmp_path / "o" / "cache").glob("*.claim"))


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_workers_exit_when_the_sweep_is_killed_and_a_rerun_resumes(tmp_path):
    proc = _start(tmp_path, sleep=3.0)
    try:
        _wait_for_points(tmp_path, 2)
        workers = _children(proc.pid)
        assert workers
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=10)  # also closes its stderr pipe
        t0 = time.monotonic()
        while _alive(workers) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        assert _alive(workers) == []  # the watchdogs noticed within seconds
        assert time.monotonic() - t0 < 4.0
    finally:
        proc.kill()
    n_kept = len(list((tmp_path / "o" / "cache").glob("*.json")))
    rerun = _start(tmp_path, sleep=3.0)  # stale claims of the killed sweep are taken over
    _, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    settings = json.loads((tmp_path / "o" / "run.json").read_text())["provenance"]["settings"]
    assert settings["n_cached"] == n_kept
    assert settings["n_computed"] == 8 - n_kept
