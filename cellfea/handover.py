"""What a cell run hands the continuum besides W, and its checks, in one call.

:func:`cell_handover` takes a solved curve and its states (``solve_cell(...,
on_point=PathStates())``) and returns the curve with :attr:`EnergyCurve.homogenised`
filled: Eq. 5's ``mu`` at the closed state and the open well
(:func:`cellfea.homogenise.cell_mu`), the elastic-limit report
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
        Open-well strain (e.g. from :func:`fitting.features.curve_features`); default the
        backward sweep's lowest sample.
    limit
        Overrides the material's preset elastic limit.
    probe_lowest
        Also probe the open well for a lower equilibrium (about 10-20 Newton solves).

    Returns
    -------
    Handover
        ``curve`` is a copy with ``homogenised = {"mu_closed", "mu_open", "mu",
        "elastic_limit", "lowest_well"}``.
    """
    problem = CellProblem(mesh, material, options or SolverOptions())
    mu = cell_mu(problem, curve, states, eps_s=eps_s)
    lim = elastic_limit_check(problem, states, np.asarray(curve.branch), limit=limit)
    lowest = None
    if probe_lowest and np.any(np.asarray(curve.branch) == 1):
        lowest = lowest_open_well(problem, curve, states, geometry)
    lim_d = lim.to_dict()
    lim_d.pop("per_point")
    record = {
        "mu_closed": mu.mu_closed,
        "mu_open": mu.mu_open,
        "mu": mu.to_dict(),
        "elastic_limit": lim_d,
        "lowest_well": None if lowest is None else lowest.to_dict(),
    }
    logger.info(
        "cell hand-over: mu closed %.6g Pa, open %s; %s",
        mu.mu_closed,
        "none" if mu.mu_open is None else f"{mu.mu_open:.6g} Pa",
        lim.message(),
    )
    new = dataclasses.replace(curve, homogenised={**curve.homogenised, **record})
    return Handover(curve=new, mu=mu, limit=lim, lowest=lowest)
