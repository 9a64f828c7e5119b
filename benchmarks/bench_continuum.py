r"""Benchmark of the continuum stage: run time against error on the strip scene.

Run::

    python benchmarks/bench_continuum.py [--quick] --out benchmarks/results/

Every case is the paper's strip (``scenes/eq5/strip.toml``, Eq. 5 without a length: paper
quartic, mu = 1 MPa,
beta = 200 Pa s, dt = 1e-3 s) with a few values changed, run to ``stop.front_reached =
"end"`` on a shorter strip (1 m for the mesh, dt and stress series, 1.5 m for the timed
comparisons, instead of 3 m; the ``length`` group measures how little the velocity
changes). It writes, into ``--out``:

- ``continuum[_quick].json``: one record per case, ``{case, group, n_dofs, wall_s,
  newton_iters, steps, velocity, width, status, timings, ..., commit, python, numpy}``;
- ``continuum[_quick]_analysis.json``: observed orders, Richardson references, ratios;
- ``continuum_*.png``: the plots (only from the full set, or with ``--plots``).

Groups:

``length``    l = 1.0, 1.5, 3.0 m at 12 and 24 elements across h: is the velocity unchanged?
``mesh``      elements across h for both meshers (gmsh, crossed): orders, Richardson
              references, wall time against relative error.
``dt``        dt at fixed beta: observed order in dt.
``solver``    every linear solver of :data:`continuum.solve.LINEAR_SOLVERS` that imports, on
              the same run, repeated; time per step split into assembly, factor and solve.
``baseline``  samm against the scikit-fem baseline (:mod:`continuum_baseline_skfem`) on the
              same mesh and tolerance, interleaved repeats, median end-to-end ratio.
``stress``    dt 10x smaller to 10x larger, mu 0.25 to 4 MPa, barely bistable designs, run
              in a child process with a wall-clock limit: completed, stalled or failed,
              never NaN, never a hang.
``dt24``      dt series on the 24-across mesh (the dt error grows with refinement).
``core``      the front's 30-70 % width and largest slope at 6, 12, 24 across.

Timings are wall-clock on a shared machine; only medians and ratios from one run are
quoted. Nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib.util
import json
import logging
import math
import multiprocessing as mp
import platform
import statistics
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import scipy
from scipy.optimize import brentq, curve_fit

from continuum import solve as csolve
from continuum.scene import scene_from_dict
from continuum.simulate import simulate
from fitting import DoubleWell

sys.path.insert(0, str(Path(__file__).resolve().parent))
from continuum_baseline_skfem import simulate_skfem

logger = logging.getLogger("bench_continuum")

ROOT = Path(__file__).resolve().parents[1]
H = 0.3  # strip width h [m]
E_OPEN = 0.289  # open-well strain of the paper's quartic, kept by the designed wells
C2_PAPER = 585000.0  # [Pa]
MESH_LENGTH = 1.0  # strip length of the mesh and dt series [m] (group "length" checks it)
STRESS_LIMIT_S = 300.0  # wall-clock limit of one stress case [s]; beyond it: "hang"


# -- provenance and scenes ---------------------------------------------------------------
def provenance() -> dict[str, Any]:
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                                  check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return "unknown"

    import skfem

    return {
        "commit": git("rev-parse", "HEAD"),
        "describe": git("describe", "--always", "--dirty"),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "skfem": skfem.__version__,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpus": mp.cpu_count(),
    }


def strip_table(scene_path: Path, *, length: float = 1.5, across: float = 12,
                mesher: str = "gmsh", dt: float = 1e-3, mu: float | None = None,
                quartic: tuple[float, float, float] | None = None,
                linear_solver: str | None = None, t_end: float = 1.0,
                max_steps: int = 20000) -> dict[str, Any]:
    """The strip's table with the benchmark's changes (no files written)."""
    d = tomllib.loads(scene_path.read_text())
    d = copy.deepcopy(d)
    d["geometry"].update(length=length, mesh_size=H / across, mesher=mesher)
    d["time"].update(dt=dt, t_end=t_end, max_steps=max_steps)
    d["stop"] = {"front_reached": "end", "front_stalled": d["stop"].get("front_stalled", 100)}
    d["output"] = {"xt": False, "vtu": False}
    if mu is not None:
        d["material"]["mu"] = mu
    if quartic is not None:
        d["designs"] = {"paper": {"quartic": list(quartic)}}
    if linear_solver is not None:
        d["solver"] = {"linear_solver": linear_solver}
    return d


def designed_well(ratio: float, what: str) -> tuple[float, float, float]:
    """A quartic with its wells at 0 and E_OPEN, c2 = C2_PAPER, and one feature ratio fixed.

    ``chi' = 4 c4 e (e - eps_b)(e - eps_s)`` gives ``c2 = 2 c4 eps_b eps_s`` and
    ``c3 = -4/3 c4 (eps_b + eps_s)``; ``eps_b = r eps_s`` is found so that
    ``what = "barrier"``: ``(chi_b - chi_s) / chi_s = ratio`` (barely bistable), or
    ``what = "open"``: ``chi_s / chi_b = ratio`` (nearly equal wells, little driving force).
    """

    def quartic(r: float) -> tuple[float, float, float]:
        eb = r * E_OPEN
        c4 = C2_PAPER / (2.0 * eb * E_OPEN)
        return (C2_PAPER, -4.0 / 3.0 * c4 * (eb + E_OPEN), c4)

    def miss(r: float) -> float:
        f = DoubleWell(quartic(r)).features
        return (f.barrier / f.chi_s if what == "barrier" else f.chi_s / f.chi_b) - ratio

    return quartic(brentq(miss, 0.5 + 1e-6, 0.999, xtol=1e-12))


# -- instrumentation ------------------------------------------------------------------------
@contextlib.contextmanager
def newton_stats() -> Iterator[dict[str, Any]]:
    """Collect per-step Newton records by wrapping ``Stepper.step`` (no edit of the solver)."""
    stats: dict[str, Any] = {"its": [], "cutbacks": 0, "modified": 0, "backtracks": 0}
    orig = csolve.Stepper.step

    def step(self: csolve.Stepper, dt: float):  # type: ignore[no-untyped-def]
        rec, diss = orig(self, dt)
        stats["its"].append(rec.iterations)
        stats["cutbacks"] += rec.cutbacks
        stats["modified"] += rec.modified
        stats["backtracks"] += rec.backtracks
        return rec, diss

    csolve.Stepper.step = step  # type: ignore[method-assign]
    try:
        yield stats
    finally:
        csolve.Stepper.step = orig  # type: ignore[method-assign]


def _crossing(s: np.ndarray, p: np.ndarray, level: float, after: float = -math.inf) -> float:
    """First point past ``after`` where ``p`` rises through ``level`` (linear in between)."""
    i = np.flatnonzero((p[:-1] < level) & (p[1:] >= level) & (s[1:] > after))
    if i.size == 0:
        return math.nan
    k = int(i[0])
    return float(s[k] + (s[k + 1] - s[k]) * (level - p[k]) / (p[k + 1] - p[k]))


def front_core(res: Any, x_mid: float) -> dict[str, float]:
    """Shape of the front when it is nearest ``x_mid``.

    Returns its 30-70 % and 10-90 % widths [m] and the largest slope of eps_vol along the
    probe [1/m]: is the core of the front resolved by the mesh?
    """
    x = res.front_positions
    if not np.any(np.isfinite(x)):
        return {}
    k = int(np.nanargmin(np.abs(x - x_mid)))
    s, p = res.probe_s, res.profiles[k]
    eo = float(np.max(res.props.eps_open))
    out = {"x": float(x[k]), "max_slope": float(np.max(np.abs(np.diff(p) / np.diff(s))))}
    for lo, hi in ((0.3, 0.7), (0.1, 0.9)):
        a = _crossing(s, p, lo * eo, after=float(x[k]) - 0.5)
        b = _crossing(s, p, hi * eo, after=a)
        out[f"w{int(100 * lo)}_{int(100 * hi)}"] = b - a
    return out


def run_samm(table: dict[str, Any]) -> dict[str, Any]:
    scene = scene_from_dict(table)
    with newton_stats() as st:
        t0 = time.perf_counter()
        res = simulate(scene, None, progress=False)
        wall = time.perf_counter() - t0
    its = np.asarray(st["its"]) if st["its"] else np.zeros(1)
    n = max(res.steps, 1)
    tm = dict(res.timings)
    return {
        "solver_impl": "samm",
        "status": res.status, "stop_reason": res.stop_reason,
        "n_dofs": int(res.info["n_dofs"]), "n_elems": int(res.info["n_elems"]),
        "nnz": int(res.info["nnz"]),
        "wall_s": wall, "steps": res.steps, "newton_iters": res.newton_iterations,
        "iters_per_step": res.newton_iterations / n, "max_iters_step": int(its.max()),
        "cutbacks": st["cutbacks"], "modified_iters": st["modified"],
        "backtracks": st["backtracks"],
        "velocity": res.velocity, "width": res.width,
        "t_final": float(res.times[-1]) if res.times.size else 0.0,
        "finite_state": bool(np.all(np.isfinite(res.u))),
        "front_core": front_core(res, 0.6 * float(res.probe_s[-1])),
        "timings": tm,
        "per_step_ms": {k: 1e3 * tm[k] / n for k in ("assemble", "factor", "solve")},
        "per_iter_ms": {k: 1e3 * tm[k] / max(res.newton_iterations, 1)
                        for k in ("assemble", "factor", "solve")},
    }


def run_skfem(table: dict[str, Any]) -> dict[str, Any]:
    res = simulate_skfem(scene_from_dict(table))
    n = max(res["steps"], 1)
    return {
        "solver_impl": "skfem",
        **{k: res[k] for k in ("status", "stop_reason", "n_dofs", "wall_s", "steps",
                               "newton_iters", "cutbacks", "velocity", "width", "timings")},
        "iters_per_step": res["newton_iters"] / n,
        "per_step_ms": {k: 1e3 * v / n for k, v in res["timings"].items()},
    }


def _child(table: dict[str, Any], queue: Any) -> None:
    try:
        queue.put(run_samm(table))
    except Exception as exc:  # reported as the case's status
        queue.put({"status": f"error: {type(exc).__name__}: {exc}"})


def run_limited(table: dict[str, Any], limit_s: float) -> dict[str, Any]:
    """``run_samm`` in a child process; a run past ``limit_s`` is killed and called a hang."""
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(table, queue))
    t0 = time.perf_counter()
    proc.start()
    try:
        rec = queue.get(timeout=limit_s)
    except Exception:
        rec = {"status": f"hang: no result within {limit_s:g} s"}
    proc.join(5.0)
    if proc.is_alive():
        proc.terminate()
        proc.join()
    rec.setdefault("wall_s", time.perf_counter() - t0)
    return rec


# -- analysis ----------------------------------------------------------------------------------
def richardson3(h: list[float], v: list[float]) -> dict[str, float]:
    """Observed order and extrapolated value from the three finest levels (any ratios).

    Solves ``(v1 - v2) / (v2 - v3) = (h1^p - h2^p) / (h2^p - h3^p)`` for ``p`` and sets
    ``v_inf = v3 - (v2 - v3) h3^p / (h2^p - h3^p)``; ``nan`` for non-monotone data.
    """
    (h1, v1), (h2, v2), (h3, v3) = sorted(zip(h, v, strict=True), reverse=True)[-3:]
    q = (v1 - v2) / (v2 - v3) if v2 != v3 else math.nan
    if not q > 0:
        return {"order": math.nan, "value": math.nan}

    def f(p: float) -> float:
        return (h1**p - h2**p) / (h2**p - h3**p) - q

    try:
        p = brentq(f, 0.05, 8.0)
    except ValueError:
        return {"order": math.nan, "value": math.nan}
    return {"order": p, "value": v3 - (v2 - v3) * h3**p / (h2**p - h3**p)}


def power_fit(h: list[float], v: list[float]) -> dict[str, float]:
    """Least squares ``v = v_inf + C h^p`` over all levels."""
    ha, va = np.asarray(h), np.asarray(v)
    if ha.size < 4:
        return {"order": math.nan, "value": math.nan, "C": math.nan}
    try:
        popt, _ = curve_fit(lambda x, vi, c, p: vi + c * x**p, ha, va,
                            p0=(va[np.argmin(ha)], (va.max() - va.min()) / ha.max(), 1.0),
                            bounds=([-np.inf, -np.inf, 0.1], [np.inf, np.inf, 6.0]),
                            maxfev=20000)
    except (RuntimeError, ValueError):
        return {"order": math.nan, "value": math.nan, "C": math.nan}
    return {"value": float(popt[0]), "C": float(popt[1]), "order": float(popt[2])}


def convergence(recs: list[dict[str, Any]], key: str, qty: str) -> dict[str, Any]:
    ok = [r for r in recs if r.get("status") == "completed" and math.isfinite(r[qty])]
    h = [r[key] for r in ok]
    v = [r[qty] for r in ok]
    return {"h": h, "values": v, "richardson3": richardson3(h, v) if len(ok) >= 3 else {},
            "fit": power_fit(h, v)}


def analyse(recs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    by = lambda g: [r for r in recs if r.get("group") == g]  # noqa: E731
    mesh = by("mesh")
    ln = by("length") + [r for r in mesh if r["mesher"] == "gmsh" and r["across"] in (12, 24)]
    out["length"] = {}
    for n in sorted({r["across"] for r in by("length")}):
        rs = sorted((r for r in ln if r["across"] == n), key=lambda r: r["length"])
        longest = rs[-1]
        out["length"][f"n{n}"] = {
            f"l{r['length']:g}": {"velocity": r["velocity"], "width": r["width"],
                                   f"dv_rel_to_l{longest['length']:g}":
                                   r["velocity"] / longest["velocity"] - 1.0}
            for r in rs}
    out["mesh"] = {}
    for m in sorted({r["mesher"] for r in mesh}):
        rs = sorted((r for r in mesh if r["mesher"] == m), key=lambda r: r["across"])
        out["mesh"][m] = {q: convergence(rs, "h_rel", q) for q in ("velocity", "width")}
    refs: dict[str, Any] = {}
    for q in ("velocity", "width"):  # mean of the meshers' Richardson values (else power fits)
        est = [out["mesh"][m][q].get("richardson3", {}).get("value", math.nan)
               for m in out["mesh"]]
        est = [x for x in est if math.isfinite(x)]
        if not est:
            est = [out["mesh"][m][q]["fit"]["value"] for m in out["mesh"]
                   if math.isfinite(out["mesh"][m][q]["fit"]["value"])]
        refs[q] = float(np.mean(est)) if est else math.nan
        refs[f"{q}_spread"] = 0.5 * float(np.ptp(est)) if len(est) > 1 else math.nan
    out["mesh_reference"] = {**refs, "rule": "mean of the Richardson values (three finest "
                             "levels) of both meshers; spread = half their difference"}
    for r in mesh:
        for q in ("velocity", "width"):
            r[f"{q}_rel_err"] = abs(r[q] / refs[q] - 1.0) if math.isfinite(refs[q]) else math.nan
    dts = sorted(by("dt"), key=lambda r: r["dt"])
    if dts:
        clean = [r for r in dts if r.get("cutbacks", 0) == 0]  # a cut step is not at its dt
        out["dt"] = {q: convergence(clean, "dt", q) for q in ("velocity", "width")}
        out["dt"]["cut_back"] = {f"{r['dt']:g}": r["cutbacks"] for r in dts if r["cutbacks"]}
        ref = out["dt"]["velocity"]["richardson3"].get("value", math.nan)
        for r in dts:
            r["velocity_rel_err_dt"] = abs(r["velocity"] / ref - 1.0)
            r["width_rel_err_dt"] = abs(r["width"] / out["dt"]["width"]["richardson3"].get(
                "value", math.nan) - 1.0)
    sol = by("solver")
    out["solver"] = {}
    for n_across in sorted({r["across"] for r in sol}):
        block = {}
        for name in sorted({r["linear_solver"] for r in sol if r["across"] == n_across}):
            rs = [r for r in sol if r["linear_solver"] == name and r["across"] == n_across]
            block[name] = {
                "repeats": len(rs),
                "wall_s_median": statistics.median(r["wall_s"] for r in rs),
                "per_step_ms_median": {k: statistics.median(r["per_step_ms"][k] for r in rs)
                                       for k in ("assemble", "factor", "solve")},
                "iters_per_step": rs[0]["iters_per_step"],
                "velocity": rs[0]["velocity"], "status": rs[0]["status"],
                "n_dofs": rs[0]["n_dofs"],
            }
        fastest = min(block, key=lambda k: block[k]["wall_s_median"])
        out["solver"][f"{n_across:g}"] = {"solvers": block, "fastest": fastest}
    base = by("baseline")
    out["baseline"] = {}
    for n_across in sorted({r["across"] for r in base}):
        rs = [r for r in base if r["across"] == n_across]
        sa = [r for r in rs if r["solver_impl"] == "samm"]
        sk = [r for r in rs if r["solver_impl"] == "skfem"]
        if not sa or not sk:
            continue
        ms, mk = (statistics.median(r["wall_s"] for r in x) for x in (sa, sk))
        pair = [k["wall_s"] / s["wall_s"] for s, k in zip(sa, sk, strict=False)]
        out["baseline"][f"{n_across:g}"] = {
            "n_dofs": sa[0]["n_dofs"], "repeats": len(sa),
            "samm_wall_s_median": ms, "skfem_wall_s_median": mk, "ratio_of_medians": mk / ms,
            "ratio_per_pair": pair,
            "samm": {k: sa[0][k] for k in ("status", "steps", "newton_iters", "velocity",
                                            "width")},
            "skfem": {k: sk[0][k] for k in ("status", "steps", "newton_iters", "cutbacks",
                                             "velocity", "width")},
            "velocity_rel_diff": sk[0]["velocity"] / sa[0]["velocity"] - 1.0,
        }
    st = by("stress")
    out["stress"] = {r["case"]: {k: r.get(k) for k in ("status", "stop_reason", "steps",
                                                        "newton_iters", "cutbacks", "wall_s",
                                                        "velocity", "width", "finite_state")}
                     for r in st}
    return out


# -- the cases ------------------------------------------------------------------------------------
def cases(quick: bool, scene: Path, repeats: int
          ) -> Iterator[tuple[str, str, dict[str, Any], Callable[..., dict[str, Any]]]]:
    """``(group, case, meta, run)``: ``run()`` returns the measured part of the record."""
    mk = lambda **kw: strip_table(scene, **kw)  # noqa: E731
    lengths = ((12, 1.0), (12, 1.5)) if quick else ((12, 1.0), (12, 1.5), (12, 3.0), (24, 1.5))
    for n, ln in lengths:
        yield "length", f"length/n{n}/l{ln:g}", {"length": ln, "across": n, "mesher": "gmsh"}, \
            (lambda n=n, ln=ln: run_samm(mk(across=n, length=ln)))
    levels = {"gmsh": (6, 9, 12, 18) if quick else (6, 9, 12, 18, 24, 36, 48),
              "crossed": (6, 9, 12, 18) if quick else (6, 9, 12, 18, 24, 36, 48)}
    for mesher, ns in levels.items():
        for n in ns:
            yield "mesh", f"mesh/{mesher}/n{n}", {"length": MESH_LENGTH, "across": n,
                                                  "mesher": mesher, "h_rel": 1.0 / n}, \
                (lambda n=n, mesher=mesher: run_samm(mk(across=n, mesher=mesher,
                                                        length=MESH_LENGTH)))
    dts = (2e-3, 1e-3, 5e-4, 2.5e-4) if quick else (4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4)
    for dt in dts:
        yield "dt", f"dt/{dt:g}", {"length": MESH_LENGTH, "across": 12, "mesher": "gmsh",
                                   "dt": dt}, \
            (lambda dt=dt: run_samm(mk(dt=dt, length=MESH_LENGTH)))
    solvers = [s for s in csolve.LINEAR_SOLVERS
               if s != "pypardiso" or importlib.util.find_spec("pypardiso") is not None]
    sizes = ((12, 1.5),) if quick else ((12, 1.5), (24, 1.0))
    for n, ln in sizes:
        reps = repeats if n == 12 else 1
        for k in range(reps):
            for s in solvers:
                yield "solver", f"solver/n{n}/{s}/rep{k}", {"length": ln, "across": n,
                                                            "mesher": "gmsh",
                                                            "linear_solver": s}, \
                    (lambda s=s, n=n, ln=ln: run_samm(mk(across=n, length=ln, linear_solver=s)))
    for n, ln in sizes:
        reps = repeats if n == 12 else 1
        for k in range(reps):
            for impl, fn in (("samm", run_samm), ("skfem", run_skfem)):
                yield "baseline", f"baseline/n{n}/{impl}/rep{k}", \
                    {"length": ln, "across": n, "mesher": "gmsh"}, \
                    (lambda fn=fn, n=n, ln=ln: fn(mk(across=n, length=ln)))
    stress: list[tuple[str, dict[str, Any]]] = []
    for dt in ((1e-4, 1e-2) if quick else (1e-4, 3e-4, 3e-3, 1e-2)):
        stress.append((f"dt{dt:g}", {"dt": dt}))
    for mu in ((0.25e6, 4e6) if quick else (0.25e6, 0.5e6, 2e6, 4e6)):
        stress.append((f"mu{mu / 1e6:g}MPa", {"mu": mu}))
    for r in ((0.05,) if quick else (0.05, 0.02)):
        stress.append((f"barrier{100 * r:g}pct", {"quartic": designed_well(r, "barrier")}))
    stress.append(("open_well5pct", {"quartic": designed_well(0.05, "open")}))
    if not quick:
        stress.append(("dt0.01_mu4MPa", {"dt": 1e-2, "mu": 4e6}))
        stress.append(("dt0.01_barrier2pct", {"dt": 1e-2,
                                              "quartic": designed_well(0.02, "barrier")}))
        # is the low-mu stall a property of the continuum or of the mesh?
        stress.append(("mu0.25MPa_n24", {"mu": 0.25e6, "across": 24, "t_end": 0.3}))
    for name, kw in stress:
        meta = {"length": 1.0, "across": 12, "mesher": "gmsh", **kw}
        if "quartic" in kw:
            feats = DoubleWell(kw["quartic"]).features
            meta["design"] = {"coeffs": list(kw["quartic"]), **feats.to_dict()}
        args = {"length": 1.0, "t_end": 2.0, "max_steps": 5000, **kw}
        yield "stress", f"stress/{name}", meta, \
            (lambda args=args: run_limited(mk(**args), STRESS_LIMIT_S))
    for n in (6, 12, 24):  # the front's core against the mesh (front_core in the record)
        yield "core", f"core/gmsh/n{n}", {"length": MESH_LENGTH, "across": n, "mesher": "gmsh"}, \
            (lambda n=n: run_samm(mk(across=n, length=MESH_LENGTH)))
    if not quick:  # the dt error on a finer mesh (dt = 1e-3 is mesh/gmsh/n24)
        for dt in (5e-4, 2.5e-4):
            yield "dt24", f"dt24/{dt:g}", {"length": MESH_LENGTH, "across": 24,
                                           "mesher": "gmsh", "dt": dt}, \
                (lambda dt=dt: run_samm(mk(dt=dt, across=24, length=MESH_LENGTH)))


# -- plots ----------------------------------------------------------------------------------------
def plots(recs: list[dict[str, Any]], ana: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    mesh = [r for r in recs if r["group"] == "mesh" and r["status"] == "completed"]
    marks = {"gmsh": "o-", "crossed": "s-"}
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for m in ana["mesh"]:
        rs = sorted((r for r in mesh if r["mesher"] == m), key=lambda r: r["across"])
        n = [r["across"] for r in rs]
        for i, q in enumerate(("velocity", "width")):
            ax[i].plot(n, [r[q] for r in rs], marks[m], label=m)
            ref = ana["mesh"][m][q]["richardson3"].get("value", math.nan)
            if math.isfinite(ref):
                ax[i].axhline(ref, ls="--", lw=0.8, color=ax[i].lines[-1].get_color(),
                              label=f"{m} Richardson {ref:.3g}")
        ax[2].loglog(n, [r["velocity_rel_err"] for r in rs], marks[m], label=f"{m} velocity")
        ax[2].loglog(n, [r["width_rel_err"] for r in rs], marks[m].replace("-", ":"),
                     mfc="none", label=f"{m} width")
    nn = np.array([6.0, 36.0])
    ax[2].loglog(nn, 1.5 * 6 / nn, "k--", lw=0.8, label="order 1")
    ax[2].loglog(nn, 0.5 * (6 / nn) ** 2, "k:", lw=0.8, label="order 2")
    for i, q in enumerate(("velocity", "width")):
        ref, spread = ana["mesh_reference"][q], ana["mesh_reference"][f"{q}_spread"]
        if math.isfinite(ref) and math.isfinite(spread):
            ax[i].axhspan(ref - spread, ref + spread, color="0.85", zorder=0,
                          label=f"reference {ref:.4g} +- {spread:.2g}")
    ax[2].xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax[2].set_xticks([6, 9, 12, 18, 24, 36, 48], ["6", "9", "12", "18", "24", "36", "48"])
    ax[0].set(xlabel="elements across h", ylabel="front velocity [m/s]", title="velocity")
    ax[1].set(xlabel="elements across h", ylabel="front width [m]", title="width (10-90 %)")
    ax[2].set(xlabel="elements across h", ylabel="relative error vs reference (mean Richardson)",
              title="error")
    for a in ax:
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.suptitle(f"strip, dt = 1e-3 s, beta = 200 Pa s, l = {MESH_LENGTH:g} m: mesh convergence")
    fig.tight_layout()
    fig.savefig(out / "continuum_mesh.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(1, 2, figsize=(10, 4.2))
    for m in ana["mesh"]:
        rs = sorted((r for r in mesh if r["mesher"] == m), key=lambda r: r["across"])
        for i, q in enumerate(("velocity", "width")):
            ax[i].loglog([r[f"{q}_rel_err"] for r in rs], [r["wall_s"] for r in rs], marks[m],
                         label=m)
            for r in rs:
                ax[i].annotate(f"{r['across']}", (r[f"{q}_rel_err"], r["wall_s"]),
                               fontsize=7, xytext=(3, 3), textcoords="offset points")
    for a, q in zip(ax, ("velocity", "width"), strict=True):
        a.set(xlabel=f"relative error of the front {q}", ylabel="wall time [s]",
              title=f"{q} (labels: elements across h)")
        a.legend()
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "continuum_time_error.png", dpi=120)
    plt.close(fig)

    dts = sorted((r for r in recs if r["group"] == "dt"), key=lambda r: r["dt"])
    if dts:
        fig, ax = plt.subplots(1, 2, figsize=(10, 4.2))
        d = [r["dt"] for r in dts]
        ax[0].semilogx(d, [r["velocity"] for r in dts], "o-")
        cut = [r for r in dts if r.get("cutbacks", 0)]
        if cut:
            ax[0].semilogx([r["dt"] for r in cut], [r["velocity"] for r in cut], "rx", ms=10,
                           label="steps cut back (not at this dt)")
        ref = ana["dt"]["velocity"]["richardson3"].get("value", math.nan)
        if math.isfinite(ref):
            ax[0].axhline(ref, ls="--", lw=0.8, label=f"Richardson {ref:.4g}")
            ax[0].legend()
        ax[0].set(xlabel="dt [s]", ylabel="front velocity [m/s]",
                  title="beta = 200 Pa s, 12 across (gmsh)")
        ax[1].loglog(d, [r["velocity_rel_err_dt"] for r in dts], "o-", label="velocity")
        ax[1].loglog(d, [r["width_rel_err_dt"] for r in dts], "^-", label="width")
        dd = np.array([min(d), max(d)])
        ax[1].loglog(dd, 0.1 * dd / 1e-3, "k--", lw=0.8, label="order 1")
        ax[1].loglog(d, [r["wall_s"] / max(r["wall_s"] for r in dts) for r in dts], "s:",
                     label="wall time (relative)")
        ax[1].set(xlabel="dt [s]", ylabel="relative error / relative time",
                  title="time discretisation")
        ax[1].legend()
        for a in ax:
            a.grid(alpha=0.3, which="both")
            a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        fig.tight_layout()
        fig.savefig(out / "continuum_dt.png", dpi=120)
        plt.close(fig)

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    blocks = ana["solver"]
    x0 = 0
    ticks, labels = [], []
    for n_across, blk in blocks.items():
        for name, b in blk["solvers"].items():
            bottom = 0.0
            for k, c in (("assemble", "C0"), ("factor", "C1"), ("solve", "C2")):
                ax[0].bar(x0, b["per_step_ms_median"][k], bottom=bottom, color=c,
                          label=k if x0 == 0 else None)
                bottom += b["per_step_ms_median"][k]
            ticks.append(x0)
            labels.append(f"{name}\n{n_across} across")
            x0 += 1
        x0 += 1
    ax[0].set_xticks(ticks, labels, fontsize=7, rotation=30)
    ax[0].set(ylabel="ms per time step (median)", title="linear solvers, same runs")
    ax[0].legend(loc="lower right", fontsize=8, framealpha=0.9)
    g = sorted((r for r in mesh if r["mesher"] == "gmsh"), key=lambda r: r["n_dofs"])
    for k in ("assemble", "factor", "solve"):
        ax[1].loglog([r["n_dofs"] for r in g], [r["per_iter_ms"][k] for r in g], "o-", label=k)
    ax[1].set(xlabel="free dofs", ylabel="ms per Newton iteration",
              title="superlu (default), gmsh meshes")
    ax[1].legend()
    ax[1].grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "continuum_timings.png", dpi=120)
    plt.close(fig)


# -- tables -----------------------------------------------------------------------------------
def _f(x: Any, fmt: str = ".4g") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def tables(recs: list[dict[str, Any]], ana: dict[str, Any]) -> str:
    """Markdown tables of a run (for ``benchmarks/continuum.md``)."""
    out: list[str] = []
    add = out.append
    add("| case | l [m] | dofs | v [m/s] | width [m] | dv vs longest |")
    add("|---|---|---|---|---|---|")
    for n, blk in ana.get("length", {}).items():
        rs = {f"l{r['length']:g}": r for r in recs
              if f"n{r['across']}" == n and r["group"] in ("length", "mesh")
              and r["mesher"] == "gmsh"}
        for key, row in blk.items():
            dv = next(v for k, v in row.items() if k.startswith("dv_rel"))
            add(f"| {n} across | {key[1:]} | {rs[key]['n_dofs']} | {_f(row['velocity'])} | "
                f"{_f(row['width'])} | {_f(100 * dv, '+.2f')} % |")
    add("")
    ref = ana["mesh_reference"]
    add(f"Reference ({ref['rule']}): v = {_f(ref['velocity'])} +- "
        f"{_f(ref['velocity_spread'], '.2g')} m/s, width = {_f(ref['width'])} +- "
        f"{_f(ref['width_spread'], '.2g')} m.")
    add("")
    add("| mesher | across h | dofs | steps | Newton its | cut-backs | wall [s] | v [m/s] | "
        "err v | width [m] | err w |")
    add("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in sorted((r for r in recs if r["group"] == "mesh"),
                    key=lambda r: (r["mesher"], r["across"])):
        add(f"| {r['mesher']} | {r['across']} | {r['n_dofs']} | {r['steps']} | "
            f"{r['newton_iters']} | {r['cutbacks']} | {r['wall_s']:.1f} | {_f(r['velocity'])} | "
            f"{_f(100 * r.get('velocity_rel_err', math.nan), '.1f')} % | {_f(r['width'])} | "
            f"{_f(100 * r.get('width_rel_err', math.nan), '.1f')} % |")
    add("")
    add("| series | quantity | Richardson order (3 finest) | Richardson value | "
        "fit order (all) | fit value |")
    add("|---|---|---|---|---|---|")
    series = {f"mesh {m}": ana["mesh"][m] for m in ana["mesh"]}
    if "dt" in ana:
        series["dt"] = {q: ana["dt"][q] for q in ("velocity", "width")}
    for name, blk in series.items():
        for q in ("velocity", "width"):
            r3, fit = blk[q].get("richardson3", {}), blk[q].get("fit", {})
            add(f"| {name} | {q} | {_f(r3.get('order'), '.2f')} | {_f(r3.get('value'))} | "
                f"{_f(fit.get('order'), '.2f')} | {_f(fit.get('value'))} |")
    add("")
    add("| across | dt [s] | steps | Newton its | its/step | cut-backs | wall [s] | v [m/s] | "
        "width [m] |")
    add("|---|---|---|---|---|---|---|---|---|")
    dt_rows = [r for r in recs if r["group"] in ("dt", "dt24")]
    if any(r["group"] == "dt24" for r in recs):
        dt_rows += [r for r in recs if r["case"] == "mesh/gmsh/n24"]
    for r in sorted(dt_rows, key=lambda r: (r["across"], -r["dt"])):
        add(f"| {r['across']} | {r['dt']:g} | {r['steps']} | {r['newton_iters']} | "
            f"{r['iters_per_step']:.2f} | {r['cutbacks']} | {r['wall_s']:.1f} | "
            f"{_f(r['velocity'])} | {_f(r['width'])} |")
    add("")
    add("| across | solver | dofs | repeats | wall [s] median | ms/step assemble | factor | "
        "solve | its/step |")
    add("|---|---|---|---|---|---|---|---|---|")
    for n, blk in ana["solver"].items():
        for name, b in sorted(blk["solvers"].items(), key=lambda kv: kv[1]["wall_s_median"]):
            ps = b["per_step_ms_median"]
            add(f"| {n} | {name}{' (fastest)' if name == blk['fastest'] else ''} | "
                f"{b['n_dofs']} | {b['repeats']} | {b['wall_s_median']:.2f} | "
                f"{ps['assemble']:.1f} | {ps['factor']:.1f} | {ps['solve']:.1f} | "
                f"{b['iters_per_step']:.2f} |")
    add("")
    add("| across | dofs | repeats | samm [s] | scikit-fem [s] | ratio of medians | "
        "ratios per pair | same steps/its/velocity |")
    add("|---|---|---|---|---|---|---|---|")
    for n, b in ana["baseline"].items():
        same = (b["samm"]["steps"] == b["skfem"]["steps"]
                and b["samm"]["newton_iters"] == b["skfem"]["newton_iters"])
        add(f"| {n} | {b['n_dofs']} | {b['repeats']} | {b['samm_wall_s_median']:.2f} | "
            f"{b['skfem_wall_s_median']:.2f} | {b['ratio_of_medians']:.2f} | "
            f"{', '.join(f'{x:.2f}' for x in b['ratio_per_pair'])} | "
            f"{'yes' if same else 'no'}, dv = {b['velocity_rel_diff']:.1e} |")
    add("")
    add("| stress case | status | reason | steps | Newton its | cut-backs | wall [s] | "
        "v [m/s] | width [m] | finite |")
    add("|---|---|---|---|---|---|---|---|---|---|")
    for r in (r for r in recs if r["group"] == "stress"):
        add(f"| {r['case'].split('/', 1)[1]} | {str(r.get('status'))[:60]} | "
            f"{r.get('stop_reason', '-')} | {r.get('steps', '-')} | "
            f"{r.get('newton_iters', '-')} | {r.get('cutbacks', '-')} | {r['wall_s']:.1f} | "
            f"{_f(r.get('velocity'))} | {_f(r.get('width'))} | {r.get('finite_state', '-')} |")
    add("")
    add("| front core | across | v [m/s] | max d(eps_vol)/dx [1/m] | 30-70 % width [m] | "
        "10-90 % width [m] |")
    add("|---|---|---|---|---|---|")
    for r in sorted((r for r in recs if r.get("front_core")), key=lambda r: r["case"]):
        c = r["front_core"]
        add(f"| {r['case']} | {r['across']} | {_f(r['velocity'])} | {_f(c['max_slope'])} | "
            f"{_f(c['w30_70'])} | {_f(c['w10_90'])} |")
    add("")
    add(f"Total {ana['total_wall_s']:.0f} s; commit {ana['provenance']['describe']}, "
        f"Python {ana['provenance']['python']}, numpy {ana['provenance']['numpy']}, "
        f"scipy {ana['provenance']['scipy']}, scikit-fem {ana['provenance']['skfem']}, "
        f"{ana['provenance']['cpus']} CPUs.")
    return "\n".join(out) + "\n"


# -- main -------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="reduced set to iterate on")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--scene", type=Path, default=ROOT / "scenes" / "eq5" / "strip.toml")
    ap.add_argument("--repeats", type=int, default=None, help="repeats of timed comparisons")
    ap.add_argument("--only", default="", help="comma-separated groups to run")
    ap.add_argument("--cases", default="", help="comma-separated case names to run")
    ap.add_argument("--plots", action="store_true", help="write plots also with --quick")
    ap.add_argument("--append", action="store_true",
                    help="keep the records already in --out (cases run again are replaced)")
    ap.add_argument("--replot", action="store_true",
                    help="no runs: analyse and plot the records already in --out")
    ap.add_argument("--log-level", default="WARNING")
    args = ap.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s: %(message)s")
    logger.setLevel(logging.INFO)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "continuum_quick" if args.quick else "continuum"
    repeats = args.repeats or (1 if args.quick else 3)
    only = {g for g in args.only.split(",") if g}
    picked = {c for c in args.cases.split(",") if c}
    prov = provenance()
    recs: list[dict[str, Any]] = []
    t_all = time.perf_counter()
    if args.replot:
        recs = json.loads((args.out / f"{stem}.json").read_text())
        prev_path = args.out / f"{stem}_analysis.json"
        prev = json.loads(prev_path.read_text()) if prev_path.is_file() else {}
        ana = analyse(recs)
        ana["total_wall_s"] = prev.get("total_wall_s", sum(r["wall_s"] for r in recs))
        ana["provenance"] = prev.get("provenance", prov)
        (args.out / f"{stem}_analysis.json").write_text(json.dumps(ana, indent=1, default=float))
        plots(recs, ana, args.out)
        (args.out / f"{stem}_tables.md").write_text(tables(recs, ana))
        return 0
    kept: list[dict[str, Any]] = []
    if args.append and (args.out / f"{stem}.json").is_file():
        kept = json.loads((args.out / f"{stem}.json").read_text())
    for group, case, meta, fn in cases(args.quick, args.scene, repeats):
        if (only and group not in only) or (picked and case not in picked):
            continue
        kept = [r for r in kept if r["case"] != case]
        res = fn()
        rec = {"case": case, "group": group, "dt": 1e-3, "linear_solver": "superlu",
               "beta": 200.0, "mu": 1e6, **meta, **res, **prov}
        recs.append(rec)
        recs_all = kept + recs
        logger.info("%-34s %-10s %6s dofs %7.2f s %4s steps %5s its v = %s w = %s",
                    case, str(rec.get("status"))[:10], rec.get("n_dofs"), rec["wall_s"],
                    rec.get("steps"), rec.get("newton_iters"), f"{rec.get('velocity', 0):.4g}",
                    f"{rec.get('width', 0):.4g}")
        (args.out / f"{stem}.json").write_text(json.dumps(recs_all, indent=1, default=float))
    recs = kept + recs
    ana = analyse(recs)
    ana["total_wall_s"] = time.perf_counter() - t_all
    prev_path = args.out / f"{stem}_analysis.json"
    if kept and prev_path.is_file():  # --append: the earlier invocation's time counts too
        ana["total_wall_s"] += json.loads(prev_path.read_text()).get("total_wall_s", 0.0)
    ana["provenance"] = prov
    (args.out / f"{stem}.json").write_text(json.dumps(recs, indent=1, default=float))
    (args.out / f"{stem}_analysis.json").write_text(json.dumps(ana, indent=1, default=float))
    (args.out / f"{stem}_tables.md").write_text(tables(recs, ana))
    if not args.quick or args.plots:
        plots(recs, ana, args.out)
    logger.info("done in %.1f s; wrote %s", ana["total_wall_s"], args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
