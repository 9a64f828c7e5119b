"""The stored-energy change of each remesh in an adaptive scene with defects, by term.

``scenes/length/or_gate.toml`` on an adaptive gmsh mesh (``bench_adapt_lines.adaptive_table``):
its defect (stiff bars along the crotch polyline) is embedded in every mesh and its bars
rebuilt on each new mesh. Each remesh's change is split into the bars' energy and the
rest (``W`` and the length term), with where the front was. One run per call, one
thread; appends to ``results/adapt_defects.json`` with the ``git describe`` of the code.

Usage::

    PYTHONPATH=. python benchmarks/bench_adapt_defects.py --accuracy 0.05 --mesh-size 0.05
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from bench_adapt_lines import adaptive_table, headline

import continuum.mesh_state as mesh_state_module
import continuum.simulate as simulate_module
from continuum.scene import scene_from_dict
from core.provenance import git_describe

OUT = Path(__file__).parent / "results" / "adapt_defects.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--accuracy", type=float, default=0.05)
    ap.add_argument("--mesh-size", type=float, default=0.05)
    a = ap.parse_args()
    rows: list[dict[str, float]] = []
    real = mesh_state_module.adapt_mesh

    def spy(adapter, t, front_xy, stepper, x_hist):  # type: ignore[no-untyped-def]
        e0, b0 = stepper.stored_energy(), stepper.bar_energy
        out = real(adapter, t, front_xy, stepper, x_hist)
        e1, b1 = out[2].stored_energy(), out[2].bar_energy
        rows.append({"t": t, "x_front_min": float(front_xy[0].min()),
                     "x_front_max": float(front_xy[0].max()), "energy_before": e0,
                     "change": e1 - e0, "bars_change": b1 - b0, "bars_after": b1})
        return out

    mesh_state_module.adapt_mesh = spy
    table = adaptive_table("or_gate", a.accuracy, a.mesh_size)
    c0 = time.process_time()
    res = simulate_module.simulate(scene_from_dict(table), progress=False)
    cpu = time.process_time() - c0
    ch = np.array([r["change"] for r in rows])
    rel = ch / np.array([r["energy_before"] for r in rows])
    bars = np.array([r["bars_change"] for r in rows])
    row = {"scene": "or_gate", "code": git_describe(), "accuracy": a.accuracy,
           "mesh_size": a.mesh_size, "status": res.status, "stop_reason": res.stop_reason,
           "t_final": float(res.times[-1]), "steps": res.steps, "cpu_s": cpu,
           "bars": res.info.get("bars"), "remeshes": len(rows),
           "change_max": float(ch.max()), "change_min": float(ch.min()),
           "change_rel_max": float(np.abs(rel).max()),
           "bars_change_max": float(np.abs(bars).max()),
           "rest_change_max": float(np.abs(ch - bars).max()),
           **headline("or_gate", res), "transfers": rows}
    print(json.dumps({k: v for k, v in row.items() if k != "transfers"}, indent=1))
    old = json.loads(OUT.read_text()) if OUT.exists() else []
    old.append(row)
    OUT.write_text(json.dumps(old, indent=1))


if __name__ == "__main__":
    main()
