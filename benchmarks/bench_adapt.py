"""Error against wall time on the regularised strip: uniform fixed-dt against adaptive.

The strip of ``docs/continuum_length.md`` and ``benchmarks/bench_length.py`` (1 m x 0.3 m,
the paper quartic, mu = 1 MPa, beta = 200 Pa s, ell = 0.027 m, impact x <= 0.3 m), run
until the front reaches x = 0.95 m (the same stop for every mesh, so every run fits its
velocity over the same stretch of travel). Parts:

``converged``
    The strip's space-time limit v(h, dt -> 0): crossed meshes, fixed dt; reuses the
    runs of ``results/length_cost.json``, ``length_dt.json``, ``length_dt_h2.json`` and
    ``length_strip_h4.json`` (same scene, same stop rule but the mesh's own end
    criterion) and adds the runs ``--dt`` at ``--h`` (``results/adapt_converged.json``).
``error_time``
    Uniform gmsh and crossed meshes at fixed dt against the adaptive space-time runs at
    several accuracies, one after the other in one process, one thread; wall and CPU
    seconds, the error against the converged value of ``adapt_converged.json``
    (``results/adapt_error_time.json``, plot ``results/adapt_error_time.png``).

Usage::

    PYTHONPATH=. python benchmarks/bench_adapt.py --part error_time [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from continuum.scene import scene_from_dict
from continuum.simulate import simulate

ELL = 0.027
PAPER = [585000.0, -3677630.0, 6041910.0]
OUT = Path(__file__).parent / "results"
STOP_X = 0.95  # [m]: every run stops when its front reaches this


def strip(h: float, dt: float, solver: dict[str, Any], mesher: str = "gmsh",
          stop: float | str = STOP_X) -> dict[str, Any]:
    """The strip scene table (``bench_length.strip`` with a fixed stop position)."""
    return {"schema": 1, "name": "strip-adapt",
            "geometry": {"kind": "rectangle", "length": 1.0, "width": 0.3, "mesh_size": h,
                         "mesher": mesher},
            "designs": {"paper": {"quartic": PAPER}},
            "material": {"design": "paper", "mu": 1.0e6, "beta": 200.0},
            "impact": {"x_max": 0.3}, "time": {"dt": dt, "t_end": 0.1},
            "stop": {"front_reached": stop, "front_stalled": 60}, "model": {"length": ELL},
            "output": {"xt": False}, "solver": solver}


def run(name: str, table: dict[str, Any]) -> dict[str, Any]:
    """One run's numbers (wall and CPU seconds of this process)."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(scene_from_dict(table), progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ad = res.solver_stats.get("adapt", {})
    row = {"config": name, "h": table["geometry"]["mesh_size"],
           "mesher": table["geometry"]["mesher"], "dt": table["time"]["dt"],
           "solver": table["solver"], "wall_s": wall, "cpu_s": cpu, "status": res.status,
           "velocity": res.velocity, "width": res.width, "steps": res.steps,
           "newton_iterations": res.newton_iterations, "n_dofs": res.info["n_dofs"],
           "n_elems_max": ad.get("n_elems_max", res.info["n_elems"]),
           "remeshes": ad.get("remeshes", 0),
           "energy_change_rel_max": ad.get("energy_change_rel_max"),
           "time_control": res.solver_stats.get("time_control"),
           "velocity_error_estimate": res.velocity_error_estimate,
           "timings": res.timings}
    print(json.dumps({k: row[k] for k in ("config", "wall_s", "cpu_s", "velocity", "steps",
                                          "n_elems_max", "velocity_error_estimate")}),
          flush=True)
    return row


# -- the converged value -----------------------------------------------------------------------
def _earlier_runs() -> list[dict[str, Any]]:
    """The crossed-mesh strip runs of ``bench_length.py`` with ell = 0.027 m, mu = 1 MPa."""
    rows = []
    for f in ("length_cost", "length_dt", "length_dt_h2", "length_strip_h4"):
        for r in json.loads((OUT / f"{f}.json").read_text()):
            if r["length"] == ELL and r["mu"] == 1.0e6 and r.get("mesher", "crossed") == "crossed":
                rows.append({"h": r["h"], "dt": r.get("dt", 1e-3), "velocity": r["velocity"],
                             "source": f"{f}.json"})
    return rows


def extrapolate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """v(h, dt -> 0) from crossed runs: Richardson in h at dt = 1e-3, in dt at each h.

    Space: the finest three meshes at dt = 1e-3 s give the observed order p and
    v(0, 1e-3). Time: at the coarsest mesh the dt sequence gives the observed order q
    from its last three steps; the correction v(h, 1e-3) - v(h, 0) is carried to h -> 0
    by the ratio of the first dt halving at the two meshes that have it. The error bar
    covers q = 1 (backward Euler's asymptotic order) and the last observed q, and the
    last mesh's distance to the space limit.
    """
    at = {(r["h"], r["dt"]): r["velocity"] for r in rows}
    hs = sorted({h for h, dt in at if dt == 1e-3}, reverse=True)[:3]
    v1 = [at[(h, 1e-3)] for h in hs]
    p = math.log((v1[0] - v1[1]) / (v1[1] - v1[2])) / math.log(hs[0] / hs[1])
    v_space = v1[2] - (v1[1] - v1[2]) / ((hs[1] / hs[2]) ** p - 1.0)
    h0 = hs[0]
    dts = sorted(dt for h, dt in at if h == h0)[::-1]
    vd = [at[(h0, dt)] for dt in dts]
    q = math.log((vd[-3] - vd[-2]) / (vd[-2] - vd[-1])) / math.log(dts[-3] / dts[-2])

    def tail(order: float) -> float:  # v(h0, dts[-1]) - v(h0, 0)
        return (vd[-2] - vd[-1]) / ((dts[-2] / dts[-1]) ** order - 1.0)

    corr = {o: vd[0] - (vd[-1] - tail(o)) for o in (q, 1.0)}  # v(h0, 1e-3) - v(h0, 0)
    h1 = hs[1]
    ratio = (at[(h1, 1e-3)] - at[(h1, 5e-4)]) / (at[(h0, 1e-3)] - at[(h0, 5e-4)])
    v_inf = {o: v_space - c * ratio for o, c in corr.items()}
    best = v_inf[q]
    err = math.hypot(abs(v_inf[1.0] - best), abs(v1[2] - v_space))
    return {"p_space": p, "v_space_dt1e-3": v_space, "q_time": q, "dt_sequence_h": h0,
            "dt_sequence": dts, "time_correction_q": corr[q], "time_correction_q1": corr[1.0],
            "dt_correction_ratio_h": ratio, "v_inf": best, "v_inf_q1": v_inf[1.0],
            "v_inf_error": err}


def part_converged(args: argparse.Namespace) -> None:
    new = [run(f"crossed h={args.h} dt={dt}", strip(args.h, dt, {}, "crossed", "end"))
           for dt in args.dt]
    rows = _earlier_runs() + [{"h": r["h"], "dt": r["dt"], "velocity": r["velocity"],
                               "source": "adapt_converged.json"} for r in new]
    out = {"runs_used": rows, "new_runs": new, **extrapolate(rows)}
    (OUT / "adapt_converged.json").write_text(json.dumps(out, indent=1))
    print(json.dumps({k: v for k, v in out.items() if k not in ("runs_used", "new_runs")}))


# -- error against wall time ---------------------------------------------------------------
UNIFORM = [  # (mesher, h, dt): fixed dt, about halved with h (the time and space errors
    ("gmsh", ELL, 5e-4),  # are of the same order, docs/continuum_length.md)
    ("gmsh", ELL / 2, 2.5e-4),
    ("crossed", ELL, 2.5e-4),
    ("crossed", ELL / 2, 5e-4),
]
ADAPTIVE = [0.05, 0.03, 0.02, 0.015]  # [solver] accuracy alone: front size and dt from it


def _recalibrated_runs() -> list[dict[str, Any]]:
    """The shipped mesh model's adaptive runs of ``adapt_target.json``, medians of repeats."""
    path = OUT / "adapt_target.json"
    if not path.exists():
        return []
    runs = [r for r in json.loads(path.read_text())["runs"] if r.get("shipped_model")]
    rows = []
    for acc in sorted({r["accuracy"] for r in runs}, reverse=True):
        reps = [r for r in runs if r["accuracy"] == acc]
        rows.append({**reps[0], "family": "adaptive, shipped mesh model",
                     "label": f"accuracy={acc:g}",
                     "wall_s_median": float(np.median([r["wall_s"] for r in reps])),
                     "cpu_s_median": float(np.median([r["cpu_s"] for r in reps]))})
    return rows


def _plot(rows: list[dict[str, Any]], v_ref: float, path: Path) -> None:
    """Error against wall seconds and against CPU seconds (the machine is shared).

    The adaptive runs of this benchmark used the first mesh-error model; the runs with the
    shipped (recalibrated) model, from ``adapt_target.json``, are drawn beside them.
    """
    rows = [dict(r, family="adaptive, first mesh model") if r["family"] == "adaptive" else r
            for r in rows] + _recalibrated_runs()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, key, what in ((axes[0], "wall_s_median", "wall"), (axes[1], "cpu_s_median", "CPU")):
        for fam, mark in (("uniform gmsh", "s"), ("uniform crossed", "D"),
                          ("adaptive, first mesh model", "o"),
                          ("adaptive, shipped mesh model", "^")):
            sel = [r for r in rows if r["family"] == fam]
            if not sel:
                continue
            ax.loglog([r[key] for r in sel], [100 * abs(r["error"]) for r in sel],
                      mark + "-", label=fam)
            for r in sel:
                ax.annotate(r["label"], (r[key], 100 * abs(r["error"])), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_yticks([2, 3, 4, 5, 6, 8])
        ax.axhline(2.0, color="grey", lw=0.8, ls="--")
        ax.axvline(60.0, color="grey", lw=0.8, ls=":")
        ax.set_xlabel(f"{what} time [s] (one thread, shared 2-core machine under load)")
        ax.legend(fontsize=8)
    axes[0].set_ylabel(f"|v - v_inf| / v_inf [%]  (v_inf = {v_ref:.2f} m/s)")
    fig.suptitle("1 m regularised strip: front-speed error against run time")
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def part_error_time(args: argparse.Namespace) -> None:
    conv = json.loads((OUT / "adapt_converged.json").read_text())
    v_ref = conv["v_inf"]
    configs: list[tuple[str, str, str, dict[str, Any]]] = []
    for mesher, h, dt in UNIFORM:
        configs.append((f"uniform {mesher}", f"h={h:.4g} dt={dt:g}",
                        mesher, strip(h, dt, {}, mesher)))
    for acc in ADAPTIVE:  # mesh_size 0.1 m away from the front, dt <= 1e-3 s
        configs.append(("adaptive", f"accuracy={acc:g}", "gmsh",
                        strip(0.1, 1e-3, {"accuracy": acc, "adapt_mesh": True})))
    rows = []
    for fam, label, _, table in configs:
        reps = [run(f"{fam} {label}", table) for _ in range(args.repeats)]
        r = dict(reps[0])
        r.update(family=fam, label=label, repeats=len(reps),
                 wall_s_all=[x["wall_s"] for x in reps], cpu_s_all=[x["cpu_s"] for x in reps],
                 wall_s_median=float(np.median([x["wall_s"] for x in reps])),
                 cpu_s_median=float(np.median([x["cpu_s"] for x in reps])),
                 error=r["velocity"] / v_ref - 1.0)
        rows.append(r)
        out = {"v_ref": v_ref, "v_ref_error": conv["v_inf_error"], "stop_x": STOP_X,
               "linear_solver": "default (auto: kept-pattern qdldl, SuperLU fallback)",
               "runs": rows}
        (OUT / "adapt_error_time.json").write_text(json.dumps(out, indent=1))
    _plot(rows, v_ref, OUT / "adapt_error_time.png")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", choices=("converged", "error_time"), required=True)
    ap.add_argument("--h", type=float, default=ELL)
    ap.add_argument("--dt", type=float, nargs="*", default=[1.25e-4])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--plot-only", action="store_true", help="redraw from the JSON")
    args = ap.parse_args()
    if args.plot_only:
        d = json.loads((OUT / "adapt_error_time.json").read_text())
        _plot(d["runs"], d["v_ref"], OUT / "adapt_error_time.png")
        return
    {"converged": part_converged, "error_time": part_error_time}[args.part](args)


if __name__ == "__main__":
    main()
