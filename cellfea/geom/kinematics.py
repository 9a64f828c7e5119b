r"""Rigid-unit compatibility of a periodic cut pattern (pins and rigid pieces).

Idealise the hinges of a :class:`~cellfea.geom.pattern.CutPattern` as pins and its pieces
as rigid. Piece ``k`` moves as ``X -> z_k X + w_k`` (complex numbers, ``|z_k| = 1``)
and the lattice as ``Fbar = lam I``, ``lam = 1 + eps``. A pin joining piece ``a`` at
``X`` to the image of piece ``b`` shifted by ``S`` requires

.. math:: z_a X + w_a - z_b (X - S) - w_b - \lambda S = 0,

which is *linear* in ``u = (lam, z, w)``: ``M u = 0`` with a complex matrix ``M`` (one
row per pin, :func:`pin_matrix`). The only nonlinearity is ``|z_k| = 1``.

Two tools follow.

- **Exact classification** (:func:`classify`). The scaling ``u0 = (1, 1, ..., 0)``
  always solves ``M u = 0`` (the closed state, magnified). If the null space of ``M``
  (with ``w_0 = 0`` fixed) is ``u0`` alone, the pattern is a *frame*. If it has complex
  dimension 2, ``u = lam (u0 + s v)`` and ``|z_k| = 1`` requires
  ``|1 + s v_k| = 1 / lam`` for every piece. Subtracting piece 0's condition gives
  circles through ``s = 0``; under ``q = 1 / s`` they become the lines

  .. math:: 2\,\mathrm{Re}(\bar q\, d_k) + e_k = 0, \qquad
            d_k = v_k - v_0,\quad e_k = |v_k|^2 - |v_0|^2 .

  One common point ``q`` (rank 2, consistent): exactly two states, closed and open at
  ``lam_s = 1 / |1 + v_0 / q|`` (a *bistable candidate*); a common line: a
  *mechanism*; no common point: a *frame*. Two pieces give one line: never bistable.
- **Frustration** (:func:`frustration`). For a given eps, the least-squares hinge
  mismatch ``g(eps) = min_{theta, w} sum_h |r_h|^2 / (n_h A_cell)`` (dimensionless;
  ``A_cell`` the cell area). The translations enter linearly and are projected out,
  leaving a small nonlinear least-squares problem in the rotations, solved from
  several starts. ``g`` is zero at compatible states and its maximum between the
  closed and open states measures how much the ligaments must stretch (the barrier).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from cellfea.geom.pattern import CutPattern

logger = logging.getLogger(__name__)

__all__ = [
    "Compatibility",
    "RigidState",
    "classify",
    "clip_polygon",
    "frustration",
    "frustration_curve",
    "hinge_strain",
    "near_states",
    "overlap_area",
    "pin_matrix",
    "pin_residual",
    "polygon_area",
]


@dataclass(frozen=True)
class RigidState:
    """A configuration of the rigid-unit model.

    Attributes
    ----------
    lam
        Lattice stretch ``1 + eps``.
    theta
        Piece rotations [rad], shape ``(n_pieces,)``.
    w
        Piece translations (complex) [m], shape ``(n_pieces,)``, ``w[0] = 0``.
    mismatch
        ``g``: mean squared pin mismatch over the cell area (0 for a compatible state).
    """

    lam: float
    theta: NDArray
    w: NDArray
    mismatch: float = 0.0

    @property
    def eps(self) -> float:
        """Volumetric strain ``lam - 1``."""
        return float(self.lam - 1.0)

    @property
    def z(self) -> NDArray:
        """Unit complex rotations ``exp(i theta)``."""
        return np.exp(1j * np.asarray(self.theta))


@dataclass(frozen=True)
class Compatibility:
    """Result of :func:`classify`.

    Attributes
    ----------
    kind
        ``"frame"``, ``"mechanism"`` or ``"bistable"`` (a bistable candidate: exactly
        the closed state and one more isolated state).
    nullity
        Complex dimension of the pin system's null space (``w_0 = 0`` fixed).
    states
        The compatible states other than the closed one (for ``"bistable"``: one).
    """

    kind: str
    nullity: int
    states: tuple[RigidState, ...] = ()

    @property
    def eps_states(self) -> tuple[float, ...]:
        """Volumetric strains of the non-closed compatible states."""
        return tuple(s.eps for s in self.states)


def pin_matrix(pattern: CutPattern) -> NDArray:
    """Complex pin matrix ``M`` with ``M @ (lam, z_0.., w_0..) = pin residuals``.

    Parameters
    ----------
    pattern
        The cut pattern.

    Returns
    -------
    NDArray
        Shape ``(n_hinges, 1 + 2 n_pieces)``, complex; columns ``lam, z_k, w_k``.
    """
    n = pattern.n_pieces
    M = np.zeros((len(pattern.hinges), 1 + 2 * n), dtype=complex)
    for i, h in enumerate(pattern.hinges):
        X = complex(*h.point)
        S = pattern.shift_vector(h.shift)
        M[i, 0] -= S
        M[i, 1 + h.piece_a] += X
        M[i, 1 + h.piece_b] -= X - S
        M[i, 1 + n + h.piece_a] += 1.0
        M[i, 1 + n + h.piece_b] -= 1.0
    return M


def pin_residual(pattern: CutPattern, lam: float, theta: NDArray, w: NDArray) -> NDArray:
    """Pin mismatch ``z_a X + w_a - z_b (X - S) - w_b - lam S`` at each hinge [m].

    Parameters
    ----------
    pattern
        The cut pattern.
    lam
        Lattice stretch.
    theta
        Rotations [rad], shape ``(n_pieces,)``.
    w
        Translations (complex) [m], shape ``(n_pieces,)``.

    Returns
    -------
    NDArray
        Complex, shape ``(n_hinges,)``.
    """
    u = np.concatenate(([lam], np.exp(1j * np.asarray(theta, dtype=float)), np.asarray(w)))
    return pin_matrix(pattern) @ u


def _projector_basis(Aw: NDArray) -> NDArray:
    """Orthonormal basis of the range of the translation columns."""
    if Aw.shape[1] == 0:
        return np.zeros((Aw.shape[0], 0), dtype=complex)
    U, sv, _ = np.linalg.svd(Aw, full_matrices=False)
    rank = int(np.sum(sv > 1e-12 * max(sv.max(), 1.0)))
    return U[:, :rank]


def _solve_rotations(
    Mz: NDArray, Ms: NDArray, Q: NDArray, lam: float, theta0: NDArray
) -> tuple[NDArray, float]:
    """Minimise ``|P (Mz z + lam Ms)|^2`` over rotations from one start."""

    def proj(r: NDArray) -> NDArray:
        return r - Q @ (Q.conj().T @ r)

    PMz = proj(Mz)
    Pb = proj(lam * Ms)

    def fun(th: NDArray) -> NDArray:
        r = PMz @ np.exp(1j * th) + Pb
        return np.concatenate((r.real, r.imag))

    def jac(th: NDArray) -> NDArray:
        J = PMz * (1j * np.exp(1j * th))[None, :]
        return np.vstack((J.real, J.imag))

    res = least_squares(fun, theta0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return res.x, float(np.sum(res.fun**2))


def frustration(
    pattern: CutPattern,
    eps: float,
    theta0: NDArray | None = None,
    n_starts: int = 12,
    seed: int = 0,
) -> RigidState:
    r"""Least-squares hinge mismatch ``g(eps)`` and its minimising configuration.

    .. math:: g(\varepsilon) = \min_{\theta, w} \frac{1}{n_h A_{cell}}
              \sum_h |z_a X_h + w_a - z_b (X_h - S_h) - w_b - \lambda S_h|^2

    Parameters
    ----------
    pattern
        The cut pattern.
    eps
        Volumetric strain, ``lam = 1 + eps``.
    theta0
        A start for the rotations (e.g. the previous point of a sweep); the closed
        state, its negative sense and ``n_starts`` seeded random starts are tried too.
    n_starts
        Random starts.
    seed
        Seed of ``np.random.default_rng``.

    Returns
    -------
    RigidState
        The best configuration found, ``mismatch = g``.
    """
    lam = 1.0 + float(eps)
    n = pattern.n_pieces
    M = pin_matrix(pattern)
    Ms, Mz, Mw = M[:, 0], M[:, 1 : 1 + n], M[:, 2 + n :]
    Q = _projector_basis(Mw)
    rng = np.random.default_rng(seed)
    starts = [np.zeros(n)]
    if theta0 is not None:
        starts.insert(0, np.asarray(theta0, dtype=float))
    starts += [rng.uniform(-np.pi, np.pi, n) for _ in range(n_starts)]
    best_th, best_f = starts[0], np.inf
    for th0 in starts:
        th, f = _solve_rotations(Mz, Ms, Q, lam, th0)
        if f < best_f - 1e-18:
            best_th, best_f = th, f
    z = np.exp(1j * best_th)
    b = Mz @ z + lam * Ms
    w = np.zeros(n, dtype=complex)
    if Mw.shape[1]:
        w[1:] = np.linalg.lstsq(Mw, -b, rcond=None)[0]
    th = np.angle(np.exp(1j * best_th))
    g = best_f / (max(len(pattern.hinges), 1) * pattern.cell_area)
    return RigidState(lam, th, w, float(g))


def frustration_curve(
    pattern: CutPattern, eps: NDArray, n_starts: int = 12, seed: int = 0
) -> tuple[NDArray, tuple[RigidState, ...]]:
    """``g`` along a strain path, continuing each point from the previous one.

    Parameters
    ----------
    pattern
        The cut pattern.
    eps
        Strains, shape ``(n,)``.
    n_starts, seed
        Random starts per point (see :func:`frustration`).

    Returns
    -------
    g
        Shape ``(n,)``.
    states
        The minimisers.
    """
    out: list[RigidState] = []
    prev = None
    for e in np.asarray(eps, dtype=float):
        st = frustration(pattern, float(e), theta0=prev, n_starts=n_starts, seed=seed)
        out.append(st)
        prev = st.theta
    return np.array([s.mismatch for s in out]), tuple(out)


def _state_from_s(pattern: CutPattern, v: NDArray, s: complex) -> RigidState:
    n = pattern.n_pieces
    vz, vw = v[1 : 1 + n], v[1 + n :]
    lam = float(1.0 / abs(1.0 + s * vz[0]))
    z = lam * (1.0 + s * vz)
    w = lam * s * vw
    g = float(np.sum(np.abs(pin_residual(pattern, lam, np.angle(z), w)) ** 2))
    return RigidState(lam, np.angle(z), w, g / (len(pattern.hinges) * pattern.cell_area))


def classify(pattern: CutPattern, rtol: float = 1e-9) -> Compatibility:
    """Classify a pin-jointed pattern as frame, mechanism or bistable candidate.

    Exact linear algebra on :func:`pin_matrix` (see the module docstring). Null spaces
    of dimension above 2 are reported as mechanisms (they have a continuous family of
    states at fixed eps, or more than one line).

    Parameters
    ----------
    pattern
        The cut pattern.
    rtol
        Relative tolerance for singular values (null space) and for the consistency
        of the circle intersection.

    Returns
    -------
    Compatibility
        Kind, nullity and, for a bistable candidate, the open state.

    Examples
    --------
    >>> from cellfea.geom.pattern import bistable_supercell
    >>> c = classify(bistable_supercell())
    >>> c.kind, round(c.eps_states[0], 12)
    ('bistable', 0.25)
    """
    n = pattern.n_pieces
    M = pin_matrix(pattern)
    keep = np.r_[0 : 1 + n, 2 + n : 1 + 2 * n]  # drop w_0 (gauge)
    Mr = M[:, keep]
    scale = max(np.abs(Mr).max(), 1e-300)
    _, sv, Vh = np.linalg.svd(Mr / scale)
    sv_full = np.zeros(Mr.shape[1])
    sv_full[: len(sv)] = sv
    null = Vh.conj().T[:, sv_full <= rtol]
    nullity = null.shape[1]
    logger.debug("pin system %s: nullity %d, singular values %s", Mr.shape, nullity, sv)
    if nullity <= 1:
        return Compatibility("frame", nullity)
    if nullity > 2:
        return Compatibility("mechanism", nullity)
    # the null vector with lam-component 0
    c = null[0, :]
    coef = np.array([c[1], -c[0]]) if abs(c[0]) + abs(c[1]) > 0 else np.array([1.0, 0.0])
    v_r = null @ coef
    v = np.zeros(1 + 2 * n, dtype=complex)
    v[keep] = v_r
    v = v / np.abs(v[1 : 1 + n]).max() if np.abs(v[1 : 1 + n]).max() > 0 else v
    vz = v[1 : 1 + n]
    d = vz[1:] - vz[0]
    e = np.abs(vz[1:]) ** 2 - np.abs(vz[0]) ** 2
    B = np.column_stack((d.real, d.imag))
    rhs = -0.5 * e
    sb = np.linalg.svd(B, compute_uv=False) if B.size else np.zeros(0)
    rank = int(np.sum(sb > rtol * max(sb.max() if sb.size else 0.0, 1e-300)))
    if rank == 0:
        return Compatibility("mechanism", nullity)
    q_vec, *_ = np.linalg.lstsq(B, rhs, rcond=None)
    resid = float(np.abs(B @ q_vec - rhs).max()) if B.size else 0.0
    consistent = resid <= 1e-7 * max(np.abs(rhs).max(), np.abs(B).max(), 1e-300)
    if rank == 1:
        return Compatibility("mechanism" if consistent else "frame", nullity)
    if not consistent:
        return Compatibility("frame", nullity)
    q = complex(q_vec[0], q_vec[1])
    if abs(q) < 1e-14:
        return Compatibility("frame", nullity)
    state = _state_from_s(pattern, v, 1.0 / q)
    logger.info("bistable candidate: eps_s = %.6f, mismatch %.3g", state.eps, state.mismatch)
    return Compatibility("bistable", nullity, (state,))


def near_states(
    pattern: CutPattern, eps_max: float = 0.6, n_eps: int = 61, n_starts: int = 6
) -> tuple[RigidState, ...]:
    """Local minima of the frustration ``g(eps)`` for ``0 < eps <= eps_max``.

    A near-compatible state (small but nonzero ``g``) is what a slightly detuned
    design has instead of an exact open state; compliant ligaments absorb the
    mismatch, so FEA may still find an open well there.

    Parameters
    ----------
    pattern
        The cut pattern.
    eps_max, n_eps
        Scan ``eps`` on ``linspace(0, eps_max, n_eps)``.
    n_starts
        Random starts per scan point.

    Returns
    -------
    tuple of RigidState
        The minima, refined by golden-section search on the bracketing interval.
    """
    from scipy.optimize import minimize_scalar

    eps = np.linspace(0.0, eps_max, n_eps)
    g, states = frustration_curve(pattern, eps, n_starts=n_starts)
    out = []
    for k in range(1, n_eps - 1):
        if g[k] < g[k - 1] and g[k] <= g[k + 1]:
            th0 = states[k].theta

            def gk(e: float, th0: NDArray = th0) -> float:
                return frustration(pattern, e, theta0=th0, n_starts=0).mismatch

            r = minimize_scalar(
                gk, bracket=(eps[k - 1], eps[k], eps[k + 1]), method="brent", tol=1e-10
            )
            out.append(frustration(pattern, float(r.x), theta0=th0, n_starts=0))
    return tuple(out)


def clip_polygon(subject: list[complex], clipper: NDArray) -> list[complex]:
    """Sutherland-Hodgman: part of a polygon inside a convex CCW polygon."""
    out = list(subject)
    n = len(clipper)
    for i in range(n):
        a, b = clipper[i], clipper[(i + 1) % n]
        inp, out = out, []
        if not inp:
            break

        def side(p: complex, a: complex = a, b: complex = b) -> float:
            return ((p - a) * (b - a).conjugate()).imag

        for j in range(len(inp)):
            p, q = inp[j], inp[(j + 1) % len(inp)]
            sp, sq = side(p), side(q)
            if sq >= 0:
                if sp < 0:
                    out.append(p + (q - p) * sp / (sp - sq))
                out.append(q)
            elif sp >= 0:
                out.append(p + (q - p) * sp / (sp - sq))
    return out


def polygon_area(poly: list[complex]) -> float:
    """Signed area of a polygon (complex vertices; positive when CCW), 0 below 3 vertices."""
    if len(poly) < 3:
        return 0.0
    z = np.asarray(poly)
    return 0.5 * float(np.sum((z.conjugate() * np.roll(z, -1)).imag))


def overlap_area(pattern: CutPattern, state: RigidState) -> float:
    """Total area where rigid pieces (convex polygons) overlap in a state [m^2].

    Counts each overlapping pair of pieces once, including lattice images (offsets
    ``-1..1``). The as-cut state has none; an open state with overlap cannot be
    reached by the real sheet unless notches remove that material.

    Parameters
    ----------
    pattern
        The cut pattern (convex pieces).
    state
        A configuration.

    Returns
    -------
    float
        Overlap area per cell [m^2].
    """
    polys = [
        state.z[k] * np.array([complex(*v) for v in pc.vertices]) + state.w[k]
        for k, pc in enumerate(pattern.pieces)
    ]
    total = 0.0
    for k in range(len(polys)):
        for m in range(len(polys)):
            for n1 in (-1, 0, 1):
                for n2 in (-1, 0, 1):
                    if (m, n1, n2) <= (k, 0, 0):  # each unordered pair once
                        continue
                    S = state.lam * pattern.shift_vector((n1, n2))
                    total += polygon_area(clip_polygon(list(polys[k]), polys[m] + S))
    return total


def hinge_strain(rotation: NDArray, b: float, c: float) -> NDArray:
    r"""Peak bending strain of a ligament of length ``b``, thickness ``c``.

    .. math:: \varepsilon_{max} \approx \frac{c\,|\psi|}{2 b}

    Parameters
    ----------
    rotation
        Relative hinge rotation ``psi`` [rad].
    b, c
        Ligament length and thickness [m].

    Returns
    -------
    NDArray
        Surface strain of the uniformly bent strip.

    Examples
    --------
    >>> float(hinge_strain(np.array(1.0), b=0.1, c=0.025))
    0.125
    """
    return c * np.abs(np.asarray(rotation)) / (2.0 * b)
