"""What a cell run hands the continuum besides W, and its checks, in one call.

:func:`cell_handover` takes a solved curve and its states (``solve_cell(...,
on_point=PathStates())``) and returns the curve with :attr:`EnergyCurve.homogenised`
filled: the open well found exactly (:func:`cellfea.post.well.find_open_well`: ``eps_s``,
``W_s`` of the stable state with ``tr P = 0``), Eq. 5's ``mu`` and the full relaxed
tangent at the closed state and at that well (:func:`cellfea.post.homogenise.cell_mu`), the
elastic-limit report
(:func:`cellfea.post.limits.elastic_limit_check`) and, optionally, the lowest-branch probe at
the open well (:func:`cellfea.post.branches.lowest_open_well`). ``samm cell`` calls it after
the solve.

:class:`HandoverRecord` is what the continuum takes of it (Eq. 5's mu at the closed state
and the open well, the cell size ``L``, the fraction of the elastic limit used): built
from a :class:`Handover` (:attr:`Handover.record`), from a stored curve
(:meth:`HandoverRecord.from_curve`) or from a ``double_well.json`` hand-over table
(:meth:`HandoverRecord.from_dict`).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from cellfea.fe.options import SolverOptions
from cellfea.fe.problem import CellProblem
from cellfea.post.branches import LowestWell, lowest_open_well
from cellfea.post.homogenise import CellMu, cell_mu
from cellfea.post.limits import ElasticLimit, LimitReport, elastic_limit_check

if TYPE_CHECKING:
    from cellfea.curve import EnergyCurve
    from cellfea.geom.cellmesh import CellMesh
    from cellfea.geom.geometry import CellGeometry
    from cellfea.solver.states import PathStates

__all__ = ["Handover", "HandoverRecord", "cell_handover"]

logger = logging.getLogger(__name__)


#: units of the record's dimensional fields, as its table form states them
HANDOVER_UNITS: dict[str, str] = {"mu_closed": "Pa", "mu_open": "Pa", "L": "m"}


@dataclass(frozen=True)
class HandoverRecord:
    """What a cell hands the continuum besides chi.

    Attributes
    ----------
    mu_closed, mu_open
        Eq. 5's ``mu`` [Pa] at the closed state and at the open well (``None``: none known,
        e.g. a monostable cell has no open well).
    L
        The cell size [m] (:attr:`cellfea.geom.geometry.CellGeometry.L`), ``None`` if unknown.
    elastic_limit_used
        The fraction of the material's elastic limit used along the path
        (:attr:`cellfea.post.limits.LimitReport.used`; below 1: elastic), ``None`` without one.
    elastic_limit_exceeded
        Whether the path exceeds the elastic limit (``None``: not checked).
    """

    mu_closed: float | None
    mu_open: float | None
    L: float | None
    elastic_limit_used: float | None = None
    elastic_limit_exceeded: bool | None = None

    def mu(self, state: str) -> float | None:
        """``mu`` [Pa] of ``state``: ``"closed"`` or ``"open"``."""
        if state not in ("closed", "open"):
            raise ValueError(f"state: 'closed' or 'open', got {state!r}")
        return self.mu_closed if state == "closed" else self.mu_open

    def to_dict(self) -> dict[str, Any]:
        """Table form (``double_well.json``'s ``handover``, the run report's)."""
        return {"mu_closed": self.mu_closed, "mu_open": self.mu_open, "L": self.L,
                "units": dict(HANDOVER_UNITS), "elastic_limit_used": self.elastic_limit_used,
                "elastic_limit_exceeded": self.elastic_limit_exceeded}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HandoverRecord:
        """Read :meth:`to_dict`'s table.

        Files written before the name ``elastic_limit_used`` hold the same number as
        ``elastic_limit_margin``.
        """
        def num(key: str) -> float | None:
            return None if d.get(key) is None else float(d[key])

        used = d.get("elastic_limit_used", d.get("elastic_limit_margin"))
        return cls(mu_closed=num("mu_closed"), mu_open=num("mu_open"), L=num("L"),
                   elastic_limit_used=None if used is None else float(used),
                   elastic_limit_exceeded=d.get("elastic_limit_exceeded"))

    @classmethod
    def from_curve(cls, curve: EnergyCurve) -> HandoverRecord | None:
        """The record a stored curve carries; ``None`` when it has no hand-over.

        From :attr:`EnergyCurve.homogenised` (written by :func:`cell_handover`).
        """
        return cls.from_homogenised(curve.homogenised, curve.geometry)

    @classmethod
    def from_homogenised(cls, homogenised: dict[str, Any], geometry: Any
                         ) -> HandoverRecord | None:
        """:meth:`from_curve` of the curve's ``homogenised`` and ``geometry`` tables."""
        if not homogenised or homogenised.get("mu_closed") is None:
            return None
        L = geometry.get("L") if isinstance(geometry, dict) else None
        lim = homogenised.get("elastic_limit") or {}
        used = lim.get("used", lim.get("margin"))  # curves before the name "used"
        return cls(mu_closed=float(homogenised["mu_closed"]),
                   mu_open=None if homogenised.get("mu_open") is None
                   else float(homogenised["mu_open"]),
                   L=None if L is None else float(L),
                   elastic_limit_used=used, elastic_limit_exceeded=lim.get("exceeded"))


@dataclass(frozen=True)
class Handover:
    """The curve with its ``homogenised`` record, and the reports it was built from."""

    curve: EnergyCurve
    mu: CellMu
    limit: LimitReport
    lowest: LowestWell | None

    @property
    def record(self) -> HandoverRecord:
        """What the continuum takes of it: mu closed and open, the cell's L, the limit."""
        geo = self.curve.geometry
        L = geo.get("L") if isinstance(geo, dict) else None
        return HandoverRecord(mu_closed=self.mu.mu_closed, mu_open=self.mu.mu_open,
                              L=None if L is None else float(L),
                              elastic_limit_used=self.limit.used,
                              elastic_limit_exceeded=self.limit.exceeded)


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
        As given to :func:`cellfea.solver.solve.solve_cell` (the problem is rebuilt from them).
    curve, states
        The solve's curve and states, one state per curve point.
    geometry
        The cell geometry: the independent open-state start of the lowest-branch probe.
    eps_s
        Evaluate the open state at this strain instead of the open well found exactly
        (:func:`cellfea.post.well.find_open_well`, the default).
    limit
        Overrides the material's preset elastic limit.
    probe_lowest
        Also probe the open well for a lower equilibrium (about 10-20 Newton solves).

    Returns
    -------
    Handover
        ``curve`` is a copy with ``homogenised = {"mu_closed", "mu_open", "open_well",
        "tangent", "mu", "elastic_limit", "lowest_well"}``: ``open_well`` the exact well
        (:class:`cellfea.post.well.OpenWell`, None without one), ``tangent`` the full relaxed
        tangent at the closed state and the open well
        (:class:`cellfea.post.homogenise.CellTangent`).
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
