"""The cell mesh's settings: one :class:`MeshSpec` and its named presets.

A :class:`MeshSpec` holds the arguments of :func:`cellfea.geom.meshing.build_cell_mesh`
(sizes relative to the hinge thickness ``c`` and the block side ``L``). Two presets
(:data:`MESH_PRESETS`) name the meshes the commands use:

- ``"graded"`` (``MeshSpec()``, the :class:`cellfea.job.CellJob` and ``samm cell``
  default): hinges ``0.6 c``, far field ``0.1 L``, the ligaments' re-entrant corners
  ``0.06 c``, the fastest mesh within 1 % of the extrapolated features of the default
  cell (``benchmarks/cell.md``, cell mechanics);
- ``"ungraded"`` (the defaults of :func:`cellfea.geom.meshing.build_cell_mesh`, and the cells
  of ``samm run`` and of the design maps, which keep their numbers with it): hinges
  ``0.25 c``, far field ``0.06 L``, no corner refinement.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

__all__ = ["MESH_PRESETS", "MeshSpec"]


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"MeshSpec: {name} must be a finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class MeshSpec:
    """Mesh settings: the arguments of :func:`cellfea.geom.meshing.build_cell_mesh`.

    Attributes
    ----------
    h_hinge
        Mesh size in and around the ligaments, relative to the hinge thickness ``c``.
    h_max
        Mesh size far from the hinges, relative to the block side ``L``.
    grading
        Distance over which the size grows from ``h_hinge c`` to ``h_max L``, over ``L``.
    algorithm
        gmsh 2D algorithm (6: Frontal-Delaunay).
    h_corner
        Mesh size at the ligaments' re-entrant corners over ``c``, ``0 < h_corner <=
        h_hinge``; ``None``: no corner refinement.
    hinge_zone
        Radius of the refined zone around each ligament's axis over ``c`` (``>= 1``);
        ``None``: one ball of radius ``b/2 + c`` per ligament (see
        :func:`cellfea.geom.meshing.build_cell_mesh`).

    Examples
    --------
    >>> MeshSpec.preset("ungraded").h_hinge, MeshSpec.preset("graded") == MeshSpec()
    (0.25, True)
    """

    h_hinge: float = 0.6
    h_max: float = 0.1
    grading: float = 0.15
    algorithm: int = 6
    h_corner: float | None = 0.06
    hinge_zone: float | None = None

    def __post_init__(self) -> None:
        for name in ("h_hinge", "h_max", "grading"):
            if not _number(name, getattr(self, name)) > 0:
                raise ValueError(f"MeshSpec: {name} must be > 0, got {getattr(self, name)!r}")
        if isinstance(self.algorithm, bool) or not isinstance(self.algorithm, int):
            raise ValueError(f"MeshSpec: algorithm must be a gmsh algorithm number, got "
                             f"{self.algorithm!r}")
        hc = self.h_corner
        if hc is not None and not (0 < _number("h_corner", hc) <= self.h_hinge):
            raise ValueError(f"MeshSpec: h_corner = {hc!r} (x c): need 0 < h_corner <= "
                             f"h_hinge = {self.h_hinge}, or None")
        hz = self.hinge_zone
        if hz is not None and not _number("hinge_zone", hz) >= 1.0:
            raise ValueError(f"MeshSpec: hinge_zone = {hz!r} (x c): need >= 1, or None")

    @classmethod
    def preset(cls, name: str) -> MeshSpec:
        """The preset ``name`` of :data:`MESH_PRESETS`."""
        if name not in MESH_PRESETS:
            raise ValueError(f"MeshSpec.preset: unknown preset {name!r}; the presets are "
                             f"{sorted(MESH_PRESETS)}")
        return MESH_PRESETS[name]


MESH_PRESETS: Mapping[str, MeshSpec] = MappingProxyType({
    "graded": MeshSpec(),
    "ungraded": MeshSpec(h_hinge=0.25, h_max=0.06, h_corner=None),
})
