r"""Penalty contact between the faces of slits, including across periodic images.

Each :class:`cellfea.geom.cellmesh.ContactPair` names two faces a and b (boundary edges of
the linear mesh) and a lattice offset of b. Contact is node-to-segment and two-pass
(a's nodes against b's segments, then b's nodes against a's segments). With P2 elements
every face edge is split at its midpoint node into two segments, and the nodes carry
Simpson weights (l/6, 4l/6, l/6), the consistent loads of a uniform pressure.

For a slave node at :math:`\mathbf x_s` and a segment :math:`\mathbf x_1 \to \mathbf x_2`
oriented so that the solid lies on its left, the signed gap is

.. math:: g = (\mathbf x_s - \mathbf x_1)\cdot\mathbf n, \qquad
          \mathbf n = \frac{(t_y, -t_x)}{|\mathbf t|}, \quad \mathbf t = \mathbf x_2 - \mathbf x_1,

negative when the node has entered the solid. The penalty energy per unit thickness is
:math:`\Pi_c = \tfrac{\kappa}{2}\sum_s w_s \langle -g_s\rangle^2` (tapered to zero,
C1, between ``gap_max / 2`` and ``gap_max``: :func:`cellfea.fe.contact_kernels.penalty`) with
the penalty stiffness :math:`\kappa` [Pa/m] and the reference tributary length :math:`w_s` [m].
Positions are current: :math:`\mathbf x = \bar{\mathbf F}(\mathbf X + \mathbf S) +
\mathbf w` where :math:`\mathbf S` is the lattice shift of an image, so contact
contributes to the homogenised stress through :math:`\partial\Pi_c/\partial\bar{\mathbf F}
= \sum_n \mathbf f_n \otimes (\mathbf X_n + \mathbf S_n)`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellfea.fe.contact_kernels import penalty_derivatives, penalty_energy
from cellfea.fe.contact_search import (
    ContactSearch,
    ContactSide,
    ContactSurface,
    active_pairs,
    prepare_search,
)
from cellfea.geom.cellmesh import CellMesh

__all__ = [
    "SEARCH",
    "ContactForces",
    "ContactSearch",
    "contact_forces",
    "exclude_reference_contacts",
    "prepare_contact",
    "prepare_search",
]

logger = logging.getLogger(__name__)

_IMAGE_MARGIN = 0.3  # periodic images of a face within this fraction of |A| are searched
SEARCH: Any = object()  # contact_forces(pairs=SEARCH): run the search (no result given)


@dataclass(frozen=True)
class ContactForces:
    """Active contact interactions of one configuration.

    Attributes
    ----------
    energy
        Penalty energy per unit thickness [J/m].
    nodes
        Node indices ``(3, k)``: slave, segment start, segment end.
    X_eff
        Reference positions of those node instances (image shift included), ``(2, 3, k)``.
    grad
        ``dPi_c/dx``, shape ``(2, 3, k)`` [N/m].
    hess
        ``d2Pi_c/dx2``, shape ``(2, 3, 2, 3, k)`` [Pa].
    max_penetration
        Largest ``-g`` over the slave nodes that face their own segment [m]: the overlap
        with the pair's own face; a node past a free end (faded contact along the face's
        line) does not count (:func:`cellfea.fe.contact_kernels.face_penetration`). 0 when
        nothing penetrates.
    """

    energy: float
    nodes: NDArray
    X_eff: NDArray
    grad: NDArray
    hess: NDArray
    max_penetration: float

    @property
    def n_active(self) -> int:
        """Number of active node-segment interactions."""
        return int(self.nodes.shape[1])

    def dPi_dFbar(self) -> NDArray:
        """Contribution ``sum_n f_n (x) X_eff_n`` to ``dPi/dFbar``, shape ``(2, 2)``."""
        return np.einsum("iak,Jak->iJ", self.grad, self.X_eff)


def _facet_lookup(facets: NDArray) -> dict[tuple[int, int], int]:
    return {(int(a), int(b)): k for k, (a, b) in enumerate(facets.T)}


def _oriented_face(
    edges: NDArray, mesh_t: NDArray, p: NDArray, f2t: NDArray, lookup: dict
) -> tuple[NDArray, NDArray]:
    """Orient face edges with the solid on the left; return (edges (2, k), facet ids)."""
    edges = np.asarray(edges, dtype=np.int64).reshape(2, -1)
    fids = np.array([lookup[tuple(sorted((int(a), int(b))))] for a, b in edges.T], dtype=np.int64)
    out = edges.copy()
    for k, (a, b) in enumerate(edges.T):
        e = f2t[0, fids[k]]
        tri = mesh_t[:, e]
        third = next(v for v in tri if v not in (a, b))
        ta, tb, tc = p[:, a], p[:, b], p[:, third]
        area = (tb[0] - ta[0]) * (tc[1] - ta[1]) - (tb[1] - ta[1]) * (tc[0] - ta[0])
        if area < 0:  # third vertex on the right of a -> b: flip
            out[:, k] = (b, a)
    return out, fids


def _side(
    slave_edges: NDArray,
    slave_fids: NDArray,
    master_edges: NDArray,
    master_fids: NDArray,
    p: NDArray,
    n_vertices: int,
    order: int,
    shift: NDArray,
    lattice: NDArray,
) -> ContactSide:
    n_total = n_vertices + (int(max(slave_fids.max(), master_fids.max())) + 1 if order == 2 else 0)
    w = np.zeros(max(n_total, n_vertices))
    ell = np.linalg.norm(p[:, slave_edges[1]] - p[:, slave_edges[0]], axis=0)
    if order == 2:
        np.add.at(w, slave_edges[0], ell / 6.0)
        np.add.at(w, slave_edges[1], ell / 6.0)
        np.add.at(w, n_vertices + slave_fids, 4.0 * ell / 6.0)
        mid = n_vertices + master_fids
        segs = np.concatenate(
            [np.stack([master_edges[0], mid]), np.stack([mid, master_edges[1]])], axis=1
        )
    else:
        np.add.at(w, slave_edges[0], ell / 2.0)
        np.add.at(w, slave_edges[1], ell / 2.0)
        segs = master_edges
    if not np.any(shift):
        # a vertex of both faces (the corner where a ligament side meets a slit face) is
        # no slave of the other face: it lies on the master face's extension at rest, and
        # any deformation would read as a penetration
        w[np.intersect1d(slave_edges, master_edges)] = 0.0
    slaves = np.nonzero(w > 0)[0]
    return ContactSide(
        slaves=slaves,
        weights=w[slaves],
        segments=segs,
        shift=np.asarray(shift, dtype=float),
        images=_near_images(p, slaves, segs, np.asarray(shift, dtype=float), lattice),
    )


def _near_images(p, slaves, segs, shift, lattice) -> NDArray:
    """Lattice translations (n1, n2 in -1..1) that bring the master face near the slaves."""
    A = np.asarray(lattice, dtype=float)
    margin = _IMAGE_MARGIN * float(min(np.linalg.norm(A[:, 0]), np.linalg.norm(A[:, 1])))
    ps = p[:, slaves[slaves < p.shape[1]]] if np.any(slaves < p.shape[1]) else p[:, :1]
    mv = np.unique(segs)
    pm = p[:, mv[mv < p.shape[1]]] + shift[:, None]
    lo_s, hi_s = ps.min(axis=1), ps.max(axis=1)
    keep = []
    for i in (0, -1, 1):
        for j in (0, -1, 1):
            t = i * A[:, 0] + j * A[:, 1]
            lo_m, hi_m = pm.min(axis=1) + t, pm.max(axis=1) + t
            gap = np.maximum(0.0, np.maximum(lo_m - hi_s, lo_s - hi_m))
            if (i == 0 and j == 0) or np.linalg.norm(gap) < margin:
                keep.append(t)
    return np.stack(keep, axis=1)


def prepare_contact(mesh: CellMesh, skfem_mesh, order: int) -> tuple[ContactSurface, ...]:
    """Turn the contact pairs of ``mesh`` into node-to-segment data for P``order`` nodes.

    Parameters
    ----------
    mesh
        The cell mesh with its contact pairs.
    skfem_mesh
        ``skfem.MeshTri`` of the same ``p, t`` (its facet numbering fixes the P2
        midpoint nodes, ``n_vertices + facet``).
    order
        Element order, 1 or 2.

    Returns
    -------
    tuple of ContactSurface
    """
    if not mesh.contact:
        return ()
    lookup = _facet_lookup(skfem_mesh.facets)
    p = np.asarray(mesh.p, dtype=float)
    nv = p.shape[1]
    A = np.asarray(mesh.lattice, dtype=float)
    out = []
    for pair in mesh.contact:
        ea, fa = _oriented_face(pair.facets_a, skfem_mesh.t, p, skfem_mesh.f2t, lookup)
        eb, fb = _oriented_face(pair.facets_b, skfem_mesh.t, p, skfem_mesh.f2t, lookup)
        S = pair.shift_b[0] * A[:, 0] + pair.shift_b[1] * A[:, 1]
        out.append(
            ContactSurface(
                name=pair.name,
                sides=(
                    _side(ea, fa, eb, fb, p, nv, order, S, A),
                    _side(eb, fb, ea, fa, p, nv, order, -S, A),
                ),
            )
        )
    return tuple(out)


def _all_sides(
    cs: ContactSearch, X, x, Fbar, kappa, gap_max, derivatives: bool, pairs: Any = SEARCH
):
    """Penalty terms of every pass (:func:`~fe.contact_search.active_pairs`, :func:`_terms`).

    Returns a list with one entry per pass: None, or the pass's terms (with ``ids`` and
    the rest None unless ``derivatives``: energy only). ``pairs``: the search's result
    for ``x`` if the caller has it, else :data:`SEARCH` (search here).
    """
    n_pass = cs.side_bounds.shape[0] - 1
    out: list = [None] * n_pass
    if pairs is SEARCH:
        pairs = active_pairs(cs, x, Fbar, gap_max)
    if pairs is None:
        return out
    sl_all, sg_all, fd_all, xs_all, x1, x2 = pairs
    for p in np.unique(cs.slave_side[sl_all]):
        lo, hi = cs.side_bounds[p], cs.side_bounds[p + 1]
        m = (sl_all >= lo) & (sl_all < hi)
        out[p] = _terms(
            cs, sl_all[m], sg_all[m], fd_all[m], xs_all, x1, x2, X, kappa, gap_max, derivatives
        )
    return out


def _terms(cs, sl, sg, fd, xs, x1, x2, X, kappa, gap_max, derivatives):
    """Penalty terms of the active slaves ``sl`` (in ``cs.slaves``) of one pass."""
    seg = cs.seg
    w = cs.weights[sl]
    if not derivatives:
        energy, pen = penalty_energy(xs[:, sl], x1[:, sg], x2[:, sg], fd, w, kappa, gap_max)
        return energy, pen, None, None, None, None
    energy, pen, grad, hess = penalty_derivatives(
        xs[:, sl], x1[:, sg], x2[:, sg], fd, w, kappa, gap_max
    )
    ids = np.stack([cs.slaves[sl], seg[0, sg], seg[1, sg]])
    Xr = X[:, ids]
    Xr[:, 1:, :] += cs.S[:, sg][:, None, :]
    return energy, pen, ids, Xr, grad, hess


def contact_forces(
    surfaces: tuple[ContactSurface, ...],
    X: NDArray,
    x: NDArray,
    Fbar: NDArray,
    kappa: float,
    gap_max: float,
    *,
    search: ContactSearch | None = None,
    derivatives: bool = True,
    pairs: Any = SEARCH,
) -> ContactForces:
    """Evaluate the penalty contact of the current configuration.

    Parameters
    ----------
    surfaces
        From :func:`prepare_contact`.
    X, x
        Reference and current node positions, shape ``(2, n_nodes)`` [m].
    Fbar
        Macroscopic deformation gradient (maps the image shifts), shape ``(2, 2)``.
    kappa
        Penalty stiffness [Pa/m].
    gap_max
        Penetrations deeper than this [m] are ignored (node behind the far side of a
        thin piece, not in contact).
    search
        ``prepare_search(surfaces)``, made once by the caller (made here if not). The master
        faces are seen with the images that :func:`prepare_contact` found near the slaves
        (``ContactSide.images``).
    derivatives
        ``False``: only ``energy`` and ``max_penetration`` (no interactions listed), for
        line searches.
    pairs
        ``active_pairs(search, x, Fbar, gap_max)`` when the caller already has it for this
        ``x`` (:func:`cellfea.fe.contact_search.active_pairs`; ``None``: nothing touches);
        the default :data:`SEARCH` searches here.

    Returns
    -------
    ContactForces
    """
    if search is None:
        search = prepare_search(surfaces)
    nodes, Xe, grads, hesss = [], [], [], []
    energy = 0.0
    max_pen = 0.0
    for out in _all_sides(search, X, x, Fbar, kappa, gap_max, derivatives, pairs):
        if out is None:
            continue
        e, pen, ids, Xr, gr, he = out
        energy += e
        max_pen = max(max_pen, pen)
        if derivatives:
            nodes.append(ids)
            Xe.append(Xr)
            grads.append(gr)
            hesss.append(he)
    if nodes:
        return ContactForces(
            energy=energy,
            nodes=np.concatenate(nodes, axis=1),
            X_eff=np.concatenate(Xe, axis=2),
            grad=np.concatenate(grads, axis=2),
            hess=np.concatenate(hesss, axis=4),
            max_penetration=max_pen,
        )
    return ContactForces(
        energy=energy,
        nodes=np.zeros((3, 0), dtype=np.int64),
        X_eff=np.zeros((2, 3, 0)),
        grad=np.zeros((2, 3, 0)),
        hess=np.zeros((2, 3, 2, 3, 0)),
        max_penetration=max_pen,
    )


def exclude_reference_contacts(
    surfaces: tuple[ContactSurface, ...], X: NDArray, gap_max: float
) -> tuple[tuple[ContactSurface, ...], int]:
    """Drop slave nodes that already 'penetrate' in the reference configuration.

    Near a slit's end the two faces meet at a concave corner, and a node of one face can
    lie behind the other face's last segment although nothing touches. Such nodes are
    removed from the slave sets once, before the solve.

    Returns
    -------
    tuple
        The cleaned surfaces and the number of slave nodes removed.
    """
    cs = prepare_search(surfaces)
    touching = np.zeros(cs.slaves.shape[0], dtype=bool)
    pairs = active_pairs(cs, X, np.eye(2), gap_max)
    if pairs is not None:
        touching[pairs[0]] = True
    out = []
    n_removed = 0
    p = 0
    for surf in surfaces:
        sides = []
        for side in surf.sides:
            bad = touching[cs.side_bounds[p] : cs.side_bounds[p + 1]]
            p += 1
            n_removed += int(np.count_nonzero(bad))
            sides.append(replace(side, slaves=side.slaves[~bad], weights=side.weights[~bad]))
        out.append(replace(surf, sides=tuple(sides)))
    if n_removed:
        logger.info("contact: %d slave node(s) inside the other face at rest, excluded", n_removed)
    return tuple(out), n_removed
