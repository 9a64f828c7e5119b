"""``samm design TARGET.toml --out DIR``: the wells, then the cells, that make a structure do X.

Reads a target file (:mod:`pipelines.design_target`: a base scene, design variables of
a family with bounds, an objective with its tolerance), searches the variables
(:mod:`pipelines.design_core`: scipy, evaluations in parallel and cached in
``DIR/cache``), maps every optimised well to the cell dimensions a, b, c
(:mod:`pipelines.design_cells`: a map family's members are the map's cells, a quartic
well goes through the map's inverse), computes those cells with the cell FEA and re-runs
the structure with their fitted wells (the closed loop; ``--no-closed-loop`` skips it),
and prints the cells to cut and the closed loop's difference from the optimised design.

Writes into ``--out``: ``design.json`` (``target``, ``achieved``, ``closed_loop``,
``evaluations``, ``wall_s``, ``cells``), ``convergence.png``, ``cells.png``,
``scene.toml`` (the optimised scene), ``cache/`` (evaluations and cell FEAs: a rerun
with the same target computes only what is new) and ``run.json``.
Exit status: 0 when the optimised design reaches the target within its tolerance, 1 when
it does not, 2 on bad input (before any simulation).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any

from continuum.scene import Scene
from core.jsonio import write_json
from core.provenance import Provenance
from fitting.maps import DesignMap, make_executor
from pipelines.design_cells import (
    CELL_POINTS,
    cell_sites,
    closed_loop_scene,
    draw_cells,
    fea_wells,
    lookup_cells,
    map_cells,
)
from pipelines.design_core import (
    Evaluator,
    SearchResult,
    design_scene,
    evaluate_point,
    plot_convergence,
    search,
)
from pipelines.design_family import MapFamily
from pipelines.design_target import DesignTarget, load_target
from pipelines.errors import cap_workers, command

__all__ = ["add_parser", "design", "main", "run"]

logger = logging.getLogger(__name__)


def _well_record(target: DesignTarget, x: tuple[float, ...]) -> list[dict[str, Any]]:
    """Every well the design sets (variables, fixed designs, layers) with its value."""
    values = target.values(x)
    return [{"design": d, "value": values.get(d), "unit": target.family.unit,
             "chi_s": float(w.features.chi_s), "coeffs": list(w.coeffs),
             "features": w.features.to_dict()} for d, w in target.wells(x).items()]


def _achieved(target: DesignTarget, res: SearchResult) -> dict[str, Any]:
    b = res.best
    d = {"x": {v.design: xi for v, xi in zip(target.variables, b.x, strict=True)},
         "x_unit": target.family.unit, "measured": b.measured,
         "error": b.error if math.isfinite(b.error) else None,
         "unit": target.objective.unit, "within_tolerance": res.reached,
         "wells": _well_record(target, b.x), "evaluation": b.index}
    if res.window is not None:
        d["window"] = res.window
    return d


def _difference(a: Any, b: Any) -> Any:
    """``a - b`` over the numbers both measurements hold (nested tables kept as tables)."""
    if isinstance(a, dict) and isinstance(b, dict):
        d = {k: _difference(a[k], b[k]) for k in a if k in b}
        return {k: v for k, v in d.items() if v is not None and v != {}}
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return float(a) - float(b)
    return None


def _closed_loop(target: DesignTarget, best: Scene, cells: list[dict[str, Any]], out: Path,
                 executor: Any, achieved: dict[str, Any]) -> dict[str, Any]:
    """Cell FEA of every cell, fitted, and the structure re-run with those wells.

    ``difference`` is the closed loop's measurement minus the optimised one (``achieved``,
    on the family's wells), number by number.
    """
    t0 = time.perf_counter()
    fea = fea_wells(cells, target.cells.chi_scale, target.cells.mesh, out / "cache" / "cells",
                    executor, target.family)
    rec: dict[str, Any] = {
        "mesh": target.cells.mesh or "the design map's own cell mesh",
        "cells": [{k: v for k, v in f.items() if k != "well"} | (
            {"coeffs": list(f["well"].coeffs), "features": f["well"].features.to_dict()}
            if f["well"] is not None else {}) for f in fea],
        "fea_wall_s": sum(f["wall_s"] for f in fea)}
    failed = [f for f in fea if f["well"] is None]
    if failed:
        rec.update(measured=None, error=None, within_tolerance=False,
                   reason="; ".join(f"cell {f['site']}: {f['failure']}" for f in failed))
        return rec
    scene = closed_loop_scene(best, {f["site"]: f["well"] for f in fea})
    (out / "scene_closed_loop.toml").write_text(scene.dumps())
    measured = evaluate_point({"scene": scene, "objective": target.objective})
    err = target.objective.error(measured)
    rec.update(measured=measured, difference=_difference(measured, achieved),
               error=err if math.isfinite(err) else None,
               within_tolerance=bool(err <= target.objective.tolerance
                                     if not target.objective.window else err == 0.0),
               wall_s=time.perf_counter() - t0)
    return rec


def design(target: DesignTarget, out: Path, *, closed_loop: bool = True,
           scheduler: str | None = None, workers: int | None = None) -> dict[str, Any]:
    """Run the whole design; returns design.json's content (also written to ``out``)."""
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    n_workers = cap_workers(workers or target.search.workers, "--workers")
    executor = make_executor("process", n_workers, scheduler) \
        if (scheduler or n_workers > 1) else None
    ev = Evaluator(target, out / "cache" / "evaluations", executor,
                   budget=target.search.max_evaluations)
    try:
        res = search(target, ev)
    finally:
        ev.close()
    plot_convergence(out / "convergence.png", target, res)
    best_scene = design_scene(target, res.best.x)
    (out / "scene.toml").write_text(best_scene.dumps())
    doc: dict[str, Any] = {
        "schema": 1, "name": target.name, "target": target.to_dict(),
        "achieved": _achieved(target, res),
        "evaluations": {"total": len(res.history), "computed": ev.computed,
                        "cached": len(res.history) - ev.computed, "method": res.method,
                        "history": [e.to_dict() for e in res.history]},
    }
    cells: list[dict[str, Any]] = []
    loop: dict[str, Any] | None = None
    reason = None
    if target.cells.map is None:
        reason = "no [cells] map in the target file"
    else:
        dmap = DesignMap.load(target.cells.map)
        sites = cell_sites(best_scene)
        if isinstance(target.family, MapFamily):  # every site is a cell of the map's line
            cells = map_cells(sites, target.family, target.values(res.best.x))
        else:
            cells = lookup_cells(sites, dmap, target.cells.chi_scale)
        draw_cells(out / "cells.png", cells)
        if not closed_loop:
            reason = "--no-closed-loop"
        elif dmap.point not in CELL_POINTS:  # a map of the cell FEA: its jobs can be rerun
            reason = f"the design map's points are {dmap.point!r}, not the cell FEA"
        else:  # the search's result is on disk before the cell FEAs start
            write_json(out / "design.json", {**doc, "closed_loop": None, "cells": cells,
                                             "closed_loop_reason": "running",
                                             "wall_s": time.perf_counter() - t0})
            loop = _closed_loop(target, best_scene, cells, out, executor,
                                res.best.measured)
    if executor is not None:
        executor.close()
    doc["closed_loop"] = loop
    if loop is None:
        doc["closed_loop_reason"] = reason
    doc["cells"] = cells
    doc["wall_s"] = time.perf_counter() - t0
    write_json(out / "design.json", doc)
    write_json(out / "run.json", {"provenance": Provenance(settings={
        "command": "samm design", "target": target.source, "closed_loop": closed_loop,
        "scheduler": scheduler, "workers": n_workers}).to_dict(), "argv": sys.argv[1:]})
    return doc


def _brief(measured: dict[str, Any] | None) -> str:
    """The scalar entries of a measurement, for one printed line."""
    if not measured:
        return "no measurement"
    return ", ".join(f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}"
                     for k, v in measured.items() if isinstance(v, float | int | str))


def _print_cells(doc: dict[str, Any]) -> None:
    a = doc["achieved"]
    print(f"{doc['name']}: error {a['error']} {a['unit']} after "
          f"{doc['evaluations']['total']} evaluations "
          f"({'within' if a['within_tolerance'] else 'NOT within'} tolerance): "
          f"{_brief(a['measured'])}")
    w = a.get("window")
    if w and w.get("lo") is not None:
        u = a["x_unit"]
        print(f"window: the table holds from {w['lo']:.6g} to {w['hi']:.6g} {u} (edges "
              f"bracketed by {w['lo_bracket']} and {w['hi_bracket']}); margin "
              f"{w['margin']:.4g} {u}")
    if not doc["cells"]:
        print(f"no cells: {doc.get('closed_loop_reason')}")
        return
    print("cells to cut (L = {:.4g} m):".format(doc["cells"][0]["L"]))
    print(f"  {'site':<22} {'chi_s [Pa]':>10} {'eps_s':>7} {'a [mm]':>8} {'b [mm]':>8} "
          f"{'c [mm]':>8} {'a/L':>7} {'b/L':>7} {'c/L':>8}")
    for c in doc["cells"]:
        o = c["over_L"]
        print(f"  {c['site']:<22} {c['chi_s']:>10.1f} {c['eps_s']:>7.4f} {c['a'] * 1e3:>8.4f} "
              f"{c['b'] * 1e3:>8.4f} {c['c'] * 1e3:>8.5f} {o['a']:>7.4f} {o['b']:>7.4f} "
              f"{o['c']:>8.5f}")
    cl = doc["closed_loop"]
    if cl is not None:
        print(f"closed loop (cell FEA wells): error {cl['error']} {a['unit']} "
              f"({'within' if cl['within_tolerance'] else 'NOT within'} tolerance): "
              f"{_brief(cl['measured']) if cl['measured'] else cl.get('reason')}")
        if cl.get("difference"):
            print(f"closed loop - optimised: {_brief(cl['difference'])}")


# -- command line -----------------------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``samm design``."""
    p = sub.add_parser(
        "design",
        help="inverse design: optimise a scene's wells for a target, then the cells to cut",
        description=(
            "Optimise the open-state energies chi(eps_s) of a scene's designs until the "
            "structure reaches a target (bend angle, arrival times or delays, a front speed "
            "profile, a logic table with its window), map the wells to cell dimensions "
            "through a design map, and check them with the cell FEA (the closed loop). "
            "See docs/design.md."
        ),
    )
    p.add_argument("target", type=Path, help="target TOML file (docs/design.md)")
    p.add_argument("--out", type=Path, default=Path("out/design"),
                   help="output directory (default: out/design)")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel evaluations (default: the target's search.workers)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (tcp://host:8786): evaluations and cell FEAs "
                        "run on that cluster")
    p.add_argument("--no-closed-loop", dest="closed_loop", action="store_false",
                   help="skip the cell FEA of the chosen cells and the re-run with their wells "
                        "(default: both run)")
    p.set_defaults(run=run)
    return p


@command
def run(args: argparse.Namespace) -> int:
    """Run the command; 0 when the target is reached, 1 when not, 2 on bad input."""
    if args.workers is not None and args.workers < 1:
        logger.error("--workers: need >= 1, got %s", args.workers)
        return 2
    target = load_target(args.target)
    doc = design(target, args.out, closed_loop=args.closed_loop, scheduler=args.scheduler,
                 workers=args.workers)
    _print_cells(doc)
    logger.info("samm design %s: %s in %.1f s; %s", target.name,
                "reached" if doc["achieved"]["within_tolerance"] else "not reached",
                doc["wall_s"], args.out / "design.json")
    return 0 if doc["achieved"]["within_tolerance"] else 1


def main(argv: list[str] | None = None) -> int:
    """``python -m pipelines.design``: same as ``samm design``."""
    from pipelines.cli import main as cli_main

    return cli_main(["design", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
