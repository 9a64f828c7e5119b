"""cellfea: finite-strain plane-stress FEA of the bistable kirigami cell.

Gives the energy density ``W(eps_vol)`` of a periodic cell under
``Fbar = (1 + eps_vol) I``. One cell computation is a :class:`CellJob`, run by
:func:`run_cell`.
"""

from cellfea.curve import EnergyCurve
from cellfea.geom.cellmesh import CellMesh, ContactPair
from cellfea.geom.geometry import CellGeometry
from cellfea.geom.kinematics import (
    Compatibility,
    RigidState,
    classify,
    frustration,
    frustration_curve,
)
from cellfea.geom.meshing import build_cell_mesh
from cellfea.geom.meshspec import MESH_PRESETS, MeshSpec
from cellfea.geom.pattern import CutPattern, Hinge, Piece, Slit, bistable_supercell
from cellfea.job import CellJob, CellRun, SweepSpec, run_cell
from cellfea.materials.material import Material
from cellfea.solver.solve import CellProblem, CellSolveError, SolverOptions, solve_cell

__all__ = [
    "MESH_PRESETS",
    "CellGeometry",
    "CellJob",
    "CellMesh",
    "CellProblem",
    "CellRun",
    "CellSolveError",
    "Compatibility",
    "ContactPair",
    "CutPattern",
    "EnergyCurve",
    "Hinge",
    "Material",
    "MeshSpec",
    "Piece",
    "RigidState",
    "Slit",
    "SolverOptions",
    "SweepSpec",
    "bistable_supercell",
    "build_cell_mesh",
    "classify",
    "frustration",
    "frustration_curve",
    "run_cell",
    "solve_cell",
]
