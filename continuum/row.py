r"""Static states of a row or strip of cells in the structure models, beside the resolved sheet.

The resolved sheet (:mod:`cellfea.sheet.sheet_row`) holds a patch of ``n x m`` FEA cells, periodic
along the cell's :math:`\mathbf A_1` (period :math:`n\mathbf A_1`), free or periodic along
:math:`\mathbf A_2`, at a mean strain ``eps_m`` (``Fbar = (1 + eps_m) I``). This module
holds the **same** region in a structure model of the cells, with the cells' own chi, mu
and L:

- ``"lattice"``: Eq. 5 on the lattice of the cells' blocks (equilateral constant-strain
  triangles of side ``L``, edges along ``R1 = (1, 0)``, ``R2,3 = (+-1/2, sqrt 3 / 2)``;
  one FEA cell of ``samm``'s ``2L x L`` supercell is four of them);
- ``"eq5"``: Eq. 5 on ``refine``-times finer triangles (its continuum limit as ``refine``
  grows);
- ``"length"``: the length model (:mod:`continuum.gradient`, modulus ``6 c2 ell^2``,
  ``ell = L``) on the finer triangles.

The energy is :func:`continuum.model.energy_density` summed over the triangles (plus the
gradient term's quadratic form), the unknown the fluctuation ``w`` of
``u = eps_m X + w`` with ``w`` periodic along the periodic directions
(:func:`core.periodic.build_periodic_map` on the triangles' nodes, one class pinned);
Newton with the element tangents made positive definite (:func:`continuum.model.make_psd`)
and a backtracking energy line search minimises it. Per-cell ``eps_vol`` is the
area-weighted mean of the triangles whose centroid lies in the cell.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.optimize import minimize

from continuum.gradient import gradient_term, quadratic_form
from continuum.model import (
    CSTMesh,
    ElementProperties,
    dissipation_density,
    energy_density,
    make_psd,
    stress_and_tangent,
)
from core.periodic import PinnedMap, align_to_pins, build_periodic_map, rotation_pin

__all__ = ["MODELS", "RowMesh", "RowModelState", "row_mesh", "run_front_model", "solve_row_model"]

logger = logging.getLogger(__name__)

MODELS = ("lattice", "eq5", "length")


@dataclass(frozen=True)
class RowMesh:
    """Triangles over ``n x m`` cells of lattice ``[A1 A2] = [2L e_x, L e_60]``.

    Attributes
    ----------
    mesh
        The triangles (:class:`continuum.model.CSTMesh`).
    cell
        The cell of each triangle, ``(n_elems,)`` (``i1 + n i2``).
    shape
        ``(n, m)``.
    periodic
        Periodic along ``A1`` and ``A2``.
    L
        Block side [m].
    refine
        Triangles per block edge.
    """

    mesh: CSTMesh
    cell: NDArray
    shape: tuple[int, int]
    periodic: tuple[bool, bool]
    L: float
    refine: int

    @property
    def lattice(self) -> NDArray:
        """The cell's lattice ``[A1 A2]`` (columns) [m]."""
        return _cell_lattice(self.L)

    def cell_strain(self, g: NDArray) -> NDArray:
        """Area-weighted ``eps_vol`` of every cell from the triangles' strains, ``(n m,)``."""
        ev = 0.5 * (g[0] + g[1])
        A = self.mesh.area
        n = self.shape[0] * self.shape[1]
        return np.bincount(self.cell, A * ev, n) / np.bincount(self.cell, A, n)

    def strain_along(self, g: NDArray) -> NDArray:
        """:meth:`cell_strain` in order along ``A1``, the mean over the rows, ``(n,)``."""
        n, m = self.shape
        return self.cell_strain(g).reshape(m, n).mean(axis=0)


def _cell_lattice(L: float) -> NDArray:
    """samm's ``2L x L`` cell's lattice ``[A1 A2] = [2L e_x, L e_60]`` (columns) [m]."""
    return L * np.array([[2.0, 0.5], [0.0, np.sqrt(3.0) / 2.0]])


def row_mesh(n: int, m: int, L: float, refine: int = 1,
             periodic: tuple[bool, bool] = (True, False)) -> RowMesh:
    """Triangles over the parallelogram of ``n x m`` cells, ``refine`` per block edge."""
    if not (isinstance(n, int) and isinstance(m, int) and n >= 1 and m >= 1):
        raise ValueError(f"row_mesh: n and m must be integers >= 1, got {n!r}, {m!r}")
    if not (isinstance(refine, int) and 1 <= refine <= 64):
        raise ValueError(f"row_mesh: refine must be an integer in [1, 64], got {refine!r}")
    if not (np.isfinite(L) and L > 0):
        raise ValueError(f"row_mesh: L must be > 0 [m], got {L!r}")
    k = refine
    h = L / k
    ni, nj = 2 * n * k, m * k
    i, j = np.meshgrid(np.arange(ni + 1), np.arange(nj + 1), indexing="ij")
    e1 = np.array([1.0, 0.0])
    e60 = np.array([0.5, np.sqrt(3.0) / 2.0])
    P = h * (i.reshape(-1)[None, :] * e1[:, None] + j.reshape(-1)[None, :] * e60[:, None])

    def node(a: NDArray, b: NDArray) -> NDArray:
        return a * (nj + 1) + b

    a, b = np.meshgrid(np.arange(ni), np.arange(nj), indexing="ij")
    a, b = a.reshape(-1), b.reshape(-1)
    up = np.stack([node(a, b), node(a + 1, b), node(a, b + 1)])
    down = np.stack([node(a + 1, b), node(a + 1, b + 1), node(a, b + 1)])
    t = np.concatenate([up, down], axis=1)
    mesh = CSTMesh.from_arrays(P, t)
    frac = np.linalg.solve(_cell_lattice(L), mesh.centroids)
    ci = np.clip(np.floor(frac[0]).astype(np.int64), 0, n - 1)
    cj = np.clip(np.floor(frac[1]).astype(np.int64), 0, m - 1)
    return RowMesh(mesh=mesh, cell=ci + n * cj, shape=(n, m), periodic=tuple(periodic),
                   L=float(L), refine=k)


@dataclass(frozen=True)
class RowModelState:
    """A converged static state of a structure model on a row (:func:`solve_row_model`)."""

    model: str
    n: int
    m: int
    eps_mean: float
    Pi: float
    W: float
    strain: NDArray
    iterations: int
    gradient_norm: float
    elements: int
    wall_s: float

    def to_dict(self) -> dict[str, Any]:
        """JSON record."""
        return {"model": self.model, "n": self.n, "m": self.m, "eps_mean": self.eps_mean,
                "Pi": self.Pi, "W": self.W, "strain": [float(v) for v in self.strain],
                "iterations": self.iterations, "gradient_norm": self.gradient_norm,
                "elements": self.elements, "wall_s": self.wall_s}


@dataclass(frozen=True)
class _ExtendedChi(ElementProperties):
    """chi of the fit inside its domain ``[lo, hi]``, its second-order Taylor polynomial outside.

    A fit of higher degree is valid on the strains it was fitted to and may turn over
    beyond them; the Taylor extension keeps chi, chi' and chi'' continuous at the ends and
    the energy bounded below while Newton explores.
    """

    lo: float = -np.inf
    hi: float = np.inf

    def chi(self, ev: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        base = super().chi
        c0, c1, c2 = (np.array(v, dtype=float) for v in base(np.clip(ev, self.lo, self.hi)))
        for end, mask in ((self.lo, ev < self.lo), (self.hi, ev > self.hi)):
            if np.any(mask) and np.isfinite(end):
                d = ev[mask] - end
                c0[mask] = c0[mask] + c1[mask] * d + 0.5 * c2[mask] * d * d
                c1[mask] = c1[mask] + c2[mask] * d
        return c0, c1, c2


class _RowEnergy:
    """Energy, gradient and (PD-modified) Hessian of a row in the reduced unknowns."""

    def __init__(self, rm: RowMesh, coeffs: NDArray, mu: float, eps_mean: float,
                 length: float | None, domain: tuple[float, float] | None = None,
                 beta: float = 0.0) -> None:
        mesh = rm.mesh
        self.rm, self.eps_mean = rm, float(eps_mean)
        ne, nn = mesh.n_elems, mesh.n_nodes
        n, m = rm.shape
        A = rm.lattice
        lat = np.stack([n * A[:, 0], (m if rm.periodic[1] else m + 2) * A[:, 1]], axis=1)
        if not rm.periodic[0]:
            lat[:, 0] = (n + 2) * A[:, 0]
        self.pmap = build_periodic_map(mesh.p, lat, free=not any(rm.periodic))
        if not any(rm.periodic):  # a free strip: hold its rigid rotation too
            self.pmap = PinnedMap(self.pmap, [rotation_pin(mesh.p, self.pmap.pinned)])
        T = self.pmap.matrix()  # (2 nn, n_dofs)
        c = np.asarray(coeffs, dtype=float).reshape(-1, 1) * np.ones((1, ne))
        lo, hi = domain if domain is not None else (-np.inf, np.inf)
        self.props = _ExtendedChi(coeffs=c, mu=np.full(ne, float(mu)),
                                  beta=np.full(ne, float(beta)), eps_open=np.zeros(ne),
                                  lo=float(lo), hi=float(hi))
        self.g_n: NDArray | None = None  # strains of the last step (dissipation), or None
        self.dt = 1.0
        self.B = mesh.bmatrix()  # (3, 6, ne)
        self.u_aff = (self.eps_mean * mesh.p).T.reshape(-1)  # u = eps_m X
        self.Q = None
        blocks = [T]
        if length is not None:
            eps_s = _eps_open(np.asarray(coeffs, dtype=float))
            term = gradient_term(c, np.full(ne, eps_s), length)
            qe, dofs = quadratic_form(mesh, term)
            N = 3 * nn
            rows = np.broadcast_to(dofs[:, None, :], qe.shape).reshape(-1)
            cols = np.broadcast_to(dofs[None, :, :], qe.shape).reshape(-1)
            self.Q = sp.csr_matrix((qe.reshape(-1), (rows, cols)), shape=(N, N))
            # phi is periodic too: one value per node class (the pinned class included)
            cls = self.pmap.node_class.copy()
            cls[cls < 0] = self.pmap.n_classes
            Tphi = sp.csr_matrix((np.ones(nn), (np.arange(nn), cls)),
                                 shape=(nn, self.pmap.n_classes + 1))
            blocks = [T, Tphi]
        self.T = sp.block_diag(blocks, format="csr")
        self.n_u = 2 * nn
        self.dofs = mesh.dofs
        self.area = mesh.area

    def full(self, z: NDArray) -> NDArray:
        x = self.T @ z
        x[: self.n_u] += self.u_aff
        return x

    def strains(self, x: NDArray) -> NDArray:
        ue = x[: self.n_u][self.dofs]  # (6, ne)
        return np.einsum("ije,je->ie", self.B, ue)

    def _dissipation(self, g: NDArray) -> float:
        if self.g_n is None:
            return 0.0
        return float(np.sum(self.area * dissipation_density(self.props, g - self.g_n, self.dt)))

    def energy(self, z: NDArray) -> float:
        x = self.full(z)
        g = self.strains(x)
        E = float(np.sum(self.area * energy_density(self.props, g))) + self._dissipation(g)
        if self.Q is not None:
            E += 0.5 * float(x @ (self.Q @ x))
        return E

    def derivatives(self, z: NDArray, exact: bool = False
                    ) -> tuple[float, NDArray, sp.csc_matrix]:
        x = self.full(z)
        g = self.strains(x)
        E = float(np.sum(self.area * energy_density(self.props, g))) + self._dissipation(g)
        if self.g_n is None:
            s, D = stress_and_tangent(self.props, g, np.zeros_like(g), 1.0)
        else:
            s, D = stress_and_tangent(self.props, g, g - self.g_n, self.dt)
        floor = 1e-8 * (np.abs(self.props.mu) + 1.0)
        Dm = D if exact else make_psd(D, floor)
        fe = np.einsum("ije,ie,e->je", self.B, s, self.area)  # (6, ne)
        ke = np.einsum("ije,ike,kle,e->jle", self.B, Dm, self.B, self.area)  # (6, 6, ne)
        N = self.T.shape[0]
        f = np.zeros(N)
        np.add.at(f, self.dofs.reshape(-1), fe.reshape(-1))
        rows = np.broadcast_to(self.dofs[:, None, :], ke.shape).reshape(-1)
        cols = np.broadcast_to(self.dofs[None, :, :], ke.shape).reshape(-1)
        K = sp.csr_matrix((ke.reshape(-1), (rows, cols)), shape=(N, N))
        if self.Q is not None:
            E += 0.5 * float(x @ (self.Q @ x))
            f += self.Q @ x
            K = K + self.Q
        TT = self.T.T.tocsr()
        return E, TT @ f, (TT @ K @ self.T).tocsc()


def _eps_open(coeffs: NDArray) -> float:
    """Open-well strain of ``chi = sum c_k e^k`` (k = 2..): the largest positive minimum."""
    powers = np.arange(2, 2 + coeffs.size)
    d = np.polynomial.Polynomial(np.concatenate([[0.0], coeffs * powers]))  # chi' / e ... * e
    r = d.roots()
    r = np.real(r[np.abs(np.imag(r)) < 1e-12])
    dd = d.deriv()
    mins = [x for x in r if x > 1e-9 and dd(x) > 0]
    return float(max(mins)) if mins else 0.3


def solve_row_model(rm: RowMesh, model: str, coeffs: NDArray, mu: float, eps_mean: float,
                    seed: NDArray, length: float | None = None,
                    domain: tuple[float, float] | None = None, tol: float = 1e-8,
                    max_iter: int = 2000) -> RowModelState:
    """Minimise a structure model's energy on the row from the displacement ``seed``.

    Parameters
    ----------
    rm
        The triangles (:func:`row_mesh`).
    model
        ``"lattice"``, ``"eq5"`` or ``"length"`` (a label; ``length`` switches the gradient
        term on).
    coeffs
        chi's coefficients ``c2, c3, ...`` [Pa].
    mu
        Eq. 5's mu [Pa].
    eps_mean
        The row's mean strain.
    seed
        Start displacement at the nodes, ``(2, n_nodes)`` [m] (its fluctuation is kept).
    length
        The length model's ``ell`` [m] (``None``: Eq. 5).
    domain
        The strains chi was fitted on: outside them chi is continued by its second-order
        Taylor polynomial (``None``: the polynomial everywhere).
    tol
        Converged when ``|grad| <= tol * mu * sqrt(area)``.

    Raises
    ------
    RuntimeError
        Newton did not converge (the message gives the gradient's norm).
    """
    if model not in MODELS:
        raise ValueError(f"solve_row_model: model must be one of {MODELS}, got {model!r}")
    t0 = time.perf_counter()
    en = _RowEnergy(rm, coeffs, mu, eps_mean, length, domain)
    z = _start(en, rm, np.asarray(seed, dtype=float), eps_mean)
    area = float(np.sum(rm.mesh.area))
    f_ref = mu * np.sqrt(area)
    z, it, gn = _minimise(en, z, tol * f_ref, max_iter, model)
    E = en.energy(z)
    strain = rm.strain_along(en.strains(en.full(z)))
    n, m = rm.shape
    return RowModelState(model=model, n=n, m=m, eps_mean=float(eps_mean), Pi=E, W=E / area,
                         strain=strain, iterations=it, gradient_norm=gn / f_ref,
                         elements=rm.mesh.n_elems, wall_s=time.perf_counter() - t0)


def _minimise(en: _RowEnergy, z: NDArray, gtol: float, max_iter: int, model: str
              ) -> tuple[NDArray, int, float]:
    """Trust-region Newton (scipy ``trust-ncg``, exact Hessian) on ``en`` from ``z``."""
    cache: dict[str, Any] = {}

    def derivs(zz: NDArray) -> tuple[float, NDArray, sp.csc_matrix]:
        if cache.get("z") is None or not np.array_equal(cache["z"], zz):
            cache["z"], cache["d"] = zz.copy(), en.derivatives(zz, exact=True)
        return cache["d"]

    res = minimize(lambda zz: derivs(zz)[0], z, jac=lambda zz: derivs(zz)[1],
                   hessp=lambda zz, p: derivs(zz)[2] @ p, method="trust-ncg",
                   options={"gtol": gtol, "maxiter": max_iter})
    gn = float(np.linalg.norm(derivs(res.x)[1]))
    if gn > 10 * gtol:
        raise RuntimeError(f"solve_row_model ({model}): no convergence in {res.nit} "
                           f"trust-region Newton iterations, |grad| = {gn:.3e} against "
                           f"{gtol:.3e} ({res.message})")
    return res.x, int(res.nit), gn


def run_front_model(rm: RowMesh, model: str, coeffs: NDArray, mu: float, beta: float,
                    seed: NDArray, t_end: float, dt: float, length: float | None = None,
                    domain: tuple[float, float] | None = None, tol: float = 1e-8,
                    on_step=None) -> dict[str, Any]:
    """A free strip's overdamped motion in a structure model from the displacement ``seed``.

    Backward-Euler steps of fixed ``dt`` [s] (each minimises Eq. 5's incremental energy,
    :func:`continuum.model.dissipation_density` with ``beta`` [Pa s]) to ``t_end``; the
    strip has no periodic direction (``rm.periodic`` both False) and no load.

    Returns
    -------
    dict
        ``times`` (``(k,)`` [s]), ``strains`` (``(k, n)``: per-cell ``eps_vol`` along the
        strip), ``energies`` [J/m], ``wall_s``.
    """
    if model not in MODELS:
        raise ValueError(f"run_front_model: model must be one of {MODELS}, got {model!r}")
    if any(rm.periodic):
        raise ValueError("run_front_model: the strip must be free (row_mesh periodic=(False, "
                         "False))")
    for name, v in (("beta", beta), ("t_end", t_end), ("dt", dt)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"run_front_model: {name} must be > 0, got {v!r}")
    t0 = time.perf_counter()
    en = _RowEnergy(rm, coeffs, mu, 0.0, length, domain, beta)
    z = _start(en, rm, np.asarray(seed, dtype=float), 0.0)
    area = float(np.sum(rm.mesh.area))

    def profile(zz: NDArray) -> NDArray:
        return rm.strain_along(en.strains(en.full(zz)))

    times, strains, energies = [0.0], [profile(z)], [en.energy(z)]
    t = 0.0
    en.dt = float(dt)
    while t < t_end * (1 - 1e-12):
        en.g_n = en.strains(en.full(z))
        z, _, _ = _minimise(en, z, tol * mu * np.sqrt(area), 2000, model)
        t += dt
        times.append(t)
        strains.append(profile(z))
        en.g_n = None  # the stored energy (the next step sets its own g_n)
        energies.append(en.energy(z))
        if on_step is not None:
            on_step(t, strains[-1])
    return {"times": np.asarray(times), "strains": np.asarray(strains),
            "energies": np.asarray(energies), "wall_s": time.perf_counter() - t0}


def _start(en: _RowEnergy, rm: RowMesh, seed: NDArray, eps_mean: float) -> NDArray:
    """The reduced unknowns of a seed displacement (and phi at the nodes' mean eps_vol)."""
    w = seed - eps_mean * rm.mesh.p
    if isinstance(en.pmap, PinnedMap):  # a free strip: its seed's rigid rotation removed
        w = align_to_pins(rm.mesh.p, w, en.pmap.pinned, rotation_pin(rm.mesh.p,
                                                                     en.pmap.pinned))
    q = en.pmap.reduce(w)
    if en.Q is None:
        return q
    n_phi = en.T.shape[1] - q.size
    g = en.strains(en.full(np.concatenate([q, np.zeros(n_phi)])))
    ev = np.repeat((0.5 * (g[0] + g[1]))[None, :], 3, axis=0).reshape(-1)
    tt = rm.mesh.t.reshape(-1)
    node_ev = np.bincount(tt, ev, rm.mesh.n_nodes) / np.bincount(tt, None, rm.mesh.n_nodes)
    cls = en.pmap.node_class.copy()
    cls[cls < 0] = en.pmap.n_classes
    phi = np.zeros(n_phi)
    phi[cls] = node_ev
    return np.concatenate([q, phi])
