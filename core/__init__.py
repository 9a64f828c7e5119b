"""core: the bottom layer every stage shares.

Provenance records (:mod:`core.provenance`), the atomic JSON writer (:mod:`core.jsonio`),
a gmsh session that restores the signal handlers (:mod:`core.gmsh_session`) and the
symmetric kept-pattern LDL^T of both Newton solvers (:mod:`core.ldl`). Imports flow one
way, ``pipelines -> continuum -> fitting -> cellfea -> core``; ``core`` imports no other
samm package. ``import core`` loads the standard library and numpy only: :mod:`core.ldl`
(SciPy) is imported by name where a solver needs it.
"""

from core.gmsh_session import gmsh_session
from core.jsonio import atomic_write_text, jsonable, write_json
from core.provenance import Provenance, git_describe, hash_inputs, samm_version

__all__ = [
    "Provenance",
    "atomic_write_text",
    "git_describe",
    "gmsh_session",
    "hash_inputs",
    "jsonable",
    "samm_version",
    "write_json",
]
