r"""Design targets for ``samm design``: what to optimise, over which wells, to what tolerance.

A target file (TOML) names a base scene, the design variables, the objective with its
tolerance, how to search and which design map turns the wells into cells::

    schema = 1
    name = "bend-1deg"
    scene = "../../scenes/bending.toml"   # relative to this file

    [overrides]                  # optional: scene keys replaced before the search
    "time.t_end" = 0.1           #   (dotted paths into the scene's tables)

    [[variables]]                # the open-state energy chi(eps_s) of a scene design
    design = "top"
    lo = 2300.0                  # [Pa]
    hi = 3600.0                  # [Pa]

    [family]                     # the quartic through a barrier point and an open well
    eps_b = 0.16752              #   (kind = "map", vary = "c", at = 0.55: the wells
    chi_b = 3886.1               #   of the [cells] map's cells along a line, the
    eps_s = 0.289                #   variables c / L)

    [objective]
    kind = "bend"                # steady bend angle of a bend_angle monitor [deg]
    target = 1.0
    tolerance = 0.01

    [search]
    method = "powell"            # "nelder-mead", "differential-evolution", "least-squares"
    max_evaluations = 40

    [cells]
    map = "../design_maps/results/paper_fig2e/design_map"   # a DesignMap stem
    material = "acetal-elastic"  # the scene's wells are this material's cells

The variable of a design is its value in the family (:mod:`pipelines.design_family`):
:math:`\chi(\varepsilon_s)` of :class:`QuarticFamily`, a cell dimension over L of
:class:`MapFamily` (docs/design.md says when each). A design named by a grading's
``start`` or ``end`` makes that grading's end point a variable; one named by a region (a
branch, a band) that region's well; ``"<region>.layer<j>"`` one layer of a layered
grading, which then becomes one region per layer (as it does for a map family, whose
layers are members of their own). Every key is checked against a fixed set
and every value against its range before any simulation: :class:`DesignError` names the
key (``variables[0].hi``) and the range.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from continuum.scene import Scene, SceneError, load_scene, scene_from_dict
from fitting import DoubleWell
from fitting.maps import DesignMap
from pipelines.design_cells import blend_wells, layer_links, split_layers
from pipelines.design_family import FAMILIES, MapFamily, QuarticFamily
from pipelines.design_objectives import OBJECTIVES, Objective
from pipelines.design_readers import DesignError, number, text

__all__ = [
    "METHODS",
    "SCHEMA",
    "CellsSpec",
    "DesignTarget",
    "Family",
    "MapFamily",
    "QuarticFamily",
    "SearchSpec",
    "Variable",
    "load_target",
]

SCHEMA = 1
METHODS = ("powell", "nelder-mead", "differential-evolution", "least-squares")
_TOP_KEYS = {"schema", "name", "scene", "overrides", "variables", "family", "objective",
             "search", "cells"}


def _keys(t: Any, allowed: set[str], where: str) -> dict[str, Any]:
    if not isinstance(t, dict):
        raise DesignError(f"{where}: expected a table, got {t!r}")
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise DesignError(f"{where}: unknown key(s) {unknown}; allowed keys are "
                          f"{sorted(allowed)}")
    return t


# -- the family ---------------------------------------------------------------------------
Family = QuarticFamily | MapFamily


def _family(t: Any, cells: CellsSpec) -> Family:
    """Read ``[family]``: the paper's quartic (default) or a design map's line."""
    t = _keys(t, {"kind", "eps_b", "chi_b", "eps_s", "vary", "at"}, "family")
    kind = text(t, "kind", "family", tuple(FAMILIES), default="quartic")
    if kind == "quartic":
        _keys(t, {"kind", "eps_b", "chi_b", "eps_s"}, "family (kind = 'quartic')")
        d = QuarticFamily()
        eps_b = number(t, "eps_b", "family", lo=0.0, hi=1.0, open_lo=True, default=d.eps_b)
        eps_s = number(t, "eps_s", "family", lo=eps_b, hi=1.0, open_lo=True, default=d.eps_s)
        chi_b = number(t, "chi_b", "family", lo=0.0, open_lo=True, default=d.chi_b)
        return QuarticFamily(eps_b=eps_b, chi_b=chi_b, eps_s=eps_s)
    _keys(t, {"kind", "vary", "at"}, "family (kind = 'map')")
    if cells.map is None:
        raise DesignError("family.kind = 'map': needs the design map of [cells] (cells.map)")
    dmap = DesignMap.load(cells.map)
    vary = text(t, "vary", "family", (dmap.x.name, dmap.y.name), default=dmap.y.name)
    at = number(t, "at", "family", lo=0.0, open_lo=True)
    try:
        return MapFamily.from_map(dmap, cells.map, at=at, chi_scale=cells.chi_scale, vary=vary)
    except ValueError as exc:
        raise DesignError(str(exc)) from exc


# -- variables, search, cells ---------------------------------------------------------------
@dataclass(frozen=True)
class Variable:
    """One design variable: the family value (``unit``) of the scene design ``design``."""

    design: str
    lo: float
    hi: float
    start: float
    unit: str = QuarticFamily.unit

    @property
    def name(self) -> str:
        """Label (the design's name)."""
        return self.design

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"design": self.design, "lo": self.lo, "hi": self.hi, "start": self.start,
                "unit": self.unit}


def _designs_used(scene: Scene) -> set[str]:
    used = set()
    for reg in (scene.material, *scene.regions):
        if reg.design:
            used.add(reg.design)
        if reg.grading is not None:
            used |= {reg.grading.start, reg.grading.end}
    return used


def _variables(items: Any, scene: Scene, family: Family, layers: dict[str, DoubleWell]
               ) -> tuple[Variable, ...]:
    """The ``[[variables]]``: designs the scene uses, or layers (``layers``: their wells)."""
    if not isinstance(items, list) or not items:
        raise DesignError("variables: expected an array of tables [[variables]] (at least one)")
    try:
        lo_f, hi_f = family.admissible()
    except ValueError as exc:
        raise DesignError(str(exc)) from exc
    used = _designs_used(scene)
    out: list[Variable] = []
    for i, t in enumerate(items):
        where = f"variables[{i}]"
        _keys(t, {"design", "lo", "hi", "start"}, where)
        d = text(t, "design", where)
        if d not in scene.designs and d not in layers:
            raise DesignError(f"{where}.design: the scene has no design {d!r}; its designs "
                              f"are {sorted(scene.designs)}, its layers {sorted(layers)}")
        if d not in used and d not in layers:
            raise DesignError(f"{where}.design: no region or grading of the scene uses "
                              f"{d!r}; used designs are {sorted(used)}")
        if any(v.design == d for v in out):
            raise DesignError(f"{where}.design: {d!r} is already a variable")
        rng = dict(lo=lo_f, hi=hi_f)
        lo = number(t, "lo", where, **rng, default=lo_f)
        hi = number(t, "hi", where, **rng, default=hi_f)
        if not hi > lo:
            raise DesignError(f"{where}.hi: must be > {where}.lo = {lo:g}, got {hi:g}")
        own = family.value_of(scene.designs[d] if d in scene.designs else layers[d])
        dflt = min(max(own, lo), hi) if math.isfinite(own) else 0.5 * (lo + hi)
        start = number(t, "start", where, lo=lo, hi=hi, default=dflt)
        out.append(Variable(d, lo, hi, start, family.unit))
    return tuple(out)


def _fixed_values(scene: Scene, family: Family, names: set[str]) -> dict[str, float]:
    """A map family's value of every used design that is not a variable (its projection)."""
    if family.linear:
        return {}
    lo, hi = family.admissible()
    out = {}
    for d in sorted(_designs_used(scene) - names):
        v = family.value_of(scene.designs[d])
        if not math.isfinite(v):
            chi_s = scene.designs[d].features.chi_s
            raise DesignError(f"scene design {d!r}: no member of the family has its chi(eps_s) "
                              f"= {chi_s} Pa (the family spans {family.unit} in [{lo:g}, "
                              f"{hi:g}], chi(eps_s) in [{family.well(lo).features.chi_s:.1f}, "
                              f"{family.well(hi).features.chi_s:.1f}] Pa); make it a variable "
                              "or change the scene")
        out[d] = v
    return out


def _split(scene: Scene, family: Family, names: set[str]
           ) -> tuple[Scene, dict[str, tuple[str, str, float]]]:
    """The scene with its layered gradings as layer regions, when the design needs them.

    A nonlinear family needs one member per layer, and a variable that names a layer
    needs that layer as a design of its own; otherwise the scene stays as it is. Returns
    the scene and, per layer design, ``(start design, end design, fraction)``.
    """
    links = layer_links(scene)
    if family.linear and not names & set(links):
        return scene, {}
    if not family.linear:
        for i, reg in enumerate((scene.material, *scene.regions)):
            g = reg.grading
            if g is not None and (g.layers < 2 or g.sections >= 2):
                where = "material" if i == 0 else (reg.name or f"regions[{i - 1}]")
                raise DesignError(f"{where}.grading: a family of cells (family.kind = 'map') "
                                  "needs a layered grading (layers >= 2, no sections): one "
                                  "cell per layer")
    return split_layers(scene), links


@dataclass(frozen=True)
class SearchSpec:
    """How to search: the scipy method, the evaluation budget, parallel workers, a seed."""

    method: str = "powell"
    max_evaluations: int = 60
    workers: int = 2
    seed: int = 0

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> SearchSpec:
        """Read ``[search]``."""
        _keys(t, {"method", "max_evaluations", "workers", "seed"}, "search")
        return cls(method=text(t, "method", "search", METHODS, default="powell"),
                   max_evaluations=int(number(t, "max_evaluations", "search", lo=1, hi=10000,
                                              default=60, integer=True)),
                   workers=int(number(t, "workers", "search", lo=1, hi=256, default=2,
                                      integer=True)),
                   seed=int(number(t, "seed", "search", lo=0, hi=2**31 - 1, default=0,
                                   integer=True)))

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"method": self.method, "max_evaluations": self.max_evaluations,
                "workers": self.workers, "seed": self.seed}


CELL_MESH_KEYS = ("h_hinge", "h_max", "h_corner")


@dataclass(frozen=True)
class CellsSpec:
    """From wells to cells: the design map, the energy scale and the closed loop's mesh.

    Attributes
    ----------
    map
        Stem of a :class:`fitting.maps.DesignMap` over two cell dimensions (``None``: no
        cells, no closed loop).
    chi_scale
        Scene chi per map chi (= W / 3 of the map's cells) [-]: a neo-Hookean cell's
        energies scale with E at fixed geometry (docs/homogenisation.md), so the scene's
        wells are the map's cells cut from a material ``chi_scale`` times stiffer.
    material
        The material whose cells the scene's wells are (gives ``chi_scale`` as the ratio
        of Young's moduli), or ``""`` when ``chi_scale`` was given.
    mesh
        Overrides of the map's own cell mesh for the closed loop (``h_hinge``, ``h_max``,
        ``h_corner``); empty: the cells are computed exactly as the map's points were.
    """

    map: Path | None = None
    chi_scale: float = 1.0
    material: str = ""
    mesh: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_table(cls, t: dict[str, Any], base: Path) -> CellsSpec:
        """Read ``[cells]`` (``map`` relative to the target file)."""
        from cellfea.materials.material import PRESETS, Material

        _keys(t, {"map", "chi_scale", "material", "mesh"}, "cells")
        if "map" not in t:
            return cls()
        stem = Path(text(t, "map", "cells"))
        stem = stem if stem.is_absolute() else base / stem
        stem = stem.with_suffix("") if stem.suffix in (".json", ".npz") else stem
        for suffix in (".json", ".npz"):
            if not stem.with_name(stem.name + suffix).is_file():
                raise DesignError(f"cells.map: no design map {str(stem)!r} (need "
                                  f"{stem.name}.json and {stem.name}.npz; samm design-map "
                                  "writes them)")
        if "chi_scale" in t and "material" in t:
            raise DesignError("cells: give chi_scale or material, not both")
        material = ""
        if "chi_scale" in t:
            k = number(t, "chi_scale", "cells", lo=0.0, open_lo=True)
        else:
            material = text(t, "material", "cells", tuple(p for p in PRESETS if p != "acetal"),
                            default="acetal-elastic")
            k = float(Material.preset(material).E) / _map_material_E(stem)
        mesh_t = _keys(t.get("mesh", {}), set(CELL_MESH_KEYS), "cells.mesh")
        mesh = {k2: number(mesh_t, k2, "cells.mesh", lo=0.0, open_lo=True) for k2 in mesh_t}
        return cls(map=stem, chi_scale=k, material=material, mesh=mesh)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"map": None if self.map is None else str(self.map),
                "chi_scale": self.chi_scale, "material": self.material or None,
                "mesh": dict(self.mesh)}


def _map_material_E(stem: Path) -> float:
    import json

    from cellfea.materials.material import Material

    fixed = json.loads(stem.with_name(stem.name + ".json").read_text()).get("fixed", {})
    name = fixed.get("material", "latex")
    if not isinstance(name, str):
        raise DesignError(f"cells.map: the map's material {name!r} is not a preset; give "
                          "cells.chi_scale")
    return float(Material.preset(name).E)


# -- the target -----------------------------------------------------------------------------
@dataclass(frozen=True)
class DesignTarget:
    """A checked target file: the base scene, variables, family, objective, search, cells.

    Attributes
    ----------
    scene
        The base scene, overrides applied; its layered gradings are layer regions when
        the family is not linear or a variable names a layer (``layers``).
    fixed
        The family value of every design the scene uses that is not a variable (a
        nonlinear family only: the member with the design's chi(eps_s)).
    layers
        Per layer design of a split grading: ``(start design, end design, fraction)``.
    """

    name: str
    scene: Scene
    variables: tuple[Variable, ...]
    family: Family
    objective: Objective
    search: SearchSpec
    cells: CellsSpec
    source: str = ""
    overrides: dict[str, Any] = field(default_factory=dict)
    fixed: dict[str, float] = field(default_factory=dict)
    layers: dict[str, tuple[str, str, float]] = field(default_factory=dict)

    def values(self, x: Sequence[float]) -> dict[str, float]:
        """The family value of every design the family sets, for the variables ``x``.

        Variables and fixed designs, and for a nonlinear family every layer that is not a
        variable: its value blended linearly between its grading's end designs.
        """
        vals = dict(self.fixed)
        vals.update({v.design: float(xi) for v, xi in zip(self.variables, x, strict=True)})
        if not self.family.linear:
            for name, (a, b, s) in self.layers.items():
                if name not in vals:
                    vals[name] = (1.0 - s) * vals[a] + s * vals[b]
        return vals

    def wells(self, x: Sequence[float]) -> dict[str, DoubleWell]:
        """Every design the variables ``x`` set: the family's members, blended layers."""
        designs = {d: self.family.well(v, name=d) for d, v in self.values(x).items()}
        if self.family.linear:  # a coefficient blend of members is a member
            names = {v.design for v in self.variables}
            for name, (a, b, s) in self.layers.items():
                if name not in names:
                    designs[name] = blend_wells(designs.get(a, self.scene.designs[a]),
                                                designs.get(b, self.scene.designs[b]), s,
                                                name=name)
        return designs

    def to_dict(self) -> dict[str, Any]:
        """JSON form (design.json's ``target``), the scene by its file."""
        return {"name": self.name, "source": self.source, "scene": self.scene.source,
                "overrides": dict(self.overrides),
                "variables": [v.to_dict() for v in self.variables],
                "family": self.family.to_dict(), "fixed": dict(self.fixed),
                "layers": {k: list(v) for k, v in self.layers.items()},
                "objective": self.objective.to_dict(),
                "search": self.search.to_dict(), "cells": self.cells.to_dict()}


def _apply_overrides(scene: Scene, over: Any) -> Scene:
    """The scene with dotted keys (``"time.t_end"``) replaced, checked by the scene reader."""
    _keys(over, set(over) if isinstance(over, dict) else set(), "overrides")
    if not over:
        return scene
    d = scene.to_dict()
    for key, value in over.items():
        parts = key.split(".")
        node = d
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise DesignError(f"overrides.{key}: the scene has no table {p!r} there")
            node = node[p]
        node[parts[-1]] = value
    try:
        return replace(scene_from_dict(d, source=scene.source), source=scene.source)
    except SceneError as exc:
        raise DesignError(f"overrides: the scene does not accept them: {exc}") from exc


def load_target(path: str | Path) -> DesignTarget:
    """Read and check a target file; every error is a :class:`DesignError` naming its key."""
    path = Path(path)
    if not path.is_file():
        raise DesignError(f"target: no such file {str(path)!r}")
    try:
        t = tomllib.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise DesignError(f"target {path}: not valid TOML: {exc}") from exc
    _keys(t, _TOP_KEYS, "target")
    if t.get("schema") != SCHEMA:
        raise DesignError(f"schema: this samm reads schema = {SCHEMA}, got {t.get('schema')!r}")
    name = text(t, "name", "target", default=path.stem)
    scene_path = Path(text(t, "scene", "target"))
    scene_path = scene_path if scene_path.is_absolute() else path.parent / scene_path
    try:
        scene = load_scene(scene_path)
    except SceneError as exc:
        raise DesignError(f"scene: {exc}") from exc
    over = t.get("overrides", {})
    scene = _apply_overrides(scene, over)
    cells = CellsSpec.from_table(t.get("cells", {}), path.parent)
    family = _family(t.get("family", {}), cells)
    items = t.get("variables")
    names = {it.get("design") for it in items if isinstance(it, dict)} \
        if isinstance(items, list) else set()
    links = layer_links(scene)
    layer_wells = {k: split_layers(scene).designs[k] for k in links} if links else {}
    variables = _variables(items, scene, family, layer_wells)
    fixed = _fixed_values(scene, family, names)
    scene, layers = _split(scene, family, names)
    if "objective" not in t:
        raise DesignError("objective: required table missing ([objective] kind = ...)")
    obj_t = t["objective"]
    if not isinstance(obj_t, dict):
        raise DesignError(f"objective: expected a table, got {obj_t!r}")
    kind = text(obj_t, "kind", "objective", tuple(OBJECTIVES))
    try:
        objective = OBJECTIVES[kind].from_table(obj_t, scene)
    except ValueError as exc:  # the objective's own checks
        raise DesignError(str(exc)) from exc
    if objective.window and len(variables) != 1:
        raise DesignError(f"objective.kind = {kind!r} searches the window of one variable; "
                          f"got {len(variables)} variables")
    search = SearchSpec.from_table(t.get("search", {}))
    if objective.window and search.max_evaluations < 7:
        raise DesignError(f"search.max_evaluations: the window search of a logic table needs "
                          f"at least 7 (5 samples, the start, the middle), got "
                          f"{search.max_evaluations}")
    return DesignTarget(name=name, scene=scene, variables=variables, family=family,
                        objective=objective, search=search, cells=cells, source=str(path),
                        overrides=dict(over), fixed=fixed, layers=layers)
