"""Small periodic cell meshes built without gmsh: the cells the tests check the FEA on.

All start from a structured ``n x n`` triangulation of the unit square (scikit-fem's
``MeshTri.init_tensor``), mapped affinely onto the cell ``M [0, 1]^2`` whose lattice
vectors are the columns of ``M``; elements are removed to cut holes or slits.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray
from skfem import MeshTri

from cellfea.geom.cellmesh import CellMesh, ContactPair

__all__ = ["block_cell", "layer_cell", "slit_cell"]

logger = logging.getLogger(__name__)

RHOMBUS = np.array([[1.0, 0.5], [0.0, np.sqrt(3.0) / 2.0]])  # two triangles of side 1


def _unit(n: int) -> tuple[NDArray, NDArray]:
    m = MeshTri.init_tensor(np.linspace(0.0, 1.0, n + 1), np.linspace(0.0, 1.0, n + 1))
    p, t = m.p.copy(), m.t.copy()
    # counter-clockwise
    a = p[:, t[1]] - p[:, t[0]]
    b = p[:, t[2]] - p[:, t[0]]
    cw = a[0] * b[1] - a[1] * b[0] < 0
    t[1, cw], t[2, cw] = t[2, cw].copy(), t[1, cw].copy()
    return p, t


def _compact(p: NDArray, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    used = np.unique(t)
    new = -np.ones(p.shape[1], dtype=np.int64)
    new[used] = np.arange(used.shape[0])
    return p[:, used], new[t], new


def _centroids(p: NDArray, t: NDArray) -> NDArray:
    return p[:, t].mean(axis=1)


def block_cell(
    n: int = 4,
    size: float = 1.0,
    lattice: NDArray | None = None,
    hole_radius: float = 0.0,
    origin: tuple[float, float] = (0.0, 0.0),
) -> CellMesh:
    """A full periodic cell, optionally with a central circular hole (unit-square radius).

    Parameters
    ----------
    n
        Elements per side (``2 n^2`` triangles before the hole is cut).
    size
        Length scale [m]; the cell is ``size * M [0, 1]^2``.
    lattice
        Shape matrix ``M`` (columns = lattice vectors for ``size = 1``); default ``I``.
    hole_radius
        Elements whose unit-square centroid lies within this distance of (0.5, 0.5) are cut.
    origin
        Translation of the whole cell [m].
    """
    M = np.eye(2) if lattice is None else np.asarray(lattice, dtype=float)
    p, t = _unit(n)
    if hole_radius > 0:
        c = _centroids(p, t)
        keep = np.hypot(c[0] - 0.5, c[1] - 0.5) > hole_radius
        p, t, _ = _compact(p, t[:, keep])
    x = size * (M @ p) + np.asarray(origin, dtype=float)[:, None]
    return CellMesh(p=x, t=t, lattice=size * M, meta={"builder": "block_cell", "n": n})


def _faces(p: NDArray, t: NDArray, y: float, x_lo: float, x_hi: float) -> NDArray:
    """Boundary edges of (p, t) on the line y = const between x_lo and x_hi."""
    edges = np.concatenate([t[[0, 1]], t[[1, 2]], t[[2, 0]]], axis=1)
    key = np.sort(edges, axis=0)
    uniq, counts = np.unique(key, axis=1, return_counts=True)
    bnd = uniq[:, counts == 1]
    on = (
        (np.abs(p[1, bnd[0]] - y) < 1e-12)
        & (np.abs(p[1, bnd[1]] - y) < 1e-12)
        & (np.minimum(p[0, bnd[0]], p[0, bnd[1]]) >= x_lo - 1e-12)
        & (np.maximum(p[0, bnd[0]], p[0, bnd[1]]) <= x_hi + 1e-12)
    )
    return bnd[:, on]


def slit_cell(n: int = 8, size: float = 1.0, x_lo: float = 0.25, x_hi: float = 0.75) -> CellMesh:
    """A square cell with one horizontal slit: the elements of row ``n // 2`` in x_lo..x_hi cut.

    The slit's two faces form one contact pair with no lattice shift.
    """
    p, t = _unit(n)
    h = 1.0 / n
    j = n // 2
    c = _centroids(p, t)
    cut = (c[1] > j * h) & (c[1] < (j + 1) * h) & (c[0] > x_lo) & (c[0] < x_hi)
    p, t, _ = _compact(p, t[:, ~cut])
    fa = _faces(p, t, j * h, x_lo, x_hi)
    fb = _faces(p, t, (j + 1) * h, x_lo, x_hi)
    pair = ContactPair(name="slit", facets_a=fa, facets_b=fb, shift_b=(0, 0))
    return CellMesh(
        p=size * p,
        t=t,
        lattice=size * np.eye(2),
        contact=(pair,),
        meta={"builder": "slit_cell", "n": n},
    )


def layer_cell(n: int = 4, size: float = 1.0, n_cut: int = 1) -> CellMesh:
    """Horizontal layers: the bottom ``n_cut`` element rows are cut across the whole width.

    The layer's bottom face (y = n_cut h) meets the top face (y = 1) of the image below:
    a contact pair across the periodic seam, ``shift_b = (0, -1)``. The gap is
    ``n_cut / n`` of the cell height.
    """
    p, t = _unit(n)
    h = 1.0 / n
    c = _centroids(p, t)
    p, t, _ = _compact(p, t[:, c[1] > n_cut * h])
    fa = _faces(p, t, n_cut * h, 0.0, 1.0)
    fb = _faces(p, t, 1.0, 0.0, 1.0)
    pair = ContactPair(name="layer", facets_a=fa, facets_b=fb, shift_b=(0, -1))
    return CellMesh(
        p=size * p,
        t=t,
        lattice=size * np.eye(2),
        contact=(pair,),
        meta={"builder": "layer_cell", "n": n, "gap": n_cut * h * size},
    )
