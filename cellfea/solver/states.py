"""The converged states of a cell solve, kept for post-processing.

:class:`PathStates` is the ``on_point`` callback of :func:`cellfea.solver.solve.solve_cell`: it
keeps
the strain and the reduced fluctuation ``q`` of every converged point, in the order of the
curve's points (the rest state first), so that ``states.q[i]`` is the state of
``curve.eps_vol[i]``. :mod:`cellfea.post.homogenise` and :mod:`cellfea.post.limits` read them.

:func:`contact_fields` gives a state's contact gap and pressure at the nodes (the
deformed states' VTU files, :mod:`pipelines.cell_states`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from cellfea.fe.problem import CellProblem
    from cellfea.solver.path import PathPoint

__all__ = ["PathStates", "contact_fields"]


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


def contact_fields(problem: CellProblem, q: NDArray, eps: float) -> tuple[NDArray, NDArray]:
    """Contact gap [m] and pressure [Pa] at every node of ``problem`` in state ``(q, eps)``.

    The gap of a node on a contact face is the smallest signed gap over its passes to the
    other face (:func:`cellfea.fe.contact_search.slave_gaps`; negative: penetration); ``nan``
    on nodes of no contact face. The pressure is the penalty force on the node over its
    tributary length, ``|dPi_c/dx_s| / w_s`` (the largest over its passes), zero where
    nothing touches.

    Returns
    -------
    tuple
        ``(gap, pressure)``, each of shape ``(n_nodes,)``.
    """
    from cellfea.fe.contact_search import slave_gaps

    n = problem.X.shape[1]
    gap = np.full(n, np.nan)
    pressure = np.zeros(n)
    cs = getattr(problem, "search", None)
    if not problem.surfaces or cs is None:
        return gap, pressure
    x = problem.positions(q, eps)
    g = slave_gaps(cs, x, problem.Fbar(eps))
    fin = np.isfinite(g)
    gap[:] = np.inf
    np.minimum.at(gap, cs.slaves[fin], g[fin])
    gap[np.isinf(gap)] = np.nan
    cf = problem._contact(q, eps)
    if cf is not None and cf.n_active:
        w = np.zeros(n)
        np.maximum.at(w, cs.slaves, cs.weights)
        s = cf.nodes[0]
        p = np.sqrt(np.sum(cf.grad[:, 0, :] ** 2, axis=0)) / w[s]
        np.maximum.at(pressure, s, p)
    return gap, pressure
