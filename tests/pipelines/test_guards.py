"""Input bounds on every path that allocates, claims that cannot stall, writes inside --out.

- cost guards: a design map's swept mesh sizes, a samm run cell's mesh (the guard
  function), every adaptive remesh against ``max_elements``, ``[solver] accuracy``'s lower
  bound, workers capped at the cores;
- design-map configs: typos in ``[cell]``/``[fixed]`` and bad ``--target`` are refused
  before any point (status 2) and nothing is cached; resuming from ``OUT/config.toml``;
- claims: a live but unrelated pid, this process's ended sweep, a stopped heartbeat;
  a waiting sweep says so on the log;
- symbolic links inside ``--out`` are refused for every command, the link's target
  untouched;
- cell-cache entries with a truncated ``mesh.vtu`` or a non-finite curve are recomputed.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cellfea.curve import EnergyCurve
from cellfea.geom.cellmesh import CellMesh
from cellfea.job import CellJob, CellRun
from fitting.maps import CellCache
from fitting.maps.design_map import Axis, LocalExecutor, PointCache, sweep
from fitting.maps.executors import PointRecord, PointStatus
from fitting.maps.map_points import analytic_point
from fitting.maps.point_cache import CLAIM_STALE_S, ClaimOwner, claim_is_stale
from pipelines.cli import main
from pipelines.errors import (
    InputError,
    available_cores,
    cap_workers,
    check_cell_job_cost,
    check_no_links,
)

ROOT = Path(__file__).resolve().parents[2]
L = 0.027
FIXED = {"L": L, "c": 0.025 * L}
X = Axis("a", (0.45 * L, 0.5 * L))
Y = Axis("b", (0.06 * L, 0.1 * L))

MAP = """schema = 1
name = "t"
point = "{point}"
[fixed]
L = 0.027
c = 0.025
[x]
name = "{x}"
values = {xv}
[y]
name = "b"
values = [0.08, 0.1]
[executor]
kind = "serial"
{extra}
"""


def _map(tmp_path: Path, point: str = "cell", x: str = "a", xv: str = "[0.45, 0.5]",
         extra: str = "") -> Path:
    cfg = tmp_path / "m.toml"
    cfg.write_text(MAP.format(point=point, x=x, xv=xv, extra=extra))
    return cfg


def _nothing_computed(out: Path) -> bool:
    cache = out / "cache"
    return not (out / "design_map.npz").exists() and (
        not cache.exists() or not list(cache.glob("*.json")))


# -- design-map configs: refused before any point, never cached ----------------------------
@pytest.mark.parametrize(("cell", "message"), [
    ('h_hinje = 0.3', "unknown parameter 'h_hinje'"),
    ('material = "steel"', "Material.preset: name must be one of"),
    ("eps_max = -1", "eps_max must be > 0"),
    ("eps_min_backward = 0.5", "eps_min_backward must lie in"),
    ('rtol = "x"', "wrong type"),
])
def test_design_map_cell_typos_are_refused_before_any_point(tmp_path, capsys, cell, message):
    cfg = _map(tmp_path, extra=f"[cell]\n{cell}\n")
    out = tmp_path / "o"
    assert main(["design-map", str(cfg), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err  # the commands log to stderr
    assert message in err
    assert "[cell]/[fixed]" in err
    assert _nothing_computed(out)


def test_design_map_geometry_no_corner_can_build_is_refused(tmp_path, capsys):
    cfg = _map(tmp_path, extra="")
    cfg.write_text(cfg.read_text().replace("c = 0.025", "c = -0.025"))
    assert main(["design-map", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "no corner of the grid is a valid cell geometry" in capsys.readouterr().err
    assert _nothing_computed(tmp_path / "o")


@pytest.mark.parametrize(("xv", "fixed", "n"), [
    ("[0.01, 0.3]", "", 9_504_722),  # a swept h_hinge (h_max at the map default 0.06)
    ("[0.3, 0.6]", "h_max = 0.001", 17_010_556),  # a swept h_hinge, a fine fixed h_max
])
def test_design_map_cost_guard_covers_every_swept_mesh_size(tmp_path, capsys, xv, fixed, n):
    # the estimate 17 / h_max^2 + 950 / h_hinge^2 (pipelines.errors.estimate_cell_elements)
    # at the grid's finest sizes: (0.01, 0.06) and (0.3, 0.001)
    cfg = _map(tmp_path, x="h_hinge", xv=xv, extra=f"[cell]\n{fixed}\n")
    assert main(["design-map", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert f"about {n:,} triangles, more than the limit 100,000" in capsys.readouterr().err
    assert _nothing_computed(tmp_path / "o")


def test_design_map_swept_negative_mesh_size_is_refused(tmp_path, capsys):
    cfg = _map(tmp_path, x="h_hinge", xv="[-0.3, 0.3]")
    assert main(["design-map", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "(h_hinge = -0.3, b = 0.00216)" in err  # the grid point that holds it
    assert "h_hinge must be > 0, got -0.3" in err


@pytest.mark.parametrize(("target", "message"), [
    ("nofield=3", "'nofield' is not a map field"),
    ("foo", "expected FIELD=VALUE"),
    ("W_s=abc", "the value 'abc' is not a number"),
    ("W_s=inf", "the value must be finite"),
])
def test_design_map_bad_targets_are_refused_before_the_sweep(tmp_path, capsys, target,
                                                            message):
    cfg = _map(tmp_path, point="analytic")
    out = tmp_path / "o"
    argv = ["design-map", str(cfg), "--out", str(out), "--no-progress", "--target", target]
    assert main(argv) == 2
    line = next(ln for ln in capsys.readouterr().err.splitlines() if "ERROR" in ln)
    assert f"--target {target!r}: {message}" in line
    assert "m.toml" not in line  # the flag is named, not the config
    assert _nothing_computed(out)


def test_design_map_workers_zero_is_refused_and_many_are_capped(tmp_path, capsys):
    cfg = _map(tmp_path, point="analytic")
    out = tmp_path / "o"
    assert main(["design-map", str(cfg), "--out", str(out), "--no-progress",
                 "--workers", "0"]) == 2
    assert "--workers: need an integer >= 1, got 0" in capsys.readouterr().err
    assert main(["design-map", str(cfg), "--out", str(out), "--no-progress",
                 "--executor", "thread", "--workers", "1000"]) == 0
    assert f"--workers 1000: capped at {available_cores()}" in capsys.readouterr().err
    rec = json.loads((out / "run.json").read_text())
    assert rec["provenance"]["settings"]["executor_config"]["workers"] == available_cores()


def test_design_map_resumes_from_its_own_config_copy(tmp_path, capsys):
    cfg = _map(tmp_path, point="analytic")
    out = tmp_path / "o"
    assert main(["design-map", str(cfg), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["design-map", str(out / "config.toml"), "--out", str(out),
                 "--no-progress"]) == 0
    assert "4 points, 4 bistable, 0 failed, 0 computed, 4 from cache" in capsys.readouterr().err
    assert (out / "config.toml").read_text() == cfg.read_text()


def test_cap_workers_and_the_samm_run_cell_guard():
    n = available_cores()
    assert cap_workers(1) == 1
    assert cap_workers(n) == n
    assert cap_workers(n + 1000) == n
    for bad in (0, -1):
        with pytest.raises(InputError, match="--jobs: need an integer >= 1"):
            cap_workers(bad, "--jobs")
    job = CellJob.from_dict({"mesh": {"h_hinge": 0.01, "h_max": 0.001, "h_corner": None}})
    with pytest.raises(InputError, match=r"cells.q.mesh: h_hinge = 0.01, h_max = 0.001: the "
                                         r"cell mesh would have about 26,500,000 triangles"):
        check_cell_job_cost(job, "cells.q")
    assert check_cell_job_cost(CellJob(), "cells.q") < 100_000  # the default mesh passes


# -- the continuum: adaptive remeshes and the accuracy ------------------------------------
def test_accuracy_below_its_bound_is_refused_and_capped_steps_are_noted():
    from continuum.preflight import MIN_ACCURACY, preflight
    from continuum.scene import SceneError, load_scene

    scene = load_scene(ROOT / "scenes" / "strip.toml")
    for acc in (1e-9, 0.5 * MIN_ACCURACY):
        bad = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, accuracy=acc))
        with pytest.raises(SceneError, match=r"solver.accuracy: must be in \[0.001, 0.5\]"):
            preflight(bad)
    ok = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver,
                                                               accuracy=MIN_ACCURACY))
    assert preflight(ok) == []
    fixed = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, accuracy=None),
                                time=dataclasses.replace(scene.time, max_steps=10))
    notes = preflight(fixed)
    assert len(notes) == 1
    assert "time.max_steps = 10" in notes[0]


def test_a_length_far_below_the_mesh_is_refused():
    from continuum.preflight import MIN_LENGTH_RESOLUTION, preflight
    from continuum.scene import SceneError, load_scene

    scene = load_scene(ROOT / "scenes" / "eq5" / "strip.toml")  # a uniform continuum mesh
    h = scene.geometry.mesh_size

    def with_length(ell: float) -> object:
        return dataclasses.replace(scene, model=dataclasses.replace(scene.model, length=ell))

    with pytest.raises(SceneError, match=r"model.length: 1e-09 m is below 0.01 x "
                                         r"geometry.mesh_size"):
        preflight(with_length(1e-9))
    preflight(with_length(0.0))  # Eq. 5
    preflight(with_length(MIN_LENGTH_RESOLUTION * h))  # at the bound: the length model
    adaptive = load_scene(ROOT / "scenes" / "length" / "strip.toml")  # h from the length
    preflight(dataclasses.replace(adaptive, model=dataclasses.replace(adaptive.model,
                                                                      length=1e-5)))


@pytest.mark.gmsh
def test_every_remesh_stays_within_max_elements(caplog):
    pytest.importorskip("gmsh")
    from continuum.adapt import (
        REMESH_ESTIMATE_MARGIN,
        AdaptSettings,
        estimated_remesh_elements,
        remesh,
        within_limit,
    )
    from continuum.scene import load_scene

    scene = load_scene(ROOT / "scenes" / "length" / "strip.toml")
    g = scene.geometry
    front = np.vstack([np.full(30, 0.3), np.linspace(0.0, g.width, 30)])
    st = AdaptSettings.from_scene(scene)
    # the estimate against gmsh's count at the scene's own front size: within 15 %
    free = dataclasses.replace(st, max_elements=None)
    n_est = estimated_remesh_elements(g, front, free)
    n_mesh = remesh(g, front, free).n_elems
    assert abs(n_est / n_mesh - 1.0) < 0.15, f"estimate {n_est} against gmsh's {n_mesh}"
    # a front size far too fine for the limit is coarsened, with a warning
    fine = dataclasses.replace(st, h_front=1e-5, pad=8e-5, max_elements=3000)
    assert estimated_remesh_elements(g, front, fine) > 3000
    coarse = within_limit(g, front, fine)
    assert coarse.h_front > 1e-5
    assert coarse.pad / coarse.h_front == pytest.approx(8.0)
    assert estimated_remesh_elements(g, front, coarse) <= 3000 / REMESH_ESTIMATE_MARGIN
    n = remesh(g, front, fine).n_elems
    assert n <= 3000, f"remesh made {n} triangles for max_elements = 3000"
    assert "front size coarsened" in caplog.text


# -- claims -------------------------------------------------------------------------------
def _write_claim(cache: PointCache, params: dict, **info) -> Path:
    p = cache.claim_path(params)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps({"time": time.time(), **info}))
    return p


def test_a_claim_with_a_live_unrelated_pid_is_taken_over(tmp_path):
    cache = PointCache(tmp_path, "p", "v")
    params = {"a": 1.0}
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        me = ClaimOwner.of_this_process()
        # the pid lives, but it is not the process that made the claim (another start)
        _write_claim(cache, params, host=me.host, pid=other.pid, boot_id=me.boot_id,
                     start="1", sweep="s")
        assert "another process now" in claim_is_stale(cache.claim_path(params), cache=cache)
        assert cache.claim(params)
    finally:
        other.kill()
        other.wait()


def test_this_process_never_blocks_itself(tmp_path):
    cache = PointCache(tmp_path, "p", "v")
    params = {"a": 1.0}
    ended = ClaimOwner.new_sweep()  # a sweep of this process that ended without releasing
    _write_claim(cache, params, **ended.to_dict())
    assert "sweep that has ended" in claim_is_stale(cache.claim_path(params), cache=cache)
    # a whole sweep of this process over the point computes it without waiting
    x, y = Axis("a", (0.45 * L,)), Axis("b", (0.06 * L,))
    params = {**FIXED, "a": 0.45 * L, "b": 0.06 * L}
    dm_cache = PointCache(tmp_path / "m", "fitting.maps.map_points.analytic_point", "v")
    _write_claim(dm_cache, params, **ended.to_dict())
    t0 = time.monotonic()
    dm = sweep(analytic_point, x, y, fixed=FIXED, cache_dir=tmp_path / "m", version="v",
               executor=LocalExecutor("serial"))
    assert dm.provenance["settings"]["n_computed"] == 1
    assert time.monotonic() - t0 < CLAIM_STALE_S  # not after the staleness
    assert not list((tmp_path / "m").glob("*.claim"))
    assert not list((tmp_path / "m").glob("*.sweep"))  # the heartbeat file is removed


def test_a_claim_lives_as_long_as_its_sweeps_heartbeat(tmp_path):
    cache = PointCache(tmp_path, "p", "v")
    params = {"a": 1.0}
    other = ClaimOwner("another-host", 4242, "boot", "123", "feedbeef")
    _write_claim(cache, params, **other.to_dict())
    hb = cache.heartbeat_path(other)
    hb.write_text("{}")
    assert claim_is_stale(cache.claim_path(params), cache=cache) == ""
    assert not cache.claim(params)  # held: its heartbeat is fresh
    past = time.time() - 2 * CLAIM_STALE_S
    os.utime(hb, (past, past))
    assert "heartbeat is" in claim_is_stale(cache.claim_path(params), cache=cache)
    assert cache.claim(params)
    # no heartbeat at all (a sweep of another version): the claim's own age decides
    cache.release(params)
    p = _write_claim(cache, {"a": 2.0}, host="another-host", pid=1)
    assert not cache.claim({"a": 2.0})
    os.utime(p, (past, past))
    assert cache.claim({"a": 2.0})


def test_a_sweep_waits_for_a_live_claim_and_says_so(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="fitting.maps.design_map")
    x, y = Axis("a", (0.45 * L,)), Axis("b", (0.06 * L,))
    params = {**FIXED, "a": 0.45 * L, "b": 0.06 * L}
    cache = PointCache(tmp_path, "fitting.maps.map_points.analytic_point", "v")
    other = ClaimOwner(socket.gethostname() + "-other", 4242, "boot", "1", "cafe")
    _write_claim(cache, params, **other.to_dict())
    cache.heartbeat_path(other).write_text("{}")

    def finish_elsewhere() -> None:  # the other sweep finishes its point after 1.5 s
        time.sleep(1.5)
        cache.put(params, PointRecord(PointStatus.OK, analytic_point(params), wall_s=1.0))
        cache.claim_path(params).unlink()

    t = threading.Thread(target=finish_elsewhere)
    t.start()
    dm = sweep(analytic_point, x, y, fixed=FIXED, cache_dir=tmp_path, version="v",
               executor=LocalExecutor("serial"))
    t.join()
    s = dm.provenance["settings"]
    assert (s["n_computed"], s["n_shared"]) == (0, 1)
    assert "waiting for 1 point(s)" in caplog.text
    assert "pid 4242 on " + other.host in caplog.text


# -- no symbolic link inside --out ----------------------------------------------------------
# (command, arguments besides --out, a file it writes): the links are refused before any
# work, so the inputs need not exist
COMMANDS = [
    ("cell", [], "curve.npz"),
    ("cell", [], "states/state_000.vtu"),
    ("fit", ["curve.json"], "fit.png"),
    ("simulate", [str(ROOT / "scenes" / "strip.toml")], "summary.json"),
    ("simulate", [str(ROOT / "scenes" / "strip.toml")], "fields/fields_0000.vtu"),
    ("design-map", ["m.toml"], "design_map.png"),
    ("design-map", ["m.toml"], "cache/x.json"),
    ("run", [], "report.md"),
    ("run", [], "cells/q/cell.json"),
    ("design", ["d.toml"], "design.json"),
]


@pytest.mark.parametrize(("cmd", "args", "written"), COMMANDS)
def test_links_inside_out_are_refused_and_their_targets_untouched(tmp_path, capsys, cmd,
                                                                  args, written):
    outside = tmp_path / "outside"
    outside.mkdir()
    victim = outside / "notes.md"
    victim.write_text("mine\n")
    out = tmp_path / "o"
    link = out / written
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(victim)
    assert main([cmd, *args, "--out", str(out)]) == 2
    assert f"{str(link)!r} is a symbolic link" in capsys.readouterr().err
    assert victim.read_text() == "mine\n"


def test_a_link_to_a_folder_inside_out_is_refused_out_itself_may_be_one(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    real = tmp_path / "real"
    (real / "cells").mkdir(parents=True)
    check_no_links(real)
    (real / "cells" / "q").symlink_to(outside, target_is_directory=True)
    with pytest.raises(InputError, match=r"cells/q' is a symbolic link"):
        check_no_links(real)
    (real / "cells" / "q").unlink()
    alias = tmp_path / "alias"
    alias.symlink_to(real, target_is_directory=True)
    check_no_links(alias)  # the folder named by --out may be a link; nothing inside it
    (real / ".venv" / "bin").mkdir(parents=True)  # an --out . with a virtual environment
    (real / ".venv" / "bin" / "python").symlink_to(sys.executable)
    check_no_links(real)  # hidden entries are not samm's


def test_design_map_config_copy_replaces_a_link(tmp_path):
    from pipelines.design_map import _copy_config

    outside = tmp_path / "outside.toml"
    outside.write_text("keep\n")
    cfg = _map(tmp_path, point="analytic")
    dst = tmp_path / "o" / "config.toml"
    dst.parent.mkdir()
    dst.symlink_to(outside)
    _copy_config(cfg, dst)
    assert not dst.is_symlink()
    assert dst.read_text() == cfg.read_text()
    assert outside.read_text() == "keep\n"


# -- cell-cache entries ---------------------------------------------------------------------
def _fake_run(job: CellJob, W: np.ndarray | None = None) -> CellRun:
    e = np.linspace(0.0, job.sweep.eps_max, 6)
    curve = EnergyCurve(eps_vol=e, W=100.0 * e**2 if W is None else W, P=np.zeros((6, 2, 2)),
                        branch=np.zeros(6, dtype=int), material=job.material)
    mesh = CellMesh(p=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
                    t=np.array([[0], [1], [2]]), lattice=np.eye(2))
    return CellRun(job, curve, mesh, True, None, 0.25, 1.0)


def test_cell_cache_entries_truncated_or_not_finite_are_recomputed(tmp_path, caplog):
    pytest.importorskip("meshio")
    cache = CellCache(tmp_path, version="v")
    job = CellJob.from_dict({"sweep": {"eps_max": 0.05, "backward": False}})
    entry = cache.put(_fake_run(job))
    assert cache.get(job) is not None
    vtu = (entry / "mesh.vtu").read_bytes()
    (entry / "mesh.vtu").write_bytes(vtu[: len(vtu) // 2])
    assert cache.get(job) is None
    assert "mesh.vtu is truncated" in caplog.text
    assert entry.name in caplog.text
    entry = cache.put(_fake_run(job, W=np.full(6, np.nan)))
    assert cache.get(job) is None
    assert "non-finite strains or energies" in caplog.text
    # a file in place of the entry's folder is replaced, not followed or fatal
    import shutil

    shutil.rmtree(entry)
    entry.write_text("not a folder")
    assert cache.put(_fake_run(job)) == entry
    assert cache.get(job) is not None


def test_point_cache_file_that_is_a_folder_is_a_warning(tmp_path, caplog):
    cache = PointCache(tmp_path, "p", "v")
    params = {"a": 1.0}
    cache.path(params).mkdir(parents=True)
    rec = PointRecord(PointStatus.OK, {"eps_s": 0.2}, wall_s=1.0)
    assert cache.put(params, rec) is None
    assert "is a folder: the point is not cached" in caplog.text
    assert cache.get(params) is None


def test_samm_run_refuses_a_cell_mesh_too_large_before_gmsh(tmp_path, capsys):
    """A [[cells]] mesh of ~26.5 million triangles: exit 2 at once, naming the cell."""
    from pipelines import fit_and_simulate as fas

    src = (Path(fas.__file__).parent / "data" / "fit_and_simulate.toml").read_text()
    bad = src.replace("mesh = { h_hinge = 1.0, h_max = 0.12, h_corner = 0.2 }",
                      "mesh = { h_hinge = 0.01, h_max = 0.001, h_corner = 0.005 }", 1)
    assert bad != src
    p = tmp_path / "p.toml"
    p.write_text(bad)
    assert fas.main([str(p), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o" / "cache").exists()  # refused before any cell ran
    assert "cells.c009.mesh: h_hinge = 0.01, h_max = 0.001" in capsys.readouterr().err
