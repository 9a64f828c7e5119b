r"""The lowest branch near the open well: perturbed re-solves and an independent start.

A path-following sweep stays on the branch it is on: near the open well the backward sweep
can sit on a metastable sub-branch (one ligament folded the other way, a block rotated
slightly differently) above a lower equilibrium at the same strain. Two probes look for
a lower one at a converged state ``(q, eps)``:

- **perturbed re-solves** (:func:`probe_lower_state`): ``q +- a phi_k`` along the three
  lowest-curvature modes of the tangent (shift-invert Lanczos), at growing amplitudes
  ``a`` (largest nodal move a fraction of ``sqrt(A)``), each minimised by Newton (the
  energy line search only descends, so a re-solve ends at or below its start);
- **an independent minimisation** (:func:`independent_open_state`): Newton from the
  rigid-unit open state of the geometry (:func:`cellfea.geom.geometry.rigid_positions`), which
  shares nothing with the sweep.

:func:`lowest_state` applies both at one state of a sweep and reports the lowest
equilibrium found (:class:`LowestWell`); :func:`lowest_open_well` at the open well.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from cellfea.geom.cellmesh import CellMesh
from cellfea.solver.newton import newton

if TYPE_CHECKING:
    from cellfea.curve import EnergyCurve
    from cellfea.fe.problem import CellProblem
    from cellfea.geom.geometry import CellGeometry
    from cellfea.post.well import OpenWell
    from cellfea.solver.states import PathStates

__all__ = [
    "LowestWell",
    "independent_open_state",
    "lowest_modes",
    "lowest_open_well",
    "lowest_state",
    "probe_lower_state",
]

logger = logging.getLogger(__name__)

_LOWER = 1e-6  # a state counts as lower when W falls by more than this (relative)


def _is_lower(W: float, W_ref: float) -> bool:
    """Whether ``W`` lies below ``W_ref`` by more than the relative margin ``_LOWER``."""
    return W < W_ref - _LOWER * abs(W_ref)


def lowest_modes(problem: CellProblem, q: NDArray, eps: float, k: int = 4) -> NDArray:
    """The ``k`` lowest-curvature modes of the tangent at ``(q, eps)``, shape ``(n_dofs, k)``."""
    K = problem.evaluate(q, eps).K
    d = np.abs(K.diagonal())
    sigma = -1e-8 * float(np.mean(d)) if d.size else 0.0
    k = max(1, min(k, K.shape[0] - 2))
    _, vecs = spla.eigsh(K, k=k, sigma=sigma, which="LM")
    return vecs


def _solve(problem: CellProblem, q0: NDArray, eps: float) -> tuple[NDArray, float] | None:
    Pi, J_min = problem.energy(q0, eps)
    if not (np.isfinite(Pi) and J_min > 0):
        return None
    res = newton(problem, q0, eps, 4 * problem.options.max_iter)
    if not res.converged or res.n_neg > 0:
        return None
    return res.q, res.ev.Pi / problem.cell_area


def probe_lower_state(
    problem: CellProblem,
    q: NDArray,
    eps: float,
    n_modes: int = 3,
    amplitudes: tuple[float, ...] = (1e-2, 3e-2),
) -> tuple[NDArray, float, int]:
    """The lowest stable equilibrium reached from ``q +- a phi_k`` (and ``q`` itself).

    Parameters
    ----------
    problem, q, eps
        The cell and a converged state.
    n_modes
        Lowest modes of the tangent to perturb along.
    amplitudes
        Largest nodal move of a perturbation, relative to ``sqrt(cell_area)``; empty: no
        re-solves (``(q, W(q), 0)``).

    Returns
    -------
    tuple
        ``(q, W, n_lower)``: the lowest state, its energy density [Pa] and how many
        re-solves ended measurably below the start.
    """
    W0 = problem.energy(q, eps)[0] / problem.cell_area
    best_q, best_W, n_lower = q, W0, 0
    if not amplitudes or n_modes < 1:
        return best_q, best_W, n_lower
    modes = lowest_modes(problem, q, eps, n_modes)
    scale = np.sqrt(problem.cell_area)
    for j in range(modes.shape[1]):
        phi = modes[:, j] / np.max(np.abs(modes[:, j]))
        for a in amplitudes:
            for sgn in (1.0, -1.0):
                out = _solve(problem, q + sgn * a * scale * phi, eps)
                logger.info(
                    "probe eps %.6g mode %d amplitude %+.0e: %s",
                    eps,
                    j,
                    sgn * a,
                    "failed" if out is None else f"W {out[1]:.8g} Pa (start {W0:.8g})",
                )
                if out is None:
                    continue
                if _is_lower(out[1], W0):
                    n_lower += 1
                if out[1] < best_W:
                    best_q, best_W = out
    return best_q, best_W, n_lower


def independent_open_state(
    problem: CellProblem, geometry: CellGeometry, eps: float
) -> tuple[NDArray, float] | None:
    """Newton at ``eps`` from the geometry's rigid-unit open state; None if it fails.

    The rigid state's fluctuation ``x - lam X`` (periodic) is the start, evaluated at the
    P1/P2 nodes of ``problem`` and made zero at the pinned node.
    """
    from cellfea.geom.geometry import rigid_positions

    st = geometry.open_state()
    nodes = CellMesh(p=problem.X, t=problem.mesh.t, lattice=problem.mesh.lattice)
    x = rigid_positions(geometry, nodes, st)
    w = x - st.lam * problem.X
    w = w - w[:, [problem.pmap.pinned]]
    dmap = problem.pmap.dof_map
    flat = w.T.reshape(-1)
    q0 = np.zeros(problem.n_dofs)
    ok = dmap >= 0
    q0[dmap[ok]] = flat[ok]
    return _solve(problem, q0, eps)


@dataclass(frozen=True)
class LowestWell:
    """The open well's energy on the sweep and the lowest equilibrium found there.

    Attributes
    ----------
    eps
        Strain of the probed state (the open well, or the backward sweep's lowest sample).
    W_sweep
        The sweep's energy there [Pa].
    W_lowest
        The lowest equilibrium found (perturbed re-solves, the independent start) [Pa].
    W_independent
        Energy of the independent minimisation (None if it failed) [Pa].
    n_lower
        Perturbed re-solves that ended below the sweep.
    source
        ``"sweep"``, ``"perturbed"`` or ``"independent"``: where ``W_lowest`` came from.
    """

    eps: float
    W_sweep: float
    W_lowest: float
    W_independent: float | None
    n_lower: int
    source: str
    q: NDArray

    @property
    def metastable(self) -> bool:
        """The sweep sits measurably above a lower equilibrium."""
        return _is_lower(self.W_lowest, self.W_sweep)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (without ``q``)."""
        return {
            "eps": self.eps,
            "W_sweep": self.W_sweep,
            "W_lowest": self.W_lowest,
            "W_independent": self.W_independent,
            "n_lower": self.n_lower,
            "source": self.source,
            "metastable": self.metastable,
        }


def lowest_state(
    problem: CellProblem,
    q: NDArray,
    eps: float,
    geometry: CellGeometry | None = None,
    n_modes: int = 3,
    amplitudes: tuple[float, ...] = (1e-2, 3e-2),
) -> LowestWell:
    """The lowest equilibrium found from the converged state ``(q, eps)`` of a sweep.

    Perturbed re-solves (:func:`probe_lower_state` with ``n_modes`` and ``amplitudes``)
    and, with ``geometry``, the independent minimisation (:func:`independent_open_state`);
    a warning when the state is metastable (a lower one found).
    """
    W_sweep = problem.energy(q, eps)[0] / problem.cell_area
    q_best, W_best, n_lower = probe_lower_state(problem, q, eps, n_modes, amplitudes)
    source = "perturbed" if _is_lower(W_best, W_sweep) else "sweep"
    W_ind = None
    if geometry is not None:
        ind = independent_open_state(problem, geometry, eps)
        if ind is not None:
            W_ind = ind[1]
            if _is_lower(ind[1], W_best):
                q_best, W_best, source = ind[0], ind[1], "independent"
    out = LowestWell(eps, W_sweep, W_best, W_ind, n_lower, source, q_best)
    if out.metastable:
        logger.warning(
            "eps %.6g: the sweep's state (W %.6g Pa) is metastable, a lower equilibrium "
            "has W %.6g Pa (%s)",
            eps,
            W_sweep,
            W_best,
            source,
        )
    return out


def lowest_open_well(
    problem: CellProblem,
    curve: EnergyCurve,
    states: PathStates,
    geometry: CellGeometry | None = None,
    n_modes: int = 3,
    well: OpenWell | None = None,
) -> LowestWell:
    """Probe the open well for a lower equilibrium (:func:`lowest_state`).

    At ``well`` (the open well found exactly, :func:`cellfea.post.well.find_open_well`) when
    given, else at the backward sweep's lowest sample.

    Raises
    ------
    ValueError
        No backward sweep, or ``states`` does not match the curve.
    """
    if len(states) != curve.n:
        raise ValueError(
            f"lowest_open_well: states must hold one state per curve point ({curve.n}), "
            f"got {len(states)}"
        )
    back = np.flatnonzero(np.asarray(curve.branch) == 1)
    if not back.size:
        raise ValueError("lowest_open_well: the curve has no backward sweep (branch 1)")
    if well is not None:
        return lowest_state(problem, well.q, well.eps_s, geometry, n_modes)
    i = int(back[np.argmin(np.asarray(curve.W)[back])])
    return lowest_state(problem, states.q[i], states.eps[i], geometry, n_modes)
