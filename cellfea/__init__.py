"""cellfea: finite-strain plane-stress FEA of the bistable kirigami cell.

Gives the energy density ``W(eps_vol)`` of a periodic cell under
``Fbar = (1 + eps_vol) I``.
"""

from cellfea.provenance import Provenance, git_describe, hash_inputs, samm_version

__all__ = ["Provenance", "git_describe", "hash_inputs", "samm_version"]
