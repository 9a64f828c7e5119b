"""Reading a fit-and-simulate pipeline file (`samm run`): keys, sources, fit tables, hand-over."""

from __future__ import annotations

import dataclasses
import logging
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from fitting.fit import FitSpec
from fitting.io import check_keys

logger = logging.getLogger(__name__)

SCHEMA = 1
_FEA_KEYS = {"geometry", "material", "eps_max", "backward", "eps_min_backward", "mesh", "solver"}
_SOURCES = ("geometry", "curve", "quartic", "coeffs", "file")
DEFAULT_FIT: dict[str, Any] = {}  # FitSpec(): method auto, chosen by the error on the curve


SAFE_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")  # cell names are folder names under --out


class PipelineError(ValueError):
    """A pipeline file that cannot be run; the message names the key."""


def default_pipeline_path() -> Path:
    """The built-in pipeline (three FEA cells into a graded strip, plus the paper's quartic)."""
    return Path(str(resources.files("pipelines") / "data" / "fit_and_simulate.toml"))


# -- reading -------------------------------------------------------------------------------
def _check_keys(t: Any, allowed: set[str], where: str) -> None:
    check_keys(t, allowed, where, PipelineError)


def load_pipeline(path: Path) -> dict[str, Any]:
    """Read and check a pipeline file (keys and sources; the scene is checked when built)."""
    if not path.is_file():
        raise PipelineError(f"pipeline: no such file {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"pipeline {path}: not valid TOML: {exc}") from exc
    _check_keys(data, {"schema", "name", "cells", "scene", "handover"}, "pipeline")
    if data.get("schema") != SCHEMA:
        raise PipelineError(f"schema: this samm reads schema = {SCHEMA}, got "
                            f"{data.get('schema')!r}")
    cells = data.get("cells")
    if not isinstance(cells, list) or not cells:
        raise PipelineError("cells: give at least one [[cells]] entry")
    names = set()
    for i, c in enumerate(cells):
        where = f"cells[{i}]"
        _check_keys(c, {"name", "fit", *_SOURCES, *_FEA_KEYS}, where)
        name = c.get("name")
        if not isinstance(name, str) or not name:
            raise PipelineError(f"{where}.name: required (a string)")
        if not SAFE_NAME.fullmatch(name) or set(name) == {"."}:
            raise PipelineError(f"{where}.name: {name!r} names the folder cells/NAME, so it "
                                "may hold only letters, digits, '_', '-' and '.' (no path "
                                "separators, not '.' or '..'), at most 64 characters")
        if name in names:
            raise PipelineError(f"{where}.name: duplicate cell name {name!r}")
        names.add(name)
        given = [k for k in _SOURCES if k in c]
        if len(given) != 1:
            raise PipelineError(f"{where}: give exactly one of {list(_SOURCES)}; got {given}")
        extra = sorted((set(c) & _FEA_KEYS) - {"geometry"})
        if given[0] != "geometry" and extra:
            raise PipelineError(f"{where}: key(s) {extra} apply only to cells with 'geometry'")
        if "fit" in c:
            if given[0] not in ("geometry", "curve"):
                raise PipelineError(f"{where}.fit: applies only to cells with 'geometry' or "
                                    f"'curve' (a {given[0]!r} cell is not fitted)")
            _check_fit(c["fit"], f"{where}.fit")
    if "scene" not in data:
        raise PipelineError("scene: required table missing")
    data["handover"] = _check_handover(data.get("handover", {}))
    for dn, d in data["scene"].get("designs", {}).items():
        if isinstance(d, dict) and "cell" in d:
            _check_keys(d, {"cell"}, f"scene.designs.{dn}")
            if d["cell"] not in names:
                raise PipelineError(f"scene.designs.{dn}.cell: unknown cell {d['cell']!r}; "
                                    f"cells are {sorted(names)}")
    return data


def _check_fit(fit: Any, where: str) -> dict[str, Any]:
    """Check a ``fit`` table; returns it with the defaults filled in.

    Its keys are the fields of :class:`fitting.spec.FitSpec`, as ``samm fit``'s options.
    """
    if not isinstance(fit, dict):
        raise PipelineError(f"{where}: expected a table such as {{method = \"auto\"}}, got "
                            f"{type(fit).__name__}")
    _check_keys(fit, {f.name for f in dataclasses.fields(FitSpec)}, where)
    try:
        spec = FitSpec.from_dict(dict(fit))
    except ValueError as exc:
        raise PipelineError(f"{where}.{exc}") from exc
    return spec.to_dict()


MU_STATES = ("open", "closed")
MODEL_KINDS = ("lattice", "continuum")
HANDOVER_DEFAULTS: dict[str, Any] = {"mu": "open", "length": True, "compare_mu": False,
                                     "model": "lattice"}


def _check_handover(t: Any) -> dict[str, Any]:
    """The ``[handover]`` table with its defaults (:data:`HANDOVER_DEFAULTS`).

    ``mu``: which state's Eq. 5 mu the cells hand over (``"open"``: the structure starts
    open; ``"closed"``); ``model``: the structure model when the scene's ``[model]``
    names none (``"lattice"``, the default: the lattice of the cells, ``cell_size = L``;
    ``"continuum"``: Eq. 5 on the scene's mesh, with ``length = L`` the length model);
    ``length``: hand the cells' size ``L`` to that model when the scene does not give
    one; ``compare_mu``: also simulate with the other state's mu
    (``simulation_<state>/``) and report the difference.
    """
    _check_keys(t, set(HANDOVER_DEFAULTS), "handover")
    h = {**HANDOVER_DEFAULTS, **t}
    if h["mu"] not in MU_STATES:
        raise PipelineError(f"handover.mu: one of {list(MU_STATES)}, got {h['mu']!r}")
    if h["model"] not in MODEL_KINDS:
        raise PipelineError(f"handover.model: one of {list(MODEL_KINDS)}, got {h['model']!r}")
    for k in ("length", "compare_mu"):
        if not isinstance(h[k], bool):
            raise PipelineError(f"handover.{k}: true or false, got {h[k]!r}")
    return h
