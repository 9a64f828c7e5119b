r"""Time stepping of Eq. 5: variational updates minimised by Newton with an energy line search.

Each step minimises the incremental energy (see :mod:`continuum.model`)

.. math:: I_n(u) = \sum_e A_e \big[W(\varepsilon_e) + \Delta t\,\Phi(\dot\varepsilon_e)\big]
          + \frac{1}{2\beta_N\Delta t^2}(u - u^\ast)^T M (u - u^\ast),

the last (Newmark-beta) term only when ``rho > 0``; ``u*`` is the Newmark predictor
``u_n + dt v_n + dt^2 (1/2 - beta_N) a_n``. With ``rho = 0`` (the paper's overdamped case)
it is a pure gradient flow: no mass matrix is built and the three rigid-body modes, which
the energy does not see, are removed by a statically determinate support (two dofs of
one node, one of another), which restrains no deformation. With ``rho > 0`` the mass
makes the system definite and nothing is supported: momentum is conserved.

A step may be given another previous state (:class:`Reference`): it then minimises
``sum_e A_e [W(eps) + dt_ref Phi((eps - g_ref)/dt_ref)]``, the update of a multistep
integrator written as a backward-Euler step (:mod:`continuum.bdf2`); the energy it
dissipates is still counted over the step's own increment.

Newton uses the full tangent when it yields a descent direction, otherwise a
positive-definite modification of the element tangents (eigenvalues floored), always
with an Armijo backtracking on ``I_n``; a step that fails is cut in halves.

With a length (``props.gradient``, :mod:`continuum.gradient`) the unknowns are
``x = (u, phi)``: the micromorphic field ``phi`` adds the constant positive semi-definite
quadratic form ``x^T Q x / 2`` to ``I_n``; ``Q`` is assembled once, the rigid supports
restrain ``u`` only, and the PD modification acts on the element tangents of
``W + dt Phi`` as before. Without a length no ``phi`` is built and nothing changes.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from continuum.gradient import assemble_full, quadratic_form
from continuum.linsolve import DEFAULT_SOLVER, LINEAR_SOLVERS, check_solver_name, make_solver
from continuum.model import (
    CSTMesh,
    ElementProperties,
    SparsityPattern,
    dissipation_density,
    energy_density,
    make_psd,
    stress_and_tangent,
)
from core.minimise import Direction, MinimiseFailure, Outcome, minimise

__all__ = [
    "LINEAR_SOLVERS",
    "NewtonOptions",
    "NewtonRecord",
    "Reference",
    "StepFailure",
    "Stepper",
    "bar_operator",
    "rigid_supports",
]

logger = logging.getLogger(__name__)

_ARMIJO = 1e-4  # sufficient-decrease constant of the line search
_CALM_STEPS = 4  # clean steps before a remembered cut-back is undone by one halving
_PSD_FLOOR = 1e-6  # floor of modified element eigenvalues, relative to the element's mu + 3 c2


class StepFailure(RuntimeError):
    """A time step whose incremental energy could not be minimised."""

    def __init__(self, message: str, residual: float) -> None:
        super().__init__(message)
        self.residual = residual


@dataclass(frozen=True)
class Reference:
    r"""The previous state and step of a variational update other than ``x_n`` and ``dt``.

    A step of ``dt`` with a reference minimises

    .. math:: \sum_e A_e \big[W(\varepsilon_e) + \Delta t_{ref}\,
              \Phi\big((\varepsilon_e - g_{ref,e})/\Delta t_{ref}\big)\big],

    whose stationarity is ``x - x_ref = dt_ref f(x)`` for the gradient flow
    ``B x' = f(x) = -grad W``: backward Euler is ``x_ref = x_n``, ``dt_ref = dt``; a
    linear multistep method with one implicit slope (BDF2, :mod:`continuum.bdf2`) is
    another ``x_ref`` and ``dt_ref``. Overdamped steppers only.

    Attributes
    ----------
    g
        Strains ``(3, n_elems)`` of the reference state ``x_ref`` (strains are linear in
        ``x``, so those of a combination of states).
    dt
        The effective step ``dt_ref`` [s].
    guess
        Where Newton starts (the integrator's predictor), ``(n_dofs,)``; the better of it
        and ``x_n`` by the incremental energy.
    """

    g: NDArray
    dt: float
    guess: NDArray

    def __post_init__(self) -> None:
        if not self.dt > 0.0:
            raise ValueError(f"Reference.dt: must be > 0, got {self.dt}")


@dataclass(frozen=True)
class NewtonOptions:
    """Newton settings.

    Attributes
    ----------
    rtol
        Converged when ``|r| <= rtol * |f_int|`` (internal-force magnitude) or below an
        absolute floor ``1e-12 * stress_unit * sqrt(area)``.
    max_iter
        Newton iterations per (sub)step before a cut-back.
    max_cutbacks
        How many times a failing step may be halved.
    max_backtracks
        Line-search halvings per Newton iteration.
    linear_solver
        One of :data:`LINEAR_SOLVERS` (:mod:`continuum.linsolve`); ``"auto"``: qdldl's
        LDL^T with the pattern kept, SuperLU without qdldl or when qdldl fails.
    newmark_beta, newmark_gamma
        Newmark parameters (only used when ``rho > 0``).
    """

    rtol: float = 1e-8
    max_iter: int = 30
    max_cutbacks: int = 6
    max_backtracks: int = 30
    linear_solver: str = DEFAULT_SOLVER
    newmark_beta: float = 0.25
    newmark_gamma: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.rtol < 1e-2:
            raise ValueError(f"solver.rtol: must be in (0, 1e-2), got {self.rtol}")
        for name in ("max_iter", "max_backtracks"):
            if not 1 <= getattr(self, name) <= 1000:
                raise ValueError(f"solver.{name}: must be in [1, 1000], got {getattr(self, name)}")
        if not 0 <= self.max_cutbacks <= 20:
            raise ValueError(f"solver.max_cutbacks: must be in [0, 20], got {self.max_cutbacks}")
        check_solver_name(self.linear_solver)
        if not 0.0 < self.newmark_beta <= 0.5:
            raise ValueError(f"solver.newmark.beta: must be in (0, 0.5], got {self.newmark_beta}")
        if not 0.5 <= self.newmark_gamma <= 1.0:
            raise ValueError(
                f"solver.newmark.gamma: must be in [0.5, 1], got {self.newmark_gamma}"
            )


@dataclass
class NewtonRecord:
    """What one (sub)step's Newton did."""

    iterations: int = 0
    residual: float = float("nan")
    modified: int = 0  # iterations that used the positive-definite modification
    factorisations: int = 0  # linear solves (each factors a tangent)
    backtracks: int = 0
    cutbacks: int = 0
    min_dt: float = float("inf")  # smallest sub-step taken [s]
    t_assemble: float = 0.0
    t_factor: float = 0.0
    t_solve: float = 0.0
    t_energy: float = 0.0  # incremental-energy evaluations (guess and line search)
    history: list[tuple[int, float, float]] = field(default_factory=list)


def rigid_supports(p: NDArray) -> NDArray:
    """Three dofs that remove the 2D rigid-body modes without restraining deformation.

    Both dofs of the node nearest the centroid, and the y-dof of the node farthest from
    it in x (a rotation moves that dof by ``theta * dx``).
    """
    c = p.mean(axis=1)
    a = int(np.argmin(np.sum((p - c[:, None]) ** 2, axis=0)))
    b = int(np.argmax(np.abs(p[0] - p[0, a])))
    if abs(p[0, b] - p[0, a]) <= 0.0:
        b = int(np.argmax(np.abs(p[1] - p[1, a])))
        return np.array([2 * a, 2 * a + 1, 2 * b], dtype=np.int64)
    return np.array([2 * a, 2 * a + 1, 2 * b + 1], dtype=np.int64)


def bar_operator(mesh: CSTMesh, nodes: NDArray, ea: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    r"""Small-strain bars on mesh edges: their dofs, strain operator and ``EA L``.

    A bar from node ``a`` to node ``b`` (length ``L``, direction ``n``) has the axial strain
    ``n . (u_b - u_a) / L = bvec . u[bdof]`` and the energy ``EA L strain^2 / 2``.

    Returns ``bdof`` (4, n_bars), ``bvec`` (4, n_bars) [1/m] and ``EA L`` (n_bars,) [N m].
    """
    nodes = np.asarray(nodes, dtype=np.int64)
    x = mesh.p[:, nodes]  # (2, 2, n_bars)
    d = x[:, 1] - x[:, 0]
    length = np.linalg.norm(d, axis=0)
    if np.any(length <= 0):
        raise ValueError("defects: a bar joins a node to itself")
    n = d / length
    bdof = np.empty((4, nodes.shape[1]), dtype=np.int64)
    bdof[0::2] = 2 * nodes
    bdof[1::2] = 2 * nodes + 1
    bvec = np.stack([-n[0], -n[1], n[0], n[1]]) / length  # d strain / d u
    return bdof, bvec, np.asarray(ea, dtype=float) * length


class Stepper:
    """Advances the state of one structure by variational updates.

    Parameters
    ----------
    mesh
        CST mesh.
    props
        Per-element Eq. 5 data.
    rho
        Mass density per element [kg/m^3] (per unit thickness: mass per area), or a scalar;
        0 everywhere selects the overdamped gradient flow.
    u0
        Initial nodal displacements (2 n_nodes,).
    options
        Newton settings.
    bars
        Optional stiff bars ``(nodes (2, n_bars), stiffness EA (n_bars,))`` [N] superimposed
        on the mesh (defects); none are built when ``None``.
    held
        Optional displacement dofs held at their values in ``u0`` (e.g. every ``uy`` for
        uniaxial strain), in addition to the rigid supports.
    bar_rest
        Displacements (2 n_nodes,) at which the bars are unstrained (default ``u0``; a
        remeshed state keeps the rest state of the initial mesh, :func:`continuum.adapt.adapt`).
    """

    def __init__(
        self,
        mesh: CSTMesh,
        props: ElementProperties,
        rho: NDArray | float,
        u0: NDArray,
        options: NewtonOptions | None = None,
        bars: tuple[NDArray, NDArray] | None = None,
        held: NDArray | None = None,
        bar_rest: NDArray | None = None,
    ) -> None:
        self.mesh = mesh
        self.props = props
        self.options = options or NewtonOptions()
        self.grad = props.gradient
        self._n_u = 2 * mesh.n_nodes
        n_dofs = self._n_u + (mesh.n_nodes if self.grad is not None else 0)
        rho_e = np.broadcast_to(np.asarray(rho, dtype=float), (mesh.n_elems,))
        self.dynamic = bool(np.any(rho_e > 0.0))
        if self.dynamic:
            # lumped mass: a third of each element's mass to each of its nodes
            m_node = np.bincount(mesh.t.reshape(-1), np.repeat(rho_e * mesh.area / 3.0, 3)
                                 .reshape(mesh.n_elems, 3).T.reshape(-1),
                                 minlength=mesh.n_nodes)
            self.mass = np.repeat(m_node, 2)
            if self.grad is not None:  # phi carries no mass
                self.mass = np.concatenate([self.mass, np.zeros(mesh.n_nodes)])
            fixed = None
        else:
            self.mass = None
            fixed = rigid_supports(mesh.p)
        if held is not None:
            held = np.asarray(held, dtype=np.int64)
            fixed = held if fixed is None else np.union1d(fixed, held)
        self.fixed = np.zeros(0, dtype=np.int64) if fixed is None else fixed
        if self.grad is None:
            self.pattern = SparsityPattern(mesh.dofs, n_dofs, fixed)
        else:
            self._setup_gradient(n_dofs, fixed)
        self.B = mesh.bmatrix()
        # one solver per Stepper, so per mesh: a remesh builds a new Stepper and with it a
        # new pattern (the solver also checks the pattern of every tangent it is given)
        self.linear_solver = make_solver(self.options.linear_solver)
        self.bars = None
        if bars is not None:
            rest = u0 if bar_rest is None else bar_rest
            self._setup_bars(*bars, u0=np.asarray(rest, dtype=float))
        self.x = np.asarray(u0, dtype=float).copy()
        if self.grad is not None:
            self.x = np.concatenate([self.x, self._phi_of(self.x)])
        self._depth = 0  # halvings the next step starts with (remembered cut-back)
        self._calm = 0  # clean steps since the last cut-back
        self.u_prev: NDArray | None = None  # last accepted x, for the extrapolated guess
        self.dt_prev = 0.0
        self.v = np.zeros(n_dofs)
        self.a = np.zeros(n_dofs)
        self.g = mesh.strain(self.u)
        self._stress_unit = float(np.max(props.mu + np.abs(props.coeffs[0])))
        self._f_floor = 1e-12 * self._stress_unit * float(np.sqrt(mesh.area.sum()))
        self._psd_floor = _PSD_FLOOR * (props.mu + np.abs(props.coeffs[0]))

    @property
    def u(self) -> NDArray:
        """Nodal displacements (2 n_nodes,) of the current state."""
        return self.x if self.grad is None else self.x[: self._n_u]

    @property
    def phi(self) -> NDArray | None:
        """The micromorphic field (n_nodes,), ``None`` without a length."""
        return None if self.grad is None else self.x[self._n_u :]

    # -- micromorphic field -----------------------------------------------------------------
    def _setup_gradient(self, n_dofs: int, fixed: NDArray | None) -> None:
        assert self.grad is not None
        qe, dofs = quadratic_form(self.mesh, self.grad)
        self.pattern = SparsityPattern(dofs, n_dofs, fixed)
        self._Q = assemble_full(qe, dofs, n_dofs)
        self._q_rows = dofs.reshape(-1)
        self._phi_nodes = self.mesh.t + self._n_u  # (3, n_elems)
        self._kphi = qe[6:, 6:] - self.grad.H * self.mesh.area / 9.0  # lambda K_e
        self._q_data = self.pattern.data(qe)  # the constant part of every tangent
        self._u_keep, self._u_pos = self.pattern.block_map(6)

    def _phi_of(self, u: NDArray) -> NDArray:
        """``argmin_phi x^T Q x / 2`` at fixed ``u``: the phi in balance with the strains."""
        n_u = self._n_u
        q = self._Q.tocsc()
        rhs = -(q[n_u:, :n_u] @ u)
        return np.asarray(spla.spsolve(q[n_u:, n_u:], rhs))

    def _q_terms(self, x: NDArray, g: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Per element: ``ev - mean phi``, ``lambda K_e phi_e`` and the energy of Q.

        Evaluated from the strain rather than as ``x @ Q @ x``, whose terms are
        ``H u^2 / h^2`` and cancel to the much smaller ``H (ev - mean phi)^2``: the global
        product loses the digits the line search needs near convergence.
        """
        assert self.grad is not None
        ph = x[self._phi_nodes]
        gap = 0.5 * (g[0] + g[1]) - ph.mean(axis=0)
        kp = np.einsum("ije,je->ie", self._kphi, ph)
        e = 0.5 * self.grad.H * self.mesh.area * gap**2 + 0.5 * np.einsum("ie,ie->e", ph, kp)
        return gap, kp, e

    def _q_energy(self, x: NDArray, g: NDArray | None = None) -> float:
        if self.grad is None:
            return 0.0
        g = self.mesh.strain(x[: self._n_u]) if g is None else g
        return float(np.sum(self._q_terms(x, g)[2]))

    # -- bars (defects) -------------------------------------------------------------------
    def _setup_bars(self, nodes: NDArray, ea: NDArray, u0: NDArray) -> None:
        self.bars = bar_operator(self.mesh, nodes, ea)
        bdof, bvec = self.bars[0], self.bars[1]
        # a defect is a spacer that holds its cells in the state they start in (the open
        # state, Fig. 2A): the bars are unstrained in the initial configuration
        self._bar_strain0 = np.einsum("ib,ib->b", bvec, u0[bdof])
        # linear bars: their stiffness is constant, assembled once (a small separate
        # matrix added to the element tangent) rather than at every evaluation
        ld = self.pattern.renum[bdof]
        rows = np.broadcast_to(ld[:, None, :], (4, 4, ld.shape[1])).reshape(-1)
        cols = np.broadcast_to(ld[None, :, :], (4, 4, ld.shape[1])).reshape(-1)
        keep = (rows >= 0) & (cols >= 0)
        ke = np.einsum("ib,jb,b->ijb", bvec, bvec, self.bars[2]).reshape(-1)[keep]
        n_free = self.pattern.n_free
        self._bar_k = sp.csr_matrix((ke, (rows[keep], cols[keep])), shape=(n_free, n_free))

    def _bar_terms(self, u: NDArray) -> tuple[float, NDArray] | None:
        """Bar energy and force on the free dofs at ``u`` (``None`` without defects)."""
        if self.bars is None:
            return None
        bdof, bvec, kl = self.bars
        strain = np.einsum("ib,ib->b", bvec, u[bdof]) - self._bar_strain0
        energy = 0.5 * float(np.sum(kl * strain**2))
        fe = bvec * (kl * strain)
        ld = self.pattern.renum[bdof]
        keep = ld >= 0
        f = np.bincount(ld[keep], weights=fe[keep], minlength=self.pattern.n_free)
        return energy, f

    # -- incremental energy ----------------------------------------------------------------
    def _predictor(self, dt: float) -> NDArray | None:
        if not self.dynamic:
            return None
        bn = self.options.newmark_beta
        return self.x + dt * self.v + dt * dt * (0.5 - bn) * self.a

    def incremental_energy(self, u: NDArray, dt: float, u_star: NDArray | None,
                           g_ref: NDArray | None = None) -> float:
        """``I_n(x)`` [J per unit thickness]; ``u`` is ``x = (u, phi)`` with a length.

        ``g_ref``: the strains the rate is measured from (default: those of ``x_n``).
        """
        g = self.mesh.strain(u[: self._n_u])
        g0 = self.g if g_ref is None else g_ref
        e = energy_density(self.props, g) + dissipation_density(self.props, g - g0, dt)
        total = float(np.dot(self.mesh.area, e))
        if self.grad is not None:
            total += self._q_energy(u, g)
        if u_star is not None:
            du = u - u_star
            total += 0.5 / (self.options.newmark_beta * dt * dt) * float(
                np.dot(du * self.mass, du)
            )
        bars = self._bar_terms(u)
        if bars is not None:
            total += bars[0]
        return total

    def _residual(
        self, u: NDArray, dt: float, u_star: NDArray | None, with_tangent: bool,
        g_ref: NDArray | None = None,
    ) -> tuple[NDArray, float, NDArray | None, NDArray]:
        g = self.mesh.strain(u[: self._n_u])
        s, D = stress_and_tangent(self.props, g, g - (self.g if g_ref is None else g_ref), dt)
        A = self.mesh.area
        fe = np.einsum("ije,ie->je", self.B, s) * A
        if self.grad is None:
            r = self.pattern.vector(fe)
            scale = float(np.linalg.norm(self.pattern.vector(np.abs(fe))))
        else:  # element forces of W + dt Phi and of Q: the scale sums |element forces|
            n, free = u.size, self.pattern.free
            gap, kp, _ = self._q_terms(u, g)
            hg = self.grad.H * A * gap
            fq = np.empty((9, A.size))
            fq[0:6:2] = 0.5 * self.mesh.bx * hg  # d(ev)/du = m = (bx, by) / 2
            fq[1:6:2] = 0.5 * self.mesh.by * hg
            fq[6:] = kp - hg / 3.0
            f9 = fq.copy()
            f9[:6] += fe
            r = np.bincount(self._q_rows, f9.reshape(-1), minlength=n)[free]
            fq = np.abs(fq)
            fq[:6] += np.abs(fe)
            mag = np.bincount(self._q_rows, fq.reshape(-1), minlength=n)
            scale = float(np.linalg.norm(mag[free]))
        if u_star is not None:
            inertia = (self.mass * (u - u_star) / (self.options.newmark_beta * dt * dt))
            r = r + inertia[self.pattern.free]
        bars = self._bar_terms(u)
        if bars is not None:
            r = r + bars[1]
        return r, scale, (D if with_tangent else None), g

    def _tangent(self, D: NDArray, dt: float, modified: bool) -> sp.csr_matrix:
        if modified:
            D = make_psd(D, self._psd_floor)
        ke = np.einsum("mie,mne,nje,e->ije", self.B, D, self.B, self.mesh.area, optimize=True)
        diag = None
        if self.dynamic:
            diag = self.mass / (self.options.newmark_beta * dt * dt)
        if self.grad is None:
            k = self.pattern.matrix(ke, diag)
        else:  # the constant Q plus the u-u block of W + dt Phi
            pat = self.pattern
            data = self._q_data + np.bincount(self._u_pos, weights=ke.reshape(-1)[self._u_keep],
                                              minlength=pat.nnz)
            k = pat.from_data(data)
            if diag is not None:
                k = k + sp.diags(diag[pat.free])
        if self.bars is not None:
            k = k + self._bar_k
        return k

    # -- one (sub)step -------------------------------------------------------------------------
    def _minimise(self, dt: float, u_guess: NDArray, rec: NewtonRecord,
                  g_ref: NDArray | None = None) -> NDArray:
        """Minimise the incremental energy from ``u_guess``; raises :class:`StepFailure`.

        The loop is :func:`core.minimise.minimise` with the plug-ins of
        :class:`_IncrementNewton`.
        """
        max_iter = self.options.max_iter
        inc = _IncrementNewton(self, dt, rec, g_ref)
        res = minimise(inc, u_guess.copy(), factorise=inc.factorise, line_search=inc.backtrack,
                       converged=inc.converged, max_iter=max_iter)
        if res.converged:
            rec.iterations += res.iterations
            return res.x
        if res.outcome is Outcome.EXHAUSTED:
            rec.iterations += max_iter
            raise StepFailure(f"no convergence in {max_iter} Newton iterations", rec.residual)
        raise StepFailure(res.message, rec.residual)

    def _guess(self, dt: float) -> NDArray:
        """Start of Newton: the Newmark predictor, or the better of u_n and its extrapolation."""
        if self.dynamic:
            return self._predictor(dt)  # type: ignore[return-value]
        if self.u_prev is None or self.dt_prev <= 0.0:
            return self.x
        extra = self.x + (dt / self.dt_prev) * (self.x - self.u_prev)
        if self.incremental_energy(extra, dt, None) < self.incremental_energy(self.x, dt, None):
            return extra
        return self.x

    def _accept(self, u: NDArray, dt: float, u_star: NDArray | None) -> float:
        """Commit ``u``; return the energy dissipated over the step (2 dt Phi, J/thickness)."""
        g = self.mesh.strain(u[: self._n_u])
        diss = 2.0 * float(np.dot(self.mesh.area, dissipation_density(self.props, g - self.g, dt)))
        if self.dynamic:
            bn, gm = self.options.newmark_beta, self.options.newmark_gamma
            a_new = (u - u_star) / (bn * dt * dt)
            self.v = self.v + dt * ((1.0 - gm) * self.a + gm * a_new)
            self.a = a_new
        self.u_prev, self.dt_prev = self.x, dt
        self.x, self.g = u, g
        return diss

    def step(self, dt: float, reference: Reference | None = None
             ) -> tuple[NewtonRecord, float]:
        """Advance by ``dt``, halving on failure; return the record and the dissipation.

        With a ``reference`` (overdamped only) the step is one update from it
        (:class:`Reference`); when that fails, or while a remembered cut-back lasts, the
        step is taken as backward-Euler sub-steps (``record.min_dt < dt``; a failed update
        also counts in ``record.cutbacks``), the fallback of every failing step. The
        dissipation is ``2 dt Phi`` of the step's increment over ``dt`` in either case.

        Raises
        ------
        StepFailure
            When even the smallest sub-step cannot be solved; the state is unchanged.
        """
        rec = NewtonRecord()
        if reference is not None:
            if self.dynamic:
                raise ValueError("Stepper.step: a reference needs an overdamped stepper")
            if self._depth == 0:
                done = self._from_reference(dt, reference, rec)
                if done is not None:
                    return rec, done
                rec.cutbacks += 1  # the update failed: backward-Euler halves
                self._depth = 1
        # a step that needed halving is likely followed by more: start the next one at the
        # depth that worked, and coarsen again after _CALM_STEPS clean steps
        depth = self._depth
        n_sub = 2**depth
        saved = (self.x, self.v, self.a, self.g)
        dissipated = 0.0
        try:
            for _ in range(n_sub):
                dissipated += self._advance(dt / n_sub, rec, depth)
        except StepFailure:
            self.x, self.v, self.a, self.g = saved
            raise
        if rec.cutbacks > 0:
            self._depth = min(self.options.max_cutbacks, round(math.log2(dt / rec.min_dt)))
            self._calm = 0
        else:
            self._calm += 1
            if self._depth > 0 and self._calm >= _CALM_STEPS:
                self._depth -= 1
                self._calm = 0
        return rec, dissipated

    def _from_reference(self, dt: float, ref: Reference, rec: NewtonRecord) -> float | None:
        """One update from ``ref``; the dissipation over ``dt``, ``None`` when Newton fails."""
        t0 = time.perf_counter()
        guess = ref.guess
        if (self.incremental_energy(self.x, ref.dt, None, ref.g)
                < self.incremental_energy(guess, ref.dt, None, ref.g)):
            guess = self.x
        rec.t_energy += time.perf_counter() - t0
        try:
            u = self._minimise(ref.dt, guess, rec, ref.g)
        except StepFailure as exc:
            logger.info("step from the reference failed (%s); backward-Euler halves", exc)
            return None
        rec.min_dt = min(rec.min_dt, dt)
        return self._accept(u, dt, None)

    def _advance(self, dt: float, rec: NewtonRecord, depth: int) -> float:
        saved = (self.x, self.v, self.a, self.g)
        t0 = time.perf_counter()
        guess = self._guess(dt)
        rec.t_energy += time.perf_counter() - t0
        try:
            u = self._minimise(dt, guess, rec)
        except StepFailure as exc:
            if depth >= self.options.max_cutbacks:
                exc.args = (f"{exc.args[0]} (after halving dt {depth} times to {dt:.3e} s)",)
                raise
            logger.info("step failed (%s); cutting dt %.3e in half", exc, dt)
            rec.cutbacks += 1
            self.x, self.v, self.a, self.g = saved
            try:
                d1 = self._advance(0.5 * dt, rec, depth + 1)
                d2 = self._advance(0.5 * dt, rec, depth + 1)
            except StepFailure:
                self.x, self.v, self.a, self.g = saved
                raise
            return d1 + d2
        rec.min_dt = min(rec.min_dt, dt)
        return self._accept(u, dt, self._predictor(dt) if self.dynamic else None)

    # -- the state's linear system and energies ---------------------------------------------
    def newton_system(self, dt: float, *, modified: bool = False) -> tuple[sp.csr_matrix, NDArray]:
        """``(K, r)`` on the free dofs at the current state, for a step of ``dt`` from it.

        The tangent and residual of the incremental energy (rates measured from the current
        state, the Newmark predictor of ``dt`` when ``rho > 0``) that the first Newton
        iteration of such a step would solve, ``K du = -r``; ``modified``: the tangent with
        the element-wise positive-definite modification.
        """
        if not dt > 0.0:
            raise ValueError(f"Stepper.newton_system: dt must be > 0, got {dt}")
        r, _, D, _ = self._residual(self.x, dt, self._predictor(dt), with_tangent=True)
        assert D is not None
        return self._tangent(D, dt, modified), r

    @property
    def bar_energy(self) -> float:
        """Energy of the defect bars at the current state [J per unit thickness], 0 without."""
        bars = self._bar_terms(self.x)
        return 0.0 if bars is None else float(bars[0])

    def stored_energy(self) -> float:
        """Stored energy ``sum_e A_e W(eps_e)`` (+ the length term, bars) [J per thickness]."""
        e = float(np.dot(self.mesh.area, energy_density(self.props, self.g)))
        e += self._q_energy(self.x, self.g)
        bars = self._bar_terms(self.x)
        return e + (bars[0] if bars is not None else 0.0)

    def kinetic_energy(self) -> float:
        """``v^T M v / 2`` [J per unit thickness] (0 when overdamped)."""
        if not self.dynamic:
            return 0.0
        return 0.5 * float(np.dot(self.v * self.mass, self.v))

    def info(self) -> dict[str, Any]:
        """Sizes, for logs and summaries."""
        return {
            "n_nodes": self.mesh.n_nodes,
            "n_elems": self.mesh.n_elems,
            "n_dofs": self.pattern.n_free,
            "nnz": self.pattern.nnz,
            "dynamic": self.dynamic,
            "bars": 0 if self.bars is None else int(self.bars[0].shape[1]),
            "length": 0.0 if self.grad is None else self.grad.length,
        }


@dataclass
class _IncrementState:
    """An iterate of one step's Newton: incremental energy, residual, scale and ``D``."""

    energy: float
    r: NDArray
    rn: float
    scale: float
    D: NDArray


class _IncrementNewton:
    """The plug-ins of one (sub)step's Newton for :func:`core.minimise.minimise`.

    Converged when ``|r| <= max(rtol |f_int|, floor)``; the direction is the full
    tangent's Newton step when it descends, else the PD-modified one's; the line search is
    an Armijo backtracking on ``I_n``. The counts and timings go to the step's
    :class:`NewtonRecord`.
    """

    def __init__(self, st: Stepper, dt: float, rec: NewtonRecord, g_ref: NDArray | None) -> None:
        self.st = st
        self.dt = dt
        self.rec = rec
        self.g_ref = g_ref
        self.u_star = st._predictor(dt)

    def evaluate(self, u: NDArray, energy: float | None = None) -> _IncrementState:
        """The iterate at ``u`` (``energy`` when the line search has it already)."""
        st, rec = self.st, self.rec
        if energy is None:
            t0 = time.perf_counter()
            energy = st.incremental_energy(u, self.dt, self.u_star, self.g_ref)
            rec.t_energy += time.perf_counter() - t0
        t0 = time.perf_counter()
        r, scale, D, _ = st._residual(u, self.dt, self.u_star, with_tangent=True,
                                      g_ref=self.g_ref)
        rec.t_assemble += time.perf_counter() - t0
        assert D is not None
        return _IncrementState(energy, r, float(np.linalg.norm(r)), scale, D)

    def converged(self, s: _IncrementState, direction: object, k: int) -> bool:
        """``|r|`` below the tolerance; a non-finite residual or energy fails."""
        self.rec.residual = s.rn
        if not np.isfinite(s.rn) or not np.isfinite(s.energy):
            raise MinimiseFailure("non-finite residual or energy")
        tol = max(self.st.options.rtol * s.scale, self.st._f_floor)
        logger.debug("newton iter %d |r| = %.3e tol = %.3e", k, s.rn, tol)
        return s.rn <= tol

    def factorise(self, s: _IncrementState, k: int) -> Direction:
        """The full tangent's Newton step if it descends, else the PD-modified tangent's."""
        st, rec = self.st, self.rec
        for modified in (False, True):
            t0 = time.perf_counter()
            k_mat = st._tangent(s.D, self.dt, modified)
            rec.t_assemble += time.perf_counter() - t0
            rec.factorisations += 1
            try:
                step = st.linear_solver(k_mat, -s.r, rec)
            except RuntimeError:  # singular factor
                continue
            if not np.all(np.isfinite(step)):
                continue
            slope = float(np.dot(s.r, step))
            if slope < 0.0:
                rec.modified += int(modified)
                return Direction(step, slope, modified)
        raise MinimiseFailure(f"no descent direction at Newton iteration {k}")

    def backtrack(self, u: NDArray, s: _IncrementState, d: Direction, k: int
                  ) -> tuple[NDArray, _IncrementState]:
        """Armijo backtracking on the incremental energy along ``d``."""
        st, rec = self.st, self.rec
        free = st.pattern.free
        alpha, accepted = 1.0, False
        e_tol = 1e-13 * (abs(s.energy) + st._stress_unit * float(st.mesh.area.sum()) * 1e-12)
        t0 = time.perf_counter()
        for _ in range(st.options.max_backtracks):
            trial = u.copy()
            trial[free] += alpha * d.step
            e_trial = st.incremental_energy(trial, self.dt, self.u_star, self.g_ref)
            if np.isfinite(e_trial) and e_trial <= s.energy + _ARMIJO * alpha * d.slope + e_tol:
                accepted = True
                break
            alpha *= 0.5
            rec.backtracks += 1
        rec.t_energy += time.perf_counter() - t0
        if not accepted:
            raise MinimiseFailure(f"line search failed at Newton iteration {k}")
        rec.history.append((k, s.rn, alpha * float(np.linalg.norm(d.step))))
        return trial, self.evaluate(trial, e_trial)
