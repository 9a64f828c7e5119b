r"""Front-following meshes: a size field from a front indicator, gmsh remeshing, transfer.

Choice (``docs/continuum_adapt.md``): **remeshing with a gmsh size field** rather than
newest-vertex bisection. One mechanism refines ahead of the front and coarsens behind it,
on every geometry the scenes use (rectangles, polygons, unions of rectangles), with
gmsh's element quality; bisection needs a marked initial mesh and a coarsening history
and keeps the initial mesh's worst angles. The price is a full transfer (interpolation)
instead of an exact nodal one and a new sparsity pattern per remesh.

**Indicator.** An element is *in the front* when its volumetric strain lies between
its wells, ``FRONT_LEVELS[0] < eps_vol / eps_open < FRONT_LEVELS[1]``, or when it
jumps against an edge neighbour by more than ``JUMP_LEVEL eps_open``. With a length the
front is smooth and wide (``docs/continuum_length.md``): the band of intermediate strain
is the front itself.

**Size field.** ``h(x) = h_front`` within ``pad`` of the front's elements, growing by
``GRADING`` per unit distance beyond, capped at the scene's ``mesh_size``; sampled on a
regular grid and handed to gmsh as a background view. A new mesh is made when the front
has moved more than ``pad / 2`` from where the last mesh put it (refine ahead), which
also coarsens everything it has left behind.

**Transfer.** Nodal ``u`` (and ``v``, ``a`` with inertia; the history used by the time
estimate) are interpolated linearly from the old triangles at the new nodes, and ``phi``
is put in balance with the new strains (the minimiser of the length term at fixed ``u``);
the previous strain of each new element is that of the transferred ``u``, so a
homogeneous (affine) state is carried exactly and the transfer adds no spurious rate.
Properties, designs, gradings and regions are re-evaluated on the new elements by
:func:`continuum.mesh.element_properties`. The stored-energy change of each transfer is
recorded (interpolation of a resolved front changes it by less than the
front's discretisation error).
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from matplotlib.tri import Triangulation
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from continuum.error_estimate import (
    EQ5_SPACE_ERROR_MODEL,
    SPACE_ERROR_MODEL,
    SPACE_SHARE,
    structure_width,
)
from continuum.gradient import MIN_LENGTH_PER_ELEMENT, ResolutionWarning, assemble_full
from continuum.mesh import (
    Segment,
    add_geometry,
    defect_bars,
    design_lines,
    element_properties,
    quiet_gmsh_session,
    rcm_order,
    read_triangles,
)
from continuum.model import CSTMesh, ElementProperties
from continuum.monitors import MonitorSet
from continuum.observables import Probe
from continuum.scene import Geometry, Scene, SceneError
from continuum.solve import NewtonOptions, Stepper, bar_operator

__all__ = [
    "FRONT_LEVELS",
    "AdaptSettings",
    "MeshAdapter",
    "TransferRecord",
    "adapt",
    "adapt_summary",
    "adapted_properties",
    "estimated_remesh_elements",
    "for_scene",
    "front_elements",
    "interpolate_nodal",
    "interpolation_weights",
    "project_displacement",
    "projector",
    "rebuild_monitors",
    "remesh",
    "settle_initial",
    "size_field",
    "transfer",
    "within_limit",
]

logger = logging.getLogger(__name__)

# eps_vol / eps_open inside these: the element is in the front. (0.02, 0.98) refined the
# front's exponential tails too: 30 % more elements, the speed within +-0.3 % of this
FRONT_LEVELS = (0.1, 0.9)
JUMP_LEVEL = 0.05  # an edge jump of eps_vol larger than this times eps_open marks the front
GRADING = 0.5  # size growth per unit distance away from the refined zone
PAD_ELEMENTS = 8.0  # default pad: this many front elements around the front
_GRID_CELLS = 200_000  # cap on the background grid
# gmsh's front-following meshes of the 3 m length-model strip had 1.08-1.09x the triangles
# estimated_remesh_elements gives (h_front = 0.019, 0.0096, 0.0048 m; 17 774 for 17 249 at
# 0.0027 m): a remesh is kept within max_elements / this
REMESH_ESTIMATE_MARGIN = 1.15


@dataclass(frozen=True)
class AdaptSettings:
    """Sizes of the front-following mesh.

    Attributes
    ----------
    h_front
        Element size in the front [m].
    h_max
        Element size away from it [m] (the scene's ``mesh_size``).
    pad
        Half-width of the refined zone around the front's elements [m].
    max_elements
        Largest mesh a remesh may make (``[solver] max_elements``; ``None``: no limit). A
        size field whose mesh would be larger is coarsened (:func:`within_limit`).
    """

    h_front: float
    h_max: float
    pad: float
    max_elements: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.h_front <= self.h_max:
            raise SceneError(f"solver.front_size: must be in (0, mesh_size = {self.h_max:g}], "
                             f"got {self.h_front:g}")
        if self.pad <= 0.0:
            raise ValueError(f"adapt: pad must be > 0, got {self.pad}")

    @classmethod
    def from_scene(cls, scene: Scene) -> AdaptSettings:
        """``front_size`` from the scene, else from the length and the accuracy.

        With a length the strip's front-speed error on gmsh meshes is at most about
        ``5.3 % (h/ell)^1.35`` (:data:`SPACE_ERROR_MODEL`, ``docs/continuum_adapt.md``);
        :data:`SPACE_SHARE` of the accuracy goes to the mesh: ``h = ell (2/3 acc /
        0.053)^(1/1.35)`` (0.36 ell at accuracy 0.02, 0.71 ell at 0.05), at most ``ell``.
        Without a length (Eq. 5) on a rectangle with ``accuracy`` given, the same share of
        :data:`EQ5_SPACE_ERROR_MODEL`: ``h = w (2/3 acc / 17.4)^(1/1.223)``, w the
        rectangle's shorter side (w / 350 at accuracy 0.02, w / 170 at 0.05: hours of CPU
        for the Fig. 3A strip, ``docs/eq5_limit.md``); elsewhere ``front_size`` is needed.
        """
        s, h_max = scene.solver, scene.geometry.mesh_size
        if s.front_size is not None:
            h = s.front_size
            if h > h_max:
                raise SceneError(f"solver.front_size: must be in (0, geometry.mesh_size = "
                                 f"{h_max:g}], got {h:g}")
        elif scene.model.length > 0.0:
            acc = s.accuracy if s.accuracy is not None else 0.01
            coeff, order = SPACE_ERROR_MODEL["gmsh"]
            h = scene.model.length * min(1.0, (SPACE_SHARE * acc / coeff) ** (1.0 / order))
        elif s.accuracy is not None and (w := structure_width(scene.geometry)) is not None:
            coeff, order = EQ5_SPACE_ERROR_MODEL["gmsh"]
            h = w * (SPACE_SHARE * s.accuracy / coeff) ** (1.0 / order)
        else:
            raise SceneError("solver.adapt_mesh: needs solver.front_size [m], or "
                             "solver.accuracy on a rectangle, without a [model] length (Eq. "
                             "5's mesh error is measured on strips only, docs/eq5_limit.md)")
        h = min(h, h_max)
        if scene.model.length > 0.0 and scene.model.length / h < MIN_LENGTH_PER_ELEMENT:
            warnings.warn(f"solver.front_size = {h:g} m exceeds model.length = "
                          f"{scene.model.length:g} m: the front is not resolved",
                          ResolutionWarning, stacklevel=2)
        return cls(h_front=h, h_max=h_max, pad=PAD_ELEMENTS * h, max_elements=s.max_elements)


def adapted_properties(scene: Scene, mesh: CSTMesh) -> ElementProperties:
    """:func:`continuum.mesh.element_properties` without its uniform-mesh resolution check.

    On a graded mesh the median element is the coarse one away from the front; the
    resolution that matters, ``ell / h_front``, is checked by
    :meth:`AdaptSettings.from_scene`.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResolutionWarning)
        return element_properties(scene, mesh)


def _edge_neighbours(mesh: CSTMesh) -> NDArray:
    """Pairs of elements sharing an edge, shape ``(2, n_pairs)``."""
    e = np.hstack([mesh.t[[0, 1]], mesh.t[[1, 2]], mesh.t[[2, 0]]])
    e = np.sort(e, axis=0)
    owner = np.tile(np.arange(mesh.n_elems), 3)
    key = e[0] * mesh.n_nodes + e[1]
    order = np.argsort(key, kind="stable")
    k, o = key[order], owner[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    return np.vstack([o[same], o[same + 1]])


def front_elements(mesh: CSTMesh, ev: NDArray, eps_open: NDArray,
                   neighbours: NDArray | None = None) -> NDArray:
    """Boolean mask of the elements in a front (intermediate strain or a large edge jump).

    ``neighbours``: the mesh's :func:`_edge_neighbours` when already known (they depend on
    the mesh only; the adapter keeps them between steps).
    """
    bist = eps_open > 0.0
    ref = np.where(bist, eps_open, 1.0)
    s = ev / ref
    mask = bist & (s > FRONT_LEVELS[0]) & (s < FRONT_LEVELS[1])
    nb = _edge_neighbours(mesh) if neighbours is None else neighbours
    jump = np.abs(ev[nb[0]] - ev[nb[1]]) > JUMP_LEVEL * np.minimum(ref[nb[0]], ref[nb[1]])
    mask[nb[0, jump]] = True
    mask[nb[1, jump]] = True
    return mask


def size_field(points: NDArray, front_xy: NDArray, st: AdaptSettings) -> NDArray:
    """Target element size at ``points`` (2, n) for a front at ``front_xy`` (2, m)."""
    if front_xy.shape[1] == 0:
        return np.full(points.shape[1], st.h_max)
    d, _ = cKDTree(front_xy.T).query(points.T)
    return np.minimum(st.h_max, st.h_front + GRADING * np.maximum(0.0, d - st.pad))


def _size_grid(geom: Geometry, front_xy: NDArray, st: AdaptSettings
               ) -> tuple[NDArray, NDArray, NDArray]:
    """The size field on a regular grid over the bounds: ``(xs, ys, H)``, ``H[i, j]``."""
    x0, y0, x1, y1 = geom.bounds
    pad = 2.0 * st.h_front
    x0, y0, x1, y1 = x0 - pad, y0 - pad, x1 + pad, y1 + pad
    dx = max(st.h_front, math.sqrt((x1 - x0) * (y1 - y0) / _GRID_CELLS))
    nx, ny = max(1, math.ceil((x1 - x0) / dx)), max(1, math.ceil((y1 - y0) / dx))
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    H = size_field(np.vstack([X.ravel(), Y.ravel()]), front_xy, st).reshape(X.shape)
    return xs, ys, H


def estimated_remesh_elements(geom: Geometry, front_xy: NDArray, st: AdaptSettings) -> int:
    r"""Triangles of the mesh :func:`remesh` would make, from its size field.

    Near-equilateral triangles of side ``h`` number :math:`\tfrac{4}{\sqrt 3} / h^2` per
    unit area (as :meth:`continuum.scene.Geometry.estimated_elements`), so the mesh has
    about :math:`\tfrac{4}{\sqrt 3}\int 1/h(x)^2\,dA` of them: summed over the size
    grid's cells that lie in the structure, with the mean of :math:`1/h^2` at each
    cell's corners (at least the integral of the bilinear field gmsh reads; the grid is
    the one gmsh is given).
    """
    xs, ys, H = _size_grid(geom, front_xy, st)
    inv = 1.0 / np.maximum(H, 0.5 * st.h_front) ** 2  # gmsh's MeshSizeMin
    cell = 0.25 * (inv[:-1, :-1] + inv[1:, :-1] + inv[:-1, 1:] + inv[1:, 1:])
    xc, yc = 0.5 * (xs[:-1] + xs[1:]), 0.5 * (ys[:-1] + ys[1:])
    Xc, Yc = np.meshgrid(xc, yc, indexing="ij")
    inside = geom.contains(np.vstack([Xc.ravel(), Yc.ravel()]), 0.5 * (xs[1] - xs[0]))
    area = (xs[1] - xs[0]) * (ys[1] - ys[0])
    n = 4.0 / math.sqrt(3.0) * area * float(cell.ravel()[np.asarray(inside)].sum())
    return int(min(n, 1e18))


def within_limit(geom: Geometry, front_xy: NDArray, st: AdaptSettings) -> AdaptSettings:
    """``st``, or ``st`` with a coarser front whose remesh stays within ``st.max_elements``.

    The front's size and pad grow together (their ratio kept) to the smallest size, found
    by bisection in ``log h`` between ``h_front`` and ``h_max``, whose
    :func:`estimated_remesh_elements` times :data:`REMESH_ESTIMATE_MARGIN` is within the
    limit; logged as a warning. A uniform mesh at ``h_max`` is within the limit (the
    run's preflight checked it).
    """
    if st.max_elements is None:
        return st
    limit = st.max_elements / REMESH_ESTIMATE_MARGIN

    def at(h: float) -> AdaptSettings:
        return replace(st, h_front=h, pad=st.pad * h / st.h_front)

    if estimated_remesh_elements(geom, front_xy, st) <= limit:
        return st
    lo, hi = math.log(st.h_front), math.log(st.h_max)  # too fine at lo, within at hi
    for _ in range(14):  # to 0.1 % of log(h_max / h_front) or better
        mid = 0.5 * (lo + hi)
        if estimated_remesh_elements(geom, front_xy, at(math.exp(mid))) <= limit:
            hi = mid
        else:
            lo = mid
    new = at(math.exp(hi))
    n = estimated_remesh_elements(geom, front_xy, new)
    logger.warning("remesh: the front-following mesh at front size %.4g m would have more "
                   "than %d triangles ([solver] max_elements); front size coarsened to %.4g "
                   "m (about %d triangles): the mesh part of the error is that of %.4g m",
                   st.h_front, st.max_elements, new.h_front, n, new.h_front)
    return new


def _background(gmsh: Any, geom: Geometry, front_xy: NDArray, st: AdaptSettings) -> int:
    """A list-based quad view of the size field on a regular grid over the bounds."""
    xs, ys, H = _size_grid(geom, front_xy, st)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    nx, ny = xs.size - 1, ys.size - 1
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    i, j = i.ravel(), j.ravel()
    ci, cj = [i, i + 1, i + 1, i], [j, j, j + 1, j + 1]
    data = np.concatenate([np.stack([X[a, b] for a, b in zip(ci, cj, strict=True)]),
                           np.stack([Y[a, b] for a, b in zip(ci, cj, strict=True)]),
                           np.zeros((4, i.size)),
                           np.stack([H[a, b] for a, b in zip(ci, cj, strict=True)])])
    view = gmsh.view.add("size")
    gmsh.view.addListData(view, "SQ", i.size, data.T.ravel().tolist())
    return view


def remesh(geom: Geometry, front_xy: NDArray, st: AdaptSettings,
           lines: tuple[Segment, ...] = ()) -> CSTMesh:
    """A gmsh mesh of ``geom`` graded by :func:`size_field` around ``front_xy``.

    ``lines`` (the scene's :func:`continuum.mesh.design_lines`) are embedded: every mesh
    conforms to the design boundaries and defects, however it is refined or coarsened.
    A size field whose mesh would exceed ``st.max_elements`` is coarsened first
    (:func:`within_limit`).
    """
    st = within_limit(geom, front_xy, st)
    with quiet_gmsh_session() as gmsh:
        gmsh.model.add("adapt")
        add_geometry(gmsh.model.occ, geom, lines)
        view = _background(gmsh, geom, front_xy, st)
        fld = gmsh.model.mesh.field.add("PostView")
        gmsh.model.mesh.field.setNumber(fld, "ViewTag", view)
        gmsh.model.mesh.field.setAsBackgroundMesh(fld)
        for name in ("MeshSizeExtendFromBoundary", "MeshSizeFromPoints",
                     "MeshSizeFromCurvature"):
            gmsh.option.setNumber(f"Mesh.{name}", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * st.h_front)
        gmsh.option.setNumber("Mesh.MeshSizeMax", st.h_max)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.model.mesh.generate(2)
        p, t = read_triangles(gmsh, "remeshing")
    p, t = rcm_order(p, t)
    return CSTMesh.from_arrays(p, t)


def interpolation_weights(old: CSTMesh, points: NDArray) -> tuple[NDArray, NDArray]:
    """Old nodes ``(3, n)`` and barycentric weights ``(3, n)`` of ``points`` (2, n).

    A point outside every old triangle (a curved or re-discretised boundary, round-off)
    takes the nearest old element by centroid, with its barycentric coordinates clipped
    to the triangle.
    """
    tri = Triangulation(old.p[0], old.p[1], old.t.T)
    elem = np.asarray(tri.get_trifinder()(points[0], points[1]), dtype=np.int64)
    miss = elem < 0
    if np.any(miss):
        _, near = cKDTree(old.centroids.T).query(points[:, miss].T)
        elem[miss] = near
    x, y = old.p[0][old.t[:, elem]], old.p[1][old.t[:, elem]]
    det = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
    px, py = points
    l1 = ((x[1] - px) * (y[2] - py) - (x[2] - px) * (y[1] - py)) / det
    l2 = ((x[2] - px) * (y[0] - py) - (x[0] - px) * (y[2] - py)) / det
    w = np.vstack([l1, l2, 1.0 - l1 - l2])
    if np.any(miss):
        wm = np.clip(w[:, miss], 0.0, None)
        w[:, miss] = wm / wm.sum(axis=0)
    return old.t[:, elem], w


def interpolate_nodal(weights: tuple[NDArray, NDArray], f: NDArray, per_node: int) -> NDArray:
    """Interpolate a nodal vector with ``per_node`` interleaved components (u: 2, phi: 1)."""
    nodes, w = weights
    out = np.empty(nodes.shape[1] * per_node)
    for c in range(per_node):
        out[c::per_node] = np.einsum("ie,ie->e", w, f[c::per_node][nodes])
    return out


@dataclass
class TransferRecord:
    """One remesh: when, the sizes, and the stored-energy change it caused."""

    t: float
    n_elems_before: int
    n_elems_after: int
    energy_before: float
    energy_after: float

    def to_dict(self) -> dict[str, float]:
        """Summary form."""
        de = self.energy_after - self.energy_before
        return {"t": self.t, "n_elems_before": self.n_elems_before,
                "n_elems_after": self.n_elems_after, "energy_change": de,
                "energy_change_rel": de / self.energy_before if self.energy_before else 0.0}


@dataclass
class MeshAdapter:
    """Decides when to remesh and makes the new mesh and properties for a scene."""

    scene: Scene
    settings: AdaptSettings
    front_xy: NDArray = field(default_factory=lambda: np.zeros((2, 0)))
    records: list[TransferRecord] = field(default_factory=list)
    lines: tuple[Segment, ...] = ()  # embedded in every mesh (design_lines of the scene)
    # the initial mesh and displacement: the defects' bars are unstrained there (their
    # rest state is carried to each new mesh by interpolation, not reset at a remesh)
    bar_rest: tuple[CSTMesh, NDArray] | None = None
    # per-step work kept between steps: the mesh's edge neighbours, the front's k-d tree
    _nb: tuple[CSTMesh | None, NDArray | None] = field(default=(None, None), repr=False)
    _tree: tuple[NDArray | None, cKDTree | None] = field(default=(None, None), repr=False)
    limited: int = 0  # remeshes whose front was coarsened to stay within max_elements

    def _neighbours(self, mesh: CSTMesh) -> NDArray:
        if self._nb[0] is not mesh:
            self._nb = (mesh, _edge_neighbours(mesh))
        nb = self._nb[1]
        assert nb is not None
        return nb

    def _front_tree(self) -> cKDTree:
        if self._tree[0] is not self.front_xy:
            self._tree = (self.front_xy, cKDTree(self.front_xy.T))
        tree = self._tree[1]
        assert tree is not None
        return tree

    def initial_mesh(self, coarse: CSTMesh,
                     target_of: Callable[[CSTMesh], tuple[NDArray, NDArray]]) -> CSTMesh:
        """Refine the uniform mesh around the front of the initial target strain.

        ``target_of(mesh)`` gives the target ``eps_vol`` per element and ``eps_open``.
        """
        mesh = coarse
        for _ in range(2):  # the second pass sees the front at the refined resolution
            target, eps_open = target_of(mesh)
            mask = front_elements(mesh, target, eps_open)
            if not np.any(mask):
                break
            self.front_xy = mesh.centroids[:, mask]
            mesh = remesh(self.scene.geometry, self.front_xy, self.limit(), self.lines)
        return mesh

    def limit(self) -> AdaptSettings:
        """The settings for a remesh around ``front_xy`` within ``max_elements``.

        A coarsened front (:func:`within_limit`) is kept for the rest of the run (the
        summary's ``h_front`` is the coarsest used; ``limited`` counts the remeshes).
        """
        st = within_limit(self.scene.geometry, self.front_xy, self.settings)
        if st is not self.settings:
            self.limited += 1
            self.settings = st
        return st

    def due(self, mesh: CSTMesh, ev: NDArray, props: ElementProperties) -> NDArray | None:
        """The front's element centroids when the front left the refined zone, else ``None``.

        Due when a front element lies farther than ``pad / 2`` from the front the current
        mesh was made for; never without a front (a state without one is left alone).
        """
        mask = front_elements(mesh, ev, props.eps_open, self._neighbours(mesh))
        if not np.any(mask):
            return None
        xy = mesh.centroids[:, mask]
        if self.front_xy.shape[1] == 0:
            return xy
        d, _ = self._front_tree().query(xy.T, distance_upper_bound=0.5 * self.settings.pad)
        return xy if float(d.max()) > 0.5 * self.settings.pad else None


def projector(mesh: CSTMesh, H: NDArray, mu: NDArray,
              bars: tuple[NDArray, NDArray, NDArray] | None = None
              ) -> Callable[[NDArray, NDArray], NDArray]:
    r"""The map ``(u_i, phi) -> u`` of :func:`project_displacement`, factored once.

    ``u`` minimises

    .. math:: \sum_e A_e\big[H_e(\varepsilon_{vol}(u) - \bar\varphi_e)^2
              + \mu_e |\mathrm{dev}\,\varepsilon(u) - \mathrm{dev}\,\varepsilon(u_i)|^2\big]
              + \sum_b EA_b L_b \big(\varepsilon_b(u) - \varepsilon_b(u_i)\big)^2
              + w_0 |u - u_i|^2 ,

    i.e. the volumetric strain follows the (smooth, interpolated) ``phi`` and the
    deviatoric strain follows the interpolant ``u_i``; ``w_0 = 1e-9 max H`` only fixes the
    rigid-body modes at those of ``u_i``. Interpolating ``u`` alone leaves element-level
    errors ``delta`` of the volumetric strain of order ``h |grad eps_vol|``, which the stiff
    coupling ``H (eps_vol - mean phi)^2`` (``H = kappa max |Psi''|``) turns into stored
    energy and a fast transient (rate ``H / beta``) that drives the time step down.
    An affine ``u`` with ``phi = eps_vol`` is reproduced (to the ``w_0`` regularisation).

    ``bars`` (:func:`continuum.solve.bar_operator` of the defects on ``mesh``): the bars'
    axial strains ``eps_b`` follow the interpolant, which is exact along the embedded
    polylines. Without that term the correction strained the (stiff, ``1000 mu h``) bars:
    a remesh of a strip with a defect behind the front added 50-300 J/m of bar energy
    (+6 to +53 % of the stored energy) where the interpolant kept them unstrained.
    """
    bx, by, A = mesh.bx, mesh.by, mesh.area
    m = np.zeros((6, mesh.n_elems))
    m[0::2], m[1::2] = 0.5 * bx, 0.5 * by  # eps_vol
    d1 = np.zeros_like(m)
    d1[0::2], d1[1::2] = 0.5 * bx, -0.5 * by  # (e11 - e22) / 2
    d2 = np.zeros_like(m)
    d2[0::2], d2[1::2] = 0.5 * by, 0.5 * bx  # e12
    ke = (np.einsum("ie,je,e->ije", m, m, A * H)
          + np.einsum("ie,je,e->ije", d1, d1, A * mu) + np.einsum("ie,je,e->ije", d2, d2, A * mu))
    n, dofs = 2 * mesh.n_nodes, mesh.dofs
    w0 = 1e-9 * float(np.max(H))
    k = assemble_full(ke, dofs, n)
    a = k + w0 * sp.identity(n, format="csc")
    if bars is not None:  # the bars' energy of the correction; its right-hand side is 0
        bdof, bvec, kl = bars
        a = a + assemble_full(np.einsum("ib,jb,b->ijb", bvec, bvec, kl), bdof, n)
    lu = spla.splu(a.tocsc(), permc_spec="MMD_AT_PLUS_A")
    rigid = _rigid_modes(mesh.p)

    def apply(u_i: NDArray, phi: NDArray) -> NDArray:
        # solved for the correction u - u_i: the right-hand side is the residual of u_i,
        # zero (to round-off) for a homogeneous state, so the weak rigid-mode pinning
        # (condition ~ 1 / 1e-9) amplifies round-off of the correction, not of u
        ue = u_i[dofs]
        t1, t2 = np.einsum("ie,ie->e", d1, ue), np.einsum("ie,ie->e", d2, ue)
        pm = phi[mesh.t].mean(axis=0)
        fe = m * (A * H * pm) + d1 * (A * mu * t1) + d2 * (A * mu * t2)
        r = np.bincount(dofs.reshape(-1), fe.reshape(-1), minlength=n) - k @ u_i
        du = np.asarray(lu.solve(r))
        return u_i + du - rigid @ (rigid.T @ du)  # the w0 -> 0 limit: du has no rigid part

    return apply


def _rigid_modes(p: NDArray) -> NDArray:
    """Orthonormal basis ``(2 n, 3)`` of the plane rigid motions at nodes ``p`` (2, n)."""
    n = p.shape[1]
    r = np.zeros((2 * n, 3))
    r[0::2, 0] = 1.0
    r[1::2, 1] = 1.0
    c = p - p.mean(axis=1, keepdims=True)
    r[0::2, 2], r[1::2, 2] = -c[1], c[0]
    q, _ = np.linalg.qr(r)
    return q


def project_displacement(mesh: CSTMesh, u_i: NDArray, phi: NDArray, H: NDArray,
                         mu: NDArray, bars: tuple[NDArray, NDArray, NDArray] | None = None
                         ) -> NDArray:
    """Displacement on ``mesh`` whose strains sit on the slow manifold (:func:`projector`)."""
    return projector(mesh, H, mu, bars)(u_i, phi)


def settle_initial(stepper: Stepper, sweeps: int = 100) -> None:
    """Put an initial state with a length on the slow manifold of the coupling (in place).

    The imposed closed/open jump has ``eps_vol`` jumping by ``eps_s`` across one element
    while ``phi`` (balanced, smooth at ``ell``) cannot: the gap relaxes at the stiff rate
    ``H / beta`` and an error-controlled step resolves that transient at ``dt ~ beta / H``
    for hundreds of steps. Alternating ``phi`` in balance with ``u`` and ``u``
    :func:`project_displacement`-ed onto ``phi`` (``sweeps`` times, each a smoothing at
    about ``ell / 10``; the matrices factored once) smooths the jump towards the state
    the stiff transient would reach, without resolving it (158 -> 58 steps in the 1 m
    strip's first ms at accuracy 0.02). Used only
    with ``[solver] accuracy`` (the fixed-``dt`` path keeps its initial state).
    """
    if stepper.grad is None:
        return
    n_u = 2 * stepper.mesh.n_nodes
    u, phi = stepper.x[:n_u], stepper.x[n_u:]
    proj = projector(stepper.mesh, stepper.grad.H, stepper.props.mu, stepper.bars)
    q = stepper._Q.tocsc()
    q_pu, lu_pp = q[n_u:, :n_u], spla.splu(q[n_u:, n_u:].tocsc(), permc_spec="MMD_AT_PLUS_A")
    for _ in range(sweeps):
        u = proj(u, phi)
        phi = lu_pp.solve(-(q_pu @ u))  # Stepper._phi_of, factored once
    stepper.x = np.concatenate([u, phi])
    stepper.g = stepper.mesh.strain(u)


def transfer(old: Stepper, mesh: CSTMesh, props: ElementProperties, rho: NDArray | float,
             options: NewtonOptions, bars: tuple[NDArray, NDArray] | None,
             x_hist: NDArray | None = None, bar_rest: NDArray | None = None
             ) -> tuple[Stepper, NDArray | None]:
    """A stepper on ``mesh`` carrying ``old``'s state; also returns the transferred history.

    Without a length ``u`` (and ``v``, ``a``) are interpolated at the new nodes. With one,
    ``phi`` (smooth: it carries the front) is interpolated and ``u`` is
    :func:`project_displacement`-ed onto it (measured in ``docs/continuum_adapt.md``: the
    stored-energy change per remesh falls from +1.4 % to +0.1 %). The new elements'
    previous strain is that of the new ``u``; ``x_hist`` (the state before the last step,
    for the time estimate and the extrapolated Newton guess) is carried the same way, so
    the estimate compares states on the same manifold. ``bar_rest``: the displacement on
    ``mesh`` at which the ``bars`` are unstrained (default: the transferred one).
    """
    w = interpolation_weights(old.mesh, mesh.p)
    n_u_old = 2 * old.mesh.n_nodes
    grad = props.gradient
    bar_op = None if bars is None else bar_operator(mesh, *bars)
    if (grad is None) != (old.grad is None):
        raise ValueError("transfer: the length term must exist on both meshes or neither")

    def carry(x: NDArray, project: bool = True) -> NDArray:
        u = interpolate_nodal(w, x[:n_u_old], 2)
        if grad is None:
            return u
        phi = interpolate_nodal(w, x[n_u_old:], 1)
        if project:
            u = project_displacement(mesh, u, phi, grad.H, props.mu, bar_op)
        return np.concatenate([u, phi])

    x_new = carry(old.x)
    new = Stepper(mesh, props, rho, x_new[: 2 * mesh.n_nodes], options, bars=bars,
                  bar_rest=bar_rest)
    if grad is not None:
        new.x = x_new
        new.g = mesh.strain(new.u)
    if new.dynamic:
        new.v, new.a = carry(old.v, False), carry(old.a, False)
    hist = None if x_hist is None else carry(x_hist)
    if hist is not None and old.u_prev is not None:
        new.u_prev, new.dt_prev = hist, old.dt_prev
    new._depth = old._depth
    return new, hist


def rebuild_monitors(old: MonitorSet, scene: Scene, mesh: CSTMesh, props: ElementProperties,
                     probe: Probe) -> MonitorSet:
    """The scene's monitors on a new mesh (from their coordinates), histories kept.

    Each monitor's :meth:`~continuum.monitors.Recorder.carry` says what it keeps (a
    profile monitor its sample spacing, so its samples stay the same points).
    """
    new = MonitorSet(scene.monitors, mesh, props, probe)
    new.carry(old, mesh)
    return new


def for_scene(scene: Scene) -> MeshAdapter | None:
    """The scene's adapter (``None`` unless ``[solver] adapt_mesh``); checks what it supports."""
    if not scene.solver.adapt_mesh:
        return None
    if scene.geometry.mesher != "gmsh":
        raise SceneError("solver.adapt_mesh: needs geometry.mesher = 'gmsh' (remeshing), got "
                         f"{scene.geometry.mesher!r}")
    return MeshAdapter(scene, AdaptSettings.from_scene(scene), lines=design_lines(scene))


def adapt(adapter: MeshAdapter, t: float, front_xy: NDArray, stepper: Stepper,
          x_hist: NDArray | None) -> tuple[CSTMesh, ElementProperties, Stepper, NDArray | None]:
    """Remesh around ``front_xy`` and transfer the state; records the energy change.

    Defects: their bars are rebuilt on the new mesh's edges along the (embedded)
    polylines, unstrained at the initial displacement ``adapter.bar_rest`` interpolated
    to the new nodes (exact along the lines: both meshes have edges on them).
    """
    scene = adapter.scene
    adapter.front_xy = front_xy
    mesh = remesh(scene.geometry, front_xy, adapter.limit(), adapter.lines)
    props = adapted_properties(scene, mesh)
    rho = props.rho if props.rho is not None else 0.0
    e0 = stepper.stored_energy()
    bars, rest = None, None
    if scene.defects:
        bars = defect_bars(scene, mesh, props)
        if adapter.bar_rest is not None:
            m0, u0 = adapter.bar_rest
            rest = interpolate_nodal(interpolation_weights(m0, mesh.p), u0, 2)
    new, hist = transfer(stepper, mesh, props, rho, stepper.options, bars, x_hist, rest)
    rec = TransferRecord(t, stepper.mesh.n_elems, mesh.n_elems, e0, new.stored_energy())
    adapter.records.append(rec)
    logger.info("remesh at t = %.4g s: %d -> %d elements, stored energy %+.3g %%", t,
                rec.n_elems_before, rec.n_elems_after,
                100.0 * rec.to_dict()["energy_change_rel"])
    return mesh, props, new, hist


def adapt_summary(adapter: MeshAdapter, n0: int) -> dict[str, Any]:
    """``solver.adapt`` of the summary: sizes, remeshes, element counts, energy changes."""
    recs = [r.to_dict() for r in adapter.records]
    counts = [n0] + [r.n_elems_after for r in adapter.records]
    rel = [abs(r["energy_change_rel"]) for r in recs]
    return {"h_front": adapter.settings.h_front, "h_max": adapter.settings.h_max,
            "pad": adapter.settings.pad, "remeshes": len(recs),
            "max_elements": adapter.settings.max_elements,
            "coarsened_to_limit": adapter.limited,
            "n_elems_initial": n0, "n_elems_final": counts[-1], "n_elems_max": max(counts),
            "energy_change_rel_max": max(rel) if rel else 0.0, "transfers": recs}
