"""The regularised continuum (``[model] length``): strip speed/width against the mesh, cost.

Writes ``benchmarks/results/length_<tag>.json``. Runs: ``--part strip`` (the paper's strip,
shortened to 1 m x 0.3 m, ell = 0.027 m, crossed meshes ``--h``), ``--part cost`` (seconds
per Newton iteration with length = ell and length = 0 on the same mesh, in the same run).

    PYTHONPATH=$PWD python benchmarks/bench_length.py --part cost --h 0.027 0.0135
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from continuum.scene import scene_from_dict
from continuum.simulate import simulate

PAPER = [585000.0, -3677630.0, 6041910.0]
OUT = Path(__file__).parent / "results"


def strip(h: float, length: float, *, mu: float = 1.0e6, mesher: str = "crossed",
          t_end: float = 0.1, size: tuple[float, float] = (1.0, 0.3)) -> dict[str, Any]:
    """The strip scene table (impact: the first width of the strip closed)."""
    return {
        "schema": 1, "name": "length-strip",
        "geometry": {"kind": "rectangle", "length": size[0], "width": size[1], "mesh_size": h,
                     "mesher": mesher},
        "designs": {"paper": {"quartic": PAPER}},
        "material": {"design": "paper", "mu": mu, "beta": 200.0},
        "impact": {"x_max": size[1]},
        "time": {"dt": 1.0e-3, "t_end": t_end},
        "stop": {"front_reached": "end", "front_stalled": 60},
        "output": {"xt": False},
        "model": {"length": length},
    }


def run(table: dict[str, Any]) -> dict[str, Any]:
    """One simulation's numbers."""
    t0 = time.perf_counter()
    r = simulate(scene_from_dict(table), progress=False)
    wall = time.perf_counter() - t0
    its = max(r.newton_iterations, 1)
    return {"h": table["geometry"]["mesh_size"], "length": table["model"]["length"],
            "mesher": table["geometry"]["mesher"], "mu": table["material"]["mu"],
            "status": r.status, "velocity": r.velocity, "width": r.width, "steps": r.steps,
            "newton_iterations": r.newton_iterations, "wall_s": wall,
            "s_per_iteration": wall / its, "timings": r.timings, "n_dofs": r.info["n_dofs"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--part", choices=["strip", "cost", "mu05", "ell"], required=True)
    ap.add_argument("--h", type=float, nargs="+", default=[0.027, 0.0135])
    ap.add_argument("--ell", type=float, default=0.027)
    ap.add_argument("--t-end", type=float, default=0.1)
    args = ap.parse_args()
    rows = []
    for h in args.h:
        if args.part == "strip":
            rows.append(run(strip(h, args.ell, t_end=args.t_end)))
        elif args.part == "cost":
            rows.append(run(strip(h, args.ell, t_end=args.t_end)))
            rows.append(run(strip(h, 0.0, t_end=args.t_end)))
        elif args.part == "mu05":
            for mesher in ("crossed", "gmsh"):
                rows.append(run(strip(h, args.ell, mu=5.0e5, mesher=mesher, t_end=args.t_end)))
        else:  # v against ell / h at fixed h
            for ratio in (0.25, 0.5, 1.0, 2.0):
                rows.append(run(strip(h, ratio * h, t_end=args.t_end)))
        print(json.dumps(rows[-1]))
    OUT.mkdir(exist_ok=True)
    (OUT / f"length_{args.part}.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
