r"""BDF2 against backward Euler on the Fig. 3A strip (the lattice of cells), same run.

The shipped ``scenes/strip.toml`` (3 m x 0.3 m, 2886 cells, the paper's quartic, beta
200 Pa s, mu 1 MPa) under error control at ``[solver] accuracy`` 0.05 / 0.03 / 0.02 / 0.01 with
``integrator = "backward_euler"`` (the default, the baseline) and ``"bdf2"``: steps,
Newton factorisations, CPU seconds, front speed, and its error against the ``dt -> 0``
speed. The reference is backward Euler at fixed ``dt = 1.25e-4`` and ``6.25e-5`` s,
extrapolated at first order (Richardson); BDF2 at the same fixed steps, extrapolated at
second order, cross-checks it. Cases run one at a time, the reference first.

::

    python benchmarks/bench_integrator.py --out benchmarks/results/integrator.json
    python benchmarks/bench_integrator.py --reference benchmarks/results/integrator.json \
        --integrators bdf2 --out /tmp/bdf2.json      # reuse a reference, BDF2 rows only
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import scipy

from continuum.scene import Scene, load_scene
from continuum.simulate import simulate
from core.provenance import git_describe

SCENES = Path(__file__).resolve().parents[1] / "scenes"
REF_DTS = (1.25e-4, 6.25e-5)  # [s] fixed steps of the reference, halved
ACCURACIES = (0.05, 0.03, 0.02, 0.01)


def _scene(integrator: str, accuracy: float | None, dt: float = 1e-3) -> Scene:
    s = load_scene(SCENES / "strip.toml")
    return dc.replace(s, time=dc.replace(s.time, dt=dt, max_steps=10**6),
                      output=dc.replace(s.output, vtu=False, every=0, snapshots=()),
                      solver=dc.replace(s.solver, integrator=integrator, accuracy=accuracy))


def _run(integrator: str, accuracy: float | None, dt: float = 1e-3) -> dict[str, Any]:
    load = os.getloadavg()[0]
    c0 = time.process_time()
    r = simulate(_scene(integrator, accuracy, dt), None, progress=False)
    cpu = time.process_time() - c0
    st = r.solver.to_dict()
    tc = st.get("time_control") or {}
    tm = r.solver.timings()
    released = float(r.stored_energy[0] - r.stored_energy[-1])
    rec = {"case": f"{integrator}/{'dt' if accuracy is None else 'acc'}="
                   f"{dt if accuracy is None else accuracy:g}",
           "integrator": integrator, "accuracy": accuracy, "dt": dt, "cells": r.mesh.n_elems,
           "n_dofs": r.info["n_dofs"], "steps": r.steps, "cpu_s": cpu, "wall_s": r.wall_s,
           "per_step_ms": 1e3 * cpu / max(1, r.steps),
           "newton_iters": r.newton_iterations, "factorisations": st["factorisations"],
           "steps_cut": st["steps_cut"], "rejected": tc.get("rejected"),
           "tolerance": tc.get("tolerance"), "error_median": tc.get("error_median"),
           "velocity": r.velocity, "status": str(r.status),
           "energy_released": released,
           "energy_imbalance": (released - float(r.dissipated[-1])) / released,
           "time_error_estimate": (r.velocity_error_estimate or {}).get("time"),
           "timings_s": tm, "load_before": load}
    print(json.dumps(rec), flush=True)
    return rec


def _reference(integrator: str, order: int) -> tuple[float, list[dict[str, Any]]]:
    rows = [_run(integrator, None, dt) for dt in REF_DTS]
    v1, v2 = rows[0]["velocity"], rows[1]["velocity"]
    return v2 + (v2 - v1) / (2**order - 1), rows


def main(argv: list[str] | None = None) -> int:
    """Run the reference and the controlled cases; write one JSON file."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--reference", type=Path, help="reuse the reference of an earlier run")
    ap.add_argument("--integrators", nargs="+", default=["backward_euler", "bdf2"])
    ap.add_argument("--accuracies", nargs="*", type=float, default=list(ACCURACIES))
    args = ap.parse_args(argv)
    if args.reference is not None:
        old = json.loads(args.reference.read_text())
        ref, ref_rows = old["reference"], old["reference_runs"]
    else:
        v_be, rows_be = _reference("backward_euler", 1)
        v_b2, rows_b2 = _reference("bdf2", 2)
        ref = {"velocity": v_be, "bdf2_extrapolated": v_b2,
               "difference": (v_b2 - v_be) / v_be, "dts": list(REF_DTS)}
        ref_rows = rows_be + rows_b2
    v_ref = ref["velocity"]
    rows = []
    for acc in args.accuracies:
        for integrator in args.integrators:
            row = _run(integrator, acc)
            row["error"] = (row["velocity"] - v_ref) / v_ref
            rows.append(row)
    for row in ref_rows:
        row["error"] = (row["velocity"] - v_ref) / v_ref
    ratios = []
    for acc in args.accuracies:
        pair = {r["integrator"]: r for r in rows if r["accuracy"] == acc}
        if {"backward_euler", "bdf2"} <= pair.keys():
            be, b2 = pair["backward_euler"], pair["bdf2"]
            ratios.append({"accuracy": acc, "steps": be["steps"] / b2["steps"],
                           "cpu": be["cpu_s"] / b2["cpu_s"],
                           "error_be": be["error"], "error_bdf2": b2["error"]})
    out = {"reference": ref, "reference_runs": ref_rows, "runs": rows, "ratios_be_over_bdf2":
           ratios, "commit": git_describe(), "python": platform.python_version(),
           "numpy": np.__version__, "scipy": scipy.__version__,
           "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    for r in ratios:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
