r"""Strain-controlled periodic cell solve: W(eps_vol) of a cell under Fbar = (1 + eps_vol) I.

:func:`solve_cell` sweeps the strain forward (and optionally back) and returns the
:class:`cellfea.curve.EnergyCurve`. The homogenised quantities are
:math:`W = \Pi / |\det[\mathbf A_1\,\mathbf A_2]|` and :math:`\bar{\mathbf P} = |\det
\mathbf A|^{-1} \partial \Pi / \partial \bar{\mathbf F}`, so that Hill-Mandel,
:math:`dW/d\varepsilon = \bar{\mathbf P} : \mathbf I`, holds exactly at equilibrium
(contact across periodic images included).

The stages, one module each:

- :mod:`cellfea.fe.options`: :class:`SolverOptions`, the increments
  (:class:`cellfea.fe.options.StepSizes`) and :class:`CellSolveError`;
- :mod:`cellfea.fe.kernels`: the element energy, residual and tangent;
- :mod:`cellfea.fe.problem`: :class:`CellProblem`, the assembled energy, residual and
  tangent with contact in the reduced periodic unknowns;
- :mod:`cellfea.solver.newton`: one Newton at fixed strain (PD modification, energy line
  search, convergence test as plug-ins);
- :mod:`cellfea.solver.path`: the sweeps (tangent predictor, cut-backs, branch switches);
- :mod:`cellfea.solver.records`: the converged points and their curve.

``SolverOptions``, ``CellSolveError``, ``CellProblem`` and the element kernels are
re-exported here, so ``from cellfea.solver.solve import X`` works for all of them.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cellfea.curve import EnergyCurve
from cellfea.fe.kernels import element_energy, element_residual_tangent
from cellfea.fe.options import FORWARD_MAX_DIVISOR, CellSolveError, SolverOptions, StepSizes
from cellfea.fe.problem import CellProblem
from cellfea.geom.cellmesh import CellMesh
from cellfea.materials.material import Material
from cellfea.materials.plasticity import J2Material
from cellfea.solver.newton import factor_pd
from cellfea.solver.path import PathPoint, past_crossing, sweep
from cellfea.solver.records import PathRecord, StepRecord
from core.provenance import Provenance, hash_inputs

__all__ = [
    "CellProblem",
    "CellSolveError",
    "CellSolveInterrupted",
    "SolverOptions",
    "element_energy",
    "element_residual_tangent",
    "solve_cell",
]

logger = logging.getLogger(__name__)


class CellSolveInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM under ``samm``) during the sweeps; ``curve``: the converged points."""

    def __init__(self, curve: EnergyCurve) -> None:
        super().__init__(f"cell solve interrupted after {curve.n} converged points")
        self.curve = curve


def solve_cell(
    mesh: CellMesh,
    material: Material | J2Material,
    eps_max: float,
    *,
    options: SolverOptions | None = None,
    backward: bool = False,
    eps_min_backward: float = 0.0,
    stop_past_crossing: bool = True,
    reload: bool = False,
    geometry: dict[str, Any] | None = None,
    on_point: Callable[[PathPoint], None] | None = None,
) -> EnergyCurve:
    """Energy density ``W(eps_vol)`` of a periodic cell along ``Fbar = (1 + eps_vol) I``.

    Parameters
    ----------
    mesh
        Periodic cell mesh (linear triangles; P2 nodes are added here).
    material
        Sheet material: neo-Hookean :class:`Material`, or elastoplastic
        :class:`cellfea.materials.plasticity.J2Material`, whose history is carried along the path
        (each sweep continues from the history where the previous one ended; ``W`` is the
        work done, stored plus dissipated, both on the curve).
    eps_max
        Largest volumetric strain of the forward sweep, ``eps_max > 0``.
    options
        Solver settings, :class:`SolverOptions`.
    backward
        Also sweep back from ``eps_max`` to ``eps_min_backward`` from the end state
        (branch 1), to find the other branch and the hysteresis.
    eps_min_backward
        End of the backward sweep, ``-1 < eps_min_backward < eps_max``.
    stop_past_crossing
        End the backward sweep earlier, two points after it crossed the forward (closed)
        branch: below that crossing the open branch lies above the lower envelope, so no
        feature or fit reads it (it halves the backward sweep of the default cell).
        ``False`` sweeps on to ``eps_min_backward`` (the whole hysteresis loop).
    reload
        After the backward sweep, sweep forward again to ``eps_max`` from where it ended
        (branch 2): the reloading of an elastoplastic cell. Needs ``backward``.
    geometry
        JSON-serialisable description of the cell for the curve's record (default
        ``mesh.meta.get("geometry", {})``).
    on_point
        Called with every converged :class:`cellfea.solver.path.PathPoint` (the rest state
        first), in path order: the states for :func:`cellfea.post.limits.elastic_limit_check`
        and :func:`cellfea.post.homogenise.cell_mu` (which keep what they need).

    Returns
    -------
    EnergyCurve
        One point at ``eps = 0`` and one per converged increment.

    Raises
    ------
    ValueError
        Bad input (``eps_max <= 0``, bad options).
    CellSolveError
        An increment failed even at the smallest step; the message names step, eps and
        the residual. Its ``curve`` holds the converged points up to the failure.
    CellSolveInterrupted
        A :class:`KeyboardInterrupt` during the sweeps; its ``curve`` holds the converged
        points so far (provenance ``failure = "interrupted"``).
    """
    _check_input(eps_max, backward, eps_min_backward)
    if reload and not backward:
        raise ValueError("solve_cell: reload=True needs backward=True (it reloads from there)")
    opts = options or SolverOptions()
    t0 = time.perf_counter()
    problem = CellProblem(mesh, material, opts)
    _log_start(problem, eps_max)
    rec = PathRecord()
    # an elastic cell's forward sweep starts on the smooth closed branch: larger increments
    sizes = StepSizes.for_span(
        opts, eps_max, FORWARD_MAX_DIVISOR if problem.history is None else 40.0
    )
    back = (eps_min_backward, stop_past_crossing, reload) if backward else None
    failure: CellSolveError | None = None
    interrupt: KeyboardInterrupt | None = None
    try:
        _sweeps(problem, rec, eps_max, sizes, back, on_point)
    except CellSolveError as exc:
        failure = exc
    except KeyboardInterrupt as exc:
        if not len(rec):  # not even the rest state: nothing to keep
            raise
        interrupt = exc
    wall = time.perf_counter() - t0
    settings = _settings(problem, eps_max, back, sizes, wall)
    _log_summary(problem, rec, wall)
    geo = geometry if geometry is not None else mesh.meta.get("geometry", {})
    if failure is not None:
        settings["failure"] = str(failure)
    if interrupt is not None:
        settings["failure"] = "interrupted"
    curve = rec.to_curve(
        material,
        dict(geo) if isinstance(geo, dict) else {"repr": repr(geo)},
        Provenance(settings=settings),
    )
    if interrupt is not None:
        raise CellSolveInterrupted(curve) from interrupt
    if failure is not None:
        failure.curve = curve
        raise failure
    return curve


def _check_input(eps_max: float, backward: bool, eps_min_backward: float) -> None:
    if not (np.isfinite(eps_max) and eps_max > 0):
        raise ValueError(f"solve_cell: eps_max must be a finite value > 0, got {eps_max!r}")
    if backward and not (-1.0 < eps_min_backward < eps_max):
        raise ValueError(
            f"solve_cell: eps_min_backward must lie in (-1, eps_max = {eps_max}), "
            f"got {eps_min_backward!r}"
        )


def _sweeps(
    problem: CellProblem,
    rec: PathRecord,
    eps_max: float,
    sizes: StepSizes,
    back: tuple[float, bool, bool] | None,
    on_point: Callable[[PathPoint], None] | None = None,
) -> None:
    """The rest state, the forward sweep to ``eps_max`` and, with ``back``, the backward one.

    ``back`` is ``(eps_min_backward, stop_past_crossing, reload)``; with ``reload`` a third
    sweep (branch 2) goes forward again from the backward sweep's end to ``eps_max``. Each
    sweep starts from the state, and history, where the previous one ended. The points go
    to ``rec``.
    """
    q = np.zeros(problem.n_dofs)
    ev = problem.evaluate(q, 0.0)
    rec.add(
        StepRecord.at(
            problem.cell_area,
            0.0,
            ev,
            0,
            iters=0,
            residual=float(np.linalg.norm(ev.r)) / problem.f_ref,
            cutbacks=0,
            line_search=0,
            n_neg=0,
            switch=False,
            mismatch=0.0,
        )
    )
    start = PathPoint(
        q=q, eps=0.0, ev=ev, lu=factor_pd(ev, problem.factor).lu, history=problem.history
    )
    if on_point is not None:
        on_point(start)
    end = sweep(problem, start, eps_max, 0, rec, sizes, on_point=on_point)
    if back is not None:
        eps_min, stop_early, reload = back
        sizes_b = StepSizes.for_span(problem.options, eps_max - eps_min)
        stop = past_crossing(rec) if stop_early else None
        end = sweep(problem, end, eps_min, 1, rec, sizes_b, stop, on_point=on_point)
        if reload:
            sweep(problem, end, eps_max, 2, rec, sizes_b, on_point=on_point)


def _settings(
    problem: CellProblem,
    eps_max: float,
    back: tuple[float, bool, bool] | None,
    sizes: StepSizes,
    wall: float,
) -> dict[str, Any]:
    """The solve's settings, timings and input hash, for the curve's provenance."""
    mesh, opts, material = problem.mesh, problem.options, problem.material
    return {
        "n_elems": int(mesh.t.shape[1]),
        "n_nodes": int(problem.X.shape[1]),
        "n_dofs": int(problem.n_dofs),
        "order": opts.order,
        "intorder": problem.intorder,
        "rtol": opts.rtol,
        "penalty": opts.penalty,
        "kappa": problem.kappa,
        "eps_max": eps_max,
        "backward": back is not None,
        "eps_min_backward": back[0] if back is not None else None,
        "stop_past_crossing": back[1] if back is not None else None,
        **({"reload": True} if back is not None and back[2] else {}),
        "material_model": material.model,
        "step_sizes": dataclasses.asdict(sizes),
        "mesh_meta": {k: v for k, v in mesh.meta.items() if _jsonable(v)},
        "wall_s": wall,
        "timing": {"setup_s": problem.setup_s, **problem.timing},
        "input_hash": hash_inputs(
            {
                "p": np.asarray(mesh.p).round(15).tolist(),
                "t": np.asarray(mesh.t).tolist(),
                "material": material.to_dict(),
                "eps_max": eps_max,
                "options": opts.__dict__,
            }
        ),
    }


def _log_start(problem: CellProblem, eps_max: float) -> None:
    logger.info(
        "solve_cell: %d elements (P%d), %d unknowns, %d contact pairs, eps_max %.4g, %s",
        problem.mesh.t.shape[1],
        problem.options.order,
        problem.n_dofs,
        len(problem.surfaces),
        eps_max,
        problem.material.name,
    )


def _log_summary(problem: CellProblem, rec: PathRecord, wall: float) -> None:
    logger.info(
        "solve_cell: %d points, %d branch switch(es), %.2f s (assembly %.2f, contact %.2f, "
        "linear %.2f)",
        len(rec),
        int(np.sum(rec.switch)),
        wall,
        problem.timing["assembly_s"],
        problem.timing["contact_s"],
        problem.timing["linear_solve_s"],
    )


def _jsonable(v: Any) -> bool:
    return isinstance(v, (str, int, float, bool, type(None), list, tuple, dict))
