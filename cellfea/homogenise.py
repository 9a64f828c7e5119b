r"""Homogenised deviatoric stiffness of the cell: Eq. 5's ``mu`` from the cell FEA.

At a converged state ``q`` of :math:`\bar{\mathbf F} = (1+\varepsilon)\mathbf I` a small
isochoric shear :math:`\bar{\mathbf F} = (1+\varepsilon)\mathbf I + \gamma \mathbf S`
(``S = diag(1, -1)`` or ``[[0, 1], [1, 0]]``) is superposed. The relaxed energy per cell area
:math:`W(\gamma) = \min_{\mathbf q} \Pi(\mathbf q, \gamma) / A` has, by static condensation
of the tangent ``K`` (contact included),

.. math:: \frac{d^2 W}{d\gamma^2} = \frac1A\Big(\frac{\partial^2\Pi}{\partial\gamma^2}
          - \mathbf r_\gamma^T \mathbf K^{-1} \mathbf r_\gamma\Big),
          \qquad \mathbf r_\gamma = \frac{\partial \mathbf r}{\partial\gamma}.

The affine field ``u_S = S X`` is interpolated exactly by P1 and P2 elements, so the partial
derivatives follow from the element residual and tangent alone:
``dPi/dgamma = sum_e r_e . u_S``, ``r_gamma = assemble(K_e u_S)``,
``d2Pi/dgamma2 = sum_e u_S . K_e u_S``; the contact terms use ``dx/dgamma = S X_eff``.
Eq. 5 stores ``3 chi + (3/8) mu e_dev : e_dev`` per area, and ``e_dev : e_dev = 2 gamma^2``
for both directions, so ``mu = (2/3) d2W/dgamma2`` (docs/homogenisation.md).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.kernels import element_residual_tangent
from cellfea.newton import DecrementTest, newton
from cellfea.options import CellSolveError

if TYPE_CHECKING:
    from cellfea.curve import EnergyCurve
    from cellfea.problem import CellProblem
    from cellfea.states import PathStates

__all__ = [
    "MU_PER_G",
    "SHEAR_DIRECTIONS",
    "CellMu",
    "ShearStiffness",
    "affine_derivatives",
    "cell_mu",
    "deviatoric_stiffness",
    "relaxed_energy",
]

logger = logging.getLogger(__name__)

SHEAR_DIRECTIONS = (
    np.array([[1.0, 0.0], [0.0, -1.0]]),  # pure shear along the axes
    np.array([[0.0, 1.0], [1.0, 0.0]]),  # pure shear at 45 degrees
)
MU_PER_G = 2.0 / 3.0  # Eq. 5's mu per d2W/dgamma2 (docs/homogenisation.md)
_ANISO_WARN = 0.05  # |G1 - G2| / mean beyond which the cell is reported anisotropic


@dataclass(frozen=True)
class ShearStiffness:
    """Relaxed second derivatives of ``W`` along the two isochoric shears at one state.

    Attributes
    ----------
    eps
        Volumetric strain of the state.
    G1, G2
        ``d2W/dgamma2`` [Pa] along ``S = diag(1, -1)`` and ``S = [[0, 1], [1, 0]]``.
    G1_affine, G2_affine
        The same without relaxation (``d2Pi/dgamma2 / A``, an upper bound) [Pa].
    mu
        Eq. 5's deviatoric modulus ``(2/3) (G1 + G2) / 2`` [Pa].
    n_neg
        Negative pivots of the tangent at the state (0: stable, the condensation is a
        minimum).
    residual
        ``|r| / f_ref`` of the state.
    """

    eps: float
    G1: float
    G2: float
    G1_affine: float
    G2_affine: float
    mu: float
    n_neg: int
    residual: float

    @property
    def anisotropy(self) -> float:
        """``|G1 - G2| / ((G1 + G2) / 2)``: zero for an isotropic cell."""
        return abs(self.G1 - self.G2) / (0.5 * abs(self.G1 + self.G2) + 1e-300)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dictionary (with the anisotropy)."""
        return {**asdict(self), "anisotropy": self.anisotropy}


def affine_derivatives(
    problem: CellProblem, q: NDArray, eps: float, S: NDArray
) -> tuple[float, float, NDArray]:
    """``(dPi/dgamma, d2Pi/dgamma2, r_gamma)`` at fixed ``q`` along ``Fbar += gamma S``.

    Exact (the affine field ``S X`` lies in the P1/P2 space); contact included.
    """
    S = np.asarray(S, dtype=float)
    _, r_e, K_e, _, _, _ = element_residual_tangent(
        problem.G, problem.dx, problem._w_e(q), problem.Fbar(eps), problem.material
    )
    U = np.einsum("ij,jae->iae", S, problem.X[:, problem.edofs])  # u_S at the element dofs
    rS_e = np.einsum("iakbe,kbe->iae", K_e, U)
    d1 = float(np.sum(r_e * U))
    d2 = float(np.sum(rS_e * U))
    r_S = problem._vec(rS_e)
    cf = problem._contact(q, eps)
    if cf is not None and cf.n_active:
        V = np.einsum("ij,jbk->ibk", S, cf.X_eff)  # dx/dgamma of the contact node instances
        hV = np.einsum("iajbk,jbk->iak", cf.hess, V)
        d1 += float(np.sum(cf.grad * V))
        d2 += float(np.sum(hV * V))
        dmap = problem.pmap.dof_map
        red = np.stack([dmap[2 * cf.nodes + i] for i in range(2)])  # (2, 3, k)
        ok = red >= 0
        np.add.at(r_S, red[ok], hV[ok])
    return d1, d2, r_S


def deviatoric_stiffness(problem: CellProblem, q: NDArray, eps: float) -> ShearStiffness:
    """Relaxed shear stiffnesses ``G1, G2`` and Eq. 5's ``mu`` at the converged state ``q``.

    Parameters
    ----------
    problem
        The discretised cell with ``Fbar = (1 + eps) I`` (zero offset).
    q
        Converged reduced fluctuation at ``eps``.
    eps
        Volumetric strain of the state.

    Returns
    -------
    ShearStiffness

    Raises
    ------
    ValueError
        ``q`` has the wrong length or ``problem`` carries an offset.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (problem.n_dofs,):
        raise ValueError(
            f"deviatoric_stiffness: q must have shape ({problem.n_dofs},), got {q.shape}"
        )
    if np.any(problem.Fbar_offset != 0):
        raise ValueError("deviatoric_stiffness: problem must have Fbar = (1 + eps) I (no offset)")
    A = problem.cell_area
    ev = problem.evaluate(q, eps)
    lu = problem.factor(parts=ev.parts)
    G, G_aff = [], []
    for S in SHEAR_DIRECTIONS:
        _, d2, r_S = affine_derivatives(problem, q, eps, S)
        G.append((d2 - float(r_S @ lu.solve(r_S))) / A)
        G_aff.append(d2 / A)
    out = ShearStiffness(
        eps=float(eps),
        G1=G[0],
        G2=G[1],
        G1_affine=G_aff[0],
        G2_affine=G_aff[1],
        mu=MU_PER_G * 0.5 * (G[0] + G[1]),
        n_neg=int(lu.n_neg),
        residual=float(np.linalg.norm(ev.r)) / problem.f_ref,
    )
    if out.n_neg:
        logger.warning(
            "deviatoric_stiffness: the state at eps %.6g is unstable (%d negative pivots): "
            "G is a saddle's curvature",
            eps,
            out.n_neg,
        )
    if out.anisotropy > _ANISO_WARN:
        logger.info(
            "deviatoric_stiffness at eps %.6g: G1 %.6g Pa and G2 %.6g Pa differ by %.1f %%",
            eps,
            out.G1,
            out.G2,
            100 * out.anisotropy,
        )
    return out


def relaxed_energy(
    problem: CellProblem, q: NDArray, eps: float, H: NDArray, etol: float = 1e-13
) -> tuple[float, NDArray]:
    """``(W, q)``: the energy per cell area minimised at ``Fbar = (1 + eps) I + H`` from ``q``.

    A tight Newton (decrement below ``etol |Pi|``, residual below ``1e-10 f_ref``): the
    finite-difference check of :func:`deviatoric_stiffness`.

    Raises
    ------
    CellSolveError
        Newton did not converge.
    """
    p = problem.with_offset(H)
    floor = 1e-14 * p.material.mu * p.cell_area
    test = DecrementTest(tol=1e-10 * p.f_ref, etol=etol, e_floor=floor)
    res = newton(p, np.asarray(q, dtype=float), float(eps), 4 * p.options.max_iter, test=test)
    if not res.converged:
        raise CellSolveError(f"relaxed_energy: eps = {eps:.6g}, H = {H.tolist()}: {res.message}")
    return res.ev.Pi / p.cell_area, res.q


def energy_slope_fd(problem: CellProblem, q: NDArray, eps: float, h: float = 1e-4) -> float:
    """``dW/deps`` at ``eps`` by Richardson-extrapolated central differences of relaxed W.

    Steps ``h`` and ``2h`` from the state ``q``; truncation ``O(h^4 W^(5))``, round-off about
    ``1e-13 W / h``: both below 1e-8 of the stress on the cells samm meshes. The oracle of
    the stress checks (``tr P`` against this slope).
    """
    zero = np.zeros((2, 2))
    d = []
    for hh in (h, 2 * h):
        w_p, _ = relaxed_energy(problem, q, eps + hh, zero)
        w_m, _ = relaxed_energy(problem, q, eps - hh, zero)
        d.append((w_p - w_m) / (2 * hh))
    return (4 * d[0] - d[1]) / 3


@dataclass(frozen=True)
class CellMu:
    """Eq. 5's ``mu`` at the closed state (``eps = 0``) and at the open well ``eps_s``."""

    closed: ShearStiffness
    open: ShearStiffness | None  # None for a monostable curve (no open well)

    @property
    def mu_closed(self) -> float:
        """``mu`` of the closed state [Pa]."""
        return self.closed.mu

    @property
    def mu_open(self) -> float | None:
        """``mu`` of the open well [Pa] (None without one)."""
        return None if self.open is None else self.open.mu

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (``mu_closed``, ``mu_open`` and both states)."""
        return {
            "mu_closed": self.mu_closed,
            "mu_open": self.mu_open,
            "closed": self.closed.to_dict(),
            "open": None if self.open is None else self.open.to_dict(),
            "mu_per_G": MU_PER_G,
        }


def cell_mu(
    problem: CellProblem,
    curve: EnergyCurve,
    states: PathStates,
    eps_s: float | None = None,
) -> CellMu:
    """``mu`` at the closed state and at the open well of a solved curve.

    Parameters
    ----------
    problem
        The discretised cell of the solve (``CellProblem(mesh, material, options)``).
    curve
        The solve's curve.
    states
        Its states (``solve_cell(..., on_point=states)``), one per curve point.
    eps_s
        Open-well strain (e.g. :func:`fitting.features.curve_features`'s ``eps_s``); the
        state is re-solved there from the nearest backward-sweep state. Default: the
        backward sweep's lowest sample, if it is an interior minimum of that branch (else
        ``open`` is None: no open well).

    Returns
    -------
    CellMu
    """
    if len(states) != curve.n:
        raise ValueError(
            f"cell_mu: states must hold one state per curve point ({curve.n}), got {len(states)}"
        )
    closed = deviatoric_stiffness(problem, np.zeros(problem.n_dofs), 0.0)
    back = np.asarray(curve.branch) == 1
    if not np.any(back):
        return CellMu(closed=closed, open=None)
    if eps_s is None:
        idx = np.flatnonzero(back)
        W_b = np.asarray(curve.W)[idx]
        k = int(np.argmin(W_b))
        if k in (0, idx.size - 1):
            return CellMu(closed=closed, open=None)
        i = int(idx[k])
        q_s, eps_s = states.q[i], states.eps[i]
    else:
        i = states.nearest(eps_s, back)
        q_s, _ = problem.minimize(states.q[i], eps_s)
    return CellMu(closed=closed, open=deviatoric_stiffness(problem, q_s, eps_s))
