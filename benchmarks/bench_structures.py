"""Benchmark of the five structures of Figs. 3D-F and 4 (scenes/*.toml) on two meshes.

For each structure: wall time, steps, Newton iterations and dofs of a run at the
shipped mesh size and at a coarser one, the reported quantity on both, and its change
between them (the two finest meshes run). A plain script that writes one JSON record per
case (``{case, mesh_size, n_dofs, wall_s, steps, newton_iters, quantity, commit, python,
numpy}``) plus one summary record per structure::

    python benchmarks/bench_structures.py --out benchmarks/results/structures.json

It takes about ten minutes on 2 cores; ``--only bending`` runs one structure. It never
runs with the tests.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import logging
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from continuum.scene import Scene, load_scene
from continuum.simulate import simulate
from continuum.studies import logic_table, steady_bend
from core.provenance import git_describe

SCENES = Path(__file__).resolve().parents[1] / "scenes" / "length"
logger = logging.getLogger("bench_structures")

# structure -> (scene file, the other mesh size; the shipped one is the scene's own). The OR
# gate ships at 0.025 m (length 0.027) and is compared with the finer 0.0125 m (see
# scenes/or_gate.toml; about an hour for the finer table on 2 cores).
CASES: dict[str, tuple[str, float]] = {
    "bending": ("bending.toml", 0.0125),  # regularised (length 0.027): half the mesh size
    "accelerating": ("accelerating.toml", 0.05),  # adaptive: compared at half its accuracy
    "or_gate": ("or_gate.toml", 0.0125),
    "timed_comb": ("timed_comb.toml", 0.1),  # adaptive: compared at half its accuracy
    "serpentine": ("serpentine.toml", 0.0125),  # regularised: half the mesh size
}


def _with_mesh(s: Scene, h: float) -> Scene:
    return dc.replace(s, geometry=dc.replace(s.geometry, mesh_size=h))


def _refined(s: Scene, h_other: float) -> list[tuple[str, Scene]]:
    """The shipped scene and its comparison run.

    An adaptive scene is compared at half its accuracy (its front's elements and dt both
    shrink; the far-field size does not matter), any other at the other mesh size.
    """
    if s.solver.adapt_mesh and s.solver.accuracy is not None:
        acc = s.solver.accuracy
        finer = dc.replace(s, solver=dc.replace(s.solver, accuracy=acc / 2))
        return [(f"accuracy {acc:g}", s), (f"accuracy {acc / 2:g}", finer)]
    hs = sorted((h_other, s.geometry.mesh_size), reverse=True)
    return [(f"mesh {h:g}", _with_mesh(s, h)) for h in hs]


def _run(name: str, s: Scene) -> dict[str, Any]:
    t0 = time.perf_counter()
    if name == "or_gate":
        lt = logic_table(s)
        q: dict[str, Any] = {"table": lt.table(), "fractions": [list(f) for f in lt.fractions]}
        rec = {"steps": None, "newton_iters": None, "n_dofs": None}
    else:
        r = simulate(s, None, progress=False)
        rec = {"steps": r.steps, "newton_iters": r.newton_iterations,
               "n_dofs": r.info.get("n_dofs"), "status": r.status}
        if name == "bending":
            q = {"max_bend_deg": r.monitors["bend"]["max_abs_deg"],
                 "steady_bend_deg": steady_bend(r)}
        elif name == "accelerating":
            vp = r.velocity_profile
            q = {"v_first": float(vp[0, 1]), "v_last": float(vp[-1, 1]),
                 "x_first": float(vp[0, 0]), "x_last": float(vp[-1, 0])}
        elif name == "timed_comb":
            q = {k: v["time"] for k, v in r.monitors.items() if v["kind"] == "arrival"}
        else:
            lat = r.monitors["lateral"]
            q = {"sign_changes_t": lat["sign_changes_t"], "max_deflection": lat["max_deflection"],
                 "max_bend_deg": r.monitors["bend"]["max_abs_deg"]}
    rec.update(wall_s=time.perf_counter() - t0, quantity=q)
    return rec


def _change(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Relative change of every numeric entry from the coarser (a) to the finer mesh (b)."""
    out = {}
    for k, va in a.items():
        vb = b.get(k)
        if isinstance(va, int | float) and isinstance(vb, int | float) and va:
            out[k] = (vb - va) / abs(va)
        elif isinstance(va, list):
            out[k] = "same" if va == vb else "differs"
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; write the records to ``--out``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/structures.json"))
    ap.add_argument("--only", choices=sorted(CASES), action="append")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    meta = {"commit": git_describe(), "python": platform.python_version(),
            "numpy": np.__version__}
    records = []
    for name in args.only or CASES:
        fname, h_coarse = CASES[name]
        s = load_scene(SCENES / fname)
        runs = []
        for label, sc in _refined(s, h_coarse):
            rec = {"case": name, "resolution": label, "mesh_size": sc.geometry.mesh_size,
                   **_run(name, sc), **meta}
            logger.info("%s %s: %.1f s, %s", name, label, rec["wall_s"], rec["quantity"])
            records.append(rec)
            runs.append(rec)
        a, b = runs[0]["quantity"], runs[1]["quantity"]
        records.append({"case": f"{name}:change",
                        "resolutions": [runs[0]["resolution"], runs[1]["resolution"]],
                        "relative_change": _change(a, b), **meta})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(records, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
