"""What a simulation reports: the profile along a probe line, the front and its width.

The front is where ``eps_vol`` on the probe line crosses half-way between the two wells
(``eps_s / 2`` of the local design); fronts are taken to run in the direction of the
probe line, so the front position is the farthest switched point along it. The width is
the distance between the 10 % and 90 % crossings around the front.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from matplotlib.tri import Triangulation
from numpy.typing import NDArray

from continuum.model import CSTMesh

__all__ = [
    "FrontState",
    "Probe",
    "fit_velocity",
    "front_state",
    "nodal_average_matrix",
    "remove_rigid_motion",
    "velocity_profile",
]

SWITCH_LEVEL = 0.5  # fraction of eps_s below which a point counts as switched (closed)
WIDTH_LEVELS = (0.1, 0.9)  # fractions of eps_s between which the front width is measured


def nodal_average_matrix(mesh: CSTMesh) -> sp.csr_matrix:
    """Area-weighted element-to-node averaging, shape ``(n_nodes, n_elems)``."""
    rows = mesh.t.reshape(-1)
    cols = np.tile(np.arange(mesh.n_elems), 3)
    w = np.tile(mesh.area, 3)
    m = sp.csr_matrix((w, (rows, cols)), shape=(mesh.n_nodes, mesh.n_elems))
    tot = np.asarray(m.sum(axis=1)).ravel()
    return sp.diags(1.0 / np.where(tot > 0, tot, 1.0)) @ m


class Probe:
    """Samples of an element field along the straight line from ``a`` to ``b``.

    Samples are spaced ``spacing`` apart; a nodal (area-weighted) average of the element
    values is interpolated linearly inside each triangle. Points outside the mesh are
    dropped.
    """

    def __init__(self, mesh: CSTMesh, a: tuple[float, float], b: tuple[float, float],
                 spacing: float) -> None:
        a_, b_ = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        length = float(np.linalg.norm(b_ - a_))
        if length <= 0.0:
            raise ValueError("output.probe: the two points coincide")
        n = max(2, int(np.ceil(length / spacing)) + 1)
        s = np.linspace(0.0, length, n)
        # nudge end points inside by a hair so that boundary points are found
        eps = 1e-9 * length
        pts = a_[:, None] + (b_ - a_)[:, None] / length * np.clip(s, eps, length - eps)
        tri = Triangulation(mesh.p[0], mesh.p[1], mesh.t.T)
        elem = tri.get_trifinder()(pts[0], pts[1])
        keep = elem >= 0
        if keep.sum() < 2:
            raise ValueError("output.probe: the line does not run through the structure")
        self.s = s[keep]
        self.points = pts[:, keep]
        self.length = length
        elem = elem[keep]
        x, y = mesh.p[0][mesh.t[:, elem]], mesh.p[1][mesh.t[:, elem]]
        det = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
        px, py = self.points
        l1 = ((x[1] - px) * (y[2] - py) - (x[2] - px) * (y[1] - py)) / det
        l2 = ((x[2] - px) * (y[0] - py) - (x[0] - px) * (y[2] - py)) / det
        bary = np.vstack([l1, l2, 1.0 - l1 - l2])
        ns = self.s.size
        interp = sp.csr_matrix(
            (bary.T.reshape(-1), (np.repeat(np.arange(ns), 3), mesh.t[:, elem].T.reshape(-1))),
            shape=(ns, mesh.n_nodes),
        )
        self.node_matrix = interp  # nodal field -> samples
        self.matrix = (interp @ nodal_average_matrix(mesh)).tocsr()

    def sample(self, values: NDArray) -> NDArray:
        """Field along the line from per-element ``values`` (n_elems,)."""
        return self.matrix @ values


@dataclass(frozen=True)
class FrontState:
    """Front position along the probe [m] (nan when nothing switched) and width [m]."""

    position: float
    width: float


def _crossing(s: NDArray, f: NDArray, i: int) -> float:
    """Linear zero of ``f`` between samples ``i`` and ``i + 1``."""
    df = f[i + 1] - f[i]
    if df == 0.0:
        return float(s[i])
    return float(s[i] + (s[i + 1] - s[i]) * (-f[i]) / df)


def front_state(s: NDArray, profile: NDArray, eps_open: NDArray) -> FrontState:
    """Front position and width of one profile (see the module docstring)."""
    valid = eps_open > 0.0
    switched = valid & (profile < SWITCH_LEVEL * eps_open)
    if not np.any(switched):
        return FrontState(float("nan"), float("nan"))
    i = int(np.flatnonzero(switched)[-1])
    if i == s.size - 1:
        return FrontState(float(s[-1]), float("nan"))
    pos = _crossing(s, profile - SWITCH_LEVEL * eps_open, i)
    lo_level, hi_level = WIDTH_LEVELS
    below = np.flatnonzero(profile[: i + 1] < lo_level * eps_open[: i + 1])
    above = np.flatnonzero(profile[i + 1 :] > hi_level * eps_open[i + 1 :])
    if below.size == 0 or above.size == 0:
        return FrontState(pos, float("nan"))
    j = int(below[-1])
    k = int(above[0]) + i + 1
    if j + 1 >= s.size or k < 1:
        return FrontState(pos, float("nan"))
    s_lo = _crossing(s, profile - lo_level * eps_open, j)
    s_hi = _crossing(s, profile - hi_level * eps_open, k - 1)
    return FrontState(pos, s_hi - s_lo)


def steady_mask(x: NDArray, window: tuple[float, float] = (0.25, 0.85)) -> NDArray:
    """Steps whose front has travelled between ``window`` fractions of its total travel.

    Travel is measured from the first finite position to the largest one; fewer than
    three finite positions give an all-false mask.
    """
    ok = np.isfinite(x)
    if ok.sum() < 3:
        return np.zeros_like(ok)
    x0, x1 = float(x[ok][0]), float(np.max(x[ok]))
    lo, hi = x0 + window[0] * (x1 - x0), x0 + window[1] * (x1 - x0)
    return ok & (x >= lo) & (x <= hi)


def fit_velocity(t: NDArray, x: NDArray, window: tuple[float, float] = (0.25, 0.85)
                 ) -> tuple[float, int]:
    """Front velocity [m/s]: a linear fit of ``x(t)`` over the steady part.

    The steady part is where the front has travelled between ``window`` fractions of its
    total travel (this leaves out its formation and the free end). Returns
    ``(velocity, points used)``; ``nan`` with fewer than three points.
    """
    n_ok = int(np.isfinite(x).sum())
    if n_ok < 3:
        return float("nan"), n_ok
    sel = steady_mask(x, window)
    if sel.sum() < 3:
        return float("nan"), int(sel.sum())
    return float(np.polyfit(t[sel], x[sel], 1)[0]), int(sel.sum())


def velocity_profile(t: NDArray, x: NDArray, n_bins: int = 12,
                     window: tuple[float, float] = (0.05, 0.95)) -> NDArray:
    """Local front velocity against position: ``[[x_mid, v], ...]`` [m, m/s].

    The travel of the front between ``window`` fractions of its total travel is cut into
    ``n_bins`` equal bins; in each bin, a linear fit of ``x(t)`` over the steps whose
    front lies in it gives the velocity, reported at the mean position of those steps.
    Bins with fewer than three steps are left out (a fast front crosses a short bin in
    fewer steps: fewer bins then). Shape ``(n, 2)``, empty without a travelling front.
    """
    ok = np.isfinite(x)
    t, x = np.asarray(t)[ok], np.asarray(x)[ok]
    if x.size < 3:
        return np.zeros((0, 2))
    x0, x1 = float(x[0]), float(np.max(x))
    if not x1 > x0:
        return np.zeros((0, 2))
    edges = x0 + (x1 - x0) * np.linspace(window[0], window[1], n_bins + 1)
    rows = []
    for lo, hi in itertools.pairwise(edges):
        sel = (x >= lo) & (x < hi)
        if sel.sum() >= 3 and np.ptp(t[sel]) > 0:
            rows.append((float(np.mean(x[sel])), float(np.polyfit(t[sel], x[sel], 1)[0])))
    return np.asarray(rows, dtype=float).reshape(-1, 2)


def remove_rigid_motion(mesh: CSTMesh, u: NDArray) -> NDArray:
    """``u`` less its best-fit rigid motion (translation and infinitesimal rotation).

    The overdamped continuum does not see rigid motions, so the frame of a displacement
    is arbitrary; this gives the one with zero mean translation and rotation (nodal
    weights = a third of the adjacent element areas), used for pictures and VTU files.
    """
    w = np.bincount(mesh.t.reshape(-1), np.tile(mesh.area / 3.0, 3), minlength=mesh.n_nodes)
    x = mesh.p - (mesh.p @ w / w.sum())[:, None]
    ux, uy = u[0::2], u[1::2]
    tx, ty = float(ux @ w / w.sum()), float(uy @ w / w.sum())
    # rotation theta minimising sum w |u - t - theta (-y, x)|^2
    theta = float(((uy - ty) * x[0] - (ux - tx) * x[1]) @ w / ((x[0] ** 2 + x[1] ** 2) @ w))
    out = np.empty_like(u)
    out[0::2] = ux - tx + theta * x[1]
    out[1::2] = uy - ty - theta * x[0]
    return out
