r"""The resolved sheet: the periodic cell's mesh tiled into a patch of cells.

A cut sheet is a lattice of cells. :func:`tile_cell` copies the periodic cell's mesh
``n1 x n2`` times along its lattice vectors :math:`\mathbf A_1, \mathbf A_2` into one
conforming mesh: coincident vertices merged (the cell mesh is periodic, so the copies
meet node to node), every element tagged with its cell, the slit and ligament contact
pairs of every copy kept (a pair whose face ``b`` lies in the neighbouring cell is
renamed to that copy). Along a **periodic** direction the patch's lattice vector is
``n A`` and the pairs crossing the patch's seam see the other end through the patch's
periodic image; along a **free** direction the pairs that would reach outside the patch
are dropped, so their faces are the free outline of a real cut sheet, and no periodic
constraint ties the two ends (the patch's lattice vector in that direction is set to
``(n + 2) A``, farther than any node or contact image).

The result is a :class:`cellfea.geom.cellmesh.CellMesh`, so :class:`cellfea.fe.problem.CellProblem`
solves a patch exactly as it solves one cell: finite-strain plane stress, P1 or P2, the
same materials and penalty contact, under a macroscopic ``Fbar`` with a fluctuation that
is periodic along the periodic directions.

The per-cell strain (:meth:`Patch.cell_F`): the cell mesh's boundary vertices come in
pairs ``X_j = X_i + S`` (``S`` a lattice translation); in a copy of the cell the current
positions give ``x_j - x_i``, and the cell's mean deformation gradient is the least-squares
``F`` of ``x_j - x_i = F S`` over the pairs. For a periodic fluctuation the pairs' ``w``
cancel, so a homogeneous state returns its ``Fbar`` exactly; ``eps_vol = tr(F - I) / 2``,
the convention the continuum uses (``docs/conventions.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from cellfea.geom.cellmesh import CellMesh, ContactPair
from core.periodic import periodic_pairs

__all__ = ["Patch", "tile_cell"]

_MERGE_RTOL = 1e-8  # vertices closer than this times the shorter lattice vector are one
_MAX_CELLS = 2000


@dataclass(frozen=True)
class Patch:
    """A patch of ``n1 x n2`` copies of a periodic cell (:func:`tile_cell`).

    Attributes
    ----------
    mesh
        The tiled mesh (a :class:`CellMesh`; lattice ``[n1 A1, n2 A2]`` along periodic
        directions, ``(n + 2) A`` along free ones).
    cell
        The cell mesh it was tiled from.
    shape
        ``(n1, n2)``.
    periodic
        Periodic along ``A1`` and ``A2``.
    cell_of_element
        The cell of each element, ``(n_elems,)``: ``i1 + n1 i2`` for the copy ``(i1, i2)``
        (element ``k`` of copy ``c`` is element ``c * cell_elems + k``).
    vertex_of
        The patch vertex of each cell vertex in each copy, ``(n_cells, cell_vertices)``.
    """

    mesh: CellMesh
    cell: CellMesh
    shape: tuple[int, int]
    periodic: tuple[bool, bool]
    cell_of_element: NDArray
    vertex_of: NDArray
    _pairs: NDArray = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    @property
    def n_cells(self) -> int:
        """Number of cells ``n1 n2``."""
        return self.shape[0] * self.shape[1]

    @property
    def cell_lattice(self) -> NDArray:
        """The cell's lattice vectors as columns, ``(2, 2)`` [m]."""
        return np.asarray(self.cell.lattice, dtype=float)

    def cell_index(self, i1: int, i2: int) -> int:
        """The index of copy ``(i1, i2)``."""
        return int(i1) + self.shape[0] * int(i2)

    def cell_coordinates(self) -> NDArray:
        """``(i1, i2)`` of every cell, ``(n_cells, 2)`` (integers)."""
        n1 = self.shape[0]
        c = np.arange(self.n_cells)
        return np.stack([c % n1, c // n1], axis=1)

    def cell_centres(self) -> NDArray:
        """Reference centre of each cell (copy offset plus the cell's mean vertex), ``(2, n)``."""
        A = self.cell_lattice
        base = np.asarray(self.cell.p, dtype=float).mean(axis=1)
        ij = self.cell_coordinates().T.astype(float)
        return base[:, None] + A @ ij

    def cell_F(self, x: NDArray) -> NDArray:
        """Mean deformation gradient of every cell from the current vertex positions.

        Parameters
        ----------
        x
            Current positions of the patch's vertices (at least its first ``n_vertices``
            columns are read), shape ``(2, >= n_vertices)`` [m].

        Returns
        -------
        NDArray
            ``(n_cells, 2, 2)``: the least-squares ``F`` of ``x_j - x_i = F S`` over the
            cell's periodic boundary pairs.
        """
        x = np.asarray(x, dtype=float)
        i, j = self._pairs[:, 0], self._pairs[:, 1]
        S = self.cell.p[:, j] - self.cell.p[:, i]  # (2, k) reference translations
        d = x[:, self.vertex_of[:, j]] - x[:, self.vertex_of[:, i]]  # (2, n_cells, k)
        SS = S @ S.T
        DS = np.einsum("ack,bk->cab", d, S)
        return DS @ np.linalg.inv(SS)

    def cell_strain(self, x: NDArray) -> NDArray:
        """Volumetric strain ``tr(F - I) / 2`` of every cell, ``(n_cells,)``."""
        F = self.cell_F(x)
        return 0.5 * (F[:, 0, 0] + F[:, 1, 1]) - 1.0

    def source_nodes(self, X_patch: NDArray, edofs_patch: NDArray, X_cell: NDArray) -> NDArray:
        """The cell node each patch node copies, for fields on the element's dof locations.

        Parameters
        ----------
        X_patch, X_cell
            Dof locations of the patch's and the cell's bases, ``(2, n)`` [m]
            (``CellProblem.X``).
        edofs_patch
            The patch basis's element dofs, ``(n_loc, n_elems)``: a node belongs to the
            copy of an element it is a dof of.

        Returns
        -------
        NDArray
            ``(n_patch_nodes,)`` indices into the cell's nodes (a node on a seam copies
            the matching node of one of its cells; a periodic field has one value there).
        """
        copy = np.empty(X_patch.shape[1], dtype=np.int64)
        copy[np.asarray(edofs_patch).reshape(-1)] = np.repeat(
            self.cell_of_element[None, :], edofs_patch.shape[0], axis=0).reshape(-1)
        ij = self.cell_coordinates()[copy].T.astype(float)
        local = X_patch - self.cell_lattice @ ij
        A = self.cell_lattice
        tol = 1e-6 * float(min(np.linalg.norm(A[:, 0]), np.linalg.norm(A[:, 1])))
        dist, idx = cKDTree(np.asarray(X_cell, dtype=float).T).query(local.T)
        if np.max(dist) > tol:
            raise ValueError(f"Patch.source_nodes: a patch node lies {np.max(dist):.3g} m from "
                             f"every cell node; the bases do not match")
        return idx

    def tiled_fluctuation(self, problem: Any, cell: Any, q_cell: NDArray) -> NDArray:
        """The cell's state ``q_cell`` in every copy: the patch's full fluctuation ``(2, n)``.

        ``problem`` and ``cell`` are the :class:`cellfea.fe.problem.CellProblem` of the patch
        and of the cell (their bases give the nodes, :meth:`source_nodes`).
        """
        src = self.source_nodes(problem.X, problem.edofs, cell.X)
        return cell.fluctuation(q_cell)[:, src]

    def along_rows(self, values: NDArray) -> NDArray:
        """Per-cell values in order along ``A1``, the mean over the copies along ``A2``."""
        n1, n2 = self.shape
        return np.asarray(values, dtype=float).reshape(n2, n1).mean(axis=0)

    def to_dict(self) -> dict[str, Any]:
        """The patch's description (JSON): shape, periodicity, counts."""
        return {
            "shape": list(self.shape),
            "periodic": list(self.periodic),
            "cells": self.n_cells,
            "vertices": int(self.mesh.p.shape[1]),
            "elements": int(self.mesh.t.shape[1]),
            "contact_pairs": len(self.mesh.contact),
            "cell_elements": int(self.cell.t.shape[1]),
        }


def _check_shape(n1: Any, n2: Any, periodic: Any) -> tuple[int, int, tuple[bool, bool]]:
    for name, n in (("n1", n1), ("n2", n2)):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"tile_cell: {name} must be an integer >= 1, got {n!r}")
    if int(n1) * int(n2) > _MAX_CELLS:
        raise ValueError(f"tile_cell: n1 x n2 = {int(n1) * int(n2)} cells; at most "
                         f"{_MAX_CELLS} (a patch is a reference calculation, not a structure)")
    per = tuple(periodic)
    if len(per) != 2 or not all(isinstance(p, bool | np.bool_) for p in per):
        raise ValueError(f"tile_cell: periodic must be two booleans (along A1, A2), got "
                         f"{periodic!r}")
    return int(n1), int(n2), (bool(per[0]), bool(per[1]))


def tile_cell(cell: CellMesh, n1: int, n2: int,
              periodic: tuple[bool, bool] = (True, True)) -> Patch:
    """Tile the periodic cell mesh ``n1 x n2`` times into one conforming patch.

    Parameters
    ----------
    cell
        The periodic cell mesh (:func:`cellfea.geom.meshing.build_cell_mesh`).
    n1, n2
        Copies along ``A1`` and ``A2`` (``>= 1``; at most 2000 cells).
    periodic
        Periodic along ``A1``, ``A2``; a free direction leaves the patch's outline free.

    Returns
    -------
    Patch

    Raises
    ------
    ValueError
        Bad counts, or a cell mesh whose copies do not meet node to node (not periodic).
    """
    n1, n2, periodic = _check_shape(n1, n2, periodic)
    A = np.asarray(cell.lattice, dtype=float)
    p = np.asarray(cell.p, dtype=float)
    t = np.asarray(cell.t, dtype=np.int64)
    nv, ne = p.shape[1], t.shape[1]
    n_cells = n1 * n2
    ij = np.stack([np.arange(n_cells) % n1, np.arange(n_cells) // n1])  # (2, n_cells)
    shifts = A @ ij.astype(float)  # (2, n_cells)
    P = (p[:, None, :] + shifts[:, :, None]).reshape(2, -1)  # copy-major
    tol = _MERGE_RTOL * float(min(np.linalg.norm(A[:, 0]), np.linalg.norm(A[:, 1])))
    pairs = cKDTree(P.T).query_pairs(tol, output_type="ndarray")
    n_all = P.shape[1]
    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_all, n_all))
    _, labels = sp.csgraph.connected_components(g, directed=False)
    # renumber in order of first appearance, so vertex ids follow the copies
    uniq, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(uniq.size, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(uniq.size)
    vid = rank[inv]
    vertex_of = vid.reshape(n_cells, nv)
    p_out = np.zeros((2, uniq.size))
    p_out[:, vid] = P
    bp = periodic_pairs(p, A)
    _check_conforming(bp, p, A, vertex_of, n1, n2)
    t_out = np.concatenate([vertex_of[c][t] for c in range(n_cells)], axis=1)
    cell_of_element = np.repeat(np.arange(n_cells), ne)
    subdomains = {name: np.concatenate([np.asarray(idx, dtype=np.int64) + c * ne
                                        for c in range(n_cells)])
                  for name, idx in cell.subdomains.items()}
    contact = _tile_contact(cell.contact, vertex_of, n1, n2, periodic)
    lattice = np.stack([(n1 if periodic[0] else n1 + 2) * A[:, 0],
                        (n2 if periodic[1] else n2 + 2) * A[:, 1]], axis=1)
    meta = {"tiled": {"shape": [n1, n2], "periodic": list(periodic)},
            "cell": dict(cell.meta)}
    mesh = CellMesh(p=p_out, t=t_out, lattice=lattice, contact=contact,
                    subdomains=subdomains, meta=meta)
    return Patch(mesh=mesh, cell=cell, shape=(n1, n2), periodic=periodic,
                 cell_of_element=cell_of_element, vertex_of=vertex_of, _pairs=bp)


def _check_conforming(bp: NDArray, p: NDArray, A: NDArray, vertex_of: NDArray, n1: int,
                      n2: int) -> None:
    """Every boundary pair ``X_j = X_i + S`` merged across neighbouring copies, or raise."""
    if bp.shape[0] == 0:
        raise ValueError("tile_cell: the cell mesh has no periodic vertex pairs; is it periodic?")
    s = np.rint(np.linalg.solve(A, p[:, bp[:, 1]] - p[:, bp[:, 0]])).astype(np.int64)
    c = np.arange(n1 * n2)
    i1, i2 = c % n1, c // n1
    bad = 0
    for k in range(bp.shape[0]):
        j1, j2 = i1 - s[0, k], i2 - s[1, k]
        inside = (j1 >= 0) & (j1 < n1) & (j2 >= 0) & (j2 < n2)
        other = (j1 + n1 * j2)[inside]
        bad += int(np.count_nonzero(vertex_of[c[inside], bp[k, 0]] != vertex_of[other, bp[k, 1]]))
    if bad:
        raise ValueError(f"tile_cell: {bad} boundary vertices of neighbouring copies do not "
                         f"meet; is the cell mesh periodic?")


def _tile_contact(pairs: tuple[ContactPair, ...], vertex_of: NDArray, n1: int, n2: int,
                  periodic: tuple[bool, bool]) -> tuple[ContactPair, ...]:
    """Every copy's contact pairs; side b in the copy it lies in, seams through the image."""
    out = []
    for c in range(n1 * n2):
        i1, i2 = c % n1, c // n1
        for pair in pairs:
            s1, s2 = pair.shift_b
            j1, j2 = i1 + s1, i2 + s2
            w1, w2 = j1 // n1, j2 // n2  # patch images crossed
            if (w1 and not periodic[0]) or (w2 and not periodic[1]):
                continue  # face b lies outside a free patch: face a is free outline
            cb = (j1 % n1) + n1 * (j2 % n2)
            out.append(ContactPair(
                name=f"{pair.name}@{i1},{i2}",
                facets_a=vertex_of[c][np.asarray(pair.facets_a, dtype=np.int64)],
                facets_b=vertex_of[cb][np.asarray(pair.facets_b, dtype=np.int64)],
                shift_b=(int(w1), int(w2)),
            ))
    return tuple(out)
