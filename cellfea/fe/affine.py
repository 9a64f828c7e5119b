r"""Derivatives of the cell's energy at fixed fluctuation along affine macroscopic directions.

At a state ``q`` of :math:`\bar{\mathbf F}`, superpose
:math:`\bar{\mathbf F} + \sum_a g_a \mathbf D_a`. The affine fields ``D_a X`` are
interpolated exactly by P1 and P2 elements, so the partial derivatives of
:math:`\Pi(\mathbf q, \mathbf g)` at fixed ``q`` follow from the element residual and
tangent alone (``dPi/dg_a = sum_e r_e . D_a X``, ``dr/dg_a = assemble(K_e D_a X)``,
``d2Pi/dg_a dg_b = sum_e D_b X . K_e D_a X``); the contact terms use
``dx/dg_a = D_a X_eff``. They are the inputs of a static condensation of the tangent: the
relaxed stiffness along those directions (:mod:`cellfea.post.homogenise`) and the open well's
strain derivative (:mod:`cellfea.post.well`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cellfea.fe.kernels import element_residual_tangent

if TYPE_CHECKING:
    from cellfea.fe.problem import CellProblem

__all__ = ["affine_derivatives", "affine_hessian"]


def affine_hessian(
    problem: CellProblem, q: NDArray, eps: float, directions: Sequence[NDArray]
) -> tuple[NDArray, NDArray, NDArray]:
    """First and second derivatives of ``Pi`` at fixed ``q`` along ``Fbar += sum_a g_a D_a``.

    Exact (the affine fields ``D_a X`` lie in the P1/P2 space); contact included.

    Parameters
    ----------
    problem, q, eps
        The cell and a state.
    directions
        ``n`` macroscopic directions ``D_a``, each ``(2, 2)``.

    Returns
    -------
    tuple
        ``(d1, d2, r_D)``: ``dPi/dg_a`` shape ``(n,)``, ``d2Pi/dg_a dg_b`` shape
        ``(n, n)``, and ``dr/dg_a`` shape ``(n, n_dofs)``.
    """
    D = np.stack([np.asarray(S, dtype=float) for S in directions])  # (n, 2, 2)
    _, r_e, K_e, _, _, _ = element_residual_tangent(
        problem.G, problem.dx, problem.element_values(q), problem.Fbar(eps), problem.material
    )
    U = np.einsum("nij,jae->niae", D, problem.X[:, problem.edofs])  # D_a X at element dofs
    rD_e = np.einsum("iakbe,nkbe->niae", K_e, U)
    d1 = np.einsum("iae,niae->n", r_e, U)
    d2 = np.einsum("niae,miae->nm", rD_e, U)
    r_D = np.stack([problem._vec(v) for v in rD_e])
    cf = problem._contact(q, eps)
    if cf is not None and cf.n_active:
        V = np.einsum("nij,jbk->nibk", D, cf.X_eff)  # dx/dg_a of the contact node instances
        hV = np.einsum("iajbk,njbk->niak", cf.hess, V)
        d1 = d1 + np.einsum("iak,niak->n", cf.grad, V)
        d2 = d2 + np.einsum("niak,miak->nm", hV, V)
        dmap = problem.pmap.dof_map
        red = np.stack([dmap[2 * cf.nodes + i] for i in range(2)])  # (2, 3, k)
        ok = red >= 0
        for a in range(D.shape[0]):
            np.add.at(r_D[a], red[ok], hV[a][ok])
    return d1, 0.5 * (d2 + d2.T), r_D


def affine_derivatives(
    problem: CellProblem, q: NDArray, eps: float, S: NDArray
) -> tuple[float, float, NDArray]:
    """``(dPi/dgamma, d2Pi/dgamma2, r_gamma)`` at fixed ``q`` along ``Fbar += gamma S``.

    One direction of :func:`affine_hessian`.
    """
    d1, d2, r_D = affine_hessian(problem, q, eps, [S])
    return float(d1[0]), float(d2[0, 0]), r_D[0]
