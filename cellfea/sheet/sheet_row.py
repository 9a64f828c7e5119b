r"""The static two-phase row of the resolved sheet: open and closed cells side by side.

A row of ``n`` cells along :math:`\mathbf A_1`, periodic both ways (period
:math:`n\mathbf A_1` and :math:`\mathbf A_2`), is held at ``Fbar = (1 + eps_m) I`` with a
mean strain ``eps_m`` between the wells. Its minimiser has a closed and an open domain
separated by two walls parallel to :math:`\mathbf A_2`; both phases share the row's
stretch along the walls, so the comparison with a structure model is made under the same
conditions (:mod:`continuum.row` solves the same row in each model).

The seed (:func:`seed_row`): a wall-normal uniaxial stretch of each phase
(:math:`\mathbf F = (1 + \varepsilon_m)\mathbf I + \delta\,\mathbf n\otimes\mathbf n`,
``n`` normal to the walls) that keeps the stretch along the walls at ``eps_m``, with
``eps_vol = 0`` in the closed phase and ``eps_s`` in the open one, their widths set so
that the mean is ``eps_m``, blended over ``width`` cells by ``tanh`` steps; the periodic
cell's open fluctuation in the open phase and the closed one (zero) in the closed. The
overdamped path (:func:`cellfea.sheet.overdamped.relax_overdamped`: Kelvin-Voigt steps, then
Newton with the cell's safeguards) relaxes it to the static state.

Measured (:class:`RowState`): per-cell ``eps_vol`` (:meth:`cellfea.sheet.sheet.Patch.cell_strain`)
along the row, the walls' width in cells (10-90 % of the jump between the two phases'
plateaus, interpolated between cells) and the energy. The wall energy is the excess over
the bulk: two rows of ``n`` and ``2 n`` cells at the same ``eps_m`` hold the same phase
fractions and two walls each, so ``Pi(2 n) - 2 Pi(n) = -2 gamma l`` (``l`` a wall's
length) and :math:`\gamma = (2\Pi_n - \Pi_{2n}) / (2 l)` [J/m^2 per unit thickness]
(:func:`wall_energy`), provided the walls do not interact.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellfea.fe.options import CellSolveError, SolverOptions
from cellfea.fe.problem import CellProblem
from cellfea.geom.cellmesh import CellMesh
from cellfea.materials.material import Material
from cellfea.post.viscous import DEFAULT_ETA
from cellfea.sheet.overdamped import relax_overdamped
from cellfea.sheet.sheet import Patch, tile_cell

__all__ = ["RowState", "seed_patch", "solve_patch", "tiled_state", "two_phase_displacement",
           "wall_energy", "wall_profile"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RowState:
    """A converged state of a periodic row of cells.

    Attributes
    ----------
    n
        Cells in the row.
    eps_mean
        The row's mean strain (``Fbar = (1 + eps_mean) I``).
    Pi
        Energy per unit thickness [J/m] (contact included).
    W
        ``Pi`` over the row's area [Pa].
    strain
        ``eps_vol`` of each cell, in order along ``A1``, ``(n,)``.
    width
        Mean 10-90 % width of the walls [cells] (``nan`` without two phases).
    plateaus
        Mean ``eps_vol`` of the closed and the open plateau.
    residual
        ``|r| / f_ref`` of the state.
    iterations
        Newton iterations.
    elements, dofs
        Size of the patch's problem.
    wall_s
        Wall time of the solve [s].
    q
        The reduced fluctuation (not in :meth:`to_dict`).
    """

    n: int
    eps_mean: float
    Pi: float
    W: float
    strain: NDArray
    width: float
    plateaus: tuple[float, float]
    residual: float
    iterations: int
    elements: int
    dofs: int
    wall_s: float
    q: NDArray

    def to_dict(self) -> dict[str, Any]:
        """JSON record (without ``q``)."""
        return {
            "n": self.n, "eps_mean": self.eps_mean, "Pi": self.Pi, "W": self.W,
            "strain": [float(v) for v in self.strain], "width_cells": self.width,
            "plateaus": list(self.plateaus), "residual": self.residual,
            "iterations": self.iterations, "elements": self.elements, "dofs": self.dofs,
            "wall_s": self.wall_s,
        }


def wall_profile(strain: NDArray) -> tuple[float, tuple[float, float]]:
    """Mean 10-90 % width [cells] of the walls of a periodic two-phase profile, and plateaus.

    The plateaus are the lowest and the highest cell's value; each wall
    is where the periodic profile crosses from one to the other, and its width the distance
    between the 10 % and 90 % levels, interpolated linearly between cells. ``nan`` when the
    jump is below 10 % of the larger plateau (one phase).
    """
    e = np.asarray(strain, dtype=float)
    n = e.size
    lo, hi = float(e.min()), float(e.max())
    if not (hi - lo > 0.1 * max(abs(hi), abs(lo), 1e-12)):
        return float("nan"), (lo, hi)
    l10, l90 = lo + 0.1 * (hi - lo), lo + 0.9 * (hi - lo)
    ext = np.concatenate([e, e[:1]])

    def crossings(level: float) -> list[tuple[float, int]]:
        out = []
        for i in range(n):
            a, b = ext[i], ext[i + 1]
            if (a - level) * (b - level) < 0 or (a == level and b != level):
                out.append((i + (level - a) / (b - a), 1 if b > a else -1))
        return out

    c10, c90 = crossings(l10), crossings(l90)
    widths = []
    for x10, s in c10:
        cand = [x90 for x90, s90 in c90 if s90 == s]
        if not cand:
            continue
        d = [((x90 - x10) * s) % n for x90 in cand]  # rising: 90 % after 10 %; falling: before
        widths.append(min(d))
    return (float(np.mean(widths)) if widths else float("nan")), (lo, hi)


def tiled_state(patch: Patch, row: CellProblem, cell: CellProblem, q_cell: NDArray) -> NDArray:
    """The reduced unknowns of ``row`` for the cell's state ``q_cell`` in every copy."""
    return row.reduced(patch.tiled_fluctuation(row, cell, q_cell))


def _normal(A: NDArray) -> NDArray:
    """Unit normal of ``A2`` (the walls' direction), pointing along ``+A1``."""
    t = A[:, 1] / np.linalg.norm(A[:, 1])
    n = np.array([t[1], -t[0]])
    return n if n @ A[:, 0] > 0 else -n


def two_phase_displacement(X: NDArray, period: float, eps_s: float, eps_mean: float,
                           width: float, free_transverse: bool, y_centre: float = 0.0,
                           start: float = 0.0) -> tuple[NDArray, NDArray]:
    """A closed and an open domain along ``x``, walls normal to ``x``: the macroscopic seed.

    The open phase occupies about ``eps_mean / eps_s`` of the period (so the mean stretch
    along ``x`` is ``eps_mean``), blended over ``width`` [m] by ``tanh`` steps. With a
    **free** transverse direction each phase is stretched isotropically (closed by 0, open
    by ``eps_s``; ``y`` about ``y_centre``); with a **periodic** one both share the
    transverse stretch ``eps_mean`` and the phases are stretched along ``x`` only, to
    ``eps_vol = 0`` and ``eps_s``.

    Parameters
    ----------
    X
        Reference points, ``(2, k)`` [m].
    period
        The row's period along ``x`` [m].
    eps_s, eps_mean
        Open-well strain and the row's mean strain, ``0 < eps_mean < eps_s``.
    width, start
        Blend width and where the open phase starts [m].
    free_transverse
        The row's transverse edges are free (a strip) or periodic.

    Returns
    -------
    tuple
        The displacement ``u(X)``, ``(2, k)`` [m], and the open phase's indicator
        ``s(X)`` in ``[0, 1]``, ``(k,)``.
    """
    if not (0.0 < eps_mean < eps_s):
        raise ValueError(f"two_phase_displacement: eps_mean must lie in (0, eps_s = "
                         f"{eps_s:.6g}), got {eps_mean!r}")
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"two_phase_displacement: width must be > 0 [m], got {width!r}")
    P = float(period)
    hi = eps_mean / eps_s * P

    def phase(x: NDArray) -> NDArray:  # a smooth periodic box: the box and its images
        a = np.mod(x - start, P)
        k = 0.5 * width
        s = sum(0.5 * (np.tanh((a - j * P) / k) - np.tanh((a - hi - j * P) / k))
                for j in (-2, -1, 0, 1, 2))
        return np.clip(s, 0.0, 1.0)

    grid = np.linspace(0.0, P, 4001)
    s_grid = phase(grid)
    amp = eps_mean / (np.trapezoid(s_grid, grid) / P)  # mean stretch exactly eps_mean
    if free_transverse:
        lam_x = 1.0 + amp * s_grid
    else:
        lam_x = 1.0 - eps_mean + 2.0 * amp * s_grid
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (lam_x[1:] + lam_x[:-1]) * np.diff(grid))])
    x, y = np.asarray(X[0], dtype=float), np.asarray(X[1], dtype=float)
    xr = np.mod(x, P)
    wraps = np.floor(x / P)
    xp = np.interp(xr, grid, cum) + wraps * cum[-1]
    s = phase(x)
    if free_transverse:
        yp = y_centre + (1.0 + amp * s) * (y - y_centre)
    else:
        yp = (1.0 + eps_mean) * y
    return np.stack([xp - x, yp - y]), s


def seed_patch(patch: Patch, problem: CellProblem, cell: CellProblem, q_open: NDArray,
               eps_s: float, eps_mean: float, width: float = 1.0, start: float = 0.0) -> NDArray:
    """A two-phase start of a row or strip, as the problem's reduced unknowns at ``eps_mean``.

    :func:`two_phase_displacement` plus the open cell's fluctuation in the open phase.

    ``width`` and ``start`` are in cells along ``A1``.
    """
    A = patch.cell_lattice
    a1 = float(np.linalg.norm(A[:, 0]))
    n, m = patch.shape
    if patch.periodic[1]:
        # walls parallel to A2 (the periodicity across): the seed is a function of the
        # position along A1 only, stretched along the walls' normal
        xi = np.linalg.solve(A, problem.X)[0] * a1
        u1, s = two_phase_displacement(np.stack([xi, np.zeros_like(xi)]), n * a1, eps_s,
                                       eps_mean, width * a1, free_transverse=False,
                                       start=start * a1)
        nrm = _normal(A)
        shift = (u1[0] - eps_mean * xi) * (nrm @ A[:, 0]) / a1
        u = eps_mean * problem.X + nrm[:, None] * shift[None, :]
    else:
        y_c = 0.5 * m * float(A[1, 1])
        u, s = two_phase_displacement(problem.X, n * a1, eps_s, eps_mean, width * a1,
                                      free_transverse=True, y_centre=y_c, start=start * a1)
    w = u - eps_mean * problem.X + s[None, :] * patch.tiled_fluctuation(problem, cell, q_open)
    return problem.reduced(w)


def solve_patch(cell_mesh: CellMesh, material: Material, options: SolverOptions,
                shape: tuple[int, int], periodic: tuple[bool, bool], eps_mean: float,
                cell: CellProblem, q_open: NDArray, eps_s: float, width: float = 1.0,
                q0: NDArray | None = None, max_iter: int = 300) -> RowState:
    """Relax a row (``n x m`` cells, periodic along ``A1``) at ``eps_mean`` from the seed.

    Raises
    ------
    CellSolveError
        Newton did not converge (the message gives the row, the strain and the residual).
    """
    t0 = time.perf_counter()
    n, m = shape
    if not periodic[0]:
        raise ValueError("solve_patch: the row must be periodic along A1 (its mean strain "
                         "is held)")
    patch = tile_cell(cell_mesh, n, m, periodic)
    prob = CellProblem(patch.mesh, material, options)
    if q0 is None:
        q0 = seed_patch(patch, prob, cell, q_open, eps_s, eps_mean, width)
    try:  # the overdamped path from the seed: robust where Newton alone wanders
        res, rec = relax_overdamped(prob, q0, eps_mean, DEFAULT_ETA,
                                    DEFAULT_ETA / material.E, max_steps=max_iter)
    except CellSolveError as exc:
        raise CellSolveError(f"solve_patch: {n} x {m} cells, eps_mean = {eps_mean:.6g}: "
                             f"{exc}") from exc
    x = prob.positions(res.q, eps_mean)
    strain = patch.along_rows(patch.cell_strain(x))
    width_c, plateaus = wall_profile(strain)
    area = patch.n_cells * patch.cell.cell_area
    logger.info("row %d x %d eps_m=%.4g: W %.6g Pa, walls %.3g cells, plateaus %.4g/%.4g, "
                "%d iterations, %.1f s", n, m, eps_mean, res.ev.Pi / area, width_c, *plateaus,
                res.iters, time.perf_counter() - t0)
    return RowState(n=n, eps_mean=float(eps_mean), Pi=float(res.ev.Pi),
                    W=float(res.ev.Pi / area), strain=strain, width=width_c, plateaus=plateaus,
                    residual=float(res.residual), iterations=int(rec.newton_iterations),
                    elements=int(patch.mesh.t.shape[1]), dofs=int(prob.n_dofs),
                    wall_s=time.perf_counter() - t0, q=res.q)


def wall_energy(short: RowState, long: RowState, wall_length: float) -> float:
    """``gamma = (2 Pi_n - Pi_2n) / (2 l)`` [J/m^2]: the walls' excess over the bulk.

    ``l`` is a wall's length: the row's height (``m`` times the cell's height
    ``A2 . e_y``) for walls across a strip.

    Raises
    ------
    ValueError
        The rows are not ``n`` and ``2 n`` cells at one mean strain.
    """
    if long.n != 2 * short.n or not np.isclose(long.eps_mean, short.eps_mean, rtol=0, atol=1e-12):
        raise ValueError(f"wall_energy: need rows of n and 2 n cells at one eps_mean, got "
                         f"n = {short.n}, {long.n} at {short.eps_mean}, {long.eps_mean}")
    return (2.0 * short.Pi - long.Pi) / (2.0 * wall_length)
