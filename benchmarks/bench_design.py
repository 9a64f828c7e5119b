"""Evaluations and wall time of ``samm design`` to reach each example's tolerance.

Each case is one example target of ``examples/design/`` searched with one method from a
fresh cache (``--no-closed-loop`` unless ``--closed-loop``), with the target's own
workers (2). The record holds the evaluations asked for and computed, whether the
tolerance was reached, the achieved error, the wall time and the CPU time (this process
and its finished worker processes), the machine's load average before and after the run
(shared machines: a run at load 3 takes 2-3 times a run at load 0) and the commit.
``--keep DIR`` keeps each case's output (``DIR/<case>-<method>``: its cache shows the
progress while it runs). ::

    python benchmarks/bench_design.py --out benchmarks/results/design.json
    python benchmarks/bench_design.py --only bend_quartic --methods nelder-mead powell \
        differential-evolution --out benchmarks/results/design_methods.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.provenance import git_describe
from pipelines.design import design
from pipelines.design_target import METHODS, load_target

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "design"
NAMES = ("bend", "bend_quartic", "comb", "or_gate")


def _cpu_s() -> float:
    """CPU seconds of this process and its reaped children (the executor's workers)."""
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


def _case(name: str, method: str | None, closed_loop: bool, keep: Path | None
          ) -> dict[str, Any]:
    target = load_target(EXAMPLES / f"{name}.toml")
    if method is not None and not target.objective.window:
        target = dataclasses.replace(target,
                                     search=dataclasses.replace(target.search, method=method))
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix=f"bench_design_{name}_") as tmp:
        out = Path(tmp) if keep is None else keep / f"{name}-{method or 'own'}"
        c0, t0 = _cpu_s(), time.perf_counter()
        doc = design(target, out, closed_loop=closed_loop)
        wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    a, ev, cl = doc["achieved"], doc["evaluations"], doc["closed_loop"]
    return {"case": name, "method": ev["method"], "evaluations": ev["total"],
            "computed": ev["computed"], "reached": a["within_tolerance"],
            "error": a["error"], "unit": a["unit"],
            "tolerance": target.objective.tolerance, "x": a["x"],
            "window": a.get("window"), "wall_s": wall, "cpu_s": cpu, "load_before": load,
            "load_after": os.getloadavg()[0],
            "evaluation_wall_s": [e["wall_s"] for e in ev["history"] if not e["cached"]],
            "workers": target.search.workers,
            "closed_loop": None if cl is None else {k: cl.get(k) for k in (
                "measured", "error", "within_tolerance", "fea_wall_s", "wall_s")},
            "cells": [{k: c[k] for k in ("site", "chi_s", "a", "b", "c")}
                      for c in doc["cells"]],
            "commit": git_describe(), "python": platform.python_version(),
            "numpy": np.__version__}


def main(argv: list[str] | None = None) -> int:
    """Run the cases; write one record per case to ``--out``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=NAMES, default=list(NAMES))
    ap.add_argument("--methods", nargs="+", choices=METHODS, default=None,
                    help="search methods to compare (default: each target's own)")
    ap.add_argument("--closed-loop", action="store_true", help="also run the closed loop")
    ap.add_argument("--out", type=Path, default=Path("bench_design.json"))
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep each case's output in DIR/<case>-<method> (default: a temporary "
                         "directory)")
    args = ap.parse_args(argv)
    records = []
    for name in args.only:
        for method in args.methods or [None]:
            rec = _case(name, method, args.closed_loop, args.keep)
            print(json.dumps({k: rec[k] for k in ("case", "method", "evaluations", "computed",
                                                  "reached", "error", "wall_s", "cpu_s")}),
                  flush=True)
            records.append(rec)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(records, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
