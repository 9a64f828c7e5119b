r"""Penalty contact between the faces of slits, including across periodic images.

Each :class:`cellfea.cellmesh.ContactPair` names two faces a and b (boundary edges of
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
C1, between ``gap_max / 2`` and ``gap_max``: :func:`_penalty`) with the penalty
stiffness :math:`\kappa` [Pa/m] and the reference tributary length :math:`w_s` [m].
Positions are current: :math:`\mathbf x = \bar{\mathbf F}(\mathbf X + \mathbf S) +
\mathbf w` where :math:`\mathbf S` is the lattice shift of an image, so contact
contributes to the homogenised stress through :math:`\partial\Pi_c/\partial\bar{\mathbf F}
= \sum_n \mathbf f_n \otimes (\mathbf X_n + \mathbf S_n)`.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from cellfea.cellmesh import CellMesh

__all__ = [
    "ContactForces",
    "ContactSearch",
    "ContactSide",
    "ContactSurface",
    "contact_forces",
    "exclude_reference_contacts",
    "prepare_contact",
    "prepare_search",
]

logger = logging.getLogger(__name__)

_N_CANDIDATES = 8  # nearest segments (by midpoint) examined per slave node
_END_FADE = 0.15  # past a free end, contact fades out over this many segment lengths
_IMAGE_MARGIN = 0.3  # periodic images of a face within this fraction of |A| are searched


@dataclass(frozen=True)
class ContactSide:
    """One pass of a contact pair: slave nodes of one face against segments of the other.

    Attributes
    ----------
    slaves
        P-node indices of the slave face, shape ``(n_s,)``.
    weights
        Reference tributary length of each slave node [m], shape ``(n_s,)``.
    segments
        Node indices ``(2, n_seg)`` of the master face, oriented with the solid on the left.
    shift
        Reference lattice shift added to the master face, shape ``(2,)`` [m].
    images
        Further lattice translations of the master face that come near the slaves
        (``(2, n_img)`` [m], the zero translation included), chosen once from the
        reference configuration by :func:`prepare_contact`.
    """

    slaves: NDArray
    weights: NDArray
    segments: NDArray
    shift: NDArray
    images: NDArray = dataclasses.field(default_factory=lambda: np.zeros((2, 1)))


@dataclass(frozen=True)
class ContactSurface:
    """Both passes of one contact pair."""

    name: str
    sides: tuple[ContactSide, ContactSide]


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
        Largest ``-g`` over all slave nodes [m] (0 when nothing penetrates).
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


def _to_nodes(f_d: NDArray, f_t: NDArray, H_dt: NDArray, H_tt: NDArray):
    """Gradient and Hessian over the nodes (slave, x1, x2) from derivatives in d and t.

    For ``f(d, t)`` with ``d = x_s - x1``, ``t = x2 - x1``: gradient ``(2, 3, k)`` and
    Hessian ``(2, 3, 2, 3, k)``; ``H_dd = 0`` in both uses (the gap and the segment
    coordinate are linear in ``d``).
    """
    grad = np.stack([f_d, -f_d - f_t, f_t], axis=1)
    cd = np.array([1.0, -1.0, 0.0])
    ct = np.array([0.0, -1.0, 1.0])
    hess = (
        np.einsum("a,b,ijk->iajbk", cd, ct, H_dt)
        + np.einsum("a,b,jik->iajbk", ct, cd, H_dt)
        + np.einsum("a,b,ijk->iajbk", ct, ct, H_tt)
    )
    return grad, hess


def _gap_derivatives(d: NDArray, t: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Gap g(d, t) = (d_x t_y - d_y t_x)/|t| and its derivatives, batch axis last."""
    m = np.sqrt(t[0] ** 2 + t[1] ** 2)
    c = d[0] * t[1] - d[1] * t[0]
    g = c / m
    g_d = np.stack([t[1], -t[0]]) / m
    e = np.stack([-d[1], d[0]])
    g_t = e / m - c * t / m**3
    m3 = m**3
    H_dt = np.stack(
        [
            np.stack([-t[0] * t[1] / m3, 1.0 / m - t[1] ** 2 / m3]),
            np.stack([-1.0 / m + t[0] ** 2 / m3, t[0] * t[1] / m3]),
        ]
    )
    eye = np.eye(2)[:, :, None]
    H_tt = (
        -(np.einsum("ik,jk->ijk", e, t) + np.einsum("ik,jk->ijk", t, e)) / m3
        - c * eye / m3
        + 3.0 * c * np.einsum("ik,jk->ijk", t, t) / m**5
    )
    grad, hess = _to_nodes(g_d, g_t, H_dt, H_tt)
    return g, grad, hess, m


def _xi_derivatives(d: NDArray, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Segment coordinate ``xi = d.t / t.t`` and its derivatives over (slave, x1, x2)."""
    tt = np.sum(t * t, axis=0)
    dt = np.sum(d * t, axis=0)
    xi = dt / tt
    x_d = t / tt
    x_t = d / tt - 2.0 * dt * t / tt**2
    eye = np.eye(2)[:, :, None]
    tt_ = np.einsum("ik,jk->ijk", t, t)
    H_dt = eye / tt - 2.0 * tt_ / tt**2
    H_tt = (
        -2.0 * (np.einsum("ik,jk->ijk", d, t) + np.einsum("ik,jk->ijk", t, d)) / tt**2
        - 2.0 * dt * eye / tt**2
        + 8.0 * dt * tt_ / tt**3
    )
    grad, hess = _to_nodes(x_d, x_t, H_dt, H_tt)
    return xi, grad, hess


def _vertex_gap(dv: NDArray, end: int) -> tuple[NDArray, NDArray, NDArray]:
    """Gap ``g = -|d|``, ``d = x_s - x_end``, of a slave inside the solid beyond a segment end."""
    r = np.sqrt(np.sum(dv * dv, axis=0))
    nhat = dv / r
    g = -r
    k = dv.shape[1]
    grad = np.zeros((2, 3, k))
    grad[:, 0] = -nhat
    grad[:, end] = nhat
    H = -(np.eye(2)[:, :, None] - np.einsum("ik,jk->ijk", nhat, nhat)) / r
    hess = np.zeros((2, 3, 2, 3, k))
    hess[:, 0, :, 0] = H
    hess[:, end, :, end] = H
    hess[:, 0, :, end] = -H
    hess[:, end, :, 0] = -H
    return g, grad, hess


def _face_ends(segments: NDArray) -> NDArray:
    """``(2, n_seg)`` flags: the segment's start / end node is a free end of its face."""
    nodes, counts = np.unique(segments, return_counts=True)
    single = nodes[counts == 1]
    return np.isin(segments, single)


def _penalty(p: NDArray, kappa: float, gap_max: float) -> tuple[NDArray, NDArray, NDArray]:
    r"""Penalty energy per tributary length of a penetration ``p = -g >= 0`` and its derivatives.

    .. math:: \phi(p) = \tfrac{\kappa}{2} p^2 \quad (p \le p_1 = g_{max}/2),

    then a cubic Hermite from :math:`(\phi(p_1), \kappa p_1)` down to
    :math:`(0, 0)` at :math:`p = g_{max}`, beyond which a node is not in contact. The
    energy is C1 at the cut-off: a hard cut switched :math:`\tfrac{\kappa}{8} w g_{max}^2`
    on and off when a node far behind a face (not a real contact; real penetrations are
    orders of magnitude below ``g_max``) crossed ``g_max``, and stalled the line search.
    """
    p1 = 0.5 * gap_max
    L = gap_max - p1
    t = np.clip((p - p1) / L, 0.0, 1.0)
    E1, D1 = 0.5 * kappa * p1**2, kappa * p1
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h00_t, h10_t = 6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1
    h00_tt, h10_tt = 12 * t - 6, 6 * t - 4
    taper = p > p1
    phi = np.where(taper, E1 * h00 + L * D1 * h10, 0.5 * kappa * p**2)
    phi_p = np.where(taper, (E1 * h00_t + L * D1 * h10_t) / L, kappa * p)
    phi_pp = np.where(taper, (E1 * h00_tt + L * D1 * h10_tt) / L**2, kappa)
    phi_pp = np.where(p < gap_max, phi_pp, 0.0)
    return phi, phi_p, phi_pp


def _segment_normals(x1: NDArray, x2: NDArray) -> NDArray:
    """Unit outward normals ``(t_y, -t_x) / |t|`` of segments ``x1 -> x2``, shape ``(2, k)``."""
    t = x2 - x1
    return np.stack([t[1], -t[0]]) / np.sqrt(np.sum(t * t, axis=0))


def _neighbours(segments: NDArray) -> tuple[NDArray, NDArray]:
    """Index of the segment ending at each segment's start, and starting at its end (-1: none)."""
    start = {int(a): k for k, a in enumerate(segments[0])}
    end = {int(b): k for k, b in enumerate(segments[1])}
    prev = np.array([end.get(int(a), -1) for a in segments[0]], dtype=np.int64)
    nxt = np.array([start.get(int(b), -1) for b in segments[1]], dtype=np.int64)
    return prev, nxt


def _closest_points(xs, a, b, nrm, loc, prev, nxt):
    """Closest points of slaves ``xs`` (2, n_s) on candidate segments ``a -> b`` (2, n_s, k).

    Returns ``t = b - a``, ``dd = xs - a``, the raw parameter ``xi_raw`` (outside [0, 1]
    past an end), the distance and the side sign. Which side: the segment's outward normal
    ``nrm[:, loc]``, or at a vertex (closest point a segment end) the sum of the normals of
    the two segments meeting there (``prev``/``nxt`` neighbours, -1 at a free end). With
    the segment's own normal alone, a node in a vertex's region is "inside" for one
    neighbour and "outside" for the other, and the tie flipped the contact on and off.
    """
    t = b - a
    dd = xs[:, :, None] - a
    tt = np.einsum("isk,isk->sk", t, t)
    xi_raw = np.einsum("isk,isk->sk", dd, t) / tt
    xi = np.clip(xi_raw, 0.0, 1.0)
    dvec = dd - xi * t
    dist = np.sqrt(np.einsum("isk,isk->sk", dvec, dvec))
    N = nrm[:, loc]
    for adj, mask in ((prev, xi_raw < 0.0), (nxt, xi_raw > 1.0)):
        j = adj[loc]
        use = mask & (j >= 0)
        N = np.where(use, N + nrm[:, np.where(j >= 0, j, 0)], N)
    side_sign = np.sign(np.einsum("isk,isk->sk", dvec, N))
    return t, dd, xi_raw, dist, side_sign


def _select_contacts(dist, side_sign, cand, xi_raw, t, dd, ends, gap_max):
    """Each slave's closest segment and whether it is in contact there.

    Returns ``(best_seg, fade, active)``: the chosen segment (-1: none), whether the slave
    lies just past a free end (faded contact of the face's line) and whether it is in
    contact (penetrating, within ``gap_max``).

    Beyond the free end of a face the signed gap flips sign around the end vertex: a node
    whose closest point on the face is a free end is not in contact with that face. It is
    decided on the closest segment; masking that segment and taking the next one instead
    measured the gap to a far vertex (an energy jump of kappa/2 w gap_max^2 when that
    distance crossed gap_max, which stalled the backward sweep). A node just past a free
    end keeps the contact of the face's line, faded out (C1) over ``_END_FADE`` segment
    lengths, instead of losing it at once: a penetrating node sliding past the end switched
    kappa/2 w g^2 off (stall near the snap back, P2 h_hinge 0.7, eps 0.126). A fade of 0.5
    segments added small energy jumps on the open branch (P1, eps 0.24 and 0.22); 0.15
    does not.
    """
    jbest = np.argmin(dist, axis=1)
    rows = np.arange(dist.shape[0])
    best_d = dist[rows, jbest]
    best_g = side_sign[rows, jbest] * best_d
    jb_seg = cand[rows, jbest]
    xi_b = xi_raw[rows, jbest]
    beyond = np.where(ends[0, jb_seg] & (xi_b < 0.0), -xi_b, 0.0)
    beyond = np.where(ends[1, jb_seg] & (xi_b > 1.0), xi_b - 1.0, beyond)
    off_end = beyond > 0.0
    tb = t[:, rows, jbest]
    g_line = (dd[0, rows, jbest] * tb[1] - dd[1, rows, jbest] * tb[0]) / np.sqrt(
        np.sum(tb * tb, axis=0)
    )
    fade = off_end & (beyond < _END_FADE) & np.isfinite(best_d)
    best_g = np.where(fade, g_line, best_g)
    best_seg = np.where(np.isfinite(best_d) & (~off_end | fade), jb_seg, -1)
    active = (best_seg >= 0) & (best_g < 0.0) & (best_g > -gap_max)
    return best_seg, fade, active


def _fade(d, t, fd, dg, d2g, A, B, phi, w, grad, hess):
    """Fade the contact of slaves ``fd`` just past a free end by ``s(xi)`` (C1, in place).

    ``s = 1 - 3 u^2 + 2 u^3`` with ``u = beyond / _END_FADE`` (``beyond = -xi`` or
    ``xi - 1``); the gradient and Hessian (``grad``, ``hess``, updated in place) get the
    product-rule terms of ``s(xi(x)) phi(g(x))``. Returns the faded ``phi``.
    """
    xi_f, dxi, d2xi = _xi_derivatives(d[:, fd], t[:, fd])
    sgn = np.where(xi_f < 0.0, -1.0, 1.0)  # beyond = -xi or xi - 1
    u = np.where(xi_f < 0.0, -xi_f, xi_f - 1.0) / _END_FADE
    sf = 1.0 - 3.0 * u**2 + 2.0 * u**3
    s1 = sgn * (-6.0 * u + 6.0 * u**2) / _END_FADE  # d s / d xi
    s2 = (-6.0 + 12.0 * u) / _END_FADE**2  # d2 s / d xi2
    gf, Af, Bf, phif, wf = dg[:, :, fd], A[fd], B[fd], phi[fd], w[fd]
    grad[:, :, fd] = wf * (sf * Af * gf + phif * s1 * dxi)
    cross = np.einsum("iak,jbk->iajbk", gf, dxi) + np.einsum("iak,jbk->iajbk", dxi, gf)
    hess[..., fd] = wf * (
        sf * (Bf * np.einsum("iak,jbk->iajbk", gf, gf) + Af * d2g[..., fd])
        + Af * s1 * cross
        + phif * (s2 * np.einsum("iak,jbk->iajbk", dxi, dxi) + s1 * d2xi)
    )
    phi = phi.copy()
    phi[fd] = phif * sf
    return phi


def _instances(side: ContactSide) -> tuple[int, NDArray, NDArray]:
    """The master segments of a pass, once per image: ``(n_images, seg (2, T), S (2, T))``.

    The images are those near the slaves (``side.images``); ``S`` is the pass shift plus
    the image.
    """
    n_img = side.images.shape[1]
    n_seg = side.segments.shape[1]
    seg = np.tile(side.segments, (1, n_img))
    S_all = np.repeat(np.stack([side.shift + im for im in side.images.T], axis=1), n_seg, axis=1)
    return n_img, seg, S_all


@dataclass(frozen=True)
class ContactSearch:
    """All passes of all contact pairs stacked into one node-to-segment search.

    Built once per cell by :func:`prepare_search`; :func:`contact_forces` then runs the
    search of every pass in one set of array operations (the same arithmetic, node by
    node, as one pass at a time). Master segments are listed once per image translation
    (``T`` instances in all), slave nodes once per pass (``n_sl`` in all).
    """

    seg: NDArray  # (2, T) node indices of each segment instance
    S: NDArray  # (2, T) reference shift (pass shift + image) of each instance
    zero_shift: NDArray  # (T,) the instance is not shifted
    ends: NDArray  # (2, T) free-end flags of the instance's nodes
    base: NDArray  # (T,) index of the instance's segment in the untranslated list
    seg_side: NDArray  # (T,) pass of the instance
    base_seg: NDArray  # (2, n_base) untranslated segments of all passes
    prev: NDArray  # (n_base,) previous segment of the face (untranslated index), -1: none
    nxt: NDArray  # (n_base,) next segment of the face, -1: none
    slaves: NDArray  # (n_sl,) slave nodes
    weights: NDArray  # (n_sl,) tributary lengths [m]
    slave_side: NDArray  # (n_sl,) pass of each slave
    side_bounds: NDArray  # (n_pass + 1,) slave ranges of the passes
    k: int  # candidates per slave (the largest of the per-pass counts)


def prepare_search(surfaces: tuple[ContactSurface, ...]) -> ContactSearch:
    """Stack the passes of ``surfaces`` for :func:`contact_forces` (see :class:`ContactSearch`).

    Each pass's master segments are listed once per image of ``ContactSide.images``, with
    the free-end flags (:func:`_face_ends`) and the neighbours (:func:`_neighbours`) of
    its face.
    """
    seg, S, zs, ends, base, sside, bseg, prev, nxt = [], [], [], [], [], [], [], [], []
    slaves, weights, slside, bounds = [], [], [], [0]
    n_base = 0
    k = 1
    sides = [side for surf in surfaces for side in surf.sides]
    for p, side in enumerate(sides):
        n_img, seg_p, S_all = _instances(side)
        n_seg = side.segments.shape[1]
        seg.append(seg_p)
        S.append(S_all)
        zs.append(np.all(S_all == 0.0, axis=0))
        ends.append(np.tile(_face_ends(side.segments), (1, n_img)))
        base.append(n_base + np.tile(np.arange(n_seg), n_img))
        sside.append(np.full(n_seg * n_img, p))
        pv, nx = _neighbours(side.segments)
        prev.append(np.where(pv >= 0, pv + n_base, -1))
        nxt.append(np.where(nx >= 0, nx + n_base, -1))
        bseg.append(side.segments)
        n_base += n_seg
        k = max(k, min(_N_CANDIDATES, n_seg * n_img))
        slaves.append(side.slaves)
        weights.append(side.weights)
        slside.append(np.full(side.slaves.shape[0], p))
        bounds.append(bounds[-1] + side.slaves.shape[0])

    def cat(v, axis=-1, shape=(0,), dtype=float):
        return np.concatenate(v, axis=axis) if v else np.zeros(shape, dtype=dtype)

    return ContactSearch(
        seg=cat(seg, shape=(2, 0), dtype=np.int64),
        S=cat(S, shape=(2, 0)),
        zero_shift=cat(zs, dtype=bool),
        ends=cat(ends, shape=(2, 0), dtype=bool),
        base=cat(base, dtype=np.int64),
        seg_side=cat(sside, dtype=np.int64),
        base_seg=cat(bseg, shape=(2, 0), dtype=np.int64),
        prev=cat(prev, dtype=np.int64),
        nxt=cat(nxt, dtype=np.int64),
        slaves=cat(slaves, dtype=np.int64),
        weights=cat(weights),
        slave_side=cat(slside, dtype=np.int64),
        side_bounds=np.asarray(bounds, dtype=np.int64),
        k=k,
    )


def _active_pairs(cs: ContactSearch, x: NDArray, Fbar: NDArray, gap_max: float):
    """The node-to-segment search of every pass at once: which slaves touch which segment.

    Returns None when nothing touches, else ``(sl, sg, fd, xs, x1, x2)``: the active
    slaves (indices into ``cs.slaves``), their segment instances, whether each lies just
    past a free end (faded), and the current positions of all slaves and all segment
    instances' ends.
    """
    seg = cs.seg
    if seg.shape[1] == 0 or cs.slaves.shape[0] == 0:
        return None
    off = Fbar @ cs.S
    xs_all = x[:, cs.slaves]
    x1 = x[:, seg[0]] + off
    x2 = x[:, seg[1]] + off
    k = min(cs.k, seg.shape[1])
    # one tree for all passes: a third coordinate, equal within a pass and far apart
    # between passes, keeps each slave's nearest midpoints on its own pass's master face
    mid = 0.5 * (x1 + x2)
    big = 1e3 * (float(np.max(np.abs(x))) + float(np.max(np.abs(off))) + 1.0)
    tree = cKDTree(np.column_stack([mid.T, big * cs.seg_side]))
    # A slave in contact has its segment within sqrt(gap_max^2 + (_END_FADE l)^2) (the
    # faded end included), so that segment's midpoint lies within R of it; candidates
    # beyond R (distance > gap_max) can neither be chosen nor change the choice, and a
    # slave without any is not in contact. Only the midpoints within R are searched.
    tl = x2 - x1
    ell = float(np.sqrt(np.max(np.sum(tl * tl, axis=0))))
    R = 1.01 * (float(np.hypot(gap_max, _END_FADE * ell)) + 0.5 * ell)
    dq, cand = tree.query(
        np.column_stack([xs_all.T, big * cs.slave_side]), k=k, distance_upper_bound=R
    )
    dq, cand = dq.reshape(xs_all.shape[1], k), cand.reshape(xs_all.shape[1], k)
    found = np.isfinite(dq)  # sorted by distance: the found ones come first
    near = np.nonzero(found[:, 0])[0]
    if near.size == 0:
        return None
    k = int(np.max(np.sum(found[near], axis=1)))
    missing = ~found[near, :k]
    cand = np.where(missing, 0, cand[near, :k])
    xs = xs_all[:, near]
    slaves, slave_side = cs.slaves[near], cs.slave_side[near]
    nrm = _segment_normals(x[:, cs.base_seg[0]], x[:, cs.base_seg[1]])
    t, dd, xi_raw, dist, side_sign = _closest_points(
        xs, x1[:, cand], x2[:, cand], nrm, cs.base[cand], cs.prev, cs.nxt
    )
    sl_ = slaves[:, None]
    shared = ((sl_ == seg[0, cand]) | (sl_ == seg[1, cand])) & cs.zero_shift[cand]
    other = cs.seg_side[cand] != slave_side[:, None]  # fewer segments than k in a pass
    dist = np.where(shared | other | missing, np.inf, dist)
    best_seg, fade, active = _select_contacts(
        dist, side_sign, cand, xi_raw, t, dd, cs.ends, gap_max
    )
    if not np.any(active):
        return None
    act = np.nonzero(active)[0]
    return near[act], best_seg[act], fade[act], xs_all, x1, x2


def _all_sides(cs: ContactSearch, X, x, Fbar, kappa, gap_max, derivatives: bool):
    """The penalty terms of every pass (:func:`_active_pairs`, then :func:`_terms`).

    Returns a list with one entry per pass: None, or the pass's terms (with ``ids`` and
    the rest None unless ``derivatives``: energy only).
    """
    n_pass = cs.side_bounds.shape[0] - 1
    out: list = [None] * n_pass
    pairs = _active_pairs(cs, x, Fbar, gap_max)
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


def _penalty_derivatives(xs, v1, v2, fd, w, kappa, gap_max):
    """Energy, largest penetration, gradient and Hessian of contact pairs (columns).

    ``xs`` the slaves, ``v1, v2`` the ends of their segments (current positions), ``fd``
    the pairs past a free end (faded), ``w`` the slaves' weights. A slave whose closest
    point is a segment end has the vertex gap ``g = -|x_s - x_end|``.
    """
    d = xs - v1
    t = v2 - v1
    xi = np.sum(d * t, axis=0) / np.sum(t * t, axis=0)
    g, dg, d2g, _ = _gap_derivatives(d, t)
    for end, mask in ((1, (xi < 0.0) & ~fd), (2, (xi > 1.0) & ~fd)):
        if not np.any(mask):
            continue
        ve = v1[:, mask] if end == 1 else v2[:, mask]
        gv, dgv, d2gv = _vertex_gap(xs[:, mask] - ve, end)
        g[mask], dg[:, :, mask], d2g[..., mask] = gv, dgv, d2gv
    phi, phi_p, phi_pp = _penalty(-g, kappa, gap_max)
    pen = float(np.max(-g))
    A, B = -phi_p, phi_pp  # d phi / dg, d2 phi / dg2 (p = -g)
    grad = w * A * dg
    hess = w * (B * np.einsum("iak,jbk->iajbk", dg, dg) + A * d2g)
    if np.any(fd):
        phi = _fade(d, t, fd, dg, d2g, A, B, phi, w, grad, hess)
    return float(np.sum(w * phi)), pen, grad, hess


def _terms(cs, sl, sg, fd, xs, x1, x2, X, kappa, gap_max, derivatives):
    """Penalty terms of the active slaves ``sl`` (in ``cs.slaves``) of one pass."""
    seg = cs.seg
    w = cs.weights[sl]
    if not derivatives:  # the gaps of _gap_derivatives and _vertex_gap, nothing else
        d = xs[:, sl] - x1[:, sg]
        t = x2[:, sg] - x1[:, sg]
        xi = np.sum(d * t, axis=0) / np.sum(t * t, axis=0)
        g = (d[0] * t[1] - d[1] * t[0]) / np.sqrt(t[0] ** 2 + t[1] ** 2)
        for end, mask in ((1, (xi < 0.0) & ~fd), (2, (xi > 1.0) & ~fd)):
            if np.any(mask):
                dv = xs[:, sl[mask]] - (x1[:, sg[mask]] if end == 1 else x2[:, sg[mask]])
                g[mask] = -np.sqrt(np.sum(dv * dv, axis=0))
        phi, _, _ = _penalty(-g, kappa, gap_max)
        pen = float(np.max(-g))
        if np.any(fd):
            df, tf = d[:, fd], t[:, fd]
            xi_f = np.sum(df * tf, axis=0) / np.sum(tf * tf, axis=0)  # as in _xi_derivatives
            u = np.where(xi_f < 0.0, -xi_f, xi_f - 1.0) / _END_FADE
            sf = 1.0 - 3.0 * u**2 + 2.0 * u**3
            phi = phi.copy()
            phi[fd] = phi[fd] * sf
        return float(np.sum(w * phi)), pen, None, None, None, None
    energy, pen, grad, hess = _penalty_derivatives(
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

    Returns
    -------
    ContactForces
    """
    if search is None:
        search = prepare_search(surfaces)
    nodes, Xe, grads, hesss = [], [], [], []
    energy = 0.0
    max_pen = 0.0
    for out in _all_sides(search, X, x, Fbar, kappa, gap_max, derivatives):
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
    pairs = _active_pairs(cs, X, np.eye(2), gap_max)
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
