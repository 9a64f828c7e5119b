"""Design-map throughput: local processes vs a local Dask cluster, 1 vs 2 workers.

Each case sweeps a grid of points whose cost is a fixed amount of CPU work (the analytic
double well's feature extraction and fits, repeated ``--work`` times; about the cost
asked with ``--point-s``), so the numbers measure the executor: points per hour,
overhead per point (wall time beyond the ideal ``n_points * t_point / workers``) and the
speed-up from 1 to 2 workers. ``--cell`` adds a case with the real cell FEA point at
the cell defaults (minutes per point).

Run::

    python benchmarks/bench_design_map.py --out benchmarks/bench_design_map.json

One JSON record per case: ``{case, executor, workers, n_points, t_point_s, wall_s,
points_per_hour, overhead_per_point_s, speedup_vs_1, load_avg_1min, cpu_count, commit,
python, numpy}``. The machine's 1-minute load average is recorded because a shared
machine (load above its core count) makes the 1 -> 2 worker speed-up meaningless.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from core.provenance import git_describe
from fitting.maps.design_map import DaskExecutor, LocalExecutor, axis, sweep
from fitting.maps.map_points import analytic_point

L = 0.027
REPEAT = {"n": 1}


def busy_point(params: dict) -> dict:
    """analytic_point repeated ``params['work']`` times: fixed CPU work per point."""
    rec = {}
    for _ in range(int(params.get("work", 1))):
        rec = analytic_point({k: v for k, v in params.items() if k != "work"})
    return rec


def _grid(n: int):
    side = round(float(np.sqrt(n)))
    a = axis("a", np.linspace(0.42, 0.58, side) * L)
    return a, axis("b", np.linspace(0.06, 0.14, side) * L)


def _calibrate(point_s: float) -> tuple[int, float]:
    params = {"L": L, "a": 0.5 * L, "b": 0.1 * L, "c": 0.025 * L}
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < 0.5:
        analytic_point(params)
        n += 1
    one = (time.perf_counter() - t0) / n
    work = max(1, round(point_s / one))
    t0 = time.perf_counter()
    busy_point({**params, "work": work})
    return work, time.perf_counter() - t0


def _case(
    name: str, executor, workers: int, n: int, work: int, t_point: float, fn=busy_point, fixed=None
) -> dict:
    x, y = _grid(n)
    fixed = fixed if fixed is not None else {"L": L, "c": 0.025 * L, "work": work}
    t0 = time.perf_counter()
    dm = sweep(fn, x, y, fixed=fixed, executor=executor, version="bench")
    wall = time.perf_counter() - t0
    n_pts = dm.shape[0] * dm.shape[1]
    ok = int((dm.status == 0).sum())
    assert ok == n_pts, f"{name}: {n_pts - ok} points failed: {dm.errors}"
    ideal = n_pts * t_point / workers
    return {
        "case": name,
        "executor": getattr(executor, "name", "?"),
        "workers": workers,
        "n_points": n_pts,
        "t_point_s": t_point,
        "wall_s": wall,
        "points_per_hour": 3600.0 * n_pts / wall,
        "overhead_per_point_s": (wall - ideal) / n_pts,
        "load_avg_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
        "commit": git_describe(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the cases and write the JSON records."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench_design_map.json"))
    ap.add_argument("--n-points", type=int, default=16)
    ap.add_argument("--point-s", type=float, default=0.5, help="CPU seconds per point")
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--cell", action="store_true", help="also time real cell FEA points")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("distributed").setLevel(logging.WARNING)
    work, t_point = _calibrate(args.point_s)
    records = []
    for workers in (1, 2):
        ex = LocalExecutor("process", workers=workers)
        records.append(_case(f"local-process-{workers}", ex, workers, args.n_points, work, t_point))
    records.append(
        _case("local-serial-1", LocalExecutor("serial"), 1, args.n_points, work, t_point)
    )
    if not args.no_dask:
        import distributed

        for workers in (1, 2):
            with (
                distributed.LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                ) as cluster,
                distributed.Client(cluster) as client,
            ):
                records.append(
                    _case(
                        f"dask-local-{workers}",
                        DaskExecutor(client=client),
                        workers,
                        args.n_points,
                        work,
                        t_point,
                    )
                )
    # pure overhead: points that cost nothing
    for ex, w, name in ((LocalExecutor("process", workers=2), 2, "local-process-2-empty"),):
        records.append(
            _case(name, ex, w, 64, 1, 0.0, fn=analytic_point, fixed={"L": L, "c": 0.025 * L})
        )
    if args.cell:
        from fitting.maps.map_points import cell_point

        ex = LocalExecutor("process", workers=2)
        records.append(
            _case(
                "cell-defaults-process-2",
                ex,
                2,
                4,
                0,
                0.0,
                fn=cell_point,
                fixed={"L": L, "c": 0.025 * L},
            )
        )
    by = {r["case"]: r for r in records}
    for r in records:
        base = by.get(r["case"].rsplit("-", 1)[0] + "-1")
        r["speedup_vs_1"] = base["wall_s"] / r["wall_s"] if base else None
    args.out.write_text(json.dumps(records, indent=2) + "\n")
    for r in records:
        sys.stdout.write(
            f"{r['case']:28s} {r['n_points']:3d} pts  wall {r['wall_s']:7.2f} s  "
            f"{r['points_per_hour']:9.0f} pts/h  overhead {r['overhead_per_point_s'] * 1e3:7.1f} "
            f"ms/pt  speed-up {r['speedup_vs_1'] or float('nan'):.2f}\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
