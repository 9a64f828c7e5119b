r"""The structure as the triangular lattice of its cells (``[model] kind = "lattice"``).

A cut sheet is a tessellation of triangular blocks of side ``L`` (the cell size). On one
constant-strain triangle per block, with edges along the lattice directions

.. math:: R_1 = L (\cos\theta, \sin\theta), \quad
          R_{2,3} = L (\cos(\theta \pm 60^\circ), \sin(\theta \pm 60^\circ)),

the edge strains are exactly the bond strains ``R_j . eps R_j / L^2``, so Eq. 5's energy on
that lattice of triangles is the discrete sheet that the paper's continuum homogenises
(``docs/structure_models.md``). There is no mesh to choose: the elements are the cells.

Which blocks make the structure is physics, not numerics: a real sheet is cut as whole
repeating units of the pattern, never a lone triangle hanging by a vertex. The structure is
the set of whole units (:class:`LatticeUnit`) whose centroid lies in the scene's geometry;
a unit's design, impact, region and monitor membership are decided at the same centroid
(:attr:`continuum.model.CSTMesh.sites`), so every triangle of a unit shares them.

Node ``(i, j)`` sits at ``(x0, y0) + i a1 + j a2`` with ``a1 = R_1``, ``a2 = R_2``, ``(x0, y0)``
the lower-left corner of the structure's bounds (the lattice is placed by the shape it
fills, :func:`lattice_cells`); block
``(i, j)`` of the up kind has nodes ``(i, j), (i+1, j), (i, j+1)``, of the down kind
``(i+1, j), (i+1, j+1), (i, j+1)``. A rhombus is the up and the down block ``(i, j)``;
the ``2L x L`` supercell (lattice vectors ``2 a1`` and ``a2``) is the rhombi ``(2k, j)``
and ``(2k + 1, j)``. With ``theta = 0`` a row of units is a row of the lattice, so a
strip's long edges come out straight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAX_ORIENTATION", "Lattice", "LatticeUnit", "lattice_cells"]

MAX_ORIENTATION = 180.0  # [deg]: |orientation| of R1 from the x axis
SITE_TOL = 1e-9  # a unit centroid on the outline (within this fraction of L) is inside


class LatticeUnit(StrEnum):
    """The repeating unit of the cut that the structure is made of."""

    RHOMBUS = "rhombus"  #: two blocks (up and down), lattice vectors a1, a2
    SUPERCELL = "supercell"  #: four blocks, lattice vectors 2 a1, a2 (samm's default cell)
    TRIANGLE = "triangle"  #: single blocks by their own centroid (a ragged outline)

    @property
    def blocks(self) -> int:
        """Blocks per unit."""
        return {"rhombus": 2, "supercell": 4, "triangle": 1}[self.value]


@dataclass(frozen=True)
class Lattice:
    """The lattice of cells.

    Attributes
    ----------
    cell_size
        ``L`` [m], the side of one triangular block.
    orientation
        Angle of ``R1`` from the x axis [deg] (0: the paper's Fig. 2A, R1 along x).
    unit
        The repeating unit (:class:`LatticeUnit`).
    """

    cell_size: float
    orientation: float = 0.0
    unit: LatticeUnit = LatticeUnit.RHOMBUS

    def __post_init__(self) -> None:
        object.__setattr__(self, "unit", LatticeUnit(self.unit))
        if not (math.isfinite(self.cell_size) and self.cell_size > 0.0):
            raise ValueError(f"model.cell_size: must be a length > 0 [m], got {self.cell_size!r}")
        if not (math.isfinite(self.orientation) and abs(self.orientation) <= MAX_ORIENTATION):
            raise ValueError(f"model.orientation: must be in [-{MAX_ORIENTATION:g}, "
                             f"{MAX_ORIENTATION:g}] degrees, got {self.orientation!r}")

    @property
    def vectors(self) -> tuple[NDArray, NDArray]:
        """``a1 = R1`` and ``a2 = R2`` [m], shape ``(2,)`` each."""
        th = math.radians(self.orientation)
        L = self.cell_size
        return (L * np.array([math.cos(th), math.sin(th)]),
                L * np.array([math.cos(th + math.pi / 3), math.sin(th + math.pi / 3)]))

    def to_dict(self) -> dict[str, Any]:
        """The ``[model]`` keys of this lattice."""
        return {"cell_size": self.cell_size, "orientation": self.orientation,
                "unit": self.unit.value}


def _index_range(lat: Lattice, bounds: tuple[float, float, float, float]
                 ) -> tuple[range, range]:
    """Node indices ``(i, j)`` whose blocks can reach the box ``bounds``."""
    a1, a2 = lat.vectors
    inv = np.linalg.inv(np.column_stack([a1, a2]))
    x0, y0, x1, y1 = bounds
    corners = np.array([[x0, x1, x0, x1], [y0, y0, y1, y1]]) - np.array([[x0], [y0]])
    ij = inv @ corners
    lo = np.floor(ij.min(axis=1)).astype(int) - 2
    hi = np.ceil(ij.max(axis=1)).astype(int) + 2
    return range(int(lo[0]), int(hi[0]) + 1), range(int(lo[1]), int(hi[1]) + 1)


def lattice_cells(lat: Lattice, bounds: tuple[float, float, float, float],
                  contains: Any) -> tuple[NDArray, NDArray, NDArray]:
    """The blocks of the whole units whose centroid lies in a shape.

    Parameters
    ----------
    lat
        The lattice.
    bounds
        ``(x0, y0, x1, y1)`` of the shape [m]; node ``(0, 0)`` of the lattice sits at
        ``(x0, y0)``.
    contains
        ``contains(xy, tol) -> bool mask`` for points ``xy`` of shape ``(2, n)``
        (:meth:`continuum.scene.Geometry.contains`).

    Returns
    -------
    p, t, sites
        Nodes ``(2, n_nodes)`` [m], triangles ``(3, n_blocks)`` and, per triangle, the
        centroid of its unit ``(2, n_blocks)`` [m] (where selectors are evaluated).

    Examples
    --------
    >>> lat = Lattice(1.0)
    >>> box = lambda xy, tol: (xy[0] >= -tol) & (xy[0] <= 4 + tol) & (xy[1] >= -tol) & (
    ...     xy[1] <= 1 + tol)
    >>> p, t, s = lattice_cells(lat, (0.0, 0.0, 4.0, 1.0), box)
    >>> t.shape[1], p.shape[1]   # one row of 4 rhombi; a second row's centroids at y = 1.3
    (8, 10)
    """
    ri, rj = _index_range(lat, bounds)
    gi, gj = np.meshgrid(np.asarray(ri), np.asarray(rj), indexing="ij")
    gi, gj = gi.ravel(), gj.ravel()
    a1, a2 = lat.vectors
    org = np.asarray(bounds[:2], dtype=float)

    def at(fi: NDArray, fj: NDArray) -> NDArray:
        return org[:, None] + a1[:, None] * fi + a2[:, None] * fj

    # every candidate block: (i, j, up?) with its three node index pairs
    up = np.concatenate([np.ones(gi.size, dtype=bool), np.zeros(gi.size, dtype=bool)])
    bi, bj = np.concatenate([gi, gi]), np.concatenate([gj, gj])
    centroid = at(bi + np.where(up, 1.0, 2.0) / 3.0, bj + np.where(up, 1.0, 2.0) / 3.0)
    if lat.unit is LatticeUnit.TRIANGLE:
        site = centroid
    elif lat.unit is LatticeUnit.RHOMBUS:
        site = at(bi + 0.5, bj + 0.5)
    else:  # supercell: rhombi 2k and 2k + 1 of a row
        k = np.floor_divide(bi, 2)
        site = at(2.0 * k + 1.0, bj + 0.5)
    keep = np.asarray(contains(site, SITE_TOL * lat.cell_size), dtype=bool)
    if not np.any(keep):
        return np.zeros((2, 0)), np.zeros((3, 0), dtype=np.int64), np.zeros((2, 0))
    bi, bj, up, site = bi[keep], bj[keep], up[keep], site[:, keep]
    ni = np.stack([np.where(up, bi, bi + 1), bi + 1, bi])
    nj = np.stack([bj, np.where(up, bj, bj + 1), bj + 1])
    key = np.stack([ni.ravel(), nj.ravel()])
    uniq, inv = np.unique(key, axis=1, return_inverse=True)
    p = at(uniq[0].astype(float), uniq[1].astype(float))
    t = inv.reshape(3, -1).astype(np.int64)
    return p, t, site
