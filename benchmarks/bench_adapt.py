"""Uniform fixed-dt against front-following space-time adaptivity on the regularised strip.

The strip of ``docs/continuum_length.md`` (1 m x 0.3 m, the paper quartic, mu = 1 MPa,
beta = 200 Pa s, ell = 0.027 m), impact x <= 0.15 m, run until the front has travelled
to ``T_END``. Each configuration runs in one process, one after the other, on one thread;
the JSON keeps wall times, steps, element counts, the velocity and the time controller's
estimates. Usage::

    PYTHONPATH=. python benchmarks/bench_adapt.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from continuum.scene import scene_from_dict
from continuum.simulate import simulate

ELL = 0.027
T_END = 0.02


def _scene(h: float, dt: float, solver: dict) -> dict:
    return {"schema": 1, "name": "strip-adapt",
            "geometry": {"kind": "rectangle", "length": 1.0, "width": 0.3, "mesh_size": h},
            "designs": {"paper": {"quartic": [585000.0, -3677630.0, 6041910.0]}},
            "material": {"design": "paper", "mu": 1.0e6, "beta": 200.0},
            "impact": {"x_max": 0.15}, "time": {"dt": dt, "t_end": T_END},
            "stop": {"front_reached": "end"}, "model": {"length": ELL},
            "output": {"xt": False}, "solver": solver}


CONFIGS = {
    "uniform h=ell dt=2e-4": (ELL, 2e-4, {}),
    "adaptive h_front=ell h_max=0.1 accuracy=0.05": (
        0.1, 1e-3, {"accuracy": 0.05, "adapt_mesh": True, "front_size": ELL}),
    "adaptive h_front=ell/2 h_max=0.1 accuracy=0.02": (
        0.1, 1e-3, {"accuracy": 0.02, "adapt_mesh": True, "front_size": ELL / 2}),
}
QUICK = {
    "uniform h=ell dt=2e-4": (ELL, 2e-4, {}),
    "adaptive h_front=ell h_max=0.1 accuracy=0.05": (
        0.1, 1e-3, {"accuracy": 0.05, "adapt_mesh": True, "front_size": ELL}),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="benchmarks/results/adapt.json")
    args = ap.parse_args()
    rows = []
    for name, (h, dt, solver) in (QUICK if args.quick else CONFIGS).items():
        t0 = time.perf_counter()
        res = simulate(scene_from_dict(_scene(h, dt, solver)), progress=False)
        wall = time.perf_counter() - t0
        ad = res.solver_stats.get("adapt", {})
        rows.append({"config": name, "wall_s": wall, "status": res.status,
                     "velocity": res.velocity, "steps": res.steps,
                     "newton_iterations": res.newton_iterations,
                     "n_elems": res.info["n_elems"],
                     "n_elems_max": ad.get("n_elems_max", res.info["n_elems"]),
                     "remeshes": ad.get("remeshes", 0),
                     "energy_change_rel_max": ad.get("energy_change_rel_max"),
                     "time_control": res.solver_stats.get("time_control"),
                     "velocity_error_estimate": res.velocity_error_estimate,
                     "transfers": ad.get("transfers")})
        print(json.dumps(rows[-1]), flush=True)
    Path(args.out).write_text(json.dumps({"t_end": T_END, "ell": ELL, "runs": rows}, indent=1))


if __name__ == "__main__":
    main()
