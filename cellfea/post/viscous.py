r"""A Kelvin-Voigt base material: the cell's dissipation, beta, and overdamped relaxation.

The base material gets a viscosity :math:`\eta` [Pa s] through the dissipation potential

.. math:: \phi(\dot{\mathbf E}) = \eta\,|\dot{\mathbf E}|^2, \qquad
          \mathbf E = \tfrac12(\mathbf F^T\mathbf F - \mathbf I),

per unit reference area (plane stress, per unit thickness), frame-indifferent: a rigid
rotation of a rotating unit dissipates nothing; only the hinges' straining does. A
backward-Euler step of the overdamped dynamics (rho = 0) minimises the incremental energy

.. math:: I(\mathbf w) = \Pi(\mathbf w) + \frac{\eta}{\Delta t}\int_{\Omega_0}
          |\mathbf E(\mathbf w) - \mathbf E_n|^2\, dA

(:meth:`cellfea.fe.problem.CellProblem.set_viscous`, with the kernels of
:mod:`cellfea.fe.kernels`); Newton with the cell's safeguards solves each step.

**beta from the cell** (:func:`cell_beta`). Under a quasi-static volumetric strain rate
:math:`\dot\varepsilon` the fluctuation follows the equilibrium path,
:math:`\dot{\mathbf w} = \mathbf x\,\dot\varepsilon` with
:math:`\mathbf x = -\mathbf K^{-1}\mathbf r_\varepsilon` (the path's tangent), so the cell
dissipates, per unit cell area,

.. math:: \phi_{cell} = \frac{\eta}{A}\int |\mathrm{sym}(\mathbf F^T\dot{\mathbf F})|^2 dA
          = \eta\,k(\varepsilon)\,\dot\varepsilon^2, \qquad
          \dot{\mathbf F} = (\mathbf I + \nabla_0\mathbf x)\,\dot\varepsilon .

Eq. 4 of the paper's continuum stores, per unit area, :math:`\Phi = \tfrac{3}{16}\beta\,
[(\mathrm{tr}\,\dot\varepsilon)^2 + 2\dot\varepsilon:\dot\varepsilon]`, which is
:math:`\tfrac32\beta\dot\varepsilon_{vol}^2` for :math:`\dot\varepsilon = \dot\varepsilon_{vol}
\mathbf I`; the cell's W is per unit area too (``docs/conventions.md``), so the consistent
hand-over is :math:`\beta(\varepsilon) = \tfrac23\,\eta\,k(\varepsilon)`. It depends on the
strain (the hinges strain at different rates along the path): :func:`cell_beta` reports
it at every state of the curve and its mean over the lowest branch between the closed
state and the open well, the range a cell crosses when a front passes it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.fe.kernels import green_lagrange_rate

if TYPE_CHECKING:
    from cellfea.curve import EnergyCurve
    from cellfea.fe.problem import CellProblem
    from cellfea.solver.states import PathStates

__all__ = ["DEFAULT_ETA", "CellBeta", "cell_beta", "check_eta", "dissipation_factor"]

logger = logging.getLogger(__name__)

# Kelvin-Voigt viscosity of the base material [Pa s]: a loss modulus of about 5 % of
# latex's E = 1.5 MPa at 10 Hz (E'' / omega = 0.05 * 1.5e6 / (2 pi 10) ~ 1.2e3 Pa s)
DEFAULT_ETA = 1.0e3


def check_eta(eta: Any) -> float:
    """``eta`` as a float, or a ValueError naming it and its range (``0 < eta < inf``)."""
    if isinstance(eta, bool) or not isinstance(eta, int | float) or not (
            np.isfinite(eta) and eta > 0):
        raise ValueError(f"eta (the base material's Kelvin-Voigt viscosity) must be a finite "
                         f"number > 0 [Pa s], got {eta!r}")
    return float(eta)


def dissipation_factor(problem: CellProblem, q: NDArray, eps: float, x: NDArray) -> float:
    r""":math:`k = \frac1A\int|\mathrm{sym}(\mathbf F^T\dot{\mathbf F})|^2 dA` per unit strain rate.

    Parameters
    ----------
    problem
        The cell.
    q, eps
        The state.
    x
        The fluctuation's rate per unit ``eps`` rate (reduced, ``(n_dofs,)``).
    """
    Ed = green_lagrange_rate(problem.G, problem.element_values(q), problem.Fbar(eps),
                             problem.element_values(x), np.eye(2))
    return float(np.sum(np.einsum("IJeq,IJeq->eq", Ed, Ed) * problem.dx) / problem.cell_area)


@dataclass(frozen=True)
class CellBeta:
    """Eq. 4's beta of a cell with a Kelvin-Voigt base material (:func:`cell_beta`).

    Attributes
    ----------
    eta
        The base material's viscosity [Pa s].
    eps, beta
        The states' strains and ``beta = (2/3) eta k(eps)`` there [Pa s] (lowest branch,
        closed state to the open well).
    mean
        ``beta`` averaged over strain on that range [Pa s]: the value handed over.
    closed, open
        ``beta`` at the closed state and at the open well [Pa s].
    """

    eta: float
    eps: NDArray
    beta: NDArray
    mean: float
    closed: float
    open: float

    def to_dict(self) -> dict[str, Any]:
        """JSON record."""
        return {"eta": self.eta, "beta_mean": self.mean, "beta_closed": self.closed,
                "beta_open": self.open, "eps": [float(v) for v in self.eps],
                "beta": [float(v) for v in self.beta], "units": "Pa s",
                "convention": "Phi = (3/16) beta [(tr rate)^2 + 2 rate:rate] per unit area; "
                              "beta = (2/3) eta k, k the cell's dissipation per unit "
                              "volumetric strain rate squared per unit area"}


def cell_beta(problem: CellProblem, curve: EnergyCurve, states: PathStates, eps_s: float,
              eta: float = DEFAULT_ETA) -> CellBeta:
    """Eq. 4's beta of the cell along the lowest branch from the closed state to ``eps_s``.

    Parameters
    ----------
    problem
        The cell of the solve.
    curve, states
        The solved curve and its states (one per point).
    eps_s
        The open well's strain.
    eta
        The base material's viscosity [Pa s].
    """
    from cellfea.post.well import relax_tight, stress_slope

    eta = check_eta(eta)
    e = np.asarray(curve.eps_vol, dtype=float)
    W = np.asarray(curve.W, dtype=float)
    branch = np.asarray(curve.branch)
    # the lowest branch: forward points below the crossing, backward ones above it
    keep = []
    for i in range(curve.n):
        if not (0.0 <= e[i] <= eps_s + 1e-12):
            continue
        other = (branch != branch[i]) & (np.abs(e - e[i]) < 0.02)
        if np.any(other) and np.min(W[other]) < W[i] - 1e-9:
            continue  # a lower state of the other branch lies beside it
        keep.append(i)
    keep = sorted(keep, key=lambda i: e[i])
    eps_out, beta_out = [], []
    for i in keep:
        res = relax_tight(problem, states.q[i], float(e[i]))
        _, x = stress_slope(problem, res, float(e[i]))  # -dq/deps
        k = dissipation_factor(problem, res.q, float(e[i]), -x)
        eps_out.append(float(e[i]))
        beta_out.append(2.0 / 3.0 * eta * k)
    ea, ba = np.asarray(eps_out), np.asarray(beta_out)
    if ea.size < 2:
        raise ValueError("cell_beta: fewer than two states on the lowest branch below eps_s")
    mean = float(np.trapezoid(ba, ea) / (ea[-1] - ea[0]))
    logger.info("cell beta (eta %.4g Pa s): closed %.4g, open %.4g, mean %.4g Pa s over %d "
                "states", eta, ba[0], ba[-1], mean, ea.size)
    return CellBeta(eta=eta, eps=ea, beta=ba, mean=mean, closed=float(ba[0]),
                    open=float(ba[-1]))
