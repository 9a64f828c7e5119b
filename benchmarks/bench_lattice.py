"""The lattice of cells on the Fig. 3A strip: outline and orientation, time error, cost.

Parts (``--part``, default all):

``outline``   the strip (3 m x h, the paper's quartic, beta 200 Pa s, mu 1 MPa) on the
              lattice at orientations 0 / 15 / 30 degrees and with the three unit rules
              (whole rhombi, whole 2L x L supercells, single triangles by centroid), at
              h = 0.3 m (13 whole rows) and h = 0.29 m (a row cut by the outline: the
              triangle rule keeps its up blocks, a ragged edge of hanging triangles);
              at fixed dt = 1e-3 s (the differences between outlines, not the time error).
``dt``        the shipped strip at fixed dt = 1e-3, 5e-4, 2.5e-4, 1.25e-4 s and under error
              control at accuracy 0.05, 0.02, 0.01: speed against steps and CPU time,
              with the fixed-dt speeds extrapolated to dt -> 0 (first order).
``baseline``  the shipped strip against the length-model strip (``scenes/length/``), the
              previous default, in the same run: CPU time and speed.

::

    python benchmarks/bench_lattice.py --out benchmarks/results/lattice.json [--part dt]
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

from continuum.lattice import LatticeUnit
from continuum.scene import Scene, load_scene
from continuum.simulate import simulate
from core.provenance import git_describe

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _run(scene: Scene, **tags: Any) -> dict[str, Any]:
    load = os.getloadavg()[0]
    c0 = time.process_time()
    r = simulate(scene, None, progress=False)
    est = r.velocity_error_estimate or {}
    rec = {**tags, "velocity": r.velocity, "width": r.width, "cells": r.mesh.n_elems,
           "steps": r.steps, "cpu_s": time.process_time() - c0, "wall_s": r.wall_s,
           "load_before": load, "status": r.status, "time_error_estimate": est.get("time")}
    print(json.dumps(rec), flush=True)
    return rec


def outline(base: Scene) -> list[dict[str, Any]]:
    """Orientation and unit rule at two strip widths."""
    rows = []
    for h in (0.3, 0.29):
        for theta in (0.0, 15.0, 30.0):
            for unit in LatticeUnit:
                if theta != 0.0 and unit is LatticeUnit.SUPERCELL:
                    continue
                lat = dc.replace(base.model.lattice, orientation=theta, unit=unit)
                geom = dc.replace(base.geometry, width=h)
                sc = dc.replace(base, geometry=geom, model=dc.replace(base.model, lattice=lat),
                                solver=dc.replace(base.solver, accuracy=None))
                rows.append(_run(sc, part="outline", h=h, orientation=theta, unit=unit.value))
    return rows


def dt_study(base: Scene) -> list[dict[str, Any]]:
    """Fixed steps and error-controlled steps; Richardson extrapolation of the fixed ones."""
    rows = []
    for dt in (1e-3, 5e-4, 2.5e-4, 1.25e-4):
        sc = dc.replace(base, time=dc.replace(base.time, dt=dt),
                        solver=dc.replace(base.solver, accuracy=None))
        rows.append(_run(sc, part="dt", dt=dt, accuracy=None))
    v = np.array([r["velocity"] for r in rows])
    dts = np.array([r["dt"] for r in rows])
    _slope, v0 = np.polyfit(dts[-3:], v[-3:], 1)  # first order: v = v0 + a dt
    for acc in (0.05, 0.02, 0.01):
        sc = dc.replace(base, solver=dc.replace(base.solver, accuracy=acc))
        rows.append(_run(sc, part="dt", dt=base.time.dt, accuracy=acc))
    for r in rows:
        r["v_dt0"] = float(v0)
        r["error_vs_dt0"] = r["velocity"] / float(v0) - 1.0
    return rows


def baseline(base: Scene) -> list[dict[str, Any]]:
    """The shipped lattice strip against the length-model strip, one after the other."""
    length = load_scene(SCENES / "length" / "strip.toml")
    return [_run(base, part="baseline", model="lattice"),
            _run(length, part="baseline", model="length")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/lattice.json"))
    ap.add_argument("--part", choices=("outline", "dt", "baseline", "all"), default="all")
    args = ap.parse_args(argv)
    base = load_scene(SCENES / "strip.toml")
    parts = {"outline": outline, "dt": dt_study, "baseline": baseline}
    rows = []
    for name, fn in parts.items():
        if args.part in (name, "all"):
            rows += fn(base)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"commit": git_describe(), "python": platform.python_version(),
                                    "numpy": np.__version__, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
