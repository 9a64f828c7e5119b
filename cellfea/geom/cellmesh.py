"""The hand-over between the cell geometry (gmsh) and the cell mechanics (scikit-fem).

``cellfea.geom.geometry`` builds a :class:`CellMesh` from a cell description; the periodic
solver consumes it and never calls gmsh itself. Keeping this one small type between
them lets either side be tested alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["CellMesh", "ContactPair"]


@dataclass(frozen=True)
class ContactPair:
    """Two boundary curves that may touch: the two faces of a slit, or periodic images.

    Attributes
    ----------
    name
        Physical-group name (e.g. ``"slit3"``).
    facets_a, facets_b
        Boundary edges as vertex-index pairs, shape ``(2, k)``, of ``CellMesh.t``'s nodes.
    shift_b
        Integer lattice offset ``(n1, n2)``: side b is seen at ``x_b + n1 A1 + n2 A2``
        (``(0, 0)`` for the two faces of one slit; nonzero where a slit crosses the seam).
    """

    name: str
    facets_a: NDArray
    facets_b: NDArray
    shift_b: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class CellMesh:
    """A periodic linear triangle mesh of one cell (P2 dofs are added by scikit-fem).

    Attributes
    ----------
    p
        Vertex coordinates, shape ``(2, n_nodes)`` [m], reference configuration.
    t
        Triangles, shape ``(3, n_elems)``, counter-clockwise.
    lattice
        Lattice vectors as columns ``[A1 A2]``, shape ``(2, 2)`` [m]. The mesh is
        periodic: boundary vertices on opposite sides match under these translations.
    contact
        Pairs of slit faces for penalty contact.
    subdomains
        Named element sets (e.g. ``"hinge"``), element index arrays.
    meta
        Mesh settings (mesh size, refinement, gmsh version) for provenance.
    """

    p: NDArray
    t: NDArray
    lattice: NDArray
    contact: tuple[ContactPair, ...] = ()
    subdomains: dict[str, NDArray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def cell_area(self) -> float:
        """Area of the periodic cell ``|det [A1 A2]|`` [m^2] (holes and slits included)."""
        return float(abs(np.linalg.det(np.asarray(self.lattice, dtype=float))))

    def subdomain_tags(self) -> NDArray:
        """A tag per triangle: subdomains numbered from 1 in sorted name order, 0 elsewhere."""
        tags = np.zeros(self.t.shape[1], dtype=np.int32)
        for k, (_, idx) in enumerate(sorted(self.subdomains.items()), start=1):
            tags[np.asarray(idx, dtype=np.int64)] = k
        return tags
