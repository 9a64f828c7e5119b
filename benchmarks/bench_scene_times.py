"""Run time of every shipped scene as ``samm simulate`` runs it (its default accuracy).

The target of the adaptivity work: every shipped structure in under 2 minutes on 2 cores.
Each scene is run ``--repeat`` times (no output files, no progress bar); the record holds
the median and the spread of wall and CPU seconds, the machine's load average before each
run (the machines here are shared: a run at load 3 takes 2-3 times a run at load 0), the
steps, Newton iterations, status and the largest mesh. ::

    python benchmarks/bench_scene_times.py --out benchmarks/results/scene_times.json

About 4 minutes per repeat on a free 2-core machine; ``--only strip`` runs one scene;
``strip@0.02`` is the strip at ``accuracy = 0.02`` (the 2 % target).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from continuum.scene import load_scene
from continuum.simulate import simulate
from core.provenance import git_describe

SCENES = Path(__file__).resolve().parents[1] / "scenes"
NAMES = ("strip", "bending", "accelerating", "or_gate", "timed_comb", "serpentine",
         "strip@0.02")  # the last: the strip's 2 % target (<= 60 s on 2 cores)
TARGET_S = 120.0


def _one(name: str) -> dict[str, Any]:
    """One run of ``name`` (``strip@0.02``: the strip at ``[solver] accuracy = 0.02``)."""
    base, _, acc = name.partition("@")
    scene = load_scene(SCENES / f"{base}.toml")
    if acc:
        scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver,
                                                                      accuracy=float(acc)))
    load = os.getloadavg()[0]
    w0, c0 = time.perf_counter(), time.process_time()
    r = simulate(scene, None, progress=False)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    adapt = r.solver_stats.get("adapt") or r.info.get("adapt") or {}
    return {"wall_s": wall, "cpu_s": cpu, "load_before": load, "status": r.status,
            "steps": r.steps, "newton_iterations": r.newton_iterations,
            "n_dofs": r.info.get("n_dofs"), "n_elems_max": adapt.get("n_elems_max"),
            "adaptive": bool(scene.solver.adapt_mesh), "accuracy": scene.solver.accuracy,
            "velocity": r.velocity, "velocity_error_estimate": r.velocity_error_estimate}


def main(argv: list[str] | None = None) -> int:
    """Time the scenes; write one record per scene to ``--out``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/scene_times.json"))
    ap.add_argument("--only", choices=NAMES, action="append")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat: must be >= 1, got {args.repeat}")
    meta = {"commit": git_describe(), "python": platform.python_version(),
            "numpy": np.__version__, "cpus": os.cpu_count(), "target_s": TARGET_S}
    rows = []
    for name in args.only or NAMES:
        runs = [_one(name) for _ in range(args.repeat)]
        wall = [r["wall_s"] for r in runs]
        cpu = [r["cpu_s"] for r in runs]
        row = {"scene": name, **meta, "runs": runs,
               "wall_median_s": statistics.median(wall), "wall_min_s": min(wall),
               "wall_max_s": max(wall), "cpu_median_s": statistics.median(cpu),
               "under_target": statistics.median(wall) < TARGET_S}
        rows.append(row)
        print(f"{name:13s} wall {row['wall_median_s']:7.1f} s (min {min(wall):.1f}, max "
              f"{max(wall):.1f}), cpu {row['cpu_median_s']:7.1f} s, load "
              f"{[round(r['load_before'], 1) for r in runs]}, {runs[0]['status']}", flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))  # after each scene
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
