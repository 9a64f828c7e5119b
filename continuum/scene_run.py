"""The scene's run settings: monitors, logic, time, stop rules, output, solver and model.

Parts of :class:`continuum.scene.Scene` (re-exported there); each reads its TOML table with
``from_table`` and gives it back with ``to_dict``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from continuum.bdf2 import INTEGRATORS
from continuum.lattice import MAX_ORIENTATION, Lattice, LatticeUnit
from continuum.linsolve import DEFAULT_SOLVER
from continuum.monitors import MONITOR_KINDS, Monitor
from continuum.scene_readers import SceneError, check_keys, drop_none, num, points, text
from continuum.scene_shapes import Box
from continuum.solve import NewtonOptions

__all__ = [
    "DEFAULT_MAX_ELEMENTS",
    "MESH_ERROR_METHODS",
    "MONITOR_KINDS",
    "Logic",
    "Model",
    "ModelKind",
    "Monitor",
    "Output",
    "Solver",
    "Stop",
    "TimeSpec",
]

# the continuum's cost guard: meshes estimated beyond this many triangles are refused before
# gmsh runs ([solver] max_elements or samm simulate --max-elements raises it); 23x the largest
# shipped scene (timed_comb, 21 600 crossed triangles)
DEFAULT_MAX_ELEMENTS = 500_000


@dataclass(frozen=True)
class Logic:
    """Named inputs of a logic structure and its output (``[logic]``, Fig. 4E-G).

    ``inputs`` maps an input's name to the selector of the cells an impact on it closes;
    ``output`` names the ``switched`` monitor that reads the result. A single run uses the
    scene's ``[impact]`` as usual; :func:`continuum.studies.logic_table` runs every subset
    of the inputs.
    """

    inputs: dict[str, Box]
    output: str

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Logic:
        """Read ``[logic]`` with ``output`` and ``[logic.inputs.NAME]`` selectors."""
        check_keys(t, {"inputs", "output"}, "logic")
        output = text(t, "output", "logic")
        ins = t.get("inputs")
        if not isinstance(ins, dict) or not ins:
            raise SceneError("logic.inputs: expected a table of named selectors "
                             "([logic.inputs.A], ...)")
        return cls(inputs={n: Box.from_table(b, f"logic.inputs.{n}") for n, b in ins.items()},
                   output=output)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"output": self.output,
                "inputs": {n: b.to_dict() for n, b in self.inputs.items()}}


@dataclass(frozen=True)
class TimeSpec:
    """Time step ``dt`` [s], end time ``t_end`` [s] and a cap on the number of steps."""

    dt: float
    t_end: float
    max_steps: int = 100000

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> TimeSpec:
        """Read ``[time]``."""
        check_keys(t, {"dt", "t_end", "max_steps"}, "time")
        dt = num(t, "dt", "time", lo=0.0, lo_open=True)
        t_end = num(t, "t_end", "time", lo=0.0, lo_open=True)
        if dt > t_end:
            raise SceneError(f"time.dt: must be <= time.t_end = {t_end:g}, got {dt:g}")
        n = int(num(t, "max_steps", "time", lo=1, hi=10**7, default=100000, integer=True))
        return cls(dt=dt, t_end=t_end, max_steps=n)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"dt": self.dt, "t_end": self.t_end, "max_steps": self.max_steps}


@dataclass(frozen=True)
class Stop:
    """Stop rules besides the end time and step cap (each optional).

    Attributes
    ----------
    front_reached
        Stop when the front passes this distance along the probe line [m]; ``"end"`` means
        two mesh sizes before the line's end.
    front_stalled
        Stop when the front has moved less than ``stall_distance`` over this many steps (or
        no front exists for that many steps).
    stall_distance
        [m]; default: a quarter of the mesh size.
    all_switched
        Stop when every element is closer to its closed well than to its open one.
    """

    front_reached: float | str | None = None
    front_stalled: int | None = None
    stall_distance: float | None = None
    all_switched: bool = False

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Stop:
        """Read ``[stop]``."""
        check_keys(t, {"front_reached", "front_stalled", "stall_distance", "all_switched"},
                    "stop")
        fr = t.get("front_reached")
        if fr is not None and fr != "end":
            fr = num(t, "front_reached", "stop", lo=0.0)
        if isinstance(fr, str) and fr != "end":
            raise SceneError(f"stop.front_reached: a distance [m] or 'end', got {fr!r}")
        fs = t.get("front_stalled")
        if fs is not None:
            fs = int(num(t, "front_stalled", "stop", lo=1, hi=10**6, integer=True))
        sd = num(t, "stall_distance", "stop", lo=0.0, lo_open=True) \
            if "stall_distance" in t else None
        al = t.get("all_switched", False)
        if not isinstance(al, bool):
            raise SceneError(f"stop.all_switched: expected true or false, got {al!r}")
        return cls(front_reached=fr, front_stalled=fs, stall_distance=sd, all_switched=al)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return drop_none({"front_reached": self.front_reached,
                           "front_stalled": self.front_stalled,
                           "stall_distance": self.stall_distance,
                           "all_switched": self.all_switched})


@dataclass(frozen=True)
class Output:
    """What to write.

    Attributes
    ----------
    probe
        Line ``[[x0, y0], [x1, y1]]`` along which the profile, the front and the x-t diagram
        are measured; default: the centre line of the bounding box, left to right.
    every
        Write fields (VTU) every this many steps (0: no field output).
    snapshots
        Times [s] of PNG snapshots of eps_vol on the deformed mesh.
    xt
        Write the x-t diagram (PNG) of eps_vol along the probe.
    vtu
        Write a VTU time series (``fields.pvd``) that ParaView opens.
    """

    probe: tuple[tuple[float, float], ...] | None = None
    every: int = 0
    snapshots: tuple[float, ...] = ()
    xt: bool = True
    vtu: bool = False

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Output:
        """Read ``[output]``."""
        check_keys(t, {"probe", "every", "snapshots", "xt", "vtu"}, "output")
        probe = points(t["probe"], "output.probe", 2) if "probe" in t else None
        if probe is not None and len(probe) != 2:
            raise SceneError("output.probe: expected exactly two points [[x0, y0], [x1, y1]]")
        if probe is not None and probe[0] == probe[1]:
            raise SceneError(f"output.probe: the two points coincide ({list(probe[0])}); "
                             "the probe line needs a length")
        snaps = t.get("snapshots", [])
        try:
            snaps_t = tuple(float(s) for s in snaps)
        except (TypeError, ValueError) as exc:
            raise SceneError(f"output.snapshots: expected a list of times, got {snaps!r}") from exc
        if any(s < 0 or not math.isfinite(s) for s in snaps_t):
            raise SceneError(f"output.snapshots: times must be >= 0, got {snaps!r}")
        for k in ("xt", "vtu"):
            if not isinstance(t.get(k, True), bool):
                raise SceneError(f"output.{k}: expected true or false, got {t[k]!r}")
        every = int(num(t, "every", "output", lo=0, hi=10**6, default=0, integer=True))
        vtu = bool(t.get("vtu", every > 0))
        if vtu and every == 0:
            every = 10
        return cls(probe=probe, every=every, snapshots=tuple(sorted(snaps_t)),
                   xt=bool(t.get("xt", True)), vtu=vtu)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d: dict[str, Any] = {"every": self.every, "snapshots": list(self.snapshots),
                             "xt": self.xt, "vtu": self.vtu}
        if self.probe is not None:
            d["probe"] = [list(p) for p in self.probe]
        return d


#: how the mesh part of the velocity's error estimate is found (``[solver] mesh_error``)
MESH_ERROR_METHODS = ("model", "replay")


@dataclass(frozen=True)
class Solver:
    """Newton settings (see :class:`continuum.solve.NewtonOptions`)."""

    rtol: float = 1e-8
    max_iter: int = 30
    max_cutbacks: int = 6
    linear_solver: str = DEFAULT_SOLVER
    newmark_beta: float = 0.25
    newmark_gamma: float = 0.5
    # error control (continuum/timestep.py), remeshing (continuum/adapt.py); None: fixed dt,
    # uniform mesh
    accuracy: float | None = None
    adapt_mesh: bool = False
    front_size: float | None = None
    max_elements: int = DEFAULT_MAX_ELEMENTS
    integrator: str = "backward_euler"
    mesh_error: str = "model"

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Solver:
        """Read ``[solver]``; the Newton options check the ranges.

        ``accuracy`` (in (0, 0.5]) turns on the error-controlled step
        (:mod:`continuum.timestep`); ``adapt_mesh = true`` the front-following remeshing
        (:mod:`continuum.adapt`), with the front's element size ``front_size`` [m]
        (default from ``[model] length`` and the accuracy); ``max_elements`` caps the mesh
        (checked before meshing); ``integrator`` is the overdamped update's time
        integrator, ``"backward_euler"`` or ``"bdf2"`` (:mod:`continuum.bdf2`).
        ``mesh_error`` says how the mesh part of the front velocity's error estimate is
        found on a mesh model (:data:`MESH_ERROR_METHODS`): ``"model"`` (default) from the
        convergence law measured on a strip (not on this run), ``"replay"`` measured by
        running the scene again on a mesh twice as coarse (``continuum.simulate``).
        """
        check_keys(t, {"rtol", "max_iter", "max_cutbacks", "linear_solver", "newmark",
                        "accuracy", "adapt_mesh", "front_size", "max_elements", "integrator",
                        "mesh_error"}, "solver")
        mesh_error = t.get("mesh_error", "model")
        if mesh_error not in MESH_ERROR_METHODS:
            raise SceneError(f"solver.mesh_error: must be one of "
                             f"{', '.join(repr(m) for m in MESH_ERROR_METHODS)}, got "
                             f"{mesh_error!r}")
        integrator = t.get("integrator", "backward_euler")
        if integrator not in INTEGRATORS:
            raise SceneError(f"solver.integrator: must be one of "
                             f"{', '.join(repr(i) for i in INTEGRATORS)}, got {integrator!r}")
        acc = t.get("accuracy")
        if acc is not None:
            acc = num(t, "accuracy", "solver", lo=0.0, lo_open=True, hi=0.5)
        adapt = t.get("adapt_mesh", False)
        if not isinstance(adapt, bool):
            raise SceneError(f"solver.adapt_mesh: must be true or false, got {adapt!r}")
        fs = t.get("front_size")
        if fs is not None:
            fs = num(t, "front_size", "solver", lo=0.0, lo_open=True)
        nm = t.get("newmark", {})
        check_keys(nm, {"beta", "gamma"}, "solver.newmark")
        s = cls(
            rtol=num(t, "rtol", "solver", lo=0.0, lo_open=True, default=1e-8),
            max_iter=int(num(t, "max_iter", "solver", lo=1, hi=1000, default=30, integer=True)),
            max_cutbacks=int(num(t, "max_cutbacks", "solver", lo=0, hi=20, default=6,
                                  integer=True)),
            linear_solver=text(t, "linear_solver", "solver", default=DEFAULT_SOLVER),
            newmark_beta=num(nm, "beta", "solver.newmark", default=0.25),
            newmark_gamma=num(nm, "gamma", "solver.newmark", default=0.5),
            accuracy=acc, adapt_mesh=adapt, front_size=fs,
            max_elements=int(num(t, "max_elements", "solver", lo=1, hi=1e9,
                                  default=DEFAULT_MAX_ELEMENTS, integer=True)),
            integrator=integrator, mesh_error=mesh_error,
        )
        try:
            s.options()
        except ValueError as exc:
            raise SceneError(str(exc)) from exc
        return s

    def options(self) -> NewtonOptions:
        """The :class:`continuum.solve.NewtonOptions` these settings describe."""
        return NewtonOptions(rtol=self.rtol, max_iter=self.max_iter,
                             max_cutbacks=self.max_cutbacks, linear_solver=self.linear_solver,
                             newmark_beta=self.newmark_beta, newmark_gamma=self.newmark_gamma)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d = {"rtol": self.rtol, "max_iter": self.max_iter, "max_cutbacks": self.max_cutbacks,
             "linear_solver": self.linear_solver,
             "newmark": {"beta": self.newmark_beta, "gamma": self.newmark_gamma}}
        if self.accuracy is not None:
            d["accuracy"] = self.accuracy
        if self.adapt_mesh:
            d["adapt_mesh"] = True
        if self.front_size is not None:
            d["front_size"] = self.front_size
        if self.max_elements != DEFAULT_MAX_ELEMENTS:
            d["max_elements"] = self.max_elements
        if self.integrator != "backward_euler":
            d["integrator"] = self.integrator
        if self.mesh_error != "model":
            d["mesh_error"] = self.mesh_error
        return d


class ModelKind(StrEnum):
    """Which structure model a scene runs (``docs/structure_models.md``)."""

    LATTICE = "lattice"  #: Eq. 5 on the lattice of the sheet's own cells (no mesh)
    CONTINUUM = "continuum"  #: Eq. 5 on a mesh (its continuum limit), or the length model


@dataclass(frozen=True)
class Model:
    """``[model]``: the structure model (``docs/structure_models.md``).

    Attributes
    ----------
    kind
        :class:`ModelKind`. ``"continuum"`` (the default when the key is absent) meshes the
        geometry (``geometry.mesh_size``); ``"lattice"`` builds the structure from its cells
        (:mod:`continuum.lattice`) and has no mesh size, no adaptive mesh and no length.
    length
        Continuum only: ``ell`` [m] of the micromorphic volumetric strain (the length
        model, ``docs/continuum_length.md``); 0 (default) is the paper's Eq. 5 exactly.
    penalty
        ``kappa``: the length model's coupling penalty ``H = kappa max |Psi''|`` (default 100).
    lattice
        Lattice only: the cell size ``L`` (``cell_size`` [m]), the orientation of ``R1``
        (``orientation`` [deg], default 0) and the repeating unit (``unit``: ``"rhombus"``
        default, ``"supercell"``, ``"triangle"``).
    """

    length: float = 0.0
    penalty: float = 100.0
    kind: ModelKind = ModelKind.CONTINUUM
    lattice: Lattice | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", ModelKind(self.kind))
        if (self.kind is ModelKind.LATTICE) != (self.lattice is not None):
            raise SceneError("model.kind: a lattice model needs model.cell_size, and only a "
                             "lattice model has one")
        if self.kind is ModelKind.LATTICE and self.length > 0.0:
            raise SceneError(f"model.length = {self.length:g}: the lattice's length is its "
                             "cell size (model.cell_size); a gradient length is a continuum "
                             "model (kind = 'continuum')")

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> Model:
        """Read ``[model]``."""
        kind = ModelKind(text(t, "kind", "model", tuple(k.value for k in ModelKind),
                              default=ModelKind.CONTINUUM.value))
        if kind is ModelKind.CONTINUUM:
            check_keys(t, {"kind", "length", "penalty"}, "model")
            length = num(t, "length", "model", lo=0.0, default=0.0)
            penalty = num(t, "penalty", "model", lo=0.0, lo_open=True, default=100.0)
            return cls(length=length, penalty=penalty)
        for key in ("length", "penalty"):
            if key in t:
                raise SceneError(f"model.{key}: the lattice has no gradient term (its length "
                                 "is model.cell_size); remove it or use kind = 'continuum'")
        check_keys(t, {"kind", "cell_size", "orientation", "unit"}, "model")
        L = num(t, "cell_size", "model", lo=0.0, lo_open=True)
        theta = num(t, "orientation", "model", lo=-MAX_ORIENTATION, hi=MAX_ORIENTATION,
                     default=0.0)
        unit = text(t, "unit", "model", tuple(u.value for u in LatticeUnit),
                    default=LatticeUnit.RHOMBUS.value)
        return cls(kind=kind, lattice=Lattice(L, theta, LatticeUnit(unit)))

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        if self.lattice is not None:
            return {"kind": self.kind.value, **self.lattice.to_dict()}
        return {"length": self.length, "penalty": self.penalty}

    def describe(self) -> str:
        """One line naming the model, as logs and reports print it."""
        if self.lattice is not None:
            lat = self.lattice
            return (f"lattice of cells (Eq. 5 on L = {lat.cell_size:g} m blocks, R1 at "
                    f"{lat.orientation:g} deg, whole {lat.unit.value} units)")
        if self.length > 0.0:
            return f"length model (Eq. 5 + gradient modulus 6 c2 ell^2, ell = {self.length:g} m)"
        return "Eq. 5 continuum on a mesh (its numbers belong to the mesh)"
