"""The contact passes of :mod:`cellfea.fe.contact` and their stacked node-to-segment search.

A :class:`ContactSurface` is one contact pair, its two passes :class:`ContactSide` (slave
nodes of one face against the segments of the other).

:func:`prepare_search` lists once per cell the master segments of every pass, once per
periodic image near its slaves (:class:`ContactSearch`); :func:`active_pairs` then finds,
for a configuration, every slave's closest segment in one bounded kd-tree query and
decides which slaves are in contact (:func:`closest_points`, :func:`select_contacts`).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from cellfea.fe.contact_kernels import END_FADE

__all__ = [
    "N_CANDIDATES",
    "ContactSearch",
    "ContactSide",
    "ContactSurface",
    "active_pairs",
    "closest_points",
    "face_ends",
    "neighbours",
    "prepare_search",
    "segment_normals",
    "select_contacts",
    "slave_gaps",
]

logger = logging.getLogger(__name__)

N_CANDIDATES = 8  # nearest segments (by midpoint) examined per slave node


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
        reference configuration by :func:`cellfea.fe.contact.prepare_contact`.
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


def face_ends(segments: NDArray) -> NDArray:
    """``(2, n_seg)`` flags: the segment's start / end node is a free end of its face."""
    nodes, counts = np.unique(segments, return_counts=True)
    single = nodes[counts == 1]
    return np.isin(segments, single)


def segment_normals(x1: NDArray, x2: NDArray) -> NDArray:
    """Unit outward normals ``(t_y, -t_x) / |t|`` of segments ``x1 -> x2``, shape ``(2, k)``."""
    t = x2 - x1
    return np.stack([t[1], -t[0]]) / np.sqrt(np.sum(t * t, axis=0))


def neighbours(segments: NDArray) -> tuple[NDArray, NDArray]:
    """Index of the segment ending at each segment's start, and starting at its end (-1: none)."""
    start = {int(a): k for k, a in enumerate(segments[0])}
    end = {int(b): k for k, b in enumerate(segments[1])}
    prev = np.array([end.get(int(a), -1) for a in segments[0]], dtype=np.int64)
    nxt = np.array([start.get(int(b), -1) for b in segments[1]], dtype=np.int64)
    return prev, nxt


def closest_points(xs, a, b, nrm, loc, prev, nxt):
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


def select_contacts(dist, side_sign, cand, xi_raw, t, dd, ends, gap_max):
    """Each slave's closest segment and whether it is in contact there.

    Returns ``(best_seg, fade, active, gap)``: the chosen segment (-1: none), whether the
    slave lies just past a free end (faded contact of the face's line), whether it is in
    contact (penetrating, within ``gap_max``) and its signed gap to the closest segment
    (the face's line where faded; negative: penetrating).

    Beyond the free end of a face the signed gap flips sign around the end vertex: a node
    whose closest point on the face is a free end is not in contact with that face. It is
    decided on the closest segment; masking that segment and taking the next one instead
    measured the gap to a far vertex (an energy jump of kappa/2 w gap_max^2 when that
    distance crossed gap_max, which stalled the backward sweep). A node just past a free
    end keeps the contact of the face's line, faded out (C1) over ``END_FADE`` segment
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
    fade = off_end & (beyond < END_FADE) & np.isfinite(best_d)
    best_g = np.where(fade, g_line, best_g)
    best_seg = np.where(np.isfinite(best_d) & (~off_end | fade), jb_seg, -1)
    active = (best_seg >= 0) & (best_g < 0.0) & (best_g > -gap_max)
    return best_seg, fade, active, best_g


def slave_gaps(cs: ContactSearch, x: NDArray, Fbar: NDArray) -> NDArray:
    """Signed gap of every slave (``cs.slaves`` order) to its pass's closest master segment.

    The gap of :func:`select_contacts` without the ``gap_max`` cut (negative: the node has
    entered the other face); a node whose closest point is past a free end has the
    distance to the face, positive (within the faded margin too: it lies beyond the face's
    end, not inside it, so its line gap is no overlap); ``inf`` where the pass has no
    segment. For output (the deformed states), not for the solve: one unbounded kd-tree
    query per pass.
    """
    gaps = np.full(cs.slaves.shape[0], np.inf)
    if cs.seg.shape[1] == 0:
        return gaps
    off = Fbar @ cs.S
    x1 = x[:, cs.seg[0]] + off
    x2 = x[:, cs.seg[1]] + off
    nrm = segment_normals(x[:, cs.base_seg[0]], x[:, cs.base_seg[1]])
    for p in range(cs.side_bounds.shape[0] - 1):
        lo, hi = cs.side_bounds[p], cs.side_bounds[p + 1]
        inst = np.flatnonzero(cs.seg_side == p)
        if hi == lo or inst.size == 0:
            continue
        xs = x[:, cs.slaves[lo:hi]]
        k = min(N_CANDIDATES, inst.size)
        _, c = cKDTree((0.5 * (x1[:, inst] + x2[:, inst])).T).query(xs.T, k=k)
        cand = inst[np.asarray(c).reshape(hi - lo, k)]
        t, dd, xi_raw, dist, sign = closest_points(
            xs, x1[:, cand], x2[:, cand], nrm, cs.base[cand], cs.prev, cs.nxt
        )
        sl_ = cs.slaves[lo:hi, None]
        shared = ((sl_ == cs.seg[0, cand]) | (sl_ == cs.seg[1, cand])) & cs.zero_shift[cand]
        dist = np.where(shared, np.inf, dist)
        best, fd, _, g = select_contacts(dist, sign, cand, xi_raw, t, dd, cs.ends, np.inf)
        # no segment, or past a free end: the distance to the face
        gaps[lo:hi] = np.where((best < 0) | fd, dist.min(axis=1), g)
    return gaps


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
    the free-end flags (:func:`face_ends`) and the neighbours (:func:`neighbours`) of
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
        ends.append(np.tile(face_ends(side.segments), (1, n_img)))
        base.append(n_base + np.tile(np.arange(n_seg), n_img))
        sside.append(np.full(n_seg * n_img, p))
        pv, nx = neighbours(side.segments)
        prev.append(np.where(pv >= 0, pv + n_base, -1))
        nxt.append(np.where(nx >= 0, nx + n_base, -1))
        bseg.append(side.segments)
        n_base += n_seg
        k = max(k, min(N_CANDIDATES, n_seg * n_img))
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


def active_pairs(cs: ContactSearch, x: NDArray, Fbar: NDArray, gap_max: float):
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
    # a tree built unbalanced (sliding midpoint, no node compaction) answers the same
    # queries and is built in about half the time, which matters: it is rebuilt each call
    tree = cKDTree(
        np.column_stack([mid.T, big * cs.seg_side]), balanced_tree=False, compact_nodes=False
    )
    # A slave in contact has its segment within sqrt(gap_max^2 + (END_FADE l)^2) (the
    # faded end included), so that segment's midpoint lies within R of it; candidates
    # beyond R (distance > gap_max) can neither be chosen nor change the choice, and a
    # slave without any is not in contact. Only the midpoints within R are searched.
    tl = x2 - x1
    ell_s = np.sqrt(np.sum(tl * tl, axis=0))  # segment lengths
    ell = float(np.max(ell_s))
    R = 1.01 * (float(np.hypot(gap_max, END_FADE * ell)) + 0.5 * ell)
    dq, cand = tree.query(
        np.column_stack([xs_all.T, big * cs.slave_side]), k=k, distance_upper_bound=R
    )
    dq, cand = dq.reshape(xs_all.shape[1], k), cand.reshape(xs_all.shape[1], k)
    found = np.isfinite(dq)  # sorted by distance: the found ones come first
    # A slave is in contact only if its closest candidate b lies within
    # hypot(gap_max, END_FADE l_b) of it (else |g| > gap_max, on the segment or along a
    # faded end's line), and a segment's distance is at least its midpoint's minus l / 2:
    # a slave none of whose candidates can pass that test is not in contact, and it is
    # left out before the closest points are computed (the others are unchanged).
    reach_s = 1.01 * np.hypot(gap_max, END_FADE * ell_s) + 0.5 * ell_s  # of each segment
    near = np.nonzero(np.any(found & (dq <= reach_s[np.where(found, cand, 0)]), axis=1))[0]
    if near.size == 0:
        return None
    k = int(np.max(np.sum(found[near], axis=1)))
    missing = ~found[near, :k]
    cand = np.where(missing, 0, cand[near, :k])
    xs = xs_all[:, near]
    slaves, slave_side = cs.slaves[near], cs.slave_side[near]
    nrm = segment_normals(x[:, cs.base_seg[0]], x[:, cs.base_seg[1]])
    t, dd, xi_raw, dist, side_sign = closest_points(
        xs, x1[:, cand], x2[:, cand], nrm, cs.base[cand], cs.prev, cs.nxt
    )
    sl_ = slaves[:, None]
    shared = ((sl_ == seg[0, cand]) | (sl_ == seg[1, cand])) & cs.zero_shift[cand]
    other = cs.seg_side[cand] != slave_side[:, None]  # fewer segments than k in a pass
    dist = np.where(shared | other | missing, np.inf, dist)
    best_seg, fade, active, _ = select_contacts(dist, side_sign, cand, xi_raw, t, dd, cs.ends,
                                                gap_max)
    if not np.any(active):
        return None
    act = np.nonzero(active)[0]
    return near[act], best_seg[act], fade[act], xs_all, x1, x2
