"""Linear solvers of the continuum: SuperLU against the kept-pattern LDL^T (the default).

Parts (each writes ``benchmarks/results/linsolve_<part>.json``):

``tangents``  per factorisation, on real Newton tangents of the 1 m x 0.3 m strip (full
              and modified, after 3 steps), length = 0 and 0.027 m at h = ell and ell/2:
              SuperLU (MMD_AT_PLUS_A, symmetric mode) against qdldl (first call: ordering,
              analysis and factor; then the numeric refactor on the kept pattern), medians
              of ``--repeats``, fill, and the difference of the solutions.
``runs``      per Newton iteration and per factorisation, whole strip runs (``--t-end``):
              every (h, length, solver) once per repeat, the repeats interleaved, medians
              and the ratios length / no length, SuperLU / default, all from this run.
``scene``     ``scenes/length/strip.toml`` (3 m strip, h = 0.025 m, ell = 0.027 m), whole run,
              SuperLU against the default, no output files.

    PYTHONPATH=$PWD python benchmarks/bench_linsolve.py --part tangents
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).parent))
from bench_length import SCENES, strip

from continuum.linsolve import LDLSolve, SuperLU
from continuum.mesh import build_mesh, element_properties, select
from continuum.scene import load_scene, scene_from_dict
from continuum.simulate import initial_displacement, simulate
from continuum.solve import NewtonRecord, Stepper

OUT = Path(__file__).parent / "results"
ELL = 0.027
SOLVERS = ("superlu", "auto")
KEYS = ("wall_s", "cpu_s", "ms_per_iteration", "cpu_ms_per_iteration",
        "factor_ms_per_factorisation")


def _median_time(f: Any, repeats: int) -> tuple[float, Any]:
    """Median CPU time of ``f()`` and its last result.

    CPU time of this (single-threaded) process: steadier than wall time on a shared machine.
    """
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.process_time()
        out = f()
        ts.append(time.process_time() - t0)
    return statistics.median(ts), out


def _tangents(h: float, length: float) -> list[tuple[Any, np.ndarray, str]]:
    sc = scene_from_dict(strip(h, length))
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    closed = np.zeros(mesh.n_elems, dtype=bool)
    for box in sc.impact:  # the impact starts closed, the rest in the open well
        closed |= select(box, mesh.centroids)
    target = np.where(closed, 0.0, props.eps_open)
    st = Stepper(mesh, props, 0.0, initial_displacement(mesh, target), sc.solver.options())
    for _ in range(3):
        st.step(1e-3)
    systems = [(st.newton_system(1e-3, modified=m), m) for m in (False, True)]
    return [(k, -r, "modified" if m else "full") for (k, r), m in systems]


def part_tangents(repeats: int) -> list[dict[str, Any]]:
    """Per factorisation: SuperLU against qdldl on the kept pattern."""
    rows = []
    kw = SuperLU().kw
    for h in (ELL, ELL / 2):
        for length in (0.0, ELL):
            for k, b, kind in _tangents(h, length):
                t_lu, lu = _median_time(lambda k=k: spla.splu(k.tocsc(), **kw), repeats)
                t_lus, x_lu = _median_time(lambda lu=lu, b=b: lu.solve(b), repeats)
                ldl = LDLSolve()
                rec = NewtonRecord()
                t_first, _ = _median_time(lambda k=k: LDLSolve().ldl(k), repeats)
                ldl.ldl(k)
                t_num, _ = _median_time(lambda k=k, ldl=ldl: ldl.ldl(k), repeats)
                t_ls, x = _median_time(lambda b=b, ldl=ldl: ldl.ldl._solver.solve(b), repeats)
                x_checked = ldl(k, b, rec)
                L = ldl.ldl._solver.factors()[0]
                bn = float(np.linalg.norm(b))
                rows.append({
                    "h": h, "length": length, "tangent": kind, "n": k.shape[0], "nnz": k.nnz,
                    "superlu_factor_ms": 1e3 * t_lu, "superlu_solve_ms": 1e3 * t_lus,
                    "superlu_fill_LU": int(lu.L.nnz + lu.U.nnz),
                    "ldl_first_ms": 1e3 * t_first, "ldl_refactor_ms": 1e3 * t_num,
                    "ldl_solve_ms": 1e3 * t_ls, "ldl_fill_L": int(L.nnz + k.shape[0]),
                    "ldl_fallbacks": ldl.ldl.n_fallback,
                    "rel_diff": float(np.linalg.norm(x_checked - x_lu) / np.linalg.norm(x_lu)),
                    "resid_ldl": float(np.linalg.norm(k @ x - b) / bn),
                    "resid_superlu": float(np.linalg.norm(k @ x_lu - b) / bn),
                    "refactor_speedup": t_lu / t_num,
                })
                print(json.dumps(rows[-1]), flush=True)
    return rows


def _run(table: dict[str, Any]) -> dict[str, Any]:
    t0, c0 = time.perf_counter(), time.process_time()
    r = simulate(scene_from_dict(table), progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    its, nf = max(r.newton_iterations, 1), max(r.solver_stats.get("factorisations", 0), 1)
    return {"status": r.status, "velocity": r.velocity, "width": r.width, "steps": r.steps,
            "newton_iterations": r.newton_iterations,
            "factorisations": r.solver_stats.get("factorisations"), "wall_s": wall,
            "cpu_s": cpu, "ms_per_iteration": 1e3 * wall / its,
            "cpu_ms_per_iteration": 1e3 * cpu / its,
            "factor_ms_per_factorisation": 1e3 * r.timings["factor"] / nf,
            "timings": r.timings, "n_dofs": r.info["n_dofs"]}


def _summary(rows: list[dict[str, Any]], hs: list[float]) -> dict[str, Any]:
    def med(key: str, **sel: Any) -> float:
        v = [r[key] for r in rows if all(r[k] == x for k, x in sel.items())]
        return float(statistics.median(v))

    out: dict[str, Any] = {}
    for h in hs:
        s: dict[str, Any] = {}
        for solver in SOLVERS:
            for length in (ELL, 0.0):
                tag = f"{solver}/length={length:g}"
                s[tag] = {k: med(k, h=h, solver=solver, length=length) for k in KEYS}
            for key in ("ms_per_iteration", "cpu_ms_per_iteration"):
                s[f"{solver}: {key} ratio length / no length"] = (
                    s[f"{solver}/length={ELL:g}"][key] / s[f"{solver}/length=0"][key])
            s[f"{solver}: per-factorisation ratio length / no length"] = (
                s[f"{solver}/length={ELL:g}"]["factor_ms_per_factorisation"]
                / s[f"{solver}/length=0"]["factor_ms_per_factorisation"])
        for length in (ELL, 0.0):
            a, b = s[f"superlu/length={length:g}"], s[f"auto/length={length:g}"]
            s[f"speedup superlu / auto, length={length:g}"] = {
                k: a[k] / b[k] for k in KEYS}
        out[f"h={h:g}"] = s
    return out


def part_runs(repeats: int, t_end: float, hs: list[float]) -> dict[str, Any]:
    """Whole strip runs, every combination once per repeat (interleaved)."""
    rows: list[dict[str, Any]] = []
    path = OUT / "linsolve_runs.json"
    for rep in range(repeats):
        for h in hs:
            for solver in SOLVERS:
                for length in (ELL, 0.0):
                    t = strip(h, length, t_end=t_end)
                    t["solver"] = {"linear_solver": solver}
                    row = {"rep": rep, "h": h, "length": length, "solver": solver,
                           "t_end": t_end, **_run(t)}
                    rows.append(row)
                    print(json.dumps({k: v for k, v in row.items() if k != "timings"}),
                          flush=True)
                    path.write_text(json.dumps({"rows": rows}, indent=1))
    res = {"rows": rows, "summary": _summary(rows, hs)}
    path.write_text(json.dumps(res, indent=1))
    return res


def part_scene(repeats: int) -> dict[str, Any]:
    """``scenes/length/strip.toml`` whole run, SuperLU against the default."""
    base = load_scene(SCENES / "strip.toml")
    rows = []
    for rep in range(repeats):
        for solver in SOLVERS:
            sc = dc.replace(base, solver=dc.replace(base.solver, linear_solver=solver))
            t0, c0 = time.perf_counter(), time.process_time()
            r = simulate(sc, progress=False)
            rows.append({"rep": rep, "solver": solver, "wall_s": time.perf_counter() - t0,
                         "cpu_s": time.process_time() - c0,
                         "status": r.status, "velocity": r.velocity, "width": r.width,
                         "newton_iterations": r.newton_iterations,
                         "factorisations": r.solver_stats.get("factorisations"),
                         "timings": r.timings, "n_dofs": r.info["n_dofs"]})
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "timings"}), flush=True)
    res: dict[str, Any] = {"rows": rows}
    for key in ("wall_s", "cpu_s"):
        med = {s: statistics.median(r[key] for r in rows if r["solver"] == s) for s in SOLVERS}
        res[f"median_{key}"] = med
        res[f"speedup_{key}"] = med["superlu"] / med["auto"]
    (OUT / "linsolve_scene_strip.json").write_text(json.dumps(res, indent=1))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--part", choices=["tangents", "runs", "scene"], required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--t-end", type=float, default=0.03)
    ap.add_argument("--h", type=float, nargs="+", default=[ELL, ELL / 2])
    args = ap.parse_args()
    OUT.mkdir(exist_ok=True)
    if args.part == "tangents":
        rows = part_tangents(max(args.repeats, 5))
        (OUT / "linsolve_tangents.json").write_text(json.dumps(rows, indent=1))
    elif args.part == "runs":
        print(json.dumps(part_runs(args.repeats, args.t_end, args.h)["summary"], indent=1))
    else:
        print(json.dumps({k: v for k, v in part_scene(args.repeats).items() if k != "rows"}))


if __name__ == "__main__":
    main()
