r"""Penalty and gap kernels of the node-to-segment contact of :mod:`cellfea.fe.contact`.

Pure vectorised functions of current positions, the batch (one column per slave-segment
pair) on the last axis. For a slave :math:`\mathbf x_s` and a segment
:math:`\mathbf x_1 \to \mathbf x_2` with :math:`\mathbf d = \mathbf x_s - \mathbf x_1`,
:math:`\mathbf t = \mathbf x_2 - \mathbf x_1`, the signed gap is
:math:`g = (d_x t_y - d_y t_x)/|\mathbf t|` (:func:`gap_derivatives`), or
:math:`g = -|\mathbf x_s - \mathbf x_{end}|` past a segment end (:func:`vertex_gap`); the
penalty :math:`\phi(-g)` (:func:`penalty`) is weighted by the slave's tributary length and,
just past a free end of a face, faded out over :data:`END_FADE` segment lengths
(:func:`fade`). Gradients are ``(2, 3, k)`` and Hessians ``(2, 3, 2, 3, k)`` over the nodes
(slave, segment start, segment end).
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "END_FADE",
    "face_penetration",
    "fade",
    "gap_derivatives",
    "penalty",
    "penalty_derivatives",
    "penalty_energy",
    "vertex_gap",
    "xi_derivatives",
]

logger = logging.getLogger(__name__)

END_FADE = 0.15  # past a free end, contact fades out over this many segment lengths


def _to_nodes(f_d: NDArray, f_t: NDArray, H_dt: NDArray, H_tt: NDArray):
    """Gradient and Hessian over the nodes (slave, x1, x2) from derivatives in d and t.

    For ``f(d, t)`` with ``d = x_s - x1``, ``t = x2 - x1``: gradient ``(2, 3, k)`` and
    Hessian ``(2, 3, 2, 3, k)``; ``H_dd = 0`` in both uses (the gap and the segment
    coordinate are linear in ``d``).
    """
    grad = np.stack([f_d, -f_d - f_t, f_t], axis=1)
    cd = np.array([1.0, -1.0, 0.0])
    ct = np.array([0.0, -1.0, 1.0])
    hess = (
        np.einsum("a,b,ijk->iajbk", cd, ct, H_dt)
        + np.einsum("a,b,jik->iajbk", ct, cd, H_dt)
        + np.einsum("a,b,ijk->iajbk", ct, ct, H_tt)
    )
    return grad, hess


def gap_derivatives(d: NDArray, t: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Gap g(d, t) = (d_x t_y - d_y t_x)/|t| and its derivatives, batch axis last."""
    m = np.sqrt(t[0] ** 2 + t[1] ** 2)
    c = d[0] * t[1] - d[1] * t[0]
    g = c / m
    g_d = np.stack([t[1], -t[0]]) / m
    e = np.stack([-d[1], d[0]])
    g_t = e / m - c * t / m**3
    m3 = m**3
    H_dt = np.stack(
        [
            np.stack([-t[0] * t[1] / m3, 1.0 / m - t[1] ** 2 / m3]),
            np.stack([-1.0 / m + t[0] ** 2 / m3, t[0] * t[1] / m3]),
        ]
    )
    eye = np.eye(2)[:, :, None]
    H_tt = (
        -(np.einsum("ik,jk->ijk", e, t) + np.einsum("ik,jk->ijk", t, e)) / m3
        - c * eye / m3
        + 3.0 * c * np.einsum("ik,jk->ijk", t, t) / m**5
    )
    grad, hess = _to_nodes(g_d, g_t, H_dt, H_tt)
    return g, grad, hess, m


def xi_derivatives(d: NDArray, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Segment coordinate ``xi = d.t / t.t`` and its derivatives over (slave, x1, x2)."""
    tt = np.sum(t * t, axis=0)
    dt = np.sum(d * t, axis=0)
    xi = dt / tt
    x_d = t / tt
    x_t = d / tt - 2.0 * dt * t / tt**2
    eye = np.eye(2)[:, :, None]
    tt_ = np.einsum("ik,jk->ijk", t, t)
    H_dt = eye / tt - 2.0 * tt_ / tt**2
    H_tt = (
        -2.0 * (np.einsum("ik,jk->ijk", d, t) + np.einsum("ik,jk->ijk", t, d)) / tt**2
        - 2.0 * dt * eye / tt**2
        + 8.0 * dt * tt_ / tt**3
    )
    grad, hess = _to_nodes(x_d, x_t, H_dt, H_tt)
    return xi, grad, hess


def vertex_gap(dv: NDArray, end: int) -> tuple[NDArray, NDArray, NDArray]:
    """Gap ``g = -|d|``, ``d = x_s - x_end``, of a slave inside the solid beyond a segment end."""
    r = np.sqrt(np.sum(dv * dv, axis=0))
    nhat = dv / r
    g = -r
    k = dv.shape[1]
    grad = np.zeros((2, 3, k))
    grad[:, 0] = -nhat
    grad[:, end] = nhat
    H = -(np.eye(2)[:, :, None] - np.einsum("ik,jk->ijk", nhat, nhat)) / r
    hess = np.zeros((2, 3, 2, 3, k))
    hess[:, 0, :, 0] = H
    hess[:, end, :, end] = H
    hess[:, 0, :, end] = -H
    hess[:, end, :, 0] = -H
    return g, grad, hess


def penalty(p: NDArray, kappa: float, gap_max: float) -> tuple[NDArray, NDArray, NDArray]:
    r"""Penalty energy per tributary length of a penetration ``p = -g >= 0`` and its derivatives.

    .. math:: \phi(p) = \tfrac{\kappa}{2} p^2 \quad (p \le p_1 = g_{max}/2),

    then a cubic Hermite from :math:`(\phi(p_1), \kappa p_1)` down to
    :math:`(0, 0)` at :math:`p = g_{max}`, beyond which a node is not in contact. The
    energy is C1 at the cut-off: a hard cut switched :math:`\tfrac{\kappa}{8} w g_{max}^2`
    on and off when a node far behind a face (not a real contact; real penetrations are
    orders of magnitude below ``g_max``) crossed ``g_max``, and stalled the line search.
    """
    p1 = 0.5 * gap_max
    L = gap_max - p1
    t = np.clip((p - p1) / L, 0.0, 1.0)
    E1, D1 = 0.5 * kappa * p1**2, kappa * p1
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h00_t, h10_t = 6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1
    h00_tt, h10_tt = 12 * t - 6, 6 * t - 4
    taper = p > p1
    phi = np.where(taper, E1 * h00 + L * D1 * h10, 0.5 * kappa * p**2)
    phi_p = np.where(taper, (E1 * h00_t + L * D1 * h10_t) / L, kappa * p)
    phi_pp = np.where(taper, (E1 * h00_tt + L * D1 * h10_tt) / L**2, kappa)
    phi_pp = np.where(p < gap_max, phi_pp, 0.0)
    return phi, phi_p, phi_pp


def fade(d, t, fd, dg, d2g, A, B, phi, w, grad, hess):
    """Fade the contact of slaves ``fd`` just past a free end by ``s(xi)`` (C1, in place).

    ``s = 1 - 3 u^2 + 2 u^3`` with ``u = beyond / END_FADE`` (``beyond = -xi`` or
    ``xi - 1``); the gradient and Hessian (``grad``, ``hess``, updated in place) get the
    product-rule terms of ``s(xi(x)) phi(g(x))``. Returns the faded ``phi``.
    """
    xi_f, dxi, d2xi = xi_derivatives(d[:, fd], t[:, fd])
    sgn = np.where(xi_f < 0.0, -1.0, 1.0)  # beyond = -xi or xi - 1
    u = np.where(xi_f < 0.0, -xi_f, xi_f - 1.0) / END_FADE
    sf = 1.0 - 3.0 * u**2 + 2.0 * u**3
    s1 = sgn * (-6.0 * u + 6.0 * u**2) / END_FADE  # d s / d xi
    s2 = (-6.0 + 12.0 * u) / END_FADE**2  # d2 s / d xi2
    gf, Af, Bf, phif, wf = dg[:, :, fd], A[fd], B[fd], phi[fd], w[fd]
    grad[:, :, fd] = wf * (sf * Af * gf + phif * s1 * dxi)
    cross = np.einsum("iak,jbk->iajbk", gf, dxi) + np.einsum("iak,jbk->iajbk", dxi, gf)
    hess[..., fd] = wf * (
        sf * (Bf * np.einsum("iak,jbk->iajbk", gf, gf) + Af * d2g[..., fd])
        + Af * s1 * cross
        + phif * (s2 * np.einsum("iak,jbk->iajbk", dxi, dxi) + s1 * d2xi)
    )
    phi = phi.copy()
    phi[fd] = phif * sf
    return phi


def face_penetration(g: NDArray, fd: NDArray) -> float:
    """The largest penetration ``-g`` [m] of the pairs whose slave faces its own segment.

    A pair past a free end (``fd``, faded) is penalised along the face's line, but its
    slave lies beyond the end of the face, not inside it: its line gap is not an overlap
    (on the default cell, a node past a slit's end read as 1.02 % of the kerf while its
    overlap was 3.6e-9 m), so it does not count. 0 when no pair faces its segment.
    """
    on_face = ~np.asarray(fd, dtype=bool)
    return float(np.max(-g[on_face])) if np.any(on_face) else 0.0


def penalty_derivatives(xs, v1, v2, fd, w, kappa, gap_max):
    """Energy, largest penetration, gradient and Hessian of contact pairs (columns).

    ``xs`` the slaves, ``v1, v2`` the ends of their segments (current positions), ``fd``
    the pairs past a free end (faded), ``w`` the slaves' weights. A slave whose closest
    point is a segment end has the vertex gap ``g = -|x_s - x_end|``.
    """
    d = xs - v1
    t = v2 - v1
    xi = np.sum(d * t, axis=0) / np.sum(t * t, axis=0)
    g, dg, d2g, _ = gap_derivatives(d, t)
    for end, mask in ((1, (xi < 0.0) & ~fd), (2, (xi > 1.0) & ~fd)):
        if not np.any(mask):
            continue
        ve = v1[:, mask] if end == 1 else v2[:, mask]
        gv, dgv, d2gv = vertex_gap(xs[:, mask] - ve, end)
        g[mask], dg[:, :, mask], d2g[..., mask] = gv, dgv, d2gv
    phi, phi_p, phi_pp = penalty(-g, kappa, gap_max)
    pen = face_penetration(g, fd)
    A, B = -phi_p, phi_pp  # d phi / dg, d2 phi / dg2 (p = -g)
    grad = w * A * dg
    hess = w * (B * np.einsum("iak,jbk->iajbk", dg, dg) + A * d2g)
    if np.any(fd):
        phi = fade(d, t, fd, dg, d2g, A, B, phi, w, grad, hess)
    return float(np.sum(w * phi)), pen, grad, hess


def penalty_energy(xs, v1, v2, fd, w, kappa, gap_max) -> tuple[float, float]:
    """Energy and largest penetration of contact pairs, as :func:`penalty_derivatives`.

    The gaps of :func:`gap_derivatives` and :func:`vertex_gap` and the fade of
    :func:`fade` without their derivatives (line searches).
    """
    d = xs - v1
    t = v2 - v1
    xi = np.sum(d * t, axis=0) / np.sum(t * t, axis=0)
    g = (d[0] * t[1] - d[1] * t[0]) / np.sqrt(t[0] ** 2 + t[1] ** 2)
    for end, mask in ((1, (xi < 0.0) & ~fd), (2, (xi > 1.0) & ~fd)):
        if np.any(mask):
            dv = xs[:, mask] - (v1[:, mask] if end == 1 else v2[:, mask])
            g[mask] = -np.sqrt(np.sum(dv * dv, axis=0))
    phi, _, _ = penalty(-g, kappa, gap_max)
    pen = face_penetration(g, fd)
    if np.any(fd):
        df, tf = d[:, fd], t[:, fd]
        xi_f = np.sum(df * tf, axis=0) / np.sum(tf * tf, axis=0)  # as in xi_derivatives
        u = np.where(xi_f < 0.0, -xi_f, xi_f - 1.0) / END_FADE
        sf = 1.0 - 3.0 * u**2 + 2.0 * u**3
        phi = phi.copy()
        phi[fd] = phi[fd] * sf
    return float(np.sum(w * phi)), pen
