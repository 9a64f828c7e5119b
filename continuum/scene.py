"""Scenes: one continuum simulation described in a TOML file (SI units).

``load_scene(path)`` reads the file with :mod:`tomllib` into frozen dataclasses. Every
table accepts a fixed set of keys: an unknown key or a value out of range raises
:class:`SceneError` naming the key (as ``table.key``) and the allowed range, before any
mesh is built. ``Scene.to_dict()`` gives back a table that loads to an equal scene.

Minimal scene::

    schema = 1
    name = "strip"
    [geometry]
    kind = "rectangle"
    length = 3.0
    width = 0.3
    mesh_size = 0.025
    [designs.paper]
    quartic = [585000.0, -3677630.0, 6041910.0]
    [material]
    design = "paper"
    mu = 1.0e6
    beta = 200.0
    [impact]
    x_max = 0.3
    [time]
    dt = 1.0e-3
    t_end = 0.5
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from continuum.scene_readers import SceneError, check_keys
from continuum.scene_run import (
    DEFAULT_MAX_ELEMENTS,
    Logic,
    Model,
    ModelKind,
    Monitor,
    Output,
    Solver,
    Stop,
    TimeSpec,
)
from continuum.scene_run import MONITOR_KINDS as MONITOR_KINDS
from continuum.scene_shapes import Box, Defect, Geometry, Grading, Region
from fitting import DoubleWell, DoubleWellError

__all__ = [
    "DEFAULT_MAX_ELEMENTS",
    "SCHEMA",
    "Box",
    "Defect",
    "Geometry",
    "Grading",
    "Logic",
    "Model",
    "ModelKind",
    "Monitor",
    "Output",
    "Region",
    "Scene",
    "SceneError",
    "Solver",
    "Stop",
    "TimeSpec",
    "load_scene",
    "scene_from_dict",
]

SCHEMA = 1


# -- the scene -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Scene:
    """A continuum simulation: geometry, designs, material regions, impact, time, stops, output."""

    name: str
    geometry: Geometry
    designs: dict[str, DoubleWell]
    material: Region
    time: TimeSpec
    regions: tuple[Region, ...] = ()
    impact: tuple[Box, ...] = ()
    defects: tuple[Defect, ...] = ()
    monitors: tuple[Monitor, ...] = ()
    stop: Stop = field(default_factory=Stop)
    output: Output = field(default_factory=Output)
    solver: Solver = field(default_factory=Solver)
    logic: Logic | None = None
    model: Model = field(default_factory=Model)
    source: str = ""  # file the scene was read from ("" when built in code)

    def __post_init__(self) -> None:
        for i, reg in enumerate((self.material, *self.regions)):
            where = "material" if i == 0 else f"regions[{i - 1}]"
            names = [reg.design] if reg.design else []
            if reg.grading is not None:
                names += [reg.grading.start, reg.grading.end]
            for n in names:
                if n not in self.designs:
                    raise SceneError(
                        f"{where}.design: unknown design {n!r}; defined designs are "
                        f"{sorted(self.designs)}"
                    )
        seen: dict[str, int] = {}
        for i, m in enumerate(self.monitors):
            name = m.name or f"{m.kind}{i}"  # as continuum.monitors names it
            if name in seen:
                raise SceneError(f"monitors[{i}].name: {name!r} is already the name of "
                                 f"monitors[{seen[name]}]; monitor names must be unique")
            seen[name] = i
        if self.model.lattice is not None:
            L = self.model.lattice.cell_size
            if self.geometry.mesher != "lattice" or self.geometry.mesh_size != L:
                raise SceneError("geometry: a lattice model's geometry has mesher = 'lattice' "
                                 f"and mesh_size = model.cell_size = {L:g} m "
                                 "(Geometry.from_table(table, model.lattice.cell_size))")
            for key in ("adapt_mesh", "front_size"):
                if getattr(self.solver, key) not in (None, False):
                    raise SceneError(f"solver.{key}: the lattice has no mesh to adapt (its "
                                     "elements are the cells); remove it, or use [model] "
                                     "kind = 'continuum'")
        elif self.geometry.mesher == "lattice":
            raise SceneError("model.kind: the geometry is a lattice of cells but [model] is "
                             "not kind = 'lattice'")
        if self.logic is not None:
            switched = [m.name for m in self.monitors if m.kind == "switched"]
            if self.logic.output not in switched:
                raise SceneError(f"logic.output: no switched monitor named "
                                 f"{self.logic.output!r}; switched monitors are {switched}")

    @property
    def rho_max(self) -> float:
        """Largest mass density of any region (0: overdamped everywhere)."""
        return max((r.rho or 0.0) for r in (self.material, *self.regions))

    def to_dict(self) -> dict[str, Any]:
        """A table that :func:`scene_from_dict` turns back into an equal scene."""
        d: dict[str, Any] = {
            "schema": SCHEMA,
            "name": self.name,
            "geometry": self.geometry.to_dict(),
            "designs": {k: _design_to_dict(v) for k, v in self.designs.items()},
            "material": self.material.to_dict(),
            "time": self.time.to_dict(),
            "stop": self.stop.to_dict(),
            "output": self.output.to_dict(),
            "solver": self.solver.to_dict(),
        }
        if self.regions:
            d["regions"] = [r.to_dict() for r in self.regions]
        if self.impact:
            d["impact"] = [b.to_dict() for b in self.impact]
        if self.defects:
            d["defects"] = [x.to_dict() for x in self.defects]
        if self.monitors:
            d["monitors"] = [m.to_dict() for m in self.monitors]
        if self.logic is not None:
            d["logic"] = self.logic.to_dict()
        if self.model != Model():
            d["model"] = self.model.to_dict()
        return d

    def dumps(self) -> str:
        """TOML text of :meth:`to_dict`."""
        import tomli_w

        return tomli_w.dumps(self.to_dict())


def _design_to_dict(dw: DoubleWell) -> dict[str, Any]:
    d: dict[str, Any] = {"coeffs": list(dw.coeffs)}
    if dw.allow_monostable:
        d["monostable"] = True
    return d


def _read_design(t: dict[str, Any], where: str, base_dir: Path | None) -> DoubleWell:
    check_keys(t, {"quartic", "coeffs", "file", "monostable"}, where)
    mono = t.get("monostable", False)
    if not isinstance(mono, bool):
        raise SceneError(f"{where}.monostable: expected true or false, got {mono!r}")
    given = [k for k in ("quartic", "coeffs", "file") if k in t]
    if len(given) != 1:
        raise SceneError(f"{where}: give exactly one of 'quartic', 'coeffs', 'file'; got {given}")
    key = given[0]
    try:
        if key == "file":
            path = Path(t["file"])
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            if not path.is_file():
                raise SceneError(f"{where}.file: no such DoubleWell file {str(path)!r}")
            try:
                dw = DoubleWell.load(path)
            except (OSError, ValueError, TypeError, KeyError, IndexError) as exc:
                raise SceneError(f"{where}.file: {str(path)!r} is not a DoubleWell JSON file "
                                 f"(samm fit writes one): {type(exc).__name__}: {exc}") from exc
            if dw.allow_monostable != mono:  # the scene decides, not the file: a file's
                # allow_monostable (samm fit writes one for a monostable curve) is ignored
                try:
                    dw = DoubleWell(dw.coeffs, allow_monostable=mono, name=dw.name,
                                    fit=dw.fit, domain=dw.domain)
                except DoubleWellError as exc:
                    raise SceneError(f"{where}.file {str(path)!r}: {exc}; the file's own "
                                     "allow_monostable does not count") from exc
            return dw
        vals = t[key]
        if key == "quartic" and (not isinstance(vals, list) or len(vals) != 3):
            raise SceneError(f"{where}.quartic: expected [c2, c3, c4] in Pa, got {vals!r}")
        if not isinstance(vals, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in vals
        ):
            raise SceneError(f"{where}.{key}: expected a list of numbers [Pa], got {vals!r}")
        return DoubleWell(tuple(float(v) for v in vals), allow_monostable=mono,
                          name=where.split(".")[-1])
    except DoubleWellError as exc:
        raise SceneError(f"{where}: {exc}") from exc


def scene_from_dict(data: dict[str, Any], base_dir: Path | None = None, source: str = "") -> Scene:
    """Build a :class:`Scene` from a parsed TOML table (relative files resolve in ``base_dir``)."""
    check_keys(data, {"schema", "name", "geometry", "designs", "material", "regions", "impact",
                       "defects", "monitors", "time", "stop", "output", "solver", "logic",
                       "model"},
                 "scene")
    if data.get("schema") != SCHEMA:
        raise SceneError(f"schema: this samm reads schema = {SCHEMA}, got {data.get('schema')!r}")
    model = Model.from_table(data.get("model", {}))  # the lattice decides the geometry's keys
    for key in ("geometry", "designs", "material", "time"):
        if key not in data:
            raise SceneError(f"{key}: required table missing")
        if key == "geometry":  # check the geometry's own keys before the next table
            geometry = Geometry.from_table(
                data["geometry"], None if model.lattice is None else model.lattice.cell_size)
    designs_t = data["designs"]
    check_keys(designs_t, set(designs_t), "designs")
    if not designs_t:
        raise SceneError("designs: define at least one design")
    designs = {n: _read_design(t, f"designs.{n}", base_dir) for n, t in designs_t.items()}
    regions = data.get("regions", [])
    if not isinstance(regions, list):
        raise SceneError("regions: expected an array of tables [[regions]]")
    impact = data.get("impact", [])
    impact_list = [impact] if isinstance(impact, dict) else impact
    defects = data.get("defects", [])
    name = data.get("name", "scene")
    if not isinstance(name, str):
        raise SceneError(f"name: expected a string, got {name!r}")
    return Scene(
        name=name,
        geometry=geometry,
        designs=designs,
        material=Region.from_table(data["material"], "material", base=True),
        regions=tuple(Region.from_table(r, f"regions[{i}]", base=False)
                      for i, r in enumerate(regions)),
        impact=tuple(Box.from_table(b, f"impact[{i}]" if len(impact_list) > 1 else "impact")
                     for i, b in enumerate(impact_list)),
        defects=tuple(Defect.from_table(x, f"defects[{i}]") for i, x in enumerate(defects)),
        monitors=tuple(Monitor.from_table(m, f"monitors[{i}]")
                       for i, m in enumerate(data.get("monitors", []))),
        time=TimeSpec.from_table(data["time"]),
        stop=Stop.from_table(data.get("stop", {})),
        output=Output.from_table(data.get("output", {})),
        solver=Solver.from_table(data.get("solver", {})),
        logic=Logic.from_table(data["logic"]) if "logic" in data else None,
        model=model,
        source=source,
    )


def load_scene(path: str | Path) -> Scene:
    """Read a scene TOML file; raises :class:`SceneError` naming any bad key."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene: no such file {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise SceneError(f"scene {path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
                         ) from exc
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene {path}: not valid TOML: {exc}") from exc
    return scene_from_dict(data, base_dir=path.parent, source=str(path))

