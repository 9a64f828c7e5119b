"""The cells' hand-over into `samm run`'s scene: designs, mu per region, the model's length.

:func:`build_scene` reads the pipeline's ``[scene]`` table into a
:class:`continuum.scene.Scene` once the cells are known: a design that names a cell gets
that cell's fitted double well, a region without ``mu`` its cells' Eq. 5 mu, the model
the cells' size ``L``. :func:`with_mu_state` gives the same scene with the other state's
mu. :func:`simulation_record` is the report's account of a simulation, from its result.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cellfea.handover import HandoverRecord
from continuum.scene import ModelKind, Scene, SceneError, scene_from_dict
from continuum.simulate import SimulationResult
from fitting import DoubleWell
from fitting.samples import EnvelopeSamples
from pipelines.run_config import CellSource, HandoverSpec, MuState, Pipeline, PipelineError
from pipelines.simulate import scene_that_ran, summary_of

__all__ = ["CellResult", "RegionMu", "SceneHandover", "build_scene", "region_mus",
           "simulation_record", "with_mu_state"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CellResult:
    """One cell after `samm run` computed (or read) and fitted it.

    Attributes
    ----------
    name, source
        As in the pipeline file (:class:`pipelines.run_config.CellEntry`).
    well
        Its double well chi (``None``: its fit failed).
    handover
        What it hands the scene besides chi (``None``: no cell FEA behind it).
    record
        Its report entry (``cells/NAME/cell.json``, ``report.json``'s ``cells``).
    samples
        The curve's samples (cells with a curve).
    fit_failure
        Why its fit failed (``None``: it did not).
    """

    name: str
    source: CellSource
    well: DoubleWell | None
    handover: HandoverRecord | None
    record: dict[str, Any]
    samples: EnvelopeSamples | None = None
    fit_failure: str | None = None


@dataclass(frozen=True)
class RegionMu:
    """The mu one region of the scene got: given, from its cells, or the base's."""

    region: str  #: ``"material"`` (the base) or ``"regions[i]"``
    design: str | None
    grading: tuple[str, str] | None
    mu: float | None  #: [Pa]; ``None``: the region keeps the base's
    source: str  #: ``"given"``, ``"cell"`` or ``"base"``

    def to_dict(self) -> dict[str, Any]:
        """Report form."""
        return {"region": self.region, "design": self.design,
                "grading": None if self.grading is None else list(self.grading),
                "mu": self.mu, "mu_source": self.source}


@dataclass(frozen=True)
class SceneHandover:
    """What the cells set in the scene: mu per region, the model and its length."""

    mu_state: MuState
    regions: tuple[RegionMu, ...]
    model: ModelKind
    length: Any  #: the lattice's ``L`` or the continuum's ``ell`` [m], as set or given
    length_source: str  #: ``"given"``, ``"cell L"`` or ``"default"``

    def to_dict(self) -> dict[str, Any]:
        """Report form (``report.json``'s ``scene_handover``)."""
        return {"mu_state": self.mu_state.value, "regions": [r.to_dict() for r in self.regions],
                "model": self.model.value, "length": self.length,
                "length_source": self.length_source}


# -- mu per region -------------------------------------------------------------------------
def _region_mu(names: Sequence[str], design_cell: Mapping[str, str],
               handovers: Mapping[str, HandoverRecord | None], state: MuState, where: str,
               base: bool) -> float | None:
    """The derived mu of one region's designs; ``None`` when they hand over none.

    One design: its cell's mu; a grading: the mean of its two end cells' mu (one mu per
    region: Eq. 5 has one mu per element and the scene one per region). The base table
    (``base``) must get one.
    """
    mus = []
    for dn in names:
        h = handovers.get(design_cell[dn]) if dn in design_cell else None
        mu = None if h is None else h.mu(state.value)
        if mu is None:
            if base:
                raise PipelineError(f"{where}: design {dn!r} hands over no {state.value}-state "
                                    "mu (a cell without cell FEA); give mu [Pa] explicitly")
            return None  # a region whose designs hand over no mu keeps the base's mu
        mus.append(mu)
    return float(np.mean(mus))


def region_mus(scene_t: Mapping[str, Any], design_cell: Mapping[str, str],
               handovers: Mapping[str, HandoverRecord | None], state: MuState
               ) -> tuple[RegionMu, ...]:
    """The mu of ``[scene.material]`` and of each ``[[scene.regions]]`` entry.

    A ``mu`` the table gives is kept (``given``); a table that names a design (or a
    grading) whose cells hand over a mu of ``state`` gets it (``cell``); any other
    region keeps the base's (``base``), and the base table then needs one.
    """
    tables = [("material", scene_t.get("material", {}))] + [
        (f"regions[{i}]", r) for i, r in enumerate(scene_t.get("regions", []))]
    out = []
    for i, (where, r) in enumerate(tables):
        grading = ((r["grading"]["start"], r["grading"]["end"]) if "grading" in r else None)
        if "mu" in r:
            mu, source = r["mu"], "given"
        else:
            names = [r["design"]] if "design" in r else list(grading or ())
            mu = (None if not names else
                  _region_mu(names, design_cell, handovers, state, f"scene.{where}", i == 0))
            source = "base" if mu is None else "cell"
        out.append(RegionMu(where, r.get("design"), grading, mu, source))
    return tuple(out)


# -- the model and its length --------------------------------------------------------------
def _model_table(model_t: Mapping[str, Any], meshed: bool, spec: HandoverSpec,
                 Ls: Sequence[float]) -> tuple[dict[str, Any], ModelKind, Any, str]:
    """The scene's ``[model]`` with the cells' length: ``(table, kind, length, source)``.

    The model is the scene's ``[model] kind``, else the continuum when the scene gives a
    ``geometry.mesh_size``, else ``[handover] model``: the lattice gets ``cell_size = L``
    (samm's 2L x L supercell, R1 along x), the continuum ``length = L`` (the length
    model). A length the scene gives is kept.
    """
    t = dict(model_t)
    kind = ModelKind(t.get("kind", ModelKind.CONTINUUM if meshed else spec.model))
    key = "cell_size" if kind is ModelKind.LATTICE else "length"
    if key in t:
        length, source = t[key], "given"
    elif spec.length and Ls:
        if Ls[-1] > Ls[0] * (1 + 1e-9):
            raise PipelineError(f"scene.model.{key}: the cells have different sizes L "
                                f"{list(Ls)} m; give [scene.model] {key} explicitly")
        length, source = Ls[0], "cell L"
        t[key] = length
        if kind is ModelKind.LATTICE:  # samm's cell: a 2L x L supercell, its rows along x
            t = {"kind": kind.value, **t, "unit": t.get("unit", "supercell"),
                 "orientation": t.get("orientation", 0.0)}
    elif kind is ModelKind.LATTICE:
        raise PipelineError("scene.model.cell_size: the lattice needs the cells' size L and no "
                            "cell hands one over; give [scene.model] cell_size [m]")
    else:
        length, source = t.get("length", 0.0), "default"
    if kind is ModelKind.LATTICE:
        t = {"kind": kind.value, **t}
    else:
        t.pop("kind", None)  # the default kind
    return t, kind, length, source


# -- the scene -----------------------------------------------------------------------------
def _designs(pipeline: Pipeline, cells: Mapping[str, CellResult]) -> dict[str, Any]:
    """The scene's designs, a cell's as its fitted well's coefficients [Pa]."""
    out = {}
    for dn, d in pipeline.scene.get("designs", {}).items():
        if isinstance(d, dict) and "cell" in d:
            c = cells[d["cell"]]
            if c.well is None or not c.well.features.bistable:
                why = c.fit_failure or "its fit is monostable"
                raise PipelineError(f"scene.designs.{dn}: cell {d['cell']!r} has no bistable "
                                    f"double well ({why})")
            d = {"coeffs": list(c.well.coeffs)}
        out[dn] = d
    return out


def build_scene(pipeline: Pipeline, cells: Mapping[str, CellResult], smoke: bool = False
                ) -> tuple[Scene, SceneHandover]:
    """The pipeline's scene with the cells' wells, mu and length; and what they set.

    Parameters
    ----------
    pipeline
        The checked pipeline file.
    cells
        The computed cells by name.
    smoke
        A coarser mesh (3x ``mesh_size``, at most the length model's ``ell``).

    Returns
    -------
    tuple
        The :class:`~continuum.scene.Scene` (read and checked by
        :func:`continuum.scene.scene_from_dict`) and the :class:`SceneHandover` record.

    Raises
    ------
    PipelineError
        A design naming a cell without a bistable well, a base region without mu, cells of
        different sizes, a lattice without a size, or a scene key the scene reader refuses.
    """
    t = pipeline.scene
    designs = _designs(pipeline, cells)
    geometry = dict(t.get("geometry", {}))
    if smoke and "mesh_size" in geometry:  # a lattice has no mesh to coarsen
        geometry["mesh_size"] = 3.0 * float(geometry["mesh_size"])
    design_cell = pipeline.design_cells
    handovers = {n: c.handover for n, c in cells.items()}
    regions = region_mus(t, design_cell, handovers, pipeline.handover.mu)
    Ls = sorted({h.L for h in (handovers[c] for c in design_cell.values())
                 if h is not None and h.L is not None})
    model_t, kind, length, source = _model_table(t.get("model", {}), "mesh_size" in geometry,
                                                 pipeline.handover, Ls)
    if smoke and kind is ModelKind.CONTINUUM and length and "mesh_size" in geometry:
        geometry["mesh_size"] = min(float(geometry["mesh_size"]), float(length))  # resolve ell
    region_t = [t.get("material", {}), *t.get("regions", [])]
    region_t = [r if g.source != "cell" else {**r, "mu": g.mu}
                for r, g in zip(region_t, regions, strict=True)]
    table = {**t, "designs": designs, "geometry": geometry, "material": region_t[0],
             **({"regions": region_t[1:]} if "regions" in t else {}),
             **({"model": model_t} if model_t else {})}
    if not model_t:
        table.pop("model", None)
    try:
        scene = scene_from_dict(table, base_dir=pipeline.base, source=str(pipeline.path))
    except SceneError as exc:
        raise PipelineError(f"scene: {exc}") from exc
    return scene, SceneHandover(pipeline.handover.mu, regions, kind, length, source)


def with_mu_state(scene: Scene, pipeline: Pipeline, cells: Mapping[str, CellResult],
                  handover: SceneHandover, state: MuState) -> tuple[Scene, SceneHandover]:
    """``scene`` with the mu of ``state`` in every region whose mu came from the cells."""
    design_cell = pipeline.design_cells
    regions = region_mus(pipeline.scene, design_cell, {n: c.handover for n, c in cells.items()},
                         state)
    material, *rest = (r if g.source == "given" else dataclasses.replace(r, mu=g.mu)
                       for r, g in zip((scene.material, *scene.regions), regions, strict=True))
    return (dataclasses.replace(scene, material=material, regions=tuple(rest)),
            dataclasses.replace(handover, mu_state=state, regions=regions))


# -- the simulation's record ------------------------------------------------------------------
def simulation_record(result: SimulationResult, scene: Scene) -> dict[str, Any]:
    """The report's numbers of a simulation, from its result (as its ``summary.json``).

    ``scene``: the scene given to :func:`continuum.simulate.simulate`; a run whose
    ``time.dt`` the error control reduced (note ``time_dt_reduced``) reports with the
    reduced step, as its summary does. Besides the summary's numbers: ``model`` (the
    summary's), ``time_stepping`` (``dt`` [s], ``accuracy``, ``integrator``) and
    ``energy_check`` (the summary's ``energy.check``,
    :func:`continuum.output.energy_check`: the gap against its expected size at the run's
    mean step; its note, when exceeded, is among the summary's ``notes``).
    """
    summary = summary_of(scene, result)
    scene = scene_that_ran(scene, result)
    sim = {k: summary[k] for k in ("status", "stop_reason", "steps", "newton_iterations",
                                   "wall_s", "t_final")}
    sim.update(velocity=summary["front"]["velocity"], width=summary["front"]["width"],
               velocity_profile=summary["front"]["velocity_profile"],
               monitors=summary["monitors"], notes=summary.get("notes", []),
               velocity_error_estimate=summary["front"].get("velocity_error_estimate"),
               energy_balance=summary["energy"].get("balance"))
    sim.update(model=summary["model"],
               time_stepping={"dt": scene.time.dt, "accuracy": scene.solver.accuracy,
                              "integrator": scene.solver.integrator},
               energy_check=summary["energy"]["check"])
    return sim
