r"""A physical length for Eq. 5: the micromorphic (implicit-gradient) volumetric strain.

Eq. 5 has no length: its fronts are as wide as the mesh lets them be. The regularised
model adds a nodal P1 field :math:`\varphi` (one extra unknown per node) and stores, per
element,

.. math::
    \Psi_e = W(\varepsilon_e) + \frac{H_e}{2}(\varepsilon_{vol,e} - \bar\varphi_e)^2
             + \frac{\lambda_e}{2}\,|\nabla\varphi|^2 ,\qquad
    \bar\varphi_e = \tfrac13(\varphi_1 + \varphi_2 + \varphi_3),

with :math:`\lambda_e = \Psi''(0)\,\ell^2 = 6 c_2 \ell^2` (:math:`\Psi = 3\chi`, so the
closed well's healing length is :math:`\ell`) and the penalty
:math:`H_e = \kappa \max_{[0, 1.2\,\varepsilon_s]} |\Psi''|` of the element's design. As
:math:`\kappa \to \infty`, :math:`\bar\varphi \to \varepsilon_{vol}` and the model tends to
the gradient model :math:`W + (\lambda/2)|\nabla\varepsilon_{vol}|^2`
(``docs/continuum_length.md`` derives the 1D limit and measures the finite-:math:`\kappa`
difference).

**Why the element mean.** :math:`\varepsilon_{vol,e} = m_e \cdot u_e` is constant on the
element and :math:`\varphi` linear, so the exact integral is

.. math::
    \frac{1}{A_e}\int_e (\varepsilon_{vol} - \varphi)^2 dA
        = (\varepsilon_{vol} - \bar\varphi_e)^2
        + \frac{1}{A_e}\int_e (\varphi - \bar\varphi_e)^2 dA
        = (\varepsilon_{vol} - \bar\varphi_e)^2
        + \frac{1}{A_e}\varphi_e^T \big(M_e - \tfrac{A_e}{9} 1 1^T\big)\varphi_e,
    \qquad M_e = \tfrac{A_e}{12}(1 + \delta_{ij}).

The second term is a spurious gradient energy of order :math:`H h^2 |\nabla\varphi|^2`: at
:math:`\kappa = 100` and :math:`h = \ell/4` it adds about a third to :math:`\lambda`
(the exact-integral variant ran the uniaxial front 16 % fast and 16 % wide there, the
element-mean one within 1 %). The element-mean coupling keeps the variational
structure, the constant Hessian and the convexity in :math:`\varepsilon_{vol}`.

With :math:`A_e|\nabla\varphi|^2 = \varphi_e^T K_e \varphi_e`,
:math:`K_e = A_e (b_x b_x^T + b_y b_y^T)`, both added terms are one constant, positive
semi-definite quadratic form :math:`\tfrac12 x^T Q x` of the unknowns
:math:`x = (u, \varphi)`: it is assembled once per mesh, and its energy, force and tangent
are ``x @ Q @ x / 2``, ``Q @ x`` and ``Q``. Only :math:`W` and the dissipation change per
Newton iteration, so the positive-definite modification of the element tangents of
:math:`W + \Delta t\,\Phi` keeps the whole tangent positive definite.

Unknowns are ordered in blocks, ``x = (ux0, uy0, ..., ux_n, uy_n, phi_0, ..., phi_n)``: the
displacement dofs keep the numbers of the unregularised model (rigid supports, bars and
outputs are unchanged) and SuperLU's own fill-reducing ordering makes the factor's cost
insensitive to the input order (``benchmarks/continuum.md``, regularised continuum).
"""

from __future__ import annotations

import logging
import math
import warnings

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from continuum.model import CSTMesh, GradientTerm

__all__ = [
    "DEFAULT_PENALTY",
    "MIN_LENGTH_PER_ELEMENT",
    "ResolutionWarning",
    "gradient_term",
    "quadratic_form",
]

logger = logging.getLogger(__name__)

DEFAULT_PENALTY = 100.0  # kappa: H = kappa * max |Psi''| (docs/continuum_length.md)
MIN_LENGTH_PER_ELEMENT = 1.0  # warn when ell / h in the front is below this
_SPAN = 1.2  # H is the largest |Psi''| over [0, _SPAN * eps_s]
_SAMPLES = 241


class ResolutionWarning(UserWarning):
    """The length is too small against the mesh for the front to be resolved."""


def _max_curvature(coeffs: NDArray, eps_open: NDArray) -> NDArray:
    """``max |Psi''| = 3 max |chi''|`` over ``[0, 1.2 eps_s]`` per element (vectorised)."""
    top = np.where(eps_open > 0, eps_open, max(float(np.max(eps_open)), 0.3))
    s = np.linspace(0.0, 1.0, _SAMPLES)[:, None] * (_SPAN * top)[None, :]
    d2 = np.zeros_like(s)
    for i in range(coeffs.shape[0] - 1, -1, -1):  # chi'' = sum k (k-1) c_k e^(k-2)
        k = i + 2
        d2 = d2 * s + k * (k - 1) * coeffs[i]
    return 3.0 * np.max(np.abs(d2), axis=0)


def gradient_term(
    coeffs: NDArray, eps_open: NDArray, length: float, penalty: float = DEFAULT_PENALTY
) -> GradientTerm:
    """The micromorphic data of each element for the length ``ell`` and penalty ``kappa``.

    Parameters
    ----------
    coeffs
        Double-well coefficients ``c_2..c_n`` per element, ``(n - 1, n_elems)`` [Pa].
    eps_open
        Open-well strain of each element's design, ``(n_elems,)``.
    length
        ``ell`` [m], > 0 and finite.
    penalty
        ``kappa`` > 0 and finite.
    """
    if not (math.isfinite(length) and length > 0.0):
        raise ValueError(f"model.length: must be in (0, inf) for a gradient term, got {length!r}")
    if not (math.isfinite(penalty) and penalty > 0.0):
        raise ValueError(f"model.penalty: must be in (0, inf), got {penalty!r}")
    lam = 6.0 * np.abs(coeffs[0]) * length**2
    H = penalty * _max_curvature(coeffs, eps_open)
    return GradientTerm(length=float(length), penalty=float(penalty), lam=lam, H=H)


def element_size(mesh: CSTMesh) -> NDArray:
    """Element size ``h_e``: the longest edge (a crossed cell's side, gmsh's mesh_size) [m]."""
    x = mesh.p[:, mesh.t]  # (2, 3, n_elems)
    edges = x - np.roll(x, 1, axis=1)
    return np.sqrt(np.max(np.sum(edges**2, axis=0), axis=0))


def check_resolution(mesh: CSTMesh, length: float) -> float:
    """Warn (:class:`ResolutionWarning`) when ``ell / h`` is below ``MIN_LENGTH_PER_ELEMENT``.

    ``h`` is the median element size: the front runs through the bulk of the mesh. Returns
    ``ell / h``.
    """
    h = float(np.median(element_size(mesh)))
    ratio = length / h
    if ratio < MIN_LENGTH_PER_ELEMENT:
        warnings.warn(
            f"model.length = {length:g} m is {ratio:.3g} element sizes (h = {h:.3g} m); the "
            f"front (about 4 ell wide) is not resolved below ell / h = "
            f"{MIN_LENGTH_PER_ELEMENT:g}; mesh_size <= {length / 2:.3g} m (ell / 2) gives "
            f"the front speed to about 1 % (docs/continuum_length.md)",
            ResolutionWarning,
            stacklevel=2,
        )
    return ratio


def quadratic_form(mesh: CSTMesh, term: GradientTerm) -> tuple[NDArray, NDArray]:
    """Element matrices of the added energy ``x_e^T Q_e x_e / 2`` and their dofs.

    Returns
    -------
    qe
        ``(9, 9, n_elems)`` for the element unknowns ``(ux0, uy0, ux1, uy1, ux2, uy2,
        phi0, phi1, phi2)``: ``H A m m^T`` (u-u), ``-H A m / 3`` (u-phi),
        ``H A 1 1^T / 9 + lambda K_e`` (phi-phi), with ``eps_vol = m . u_e``.
    dofs
        Global unknowns of each element, ``(9, n_elems)`` (phi after all displacements).
    """
    A, H, lam = mesh.area, term.H, term.lam
    n_e = mesh.n_elems
    m = np.zeros((6, n_e))  # eps_vol = (e11 + e22) / 2 = m . u_e
    m[0::2] = 0.5 * mesh.bx
    m[1::2] = 0.5 * mesh.by
    qe = np.zeros((9, 9, n_e))
    qe[:6, :6] = np.einsum("ie,je,e->ije", m, m, H * A)
    cross = -np.einsum("ie,e->ie", m, H * A / 3.0)  # d^2/du dphi_j, the same for each j
    qe[:6, 6:] = cross[:, None, :]
    qe[6:, :6] = cross[None, :, :]
    # the coupling sees the element mean of phi (``docs/continuum_length.md``): the exact
    # integral would add (H/2) int (phi - mean phi)^2, a spurious gradient energy ~ H h^2
    mean = np.ones((3, 3))[:, :, None] / 9.0 * A
    stiff = (np.einsum("ie,je->ije", mesh.bx, mesh.bx)
             + np.einsum("ie,je->ije", mesh.by, mesh.by)) * A
    qe[6:, 6:] = H * mean + lam * stiff
    dofs = np.vstack([mesh.dofs, 2 * mesh.n_nodes + mesh.t])
    return qe, dofs


def assemble_full(qe: NDArray, dofs: NDArray, n: int) -> sp.csr_matrix:
    """The global matrix of ``qe`` over all ``n`` unknowns (fixed ones included)."""
    nd = dofs.shape[0]
    rows = np.broadcast_to(dofs[:, None, :], (nd, nd, dofs.shape[1])).reshape(-1)
    cols = np.broadcast_to(dofs[None, :, :], (nd, nd, dofs.shape[1])).reshape(-1)
    return sp.csr_matrix((qe.reshape(-1), (rows, cols)), shape=(n, n))
