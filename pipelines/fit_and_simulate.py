"""``samm run [PIPELINE.toml] --out DIR``: cell designs -> cell FEA -> fits -> scene -> motion.

One command from cell designs to the motion of a structure built from them. A pipeline
file (TOML) lists ``[[cells]]`` and a ``[scene]``:

``[[cells]]``
    ``name`` and exactly one source:

    - ``geometry = {L, a, b, c, ...}``: the cell FEA (:class:`cellfea.geom.geometry.CellGeometry`
      fields in m, unset ones keep the defaults; ``{}`` is the default bistable cell),
      with ``material`` (preset name), ``eps_max``, ``backward``, ``eps_min_backward``,
      ``mesh = {h_hinge, h_max, ...}`` (:class:`cellfea.geom.meshspec.MeshSpec`) and
      ``solver = {order, rtol, ...}`` (:class:`cellfea.solver.solve.SolverOptions`): a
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

Writes into ``--out``: ``cells/NAME/`` (``curve.npz/json``, ``curve.png`` with the fit
3 chi, ``mesh.vtu`` for FEA cells, ``double_well.json``, ``cell.json``), ``cells.png``
(every cell's W samples), ``chi.png`` (the fitted wells, one axis per energy scale),
``scene.toml``, ``simulation/`` (``summary.json`` and the plots of ``samm simulate``),
``report.json`` (every number), ``report.md`` (the same numbers beside the plots) and
``run.json``. The report is built from the results in memory: its simulation numbers
are the summary's; its energy-balance gap is checked against its expected size at the
run's mean step, with a note beyond :data:`continuum.output.GAP_FACTOR` times it;
it links only the plots the run wrote; its accuracy text follows the structure model and
the time stepping that ran. Relative paths in the pipeline file resolve next to it.
Exit status: 0 when the simulation ran (completed or stalled), 1 when it failed, 2 on bad
input, 130 when interrupted (Ctrl-C, SIGTERM): ``report.json`` and ``report.md`` then hold
what was finished (``complete: false``; in the cell FEAs the cells finished and
``cells_missing``, in the simulation its numbers so far).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import shutil
import sys
import time
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from cellfea.geom.meshspec import MeshSpec
from cellfea.handover import HandoverRecord
from cellfea.job import CellJob, CellRunInterrupted, run_cell
from continuum.output import quantity
from continuum.scene import Scene, SceneError
from continuum.simulate import RunStatus, SimulationInterrupted, simulate
from core.jsonio import jsonable, write_json
from core.provenance import Provenance, samm_version
from fitting import DoubleWell
from fitting.fit import CHI_PER_W, CONVENTION, FitError, FitSpec, fit
from fitting.maps import CellCache, LocalExecutor
from fitting.samples import EnvelopeSamples
from pipelines.cell_progress import path_progress
from pipelines.errors import Interrupted, cap_workers, check_cell_job_cost, command
from pipelines.plots import plot_cell_fit, plot_wells
from pipelines.run_config import (
    CellEntry,
    CellSource,
    Pipeline,
    PipelineError,
    default_pipeline_path,
    load_pipeline,
)
from pipelines.run_handover import (
    CellResult,
    build_scene,
    simulation_record,
    with_mu_state,
)
from pipelines.run_report import markdown_report

__all__ = ["FEA_DEFAULTS", "FEA_MESH_DEFAULTS", "PipelineError", "add_parser",
           "default_pipeline_path", "fea_job", "fit_cell", "main", "plot_cell_curves", "run",
           "run_fea",
           "run_pipeline"]

logger = logging.getLogger(__name__)

# -- cells -----------------------------------------------------------------------------------
# samm run's defaults where they differ from cellfea.job's (passed explicitly, so that the
# command's numbers stay): a full backward sweep to eps = 0 and the "ungraded" mesh preset
# of cellfea.geom.meshspec (hinges 0.25 c, far field 0.06 L, no corner refinement; the defaults
# of build_cell_mesh); latex (elastic acetal exceeds its elastic limit 20-150x in the
# ligaments, latex stays elastic along the whole path)
FEA_DEFAULTS: dict[str, Any] = {"material": "latex", "eps_max": 0.35, "backward": True,
                                "eps_min_backward": 0.0}
FEA_MESH_DEFAULTS: dict[str, Any] = dataclasses.asdict(MeshSpec.preset("ungraded"))


def fea_job(cell: CellEntry, smoke: bool) -> CellJob:
    """The :class:`cellfea.job.CellJob` of a ``geometry`` cell (errors name ``cells.NAME``).

    Unset values: :data:`FEA_DEFAULTS` and :data:`FEA_MESH_DEFAULTS`, then the job's own.
    ``smoke``: a tiny P1 mesh on the same strain path.
    """
    where = f"cells.{cell.name}"
    s = {k: cell.fea.get(k, v) for k, v in FEA_DEFAULTS.items()}
    for key in ("mesh", "solver"):
        if not isinstance(cell.fea.get(key, {}), dict):
            raise PipelineError(f"{where}.{key}: expected a table, got "
                                f"{type(cell.fea[key]).__name__}")
    mesh = {**FEA_MESH_DEFAULTS, **cell.fea.get("mesh", {})}
    solver = dict(cell.fea.get("solver", {}))
    if smoke:  # a tiny P1 mesh on the same strain path: still bistable (P1 hinges are
        # about 3x too stiff, so chi_s is too), it checks the plumbing, not the numbers
        mesh.update(h_hinge=2.0, h_max=0.3, h_corner=None)  # corners on 2 c make slivers
        solver.update(order=1)
    try:
        return CellJob.from_dict({
            "geometry": cell.value, "material": s["material"], "mesh": mesh,
            "solver": solver, "sweep": {"eps_max": s["eps_max"], "backward": s["backward"],
                                        "eps_min_backward": s["eps_min_backward"]}})
    except (ValueError, TypeError) as exc:
        raise PipelineError(f"{where}: {exc}") from exc


def _compute_fea(job: CellJob, cache: CellCache, name: str = "cell") -> dict[str, Any]:
    """Run one cell job and write its cache entry (``curve``, ``mesh.vtu``, ``fea.json``).

    Its path's progress is logged under ``name`` (:mod:`pipelines.cell_progress`).
    """
    with path_progress(job.sweep, f"cell FEA {name}"):
        run = run_cell(job)
    if not run.complete:  # the partial curve is kept and reported
        logger.warning("cell FEA stopped early: %s", run.failure)
    cache.put(run)
    return {"wall_s": run.wall_s, "failure": run.failure}


def _fea_point(params: dict[str, Any]) -> dict[str, Any]:
    """Process-pool entry point: one cell job into its cache entry."""
    return _compute_fea(CellJob.from_dict(params["job"]),
                        CellCache(params["cache"], params["version"]))


def _precompute_fea(todo: dict[str, CellJob], cache: CellCache, jobs: int,
                    done: set[Path]) -> None:
    """Solve the uncached cells (name -> job), ``jobs`` at a time, into the cache.

    Each entry written is added to ``done`` as its cell finishes (an interrupt leaves
    ``done`` holding the finished ones). One cell, or ``jobs = 1``, runs in this process.
    A cell that fails in a worker is left to :func:`run_fea`, which solves it again here
    so that its error surfaces. Each finished cell is logged by name with the count done
    and an estimate of the time left (the finished cells' mean wall time over the cells
    still to run, per process).
    """
    if len(todo) < 2 or jobs < 2:
        return
    names, jobs_todo = list(todo), list(todo.values())
    ex = LocalExecutor(workers=min(jobs, len(jobs_todo)))
    logger.info("cell FEA: %d cells (%s) in %d processes; each logs when it finishes",
                len(jobs_todo), ", ".join(names), ex.workers)
    items = [{"job": job.to_dict(), "cache": str(cache.root), "version": cache.version}
             for job in jobs_todo]
    t0, n_done = time.perf_counter(), 0
    for k, rec in ex.run(_fea_point, items):
        entry = cache.path(jobs_todo[k])
        n_done += 1
        left = len(jobs_todo) - n_done
        eta = (time.perf_counter() - t0) / n_done * left / max(1, min(ex.workers, left)) \
            if left else 0.0
        if rec.ok:
            done.add(entry)
            logger.info("cell FEA %s: %.1f s (%d of %d done, about %.0f s left)", names[k],
                        rec.result["wall_s"], n_done, len(jobs_todo), eta)
        else:
            logger.warning("cell FEA %s failed in a worker: %s", names[k], rec.error)


def run_fea(job: CellJob, cell_dir: Path, cache: CellCache,
            fresh: Collection[Path] = (), name: str = "cell") -> tuple[Any, dict[str, Any]]:
    """The cell's EnergyCurve and its record, from the cache when the same job ran before.

    The cache entry is keyed by the job and the cell FEA's code; its files are copied
    into ``cell_dir``. ``fresh``: entries that the parallel pre-computation wrote in this
    run (reported as computed, not cached). ``name``: the cell's, in the progress lines.
    """
    entry = cache.path(job)
    info: dict[str, Any] = {"cache_key": entry.name}
    hit = cache.get(job)
    if hit is None:
        _compute_fea(job, cache, name)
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


def fit_cell(samples: EnvelopeSamples, spec: FitSpec
             ) -> tuple[DoubleWell | None, dict[str, Any]]:
    """Fit chi = W / 3 as ``spec`` says; returns the well (``None``: failed) and its record.

    The record holds the curve's features (``curve_features_W``, W units, and
    ``curve_eps_b, curve_chi_b, curve_eps_s, curve_chi_s``, chi units), the fit actually
    used (``fit``, with its window), every candidate, and the residuals
    (``fit_residual_rms``, ``fit_residual_max`` [Pa]); ``fit_failure`` when it failed.
    """
    cf = fit(samples, spec)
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


def _curve_cell(cell: CellEntry, base: Path, cell_dir: Path
                ) -> tuple[EnvelopeSamples, dict[str, Any], HandoverRecord | None]:
    """A ``curve`` cell's samples, record and hand-over; its curve copied to ``cell_dir``."""
    from pipelines.fit import load_curve_samples

    path = Path(cell.value)
    path = path if path.is_absolute() else base / path
    samples, src = load_curve_samples(path)
    if src.get("kind") == "EnergyCurve":
        for suffix in (".npz", ".json"):
            shutil.copyfile(path.with_suffix(suffix), cell_dir / f"curve{suffix}")
    else:  # a table: its samples as an eps_vol, W table
        np.savez(cell_dir / "curve.npz", eps_vol=np.asarray(samples.eps),
                 W=np.asarray(samples.W))
    h = src.get("handover")
    return (samples, {"source": "curve", "path": str(path), "curve": src},
            HandoverRecord.from_dict(h) if h else None)


def _given_well(cell: CellEntry, base: Path) -> tuple[DoubleWell, dict[str, Any]]:
    """The well of a ``file``, ``quartic`` or ``coeffs`` cell and its record."""
    if cell.source is CellSource.FILE:
        p = Path(cell.value)
        return DoubleWell.load(p if p.is_absolute() else base / p), {"source": "file"}
    return (DoubleWell(tuple(float(c) for c in cell.value), name=cell.name),
            {"source": cell.source.value})


def _cell(cell: CellEntry, base: Path, out: Path, cache: CellCache, job: CellJob | None,
          fresh: Collection[Path] = ()) -> CellResult:
    """Compute (``job``, for a ``geometry`` cell), fit and record one cell."""
    cell_dir = out / "cells" / cell.name
    cell_dir.mkdir(parents=True, exist_ok=True)
    rec: dict[str, Any] = {"name": cell.name}
    samples: EnvelopeSamples | None = None
    well: DoubleWell | None = None
    if job is not None:
        curve, info = run_fea(job, cell_dir, cache, fresh, cell.name)
        rec.update(source="fea", geometry=curve.geometry, **info)
        samples = EnvelopeSamples.from_curve(curve)
        handover = HandoverRecord.from_curve(curve)
    elif cell.source is CellSource.CURVE:
        samples, info, handover = _curve_cell(cell, base, cell_dir)
        rec.update(info)
    else:
        well, info = _given_well(cell, base)
        rec.update(info)
        handover = None if not well.handover else HandoverRecord.from_dict(well.handover)
    if samples is not None:
        well, finfo = fit_cell(samples, cell.fit or FitSpec())
        rec.update(finfo)
    rec["handover"] = None if handover is None else handover.to_dict()
    if well is not None:
        well = dataclasses.replace(well, name=cell.name, handover=rec["handover"])
        well.save(cell_dir / "double_well.json")
        f = well.features
        rec.update(coeffs=list(well.coeffs), bistable=f.bistable, eps_b=f.eps_b, chi_b=f.chi_b,
                   eps_s=f.eps_s, chi_s=f.chi_s, barrier=f.barrier)
    else:
        rec.update(coeffs=None, bistable=False)
    if samples is not None:
        rec["W_max"] = float(np.max(samples.W))
        plot_cell_fit(cell_dir / "curve.png", cell.name, np.asarray(samples.eps),
                      np.asarray(samples.W), well)
    write_json(cell_dir / "cell.json", rec)
    return CellResult(name=cell.name, source=cell.source, well=well, handover=handover,
                      record=rec, samples=samples, fit_failure=rec.get("fit_failure"))


# -- plots -----------------------------------------------------------------------------------------
def plot_cell_curves(path: Path, cells: list[CellResult]) -> None:
    """``cells.png``: the W samples of every cell with a curve (FEA or table), symlog."""
    fig = Figure(figsize=(5.6, 3.8), layout="constrained")
    ax = fig.subplots()
    for c in cells:
        if c.samples is not None:
            ax.plot(c.samples.eps, c.samples.W, ".", ms=2,
                    label=f"{c.name} ({c.record.get('source', c.source.value)})")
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


@dataclasses.dataclass
class CellsSoFar:
    """What :func:`_compute_cells` has finished: the report of an interrupted run reads it.

    ``jobs``: the FEA cells' jobs (name -> job); ``fresh``: cache entries computed in this
    run; ``done``: the cells computed (or read) and fitted, in order; ``interrupted``: the
    FEA interrupted in this process, ``{"name", "points", "eps_reached", "eps_max"}``.
    """

    jobs: dict[str, CellJob] = dataclasses.field(default_factory=dict)
    fresh: set[Path] = dataclasses.field(default_factory=set)
    done: list[CellResult] = dataclasses.field(default_factory=list)
    interrupted: dict[str, Any] | None = None

    def missing(self, pipeline: Pipeline, cache: CellCache) -> list[dict[str, Any]]:
        """The cells not finished, with their source.

        For FEA cells also whether the cache holds their curve (a rerun takes it from
        there), and for the one interrupted in this process how far it got.
        """
        finished = {c.name for c in self.done}
        rows = []
        for c in pipeline.cells:
            if c.name in finished:
                continue
            row: dict[str, Any] = {"name": c.name, "source": c.source.value}
            job = self.jobs.get(c.name)
            if job is not None:
                row["fea_in_cache"] = cache.get(job) is not None
            if self.interrupted is not None and self.interrupted["name"] == c.name:
                row["fea_interrupted"] = {k: v for k, v in self.interrupted.items()
                                          if k != "name"}
            rows.append(row)
        return rows


def _compute_cells(pipeline: Pipeline, out: Path, cache: CellCache, smoke: bool, jobs: int,
                   so_far: CellsSoFar) -> tuple[list[CellResult], dict[str, Any]]:
    """Every cell, the uncached FEAs first (``jobs`` processes); and the FEA record.

    ``so_far`` is filled as the cells finish (:class:`CellsSoFar`).
    """
    fea_jobs = {c.name: fea_job(c, smoke) for c in pipeline.cells
                if c.source is CellSource.GEOMETRY}  # all checked before any FEA
    for name, job in fea_jobs.items():  # and none too large to mesh
        check_cell_job_cost(job, f"cells.{name}")
    so_far.jobs = fea_jobs
    todo: dict[str, CellJob] = {}
    for name, job in fea_jobs.items():  # one per distinct cache entry, by its first name
        if cache.get(job) is None and all(cache.path(job) != cache.path(j)
                                          for j in todo.values()):
            todo[name] = job
    t_fea = time.perf_counter()
    _precompute_fea(todo, cache, jobs, so_far.fresh)
    fea = {"jobs": jobs, "computed": len(todo), "in_parallel": len(so_far.fresh),
           "wall_s": time.perf_counter() - t_fea}
    for c in pipeline.cells:
        try:
            so_far.done.append(_cell(c, pipeline.base, out, cache, fea_jobs.get(c.name),
                                     so_far.fresh))
        except CellRunInterrupted as exc:  # keep the curve so far beside the report
            run = exc.run
            eps = np.asarray(run.curve.eps_vol)
            so_far.interrupted = {
                "name": c.name, "points": int(run.curve.n),
                "eps_reached": float(eps.max()) if eps.size else None,
                "eps_max": run.job.sweep.eps_max,
                "curve_so_far": f"cells/{c.name}/curve_so_far" if run.curve.n else None}
            if run.curve.n:
                run.curve.save(out / "cells" / c.name / "curve_so_far")
            raise
    return so_far.done, fea


class _SimulationInterrupted(KeyboardInterrupt):
    """An interrupted simulation's result with the scene it ran (for the report)."""

    def __init__(self, exc: SimulationInterrupted, scene: Scene) -> None:
        super().__init__(str(exc))
        self.result, self.scene = exc.result, scene


#: an interrupted simulation's status in the report when it returned no result (the
#: interrupt came before its time loop or while it wrote its files)
NO_RESULT = "interrupted (no result: outside the time loop)"


def _simulate(scene: Scene, out: Path, name: str) -> dict[str, Any]:
    """Write ``scene_NAME.toml``, simulate into ``simulation_NAME/``; the run's record."""
    (out / f"scene{name}.toml").write_text(scene.dumps())
    try:
        res = simulate(scene, out / f"simulation{name}", progress=False)
    except SimulationInterrupted as exc:
        raise _SimulationInterrupted(exc, scene) from exc
    return simulation_record(res, scene)


def _files(out: Path) -> list[str]:
    """The files of the report folder (the cache left out), with those written last."""
    files = [str(p.relative_to(out)) for p in out.rglob("*")
             if p.is_file() and "cache" not in p.relative_to(out).parts]
    return sorted({*files, "report.json", "report.md", "run.json"})


def _write_report(out: Path, rep: dict[str, Any], path: Path, smoke: bool, cache: Path
                  ) -> None:
    """``report.json``, ``report.md`` and ``run.json`` of a run (complete or not)."""
    write_json(out / "report.json", rep)
    (out / "report.md").write_text(markdown_report(rep))
    write_json(out / "run.json", {"provenance": Provenance(settings={
        "command": "samm run", "pipeline": str(path), "smoke": smoke,
        "cache": str(cache)}).to_dict(), "argv": sys.argv[1:],
        "complete": rep["complete"]})


def run_pipeline(path: Path, out: Path, cache: Path | None = None, smoke: bool = False,
                 jobs: int = 2) -> dict[str, Any]:
    """Run a pipeline file; returns the report (also written to ``out/report.json``).

    ``jobs``: processes for the uncached cell FEAs (they run before the fits). An
    interrupt (Ctrl-C, SIGTERM under ``samm``) writes the report so far (``complete:
    false``, ``interrupted: true``; in the cell FEAs: the cells finished and those
    missing; in the simulation: the cells and the history so far) and raises
    :class:`pipelines.errors.Interrupted` saying what was kept.
    """
    t0 = time.perf_counter()
    pipeline = load_pipeline(path)
    out.mkdir(parents=True, exist_ok=True)
    cache = cache if cache is not None else out / "cache"
    head = {"schema": 1, "name": pipeline.name, "version": samm_version(),
            "created": Provenance().created, "pipeline": str(path), "smoke": smoke}
    so_far = CellsSoFar()
    cell_cache = CellCache(cache)
    try:
        cells, fea = _compute_cells(pipeline, out, cell_cache, smoke, jobs, so_far)
    except KeyboardInterrupt as exc:  # keep the cells finished, name those missing
        missing = so_far.missing(pipeline, cell_cache)
        rep = jsonable({
            **head, "scene": None, "complete": False, "interrupted": True,
            "interrupted_in": "cell FEA", "cells": [c.record for c in so_far.done],
            "cells_missing": missing, "design_cells": pipeline.design_cells,
            "simulation": {"status": "not run (interrupted in the cell FEAs)"},
            "files": _files(out), "wall_s": time.perf_counter() - t0})
        _write_report(out, rep, path, smoke, cache)
        cached = [m["name"] for m in missing if m.get("fea_in_cache")]
        raise Interrupted(
            f"samm run interrupted in the cell FEAs: {out / 'report.md'} and report.json "
            f"(complete: false) hold the {len(so_far.done)} cell(s) finished and the "
            f"{len(missing)} missing ({', '.join(m['name'] for m in missing)})"
            + (f"; the cell cache holds the FEA of {', '.join(cached)}" if cached else "")
            + "; a rerun takes every finished cell FEA from the cache") from exc
    by_name = {c.name: c for c in cells}
    plot_wells(out / "chi.png", [{"name": c.name, "well": c.well} for c in cells])
    plot_cell_curves(out / "cells.png", cells)
    scene, handover = build_scene(pipeline, by_name, smoke)
    head.update(scene=scene.name, cells=[c.record for c in cells],
                design_cells=pipeline.design_cells, fea_parallel=fea)
    scene_handover: dict[str, Any] = handover.to_dict()
    sim: dict[str, Any] = {"status": NO_RESULT}
    try:
        sim = _simulate(scene, out, "")
        if pipeline.handover.compare_mu:  # the same scene with the other state's mu
            other = pipeline.handover.mu.other
            scene2, handover2 = with_mu_state(scene, pipeline, by_name, handover, other)
            scene_handover["compare"] = {**handover2.to_dict(), "simulation": {
                "status": NO_RESULT}}
            scene_handover["compare"]["simulation"] = _simulate(scene2, out, f"_{other.value}")
    except KeyboardInterrupt as exc:  # keep what is done: the cells and the partial history
        part = (simulation_record(exc.result, exc.scene)
                if isinstance(exc, _SimulationInterrupted) else None)
        if part is not None and "compare" in scene_handover:
            scene_handover["compare"]["simulation"] = part
        elif part is not None:
            sim = part
        rep = jsonable({**head, "complete": False, "interrupted": True,
                        "interrupted_in": "simulation", "simulation": sim,
                        "scene_handover": scene_handover, "files": _files(out),
                        "wall_s": time.perf_counter() - t0})
        _write_report(out, rep, path, smoke, cache)
        raise Interrupted(f"samm run interrupted in the simulation: {out / 'report.md'} and "
                          "report.json (complete: false) hold the cells' fits, the hand-over "
                          "and the simulation so far, "
                          f"{out / 'simulation'} the history so far, and the cell cache every "
                          f"finished cell FEA") from exc
    rep = jsonable({**head, "complete": True, "interrupted": False, "simulation": sim,
                    "scene_handover": scene_handover, "files": _files(out),
                    "wall_s": time.perf_counter() - t0})
    _write_report(out, rep, path, smoke, cache)
    logger.info("samm run %s: %s, v = %s, %s; report in %s", rep["name"], sim["status"],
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
        jobs = cap_workers(args.jobs, "--jobs")
        rep = run_pipeline(path, args.out, cache=args.cache, smoke=args.smoke, jobs=jobs)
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
