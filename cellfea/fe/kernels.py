r"""Element kernels of the cell solve: energy, residual, tangent and stress integral.

Pure, vectorised functions of the shape-function gradients ``G (n_loc, 2, n_elems, n_qp)``,
the quadrature weights ``dx (n_elems, n_qp)`` and the element fluctuation dofs
``w_e (2, n_loc, n_elems)`` under the macroscopic deformation gradient ``Fbar``:

.. math:: \mathbf F = \bar{\mathbf F} + \nabla_0 \mathbf w, \qquad
          r_{ia} = \int P_{iJ} \partial_J N_a \,dA, \qquad
          K_{iakb} = \int \partial_J N_a A_{iJkL} \partial_L N_b \,dA

with the neo-Hookean plane-stress response of :mod:`cellfea.materials.material`, or the
finite-strain J2 response of :mod:`cellfea.materials.plasticity` from a committed history
(:func:`plastic_element_energy`, :func:`plastic_element_residual_tangent`). The problem
(:mod:`cellfea.fe.problem`) scatters them into the reduced periodic unknowns.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cellfea.materials.material import Material, neo_hookean_psi, neo_hookean_response
from cellfea.materials.plasticity import J2Material, J2Response, PlasticHistory, j2_response

__all__ = [
    "element_energy",
    "element_residual_tangent",
    "green_lagrange",
    "green_lagrange_rate",
    "plastic_element_energy",
    "plastic_element_residual_tangent",
    "proximal_terms",
    "viscous_energy",
    "viscous_residual_tangent",
]


def _displacement_gradient(w_e: NDArray, G: NDArray) -> NDArray:
    """``grad w = w_ia dN_a/dX_J``, shape ``(2, 2, n_elems, n_qp)`` (a batched matmul)."""
    n_loc, _, ne, nq = G.shape
    Ge = G.transpose(2, 0, 1, 3).reshape(ne, n_loc, 2 * nq)  # (e, a, J q)
    return (w_e.transpose(2, 0, 1) @ Ge).reshape(ne, 2, 2, nq).transpose(1, 2, 0, 3)


def _deformation(Fbar: NDArray, w_e: NDArray, G: NDArray) -> tuple[NDArray, float]:
    """``F = Fbar + grad w`` at every quadrature point and the smallest ``J = det F``."""
    F = Fbar[:, :, None, None] + _displacement_gradient(w_e, G)
    J = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    return F, float(np.min(J)) if J.size else 1.0


def _contract_gradients(T: NDArray, G: NDArray) -> NDArray:
    """``sum_q T_iJq dN_a/dX_J``, shape ``(2, n_loc, n_elems)``, for ``T (2, 2, e, q)``.

    One batched matmul (the same sums as ``einsum("iJeq,aJeq->iae")``, which NumPy
    runs unoptimised and about 20 times slower for three operands).
    """
    n_loc, _, ne, nq = G.shape
    Te = T.transpose(2, 0, 1, 3).reshape(ne, 2, 2 * nq)  # (e, i, J q)
    Ge = G.transpose(2, 1, 3, 0).reshape(ne, 2 * nq, n_loc)  # (e, J q, a)
    return (Te @ Ge).transpose(1, 2, 0)


def _element_stiffness(G: NDArray, A: NDArray) -> NDArray:
    """``K_iakb = sum_q dN_a/dX_J A_iJkL dN_b/dX_L``, shape ``(2, n_loc, 2, n_loc, n_elems)``.

    ``A`` carries the quadrature weights. Two batched matmuls over the elements (the
    same sums as ``einsum("aJeq,iJkLeq,bLeq->iakbe")``, about three times faster).
    """
    n_loc, _, ne, nq = G.shape
    Aq = A.transpose(4, 5, 0, 1, 2, 3).reshape(ne, nq, 8, 2)  # (e, q, iJk, L)
    AG = Aq @ G.transpose(2, 3, 1, 0)  # (e, q, iJk, b)
    AG = AG.reshape(ne, nq, 2, 2, 2 * n_loc).transpose(0, 3, 1, 2, 4)  # (e, J, q, i, kb)
    Ge = G.transpose(2, 0, 1, 3).reshape(ne, n_loc, 2 * nq)  # (e, a, J q)
    K = Ge @ AG.reshape(ne, 2 * nq, 4 * n_loc)  # (e, a, i k b)
    return K.reshape(ne, n_loc, 2, 2, n_loc).transpose(2, 1, 3, 4, 0)


def element_energy(G: NDArray, dx: NDArray, w_e: NDArray, Fbar: NDArray, material: Material):
    """Element energies and the smallest Jacobian.

    Parameters
    ----------
    G
        Shape-function gradients, ``(n_loc, 2, n_elems, n_qp)`` [1/m].
    dx
        Quadrature weights times Jacobian, ``(n_elems, n_qp)`` [m^2].
    w_e
        Element fluctuation dofs, ``(2, n_loc, n_elems)`` [m].
    Fbar
        Macroscopic deformation gradient, ``(2, 2)``.
    material
        The material.

    Returns
    -------
    tuple
        ``(energy (n_elems,), J_min)``; energy is ``inf`` where ``J <= 0``.
    """
    F, J_min = _deformation(Fbar, w_e, G)
    if not J_min > 0.0:
        return np.full(dx.shape[0], np.inf), J_min
    psi = neo_hookean_psi(F, material.mu, material.lam)
    energy = np.sum(psi * dx, axis=1)
    if not np.all(np.isfinite(energy)):
        return np.full(dx.shape[0], np.inf), J_min
    return energy, J_min


def element_residual_tangent(
    G: NDArray, dx: NDArray, w_e: NDArray, Fbar: NDArray, material: Material
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, float]:
    r"""Element residual, tangent, load vector and stress integral.

    .. math:: r_{ia} = \int P_{iJ} \partial_J N_a \,dA, \quad
              K_{iakb} = \int \partial_J N_a A_{iJkL} \partial_L N_b \,dA, \quad
              \partial_\varepsilon r_{ia} = \int \partial_J N_a A_{iJkk} \,dA

    Parameters
    ----------
    G, dx, w_e, Fbar, material
        See :func:`element_energy`.

    Returns
    -------
    tuple
        ``(energy (n_elems,), r (2, n_loc, n_elems), K (2, n_loc, 2, n_loc, n_elems),
        r_eps (2, n_loc, n_elems), int_P (2, 2), J_min)``.
    """
    F, J_min = _deformation(Fbar, w_e, G)
    if not J_min > 0.0:
        raise FloatingPointError(f"J <= 0 in the elements (J_min = {J_min:.3e})")
    mu, lam = material.mu, material.lam
    psi, P, A = neo_hookean_response(F, mu, lam)
    A = A * dx
    energy = np.sum(psi * dx, axis=1)
    if not np.all(np.isfinite(energy)):
        raise FloatingPointError("no plane-stress state (S33 = 0 has no root) in some element")
    r = _contract_gradients(P * dx, G)
    K = _element_stiffness(G, A)
    r_eps = _contract_gradients(A[:, :, 0, 0] + A[:, :, 1, 1], G)
    int_P = np.einsum("iJeq,eq->iJ", P, dx)
    return energy, r, K, r_eps, int_P, J_min


def plastic_element_energy(
    G: NDArray,
    dx: NDArray,
    w_e: NDArray,
    Fbar: NDArray,
    material: J2Material,
    history: PlasticHistory,
    Phi_n: NDArray,
) -> tuple[NDArray, float]:
    r"""Element work ``int (psi + Phi(alpha_n+1)) dA`` from the committed ``history``.

    ``Phi_n`` is the committed plastic work per point (``Phi(alpha_n)``, shape of ``dx``);
    with it the element energy is the work done since the virgin state, stored plus
    dissipated, and differs from the incremental potential of the step only by a
    constant (see ``docs/plasticity.md``).

    Returns
    -------
    tuple
        ``(energy (n_elems,), J_min)``; energy is ``inf`` where ``J <= 0``.
    """
    F, J_min = _deformation(Fbar, w_e, G)
    if not J_min > 0.0:
        return np.full(dx.shape[0], np.inf), J_min
    res = j2_response(F, history, material, tangent=False)
    energy = np.sum((res.psi + res.dissipation + Phi_n) * dx, axis=1)
    if not np.all(np.isfinite(energy)):
        return np.full(dx.shape[0], np.inf), J_min
    return energy, J_min


def plastic_element_residual_tangent(
    G: NDArray,
    dx: NDArray,
    w_e: NDArray,
    Fbar: NDArray,
    material: J2Material,
    history: PlasticHistory,
    Phi_n: NDArray,
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, float, J2Response]:
    """:func:`element_residual_tangent` of the J2 solid from the committed ``history``.

    Returns
    -------
    tuple
        ``(energy, r, K, r_eps, int_P, J_min, response)`` with the energy of
        :func:`plastic_element_energy` and the point ``response`` (its ``history`` is the
        trial history, committed by the path only at an accepted step).
    """
    F, J_min = _deformation(Fbar, w_e, G)
    if not J_min > 0.0:
        raise FloatingPointError(f"J <= 0 in the elements (J_min = {J_min:.3e})")
    res = j2_response(F, history, material, tangent=True)
    energy = np.sum((res.psi + res.dissipation + Phi_n) * dx, axis=1)
    if not np.all(np.isfinite(energy)):
        raise FloatingPointError("no plane-stress J2 state in some element")
    A = res.A * dx
    r = _contract_gradients(res.P * dx, G)
    K = _element_stiffness(G, A)
    r_eps = _contract_gradients(A[:, :, 0, 0] + A[:, :, 1, 1], G)
    int_P = np.einsum("iJeq,eq->iJ", res.P, dx)
    return energy, r, K, r_eps, int_P, J_min, res


def _strain_of(F: NDArray) -> NDArray:
    """``E = (F^T F - I) / 2`` of deformation gradients ``(2, 2, e, q)``."""
    E = 0.5 * np.einsum("kIeq,kJeq->IJeq", F, F)
    E[0, 0] -= 0.5
    E[1, 1] -= 0.5
    return E


def green_lagrange(G: NDArray, w_e: NDArray, Fbar: NDArray) -> NDArray:
    """``E = (F^T F - I) / 2`` at every quadrature point, ``(2, 2, n_elems, n_qp)``."""
    return _strain_of(_deformation(Fbar, w_e, G)[0])


def viscous_energy(G: NDArray, dx: NDArray, w_e: NDArray, Fbar: NDArray, E_n: NDArray,
                   c: float) -> NDArray:
    r"""Element incremental dissipation :math:`c \int |\mathbf E - \mathbf E_n|^2 dA` [J/m].

    ``c = eta / dt`` [Pa]: the Kelvin-Voigt potential :math:`\phi = \eta\,|\dot{\mathbf E}|^2`
    integrated over a backward-Euler step (:mod:`cellfea.post.viscous`).
    """
    dE = green_lagrange(G, w_e, Fbar) - E_n
    return c * np.sum(np.einsum("IJeq,IJeq->eq", dE, dE) * dx, axis=1)


def viscous_residual_tangent(
    G: NDArray, dx: NDArray, w_e: NDArray, Fbar: NDArray, E_n: NDArray, c: float
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    r"""Energy, residual, tangent, load vector and stress integral of :func:`viscous_energy`.

    With :math:`\mathbf S = \mathbf E - \mathbf E_n`, the first Piola stress is
    :math:`\mathbf P = 2c\,\mathbf F\mathbf S` and its tangent
    :math:`A_{iJkL} = 2c\,[\delta_{ik} S_{JL} + \tfrac12 (\mathbf F\mathbf F^T)_{ik}\delta_{JL}
    + \tfrac12 F_{iL} F_{kJ}]`.

    Returns
    -------
    tuple
        ``(energy (n_elems,), r, K, r_eps, int_P)`` shaped as in
        :func:`element_residual_tangent`.
    """
    F, _ = _deformation(Fbar, w_e, G)
    S = _strain_of(F) - E_n
    energy = c * np.sum(np.einsum("IJeq,IJeq->eq", S, S) * dx, axis=1)
    P = 2.0 * c * np.einsum("iKeq,KJeq->iJeq", F, S)
    eye = np.eye(2)
    FFt = np.einsum("iMeq,kMeq->ikeq", F, F)
    A = (np.einsum("ik,JLeq->iJkLeq", eye, S)
         + 0.5 * np.einsum("ikeq,JL->iJkLeq", FFt, eye)
         + 0.5 * np.einsum("iLeq,kJeq->iJkLeq", F, F)) * (2.0 * c)
    A = A * dx
    r = _contract_gradients(P * dx, G)
    K = _element_stiffness(G, A)
    r_eps = _contract_gradients(A[:, :, 0, 0] + A[:, :, 1, 1], G)
    int_P = np.einsum("iJeq,eq->iJ", P, dx)
    return energy, r, K, r_eps, int_P


def green_lagrange_rate(G: NDArray, w_e: NDArray, Fbar: NDArray, wdot_e: NDArray,
                        Fbar_dot: NDArray) -> NDArray:
    """``Edot = sym(F^T Fdot)``, ``Fdot = Fbar_dot + grad wdot``: ``(2, 2, n_elems, n_qp)``."""
    F, _ = _deformation(Fbar, w_e, G)
    Fd = Fbar_dot[:, :, None, None] + _displacement_gradient(wdot_e, G)
    FtFd = np.einsum("kIeq,kJeq->IJeq", F, Fd)
    return 0.5 * (FtFd + FtFd.transpose(1, 0, 2, 3))


def proximal_terms(G: NDArray, dx: NDArray, dw_e: NDArray, c: float, tangent: bool = True):
    r"""A relaxation step's proximal term :math:`c\int|\nabla_0(\mathbf w - \mathbf w_n)|^2 dA`.

    ``dw_e = w_e - w_n,e``. Unlike the Kelvin-Voigt dissipation it also resists rigid
    rotations of the pieces, so a step is strictly convex for large ``c``: a path to a
    static state, not a physical motion (:func:`cellfea.sheet.overdamped.relax_overdamped`).

    Returns
    -------
    tuple
        ``(energy (n_elems,), r, K, r_eps, int_P)`` shaped as in
        :func:`element_residual_tangent` (``r_eps`` and ``int_P`` are zero: the term
        does not depend on ``Fbar``); with ``tangent=False`` only the energy.
    """
    H = _displacement_gradient(dw_e, G)  # (2, 2, e, q)
    energy = c * np.sum(np.einsum("iJeq,iJeq->eq", H, H) * dx, axis=1)
    if not tangent:
        return energy
    r = _contract_gradients(2.0 * c * H * dx, G)
    eye = np.eye(2)
    A = 2.0 * c * np.einsum("ik,JL,eq->iJkLeq", eye, eye, dx)
    K = _element_stiffness(G, A)
    return energy, r, K, np.zeros_like(r), np.zeros((2, 2))
