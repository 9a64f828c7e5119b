r"""Eq. 5 of the paper on constant-strain triangles: energies, stresses, tangents, assembly.

The continuum of Khajehtourian & Kochmann (2021) stores, per unit area,

.. math::
    W(\varepsilon) = 3\chi(\varepsilon_{vol}) + \tfrac{3}{8}\mu\,
        \varepsilon_{dev}:\varepsilon_{dev},\qquad
    \Phi(\dot\varepsilon) = \tfrac{3}{16}\beta\,[(\mathrm{tr}\,\dot\varepsilon)^2
        + 2\,\dot\varepsilon:\dot\varepsilon],

with :math:`\varepsilon_{vol} = \mathrm{tr}\,\varepsilon/2` and
:math:`\varepsilon_{dev} = \varepsilon - \varepsilon_{vol} I`, so that
:math:`\sigma = \partial_\varepsilon W + \partial_{\dot\varepsilon}\Phi` is the bracket of
Eq. 5. A time step of the variational update minimises, over the nodal displacements,

.. math:: I_n(u) = \sum_e A_e \big[W(\varepsilon_e) + \Delta t\,
          \Phi((\varepsilon_e - \varepsilon_{e,n})/\Delta t)\big].

Strains are carried in engineering Voigt form ``g = (e11, e22, 2 e12)``, shape
``(3, n_elems)``; an element's dofs are ``(ux0, uy0, ux1, uy1, ux2, uy2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = [
    "CSTMesh",
    "ElementProperties",
    "GradientTerm",
    "SparsityPattern",
    "dissipation_density",
    "energy_density",
    "make_psd",
    "stress_and_tangent",
]


@dataclass(frozen=True)
class CSTMesh:
    """Linear triangles with their constant shape-function gradients.

    Attributes
    ----------
    p
        Node coordinates, shape ``(2, n_nodes)`` [m].
    t
        Triangles, shape ``(3, n_elems)``, counter-clockwise.
    area
        Element areas ``A_e``, shape ``(n_elems,)`` [m^2].
    bx, by
        Shape-function gradients ``dN_i/dx``, ``dN_i/dy``, shape ``(3, n_elems)`` [1/m].
    dofs
        Global dofs of each element, shape ``(6, n_elems)``.
    sites
        Where the scene's selectors (designs, regions, impact, monitors) are evaluated per
        element, shape ``(2, n_elems)`` [m]: on a lattice of cells the centroid of the
        element's repeating unit (:mod:`continuum.lattice`); ``None``: the element's own
        centroid (:attr:`selection_points`).
    """

    p: NDArray
    t: NDArray
    area: NDArray
    bx: NDArray
    by: NDArray
    dofs: NDArray
    sites: NDArray | None = None

    @classmethod
    def from_arrays(cls, p: NDArray, t: NDArray, sites: NDArray | None = None) -> CSTMesh:
        """Build from nodes and triangles (and selector sites); orients every triangle CCW."""
        p = np.ascontiguousarray(p, dtype=float)
        t = np.ascontiguousarray(t, dtype=np.int64)
        if p.ndim != 2 or p.shape[0] != 2:
            raise ValueError(f"mesh nodes: expected shape (2, n_nodes), got {p.shape}")
        if t.ndim != 2 or t.shape[0] != 3:
            raise ValueError(f"mesh triangles: expected shape (3, n_elems), got {t.shape}")
        x, y = p[0][t], p[1][t]
        det = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
        flip = det < 0
        if np.any(flip):
            t = t.copy()
            t[[1, 2]] = np.where(flip, t[[2, 1]], t[[1, 2]])
            x, y = p[0][t], p[1][t]
            det = np.abs(det)
        if np.any(det <= 0):
            raise ValueError(f"mesh: {int(np.sum(det <= 0))} degenerate triangles (zero area)")
        # dN_i/dx = (y_j - y_k) / (2A), dN_i/dy = (x_k - x_j) / (2A), (i, j, k) cyclic
        bx = np.stack([y[1] - y[2], y[2] - y[0], y[0] - y[1]]) / det
        by = np.stack([x[2] - x[1], x[0] - x[2], x[1] - x[0]]) / det
        dofs = np.empty((6, t.shape[1]), dtype=np.int64)
        dofs[0::2] = 2 * t
        dofs[1::2] = 2 * t + 1
        if sites is not None:
            sites = np.ascontiguousarray(sites, dtype=float)
            if sites.shape != (2, t.shape[1]):
                raise ValueError(f"mesh sites: expected shape (2, {t.shape[1]}), got {sites.shape}")
        return cls(p=p, t=t, area=0.5 * det, bx=bx, by=by, dofs=dofs, sites=sites)

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.p.shape[1])

    @property
    def n_elems(self) -> int:
        """Number of triangles."""
        return int(self.t.shape[1])

    @property
    def centroids(self) -> NDArray:
        """Element centroids, shape ``(2, n_elems)`` [m]."""
        return self.p[:, self.t].mean(axis=1)

    @property
    def selection_points(self) -> NDArray:
        """Per element, the point at which selectors are evaluated (:attr:`sites`), ``(2, n)``."""
        return self.centroids if self.sites is None else self.sites

    @property
    def is_lattice(self) -> bool:
        """Whether the elements are a lattice's cells (selected by their unit's centroid)."""
        return self.sites is not None

    def strain(self, u: NDArray) -> NDArray:
        """Engineering strain ``(e11, e22, 2 e12)`` of nodal displacements ``u`` (2 n_nodes,)."""
        ux = u[0::2][self.t]
        uy = u[1::2][self.t]
        return np.stack(
            [
                np.einsum("ie,ie->e", self.bx, ux),
                np.einsum("ie,ie->e", self.by, uy),
                np.einsum("ie,ie->e", self.by, ux) + np.einsum("ie,ie->e", self.bx, uy),
            ]
        )

    def bmatrix(self) -> NDArray:
        """Strain-displacement matrices ``B``, shape ``(3, 6, n_elems)``: ``g = B u_e``."""
        b = np.zeros((3, 6, self.n_elems))
        b[0, 0::2] = self.bx
        b[1, 1::2] = self.by
        b[2, 0::2] = self.by
        b[2, 1::2] = self.bx
        return b


@dataclass(frozen=True)
class GradientTerm:
    """Per-element data of the micromorphic term (:func:`continuum.gradient.gradient_term`).

    Attributes
    ----------
    length
        The length ``ell`` [m] (one value for the structure).
    penalty
        ``kappa`` (dimensionless).
    lam
        Gradient modulus ``lambda_e = 6 c2 ell^2``, shape ``(n_elems,)`` [Pa m^2].
    H
        Coupling penalty ``H_e``, shape ``(n_elems,)`` [Pa].
    """

    length: float
    penalty: float
    lam: NDArray
    H: NDArray


@dataclass(frozen=True)
class ElementProperties:
    """Per-element material data of Eq. 5.

    Attributes
    ----------
    coeffs
        Double-well coefficients ``c_k`` for ``k = 2..n``, shape ``(n - 1, n_elems)`` [Pa].
    mu
        Shear stiffness, shape ``(n_elems,)`` [Pa].
    beta
        Viscosity, shape ``(n_elems,)`` [Pa s].
    eps_open
        Open-well strain of each element's design (0 for monostable), ``(n_elems,)``.
    rho
        Mass density per element [kg/m^3], ``(n_elems,)``; ``None``: 0 (overdamped).
    gradient
        The micromorphic length term (:mod:`continuum.gradient`); ``None``: Eq. 5 as in
        the paper (no auxiliary field is built).
    """

    coeffs: NDArray
    mu: NDArray
    beta: NDArray
    eps_open: NDArray
    rho: NDArray | None = None
    gradient: GradientTerm | None = None

    def chi(self, ev: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``chi, chi', chi''`` at per-element volumetric strains ``ev`` (Horner, vectorised)."""
        n_pow = self.coeffs.shape[0]
        c0 = np.zeros_like(ev)
        c1 = np.zeros_like(ev)
        c2 = np.zeros_like(ev)
        for i in range(n_pow - 1, -1, -1):
            k = i + 2
            ck = self.coeffs[i]
            c0 = (c0 + ck) * ev
            c1 = c1 * ev + k * ck
            c2 = c2 * ev + k * (k - 1) * ck
        return c0 * ev, c1 * ev, c2


def _vol_dev(g: NDArray) -> tuple[NDArray, NDArray]:
    ev = 0.5 * (g[0] + g[1])
    dd = 0.5 * (g[0] - g[1]) ** 2 + 0.5 * g[2] ** 2  # eps_dev : eps_dev
    return ev, dd


def energy_density(props: ElementProperties, g: NDArray) -> NDArray:
    r"""Stored energy per area :math:`W = 3\chi(e_{vol}) + \tfrac38\mu\,e_{dev}:e_{dev}` [Pa].

    Parameters
    ----------
    props
        Element properties.
    g
        Engineering strains ``(e11, e22, 2 e12)``, shape ``(3, n_elems)``.

    Returns
    -------
    NDArray
        ``W`` per element, ``(n_elems,)`` [Pa].

    Examples
    --------
    >>> import numpy as np
    >>> props = ElementProperties(np.array([[1.0], [0.0], [0.0]]), np.array([8.0]),
    ...                           np.array([0.0]), np.array([0.0]))
    >>> float(energy_density(props, np.array([[0.1], [0.1], [0.0]]))[0])  # 3 * 0.1^2
    0.030000000000000006
    """
    ev, dd = _vol_dev(g)
    chi = props.chi(ev)[0]
    return 3.0 * chi + 0.375 * props.mu * dd


def dissipation_density(props: ElementProperties, dg: NDArray, dt: float) -> NDArray:
    r"""Incremental dissipation :math:`\Delta t\,\Phi(\Delta\varepsilon/\Delta t)` per area [Pa].

    ``dg`` is the strain increment over the step (engineering Voigt, ``(3, n_elems)``).
    """
    tr = dg[0] + dg[1]
    dd = dg[0] ** 2 + dg[1] ** 2 + 0.5 * dg[2] ** 2  # d : d
    return (3.0 / 16.0) * props.beta / dt * (tr**2 + 2.0 * dd)


def stress_and_tangent(
    props: ElementProperties, g: NDArray, dg: NDArray, dt: float
) -> tuple[NDArray, NDArray]:
    r"""Derivatives of :math:`W(g) + \Delta t\,\Phi(\Delta g/\Delta t)` with respect to ``g``.

    Returns
    -------
    s
        Generalised stress ``(sigma11, sigma22, sigma12)``, shape ``(3, n_elems)`` [Pa]:
        the bracket of Eq. 5, with the rate ``dg/dt``.
    D
        Tangent ``d s / d g``, shape ``(3, 3, n_elems)`` [Pa]. Indefinite where
        ``3 chi'' + 3 beta/dt < 0`` (inside the spinodal region at small ``beta/dt``).
    """
    ev = 0.5 * (g[0] + g[1])
    _, dchi, d2chi = props.chi(ev)
    mu = props.mu
    vd = (3.0 / 8.0) * props.beta / dt  # (3/8) beta/dt
    a = 0.375 * mu * (g[0] - g[1])  # (3/4) mu (e11 - ev)
    trd = dg[0] + dg[1]
    s = np.empty_like(g)
    s[0] = 1.5 * dchi + a + vd * (2.0 * dg[0] + trd)
    s[1] = 1.5 * dchi - a + vd * (2.0 * dg[1] + trd)
    s[2] = 0.375 * mu * g[2] + vd * dg[2]
    D = np.zeros((3, 3, g.shape[1]))
    vol = 0.75 * d2chi
    D[0, 0] = vol + 0.375 * mu + 3.0 * vd
    D[1, 1] = D[0, 0]
    D[0, 1] = vol - 0.375 * mu + vd
    D[1, 0] = D[0, 1]
    D[2, 2] = 0.375 * mu + vd
    return s, D


def make_psd(D: NDArray, floor: NDArray) -> NDArray:
    """Positive-definite modification of element tangents: eigenvalues below ``floor`` raised.

    Parameters
    ----------
    D
        Symmetric tangents, shape ``(3, 3, n_elems)``.
    floor
        Smallest eigenvalue kept per element, shape ``(n_elems,)`` (> 0).

    Returns
    -------
    NDArray
        ``V max(lam, floor) V^T``; ``D`` itself where it is already above the floor.
    """
    lam, vec = np.linalg.eigh(np.moveaxis(D, -1, 0))
    bad = lam < floor[:, None]
    if not np.any(bad):
        return D
    lam = np.where(bad, np.maximum(np.abs(lam), floor[:, None]), lam)
    Dm = np.einsum("eij,ej,ekj->eik", vec, lam, vec)
    return np.moveaxis(Dm, 0, -1)


class SparsityPattern:
    """The fixed CSR pattern of a mesh's stiffness, computed once; assembly is a bincount.

    Dofs listed in ``fixed`` are eliminated (their rows and columns dropped); the
    remaining dofs are renumbered ``0..n_free-1`` in increasing order.

    Parameters
    ----------
    dofs
        Element dofs, shape ``(n_el_dofs, n_elems)`` (6 for a CST; 9 with the
        micromorphic field).
    n_dofs
        Total number of dofs.
    fixed
        Dofs to eliminate (the rigid-body supports).
    """

    def __init__(self, dofs: NDArray, n_dofs: int, fixed: NDArray | None = None) -> None:
        fixed = np.zeros(0, dtype=np.int64) if fixed is None else np.asarray(fixed, np.int64)
        free_mask = np.ones(n_dofs, dtype=bool)
        free_mask[fixed] = False
        self.free = np.flatnonzero(free_mask)
        self.n_free = int(self.free.size)
        renum = np.full(n_dofs, -1, dtype=np.int64)
        renum[self.free] = np.arange(self.n_free)
        self.renum = renum
        nd = dofs.shape[0]
        self._nd = nd
        ld = renum[dofs]  # (nd, n_elems), -1 where fixed
        rows = np.broadcast_to(ld[:, None, :], (nd, nd, ld.shape[1])).reshape(-1)
        cols = np.broadcast_to(ld[None, :, :], (nd, nd, ld.shape[1])).reshape(-1)
        keep = (rows >= 0) & (cols >= 0)
        self._keep = keep
        key = rows[keep] * self.n_free + cols[keep]
        ukey, inv = np.unique(key, return_inverse=True)
        self._map = inv
        self.indices = (ukey % self.n_free).astype(np.int32)
        urow = ukey // self.n_free
        self.indptr = np.searchsorted(urow, np.arange(self.n_free + 1)).astype(np.int32)
        self.nnz = int(ukey.size)
        self._dof_rows = ld.reshape(-1)
        self._dof_keep = self._dof_rows >= 0

    def block_map(self, k: int) -> tuple[NDArray, NDArray]:
        """Where the leading ``k x k`` block of each element matrix lands in ``data``.

        Returns ``(keep, pos)``: for ``ke`` of shape ``(k, k, n_elems)``,
        ``bincount(pos, ke.reshape(-1)[keep], minlength=nnz)`` adds it to a matrix's data.
        """
        pos = np.full(self._keep.size, -1, dtype=np.int64)
        pos[self._keep] = self._map
        pos = pos.reshape(self._nd, self._nd, -1)[:k, :k].reshape(-1)
        keep = pos >= 0
        return keep, pos[keep]

    def data(self, ke: NDArray) -> NDArray:
        """The CSR data of element matrices ``ke`` (nd, nd, n_elems)."""
        return np.bincount(self._map, weights=ke.reshape(-1)[self._keep], minlength=self.nnz)

    def from_data(self, data: NDArray) -> sp.csr_matrix:
        """A CSR matrix on this pattern with the given data."""
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_free, self.n_free))

    def matrix(self, ke: NDArray, diag: NDArray | None = None) -> sp.csr_matrix:
        """Assemble element matrices ``ke`` (nd, nd, n_elems) (+ a diagonal over all dofs)."""
        data = np.bincount(self._map, weights=ke.reshape(-1)[self._keep], minlength=self.nnz)
        k = sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_free, self.n_free))
        if diag is not None:
            k = k + sp.diags(diag[self.free])
        return k

    def vector(self, fe: NDArray) -> NDArray:
        """Assemble element vectors ``fe`` (nd, n_elems) into the free dofs."""
        return np.bincount(
            self._dof_rows[self._dof_keep],
            weights=fe.reshape(-1)[self._dof_keep],
            minlength=self.n_free,
        )
