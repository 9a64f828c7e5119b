"""One cell computation: a frozen :class:`CellJob` and :func:`run_cell`.

A job is everything that determines a cell's energy curve W(eps_vol): the geometry
(:class:`~cellfea.geom.geometry.CellGeometry`), the material, the mesh
(:class:`~cellfea.geom.meshspec.MeshSpec`, the arguments of
:func:`~cellfea.geom.meshing.build_cell_mesh`), the solver
(:class:`~cellfea.solver.solve.SolverOptions`) and the strain path (:class:`SweepSpec`). It is
validated on construction and round-trips through :meth:`CellJob.to_dict` /
:meth:`CellJob.from_dict` (plain JSON), so its ``to_dict`` keys a cache. ``samm cell``,
``samm run`` and the design-map cell points all build a job and call :func:`run_cell`.

The defaults (one set, used wherever a field is not given) are ``samm cell``'s: the
benchmarked mesh (the ``"graded"`` preset of :data:`cellfea.geom.meshspec.MESH_PRESETS`:
``h_hinge = 0.6 c``, ``h_max = 0.1 L``, corners ``0.06 c``), P2, latex, forward to
``eps_max = 0.35`` and back to ``eps_min_backward = 0.15`` (the default cell's open well
lies near 0.27; below 0.2 its open branch runs into contact), stopping two points past
the branch crossing. Commands
with other defaults pass them explicitly (``samm run``: ``FEA_DEFAULTS`` and
``FEA_MESH_DEFAULTS`` in ``pipelines/fit_and_simulate.py``; design maps:
``MAP_MESH_DEFAULTS`` and ``_CELL_DEFAULTS`` in ``fitting/maps/map_points.py``; both
meshes are the ``"ungraded"`` preset).

A solve that stops early is a result, not an exception: :class:`CellRun` carries the
converged part of the curve with ``complete = False`` and the failure message.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from cellfea.curve import EnergyCurve
from cellfea.geom import meshing as _meshing
from cellfea.geom.cellmesh import CellMesh
from cellfea.geom.geometry import CellGeometry
from cellfea.geom.meshspec import MeshSpec
from cellfea.materials.material import Material, material_from_spec
from cellfea.materials.plasticity import J2Material
from cellfea.solver import solve as _solve
from cellfea.solver.solve import SolverOptions
from cellfea.solver.states import PathStates

if TYPE_CHECKING:
    from cellfea.handover import Handover

__all__ = ["CellJob", "CellRun", "CellRunInterrupted", "SweepSpec", "run_cell"]

logger = logging.getLogger(__name__)


def _finite(name: str, v: Any, owner: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{owner}: {name} must be a finite number, got {v!r}")
    return float(v)


def _from_table(cls: type, d: Mapping[str, Any], owner: str) -> Any:
    """``cls(**d)`` after checking ``d``'s keys against the dataclass fields."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{owner}: expected a table, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{owner}: unknown key(s) {unknown}; allowed keys are {sorted(names)}")
    return cls(**d)


@dataclass(frozen=True)
class SweepSpec:
    """The strain path of :func:`cellfea.solver.solve.solve_cell`.

    Attributes
    ----------
    eps_max
        End of the forward sweep (from the closed state ``eps = 0``), ``> 0``.
    backward
        Also sweep back from ``eps_max`` from the end state (the open branch).
    eps_min_backward
        End of the backward sweep, ``-1 < eps_min_backward < eps_max`` (checked only
        when ``backward``).
    stop_past_crossing
        End the backward sweep two points past its crossing with the forward branch.
    reload
        After the backward sweep, reload forward to ``eps_max`` (a third sweep, branch 2:
        the loading / unloading / reloading path of an elastoplastic cell).
    handover
        After the solve, compute what the cell hands the continuum besides W
        (:func:`cellfea.handover.cell_handover`): Eq. 5's mu at the closed state and the
        open well and the elastic-limit report, into ``curve.homogenised``. Cheap (a few
        linear solves per state); on by default.
    probe_lowest
        With ``handover``, also probe the open well for a lower equilibrium (10-20 Newton
        solves; off by default).
    """

    eps_max: float = 0.35
    backward: bool = True
    eps_min_backward: float = 0.15
    stop_past_crossing: bool = True
    reload: bool = False
    handover: bool = True
    probe_lowest: bool = False

    def __post_init__(self) -> None:
        em = _finite("eps_max", self.eps_max, "SweepSpec")
        if not em > 0:
            raise ValueError(f"SweepSpec: eps_max must be > 0, got {self.eps_max!r}")
        for name in ("backward", "stop_past_crossing", "reload", "handover", "probe_lowest"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SweepSpec: {name} must be true or false, got "
                                 f"{getattr(self, name)!r}")
        eb = _finite("eps_min_backward", self.eps_min_backward, "SweepSpec")
        if self.backward and not (-1.0 < eb < em):
            raise ValueError(f"SweepSpec: eps_min_backward must lie in (-1, eps_max = {em}), "
                             f"got {self.eps_min_backward!r}")


def _material(m: Any) -> Material | J2Material:
    if isinstance(m, (Material, J2Material)):
        return m
    if isinstance(m, (str, Mapping)):
        return material_from_spec(m if isinstance(m, str) else dict(m))
    raise ValueError(f"CellJob: material must be a preset name or a table {{E, nu, name, "
                     f"model}} (or a j2-hencky table with a hardening), got {m!r}")


@dataclass(frozen=True)
class CellJob:
    """One cell computation; the defaults are documented in the module docstring.

    Attributes
    ----------
    geometry
        The cell.
    material
        Sheet material.
    mesh
        Mesh settings.
    solver
        Solver settings.
    sweep
        Strain path.
    """

    geometry: CellGeometry = field(default_factory=CellGeometry)
    material: Material | J2Material = field(default_factory=Material.latex)
    mesh: MeshSpec = field(default_factory=MeshSpec)
    solver: SolverOptions = field(default_factory=SolverOptions)
    sweep: SweepSpec = field(default_factory=SweepSpec)

    def __post_init__(self) -> None:
        for name, kind in (("geometry", CellGeometry), ("material", (Material, J2Material)),
                           ("mesh", MeshSpec), ("solver", SolverOptions), ("sweep", SweepSpec)):
            if not isinstance(getattr(self, name), kind):
                kinds = kind if isinstance(kind, tuple) else (kind,)
                names = " or ".join(k.__name__ for k in kinds)
                raise ValueError(f"CellJob: {name} must be a {names}, got "
                                 f"{type(getattr(self, name)).__name__}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready form; :meth:`from_dict` inverts it."""
        return {
            "geometry": self.geometry.to_dict(),
            "material": self.material.to_dict(),
            "mesh": dataclasses.asdict(self.mesh),
            "solver": dataclasses.asdict(self.solver),
            "sweep": dataclasses.asdict(self.sweep),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CellJob:
        """A job from tables; a missing table or key keeps the default.

        Parameters
        ----------
        d
            ``geometry`` (:class:`CellGeometry` fields [m]), ``material`` (a preset name
            or ``{E, nu, name, model}``), ``mesh`` (:class:`MeshSpec`), ``solver``
            (:class:`SolverOptions`), ``sweep`` (:class:`SweepSpec`). Unknown keys raise
            ``ValueError`` naming them.
        """
        tables = {"geometry", "material", "mesh", "solver", "sweep"}
        if not isinstance(d, Mapping):
            raise ValueError(f"CellJob: expected a table, got {type(d).__name__}")
        unknown = sorted(set(d) - tables)
        if unknown:
            raise ValueError(f"CellJob: unknown key(s) {unknown}; allowed keys are "
                             f"{sorted(tables)}")
        geo = d.get("geometry", {})
        if not isinstance(geo, Mapping):
            raise ValueError(f"CellJob: geometry must be a table, got {type(geo).__name__}")
        return cls(
            geometry=CellGeometry.from_dict(dict(geo)),
            material=_material(d.get("material", "latex")),
            mesh=_from_table(MeshSpec, d.get("mesh", {}), "CellJob.mesh"),
            solver=_from_table(SolverOptions, d.get("solver", {}), "CellJob.solver"),
            sweep=_from_table(SweepSpec, d.get("sweep", {}), "CellJob.sweep"),
        )


@dataclass(frozen=True)
class CellRun:
    """What :func:`run_cell` computed.

    Attributes
    ----------
    job
        The job.
    curve
        The energy curve: all of it when ``complete``, else its converged part.
    mesh
        The reference mesh.
    complete
        Whether both sweeps ran to their ends.
    failure
        Why the solve stopped early (``None`` when ``complete``).
    mesh_s, solve_s
        Wall times [s] of meshing and of the solve (the hand-over included).
    states
        The converged states, one per curve point (:class:`cellfea.solver.states.PathStates`).
    handover
        The hand-over (:class:`cellfea.handover.Handover`: mu, elastic limit) when the
        sweep asked for it and it could be computed, else ``None``.
    """

    job: CellJob
    curve: EnergyCurve
    mesh: CellMesh
    complete: bool
    failure: str | None
    mesh_s: float
    solve_s: float
    states: PathStates | None = field(default=None, compare=False, repr=False)
    handover: Handover | None = field(default=None, compare=False, repr=False)

    @property
    def forward_complete(self) -> bool:
        """Whether the forward sweep reached ``eps_max`` (the backward one may have stopped)."""
        return self.complete or bool(np.any(self.curve.branch == 1))

    @property
    def wall_s(self) -> float:
        """Meshing plus solve [s]."""
        return self.mesh_s + self.solve_s


class CellRunInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM under ``samm``) during :func:`run_cell`'s solve.

    ``run`` is the :class:`CellRun` of the converged points so far (``complete = False``,
    ``failure = "interrupted"``, no hand-over), for a command that writes it.
    """

    def __init__(self, run: CellRun) -> None:
        super().__init__(f"cell run interrupted after {run.curve.n} converged points")
        self.run = run


def run_cell(job: CellJob) -> CellRun:
    """Mesh the job's cell and run its sweeps; a solve that stops early is a result.

    Parameters
    ----------
    job
        The computation.

    Returns
    -------
    CellRun
        With ``complete = False``, the curve of the converged points and the failure
        message when an increment failed even at the smallest step.

    Raises
    ------
    ValueError
        A mesh that cannot be built (gmsh) or bad input.
    RuntimeError
        (:class:`cellfea.solver.solve.CellSolveError`) only when the solve failed before its
        first point, so there is no curve at all.
    CellRunInterrupted
        A :class:`KeyboardInterrupt` during the solve, with the run so far.
    """
    t0 = time.perf_counter()
    mesh = _meshing.build_cell_mesh(job.geometry, **dataclasses.asdict(job.mesh))
    t_mesh = time.perf_counter() - t0
    sw = job.sweep
    failure = None
    states = PathStates()
    try:
        curve = _solve.solve_cell(
            mesh,
            job.material,
            sw.eps_max,
            options=job.solver,
            backward=sw.backward,
            eps_min_backward=sw.eps_min_backward,
            stop_past_crossing=sw.stop_past_crossing,
            reload=sw.reload,
            geometry=mesh.meta.get("geometry", job.geometry.to_dict()),
            on_point=states,
        )
    except _solve.CellSolveError as exc:
        if exc.curve is None:
            raise
        curve, failure = exc.curve, str(exc)
        logger.warning("cell solve stopped early (partial curve kept): %s", exc)
    except _solve.CellSolveInterrupted as exc:
        raise CellRunInterrupted(CellRun(
            job, exc.curve, mesh, False, "interrupted", t_mesh,
            time.perf_counter() - t0 - t_mesh, states=states)) from exc
    ho = _handover(job, mesh, curve, states) if sw.handover else None
    if ho is not None:
        curve = ho.curve
    return CellRun(job, curve, mesh, failure is None, failure, t_mesh,
                   time.perf_counter() - t0 - t_mesh, states=states, handover=ho)


def _handover(job: CellJob, mesh: CellMesh, curve: EnergyCurve,
              states: PathStates) -> Handover | None:
    """:func:`cellfea.handover.cell_handover` of a solved run; ``None`` (logged) if it fails.

    A partial curve may lack the open well or hold fewer states than points: the hand-over
    is then skipped with a warning, never the curve.
    """
    from cellfea.handover import cell_handover

    if isinstance(job.material, J2Material):  # mu is an elastic cell's second derivative
        logger.info("cell hand-over skipped: %s is elastoplastic (its path's energy holds "
                    "dissipation; mu and the elastic limit are defined for elastic cells)",
                    job.material.name)
        return None
    if len(states) != curve.n:
        logger.warning("cell hand-over skipped: %d states for %d curve points", len(states),
                       curve.n)
        return None
    try:
        return cell_handover(mesh, job.material, curve, states, options=job.solver,
                             geometry=job.geometry, probe_lowest=job.sweep.probe_lowest)
    except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
        logger.warning("cell hand-over (mu, elastic limit) failed: %s", exc)
        return None

