r"""The moving front of the resolved sheet: a free strip of FEA cells closing from one end.

A strip of ``n x m`` cells, free on its whole outline (:func:`cellfea.sheet.sheet.tile_cell` with
no periodic direction; the rigid rotation held by one dof, :class:`core.periodic.PinnedMap`),
starts with every cell in the periodic cell's open state, except a closed end: every
row's first ``closed`` cells are set to the closed state, blended over one cell
(:func:`initial_state`; the wall lies along ``A2``). The base material is Kelvin-Voigt
(viscosity ``eta``, :mod:`cellfea.post.viscous`) and the motion overdamped: each
backward-Euler step minimises the incremental energy
(:func:`cellfea.sheet.overdamped.overdamped_step`). The step grows by 1.5 after a step that
converged in at most ``grow_iter`` Newton iterations and is halved (the step retried) when
it fails, between ``dt_min`` and ``dt_max``; a Newton step moves no node by more than the
contact segment length (:func:`cellfea.sheet.overdamped.capped_line_search`: the outline's
pieces hanging by one ligament are nearly floppy).

The front is where the per-cell ``eps_vol`` along the strip
(:meth:`cellfea.sheet.sheet.Patch.cell_strain`, mean over the strip's rows) crosses the middle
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

from cellfea.fe.options import SolverOptions
from cellfea.fe.problem import CellProblem
from cellfea.geom.cellmesh import CellMesh
from cellfea.materials.material import Material
from cellfea.post.viscous import check_eta
from cellfea.sheet.overdamped import overdamped_step, proximal_step
from cellfea.sheet.sheet import Patch, tile_cell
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
    energies: list[float] = field(default_factory=list)  # elastic Pi [J/m] at each time
    newton: list[int] = field(default_factory=list)
    rejected: int = 0
    complete: bool = False
    message: str = ""
    elements: int = 0
    dofs: int = 0
    wall_s: float = 0.0
    q: NDArray | None = None
    patch: Patch | None = None
    problem: CellProblem | None = None  # the strip's problem (evaluate rec.q with it)

    def to_dict(self) -> dict[str, Any]:
        """JSON record (the states left out)."""
        return {"shape": list(self.shape), "eta": self.eta, "times": self.times,
                "strains": [s.tolist() for s in self.strains], "energies": self.energies,
                "newton_iterations": self.newton, "rejected": self.rejected,
                "complete": self.complete, "message": self.message,
                "elements": self.elements, "dofs": self.dofs, "wall_s": self.wall_s}


def closed_end_displacement(X: NDArray, lattice: NDArray, eps_s: float, closed: float,
                            rows: int, width: float = 1.0) -> tuple[NDArray, NDArray]:
    r"""The macroscopic start of a strip of cells: closed for ``xi_1 < closed``, open beyond.

    ``xi = A^{-1} X`` are the lattice coordinates (cell units; copy ``(0, 0)`` at the
    origin), so every row's first ``closed`` cells are closed and the wall lies along
    ``A2``, as walls do in this lattice. With the step :math:`s(\xi_1) = \frac12(1 +
    \tanh((\xi_1 - \text{closed}) / (\text{width}/2)))` (``width`` in cells; a strip of
    several rows needs a cell or more, or the shear across it inverts the hinges) and
    :math:`S(\xi_1) = \int_0^{\xi_1} s`,
    :math:`\mathbf u = \varepsilon_s [S(\xi_1) \mathbf A_1 + s(\xi_1)(\xi_2 - m/2)
    \mathbf A_2]`: the isotropic open stretch ``eps_s s`` of both lattice vectors, plus
    the shear across the rows inside the step. Returns ``(u (2, k), s (k,))``.
    """
    X = np.asarray(X, dtype=float)
    A = np.asarray(lattice, dtype=float)
    xi = np.linalg.solve(A, X)
    w = 0.5 * width
    z = (xi[0] - closed) / w
    s = 0.5 * (1.0 + np.tanh(z))

    def log_cosh(v: NDArray) -> NDArray:
        return np.logaddexp(v, -v) - np.log(2.0)

    S = 0.5 * (xi[0] + w * (log_cosh(z) - log_cosh(np.asarray(-closed / w))))
    u = eps_s * (S[None, :] * A[:, [0]] + (s * (xi[1] - 0.5 * rows))[None, :] * A[:, [1]])
    return u, s


def initial_state(patch: Patch, problem: CellProblem, cell: CellProblem, q_open: NDArray,
                  eps_s: float, closed: float = 1.0) -> NDArray:
    """Open everywhere (the periodic open state in every cell), closed for ``closed`` cells.

    :func:`closed_end_displacement` (every row's first ``closed`` cells) plus ``s`` times
    the open cell's fluctuation.
    """
    X = problem.X
    u, s = closed_end_displacement(X, patch.cell_lattice, eps_s, closed, patch.shape[1])
    w = u + s[None, :] * patch.tiled_fluctuation(problem, cell, q_open)
    w = align_to_pins(X, w, problem.pmap.pinned, rotation_pin(X, problem.pmap.pinned))
    return problem.reduced(w)


def run_front(cell_mesh: CellMesh, material: Material, options: SolverOptions,
              shape: tuple[int, int], cell: CellProblem, q_open: NDArray, eps_s: float,
              eta: float, t_end: float, dt0: float, dt_max: float, dt_min: float | None = None,
              closed: float = 1.0, max_steps: int = 2000, pre_steps: int = 16,
              newton_iter: int = 15, grow_iter: int = 10, q_start: NDArray | None = None,
              on_step: Callable[[FrontRun], None] | None = None) -> FrontRun:
    """Run the resolved strip's front from :func:`initial_state` to ``t_end`` [s].

    The seed is far from equilibrium where it blends the closed into the open cells (the
    open fluctuation scaled by ``s`` is not a state of the cell: 305 J/m on the
    ``c = 0.007 L`` cell's 6 x 3 strip, against 0.074 J/m open everywhere), so it is first
    relaxed by up to ``pre_steps`` proximal steps (:func:`cellfea.sheet.overdamped.proximal_step`,
    ``c`` from ``E``, halved after a step of at most 6 iterations): they relax the seed's
    mismatch and leave the phases where they are (on that strip the energy falls to
    0.088 J/m in 16 steps while the closed column stays at eps_vol 0.06). The physical
    time starts after them. ``q_start``: start from this state instead (no seed, no
    pre-relaxation).

    ``on_step(rec)`` is called after every accepted step (``rec.q`` is that step's state:
    progress, output).

    A step whose Newton solve does not converge in ``newton_iter`` iterations is finished
    by a proximal path on the same incremental energy
    (:func:`cellfea.sheet.overdamped.overdamped_step`).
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
    if q_start is not None:
        q = np.asarray(q_start, dtype=float)
        if q.shape != (prob.n_dofs,):
            raise ValueError(f"run_front: q_start must have shape ({prob.n_dofs},), got {q.shape}")
    else:
        q = initial_state(patch, prob, cell, q_open, eps_s, closed)
        c = material.E
        for _ in range(pre_steps):  # relax the seed's mismatch (fast modes only)
            res = proximal_step(prob, q, 0.0, c)
            if not res.converged:
                c *= 4.0
                continue
            q = res.q
            logger.info("front pre-relaxation c = %.3g E: %d it, Pi %.6g", c / material.E,
                        res.iters, res.ev.Pi)
            if res.iters <= 6:
                c *= 0.5
    rec = FrontRun(shape=tuple(shape), eta=eta, elements=int(patch.mesh.t.shape[1]),
                   dofs=int(prob.n_dofs), patch=patch, problem=prob)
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
            rec.energies.append(prob.energy(q, 0.0)[0])  # elastic (the step's I adds D)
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
            if res.iters <= grow_iter:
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
