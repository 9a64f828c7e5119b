"""Cell FEA stress tests: extreme dimensions, steps and materials end cleanly or say why.

Each case builds the default cell with one change, meshes it coarsely (P2, h_hinge = 1.0,
h_max = 0.12) and runs ``solve_cell`` forward to 0.34 and back to 0.15, in a child
process with a wall-clock limit (a case still running then is a "hang"). A case passes
when it ends in one of:

- ``rejected``: ``CellGeometry`` / ``build_cell_mesh`` / ``solve_cell`` raised a
  ``ValueError`` naming the parameter, before any solve;
- ``completed``: the curve is finite everywhere (the envelope features are recorded);
- ``failed``: ``CellSolveError`` naming step, eps and residual, with the converged part
  of the curve kept (finite).

It fails on NaN in a returned curve, any other exception (a bare traceback from deep
inside gmsh or scipy) or a hang. Run::

    python benchmarks/stress_cell.py --out benchmarks/results/stress_cell.json

Not part of the test suite (about 2 min on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np

L = 0.027
LIMIT_S = 900.0

#: name -> (geometry changes [fractions of L], material, SolverOptions changes)
CASES: dict[str, tuple[dict, str, dict]] = {
    "default, latex": ({}, "latex", {}),
    "very thin hinges c = 0.003 L": ({"c": 0.003}, "latex", {}),
    "thick hinges c = 0.025 L": ({"c": 0.025}, "latex", {}),
    "too thick c = 0.05 L": ({"c": 0.05}, "latex", {}),
    "a near 0 (0.02 L)": ({"a": 0.02}, "latex", {}),
    "a near L (0.98 L)": ({"a": 0.98}, "latex", {}),
    "a = 0.30 L (smallest valid)": ({"a": 0.30}, "latex", {}),
    "a = 0.70 L (largest valid)": ({"a": 0.70}, "latex", {}),
    "large steps (d_eps 0.05)": ({}, "latex", {"d_eps0": 0.05, "d_eps_max": 0.05}),
    "stiff: acetal": ({}, "acetal-elastic", {}),
    "acetal, large steps": ({}, "acetal-elastic", {"d_eps0": 0.05, "d_eps_max": 0.05}),
    "SuperLU instead of qdldl": ({}, "latex", {"linear_solver": "superlu"}),
}


def _run(name: str, q: mp.Queue) -> None:
    from cellfea.geom.geometry import CellGeometry
    from cellfea.geom.meshing import build_cell_mesh
    from cellfea.materials.material import Material
    from cellfea.solver.solve import CellSolveError, SolverOptions, solve_cell
    from fitting.features import curve_features

    geo, mat, opts = CASES[name]
    rec: dict = {"case": name}
    t0 = time.perf_counter()
    try:
        g = replace(CellGeometry.default(), **{k: v * L for k, v in geo.items()})
        mesh = build_cell_mesh(g, h_hinge=1.0, h_max=0.12)
        rec["n_elems"] = int(mesh.t.shape[1])
        options = SolverOptions(**opts)
    except ValueError as exc:
        rec.update(status="rejected", message=str(exc), wall_s=time.perf_counter() - t0)
        q.put(rec)
        return
    try:
        curve = solve_cell(
            mesh,
            Material.preset(mat),
            0.34,
            options=options,
            backward=True,
            eps_min_backward=0.15,
        )
        rec["status"] = "completed"
    except CellSolveError as exc:
        curve = exc.curve
        rec.update(status="failed", message=str(exc))
    except Exception as exc:  # a stress test records, it does not crash
        rec.update(status="error", message=repr(exc), traceback=traceback.format_exc())
        curve = None
    rec["wall_s"] = time.perf_counter() - t0
    if curve is not None:
        rec["n_points"] = int(curve.n)
        rec["finite"] = bool(np.all(np.isfinite(curve.W)) and np.all(np.isfinite(curve.P)))
        rec["eps_reached"] = float(curve.eps_vol[curve.branch == 0].max())
        rec["max_penetration_over_kerf"] = float(np.max(curve.penetration) / g.kerf)
        try:
            f = curve_features(curve)
            rec["bistable"] = bool(f.bistable)
            if f.bistable:
                rec.update(eps_b=f.eps_b, W_b=f.W_b, eps_s=f.eps_s, W_s=f.W_s, barrier=f.barrier)
        except ValueError as exc:
            rec["features"] = str(exc)
    q.put(rec)


def run_case(name: str, limit_s: float = LIMIT_S) -> dict:
    """One case in a child process; a case past ``limit_s`` is recorded as a hang."""
    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()
    p = ctx.Process(target=_run, args=(name, q))
    t0 = time.perf_counter()
    p.start()
    p.join(limit_s)
    if p.is_alive():
        p.terminate()
        p.join()
        return {"case": name, "status": "hang", "wall_s": time.perf_counter() - t0}
    try:
        return q.get(timeout=5)
    except Exception:  # the child died without a record (segfault, killed)
        return {"case": name, "status": "crashed", "exitcode": p.exitcode}


def passed(rec: dict) -> bool:
    """The stress criterion: a clean rejection, a finite curve, or a clean failure."""
    if rec["status"] == "rejected":
        return True
    if rec["status"] in ("completed", "failed"):
        return bool(rec.get("finite"))
    return False


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/stress_cell.json"))
    ap.add_argument("--only", nargs="*", default=None, help="case names to run")
    args = ap.parse_args(argv)
    names = args.only or list(CASES)
    recs = []
    for name in names:
        rec = run_case(name)
        rec["passed"] = passed(rec)
        recs.append(rec)
        print(json.dumps({k: v for k, v in rec.items() if k != "traceback"}), flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(recs, indent=2))
    bad = [r["case"] for r in recs if not r["passed"]]
    print(
        f"{len(recs) - len(bad)} of {len(recs)} cases end cleanly"
        + (f"; not: {bad}" if bad else "")
    )
    return 0 if not bad else 1


if __name__ == "__main__":
    raise SystemExit(main())
