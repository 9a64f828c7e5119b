"""Test helpers of the cell FEA.

The per-pass contact search (an oracle for the stacked search of :mod:`cellfea.fe.contact_search`)
and contact surfaces seen with all nine images.
Fixtures, because the tests import the installed package only (``--import-mode=importlib``
puts no test directory on ``sys.path``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cellfea.fe.contact_kernels import penalty_derivatives
from cellfea.fe.contact_search import (
    N_CANDIDATES,
    ContactSide,
    ContactSurface,
    closest_points,
    face_ends,
    neighbours,
    segment_normals,
    select_contacts,
)


def one_pass(side: ContactSide, X, x, Fbar, kappa: float, gap_max: float):
    """Node-to-segment search and penalty terms of one pass, on its own.

    The search of :func:`cellfea.fe.contact.contact_forces` one pass at a time, with the
    ``N_CANDIDATES`` nearest midpoints of every slave (no distance bound) and one tree per
    pass. Returns None when nothing touches, else ``(energy, penetration, ids (3, k),
    X_eff (2, 3, k), grad, hess)`` like one pass of the stacked search.
    """
    n_img = side.images.shape[1]
    n_seg = side.segments.shape[1]
    seg = np.tile(side.segments, (1, n_img))
    S_all = np.repeat(np.stack([side.shift + im for im in side.images.T], axis=1), n_seg, axis=1)
    off = Fbar @ S_all
    xs = x[:, side.slaves]
    x1 = x[:, seg[0]] + off
    x2 = x[:, seg[1]] + off
    k = min(N_CANDIDATES, seg.shape[1])
    _, cand = cKDTree((0.5 * (x1 + x2)).T).query(xs.T, k=k)
    cand = cand.reshape(xs.shape[1], k)
    zero_shift = np.all(S_all == 0.0, axis=0)
    nrm = segment_normals(x[:, side.segments[0]], x[:, side.segments[1]])
    prev, nxt = neighbours(side.segments)
    t, dd, xi_raw, dist, side_sign = closest_points(
        xs, x1[:, cand], x2[:, cand], nrm, cand % n_seg, prev, nxt
    )
    sl_ = side.slaves[:, None]
    shared = ((sl_ == seg[0, cand]) | (sl_ == seg[1, cand])) & zero_shift[cand]
    dist = np.where(shared, np.inf, dist)
    ends = np.tile(face_ends(side.segments), (1, n_img))
    best_seg, fade, active, _ = select_contacts(dist, side_sign, cand, xi_raw, t, dd, ends,
                                                gap_max)
    if not np.any(active):
        return None
    sl = np.nonzero(active)[0]
    sg = best_seg[sl]
    ids = np.stack([side.slaves[sl], seg[0, sg], seg[1, sg]])
    energy, pen, grad, hess = penalty_derivatives(
        xs[:, sl], x1[:, sg], x2[:, sg], fade[sl], side.weights[sl], kappa, gap_max
    )
    Xr = X[:, ids]
    Xr[:, 1:, :] += S_all[:, sg][:, None, :]
    return energy, pen, ids, Xr, grad, hess


def all_images(surfaces: tuple[ContactSurface, ...], lattice) -> tuple[ContactSurface, ...]:
    """``surfaces`` with every master face seen with all nine images ``n1 A1 + n2 A2``.

    ``n1, n2`` in -1..1, in the order of ``cellfea.fe.contact._near_images`` (which keeps only
    those near the slaves): a superset of the production search's images.
    """
    A = np.asarray(lattice, dtype=float)
    nine = np.stack([i * A[:, 0] + j * A[:, 1] for i in (0, -1, 1) for j in (0, -1, 1)], axis=1)
    return tuple(
        replace(s, sides=tuple(replace(side, images=nine) for side in s.sides)) for s in surfaces
    )


@pytest.fixture
def contact_one_pass():
    """:func:`one_pass`, the per-pass contact search."""
    return one_pass


@pytest.fixture
def nine_images():
    """:func:`all_images`, contact surfaces seen with all nine lattice images."""
    return all_images
