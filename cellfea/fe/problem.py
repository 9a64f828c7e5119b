r"""The discretised periodic cell: energy, reduced residual and tangent with contact.

The cell carries the displacement :math:`\mathbf u = (\bar{\mathbf F} - \mathbf I)\mathbf X
+ \mathbf w` with the periodic fluctuation ``w`` (see :mod:`core.periodic`), discretised
with Lagrange triangles of order 1 or 2 (scikit-fem bases; the element kernels of
:mod:`cellfea.fe.kernels` are scattered with a fixed sparsity pattern). The total energy per
unit thickness is

.. math:: \Pi(\mathbf w, \varepsilon) = \int_{\Omega_0} \psi(\bar{\mathbf F}(\varepsilon)
          + \nabla_0 \mathbf w)\, dA + \Pi_c

with the penalty contact :math:`\Pi_c` of :mod:`cellfea.fe.contact` (across periodic images
too). :class:`CellProblem` evaluates it, its gradient ``r`` and tangent ``K`` in the
reduced unknowns ``q``, the load vector :math:`\partial_\varepsilon \mathbf r` and
:math:`\partial\Pi/\partial\bar{\mathbf F}` (:class:`Evaluation`).

With an elastoplastic material (:class:`cellfea.materials.plasticity.J2Material`) the problem holds
the **committed** history of the last accepted state (:attr:`CellProblem.history`); every
evaluation starts from it, and only the path (:mod:`cellfea.solver.path`) replaces it, with
:meth:`CellProblem.set_history`, at an accepted step. ``Pi`` is then the work done since the
virgin state, ``int (psi + Phi(alpha_n+1)) dA`` plus contact, which differs from the step's
incremental potential by the constant ``int Phi(alpha_n) dA`` (``docs/plasticity.md``).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from skfem import Basis, ElementTriP1, ElementTriP2, MeshTri

from cellfea.fe.contact import (
    ContactForces,
    contact_forces,
    exclude_reference_contacts,
    prepare_contact,
    prepare_search,
)
from cellfea.fe.contact_search import active_pairs
from cellfea.fe.kernels import (
    element_energy,
    element_residual_tangent,
    green_lagrange,
    plastic_element_energy,
    plastic_element_residual_tangent,
    proximal_terms,
    viscous_energy,
    viscous_residual_tangent,
)
from cellfea.fe.options import SolverOptions
from cellfea.geom.cellmesh import CellMesh
from cellfea.materials.material import Material
from cellfea.materials.plasticity import J2Material, PlasticHistory
from core.ldl import SUPERLU_SYMMETRIC_NARROW, KeptPatternLDL, assemble_parts
from core.periodic import PeriodicMap, PinnedMap, build_periodic_map, rotation_pin

__all__ = ["CellProblem", "Evaluation"]

_NO_INDEX = np.zeros(0, dtype=np.int64)
_NO_VALUE = np.zeros(0)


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
    # values): what the factoriser reads (core.ldl.KeptPatternLDL)
    parts: tuple[sp.csc_matrix, NDArray, NDArray, NDArray]
    # elastoplastic problems only (None for an elastic one): stored energy (psi and
    # contact) and dissipation since the virgin state [J/m], and the trial history of
    # this state (committed by the path only if the step is accepted)
    stored: float | None = None
    dissipated: float | None = None
    history: PlasticHistory | None = None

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
        Sheet material: :class:`cellfea.materials.material.Material` (elastic) or
        :class:`cellfea.materials.plasticity.J2Material` (elastoplastic, with history).
    options
        Solver settings (element order, quadrature, penalty).
    hold_rotation
        Also hold the ``y`` fluctuation of the node farthest along ``x`` from the pinned
        one: a patch free along both directions (:func:`cellfea.sheet.sheet.tile_cell`) has no
        periodic constraint against its rigid rotation.

    Attributes
    ----------
    history
        The committed :class:`cellfea.materials.plasticity.PlasticHistory` (``None`` for an elastic
        material); virgin at construction.
    """

    def __init__(
        self, mesh: CellMesh, material: Material | J2Material, options: SolverOptions,
        hold_rotation: bool = False,
    ) -> None:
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
        self.pmap: PeriodicMap = build_periodic_map(self.X, mesh.lattice, free=hold_rotation)
        if hold_rotation:  # a free patch: hold one more dof against the rigid rotation
            self.pmap = PinnedMap(self.pmap, [rotation_pin(self.X, self.pmap.pinned)])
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
        self._last_search: tuple[NDArray, NDArray, Any] | None = None
        self.f_ref = material.mu * np.sqrt(self.cell_area)
        self.factor = KeptPatternLDL(options.linear_solver, SUPERLU_SYMMETRIC_NARROW)
        self.history: PlasticHistory | None = None
        self._Phi_n = _NO_VALUE
        if isinstance(material, J2Material):
            self.set_history(PlasticHistory.initial(self.dx.shape))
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
        # the same matvec reading the element tangent in its element-major memory order
        # (e, a, i, k, b) as the kernels build it: the column of each entry is moved, the
        # entries (and so the order of every sum) are kept, and no transposed copy is made
        nl = self.n_loc
        ne = re.shape[1]
        i, a, k, b, e = np.unravel_index(self._scatter.indices, (2, nl, 2, nl, ne))
        emajor = np.ravel_multi_index((e, a, i, k, b), (ne, nl, 2, 2, nl))
        self._scatter_emajor = sp.csr_matrix(
            (self._scatter.data, emajor, self._scatter.indptr), shape=self._scatter.shape
        )
        c_u, r_u = uniq // n, uniq % n
        indptr = np.searchsorted(c_u, np.arange(n + 1))
        self._csc_indices = r_u.astype(np.int32)
        self._csc_indptr = indptr.astype(np.int32)
        self._nnz = uniq.shape[0]
        rv = self.red_e.reshape(-1)
        self._vmask = rv >= 0
        self._vidx = rv[self._vmask]

    # ---------------------------------------------------------------- history

    @property
    def plastic(self) -> bool:
        """The material carries history (elastoplastic)."""
        return self.history is not None

    def set_history(self, history: PlasticHistory | None) -> None:
        """Make ``history`` the committed one (the path calls it; no-op when elastic).

        Every later evaluation starts from it; an evaluation never changes it, so a
        rejected trial leaves no trace.
        """
        if not isinstance(self.material, J2Material) or history is self.history:
            return
        if history is None or history.alpha.shape != self.dx.shape:
            raise ValueError(
                f"CellProblem.set_history: history must be a PlasticHistory with alpha of "
                f"shape {self.dx.shape}, got {None if history is None else history.alpha.shape}"
            )
        self.history = history
        self._Phi_n = self.material.hardening.plastic_work(history.alpha)

    # ---------------------------------------------------------------- viscosity

    # the incremental Kelvin-Voigt dissipation c int |E - E_n|^2 (c = eta / dt), or None
    viscous: tuple[float, NDArray] | None = None
    # the proximal term c int |grad (w - w_n)|^2 of a relaxation step, or None
    proximal: tuple[float, NDArray] | None = None

    def set_proximal(self, c: float, q_n: NDArray | None = None) -> None:
        """Add ``c int |grad (w - w_n)|^2 dA`` (:func:`cellfea.fe.kernels.proximal_terms`).

        ``c`` [Pa] ``>= 0``; ``0`` removes it. A relaxation path's step, not a physical
        motion (:func:`cellfea.sheet.overdamped.relax_overdamped`).
        """
        if not (np.isfinite(c) and c >= 0.0):
            raise ValueError(f"CellProblem.set_proximal: c must be >= 0 [Pa], got {c!r}")
        if c == 0.0:
            self.proximal = None
            return
        q_n = np.zeros(self.n_dofs) if q_n is None else np.asarray(q_n, dtype=float)
        self.proximal = (float(c), self.element_values(q_n))

    def set_viscous(self, c: float, q_n: NDArray | None = None, eps_n: float = 0.0) -> None:
        """Add the step's viscous dissipation ``c int |E - E_n|^2 dA`` to every evaluation.

        ``c = eta / dt`` [Pa] (:mod:`cellfea.post.viscous`); ``E_n`` is the Green-Lagrange strain
        of the last accepted state ``(q_n, eps_n)``. ``c = 0`` removes the term (the
        static problem). Elastic materials only.
        """
        if not (np.isfinite(c) and c >= 0.0):
            raise ValueError(f"CellProblem.set_viscous: c = eta / dt must be >= 0 [Pa], got {c!r}")
        if c == 0.0:
            self.viscous = None
            return
        if self.history is not None:
            raise ValueError("CellProblem.set_viscous: the Kelvin-Voigt term is for elastic "
                             "materials (an elastoplastic cell dissipates through its history)")
        q_n = np.zeros(self.n_dofs) if q_n is None else np.asarray(q_n, dtype=float)
        E_n = green_lagrange(self.G, self.element_values(q_n), self.Fbar(eps_n))
        self.viscous = (float(c), E_n)

    # ---------------------------------------------------------------- helpers

    # ---- general macroscopic deformation (cellfea.post.homogenise): Fbar = (1 + eps) I + offset
    Fbar_offset: NDArray = np.zeros((2, 2))

    def Fbar(self, eps: float) -> NDArray:
        """``(1 + eps) I + Fbar_offset`` (the offset is zero unless :meth:`with_offset`)."""
        return (1.0 + eps) * np.eye(2) + self.Fbar_offset

    def with_offset(self, H: NDArray) -> CellProblem:
        """A shallow copy with ``Fbar = (1 + eps) I + H`` (e.g. an isochoric shear ``gamma S``).

        The copy shares the mesh, bases, contact search and factoriser; ``eps`` still
        moves ``Fbar`` along ``I`` (so ``r_eps`` keeps its meaning).
        """
        H = np.asarray(H, dtype=float)
        if H.shape != (2, 2) or not np.all(np.isfinite(H)):
            raise ValueError(f"CellProblem.with_offset: H must be a finite 2 x 2 matrix, got {H!r}")
        other = copy.copy(self)
        other.Fbar_offset = H.copy()
        return other
    # ---- end general macroscopic deformation

    def reduced(self, w: NDArray) -> NDArray:
        """The reduced ``q`` of a full fluctuation ``w`` (``PeriodicMap.reduce``)."""
        return self.pmap.reduce(w)

    def fluctuation(self, q: NDArray) -> NDArray:
        """Full fluctuation ``w``, shape ``(2, n_nodes)``."""
        return self.pmap.expand(q)

    def positions(self, q: NDArray, eps: float) -> NDArray:
        """Current node positions ``x = Fbar X + w``, shape ``(2, n_nodes)``."""
        return self.Fbar(eps) @ self.X + self.fluctuation(q)

    def element_values(self, q: NDArray) -> NDArray:
        """The fluctuation at each element's dofs, ``(2, n_loc, n_elems)`` [m]."""
        return self.fluctuation(q)[:, self.edofs]

    def _vec(self, v_e: NDArray) -> NDArray:
        return np.bincount(self._vidx, weights=v_e.reshape(-1)[self._vmask], minlength=self.n_dofs)

    def _contact(self, q: NDArray, eps: float, derivatives: bool = True) -> ContactForces | None:
        if not self.surfaces:
            return None
        t0 = time.perf_counter()
        x, Fbar = self.positions(q, eps), self.Fbar(eps)
        # the search of the last configuration is kept: a Newton step evaluates the state
        # its line search has just tried (and the path the predictor it chose)
        last = self._last_search
        if last is not None and np.array_equal(last[1], Fbar) and np.array_equal(last[0], q):
            pairs = last[2]
        else:
            pairs = active_pairs(self.search, x, Fbar, self.gap_max)
            self._last_search = (q.copy(), Fbar, pairs)
        cf = contact_forces(
            self.surfaces,
            self.X,
            x,
            Fbar,
            self.kappa,
            self.gap_max,
            search=self.search,
            derivatives=derivatives,
            pairs=pairs,
        )
        self.timing["contact_s"] += time.perf_counter() - t0
        return cf

    # ---------------------------------------------------------------- evaluation

    def energy(self, q: NDArray, eps: float) -> tuple[float, float]:
        """Total energy per unit thickness [J/m] and ``J_min``; ``inf`` if ``J <= 0``."""
        t0 = time.perf_counter()
        w_e, Fbar = self.element_values(q), self.Fbar(eps)
        if self.history is None:
            e, J_min = element_energy(self.G, self.dx, w_e, Fbar, self.material)
        else:
            e, J_min = plastic_element_energy(
                self.G, self.dx, w_e, Fbar, self.material, self.history, self._Phi_n,
            )  # fmt: skip
        if self.viscous is not None and np.all(np.isfinite(e)):
            c, E_n = self.viscous
            e = e + viscous_energy(self.G, self.dx, w_e, Fbar, E_n, c)
        if self.proximal is not None and np.all(np.isfinite(e)):
            c, w_n = self.proximal
            e = e + proximal_terms(self.G, self.dx, w_e - w_n, c, tangent=False)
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
        resp = None
        w_e, Fbar = self.element_values(q), self.Fbar(eps)
        if self.history is None:
            e, r_e, K_e, reps_e, int_P, J_min = element_residual_tangent(
                self.G, self.dx, w_e, Fbar, self.material
            )
        else:
            e, r_e, K_e, reps_e, int_P, J_min, resp = plastic_element_residual_tangent(
                self.G, self.dx, w_e, Fbar, self.material, self.history, self._Phi_n,
            )  # fmt: skip
        if self.viscous is not None:
            c, E_n = self.viscous
            v = viscous_residual_tangent(self.G, self.dx, w_e, Fbar, E_n, c)
            e, r_e, K_e, reps_e, int_P = (a + b for a, b in zip((e, r_e, K_e, reps_e, int_P), v,
                                                                  strict=True))
        if self.proximal is not None:
            c, w_n = self.proximal
            v = proximal_terms(self.G, self.dx, w_e - w_n, c)
            e, r_e, K_e = e + v[0], r_e + v[1], K_e + v[2]
        n = self.n_dofs
        K_emajor = K_e.transpose(4, 1, 0, 2, 3)  # (e, a, i, k, b): the kernels' memory order
        if K_emajor.flags.c_contiguous:
            data = self._scatter_emajor @ K_emajor.reshape(-1)
        else:
            data = self._scatter @ K_e.reshape(-1)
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
        plastic = {}
        if resp is not None:
            D = float(np.sum((self._Phi_n + resp.dissipation) * self.dx))
            plastic = {"stored": Pi - D, "dissipated": D, "history": resp.history}
        return Evaluation(
            Pi=Pi,
            r=r,
            r_eps=r_eps,
            dPi_dFbar=dPi,
            J_min=J_min,
            penetration=pen,
            n_contacts=n_c,
            parts=parts,
            **plastic,
        )
