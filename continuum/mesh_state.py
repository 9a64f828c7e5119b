"""The mesh a run stands on and what lives on it.

The initial state. Every element starts in the open well ``eps_s`` of its own design,
except the elements of the impact region (selected by centroid), which start closed
(``eps = 0``). Such a target strain field is incompatible wherever designs change, so
the initial displacement is its least-squares fit,

    u0 = argmin_u  sum_e A_e |eps(u)_e - eps*_e|^2,   eps*_e = eps_open,e I  or  0,

a linear solve with the rigid-body modes supported (:func:`initial_displacement`).
Nothing is held afterwards: from t = 0 the closed region evolves freely, and a front
forms if the released energy suffices. A homogeneous open structure without impact is
exactly an equilibrium.

A :class:`Meshing` is the scene's mesh over a run, fixed (:class:`FixedMesh`) or
following the front (:class:`AdaptiveMesh`, :mod:`continuum.adapt`); a
:class:`MeshState` (mesh, stepper, probe, monitors) is built by :func:`mesh_state` at the
start and after each remesh.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from continuum.adapt import MeshAdapter, adapt_summary, adapted_properties, rebuild_monitors
from continuum.adapt import adapt as adapt_mesh
from continuum.adapt import for_scene as adapt_for_scene
from continuum.mesh import build_mesh, design_lines, element_properties, select
from continuum.model import CSTMesh, ElementProperties, SparsityPattern
from continuum.monitors import MonitorSet
from continuum.observables import Probe
from continuum.scene import Scene, SceneError
from continuum.solve import Stepper, rigid_supports

__all__ = [
    "AdaptiveMesh",
    "FixedMesh",
    "MeshState",
    "Meshing",
    "initial_displacement",
    "initial_target",
    "mesh_state",
    "meshing_for",
]


def initial_displacement(mesh: CSTMesh, target_vol: NDArray) -> NDArray:
    """Least-squares displacement whose strain is closest to ``target_vol * I`` per element."""
    fixed = rigid_supports(mesh.p)
    pat = SparsityPattern(mesh.dofs, 2 * mesh.n_nodes, fixed)
    B = mesh.bmatrix()
    ke = np.einsum("mie,mje,e->ije", B, B, mesh.area)
    g_star = np.vstack([target_vol, target_vol, np.zeros_like(target_vol)])
    fe = np.einsum("mie,me,e->ie", B, g_star, mesh.area)
    k = pat.matrix(ke).tocsc()
    u = np.zeros(2 * mesh.n_nodes)
    u[pat.free] = spla.splu(k, permc_spec="MMD_AT_PLUS_A").solve(pat.vector(fe))
    return u


def initial_target(
    scene: Scene, mesh: CSTMesh, meshing: Meshing
) -> tuple[NDArray, NDArray, ElementProperties]:
    """Target eps_vol per element (0 in the impact, the open well elsewhere).

    Returns the target, the impact mask and the element properties (``meshing``'s: an
    adapted mesh's resolution is checked, :func:`continuum.adapt.adapted_properties`).
    """
    props = meshing.properties(scene, mesh)
    xy = mesh.selection_points
    closed = np.zeros(mesh.n_elems, dtype=bool)
    for i, box in enumerate(scene.impact):
        hit = select(box, xy)
        if not np.any(hit):
            where = f"impact[{i}]" if len(scene.impact) > 1 else "impact"
            raise SceneError(
                f"{where}: the box {box.to_dict()} selects no element (by "
                "centroid); widen it or refine the mesh"
            )
        closed |= hit
    return np.where(closed, 0.0, props.eps_open), closed, props


def _probe_line(scene: Scene) -> tuple[tuple[float, float], tuple[float, float]]:
    if scene.output.probe is not None:
        return scene.output.probe[0], scene.output.probe[1]
    x0, y0, x1, y1 = scene.geometry.bounds
    ym = 0.5 * (y0 + y1)
    return (x0, ym), (x1, ym)


class Meshing(Protocol):
    """The scene's mesh over a run: fixed, or following the front (:mod:`continuum.adapt`)."""

    h: float  #: element size in the front [m]

    def initial(self, scene: Scene) -> CSTMesh:
        """The mesh at ``t = 0``."""
        ...

    def properties(self, scene: Scene, mesh: CSTMesh) -> ElementProperties:
        """The element properties on ``mesh``."""
        ...

    def keep_rest(self, mesh: CSTMesh, u0: NDArray) -> None:
        """Remember the state at which the defects' bars are unstrained."""
        ...

    def due(self, state: MeshState, ev: NDArray) -> NDArray | None:
        """The front's points when a remesh is due, else ``None``."""
        ...

    def remesh(
        self, t: float, front_xy: NDArray, stepper: Stepper, x_prev: NDArray | None
    ) -> tuple[CSTMesh, ElementProperties, Stepper]:
        """A new mesh around ``front_xy`` and the state transferred to it."""
        ...

    def cells(self, mesh: CSTMesh) -> dict[str, NDArray]:
        """Extra VTU cell fields."""
        ...

    def report(self, n_elems: int) -> dict[str, Any] | None:
        """``solver.adapt`` of the summary (``None``: a fixed mesh)."""
        ...


class FixedMesh:
    """The scene's mesh, kept for the whole run."""

    def __init__(self, scene: Scene) -> None:
        self.h = scene.geometry.mesh_size

    def initial(self, scene: Scene) -> CSTMesh:
        """The scene's mesh (the lattice's cells on a lattice model)."""
        lines = design_lines(scene) if scene.geometry.mesher == "gmsh" else ()
        return build_mesh(
            scene.geometry,
            max_elements=scene.solver.max_elements,
            lines=lines,
            lattice=scene.model.lattice,
        )

    def properties(self, scene: Scene, mesh: CSTMesh) -> ElementProperties:
        """:func:`continuum.mesh.element_properties`."""
        return element_properties(scene, mesh)

    def keep_rest(self, mesh: CSTMesh, u0: NDArray) -> None:
        """Nothing to keep: the defects' bars stay on this mesh."""
        return None

    def due(self, state: MeshState, ev: NDArray) -> NDArray | None:
        """Never due."""
        return None

    def remesh(
        self, t: float, front_xy: NDArray, stepper: Stepper, x_prev: NDArray | None
    ) -> tuple[CSTMesh, ElementProperties, Stepper]:
        """Not called (never due)."""
        raise AssertionError("a fixed mesh is never remeshed")

    def cells(self, mesh: CSTMesh) -> dict[str, NDArray]:
        """No extra cell fields."""
        return {}

    def report(self, n_elems: int) -> dict[str, Any] | None:
        """``None``: a fixed mesh."""
        return None


class AdaptiveMesh(FixedMesh):
    """A mesh refined around the front and rebuilt when the front leaves the refined zone."""

    def __init__(self, scene: Scene, adapter: MeshAdapter) -> None:
        self.adapter = adapter

    @property
    def h(self) -> float:  # type: ignore[override]
        """The front's size (a remesh coarsened to stay within max_elements keeps it)."""
        return self.adapter.settings.h_front

    def initial(self, scene: Scene) -> CSTMesh:
        """The scene's mesh refined around the front of the initial state."""

        def target_of(m: CSTMesh) -> tuple[NDArray, NDArray]:
            # the front of the initial state itself (the least-squares fit smears the
            # imposed jump over about the strip's width), not that of the target
            target, _, pr = initial_target(scene, m, self)
            g = m.strain(initial_displacement(m, target))
            return 0.5 * (g[0] + g[1]), pr.eps_open

        return self.adapter.initial_mesh(super().initial(scene), target_of)

    def properties(self, scene: Scene, mesh: CSTMesh) -> ElementProperties:
        """:func:`continuum.adapt.adapted_properties` (checks the resolution)."""
        return adapted_properties(scene, mesh)  # checks the resolution

    def keep_rest(self, mesh: CSTMesh, u0: NDArray) -> None:
        """The state at which the defects' bars are unstrained, for later meshes."""
        self.adapter.bar_rest = (mesh, u0)

    def due(self, state: MeshState, ev: NDArray) -> NDArray | None:
        """The front's points when it has left the refined zone, else ``None``."""
        return self.adapter.due(state.mesh, ev, state.props)

    def remesh(
        self, t: float, front_xy: NDArray, stepper: Stepper, x_prev: NDArray | None
    ) -> tuple[CSTMesh, ElementProperties, Stepper]:
        """A mesh refined around ``front_xy``, its properties and the transferred stepper."""
        mesh, props, new, _ = adapt_mesh(self.adapter, t, front_xy, stepper, x_prev)
        return mesh, props, new

    def cells(self, mesh: CSTMesh) -> dict[str, NDArray]:
        """``element_size`` per element."""
        return {"element_size": np.sqrt(2.0 * mesh.area)}

    def report(self, n_elems: int) -> dict[str, Any] | None:
        """:func:`continuum.adapt.adapt_summary`."""
        return adapt_summary(self.adapter, n_elems)


def meshing_for(scene: Scene) -> Meshing:
    """The scene's :class:`Meshing`: adaptive with ``[solver] adapt_mesh``, else fixed."""
    adapter = adapt_for_scene(scene)  # None unless [solver] adapt_mesh
    return FixedMesh(scene) if adapter is None else AdaptiveMesh(scene, adapter)


@dataclass(frozen=True)
class MeshState:
    """What lives on one mesh: the stepper and the probes built on that mesh."""

    mesh: CSTMesh
    props: ElementProperties
    stepper: Stepper
    probe: Probe  #: the front probe line
    eo_probe: NDArray  #: eps_open along the probe
    bistable: NDArray  #: elements with an open well (bool, n_elems)
    monitors: MonitorSet

    def eps_vol(self) -> NDArray:
        """``eps_vol = tr(eps) / 2`` per element of the stepper's state."""
        g = self.stepper.g
        return 0.5 * (g[0] + g[1])

    def switched_all(self, ev: NDArray) -> bool:
        """Whether every bistable element is past half its open well towards closed."""
        b = self.bistable
        return bool(np.all(ev[b] < 0.5 * self.props.eps_open[b]))


def mesh_state(
    scene: Scene,
    mesh: CSTMesh,
    props: ElementProperties,
    stepper: Stepper,
    probe_h: float,
    monitors: MonitorSet | None = None,
) -> MeshState:
    """The probe and monitors on ``mesh``; ``monitors``: those of the last mesh (kept)."""
    probe = Probe(mesh, *_probe_line(scene), spacing=probe_h)
    mon = (
        MonitorSet(scene.monitors, mesh, props, probe)
        if monitors is None
        else rebuild_monitors(monitors, scene, mesh, props, probe)
    )
    return MeshState(
        mesh=mesh,
        props=props,
        stepper=stepper,
        probe=probe,
        eo_probe=probe.sample(props.eps_open),
        bistable=props.eps_open > 0,
        monitors=mon,
    )
