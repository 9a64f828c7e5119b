"""``samm run [PIPELINE.toml] --out DIR``: cell designs -> cell FEA -> fits -> scene -> motion.

One command from cell designs to the motion of a structure built from them. A pipeline
file (TOML) lists ``[[cells]]`` and a ``[scene]``:

``[[cells]]``
    ``name`` and exactly one source:

    - ``geometry = {L, a, b, c, ...}``: the cell FEA (:class:`cellfea.geometry.CellGeometry`
      fields in m, unset ones keep the defaults; ``{}`` is the default bistable cell),
      with ``material`` (preset name), ``eps_max``, ``backward``, ``eps_min_backward``,
      ``mesh = {h_hinge, h_max, ...}`` (:class:`cellfea.meshspec.MeshSpec`) and
      ``solver = {order, rtol, ...}`` (:class:`cellfea.solve.SolverOptions`): a
      :class:`cellfea.job.CellJob` (unset values: :data:`FEA_DEFAULTS` and
      :data:`FEA_MESH_DEFAULTS`, then the job's own defaults). The curve is cached under
      ``--cache`` (default ``DIR/cache``, :class:`fitting.maps.CellCache`) by the job and a
      hash of the cell FEA's source code: a rerun with the same cell on the same code does
      not recompute its FEA, and a code change does.
    - ``curve = "stem"``: an :class:`cellfea.curve.EnergyCurve` (``stem.npz`` +
      ``stem.json``) or an ``eps_vol, W`` table (as ``samm fit`` reads).
    - ``quartic = [c2, c3, c4]`` or ``coeffs = [...]`` [Pa]: chi directly.
    - ``file = "well.json"``: a :class:`fitting.DoubleWell` (``samm fit`` writes one).

    Cells with a curve (``geometry`` or ``curve``) may say how it is fitted (chi = W / 3),
    ``fit = {method = ..., ...}`` with the keys of :class:`fitting.spec.FitSpec`, the same
    as ``samm fit``'s options (``method`` = ``"auto"`` (default), ``"features"``, ``"lsq"``,
    ``"exact"``; ``degree``, ``window``, ``eps_max``, ``weight``, ``extra_degrees``,
    ``tolerance``, ``barrier_at``, ``fallback``, ``allow_monostable``). The default
    (``auto``) fits every candidate, measures each on the curve (barrier strain and height
    seen from the open well, open-well strain and level, rms) and hands on the one within
    ``tolerance`` (5 %) of the curve's barrier height and open-well strain with the
    smallest rms: for the FEA cells, the shape-constrained polynomial with the open well
    and the barrier height exact (:func:`fitting.constrained.fit_shape_constrained`).
    ``report.json`` lists every candidate (``fit_candidates``).

    FEA cells that are not cached are computed in parallel (``--jobs`` processes, 2 by
    default) before the cells are fitted.
``[scene]``
    A scene table (README "Scenes") whose ``[scene.designs.NAME]`` entries may say
    ``cell = "cell name"``: the cell's fitted double well. Cells that no design names are
    computed and reported only.
``[handover]`` (optional)
    What the cells hand the scene besides chi. Every FEA cell computes Eq. 5's
    mu at its closed state and its open well (:func:`cellfea.handover.cell_handover`) and
    has the size ``L`` (``CellGeometry.L``). A ``[scene.material]`` or ``[[scene.regions]]``
    table without ``mu`` gets the mu of the cell its ``design`` names, or for a
    ``grading`` the mean of its two end cells' mu (one mu per region); the scene's
    ``[model] length`` (if not given) is the cells' ``L``. ``mu = "open"`` (default: the
    structure starts open) or ``"closed"``: which state's mu; ``length = true`` (default);
    ``compare_mu = false`` (default): also simulate with the other state's mu into
    ``simulation_<state>/`` and put both fronts in the report. ``beta`` [Pa s] is never
    derived (an elastic cell has no dissipation): the scene gives it.

Writes into ``--out``: ``cells/NAME/`` (``curve.npz/json``, ``curve.png``, ``mesh.vtu`` for
FEA cells, ``double_well.json``, ``cell.json``), ``cells.png`` (every W(eps) with its fit
3 chi), ``chi.png``, ``scene.toml``, ``simulation/`` (``summary.json`` and the plots of
``samm simulate``), ``report.json`` (every number), ``report.md`` (the same numbers beside
the plots) and ``run.json``. Relative paths in the pipeline file resolve next to it.
Exit status: 0 when the simulation ran (completed or stalled), 1 when it failed, 2 on bad
input.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import logging
import math
import shutil
import sys
import time
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np

from cellfea.job import CellJob, run_cell
from cellfea.meshspec import MeshSpec
from continuum.output import quantity
from continuum.scene import SceneError, scene_from_dict
from continuum.simulate import RunStatus, simulate
from core.jsonio import write_json
from core.provenance import Provenance, samm_version
from fitting import DoubleWell
from fitting.fit import CHI_PER_W, CONVENTION, FitError, FitSpec, fit
from fitting.maps import CellCache, LocalExecutor
from fitting.samples import EnvelopeSamples
from pipelines.errors import command
from pipelines.run_config import (  # noqa: F401  (re-exported: the module's reading API)
    DEFAULT_FIT,
    HANDOVER_DEFAULTS,
    MU_STATES,
    SAFE_NAME,
    SCHEMA,
    PipelineError,
    _check_fit,
    _check_handover,
    _check_keys,
    default_pipeline_path,
    load_pipeline,
)
from pipelines.run_handover import _apply_handover, _cell_handover, _sim_record
from pipelines.run_report import (  # noqa: F401  (re-exported: the report's columns)
    CELL_COLUMNS,
    CHAIN_COLUMNS,
    FIT_COLUMNS,
    SIM_KEYS,
    UNITS,
    _chain_row,
    _fit_spec,
    _fmt,
    _head,
    _markdown,
)

__all__ = ["PipelineError", "add_parser", "default_pipeline_path", "main", "run", "run_pipeline"]

logger = logging.getLogger(__name__)

# -- cells -----------------------------------------------------------------------------------
# samm run's defaults where they differ from cellfea.job's (passed explicitly, so that the
# command's numbers stay): a full backward sweep to eps = 0 and the "ungraded" mesh preset
# of cellfea.meshspec (hinges 0.25 c, far field 0.06 L, no corner refinement; the defaults
# of build_cell_mesh); latex (elastic acetal exceeds its elastic limit 20-150x in the
# ligaments, latex stays elastic along the whole path)
FEA_DEFAULTS: dict[str, Any] = {"material": "latex", "eps_max": 0.35, "backward": True,
                                "eps_min_backward": 0.0}
FEA_MESH_DEFAULTS: dict[str, Any] = dataclasses.asdict(MeshSpec.preset("ungraded"))


def _fea_job(cell: dict[str, Any], smoke: bool, where: str = "cell") -> CellJob:
    """The :class:`cellfea.job.CellJob` of a ``[[cells]]`` entry with ``geometry``."""
    s = {k: cell.get(k, v) for k, v in FEA_DEFAULTS.items()}
    for key in ("mesh", "solver"):
        if not isinstance(cell.get(key, {}), dict):
            raise PipelineError(f"{where}.{key}: expected a table, got "
                                f"{type(cell[key]).__name__}")
    mesh = {**FEA_MESH_DEFAULTS, **cell.get("mesh", {})}
    solver = dict(cell.get("solver", {}))
    if smoke:  # a tiny P1 mesh on the same strain path: still bistable (P1 hinges are
        # about 3x too stiff, so chi_s is too), it checks the plumbing, not the numbers
        mesh.update(h_hinge=2.0, h_max=0.3, h_corner=None)  # corners on 2 c make slivers
        solver.update(order=1)
    try:
        return CellJob.from_dict({
            "geometry": cell.get("geometry", {}), "material": s["material"], "mesh": mesh,
            "solver": solver, "sweep": {"eps_max": s["eps_max"], "backward": s["backward"],
                                        "eps_min_backward": s["eps_min_backward"]}})
    except (ValueError, TypeError) as exc:
        raise PipelineError(f"{where}: {exc}") from exc


def _compute_fea(job: CellJob, cache: CellCache) -> dict[str, Any]:
    """Run one cell job and write its cache entry (``curve``, ``mesh.vtu``, ``fea.json``)."""
    run = run_cell(job)
    if not run.complete:  # the partial curve is kept and reported
        logger.warning("cell FEA stopped early: %s", run.failure)
    cache.put(run)
    return {"wall_s": run.wall_s, "failure": run.failure}


def _fea_point(params: dict[str, Any]) -> dict[str, Any]:
    """Process-pool entry point: one cell job into its cache entry."""
    return _compute_fea(CellJob.from_dict(params["job"]),
                        CellCache(params["cache"], params["version"]))


def _precompute_fea(jobs_todo: list[CellJob], cache: CellCache, jobs: int) -> set[Path]:
    """Solve the uncached cells, ``jobs`` at a time; returns the entries written now.

    One cell, or ``jobs = 1``, runs in this process. A cell that fails in a worker is
    left to :func:`_run_fea`, which solves it again here so that its error surfaces.
    """
    if len(jobs_todo) < 2 or jobs < 2:
        return set()
    ex = LocalExecutor(workers=min(jobs, len(jobs_todo)))
    logger.info("cell FEA: %d cells in %d processes", len(jobs_todo), ex.workers)
    done = set()
    items = [{"job": job.to_dict(), "cache": str(cache.root), "version": cache.version}
             for job in jobs_todo]
    for k, rec in ex.run(_fea_point, items):
        entry = cache.path(jobs_todo[k])
        if rec.ok:
            done.add(entry)
            logger.info("cell FEA %s: %.1f s", entry.name, rec.result["wall_s"])
        else:
            logger.warning("cell FEA %s failed in a worker: %s", entry.name, rec.error)
    return done


def _run_fea(job: CellJob, cell_dir: Path, cache: CellCache,
             fresh: Collection[Path] = ()) -> tuple[Any, dict[str, Any]]:
    """The cell's EnergyCurve, from the cache when the same job ran on the same code.

    ``fresh``: entries that :func:`_precompute_fea` wrote in this run (reported as
    computed, not cached).
    """
    entry = cache.path(job)
    info: dict[str, Any] = {"cache_key": entry.name}
    hit = cache.get(job)
    if hit is None:
        _compute_fea(job, cache)
        hit = cache.get(job)
        if hit is None:  # pragma: no cover - the entry was just written
            raise PipelineError(f"cell FEA cache entry {entry} unreadable after writing it")
        info.update(cached=False, fea_wall_s=hit.wall_s)
    elif entry in fresh:
        info.update(cached=False, fea_wall_s=hit.wall_s)
    else:
        info.update(cached=True, fea_wall_s=0.0)
        logger.info("cell FEA %s: cached (%s)", entry.name, entry)
    info.update(failure=hit.failure, n_elems=hit.n_elems, fea_wall_s_original=hit.wall_s,
                n_points=hit.curve.n)
    for f in ("curve.npz", "curve.json", "mesh.vtu"):
        shutil.copyfile(entry / f, cell_dir / f)
    return hit.curve, info


def _fit_spec_of(table: dict[str, Any]) -> FitSpec:
    """The :class:`~fitting.spec.FitSpec` of a checked ``fit`` table (as ``samm fit``)."""
    return FitSpec.from_dict(table)


def _fit(samples: EnvelopeSamples, table: dict[str, Any]
         ) -> tuple[DoubleWell | None, dict[str, Any]]:
    """Fit chi = W / 3 as the ``fit`` table says; returns the well and the fit's record.

    The record holds the curve's features (``curve_features_W``, W units, and
    ``curve_eps_b, curve_chi_b, curve_eps_s, curve_chi_s``, chi units), the fit actually
    used (``fit``, with its window) and its residuals (``fit_residual_rms``,
    ``fit_residual_max`` [Pa]).
    """
    cf = fit(samples, _fit_spec_of(table))
    f = cf.features
    info: dict[str, Any] = {"curve_features_W": f.to_dict(), "fit": cf.spec.to_dict(),
                            "fit_candidates": [c.to_dict() for c in cf.candidates],
                            "fit_chosen": cf.chosen or None, "fit_choice": cf.choice}
    if f.bistable:
        info.update(curve_eps_b=f.eps_b, curve_chi_b=CHI_PER_W * f.W_b, curve_eps_s=f.eps_s,
                    curve_chi_s=CHI_PER_W * f.W_s,
                    curve_barrier=CHI_PER_W * (f.W_b - f.W_s))
    try:
        r = cf.primary
    except FitError as exc:
        info["fit_failure"] = str(exc)
        return None, info
    c = cf.candidate(cf.chosen)
    info.update(fit_residual_rms=r.residual_rms, fit_residual_max=r.residual_max,
                fit_rms_window=c.rms, barrier_error=c.rel_error.get("barrier"),
                eps_s_error=c.rel_error.get("eps_s"))
    well = DoubleWell(r.well.coeffs, allow_monostable=r.well.allow_monostable,
                      fit={**r.summary(), "spec": info["fit"], "convention": CONVENTION,
                           "curve_features_W": f.to_dict()},
                      domain=(float(np.min(samples.eps)), float(np.max(samples.eps))))
    return well, info


def _cell(cell: dict[str, Any], base: Path, out: Path, cache: CellCache, job: CellJob | None,
          fresh: Collection[Path] = ()) -> dict[str, Any]:
    """Compute (``job``, for a cell with ``geometry``), fit and record one cell.

    Returns its report entry (with ``well``).
    """
    name = cell["name"]
    cell_dir = out / "cells" / name
    cell_dir.mkdir(parents=True, exist_ok=True)
    rec: dict[str, Any] = {"name": name}
    eps = W = curve = None
    if job is not None:
        curve, info = _run_fea(job, cell_dir, cache, fresh)
        rec.update(source="fea", geometry=curve.geometry, **info)
        samples = EnvelopeSamples.from_curve(curve)
        eps, W = samples.eps, samples.W
        well, finfo = _fit(samples, _check_fit(cell.get("fit", DEFAULT_FIT), "fit"))
    elif "curve" in cell:
        from pipelines.fit import load_curve_samples

        path = Path(cell["curve"])
        path = path if path.is_absolute() else base / path
        samples, src = load_curve_samples(path)
        eps, W = samples.eps, samples.W
        rec.update(source="curve", path=str(path), curve=src)
        if src.get("kind") == "EnergyCurve":
            for suffix in (".npz", ".json"):
                shutil.copyfile(path.with_suffix(suffix), cell_dir / f"curve{suffix}")
        else:  # a table: its samples as an eps_vol, W table
            np.savez(cell_dir / "curve.npz", eps_vol=np.asarray(eps), W=np.asarray(W))
        well, finfo = _fit(samples, _check_fit(cell.get("fit", DEFAULT_FIT), "fit"))
    else:
        if "file" in cell:
            p = Path(cell["file"])
            well = DoubleWell.load(p if p.is_absolute() else base / p)
            rec["source"] = "file"
        else:
            key = "quartic" if "quartic" in cell else "coeffs"
            well = DoubleWell(tuple(float(c) for c in cell[key]), name=name)
            rec["source"] = key
        finfo = {}
    rec.update(finfo)
    rec["handover"] = _cell_handover(job, curve if job is not None else None, rec, well)
    if well is not None:
        well = dataclasses.replace(well, name=name, handover=rec["handover"] or well.handover)
        well.save(cell_dir / "double_well.json")
        f = well.features
        rec.update(coeffs=list(well.coeffs), bistable=f.bistable, eps_b=f.eps_b, chi_b=f.chi_b,
                   eps_s=f.eps_s, chi_s=f.chi_s, barrier=f.barrier)
    else:
        rec.update(coeffs=None, bistable=False)
    if eps is not None:
        rec["W_max"] = float(np.max(W))
        _plot_cell(cell_dir / "curve.png", name, np.asarray(eps), np.asarray(W), well)
    write_json(cell_dir / "cell.json", rec)
    rec["well"] = well
    return rec


# -- plots -----------------------------------------------------------------------------------------
def _mpl() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_cell(path: Path, name: str, eps: Any, W: Any, well: DoubleWell | None) -> None:
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5.0, 3.6), constrained_layout=True)
    ax.plot(eps, W, ".", ms=3, label="W (curve)")
    if well is not None:
        e = np.linspace(0.0, float(np.max(eps)), 200)
        ax.plot(e, 3.0 * well.chi(e), "-", lw=1, label="3 chi (fit)")
    ax.set_xlabel(r"$\varepsilon_{vol}$")
    ax.set_ylabel("W [Pa]")
    ax.set_title(f"cell {name}")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_wells(path: Path, cells: list[dict[str, Any]]) -> None:
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5.6, 3.8), constrained_layout=True)
    e = np.linspace(0.0, 0.36, 300)
    lo, hi = 0.0, 0.0
    for c in cells:
        w = c["well"]
        if w is not None:
            chi = w.chi(e)
            ax.plot(e, chi, lw=1.2, label=c["name"])
            lo = min(lo, float(chi.min()))
            # the scale of the well: its barrier, or what it reaches by its open well
            f = w.features
            ref = f.chi_b if f.bistable else float(np.interp(0.3, e, chi))
            hi = max(hi, 2.0 * ref)
    if hi > lo:  # the wells in view; the steep rise past eps_s runs off the top
        ax.set_ylim(lo - 0.04 * (hi - lo), hi)
    ax.set_xlabel(r"$\varepsilon_{vol}$ = tr $\varepsilon$ / 2 [-]")
    ax.set_ylabel(r"$\chi$ [Pa]")
    ax.set_title(r"fitted double wells $\chi(\varepsilon_{vol})$ = W / 3, per cell")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -- the scene and the report -------------------------------------------------------------
def _scene_table(data: dict[str, Any], cells: dict[str, dict[str, Any]], smoke: bool
                 ) -> dict[str, Any]:
    t = copy.deepcopy(data["scene"])
    for dn, d in t.get("designs", {}).items():
        if isinstance(d, dict) and "cell" in d:
            well = cells[d["cell"]]["well"]
            if well is None or not well.features.bistable:
                why = cells[d["cell"]].get("fit_failure", "its fit is monostable")
                raise PipelineError(f"scene.designs.{dn}: cell {d['cell']!r} has no bistable "
                                    f"double well ({why})")
            t["designs"][dn] = {"coeffs": list(well.coeffs)}
    if smoke and "mesh_size" in t.get("geometry", {}):  # a lattice has no mesh to coarsen
        g = t["geometry"]
        g["mesh_size"] = 3.0 * float(g["mesh_size"])
    return t


# -- the cells' hand-over (mu, L) into the scene ----------------------------------------------




def _cells_plot(path: Path, out: Path, cells: list[dict[str, Any]]) -> None:
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5.6, 3.8), constrained_layout=True)
    for c in cells:
        p = out / "cells" / c["name"] / "curve.npz"
        if p.is_file() and c["source"] in ("fea", "curve"):
            from pipelines.fit import load_curve_samples

            s, _ = load_curve_samples(p.with_suffix("") if p.with_suffix(".json").is_file()
                                      else p)
            ax.plot(s.eps, s.W, ".", ms=2, label=f"{c['name']} ({c['source']})")
    ax.set_xlabel(r"$\varepsilon_{vol}$ = tr $\varepsilon$ / 2 [-]")
    top = max((float(np.max(line.get_ydata())) for line in ax.get_lines()), default=1.0)
    # linear up to the wells' scale, logarithmic above it; ticks at 0 and whole decades
    # from the threshold up (a tick inside the linear part would print over "0")
    lin = 10.0 ** math.floor(math.log10(max(top, 10.0)) - 1.0)
    ax.set_yscale("symlog", linthresh=lin)
    decades = range(round(math.log10(lin)), math.floor(math.log10(max(top, lin))) + 1)
    ax.set_yticks([0.0, *(10.0 ** k for k in decades)])
    ax.set_ylabel(f"W [Pa] (symlog, linear below {lin:.0e})")
    ax.set_title(r"cell energy curves $W(\varepsilon_{vol})$ (FEA or table samples)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_pipeline(path: Path, out: Path, cache: Path | None = None, smoke: bool = False,
                 jobs: int = 2) -> dict[str, Any]:
    """Run a pipeline file; returns the report (also written to ``out/report.json``).

    ``jobs``: processes for the uncached cell FEAs (they run before the fits).
    """
    t0 = time.perf_counter()
    data = load_pipeline(path)
    out.mkdir(parents=True, exist_ok=True)
    cache = cache if cache is not None else out / "cache"
    base = path.parent
    fea_jobs = {c["name"]: _fea_job(c, smoke, f"cells.{c['name']}")
                for c in data["cells"] if "geometry" in c}  # all checked before any FEA
    cell_cache = CellCache(cache)
    todo = {cell_cache.path(j): j for j in fea_jobs.values()}
    todo = {e: j for e, j in todo.items() if cell_cache.get(j) is None}
    t_fea = time.perf_counter()
    fresh = _precompute_fea(list(todo.values()), cell_cache, jobs)
    fea_wall = time.perf_counter() - t_fea
    cells = [_cell(c, base, out, cell_cache, fea_jobs.get(c["name"]), fresh)
             for c in data["cells"]]
    by_name = {c["name"]: c for c in cells}
    _plot_wells(out / "chi.png", cells)
    _cells_plot(out / "cells.png", out, cells)
    table = _scene_table(data, by_name, smoke)
    state = data["handover"]["mu"]
    scene_handover = _apply_handover(table, data, by_name, state, smoke)
    try:
        scene = scene_from_dict(table, base_dir=base, source=str(path))
    except SceneError as exc:
        raise PipelineError(f"scene: {exc}") from exc
    (out / "scene.toml").write_text(scene.dumps())
    res = simulate(scene, out / "simulation", progress=False)
    sim = _sim_record(out / "simulation")
    if data["handover"]["compare_mu"]:  # the same scene with the other state's mu
        other = next(m for m in MU_STATES if m != state)
        t2 = _scene_table(data, by_name, smoke)
        scene_handover["compare"] = _apply_handover(t2, data, by_name, other, smoke)
        try:
            scene2 = scene_from_dict(t2, base_dir=base, source=str(path))
        except SceneError as exc:
            raise PipelineError(f"scene ({other}-state mu): {exc}") from exc
        (out / f"scene_{other}.toml").write_text(scene2.dumps())
        simulate(scene2, out / f"simulation_{other}", progress=False)
        scene_handover["compare"]["simulation"] = _sim_record(out / f"simulation_{other}")
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*")
                   if p.is_file() and "cache" not in p.relative_to(out).parts)
    files += ["report.json", "report.md", "run.json"]
    rep = {
        "schema": 1, "name": data.get("name", path.stem), "version": samm_version(),
        "created": Provenance().created, "pipeline": str(path), "scene": scene.name,
        "smoke": smoke,
        "cells": [{k: v for k, v in c.items() if k != "well"} for c in cells],
        "design_cells": {dn: d["cell"] for dn, d in data["scene"].get("designs", {}).items()
                         if isinstance(d, dict) and "cell" in d},
        "simulation": sim, "scene_handover": scene_handover, "files": sorted(set(files)),
        "fea_parallel": {"jobs": jobs, "computed": len(todo), "in_parallel": len(fresh),
                         "wall_s": fea_wall},
        "wall_s": time.perf_counter() - t0,
    }
    write_json(out / "report.json", rep)
    rep = json.loads((out / "report.json").read_text())  # the numbers exactly as written
    (out / "report.md").write_text(_markdown(rep))
    write_json(out / "run.json", {"provenance": Provenance(settings={
        "command": "samm run", "pipeline": str(path), "smoke": smoke,
        "cache": str(cache)}).to_dict(), "argv": sys.argv[1:]})
    logger.info("samm run %s: %s, v = %s, %s; report in %s", rep["name"], res.status,
                quantity(sim["velocity"], "m/s"), quantity(rep["wall_s"], "s", 3),
                out / "report.md")
    return rep


# -- command line ------------------------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``samm run``."""
    p = sub.add_parser(
        "run",
        help="fit-and-simulate: cell designs -> cell FEA -> fits -> scene -> report",
        description=(
            "Run a fit-and-simulate pipeline: compute (or read) the energy curves of the "
            "cell designs, fit their double wells, put them into a scene, simulate it and "
            "write a report directory (report.md, report.json, every intermediate file). "
            "Without PIPELINE: the built-in graded strip."
        ),
    )
    p.add_argument("pipeline", nargs="?", type=Path, default=None,
                   help="pipeline TOML file (default: the built-in graded strip)")
    p.add_argument("--out", type=Path, default=Path("out/run"),
                   help="report directory (default: out/run)")
    p.add_argument("--cache", type=Path, default=None,
                   help="cell-FEA cache directory (default: OUT/cache)")
    p.add_argument("--jobs", type=int, default=2,
                   help="processes for the cell FEAs that are not cached (default: 2)")
    p.add_argument("--smoke", action="store_true",
                   help="tiny meshes (P1 cell FEA, coarse scene): checks the plumbing in "
                        "about a minute; the numbers are not converged")
    p.set_defaults(run=run)
    return p


@command
def run(args: argparse.Namespace) -> int:
    """Run the command; 0 when the simulation ran, 1 when it failed, 2 on bad input.

    3 on an internal error (:mod:`pipelines.errors`).
    """
    path = args.pipeline if args.pipeline is not None else default_pipeline_path()
    try:
        if args.jobs < 1:
            raise PipelineError(f"--jobs: need >= 1, got {args.jobs}")
        rep = run_pipeline(path, args.out, cache=args.cache, smoke=args.smoke, jobs=args.jobs)
    except (PipelineError, SceneError) as exc:
        logger.error("%s", exc)
        return 2
    return 1 if RunStatus.parse(rep["simulation"]["status"]).failed else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m pipelines.fit_and_simulate``: same as ``samm run``."""
    from pipelines.cli import main as cli_main

    return cli_main(["run", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
