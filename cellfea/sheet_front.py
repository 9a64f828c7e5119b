r"""The moving front of the resolved sheet: a free strip of FEA cells closing from one end.

A strip of ``n x m`` cells, free on its whole outline (:func:`cellfea.sheet.tile_cell` with
no periodic direction; the rigid rotation held by one dof, :class:`core.periodic.PinnedMap`),
starts with every cell in the periodic cell's open state, except a closed end: the cells
left of ``closed`` cell lengths are set to the closed state, blended over one cell
(:func:`initial_state`). The base material is Kelvin-Voigt (viscosity ``eta``,
:mod:`cellfea.viscous`) and the motion overdamped: each backward-Euler step minimises the
incremental energy (:func:`cellfea.overdamped.overdamped_step`). The step grows by 1.5
after a step that converged in at most 6 Newton iterations and is halved (the step
retried) when Newton fails, between ``dt_min`` and ``dt_max``; a Newton step moves no
node by more than the contact segment length (:func:`cellfea.overdamped.capped_line_search`:
the outline's pieces hanging by one ligament are nearly floppy).

The front is where the per-cell ``eps_vol`` along the strip
(:meth:`cellfea.sheet.Patch.cell_strain`, mean over the strip's rows) crosses the middle
between the closed (0) and the open (``eps_s``) strain; its speed is the slope of a
straight line fitted to the front's position in time while it is more than two cells
from either end; its width the 10-90 % distance of the profile at the middle of that
stretch (:func:`front_measures`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellfea.cellmesh import CellMesh
from cellfea.material import Material
from cellfea.options import SolverOptions
from cellfea.overdamped import overdamped_step, proximal_step
from cellfea.problem import CellProblem
from cellfea.sheet import Patch, tile_cell
from cellfea.viscous import check_eta
from core.periodic import align_to_pins, rotation_pin

__all__ = ["FrontRun", "closed_end_displacement", "front_measures", "initial_state", "run_front"]

logger = logging.getLogger(__name__)


@dataclass
class FrontRun:
    """The record of a resolved front run (:func:`run_front`)."""

    shape: tuple[int, int]
    eta: float
    times: list[float] = field(default_factory=list)
    strains: list[NDArray] = field(default_factory=list)  # per cell along the strip
    energies: list[float] = field(default_factory=list)
    newton: list[int] = field(default_factory=list)
    rejected: int = 0
    complete: bool = False
    message: str = ""
    elements: int = 0
    dofs: int = 0
    wall_s: float = 0.0
    q: NDArray | None = None
    patch: Patch | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON record (the states left out)."""
        return {"shape": list(self.shape), "eta": self.eta, "times": self.times,
                "strains": [s.tolist() for s in self.strains], "energies": self.energies,
                "newton_iterations": self.newton, "rejected": self.rejected,
                "complete": self.complete, "message": self.message,
                "elements": self.elements, "dofs": self.dofs, "wall_s": self.wall_s}


def closed_end_displacement(X: NDArray, x0: float, cell_length: float, eps_s: float,
                            y_centre: float, width: float = 1.0) -> tuple[NDArray, NDArray]:
    r"""The macroscopic start of the strip: closed left of ``x0``, open (``eps_s``) right of it.

    The stretch :math:`\lambda = 1 + \varepsilon_s s(x)` with a ``tanh`` step ``s`` of
    ``width`` cells at ``x0`` (``tanh((x - x0) / (width L_cell / 2))``; a strip of several
    rows needs a cell or more, or the shear across it inverts the hinges);
    ``u = (int_{x_min}^x (\lambda - 1) dx, (\lambda - 1)(y - y_centre))``.
    Returns ``(u (2, k), s (k,))``.
    """
    X = np.asarray(X, dtype=float)

    def step(x: NDArray) -> NDArray:
        return 0.5 * (1.0 + np.tanh((x - x0) / (0.5 * width * cell_length)))

    grid = np.linspace(X[0].min(), X[0].max(), 4001)
    lam = 1.0 + eps_s * step(grid)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (lam[1:] + lam[:-1]) * np.diff(grid))])
    xp = grid[0] + np.interp(X[0], grid, cum)
    s = step(X[0])
    yp = y_centre + (1.0 + eps_s * s) * (X[1] - y_centre)
    return np.stack([xp - X[0], yp - X[1]]), s


def initial_state(patch: Patch, problem: CellProblem, cell: CellProblem, q_open: NDArray,
                  eps_s: float, closed: float = 1.0) -> NDArray:
    """Open everywhere (the periodic open state in every cell), closed left of ``closed`` cells.

    :func:`closed_end_displacement` plus ``s`` times the open cell's fluctuation.
    """
    A = patch.cell_lattice
    a1 = float(np.linalg.norm(A[:, 0]))
    X = problem.X
    y_c = 0.5 * patch.shape[1] * float(A[1, 1])
    x0 = float(patch.mesh.p[0].min()) + closed * a1
    u, s = closed_end_displacement(X, x0, a1, eps_s, y_c)
    w = u + s[None, :] * patch.tiled_fluctuation(problem, cell, q_open)
    w = align_to_pins(X, w, problem.pmap.pinned, rotation_pin(X, problem.pmap.pinned))
    dm = problem.pmap.dof_map
    ok = dm >= 0
    q = np.zeros(problem.n_dofs)
    q[dm[ok]] = w.T.reshape(-1)[ok]
    return q


def run_front(cell_mesh: CellMesh, material: Material, options: SolverOptions,
              shape: tuple[int, int], cell: CellProblem, q_open: NDArray, eps_s: float,
              eta: float, t_end: float, dt0: float, dt_max: float, dt_min: float | None = None,
              closed: float = 1.0, max_steps: int = 2000, pre_steps: int = 3,
              newton_iter: int = 15,
              on_step: Callable[[FrontRun], None] | None = None) -> FrontRun:
    """Run the resolved strip's front from :func:`initial_state` to ``t_end`` [s].

    The start is first smoothed by ``pre_steps`` proximal steps with ``c = E``
    (:func:`cellfea.overdamped.proximal_step`: they relax the seed's local mismatch, the
    fast modes, and leave the phases where they are).

    ``on_step(rec)`` is called after every accepted step (``rec.q`` is that step's state:
    progress, output).

    A step whose Newton solve does not converge in ``newton_iter`` iterations is finished
    by a proximal path on the same incremental energy (:func:`cellfea.overdamped.overdamped_step`).
    The run ends (``complete = True``) at ``t_end`` or as soon as every cell along the
    strip is below the middle strain ``eps_s / 2`` (the front has left the strip). A step
    that fails at ``dt_min`` ends the run with ``complete = False`` and the message (the
    states so far kept); so does ``KeyboardInterrupt`` (re-raised after the record is
    closed).
    """
    eta = check_eta(eta)
    for name, v in (("t_end", t_end), ("dt0", dt0), ("dt_max", dt_max)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"run_front: {name} must be > 0 [s], got {v!r}")
    dt_min = dt_min if dt_min is not None else 1e-4 * dt0
    t0 = time.perf_counter()
    patch = tile_cell(cell_mesh, *shape, periodic=(False, False))
    prob = CellProblem(patch.mesh, material, options, hold_rotation=True)
    q = initial_state(patch, prob, cell, q_open, eps_s, closed)
    for _ in range(pre_steps):  # smooth the start's local mismatch (fast modes only)
        res = proximal_step(prob, q, 0.0, material.E)
        if res.converged:
            q = res.q
    rec = FrontRun(shape=tuple(shape), eta=eta, elements=int(patch.mesh.t.shape[1]),
                   dofs=int(prob.n_dofs), patch=patch)
    rec.times.append(0.0)
    rec.strains.append(patch.along_rows(patch.cell_strain(prob.positions(q, 0.0))))
    rec.energies.append(prob.energy(q, 0.0)[0])
    t, dt = 0.0, float(dt0)
    try:
        for _ in range(max_steps):
            if t >= t_end * (1 - 1e-12):
                rec.complete = True
                break
            h = min(dt, t_end - t)
            res = overdamped_step(prob, q, 0.0, eta, h, max_iter=newton_iter, cap=prob.h_c)
            if not res.converged:
                rec.rejected += 1
                logger.info("front step at t=%.5g s rejected at dt=%.3g: %s", t, h, res.message)
                if h <= dt_min:
                    rec.message = (f"step at t = {t:.6g} s failed at the smallest dt "
                                   f"{h:.3g} s: |r|/f_ref = {res.residual:.3e}, {res.message}")
                    break
                dt = max(0.5 * h, dt_min)
                continue
            q, t = res.q, t + h
            rec.times.append(t)
            rec.strains.append(patch.along_rows(patch.cell_strain(prob.positions(q, 0.0))))
            rec.energies.append(float(res.ev.Pi))
            rec.newton.append(int(res.iters))
            logger.info("front t=%.5g s dt=%.3g: %d it, Pi %.6g, strains %s", t, h, res.iters,
                        res.ev.Pi, np.array2string(rec.strains[-1], precision=3))
            rec.q = q
            if on_step is not None:
                on_step(rec)
            if float(np.max(rec.strains[-1])) < 0.5 * eps_s:
                rec.complete = True
                rec.message = f"the front left the strip at t = {t:.6g} s"
                break
            if res.iters <= 6:
                dt = min(1.5 * h, dt_max)
        else:
            rec.message = f"stopped after {max_steps} steps at t = {t:.6g} s"
    finally:
        rec.q = q
        rec.wall_s = time.perf_counter() - t0
    return rec


def front_measures(times: NDArray, strains: NDArray, eps_open: float, cell_length: float,
                   margin: int = 2) -> dict[str, Any]:
    """Front position, speed and width from per-cell strain profiles.

    Parameters
    ----------
    times
        ``(k,)`` [s].
    strains
        ``(k, n)``: per-cell ``eps_vol`` along the strip at each time.
    eps_open
        The open plateau's strain (the front's top).
    cell_length
        A cell's length along the strip [m].
    margin
        Cells kept from either end for the fit.

    Returns
    -------
    dict
        ``position`` per time [m] (``nan`` where no crossing), ``speed`` [m/s] and
        ``speed_cells`` [cells/s] (``nan`` with fewer than three positions inside the
        margins), ``width_cells`` (10-90 % between the profile's lowest cell and
        ``eps_open``, interpolated between cells, at the middle of the fitted stretch).
    """
    t = np.asarray(times, dtype=float)
    S = np.asarray(strains, dtype=float)
    n = S.shape[1]
    mid = 0.5 * eps_open
    pos = np.full(t.size, np.nan)
    for k in range(t.size):
        e = S[k]
        above = np.nonzero(e > mid)[0]
        if above.size == 0 or above[0] == 0:
            continue
        i = int(above[0])  # first open cell from the closed end
        pos[k] = (i - 1 + 0.5) + (mid - e[i - 1]) / (e[i] - e[i - 1])
    inside = np.isfinite(pos) & (pos > margin) & (pos < n - margin)
    out: dict[str, Any] = {"position_cells": pos.tolist(), "speed": float("nan"),
                           "speed_cells": float("nan"), "width_cells": float("nan"),
                           "fitted_points": int(np.count_nonzero(inside))}
    if np.count_nonzero(inside) >= 3:
        slope = float(np.polyfit(t[inside], pos[inside], 1)[0])
        out["speed_cells"] = slope
        out["speed"] = slope * cell_length
        k = int(np.flatnonzero(inside)[np.count_nonzero(inside) // 2])
        e = S[k]
        base = float(e.min())  # the closed side's plateau (a free strip's need not be 0)
        lo, hi = base + 0.1 * (eps_open - base), base + 0.9 * (eps_open - base)
        out["width_cells"] = _crossing(e, hi) - _crossing(e, lo)
    return out


def _crossing(e: NDArray, level: float) -> float:
    """First position (cell centres at i + 0.5) where the rising profile passes ``level``."""
    above = np.nonzero(e > level)[0]
    if above.size == 0 or above[0] == 0:
        return float("nan")
    i = int(above[0])
    return (i - 1 + 0.5) + (level - e[i - 1]) / (e[i] - e[i - 1])
