"""What a cell run hands the continuum besides W, and its checks, in one call.

:func:`cell_handover` takes a solved curve and its states (``solve_cell(...,
on_point=PathStates())``) and returns the curve with :attr:`EnergyCurve.homogenised`
filled: the open well found exactly (:func:`cellfea.well.find_open_well`: ``eps_s``,
``W_s`` of the stable state with ``tr P = 0``), Eq. 5's ``mu`` and the full relaxed
tangent at the closed state and at that well (:func:`cellfea.homogenise.cell_mu`), the
elastic-limit report
(:func:`cellfea.limits.elastic_limit_check`) and, optionally, the lowest-branch probe at
the open well (:func:`cellfea.branches.lowest_open_well`). ``samm cell`` calls it after
the solve.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cellfea.branches import LowestWell, lowest_open_well
from cellfea.homogenise import CellMu, cell_mu
from cellfea.limits import ElasticLimit, LimitReport, elastic_limit_check
from cellfea.options import SolverOptions
from cellfea.problem import CellProblem

if TYPE_CHECKING:
    from cellfea.cellmesh import CellMesh
    from cellfea.curve import EnergyCurve
    from cellfea.geometry import CellGeometry
    from cellfea.states import PathStates

__all__ = ["Handover", "cell_handover"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Handover:
    """The curve with its ``homogenised`` record, and the reports it was built from."""

    curve: EnergyCurve
    mu: CellMu
    limit: LimitReport
    lowest: LowestWell | None


def cell_handover(
    mesh: CellMesh,
    material,
    curve: EnergyCurve,
    states: PathStates,
    *,
    options: SolverOptions | None = None,
    geometry: CellGeometry | None = None,
    eps_s: float | None = None,
    limit: ElasticLimit | None = None,
    probe_lowest: bool = False,
) -> Handover:
    """Fill ``curve.homogenised`` with mu (closed, open), the elastic limit and checks.

    Parameters
    ----------
    mesh, material, options
        As given to :func:`cellfea.solve.solve_cell` (the problem is rebuilt from them).
    curve, states
        The solve's curve and states, one state per curve point.
    geometry
        The cell geometry: the independent open-state start of the lowest-branch probe.
    eps_s
        Evaluate the open state at this strain instead of the open well found exactly
        (:func:`cellfea.well.find_open_well`, the default).
    limit
        Overrides the material's preset elastic limit.
    probe_lowest
        Also probe the open well for a lower equilibrium (about 10-20 Newton solves).

    Returns
    -------
    Handover
        ``curve`` is a copy with ``homogenised = {"mu_closed", "mu_open", "open_well",
        "tangent", "mu", "elastic_limit", "lowest_well"}``: ``open_well`` the exact well
        (:class:`cellfea.well.OpenWell`, None without one), ``tangent`` the full relaxed
        tangent at the closed state and the open well
        (:class:`cellfea.homogenise.CellTangent`).
    """
    problem = CellProblem(mesh, material, options or SolverOptions())
    mu = cell_mu(problem, curve, states, eps_s=eps_s)
    lim = elastic_limit_check(problem, states, np.asarray(curve.branch), limit=limit)
    lowest = None
    if probe_lowest and np.any(np.asarray(curve.branch) == 1):
        lowest = lowest_open_well(problem, curve, states, geometry, well=mu.well)
    lim_d = lim.to_dict()
    lim_d.pop("per_point")
    mu_d = mu.to_dict()
    record = {
        "mu_closed": mu.mu_closed,
        "mu_open": mu.mu_open,
        "open_well": mu_d.pop("open_well"),
        "tangent": mu_d.pop("tangent"),
        "mu": mu_d,
        "elastic_limit": lim_d,
        "lowest_well": None if lowest is None else lowest.to_dict(),
    }
    well = "" if mu.well is None else (
        f" at the open well eps_s {mu.well.eps_s:.8g} (W_s {mu.well.W_s:.8g} Pa)")
    logger.info(
        "cell hand-over: mu closed %.6g Pa, open %s%s; %s",
        mu.mu_closed,
        "none" if mu.mu_open is None else f"{mu.mu_open:.6g} Pa",
        well,
        lim.message(),
    )
    new = dataclasses.replace(curve, homogenised={**curve.homogenised, **record})
    return Handover(curve=new, mu=mu, limit=lim, lowest=lowest)
