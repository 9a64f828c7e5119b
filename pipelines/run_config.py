"""Reading a fit-and-simulate pipeline file (`samm run`) into a :class:`Pipeline`.

A :class:`Pipeline` holds the checked ``[[cells]]`` entries (:class:`CellEntry`, one
:class:`CellSource` each), the ``[handover]`` table (:class:`HandoverSpec`) and the
``[scene]`` table as read: the scene is read into a :class:`continuum.scene.Scene` once
the cells are known (:mod:`pipelines.run_handover`).
"""

from __future__ import annotations

import dataclasses
import logging
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from continuum.scene import ModelKind
from fitting.fit import FitSpec
from fitting.io import check_keys

logger = logging.getLogger(__name__)

SCHEMA = 1
FEA_KEYS = ("geometry", "material", "eps_max", "backward", "eps_min_backward", "mesh", "solver")
DEFAULT_FIT: dict[str, Any] = {}  # FitSpec(): method auto, chosen by the error on the curve
SAFE_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")  # cell names are folder names under --out


class PipelineError(ValueError):
    """A pipeline file that cannot be run; the message names the key."""


class CellSource(StrEnum):
    """Where a ``[[cells]]`` entry's double well comes from (its one source key)."""

    GEOMETRY = "geometry"  #: the cell FEA of a cell geometry
    CURVE = "curve"  #: an EnergyCurve or an eps_vol, W table
    QUARTIC = "quartic"  #: chi's quartic coefficients [c2, c3, c4] [Pa]
    COEFFS = "coeffs"  #: chi's coefficients [c2, c3, ...] [Pa]
    FILE = "file"  #: a DoubleWell JSON file

    @property
    def fitted(self) -> bool:
        """A source with a curve, which the pipeline fits (``geometry``, ``curve``)."""
        return self in (CellSource.GEOMETRY, CellSource.CURVE)


class MuState(StrEnum):
    """Which state's Eq. 5 mu the cells hand the scene."""

    OPEN = "open"  #: the open well (the structure starts open)
    CLOSED = "closed"  #: the closed state

    @property
    def other(self) -> MuState:
        """The other state."""
        return MuState.CLOSED if self is MuState.OPEN else MuState.OPEN


MU_STATES = tuple(s.value for s in MuState)
MODEL_KINDS = tuple(k.value for k in ModelKind)


@dataclass(frozen=True)
class HandoverSpec:
    """The ``[handover]`` table: what the cells hand the scene besides chi.

    Attributes
    ----------
    mu
        Which state's Eq. 5 mu (:class:`MuState`, default open: the structure starts open).
    model
        The structure model when the scene's ``[model]`` names none
        (:class:`continuum.scene.ModelKind`): the lattice of the cells (default,
        ``cell_size = L``) or Eq. 5 on the scene's mesh (with ``length = L``: the length
        model).
    length
        Hand the cells' size ``L`` to that model when the scene does not give one.
    compare_mu
        Also simulate with the other state's mu (``simulation_<state>/``) and report the
        difference.
    """

    mu: MuState = MuState.OPEN
    length: bool = True
    compare_mu: bool = False
    model: ModelKind = ModelKind.LATTICE

    @classmethod
    def from_table(cls, t: Any) -> HandoverSpec:
        """Read and check ``[handover]``; the message names the key and its range."""
        check_keys(t, {f.name for f in dataclasses.fields(cls)}, "handover", PipelineError)
        d = cls()
        mu, model = t.get("mu", d.mu.value), t.get("model", d.model.value)
        if mu not in MU_STATES:
            raise PipelineError(f"handover.mu: one of {list(MU_STATES)}, got {mu!r}")
        if model not in MODEL_KINDS:
            raise PipelineError(f"handover.model: one of {list(MODEL_KINDS)}, got {model!r}")
        flags = {k: t.get(k, getattr(d, k)) for k in ("length", "compare_mu")}
        for k, v in flags.items():
            if not isinstance(v, bool):
                raise PipelineError(f"handover.{k}: true or false, got {v!r}")
        return cls(mu=MuState(mu), model=ModelKind(model), **flags)


@dataclass(frozen=True)
class CellEntry:
    """One checked ``[[cells]]`` entry.

    Attributes
    ----------
    name
        The cell's name (also its folder ``cells/NAME``).
    source
        Which source key it gives (:class:`CellSource`).
    value
        That key's value: the geometry table, the curve or file path (as written, relative
        to the pipeline file), or the coefficient list [Pa].
    fit
        How its curve is fitted (cells with a curve; the default :class:`FitSpec`), else
        ``None``.
    fea
        A ``geometry`` cell's other FEA keys as given (``material``, ``eps_max``,
        ``backward``, ``eps_min_backward``, ``mesh``, ``solver``).
    """

    name: str
    source: CellSource
    value: Any
    fit: FitSpec | None = None
    fea: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_table(cls, c: Any, where: str) -> CellEntry:
        """Read and check one ``[[cells]]`` table (``where``: ``cells[i]``)."""
        check_keys(c, {"name", "fit", *(s.value for s in CellSource), *FEA_KEYS}, where,
                   PipelineError)
        name = c.get("name")
        if not isinstance(name, str) or not name:
            raise PipelineError(f"{where}.name: required (a string)")
        if not SAFE_NAME.fullmatch(name) or set(name) == {"."}:
            raise PipelineError(f"{where}.name: {name!r} names the folder cells/NAME, so it "
                                "may hold only letters, digits, '_', '-' and '.' (no path "
                                "separators, not '.' or '..'), at most 64 characters")
        given = [s.value for s in CellSource if s.value in c]
        if len(given) != 1:
            raise PipelineError(f"{where}: give exactly one of {list(CELL_SOURCES)}; got {given}")
        source = CellSource(given[0])
        extra = sorted((set(c) & set(FEA_KEYS)) - {"geometry"})
        if source is not CellSource.GEOMETRY and extra:
            raise PipelineError(f"{where}: key(s) {extra} apply only to cells with 'geometry'")
        if "fit" in c and not source.fitted:
            raise PipelineError(f"{where}.fit: applies only to cells with 'geometry' or "
                                f"'curve' (a {source.value!r} cell is not fitted)")
        spec = check_fit(c.get("fit", DEFAULT_FIT), f"{where}.fit") if source.fitted else None
        return cls(name=name, source=source, value=c[source.value], fit=spec,
                   fea={k: c[k] for k in FEA_KEYS if k in c and k != "geometry"})


CELL_SOURCES = tuple(s.value for s in CellSource)


@dataclass(frozen=True)
class Pipeline:
    """A checked pipeline file.

    Attributes
    ----------
    path
        The file (relative paths in it resolve next to it).
    name
        ``name``, else the file's stem.
    cells
        The ``[[cells]]`` entries, in order.
    scene
        The ``[scene]`` table as read; its ``designs.NAME = {cell = "..."}`` entries name
        cells (:attr:`design_cells`). Read into a scene by
        :func:`pipelines.run_handover.build_scene`.
    handover
        The ``[handover]`` table.
    """

    path: Path
    name: str
    cells: tuple[CellEntry, ...]
    scene: Mapping[str, Any]
    handover: HandoverSpec

    @property
    def base(self) -> Path:
        """The folder relative paths resolve in."""
        return self.path.parent

    @property
    def design_cells(self) -> dict[str, str]:
        """``{design name: cell name}`` of the scene's designs that name a cell."""
        return {dn: d["cell"] for dn, d in self.scene.get("designs", {}).items()
                if isinstance(d, dict) and "cell" in d}


def default_pipeline_path() -> Path:
    """The built-in pipeline (three FEA cells into a graded strip, plus the paper's quartic)."""
    return Path(str(resources.files("pipelines") / "data" / "fit_and_simulate.toml"))


# -- reading -------------------------------------------------------------------------------
def load_pipeline(path: Path) -> Pipeline:
    """Read and check a pipeline file (keys and sources; the scene is checked when built)."""
    if not path.is_file():
        raise PipelineError(f"pipeline: no such file {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"pipeline {path}: not valid TOML: {exc}") from exc
    check_keys(data, {"schema", "name", "cells", "scene", "handover"}, "pipeline", PipelineError)
    if data.get("schema") != SCHEMA:
        raise PipelineError(f"schema: this samm reads schema = {SCHEMA}, got "
                            f"{data.get('schema')!r}")
    tables = data.get("cells")
    if not isinstance(tables, list) or not tables:
        raise PipelineError("cells: give at least one [[cells]] entry")
    cells: list[CellEntry] = []
    for i, c in enumerate(tables):
        cell = CellEntry.from_table(c, f"cells[{i}]")
        if any(e.name == cell.name for e in cells):
            raise PipelineError(f"cells[{i}].name: duplicate cell name {cell.name!r}")
        cells.append(cell)
    if "scene" not in data:
        raise PipelineError("scene: required table missing")
    names = {c.name for c in cells}
    handover = HandoverSpec.from_table(data.get("handover", {}))
    for dn, d in data["scene"].get("designs", {}).items():
        if isinstance(d, dict) and "cell" in d:
            check_keys(d, {"cell"}, f"scene.designs.{dn}", PipelineError)
            if d["cell"] not in names:
                raise PipelineError(f"scene.designs.{dn}.cell: unknown cell {d['cell']!r}; "
                                    f"cells are {sorted(names)}")
    return Pipeline(path=path, name=data.get("name", path.stem), cells=tuple(cells),
                    scene=data["scene"], handover=handover)


def check_fit(fit: Any, where: str) -> FitSpec:
    """The :class:`~fitting.spec.FitSpec` of a ``fit`` table (as ``samm fit``'s options).

    The message of a bad table names the key (``where.key``) and its range.
    """
    if not isinstance(fit, dict):
        raise PipelineError(f"{where}: expected a table such as {{method = \"auto\"}}, got "
                            f"{type(fit).__name__}")
    check_keys(fit, {f.name for f in dataclasses.fields(FitSpec)}, where, PipelineError)
    try:
        return FitSpec.from_dict(dict(fit))
    except ValueError as exc:
        raise PipelineError(f"{where}.{exc}") from exc
