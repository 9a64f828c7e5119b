"""The converged states of a cell solve, kept for post-processing.

:class:`PathStates` is the ``on_point`` callback of :func:`cellfea.solve.solve_cell`: it keeps
the strain and the reduced fluctuation ``q`` of every converged point, in the order of the
curve's points (the rest state first), so that ``states.q[i]`` is the state of
``curve.eps_vol[i]``. :mod:`cellfea.homogenise` and :mod:`cellfea.limits` read them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from cellfea.path import PathPoint

__all__ = ["PathStates"]


@dataclass
class PathStates:
    """Strains and fluctuations of the converged points, in path order.

    Attributes
    ----------
    eps
        Strain of each point.
    q
        Reduced fluctuation of each point (copies).
    """

    eps: list[float] = field(default_factory=list)
    q: list[NDArray] = field(default_factory=list)

    def __call__(self, pt: PathPoint) -> None:
        """Keep one converged point (the ``on_point`` hook of the sweeps)."""
        self.eps.append(float(pt.eps))
        self.q.append(np.array(pt.q, dtype=float, copy=True))

    def __len__(self) -> int:
        return len(self.eps)

    def nearest(self, eps: float, mask: NDArray | None = None) -> int:
        """Index of the kept point closest in strain to ``eps`` among ``mask`` (default all).

        Raises
        ------
        ValueError
            No point is kept (or none selected by ``mask``).
        """
        e = np.asarray(self.eps, dtype=float)
        sel = np.ones(e.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if sel.shape != e.shape:
            raise ValueError(
                f"PathStates.nearest: mask must have shape {e.shape} (one per state), "
                f"got {sel.shape}"
            )
        if not np.any(sel):
            raise ValueError("PathStates.nearest: no state kept (or none selected by mask)")
        idx = np.flatnonzero(sel)
        return int(idx[np.argmin(np.abs(e[idx] - eps))])
