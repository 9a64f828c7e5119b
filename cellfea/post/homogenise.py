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

The same condensation along the volumetric direction ``I`` and both shears at once gives
the cell's whole relaxed small-strain tangent (:func:`homogenised_tangent`,
:class:`CellTangent`): the cell is anisotropic and its volumetric and shear directions
are coupled, which Eq. 5's ``3 chi''`` and ``mu`` leave out (docs/homogenisation.md).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.fe.affine import affine_hessian
from cellfea.fe.options import CellSolveError
from cellfea.post.well import OpenWell, find_open_well
from cellfea.solver.newton import DecrementTest, newton, relax

if TYPE_CHECKING:
    from cellfea.curve import EnergyCurve
    from cellfea.fe.problem import CellProblem
    from cellfea.solver.states import PathStates

__all__ = [
    "MU_PER_G",
    "SHEAR_DIRECTIONS",
    "TANGENT_DIRECTIONS",
    "TANGENT_NAMES",
    "VOIGT_OF_G",
    "CellMu",
    "CellTangent",
    "ShearStiffness",
    "cell_mu",
    "deviatoric_stiffness",
    "homogenised_tangent",
    "relaxed_energy",
]

logger = logging.getLogger(__name__)

SHEAR_DIRECTIONS = (
    np.array([[1.0, 0.0], [0.0, -1.0]]),  # pure shear along the axes
    np.array([[0.0, 1.0], [1.0, 0.0]]),  # pure shear at 45 degrees
)
MU_PER_G = 2.0 / 3.0  # Eq. 5's mu per d2W/dgamma2 (docs/homogenisation.md)
_ANISO_WARN = 0.05  # |G1 - G2| / mean beyond which the cell is reported anisotropic


#: the directions of :func:`homogenised_tangent`: volumetric, shear along the axes, at 45 deg
TANGENT_DIRECTIONS = (np.eye(2), *SHEAR_DIRECTIONS)
TANGENT_NAMES = ("vol", "shear_axes", "shear_45")
#: the Voigt strain (e11, e22, 2 e12) of g (vol, shear_axes, shear_45): e = VOIGT_OF_G g
VOIGT_OF_G = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 0.0, 2.0]])


@dataclass(frozen=True, eq=False)
class CellTangent:
    r"""The homogenised small-strain tangent of a cell state, relaxed (condensed).

    The state at :math:`\bar{\mathbf F} = (1+\varepsilon)\mathbf I` is perturbed by
    :math:`\sum_a g_a \mathbf D_a` with ``D = (I, diag(1, -1), [[0, 1], [1, 0]])``
    (:data:`TANGENT_DIRECTIONS`): the volumetric direction (``g_0`` adds to ``eps``) and
    the two isochoric shears. ``D[a, b] = d2W/dg_a dg_b`` with the fluctuation relaxed.

    Attributes
    ----------
    eps
        Volumetric strain of the state.
    D
        ``(3, 3)`` relaxed second derivatives [Pa]; ``D[0, 0] = W''(eps)`` (Eq. 5's
        ``3 chi''``), ``D[1, 1]`` and ``D[2, 2]`` the shear stiffnesses ``G1, G2``, the
        off-diagonal entries the couplings Eq. 5 leaves out.
    D_affine
        The same at fixed fluctuation (an upper bound) [Pa].
    P
        ``(2, 2)`` homogenised first Piola stress of the state [Pa]; ``dW/dg_a = P : D_a``.
    n_neg
        Negative pivots of the tangent at the state (0: stable).
    residual
        ``|r| / f_ref`` of the state.
    """

    eps: float
    D: NDArray
    D_affine: NDArray
    P: NDArray
    n_neg: int
    residual: float

    @property
    def voigt(self) -> NDArray:
        """``(3, 3)`` tangent in Voigt form, strains ``(e11, e22, 2 e12)`` [Pa].

        ``W = W0 + s . e + e . C e / 2`` with ``e = VOIGT_OF_G g``: ``C = B^-T D B^-1``.
        """
        Binv = np.linalg.inv(VOIGT_OF_G)
        return Binv.T @ self.D @ Binv

    @property
    def volumetric(self) -> float:
        """``W''(eps)`` with the shears held at zero [Pa] (what Eq. 5's ``3 chi''`` is)."""
        return float(self.D[0, 0])

    @property
    def volumetric_shear_free(self) -> float:
        """``W''`` with the two shears free: ``D00 - D0s Dss^-1 Ds0`` [Pa]."""
        Dss = self.D[1:, 1:]
        return float(self.D[0, 0] - self.D[0, 1:] @ np.linalg.solve(Dss, self.D[1:, 0]))

    @property
    def mu(self) -> float:
        """Eq. 5's deviatoric modulus ``(2/3) (G1 + G2) / 2`` [Pa]."""
        return MU_PER_G * 0.5 * float(self.D[1, 1] + self.D[2, 2])

    @property
    def stress(self) -> dict[str, float]:
        """``tr P``, ``P11 - P22`` and the symmetric ``P12`` [Pa] (``dW/dg_a``, scaled)."""
        P = self.P
        return {
            "trP": float(P[0, 0] + P[1, 1]),
            "P11_minus_P22": float(P[0, 0] - P[1, 1]),
            "P12": float(0.5 * (P[0, 1] + P[1, 0])),
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CellTangent):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (the basis named, Voigt form and the isotropic part)."""
        return {
            "eps": self.eps,
            "basis": list(TANGENT_NAMES),
            "D": np.asarray(self.D).tolist(),
            "D_affine": np.asarray(self.D_affine).tolist(),
            "voigt": self.voigt.tolist(),
            "voigt_strains": ["e11", "e22", "2 e12"],
            "volumetric": self.volumetric,
            "volumetric_shear_free": self.volumetric_shear_free,
            "mu": self.mu,
            "P": np.asarray(self.P).tolist(),
            **self.stress,
            "n_neg": self.n_neg,
            "residual": self.residual,
            "units": "Pa",
        }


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
    tangent: CellTangent | None = field(default=None, compare=False, repr=False)

    @property
    def anisotropy(self) -> float:
        """``|G1 - G2| / ((G1 + G2) / 2)``: zero for an isotropic cell."""
        return abs(self.G1 - self.G2) / (0.5 * abs(self.G1 + self.G2) + 1e-300)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dictionary (with the anisotropy; the tangent is its own record)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "tangent"}
        d["anisotropy"] = self.anisotropy
        return d


def _check_state(problem: CellProblem, q: NDArray, who: str) -> NDArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (problem.n_dofs,):
        raise ValueError(f"{who}: q must have shape ({problem.n_dofs},), got {q.shape}")
    if np.any(problem.Fbar_offset != 0):
        raise ValueError(f"{who}: problem must have Fbar = (1 + eps) I (no offset)")
    return q


def homogenised_tangent(problem: CellProblem, q: NDArray, eps: float) -> CellTangent:
    """The relaxed small-strain tangent of the cell at the converged state ``(q, eps)``.

    Static condensation along the three symmetric directions :data:`TANGENT_DIRECTIONS`:
    ``D_ab = (d2Pi/dg_a dg_b - r_a^T K^-1 r_b) / A``.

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
    CellTangent

    Raises
    ------
    ValueError
        ``q`` has the wrong length or ``problem`` carries an offset.
    """
    q = _check_state(problem, q, "homogenised_tangent")
    A = problem.cell_area
    ev = problem.evaluate(q, eps)
    lu = problem.factor(parts=ev.parts)
    _, d2, r_D = affine_hessian(problem, q, eps, TANGENT_DIRECTIONS)
    KinvR = np.stack([lu.solve(r) for r in r_D])
    cond = r_D @ KinvR.T
    return CellTangent(
        eps=float(eps),
        D=(d2 - 0.5 * (cond + cond.T)) / A,
        D_affine=d2 / A,
        P=ev.dPi_dFbar / A,
        n_neg=int(lu.n_neg),
        residual=float(np.linalg.norm(ev.r)) / problem.f_ref,
    )


def deviatoric_stiffness(problem: CellProblem, q: NDArray, eps: float) -> ShearStiffness:
    """Relaxed shear stiffnesses ``G1, G2`` and Eq. 5's ``mu`` at the converged state ``q``.

    The shear block of :func:`homogenised_tangent`, which the result carries.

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
    q = _check_state(problem, q, "deviatoric_stiffness")
    t = homogenised_tangent(problem, q, eps)
    out = ShearStiffness(
        eps=float(eps),
        G1=float(t.D[1, 1]),
        G2=float(t.D[2, 2]),
        G1_affine=float(t.D_affine[1, 1]),
        G2_affine=float(t.D_affine[2, 2]),
        mu=t.mu,
        n_neg=t.n_neg,
        residual=t.residual,
        tangent=t,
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
    well: OpenWell | None = None  # the open well found exactly (cellfea.post.well), if it was

    @property
    def mu_closed(self) -> float:
        """``mu`` of the closed state [Pa]."""
        return self.closed.mu

    @property
    def mu_open(self) -> float | None:
        """``mu`` of the open well [Pa] (None without one)."""
        return None if self.open is None else self.open.mu

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (``mu_closed``, ``mu_open``, both states, the well)."""
        return {
            "mu_closed": self.mu_closed,
            "mu_open": self.mu_open,
            "closed": self.closed.to_dict(),
            "open": None if self.open is None else self.open.to_dict(),
            "open_well": None if self.well is None else self.well.to_dict(),
            "tangent": {
                "closed": _tangent_dict(self.closed),
                "open": None if self.open is None else _tangent_dict(self.open),
            },
            "mu_per_G": MU_PER_G,
        }


def _tangent_dict(st: ShearStiffness) -> dict[str, Any] | None:
    return None if st.tangent is None else st.tangent.to_dict()


def cell_mu(
    problem: CellProblem,
    curve: EnergyCurve,
    states: PathStates,
    eps_s: float | None = None,
) -> CellMu:
    """``mu`` (and the full tangent) at the closed state and at the open well of a curve.

    Parameters
    ----------
    problem
        The discretised cell of the solve (``CellProblem(mesh, material, options)``).
    curve
        The solve's curve.
    states
        Its states (``solve_cell(..., on_point=states)``), one per curve point.
    eps_s
        Evaluate the open state here instead, re-solved from the nearest backward-sweep
        state. Default: the open well found exactly (:func:`cellfea.post.well.find_open_well`:
        ``tr P = 0`` on the backward sweep, a stable state); ``open`` is None when the
        backward sweep has no open well.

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
        well = find_open_well(problem, curve, states)
        if well is None:
            return CellMu(closed=closed, open=None)
        return CellMu(closed=closed, open=deviatoric_stiffness(problem, well.q, well.eps_s),
                      well=well)
    i = states.nearest(eps_s, back)
    q_s, _ = relax(problem, states.q[i], eps_s)
    return CellMu(closed=closed, open=deviatoric_stiffness(problem, q_s, eps_s))
