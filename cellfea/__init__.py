"""cellfea: finite-strain plane-stress FEA of the bistable kirigami cell.

Gives the energy density ``W(eps_vol)`` of a periodic cell under
``Fbar = (1 + eps_vol) I``.
"""

from cellfea.cellmesh import CellMesh, ContactPair
from cellfea.curve import EnergyCurve
from cellfea.geometry import CellGeometry, build_cell_mesh
from cellfea.kinematics import Compatibility, RigidState, classify, frustration, frustration_curve
from cellfea.material import Material
from cellfea.pattern import CutPattern, Hinge, Piece, Slit, bistable_supercell
from cellfea.provenance import Provenance, git_describe, hash_inputs, samm_version
from cellfea.solve import CellProblem, CellSolveError, SolverOptions, solve_cell

__all__ = [
    "CellGeometry",
    "CellMesh",
    "CellProblem",
    "CellSolveError",
    "Compatibility",
    "ContactPair",
    "CutPattern",
    "EnergyCurve",
    "Hinge",
    "Material",
    "Piece",
    "Provenance",
    "RigidState",
    "Slit",
    "SolverOptions",
    "bistable_supercell",
    "build_cell_mesh",
    "classify",
    "frustration",
    "frustration_curve",
    "git_describe",
    "hash_inputs",
    "samm_version",
    "solve_cell",
]
