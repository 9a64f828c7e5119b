r"""Periodic constraint for the fluctuation formulation of a cell.

The displacement of a periodic cell under the macroscopic deformation gradient
:math:`\bar{\mathbf F}` is split as

.. math:: \mathbf u(\mathbf X) = (\bar{\mathbf F} - \mathbf I)\mathbf X + \mathbf w(\mathbf X),
          \qquad \mathbf w(\mathbf X + \mathbf A_k) = \mathbf w(\mathbf X),

with the fluctuation ``w`` periodic under the lattice vectors :math:`\mathbf A_k`. The
nodes of a periodic mesh are grouped into classes of nodes that map onto each other by
lattice translations; every class carries one pair of unknowns. One class is pinned
(``w = 0``) to remove the rigid translation. The constraint is the selection matrix
``T`` (``w_full = T q``) with one nonzero per row, so the reduced tangent is
:math:`T^T K T` and the reduced residual :math:`T^T r`.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ["PeriodicMap", "PinnedMap", "align_to_pins", "build_periodic_map", "periodic_pairs",
           "rotation_pin"]

logger = logging.getLogger(__name__)

_MATCH_RTOL = 1e-7  # matching tolerance relative to the smallest lattice vector length


def periodic_pairs(X: NDArray, lattice: NDArray, tol: float | None = None) -> NDArray:
    """Return node pairs ``(i, j)`` with ``X[:, j] = X[:, i] + n1 A1 + n2 A2``.

    Parameters
    ----------
    X
        Node (dof) locations, shape ``(2, n_nodes)`` [m].
    lattice
        Lattice vectors as columns, shape ``(2, 2)`` [m].
    tol
        Matching distance [m]; default ``1e-7`` times the shorter lattice vector.

    Returns
    -------
    NDArray
        Integer array ``(n_pairs, 2)`` of ``(i, j)`` with ``i != j``, translations by
        ``n1, n2`` in ``{-1, 0, 1}`` (corner nodes pair with all their images).
    """
    X = np.asarray(X, dtype=float)
    A = np.asarray(lattice, dtype=float)
    if tol is None:
        tol = _MATCH_RTOL * float(min(np.linalg.norm(A[:, 0]), np.linalg.norm(A[:, 1])))
    tree = cKDTree(X.T)
    pairs = []
    for n1, n2 in itertools.product((-1, 0, 1), repeat=2):
        if n1 == 0 and n2 == 0:
            continue
        shift = n1 * A[:, 0] + n2 * A[:, 1]
        dist, j = tree.query((X + shift[:, None]).T, distance_upper_bound=tol)
        hit = np.isfinite(dist)
        i = np.nonzero(hit)[0]
        pairs.append(np.stack([i, j[hit]], axis=1))
    out = np.concatenate(pairs, axis=0) if pairs else np.zeros((0, 2), dtype=int)
    return out.astype(np.int64)


@dataclass(frozen=True)
class PeriodicMap:
    """Map from full (per-node, per-component) dofs to reduced periodic unknowns.

    Attributes
    ----------
    node_class
        Class index of every node, shape ``(n_nodes,)``; ``-1`` for the pinned class.
    n_classes
        Number of free node classes (the pinned class excluded).
    pairs
        The node pairs found by :func:`periodic_pairs`, shape ``(n_pairs, 2)``.
    pinned
        Node index whose class is pinned.
    """

    node_class: NDArray
    n_classes: int
    pairs: NDArray
    pinned: int

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.node_class.shape[0])

    @property
    def n_dofs(self) -> int:
        """Number of reduced unknowns (2 per free class)."""
        return 2 * self.n_classes

    @property
    def dof_map(self) -> NDArray:
        """Reduced dof of full dof ``2 * node + comp``, shape ``(2 n_nodes,)``; ``-1`` if pinned."""
        c = self.node_class
        out = np.empty(2 * c.shape[0], dtype=np.int64)
        out[0::2] = np.where(c >= 0, 2 * c, -1)
        out[1::2] = np.where(c >= 0, 2 * c + 1, -1)
        return out

    def matrix(self) -> sp.csr_matrix:
        """Constraint matrix ``T``, shape ``(2 n_nodes, n_dofs)``: ``w_full = T q``."""
        m = self.dof_map
        rows = np.nonzero(m >= 0)[0]
        return sp.csr_matrix(
            (np.ones(rows.shape[0]), (rows, m[rows])), shape=(m.shape[0], self.n_dofs)
        )

    def expand(self, q: NDArray) -> NDArray:
        """Return the full fluctuation, shape ``(2, n_nodes)``, from ``q`` (``(n_dofs,)``)."""
        m = self.dof_map
        w = np.where(m >= 0, q[np.maximum(m, 0)], 0.0)
        return w.reshape(-1, 2).T.copy()

    def reduce(self, w: NDArray) -> NDArray:
        """The reduced unknowns ``q`` of a full fluctuation ``w`` ``(2, n_nodes)``.

        ``w`` is shifted to vanish at the pinned node; at nodes of one periodic class the
        value of one of them is taken (equal for a periodic field); held dofs are dropped.
        ``reduce(expand(q)) == q``.
        """
        w = np.asarray(w, dtype=float)
        w = w - w[:, [self.pinned]]
        m = self.dof_map
        ok = m >= 0
        q = np.zeros(self.n_dofs)
        q[m[ok]] = w.T.reshape(-1)[ok]
        return q


def build_periodic_map(
    X: NDArray, lattice: NDArray, pinned: int | None = None, tol: float | None = None,
    free: bool = False,
) -> PeriodicMap:
    """Group periodic images of nodes into classes and pin one class.

    Parameters
    ----------
    X
        Node (dof) locations, shape ``(2, n_nodes)`` [m].
    lattice
        Lattice vectors as columns, shape ``(2, 2)`` [m].
    pinned
        Node whose class is pinned (``w = 0``); default the node nearest the centroid.
    tol
        Matching distance, see :func:`periodic_pairs`.
    free
        The body has no periodic direction (a free patch): finding no pairs is expected,
        not a warning.

    Returns
    -------
    PeriodicMap
    """
    X = np.asarray(X, dtype=float)
    n = X.shape[1]
    pairs = periodic_pairs(X, lattice, tol)
    graph = sp.coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_comp, labels = sp.csgraph.connected_components(graph, directed=False)
    if pairs.shape[0] == 0 and not free:
        logger.warning("build_periodic_map: no periodic node pairs found; is the mesh periodic?")
    if pinned is None:
        c = X.mean(axis=1)
        pinned = int(np.argmin(np.sum((X - c[:, None]) ** 2, axis=0)))
    pc = labels[pinned]
    # renumber classes 0..n_comp-2 in order of first appearance, pinned class -> -1
    order = np.full(n_comp, -1, dtype=np.int64)
    _, first = np.unique(labels, return_index=True)
    k = 0
    for lab in labels[np.sort(first)]:
        if lab != pc:
            order[lab] = k
            k += 1
    node_class = order[labels]
    logger.debug("periodic map: %d nodes, %d pairs, %d free classes", n, pairs.shape[0], k)
    return PeriodicMap(node_class=node_class, n_classes=k, pairs=pairs, pinned=int(pinned))


class PinnedMap(PeriodicMap):
    """A :class:`PeriodicMap` with some further full dofs held at zero.

    A free patch (no periodic direction) keeps a rigid rotation after the one pinned
    class; holding the ``y`` component of a second node far from the pinned one removes
    it without restraining any deformation.
    """

    def __init__(self, base: PeriodicMap, fixed: NDArray) -> None:
        object.__setattr__(self, "node_class", base.node_class)
        object.__setattr__(self, "n_classes", base.n_classes)
        object.__setattr__(self, "pairs", base.pairs)
        object.__setattr__(self, "pinned", base.pinned)
        m = PeriodicMap.dof_map.fget(base).copy()  # type: ignore[attr-defined]
        fixed = np.asarray(fixed, dtype=np.int64)
        drop = np.unique(m[fixed][m[fixed] >= 0])
        keep = np.ones(base.n_dofs, dtype=bool)
        keep[drop] = False
        new = np.cumsum(keep) - 1
        m = np.where(m >= 0, np.where(keep[np.maximum(m, 0)], new[np.maximum(m, 0)], -1), -1)
        object.__setattr__(self, "_map", m)
        object.__setattr__(self, "_n", int(keep.sum()))

    @property
    def n_dofs(self) -> int:
        """Number of reduced unknowns."""
        return self._n

    @property
    def dof_map(self) -> NDArray:
        """Reduced dof of full dof ``2 * node + comp``; ``-1`` where held."""
        return self._map


def rotation_pin(X: NDArray, pinned: int) -> int:
    """The full dof (``2 node + 1``: its ``y``) that removes a free body's rigid rotation.

    The node farthest from ``pinned`` along ``x``; holding its ``y`` with the pinned node
    held fixes the rotation about it.
    """
    X = np.asarray(X, dtype=float)
    node = int(np.argmax(np.abs(X[0] - X[0, pinned])))
    return 2 * node + 1


def align_to_pins(X: NDArray, w: NDArray, pinned: int, dof: int) -> NDArray:
    """``w`` after the rigid motion that zeroes it at the pinned node and at the held ``dof``.

    ``x = X + w`` is translated so that the pinned node returns to its place and rotated
    about it (exactly, not linearised) until the node of ``dof`` (``2 node + 1``: its ``y``)
    is back at its reference ``y``; a free body's displacement then fits a
    :class:`PinnedMap` with these pins without straining anything.
    """
    X = np.asarray(X, dtype=float)
    x = X + np.asarray(w, dtype=float)
    node = dof // 2
    v = x[:, node] - x[:, pinned]
    h = X[1, node] - X[1, pinned]
    r = float(np.hypot(*v))
    if r == 0.0 or abs(h) > r:
        raise ValueError("align_to_pins: the held node cannot be brought back to its height")
    # rotate by phi: (R v)_y = v_x sin(phi) + v_y cos(phi) = r cos(phi - a), a = atan2(v_x, v_y)
    a = float(np.arctan2(v[0], v[1]))
    cands = [a + np.arccos(h / r), a - np.arccos(h / r)]
    phi = min(cands, key=lambda p: abs(np.angle(np.exp(1j * p))))
    c, s = np.cos(phi), np.sin(phi)
    R = np.array([[c, -s], [s, c]])
    xr = R @ (x - x[:, [pinned]]) + X[:, [pinned]]
    return xr - X
