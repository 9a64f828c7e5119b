"""The regularised continuum (``[model] length``): strip speed/width against the mesh, cost.

Writes ``benchmarks/results/length_<part><tag>.json`` (after every run). Parts: ``strip``
(the paper's strip, shortened to 1 m x 0.3 m, ell = 0.027 m, crossed meshes ``--h``),
``cost`` (seconds per Newton iteration with length = ell and length = 0 on the same mesh,
in the same run), ``dt`` (the time-step error, ``--dt``), ``mu05`` (mu = 0.5 MPa on crossed
and gmsh meshes), ``shallow`` (a barely bistable well), ``ell`` (v against ell / h at fixed
h, ``--ratios``), ``scene`` (a shipped scene ``--scene`` at its mesh and one twice as
fine; a scene with ``[logic]`` runs its whole table), ``window`` (a logic scene's single
input ``--case`` at the meshes ``--h`` with design ``--design`` replaced by
``design_quartic(chi_s)`` for each ``--chi``: the tuning window; appended to
``length_scene_<scene>.json``).

    PYTHONPATH=$PWD python benchmarks/bench_length.py --part cost --h 0.027 0.0135
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from continuum.scene import Scene, load_scene, scene_from_dict
from continuum.simulate import simulate
from continuum.studies import design_quartic, logic_table, steady_bend

PAPER = [585000.0, -3677630.0, 6041910.0]
SHALLOW_CHI_S = 3700.0  # [Pa]: design_quartic: barrier 388 Pa above the open well
OUT = Path(__file__).parent / "results"
SCENES = Path(__file__).resolve().parents[1] / "scenes" / "length"


def strip(h: float, length: float, *, mu: float = 1.0e6, mesher: str = "crossed",
          t_end: float = 0.1, size: tuple[float, float] = (1.0, 0.3), dt: float = 1.0e-3,
          quartic: tuple[float, ...] | list[float] = tuple(PAPER)) -> dict[str, Any]:
    """The strip scene table (impact: the first width of the strip closed)."""
    return {
        "schema": 1, "name": "length-strip",
        "geometry": {"kind": "rectangle", "length": size[0], "width": size[1], "mesh_size": h,
                     "mesher": mesher},
        "designs": {"paper": {"quartic": list(quartic)}},
        "material": {"design": "paper", "mu": mu, "beta": 200.0},
        "impact": {"x_max": size[1]},
        "time": {"dt": dt, "t_end": t_end},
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
            "dt": table["time"]["dt"], "quartic": table["designs"]["paper"]["quartic"],
            "strip_length": table["geometry"]["length"],
            "status": r.status, "velocity": r.velocity, "width": r.width, "steps": r.steps,
            "newton_iterations": r.newton_iterations, "wall_s": wall,
            "s_per_iteration": wall / its, "timings": r.timings, "n_dofs": r.info["n_dofs"]}


def _tables(part: str, h: float, args: argparse.Namespace) -> list[dict[str, Any]]:
    """The scene tables of one part at mesh size ``h``."""
    kw: dict[str, Any] = {"t_end": args.t_end, "size": (args.strip_length, 0.3)}
    if part == "strip":
        return [strip(h, args.ell, **kw)]
    if part == "cost":
        return [strip(h, args.ell, **kw), strip(h, 0.0, **kw)]
    if part == "dt":
        return [strip(h, args.ell, dt=dt, **kw) for dt in args.dt]
    if part == "mu05":
        return [strip(h, args.ell, mu=5.0e5, mesher=m, **kw) for m in ("crossed", "gmsh")]
    if part == "shallow":  # a barely bistable well: the open well 388 Pa deep
        q = design_quartic(SHALLOW_CHI_S).coeffs
        return [strip(h, args.ell, quartic=q, **kw), strip(h, 0.0, quartic=q, **kw)]
    return [strip(h, r * h, **kw) for r in args.ratios]  # v against ell / h at fixed h


def _logic_row(sc: Scene) -> dict[str, Any]:
    """A logic scene's whole table (``continuum.studies.logic_table``)."""
    lt = logic_table(sc)
    return {"table": lt.table(), "fractions": [list(f) for f in lt.fractions],
            "status": list(lt.status)}


def scene_pair(name: str, factor: float = 2.0, fine_t_end: float | None = None
               ) -> list[dict[str, Any]]:
    """A shipped scene at its mesh and at ``mesh_size / factor``: the headline numbers.

    ``fine_t_end`` shortens the finer run (for headlines reached before it: the steady
    bend of ``bending``, the first swings of ``serpentine``).
    """
    base = load_scene(SCENES / name)
    rows = []
    for h in (base.geometry.mesh_size, base.geometry.mesh_size / factor):
        sc = dc.replace(base, geometry=dc.replace(base.geometry, mesh_size=h))
        if fine_t_end is not None and h < base.geometry.mesh_size:
            sc = dc.replace(sc, time=dc.replace(sc.time, t_end=fine_t_end))
        t0 = time.perf_counter()
        if sc.logic is not None:
            rows.append({"scene": name, "part": "table", "h": h, "length": sc.model.length,
                         **_logic_row(sc), "wall_s": time.perf_counter() - t0})
            continue
        r = simulate(sc, progress=False)
        vp = np.asarray(r.velocity_profile, dtype=float)
        rows.append({"scene": name, "h": h, "length": sc.model.length, "status": r.status,
                     "t_end": sc.time.t_end, "velocity": r.velocity, "width": r.width,
                     "steps": r.steps, "velocity_profile": vp.tolist(),
                     "newton_iterations": r.newton_iterations,
                     "wall_s": time.perf_counter() - t0, "n_dofs": r.info["n_dofs"],
                     "monitors": json.loads(json.dumps(r.monitors, default=str))})
        if "bend" in r.monitor_series:
            rows[-1]["steady_bend_deg"] = steady_bend(r)
            rows[-1]["bend_window_deg"] = _bend_in(r, BEND_WINDOW)
            rows[-1]["bend_series"] = np.asarray(r.monitor_series["bend"]).tolist()
            rows[-1]["front_positions"] = np.asarray(r.front_positions).tolist()
        print(json.dumps({k: v for k, v in rows[-1].items()
                          if k not in ("velocity_profile", "monitors", "bend_series",
                                       "front_positions")}), flush=True)
    return rows


BEND_WINDOW = (0.55, 1.1)  # [m]: front positions of a window common to full and short runs


def _bend_in(r: Any, window: tuple[float, float]) -> float:
    """Mean bend angle [deg] while the front (probe line) lies in ``window`` [m]."""
    x = np.asarray(r.front_positions, dtype=float)
    b = np.asarray(r.monitor_series["bend"], dtype=float)
    sel = np.isfinite(x) & (x >= window[0]) & (x <= window[1])
    return float(np.mean(b[sel])) if sel.any() else float("nan")


def window_case(name: str, h: float, design: str, chi_s: float, case: str,
                accuracy: float | None = None, front_size: float | None = None
                ) -> dict[str, Any]:
    """One case of a logic scene, ``design`` set to open-state energy ``chi_s`` [Pa].

    ``case`` names the impacted inputs: ``"A"``, ``"A+B"`` or ``"none"``. ``accuracy`` and
    ``front_size`` replace the scene's ``[solver]`` values when given (adaptive scenes).
    """
    base = load_scene(SCENES / name)
    names = [] if case == "none" else case.split("+")
    if base.logic is None or any(n not in base.logic.inputs for n in names):
        raise SystemExit(f"--case: {case!r} is not 'none' or logic inputs of {name} joined by +")
    sc = dc.replace(base, name=f"{base.name}-{case}",
                    impact=tuple(base.logic.inputs[n] for n in names),
                    geometry=dc.replace(base.geometry, mesh_size=h),
                    designs={**base.designs, design: design_quartic(chi_s, name=design)})
    over = {k: v for k, v in (("accuracy", accuracy), ("front_size", front_size))
            if v is not None}
    if over:
        sc = dc.replace(sc, solver=dc.replace(sc.solver, **over))
    t0 = time.perf_counter()
    r = simulate(sc, progress=False)
    sw = {k: [v["final_fraction"], bool(v["switched"])] for k, v in r.monitors.items()
          if v["kind"] == "switched"}
    return {"scene": name, "part": "window", "h": h, "length": sc.model.length,
            "design": design, "chi_s": chi_s, "case": case, "switched": sw,
            "status": r.status, "stop_reason": r.stop_reason, "steps": r.steps,
            "newton_iterations": r.newton_iterations, "n_dofs": r.info["n_dofs"],
            "wall_s": time.perf_counter() - t0, "mesher": sc.geometry.mesher,
            "accuracy": sc.solver.accuracy, "adapt": r.solver_stats.get("adapt")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--part", choices=["strip", "cost", "dt", "mu05", "ell", "shallow", "scene",
                                       "window"], required=True)
    ap.add_argument("--h", type=float, nargs="+", default=[0.027, 0.0135])
    ap.add_argument("--ell", type=float, default=0.027)
    ap.add_argument("--t-end", type=float, default=0.1)
    ap.add_argument("--strip-length", type=float, default=1.0)
    ap.add_argument("--dt", type=float, nargs="+", default=[1.0e-3, 5.0e-4, 2.5e-4])
    ap.add_argument("--ratios", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0])
    ap.add_argument("--tag", default="", help="suffix of the JSON file name")
    ap.add_argument("--scene", default="strip.toml", help="scenes/<name> for --part scene")
    ap.add_argument("--fine-t-end", type=float, default=None,
                    help="t_end [s] of the finer run of --part scene (default: the scene's)")
    ap.add_argument("--design", default="barrier", help="design replaced by --part window")
    ap.add_argument("--chi", type=float, nargs="+", default=[], help="chi_s [Pa], --part window")
    ap.add_argument("--case", nargs="+", default=["A"],
                    help="impacted logic inputs (A, A+B, none), --part window")
    ap.add_argument("--accuracy", type=float, default=None,
                    help="[solver] accuracy of --part window (default: the scene's)")
    ap.add_argument("--front-size", type=float, default=None,
                    help="[solver] front_size [m] of --part window (default: the scene's)")
    args = ap.parse_args()
    OUT.mkdir(exist_ok=True)
    scene_out = OUT / f"length_scene_{Path(args.scene).stem}{args.tag}.json"
    old = json.loads(scene_out.read_text()) if scene_out.exists() else []
    old = old if isinstance(old, list) else []
    if args.part == "scene":  # the window rows of the same scene are kept
        rows = [r for r in old if r.get("part") == "window"]
        rows += scene_pair(args.scene, fine_t_end=args.fine_t_end)
        scene_out.write_text(json.dumps(rows, indent=1))
        return
    if args.part == "window":  # (h, chi, case) in this order
        for h in args.h:
            for chi in args.chi:
                for case in args.case:
                    old.append(window_case(args.scene, h, args.design, chi, case,
                                           args.accuracy, args.front_size))
                    print(json.dumps(old[-1]), flush=True)
                    scene_out.write_text(json.dumps(old, indent=1))  # after each run
        return
    path = OUT / f"length_{args.part}{args.tag}.json"
    rows = []
    for h in args.h:
        for table in _tables(args.part, h, args):
            rows.append(run(table))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "timings"}), flush=True)
            path.write_text(json.dumps(rows, indent=1))  # after each run: partial results


if __name__ == "__main__":
    main()
