r"""Strain-controlled periodic cell solve: W(eps_vol) of a cell under Fbar = (1 + eps_vol) I.

The cell carries the displacement :math:`\mathbf u = (\bar{\mathbf F} - \mathbf I)\mathbf X
+ \mathbf w` with the periodic fluctuation ``w`` (see :mod:`cellfea.periodic`), discretised
with Lagrange triangles of order 1 or 2 (scikit-fem bases, vectorised assembly with a fixed
sparsity pattern). The total energy per unit thickness is

.. math:: \Pi(\mathbf w, \varepsilon) = \int_{\Omega_0} \psi(\bar{\mathbf F}(\varepsilon)
          + \nabla_0 \mathbf w)\, dA + \Pi_c,

and the homogenised quantities are :math:`W = \Pi / |\det[\mathbf A_1\,\mathbf A_2]|` and
:math:`\bar{\mathbf P} = |\det \mathbf A|^{-1} \partial \Pi / \partial \bar{\mathbf F}`,
so that Hill-Mandel, :math:`dW/d\varepsilon = \bar{\mathbf P} : \mathbf I`, holds exactly
at equilibrium (contact across periodic images included).

Load stepping: each increment :math:`\Delta\varepsilon` enters the linearised system
(tangent predictor :math:`\mathbf K \Delta\mathbf q = -\partial_\varepsilon \mathbf r\,
\Delta\varepsilon`) instead of moving the boundary first; Newton corrections follow with
an energy line search that rejects any trial state with ``J <= 0``. An indefinite tangent
(negative pivots in a symmetric LU, Sylvester's law of inertia) is shifted until positive
definite, so the iteration descends to a local minimiser. Failed increments are cut back;
a jump in energy (the trapezoidal Hill-Mandel estimate of ``W`` misses the converged one)
marks a branch switch, which is localised by halving the increment.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from skfem import Basis, ElementTriP1, ElementTriP2, MeshTri

from cellfea.cellmesh import CellMesh
from cellfea.contact import (
    ContactForces,
    contact_forces,
    exclude_reference_contacts,
    prepare_contact,
    prepare_search,
)
from cellfea.curve import EnergyCurve
from cellfea.linalg import BACKENDS, Factor, Factoriser, assemble_parts
from cellfea.material import Material, neo_hookean_psi, neo_hookean_response
from cellfea.periodic import PeriodicMap, build_periodic_map
from cellfea.provenance import Provenance, hash_inputs

__all__ = [
    "CellProblem",
    "CellSolveError",
    "SolverOptions",
    "element_energy",
    "element_residual_tangent",
    "solve_cell",
]

logger = logging.getLogger(__name__)

_NO_INDEX = np.zeros(0, dtype=np.int64)
_NO_VALUE = np.zeros(0)

# an iterate this far (relative) below the first-order extrapolation of W is a snap; on a
# smooth branch W - W_lin = W'' d^2 / 2 is ~1e-3 of W at the largest default increment
_SNAP_DROP = 0.05
_CURVATURE_STEP = 1e-4  # first negative-curvature step: largest nodal move / sqrt(cell area)


class CellSolveError(RuntimeError):
    """The cell solve could not continue (step, eps and residual are in the message).

    Attributes
    ----------
    curve
        The :class:`EnergyCurve` of the converged points up to the failure (set by
        :func:`solve_cell`; ``None`` if the failure came before the first point).
    """

    curve: EnergyCurve | None = None
    state: tuple[NDArray, float] | None = None  # last converged (q, eps), for diagnosis


@dataclass(frozen=True)
class SolverOptions:
    """Settings of :func:`solve_cell`.

    Attributes
    ----------
    order
        Element order, 1 or 2.
    intorder
        Quadrature order; default ``2 (order - 1)`` (exact linearised stiffness), at least 1.
    rtol
        Newton tolerance on ``|r| / (mu sqrt(cell_area))``, a residual in strain units.
    etol
        Newton tolerance on the decrement ``-r . dq`` relative to the energy ``|Pi|``.
        The energy's error is half the decrement, so the defaults (1e-6, 1e-7) leave W
        within 1e-7 of converged: the default cell's features agree with those at
        (1e-9, 1e-10) to all five digits, with 24 % fewer Newton iterations.
    max_iter
        Newton iterations per increment before a cut-back (four times as many once the
        increment is at or below ``d_eps_fold``, where a snap may need them).
    d_eps0, d_eps_max, d_eps_min
        First, largest and smallest increment; defaults ``span / 20``, ``span / 40``
        and ``span * 1e-6`` with ``span`` the strain range of the sweep.
    d_eps_fold
        Increments at or below this size accept an energy jump as a branch switch;
        default ``span / 400``.
    jump_rtol
        Branch-switch threshold: ``|W - W_trapezoid| > jump_rtol * (|W| + |dW|)``.
    penalty
        Dimensionless contact penalty: ``kappa = penalty * E / h_c`` with ``h_c`` the
        median contact segment length.
    linear_solver
        Factorisation of the tangent: ``"auto"`` (qdldl's LDL^T when installed, else
        SuperLU), ``"qdldl"`` or ``"superlu"`` (:mod:`cellfea.linalg`).
    gap_max_factor
        Penetrations beyond ``gap_max_factor * h_c`` are not contact (the penalty tapers
        to zero, C1, from half of that). Real penetrations reach about ``0.25 h_c``
        (82 um at ``h_c`` = 0.34 mm, P1, in the compressed open state).
    """

    order: int = 2
    intorder: int | None = None
    rtol: float = 1e-6
    etol: float = 1e-7
    max_iter: int = 40
    d_eps0: float | None = None
    d_eps_max: float | None = None
    d_eps_min: float | None = None
    d_eps_fold: float | None = None
    jump_rtol: float = 2e-3
    penalty: float = 10.0
    gap_max_factor: float = 3.0
    linear_solver: str = "auto"

    def __post_init__(self) -> None:
        if self.linear_solver not in BACKENDS:
            raise ValueError(
                f"SolverOptions: linear_solver must be one of {BACKENDS}, "
                f"got {self.linear_solver!r}"
            )
        if self.order not in (1, 2):
            raise ValueError(f"SolverOptions: order must be 1 or 2, got {self.order!r}")
        if not self.rtol > 0:
            raise ValueError(f"SolverOptions: rtol must be > 0, got {self.rtol!r}")
        if not self.penalty > 0:
            raise ValueError(f"SolverOptions: penalty must be > 0, got {self.penalty!r}")
        if self.max_iter < 1:
            raise ValueError(f"SolverOptions: max_iter must be >= 1, got {self.max_iter!r}")


# --------------------------------------------------------------------------- kernels


def _displacement_gradient(w_e: NDArray, G: NDArray) -> NDArray:
    """``grad w = w_ia dN_a/dX_J``, shape ``(2, 2, n_elems, n_qp)`` (a batched matmul)."""
    n_loc, _, ne, nq = G.shape
    Ge = G.transpose(2, 0, 1, 3).reshape(ne, n_loc, 2 * nq)  # (e, a, J q)
    return (w_e.transpose(2, 0, 1) @ Ge).reshape(ne, 2, 2, nq).transpose(1, 2, 0, 3)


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
    F = Fbar[:, :, None, None] + _displacement_gradient(w_e, G)
    J = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    J_min = float(np.min(J)) if J.size else 1.0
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
    F = Fbar[:, :, None, None] + _displacement_gradient(w_e, G)
    J = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    J_min = float(np.min(J)) if J.size else 1.0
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


# --------------------------------------------------------------------------- problem


@dataclass(frozen=True)
class Evaluation:
    """Energy, reduced residual, tangent and homogenised stress at ``(q, eps)``."""

    Pi: float
    r: NDArray
    r_eps: NDArray
    dPi_dFbar: NDArray
    J_min: float
    penetration: float
    n_contacts: int
    # the tangent as (elastic part with the mesh's fixed pattern, contact rows, cols,
    # values): what the factoriser reads (cellfea.linalg.Factoriser)
    parts: tuple[sp.csc_matrix, NDArray, NDArray, NDArray]

    @cached_property
    def K(self) -> sp.csc_matrix:
        """The reduced tangent, elastic plus contact, assembled on first use."""
        return assemble_parts(self.parts)


class CellProblem:
    """The discretised periodic cell: energy, residual and tangent in the reduced unknowns.

    Parameters
    ----------
    mesh
        Periodic cell mesh.
    material
        Sheet material.
    options
        Solver settings (element order, quadrature, penalty).
    """

    def __init__(self, mesh: CellMesh, material: Material, options: SolverOptions) -> None:
        t0 = time.perf_counter()
        self.mesh = mesh
        self.material = material
        self.options = options
        self.sk_mesh = MeshTri(np.asarray(mesh.p, dtype=float), np.asarray(mesh.t, dtype=np.int64))
        elem = ElementTriP2() if options.order == 2 else ElementTriP1()
        intorder = options.intorder
        if intorder is None:
            intorder = max(1, 2 * (options.order - 1))
        self.intorder = intorder
        basis = Basis(self.sk_mesh, elem, intorder=intorder)
        self.X = np.asarray(basis.doflocs, dtype=float)
        self.edofs = np.asarray(basis.element_dofs, dtype=np.int64)
        self.G = np.stack([basis.basis[a][0].grad for a in range(self.edofs.shape[0])])
        self.dx = np.asarray(basis.dx, dtype=float)
        self.n_loc = self.edofs.shape[0]
        self.cell_area = mesh.cell_area
        self.pmap: PeriodicMap = build_periodic_map(self.X, mesh.lattice)
        self.n_dofs = self.pmap.n_dofs
        dmap = self.pmap.dof_map
        # element dof (i, a) -> reduced dof
        self.red_e = np.stack([dmap[2 * self.edofs + i] for i in range(2)])  # (2, n_loc, ne)
        self._setup_pattern()
        self.surfaces = prepare_contact(mesh, self.sk_mesh, options.order)
        if self.surfaces:
            seg_len = np.concatenate(
                [
                    np.linalg.norm(self.X[:, s.segments[1]] - self.X[:, s.segments[0]], axis=0)
                    for surf in self.surfaces
                    for s in surf.sides
                ]
            )
            self.h_c = float(np.median(seg_len))
        else:
            self.h_c = float(np.sqrt(np.median(self.dx.sum(axis=1))))
        self.kappa = options.penalty * material.E / self.h_c
        self.gap_max = options.gap_max_factor * self.h_c
        self.surfaces, self.n_excluded_slaves = exclude_reference_contacts(
            self.surfaces, self.X, self.gap_max
        )
        self.search = prepare_search(self.surfaces)
        self.f_ref = material.mu * np.sqrt(self.cell_area)
        self.factor = Factoriser(options.linear_solver)
        self.setup_s = time.perf_counter() - t0
        self.timing = {"assembly_s": 0.0, "contact_s": 0.0, "linear_solve_s": 0.0}

    def _setup_pattern(self) -> None:
        n = self.n_dofs
        re = self.red_e.reshape(2 * self.n_loc, -1)
        rows = np.broadcast_to(re[:, None, :], (re.shape[0], re.shape[0], re.shape[1]))
        cols = np.broadcast_to(re[None, :, :], rows.shape)
        mask = (rows >= 0) & (cols >= 0)
        # column-major keys: the tangent is assembled directly in CSC (SuperLU's format)
        keys = cols[mask].astype(np.int64) * n + rows[mask]
        uniq, inv = np.unique(keys, return_inverse=True)
        self._mask = mask
        self._inv = inv
        # the same sums as bincount(inv, Kf[mask]), in the same order, as one CSR matvec
        flat = np.nonzero(mask.reshape(-1))[0]
        self._scatter = sp.csr_matrix(
            (np.ones(flat.size), (inv, flat)), shape=(uniq.shape[0], mask.size)
        )
        self._scatter.sort_indices()
        c_u, r_u = uniq // n, uniq % n
        indptr = np.searchsorted(c_u, np.arange(n + 1))
        self._csc_indices = r_u.astype(np.int32)
        self._csc_indptr = indptr.astype(np.int32)
        self._nnz = uniq.shape[0]
        rv = self.red_e.reshape(-1)
        self._vmask = rv >= 0
        self._vidx = rv[self._vmask]

    # ---------------------------------------------------------------- helpers

    def Fbar(self, eps: float) -> NDArray:
        """``(1 + eps) I``."""
        return (1.0 + eps) * np.eye(2)

    def fluctuation(self, q: NDArray) -> NDArray:
        """Full fluctuation ``w``, shape ``(2, n_nodes)``."""
        return self.pmap.expand(q)

    def positions(self, q: NDArray, eps: float) -> NDArray:
        """Current node positions ``x = Fbar X + w``, shape ``(2, n_nodes)``."""
        return self.Fbar(eps) @ self.X + self.fluctuation(q)

    def _w_e(self, q: NDArray) -> NDArray:
        w = self.fluctuation(q)
        return w[:, self.edofs]

    def _vec(self, v_e: NDArray) -> NDArray:
        return np.bincount(self._vidx, weights=v_e.reshape(-1)[self._vmask], minlength=self.n_dofs)

    def _contact(self, q: NDArray, eps: float, derivatives: bool = True) -> ContactForces | None:
        if not self.surfaces:
            return None
        t0 = time.perf_counter()
        cf = contact_forces(
            self.surfaces,
            self.X,
            self.positions(q, eps),
            self.Fbar(eps),
            self.kappa,
            self.gap_max,
            search=self.search,
            derivatives=derivatives,
        )
        self.timing["contact_s"] += time.perf_counter() - t0
        return cf

    # ---------------------------------------------------------------- evaluation

    def energy(self, q: NDArray, eps: float) -> tuple[float, float]:
        """Total energy per unit thickness [J/m] and ``J_min``; ``inf`` if ``J <= 0``."""
        t0 = time.perf_counter()
        e, J_min = element_energy(self.G, self.dx, self._w_e(q), self.Fbar(eps), self.material)
        self.timing["assembly_s"] += time.perf_counter() - t0
        Pi = float(np.sum(e))
        if not np.isfinite(Pi):
            return np.inf, J_min
        cf = self._contact(q, eps, derivatives=False)
        if cf is not None:
            Pi += cf.energy
        return Pi, J_min

    def evaluate(self, q: NDArray, eps: float) -> Evaluation:
        """Energy, reduced residual, tangent, load vector and ``dPi/dFbar`` at ``(q, eps)``."""
        t0 = time.perf_counter()
        e, r_e, K_e, reps_e, int_P, J_min = element_residual_tangent(
            self.G, self.dx, self._w_e(q), self.Fbar(eps), self.material
        )
        n = self.n_dofs
        ne = K_e.shape[-1]
        Kf = K_e.reshape(2 * self.n_loc, 2 * self.n_loc, ne)
        data = self._scatter @ Kf.reshape(-1)
        K = sp.csc_matrix((data, self._csc_indices, self._csc_indptr), shape=(n, n))
        r = self._vec(r_e)
        r_eps = self._vec(reps_e)
        self.timing["assembly_s"] += time.perf_counter() - t0
        Pi = float(np.sum(e))
        dPi = int_P.copy()
        pen, n_c = 0.0, 0
        parts = (K, _NO_INDEX, _NO_INDEX, _NO_VALUE)
        cf = self._contact(q, eps)
        if cf is not None and cf.n_active:
            Pi += cf.energy
            dPi += cf.dPi_dFbar()
            pen, n_c = cf.max_penetration, cf.n_active
            dmap = self.pmap.dof_map
            red = np.stack([dmap[2 * cf.nodes + i] for i in range(2)])  # (2, 3, k)
            ok = red >= 0
            np.add.at(r, red[ok], cf.grad[ok])
            # d r / d eps = H . dx/deps with dx/deps = X_eff
            reps_c = np.einsum("iajbk,jbk->iak", cf.hess, cf.X_eff)
            np.add.at(r_eps, red[ok], reps_c[ok])
            rr = np.broadcast_to(red[:, :, None, None, :], cf.hess.shape)
            cc = np.broadcast_to(red[None, None, :, :, :], cf.hess.shape)
            m = (rr >= 0) & (cc >= 0)
            parts = (K, rr[m], cc[m], cf.hess[m])
        return Evaluation(
            Pi=Pi,
            r=r,
            r_eps=r_eps,
            dPi_dFbar=dPi,
            J_min=J_min,
            penetration=pen,
            n_contacts=n_c,
            parts=parts,
        )

    def minimize(self, q: NDArray, eps: float, max_iter: int | None = None) -> tuple[NDArray, Any]:
        """Relax the fluctuation at fixed ``eps`` from ``q`` (Newton, energy line search).

        Returns
        -------
        tuple
            ``(q, Evaluation)`` of the converged state.

        Raises
        ------
        CellSolveError
            Newton did not converge.
        """
        res = _newton(
            self, np.asarray(q, dtype=float), float(eps), max_iter or self.options.max_iter
        )
        if not res.converged:
            raise CellSolveError(
                f"CellProblem.minimize: eps = {eps:.6g}, residual |r|/f_ref = {res.residual:.3e}: "
                f"{res.message}"
            )
        return res.q, res.ev


# --------------------------------------------------------------------------- linear algebra


@dataclass
class _Factorisation:
    """:func:`_factor_pd` of one tangent."""

    lu: Factor  # the factor used: of K, or of the shifted K when K is indefinite
    n_neg: int  # negative pivots of the unshifted K
    tau: float  # the shift, 0 when K is positive definite
    lu_K: Factor | None  # the factor of the unshifted K when indefinite, else None


def _factor_pd(ev: Evaluation, factor: Factoriser) -> _Factorisation:
    """Factor ``K``; if indefinite, shift by ``tau diag|K|`` until positive definite.

    The factor of the unshifted, indefinite ``K`` is kept too: its negative-curvature
    direction (:meth:`Factor.negative_curvature_direction`) serves the saddle escape.
    """
    lu = factor(parts=ev.parts)
    n_neg = lu.n_neg
    if n_neg == 0:
        return _Factorisation(lu, 0, 0.0, None)
    d = np.abs(ev.K.diagonal())
    d = np.where(d > 0, d, np.max(d) if d.size and np.max(d) > 0 else 1.0)
    tau = 1e-4
    for _ in range(12):
        lu_s = factor(parts=ev.parts, diag_shift=tau * d)
        if lu_s.n_neg == 0:
            return _Factorisation(lu_s, n_neg, tau, lu)
        tau *= 10.0
    raise np.linalg.LinAlgError("tangent stays indefinite after shifting by 1e8 diag|K|")


# --------------------------------------------------------------------------- Newton


@dataclass
class _StepResult:
    q: NDArray
    ev: Evaluation
    iters: int
    n_ls: int
    n_neg_seen: int
    residual: float
    converged: bool
    message: str = ""
    lu: Any = None
    n_neg: int = 0
    lu_K: Any = None  # factor of the unshifted tangent when indefinite (for the saddle escape)


def _converged(q, ev, iters, n_ls, n_neg, residual, fac: _Factorisation) -> _StepResult:
    """A converged Newton result that hands on the factorisation at the solution."""
    return _StepResult(
        q, ev, iters, n_ls, n_neg, residual, True, lu=fac.lu, n_neg=fac.n_neg, lu_K=fac.lu_K
    )


def _line_search(problem: CellProblem, q, d, eps, Pi0, gd) -> tuple[float, int]:
    """Backtracking on the energy with ``J > 0``; returns (alpha, evaluations), alpha 0 = fail."""
    alpha = 1.0
    roundoff = 1e-11 * max(abs(Pi0), 1e-300)
    for k in range(1, 25):
        Pi, J_min = problem.energy(q + alpha * d, eps)
        if np.isfinite(Pi) and J_min > 0:
            if Pi <= Pi0 + 1e-4 * alpha * gd + roundoff:
                return alpha, k
            denom = 2.0 * (Pi - Pi0 - gd * alpha)
            a_new = -gd * alpha**2 / denom if denom > 0 else 0.5 * alpha
            alpha = float(np.clip(a_new, 0.1 * alpha, 0.5 * alpha))
        else:
            alpha *= 0.5
    return 0.0, 24


def _newton(
    problem: CellProblem, q: NDArray, eps: float, max_iter: int, Pi_abort: float | None = None
) -> _StepResult:
    """Minimise Pi(., eps) from ``q`` by modified Newton with an energy line search.

    ``Pi_abort``: give up as soon as an iterate's energy falls below it. The line search
    only ever lowers the energy, so the converged state would lie below it too; the path
    uses it to reject a snap on a too-large increment without converging it.

    Converged when ``|r| <= rtol mu sqrt(A)`` and the Newton decrement ``-r . dq`` (twice
    the remaining energy error) is below ``etol max(|Pi|, 1e-12 mu A)``; the decrement
    test keeps soft mechanisms (W many orders below mu) accurate.
    """
    opts = problem.options
    tol = opts.rtol * problem.f_ref
    e_floor = 1e-12 * problem.material.mu * problem.cell_area
    n_ls = 0
    n_neg_seen = 0
    decrements: list[float] = []
    small_steps = 0
    last_was_curvature = False
    fac_full: _Factorisation | None = None  # factor of the last full step's PD tangent
    try:
        ev = problem.evaluate(q, eps)
    except FloatingPointError as exc:
        return _StepResult(q, None, 0, 0, 0, np.inf, False, str(exc))  # type: ignore[arg-type]
    rn = float(np.linalg.norm(ev.r))
    for it in range(1, max_iter + 2):
        if not np.isfinite(rn):
            return _StepResult(q, ev, it, n_ls, n_neg_seen, rn, False, "non-finite residual")
        t0 = time.perf_counter()
        if rn <= tol and fac_full is not None:
            # after a full Newton step from a positive definite tangent, test convergence
            # with that factor before refactoring: the states differ by the last (tiny)
            # update, and a converged step saves one factorisation
            gd = -float(ev.r @ fac_full.lu.solve(ev.r))
            problem.timing["linear_solve_s"] += time.perf_counter() - t0
            if abs(gd) <= opts.etol * max(abs(ev.Pi), e_floor):
                return _converged(q, ev, it - 1, n_ls, n_neg_seen, rn / problem.f_ref, fac_full)
            t0 = time.perf_counter()
        fac_full = None
        try:
            fac = _factor_pd(ev, problem.factor)
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            return _StepResult(q, ev, it, n_ls, n_neg_seen, rn / problem.f_ref, False, str(exc))
        lu, n_neg, tau = fac.lu, fac.n_neg, fac.tau
        d = -lu.solve(ev.r)
        problem.timing["linear_solve_s"] += time.perf_counter() - t0
        gd = float(ev.r @ d)
        decrements.append(abs(gd))
        # the decrement stops falling at the round-off floor of an ill-conditioned tangent
        stalled = len(decrements) > 3 and min(decrements[-3:]) >= 0.5 * decrements[-4]
        if rn <= tol and (abs(gd) <= opts.etol * max(abs(ev.Pi), e_floor) or stalled):
            return _converged(q, ev, it - 1, n_ls, n_neg_seen, rn / problem.f_ref, fac)
        if it > max_iter:
            break
        n_neg_seen = max(n_neg_seen, n_neg)
        if n_neg > 0 and not last_was_curvature:
            # indefinite tangent: the shifted Newton step crawls along the unstable mode,
            # so first move along negative curvature as far as the energy keeps falling
            q_nc = _curvature_step(problem, q, ev, eps, fac.lu_K)
            if q_nc is not None:
                q = q_nc
                ev = problem.evaluate(q, eps)
                rn = float(np.linalg.norm(ev.r))
                logger.debug(
                    "newton eps=%.6g iter %d negative-curvature step, |r|=%.3e", eps, it, rn
                )
                last_was_curvature = True
                continue
        last_was_curvature = False
        if not gd < 0:
            d, gd = -ev.r, -float(ev.r @ ev.r)
        alpha, k = _line_search(problem, q, d, eps, ev.Pi, gd)
        n_ls += k
        small_steps = small_steps + 1 if 0.0 < alpha < 1e-3 else 0
        if small_steps >= 4:
            return _StepResult(
                q,
                ev,
                it,
                n_ls,
                n_neg_seen,
                rn / problem.f_ref,
                False,
                "line search stagnates (4 steps with alpha < 1e-3)",
            )
        if alpha == 0.0:
            if rn <= tol:  # the energy cannot resolve the remaining decrease: round-off floor
                return _converged(q, ev, it, n_ls, n_neg_seen, rn / problem.f_ref, fac)
            return _StepResult(
                q, ev, it, n_ls, n_neg_seen, rn / problem.f_ref, False, "line search failed"
            )
        du = alpha * d
        q = q + du
        fac_full = fac if (alpha == 1.0 and n_neg == 0) else None
        ev = problem.evaluate(q, eps)
        rn_new = float(np.linalg.norm(ev.r))
        if Pi_abort is not None and ev.Pi < Pi_abort:
            msg = "energy jump (the iterate fell below the branch's extrapolation), localising"
            return _StepResult(q, ev, it, n_ls, n_neg_seen, rn_new / problem.f_ref, False, msg)
        logger.debug(
            "newton eps=%.6g iter %d |r|=%.3e |r|/f_ref=%.3e |du|=%.3e "
            "decrement=%.3e alpha=%.3g neg=%d tau=%.1e contacts=%d",
            eps,
            it,
            rn_new,
            rn_new / problem.f_ref,
            float(np.linalg.norm(du)),
            -gd,
            alpha,
            n_neg,
            tau,
            ev.n_contacts,
        )
        rn = rn_new
    return _StepResult(
        q,
        ev,
        max_iter,
        n_ls,
        n_neg_seen,
        rn / problem.f_ref,
        False,
        f"no convergence in {max_iter} iterations",
    )


# --------------------------------------------------------------------------- path


@dataclass
class _Records:
    eps: list = field(default_factory=list)
    W: list = field(default_factory=list)
    P: list = field(default_factory=list)
    branch: list = field(default_factory=list)
    iters: list = field(default_factory=list)
    residual: list = field(default_factory=list)
    cutbacks: list = field(default_factory=list)
    line_search: list = field(default_factory=list)
    penetration: list = field(default_factory=list)
    n_neg: list = field(default_factory=list)
    switch: list = field(default_factory=list)
    mismatch: list = field(default_factory=list)

    def add(self, problem, eps, ev, branch, iters, res, cut, nls, n_neg, switch, mismatch):
        A = problem.cell_area
        self.eps.append(eps)
        self.W.append(ev.Pi / A)
        self.P.append(ev.dPi_dFbar / A)
        self.branch.append(branch)
        self.iters.append(iters)
        self.residual.append(res)
        self.cutbacks.append(cut)
        self.line_search.append(nls)
        self.penetration.append(ev.penetration)
        self.n_neg.append(n_neg)
        self.switch.append(switch)
        self.mismatch.append(mismatch)


def _negative_curvature_direction(K: sp.csc_matrix, lu: Factor | None = None) -> NDArray | None:
    """A direction ``x`` with ``x^T K x < 0`` from the factorisation ``lu`` of ``K``.

    ``None`` if ``K`` is positive definite or the factorisation pivoted off the diagonal;
    ``lu`` defaults to a fresh SuperLU factorisation of ``K``.
    """
    if lu is None:
        lu = Factoriser("superlu")(K)
    return lu.negative_curvature_direction(K)


def _curvature_step(problem: CellProblem, q: NDArray, ev: Evaluation, eps: float, lu_K: Any = None):
    """Expanding search along a downhill negative-curvature direction; None if no descent."""
    x = _negative_curvature_direction(ev.K, lu_K)
    if x is None:
        return None
    if float(ev.r @ x) > 0:
        x = -x
    x = x / np.max(np.abs(x)) * _CURVATURE_STEP * np.sqrt(problem.cell_area)
    best, Pi_best = 0.0, ev.Pi
    a = 1.0
    for _ in range(16):
        Pi, J_min = problem.energy(q + a * x, eps)
        if not (np.isfinite(Pi) and J_min > 0 and Pi < Pi_best):
            break
        best, Pi_best = a, Pi
        a *= 2.0
    return q + best * x if best > 0 else None


def _escape_saddle(problem: CellProblem, res: _StepResult, eps: float) -> NDArray | None:
    """Step off an unstable equilibrium along negative curvature, downhill in energy."""
    x = _negative_curvature_direction(res.ev.K, res.lu_K)
    if x is None:
        return None
    # scale: largest nodal move 1e-3 of the cell size, then halve until the energy drops
    x = x / np.max(np.abs(x)) * 1e-3 * np.sqrt(problem.cell_area)
    Pi0 = res.ev.Pi
    for _ in range(12):
        for sgn in (1.0, -1.0):
            Pi, J_min = problem.energy(res.q + sgn * x, eps)
            if np.isfinite(Pi) and J_min > 0 and Pi < Pi0:
                return res.q + sgn * x
        x = 0.5 * x
    return None


def _scaled_predictor(problem: CellProblem, q: NDArray, q_pred: NDArray, eps: float) -> NDArray:
    """The admissible point of lowest energy among ``q + a (q_pred - q)``, a = 1, 1/2, .., 0.

    Near a mechanism the tangent is almost singular and the full predictor can overshoot
    far; a trial that inverts an element (``J <= 0``) is never taken. The search stops
    when the full step is admissible and lower than the half step: where the energy is
    convex along the ray that makes the full step the lowest of all five, and it saves
    three energy evaluations on most steps.
    """
    dq = q_pred - q
    best, Pi_best = q, np.inf
    for a in (1.0, 0.5, 0.25, 0.125, 0.0):
        Pi, J_min = problem.energy(q + a * dq, eps)
        if np.isfinite(Pi) and J_min > 0 and Pi < Pi_best:
            best, Pi_best = q + a * dq, Pi
        elif a == 0.5 and Pi_best < np.inf:
            return best  # the full step is admissible and lower than the half step
    return best


def _predict(q: NDArray, ev: Evaluation, lu: Any, d_eps: float) -> NDArray:
    """Tangent predictor: the increment of Fbar enters ``K dq = -dr/deps d_eps``.

    ``lu`` factors the converged tangent (shifted to positive definite if it was not).
    """
    return q - lu.solve(ev.r_eps * d_eps)


def _sweep(
    problem: CellProblem,
    q: NDArray,
    ev: Evaluation,
    lu: Any,
    eps0: float,
    eps1: float,
    branch: int,
    rec: _Records,
    sizes: dict[str, float],
    stop: Callable[[float, float], bool] | None = None,
) -> tuple[NDArray, Evaluation, Any]:
    direction = 1.0 if eps1 > eps0 else -1.0
    eps = eps0
    d = sizes["d_eps0"]
    step = 0
    A = problem.cell_area
    while direction * (eps1 - eps) > 1e-12 * max(1.0, abs(eps1)):
        d = min(d, abs(eps1 - eps))
        cut = 0
        while True:
            eps_t = eps + direction * d
            res = None
            try:
                q_pred = _scaled_predictor(problem, q, _predict(q, ev, lu, eps_t - eps), eps_t)
                # a snap to another branch needs more iterations than a step along one
                n_it = problem.options.max_iter
                Pi_abort = None
                if d <= sizes["d_eps_fold"]:
                    n_it *= 4
                else:
                    # a snap on this increment is rejected (localised) anyway: stop Newton
                    # once it is clear, far below the first-order extrapolation
                    W0 = ev.Pi / A
                    dW = np.trace(ev.dPi_dFbar) / A * (eps_t - eps)
                    Pi_abort = A * (W0 + dW - _SNAP_DROP * (abs(W0) + abs(dW)))
                res = _newton(problem, q_pred, eps_t, n_it, Pi_abort)
            except (np.linalg.LinAlgError, RuntimeError, FloatingPointError) as exc:
                res = _StepResult(q, ev, 0, 0, 0, np.inf, False, str(exc))
            if res.converged and res.n_neg > 0:
                # an unstable equilibrium (saddle past a fold): leave it downhill
                for _ in range(3):
                    q_esc = _escape_saddle(problem, res, eps_t)
                    if q_esc is None:
                        break
                    res2 = _newton(problem, q_esc, eps_t, 4 * problem.options.max_iter)
                    if not (res2.converged and res2.ev.Pi < res.ev.Pi):
                        break
                    logger.info(
                        "left an unstable state at eps %.6g (%d neg pivots): W %.6g -> %.6g Pa",
                        eps_t,
                        res.n_neg,
                        res.ev.Pi / A,
                        res2.ev.Pi / A,
                    )
                    res = res2
                    if res.n_neg == 0:
                        break
            mismatch = 0.0
            if res.converged:
                W0, W1 = ev.Pi / A, res.ev.Pi / A
                tr0, tr1 = np.trace(ev.dPi_dFbar) / A, np.trace(res.ev.dPi_dFbar) / A
                W_trap = W0 + 0.5 * (tr0 + tr1) * (eps_t - eps)
                mismatch = abs(W1 - W_trap) / (abs(W1) + abs(W1 - W0) + 1e-30)
                if mismatch > problem.options.jump_rtol and d > sizes["d_eps_fold"]:
                    res.converged = False
                    res.message = f"energy jump (mismatch {mismatch:.2e}), localising"
            if res.converged:
                break
            cut += 1
            d *= 0.5
            logger.info(
                "cut-back: step %d eps %.6g -> %.6g failed (%s); new increment %.3g",
                step + 1,
                eps,
                eps_t,
                res.message,
                d,
            )
            if d < sizes["d_eps_min"]:
                err = CellSolveError(
                    f"solve_cell: increment below d_eps_min = {sizes['d_eps_min']:.3g} at step "
                    f"{step + 1} (branch {branch}), eps = {eps:.6g} -> {eps_t:.6g}, "
                    f"residual |r|/f_ref = {res.residual:.3e}: {res.message}"
                )
                err.state = (q.copy(), eps)
                raise err
        step += 1
        eps = eps_t
        q = res.q
        switch = mismatch > problem.options.jump_rtol
        n_neg = res.n_neg
        ev = res.ev
        lu = res.lu
        rec.add(
            problem,
            eps,
            ev,
            branch,
            res.iters,
            res.residual,
            cut,
            res.n_ls,
            n_neg,
            switch,
            mismatch,
        )
        logger.info(
            "step %d branch %d eps %.6g W %.6g Pa iters %d |r|/f_ref %.2e pen %.2e%s%s",
            step,
            branch,
            eps,
            ev.Pi / A,
            res.iters,
            res.residual,
            ev.penetration,
            " BRANCH SWITCH" if switch else "",
            f" unstable ({n_neg} neg pivots)" if n_neg else "",
        )
        if stop is not None and stop(eps, ev.Pi / A):
            logger.info(
                "step %d eps %.6g: past the crossing with the forward branch, stop", step, eps
            )
            break
        if cut == 0 and res.iters <= 5:
            d = min(1.5 * d, sizes["d_eps_max"])
        elif res.iters > 12:
            d = max(0.7 * d, sizes["d_eps_min"])
    return q, ev, lu


def _past_crossing(rec: _Records, n_past: int = 2) -> Callable[[float, float], bool] | None:
    """A stop test for the backward sweep: ``n_past`` points beyond its crossing.

    The forward sweep up to its first branch switch is the closed branch ``W_c``. Once the
    backward (open) branch has been below ``W_c`` and then lies above it for ``n_past``
    consecutive points, the rest of it is above the lower envelope: no feature reads it.
    ``None`` (never stop) when the forward sweep did not switch.
    """
    sw = np.flatnonzero(rec.switch)
    if not sw.size or sw[0] < 2:
        return None
    e_c = np.asarray(rec.eps[: sw[0]])
    W_c = np.asarray(rec.W[: sw[0]])
    seen = {"below": False, "above": 0}

    def stop(eps: float, W: float) -> bool:
        if not e_c[0] <= eps <= e_c[-1]:
            return False
        Wc = float(np.interp(eps, e_c, W_c))
        tol = 1e-3 * max(abs(Wc), 1e-300)
        if W < Wc - tol:
            seen["below"], seen["above"] = True, 0
        elif W > Wc + tol and seen["below"]:
            seen["above"] += 1
        return seen["above"] >= n_past

    return stop


def solve_cell(
    mesh: CellMesh,
    material: Material,
    eps_max: float,
    *,
    options: SolverOptions | None = None,
    backward: bool = False,
    eps_min_backward: float = 0.0,
    stop_past_crossing: bool = True,
    geometry: dict[str, Any] | None = None,
) -> EnergyCurve:
    """Energy density ``W(eps_vol)`` of a periodic cell along ``Fbar = (1 + eps_vol) I``.

    Parameters
    ----------
    mesh
        Periodic cell mesh (linear triangles; P2 nodes are added here).
    material
        Sheet material.
    eps_max
        Largest volumetric strain of the forward sweep, ``eps_max > 0``.
    options
        Solver settings, :class:`SolverOptions`.
    backward
        Also sweep back from ``eps_max`` to ``eps_min_backward`` from the end state
        (branch 1), to find the other branch and the hysteresis.
    eps_min_backward
        End of the backward sweep, ``-1 < eps_min_backward < eps_max``.
    stop_past_crossing
        End the backward sweep earlier, two points after it crossed the forward (closed)
        branch: below that crossing the open branch lies above the lower envelope, so no
        feature or fit reads it (it halves the backward sweep of the default cell).
        ``False`` sweeps on to ``eps_min_backward`` (the whole hysteresis loop).
    geometry
        JSON-serialisable description of the cell for the curve's record (default
        ``mesh.meta.get("geometry", {})``).

    Returns
    -------
    EnergyCurve
        One point at ``eps = 0`` and one per converged increment.

    Raises
    ------
    ValueError
        Bad input (``eps_max <= 0``, bad options).
    CellSolveError
        An increment failed even at the smallest step; the message names step, eps and
        the residual.
    """
    if not (np.isfinite(eps_max) and eps_max > 0):
        raise ValueError(f"solve_cell: eps_max must be a finite value > 0, got {eps_max!r}")
    if backward and not (-1.0 < eps_min_backward < eps_max):
        raise ValueError(
            f"solve_cell: eps_min_backward must lie in (-1, eps_max = {eps_max}), "
            f"got {eps_min_backward!r}"
        )
    opts = options or SolverOptions()
    t0 = time.perf_counter()
    problem = CellProblem(mesh, material, opts)
    logger.info(
        "solve_cell: %d elements (P%d), %d unknowns, %d contact pairs, eps_max %.4g, %s",
        mesh.t.shape[1],
        opts.order,
        problem.n_dofs,
        len(problem.surfaces),
        eps_max,
        material.name,
    )
    q = np.zeros(problem.n_dofs)
    ev = problem.evaluate(q, 0.0)
    rec = _Records()
    rec.add(
        problem, 0.0, ev, 0, 0, float(np.linalg.norm(ev.r)) / problem.f_ref, 0, 0, 0, False, 0.0
    )
    sizes = _step_sizes(opts, eps_max)
    failure: CellSolveError | None = None
    try:
        lu = _factor_pd(ev, problem.factor).lu
        q, ev, lu = _sweep(problem, q, ev, lu, 0.0, eps_max, 0, rec, sizes)
        if backward:
            _sweep(
                problem,
                q,
                ev,
                lu,
                eps_max,
                eps_min_backward,
                1,
                rec,
                _step_sizes(opts, eps_max - eps_min_backward),
                _past_crossing(rec) if stop_past_crossing else None,
            )
    except CellSolveError as exc:
        failure = exc
    wall = time.perf_counter() - t0
    settings = {
        "n_elems": int(mesh.t.shape[1]),
        "n_nodes": int(problem.X.shape[1]),
        "n_dofs": int(problem.n_dofs),
        "order": opts.order,
        "intorder": problem.intorder,
        "rtol": opts.rtol,
        "penalty": opts.penalty,
        "kappa": problem.kappa,
        "eps_max": eps_max,
        "backward": backward,
        "eps_min_backward": eps_min_backward if backward else None,
        "stop_past_crossing": stop_past_crossing if backward else None,
        "step_sizes": sizes,
        "mesh_meta": {k: v for k, v in mesh.meta.items() if _jsonable(v)},
        "wall_s": wall,
        "timing": {"setup_s": problem.setup_s, **problem.timing},
        "input_hash": hash_inputs(
            {
                "p": np.asarray(mesh.p).round(15).tolist(),
                "t": np.asarray(mesh.t).tolist(),
                "material": material.to_dict(),
                "eps_max": eps_max,
                "options": opts.__dict__,
            }
        ),
    }
    n_switch = int(np.sum(rec.switch))
    logger.info(
        "solve_cell: %d points, %d branch switch(es), %.2f s (assembly %.2f, contact %.2f, "
        "linear %.2f)",
        len(rec.eps),
        n_switch,
        wall,
        problem.timing["assembly_s"],
        problem.timing["contact_s"],
        problem.timing["linear_solve_s"],
    )
    geo = geometry if geometry is not None else mesh.meta.get("geometry", {})
    if failure is not None:
        settings["failure"] = str(failure)
    curve = EnergyCurve(
        eps_vol=np.array(rec.eps),
        W=np.array(rec.W),
        P=np.array(rec.P).reshape(-1, 2, 2),
        branch=np.array(rec.branch, dtype=np.int64),
        newton_iters=np.array(rec.iters, dtype=np.int64),
        residual=np.array(rec.residual),
        cutbacks=np.array(rec.cutbacks, dtype=np.int64),
        line_search_evals=np.array(rec.line_search, dtype=np.int64),
        penetration=np.array(rec.penetration),
        neg_pivots=np.array(rec.n_neg, dtype=np.int64),
        branch_switch=np.array(rec.switch, dtype=bool),
        material=material,
        geometry=dict(geo) if isinstance(geo, dict) else {"repr": repr(geo)},
        provenance=Provenance(settings=settings),
    )
    if failure is not None:
        failure.curve = curve
        raise failure
    return curve


def _step_sizes(opts: SolverOptions, span: float) -> dict[str, float]:
    """Increment sizes of one sweep over ``span`` (option values win over the defaults)."""
    sizes = {
        "d_eps0": opts.d_eps0 or span / 20.0,
        "d_eps_max": opts.d_eps_max or span / 40.0,
        "d_eps_min": opts.d_eps_min or span * 1e-6,
        "d_eps_fold": opts.d_eps_fold or span / 400.0,
    }
    sizes["d_eps0"] = min(sizes["d_eps0"], sizes["d_eps_max"])
    return sizes


def _jsonable(v: Any) -> bool:
    return isinstance(v, (str, int, float, bool, type(None), list, tuple, dict))
