"""The default ``samm cell`` curve: its time and its features' errors, against a baseline.

Runs the default cell job (:class:`cellfea.job.CellJob` with its defaults: the graded
mesh, P2, latex, forward to 0.35 and back past the branch crossing, the hand-over) with
this tree's code and with a baseline commit's, interleaved, each repeat in a fresh child
process (``--repeat``, median of the repeats). The baseline is the commit's files
unpacked by ``git archive`` into a scratch folder and put first on the child's
``PYTHONPATH``, so both run the code as committed, with the same Python and libraries.

Each run records its wall and CPU time (user + system of the child), the load average
before and after, the points, Newton iterations and factorisations, the time split of the
solve, and the features that ``samm cell`` reports (``fitting.features.curve_features``:
eps_b, W_b, eps_s, W_s, barrier W_b - W_s), with their errors against the mesh limits
(``--limits``; default: the extrapolated limits of ``benchmarks/cell.md``'s ladder) and
against the baseline's. ::

    python benchmarks/bench_cell_speed.py --baseline 7cc10c6 --repeat 3 --out RECORD.json
    python benchmarks/bench_cell_speed.py --worker '{}'     # one run, JSON on stdout

``--solver '{"d_eps_max": 0.01}'`` passes :class:`cellfea.solver.solve.SolverOptions` fields to
this tree's runs (not the baseline's). Not part of the test suite (a minute per run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FEATURES = ("eps_b", "W_b", "eps_s", "W_s", "barrier")
# mesh limits of the default cell's features (latex), from the extrapolated P2 ladder of
# benchmarks/cell.md ("The ladder ... and the reference"), which has contact on the slit
# faces only
LADDER_LIMITS = {
    "eps_b": 0.2331,
    "W_b": 13.958,
    "eps_s": 0.26904,
    "W_s": 8.895,
    "barrier": 13.958 - 8.895,
}
# the same limits moved by what the ligament-side contact changed at the default mesh
# (benchmarks/cell.md, hand-over checks: W_b +0.35 %, eps_b -1.4e-4, the open well
# unchanged): an estimate of the limits with the ligament contact, not a ladder of its own
LIGAMENT_SHIFTED_LIMITS = {
    "eps_b": 0.2331 - 1.4e-4,
    "W_b": 13.958 * 1.0035,
    "eps_s": 0.26904,
    "W_s": 8.895,
    "barrier": 13.958 * 1.0035 - 8.895,
}


def worker(solver: dict[str, Any]) -> dict[str, Any]:
    """One default cell run in this process: times, counts and features (JSON-ready).

    The solver's INFO log goes to stderr (the driver keeps it beside the record).
    """
    import dataclasses
    import logging

    import numpy as np

    import cellfea.fe.problem as problem_mod
    from cellfea.job import CellJob, run_cell
    from cellfea.solver.solve import SolverOptions
    from fitting.features import curve_features

    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    made: list[Any] = []
    init = problem_mod.CellProblem.__init__

    def counting_init(self, *a, **k):  # keep the solve's problem for its counters
        init(self, *a, **k)
        made.append(self)

    problem_mod.CellProblem.__init__ = counting_init  # type: ignore[method-assign]
    job = CellJob(solver=SolverOptions(**solver)) if solver else CellJob()
    t0, c0 = time.perf_counter(), time.process_time()
    run = run_cell(job)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    f = curve_features(run.curve)
    c = run.curve
    st = c.provenance.settings
    fac = made[0].factor if made else None
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "mesh_s": run.mesh_s,
        "solve_s": st.get("wall_s"),
        "timing": st.get("timing"),
        "n_dofs": st.get("n_dofs"),
        "n_points": int(c.n),
        "newton_iters": int(np.sum(c.newton_iters)),
        "cutbacks": int(np.sum(c.cutbacks)),
        "line_search_evals": int(np.sum(c.line_search_evals)),
        "factorisations": None if fac is None else int(fac.n_numeric),
        "symbolic": None if fac is None else int(fac.n_symbolic),
        "complete": bool(run.complete),
        "bistable": bool(f.bistable),
        "features": {k: float(getattr(f, k)) for k in FEATURES} if f.bistable else None,
        "mu_open": (c.homogenised or {}).get("mu_open"),
        "solver": dataclasses.asdict(job.solver),
        "code": str(Path(problem_mod.__file__).resolve().parents[1]),
    }


def _child(tree: Path | None, solver: dict[str, Any], log: Path) -> dict[str, Any]:
    """Run :func:`worker` in a child process on ``tree`` (None: this one)."""
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")])
    code = (
        "import json, runpy, sys; m = runpy.run_path(sys.argv[1]); "
        "print('RESULT ' + json.dumps(m['worker'](json.loads(sys.argv[2]))))"
    )
    load0 = os.getloadavg()[0]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with log.open("w") as fh:
        p = subprocess.run(
            [sys.executable, "-c", code, str(Path(__file__).resolve()), json.dumps(solver)],
            cwd=tree or ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=fh,
            text=True,
            check=False,
        )
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    out: dict[str, Any] = {
        "rc": p.returncode,
        "process_wall_s": wall,
        "process_cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
        "load_before": load0,
        "load_after": os.getloadavg()[0],
    }
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            out.update(json.loads(line[7:]))
    return out


def _unpack(commit: str, dest: Path) -> Path:
    """The committed files of ``commit`` under ``dest`` (``git archive``)."""
    tar = dest / "tree.tar"
    subprocess.run(["git", "archive", "--format=tar", "-o", str(tar), commit], cwd=ROOT, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(dest / "tree", filter="data")
    return dest / "tree"


def _errors(feat: dict[str, float] | None, ref: dict[str, float] | None) -> dict | None:
    if not feat or not ref:
        return None
    return {k: (feat[k] - ref[k]) / abs(ref[k]) for k in FEATURES if k in ref}


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.strip()


def summarise(runs: dict[str, list[dict[str, Any]]], limits: dict[str, float]) -> dict:
    """Medians per case, the ratio new / baseline, errors against limits and baseline."""
    out: dict[str, Any] = {}
    for case, rs in runs.items():
        ok = [r for r in rs if r.get("rc") == 0 and r.get("features")]
        if not ok:
            out[case] = {"runs": len(rs), "ok": 0}
            continue
        med = {
            k: statistics.median(r[k] for r in ok)
            for k in ("wall_s", "cpu_s", "process_wall_s", "process_cpu_s")
        }
        out[case] = {
            "runs": len(rs),
            "ok": len(ok),
            **{f"median_{k}": v for k, v in med.items()},
            "n_points": ok[0]["n_points"],
            "newton_iters": ok[0]["newton_iters"],
            "factorisations": ok[0]["factorisations"],
            "features": ok[0]["features"],
            "error_vs_limit": _errors(ok[0]["features"], limits),
            "error_vs_ligament_shifted_limit": _errors(ok[0]["features"], LIGAMENT_SHIFTED_LIMITS),
            "features_spread": {
                k: max(r["features"][k] for r in ok) - min(r["features"][k] for r in ok)
                for k in FEATURES
            },
        }
    if "baseline" in out and "new" in out and out["baseline"].get("ok") and out["new"].get("ok"):
        b, n = out["baseline"], out["new"]
        out["ratio_cpu"] = b["median_cpu_s"] / n["median_cpu_s"]
        out["ratio_wall"] = b["median_wall_s"] / n["median_wall_s"]
        out["new_vs_baseline"] = {k: n["features"][k] - b["features"][k] for k in FEATURES}
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the baseline and this tree interleaved; write the JSON record."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, help="commit to compare with (git archive)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--solver", default="{}", help="SolverOptions fields (JSON), this tree")
    ap.add_argument("--limits", default=None, help="JSON {feature: limit}; default ladder's")
    ap.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_cell_speed.json"
    )
    ap.add_argument("--worker", default=None, help="run one case here, print its JSON")
    args = ap.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(worker(json.loads(args.worker)), indent=1))
        return 0
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    limits = json.loads(args.limits) if args.limits else LADDER_LIMITS
    solver = json.loads(args.solver)
    runs: dict[str, list[dict[str, Any]]] = {"new": []}
    record: dict[str, Any] = {
        "machine": {
            "python": platform.python_version(),
            "cores": os.cpu_count(),
            "system": platform.platform(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        },
        "commit": _git("describe", "--always", "--dirty"),
        "baseline": args.baseline,
        "solver": solver,
        "limits": limits,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "runs": runs,
    }
    with tempfile.TemporaryDirectory(prefix="bench_cell_speed_") as d:
        tmp = Path(d)
        base = None
        if args.baseline:
            base = _unpack(args.baseline, tmp)
            runs["baseline"] = []
            record["baseline_commit"] = _git("rev-parse", args.baseline)
        for i in range(args.repeat):
            cases = (
                [("baseline", base, {}), ("new", None, solver)] if base else [("new", None, solver)]
            )
            if i % 2:
                cases.reverse()  # alternate the order against drifting load
            for name, tree, opts in cases:
                r = _child(tree, opts, tmp / f"{name}_{i}.log")
                runs[name].append(r)
                print(
                    f"{name} #{i}: rc {r['rc']}, wall {r.get('wall_s', float('nan')):.1f} s, "
                    f"cpu {r.get('cpu_s', float('nan')):.1f} s, load "
                    f"{r['load_before']:.1f}/{r['load_after']:.1f}, features "
                    f"{r.get('features')}",
                    flush=True,
                )
                record["summary"] = summarise(runs, limits)
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    print(json.dumps(record["summary"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
