"""Adaptive runs of the layered scenes on meshes that conform to their design lines.

``scenes/bending.toml``, ``scenes/serpentine.toml`` and ``scenes/or_gate.toml`` with
``mesher = "gmsh"``, a coarse ``mesh_size`` away from the front and ``[solver] accuracy``,
``adapt_mesh = true``: the layer, section, smoothing and region boundaries and the defect
polyline are embedded in every mesh (``continuum.mesh.design_lines``). One run per call,
in this process, one thread; CPU seconds from ``time.process_time``. Headline of each
scene: the steady bend (bending, ``continuum.studies.steady_bend``), the lateral
deflection's sign changes and amplitude (serpentine), the switched monitors (OR gate,
case A of ``[impact]``). Appends to ``results/adapt_lines.json``. ``--uniform``: the
scene's own (crossed) mesher at ``--mesh-size`` with error-controlled dt only (no
remeshing), appended to ``results/time_control_uniform.json``.

Usage::

    PYTHONPATH=. python benchmarks/bench_adapt_lines.py --scene bending --accuracy 0.05 \
        --mesh-size 0.075
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path
from typing import Any

from continuum.scene import scene_from_dict
from continuum.simulate import simulate
from continuum.studies import steady_bend

ROOT = Path(__file__).parent.parent
OUT = Path(__file__).parent / "results" / "adapt_lines.json"
OUT_UNIFORM = Path(__file__).parent / "results" / "time_control_uniform.json"


def adaptive_table(scene: str, accuracy: float, mesh_size: float,
                   front_size: float | None = None, uniform: bool = False) -> dict[str, Any]:
    """The shipped scene's table on an adaptive gmsh mesh (``front_size``: else from accuracy).

    ``uniform``: the scene's own mesher, error-controlled dt only.
    """
    t = tomllib.loads((ROOT / "scenes" / "length" / f"{scene}.toml").read_text())
    t["geometry"]["mesh_size"] = mesh_size
    t["solver"] = {"accuracy": accuracy}
    if not uniform:
        t["geometry"]["mesher"] = "gmsh"
        t["solver"]["adapt_mesh"] = True
    if front_size is not None:
        t["solver"]["front_size"] = front_size
    t.setdefault("output", {})["xt"] = False
    return t


def headline(scene: str, res: Any) -> dict[str, Any]:
    """The scene's headline numbers."""
    m = res.monitors
    if scene == "bending":
        return {"steady_bend_deg": steady_bend(res), "max_abs_deg": m["bend"]["max_abs_deg"]}
    if scene == "serpentine":
        lat = m["lateral"]
        return {"sign_changes_t": lat["sign_changes_t"], "deflection_signs":
                lat["deflection_signs"], "max_deflection_mm": 1e3 * lat["max_deflection"],
                "bend_max_abs_deg": m["bend"]["max_abs_deg"]}
    return {k: {"switched": m[k]["switched"], "final_fraction": m[k]["final_fraction"]}
            for k in ("out", "A_branch", "B_branch")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", required=True, choices=("bending", "serpentine", "or_gate"))
    ap.add_argument("--accuracy", type=float, default=0.05)
    ap.add_argument("--mesh-size", type=float, required=True)
    ap.add_argument("--front-size", type=float, default=None,
                    help="[solver] front_size [m] (default: from the accuracy)")
    ap.add_argument("--uniform", action="store_true",
                    help="the scene's own mesher, error-controlled dt only (no remeshing)")
    a = ap.parse_args()
    table = adaptive_table(a.scene, a.accuracy, a.mesh_size, a.front_size, a.uniform)
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(scene_from_dict(table), progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ad = res.solver_stats.get("adapt", {})
    row = {"scene": a.scene, "mesher": table["geometry"]["mesher"], "accuracy": a.accuracy,
           "mesh_size": a.mesh_size, "front_size": a.front_size,
           "status": res.status, "stop_reason": res.stop_reason, "t_final":
           float(res.times[-1]), "steps": res.steps, "newton": res.newton_iterations,
           "velocity": res.velocity, "cpu_s": cpu, "wall_s": wall,
           "h_front": ad.get("h_front"), "remeshes": ad.get("remeshes"),
           "n_elems_max": ad.get("n_elems_max"), "bars": res.info.get("bars"),
           **headline(a.scene, res)}
    print(json.dumps(row, indent=1))
    out = OUT_UNIFORM if a.uniform else OUT
    rows = json.loads(out.read_text()) if out.exists() else []
    rows.append(row)
    out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
