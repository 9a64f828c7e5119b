"""The converged points of a cell solve and their curve.

One :class:`StepRecord` per point, a :class:`PathRecord` of them in path order, and
their :class:`cellfea.curve.EnergyCurve`.
The path (:mod:`cellfea.solver.path`) appends a record per converged increment; the solve
(:func:`cellfea.solver.solve.solve_cell`) turns the record into the curve.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.curve import EnergyCurve
from core.provenance import Provenance

if TYPE_CHECKING:
    from cellfea.fe.problem import Evaluation
    from cellfea.materials.material import AnyMaterial

__all__ = ["PathRecord", "StepRecord"]


@dataclass(frozen=True)
class StepRecord:
    """One converged point of the path.

    Attributes
    ----------
    eps
        Volumetric strain.
    W
        Energy density ``Pi / A`` [Pa].
    P
        Homogenised first Piola stress ``dPi/dFbar / A``, shape ``(2, 2)`` [Pa].
    branch
        0 for the forward sweep, 1 for the backward one.
    iters, line_search
        Newton iterations and energy evaluations of its line searches.
    residual
        Final ``|r| / f_ref``.
    cutbacks
        Increment halvings before this point converged.
    penetration
        Largest contact penetration [m].
    n_neg
        Negative pivots of the tangent at the point (0: stable).
    switch
        The point lies on another branch than the one before (energy jump).
    mismatch
        Relative miss of the trapezoidal Hill-Mandel estimate of ``W``.
    polish
        Outcome of the stress polish (:class:`cellfea.solver.polish.PolishStatus`; 0: polished,
        which the rest state, at zero residual, is).
    stored, dissipated
        Elastoplastic cells: stored energy (elastic and contact) and plastic dissipation
        since the virgin state per cell area [Pa], ``W = stored + dissipated``; NaN for an
        elastic cell (there ``W`` is all stored).
    """

    eps: float
    W: float
    P: NDArray
    branch: int
    iters: int
    residual: float
    cutbacks: int
    line_search: int
    penetration: float
    n_neg: int
    switch: bool
    mismatch: float
    polish: int = 0
    stored: float = float("nan")
    dissipated: float = float("nan")

    @classmethod
    def at(cls, cell_area: float, eps: float, ev: Evaluation, branch: int, **counts: Any):
        """The record of the state ``ev`` at ``eps``; ``counts`` are the remaining fields.

        ``W`` and ``P`` are the energy and ``dPi/dFbar`` per cell area ``A`` [m^2].
        """
        plastic = {}
        if ev.stored is not None:
            plastic = {"stored": ev.stored / cell_area, "dissipated": ev.dissipated / cell_area}
        return cls(
            eps=eps,
            W=ev.Pi / cell_area,
            P=ev.dPi_dFbar / cell_area,
            branch=branch,
            penetration=ev.penetration,
            **plastic,
            **counts,
        )


@dataclass
class PathRecord:
    """The records of a solve in path order (appended to by :func:`cellfea.solver.path.sweep`)."""

    steps: list[StepRecord] = field(default_factory=list)

    def add(self, step: StepRecord) -> None:
        """Append one converged point."""
        self.steps.append(step)

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def eps(self) -> NDArray:
        """Strains of the points."""
        return np.array([s.eps for s in self.steps])

    @property
    def W(self) -> NDArray:
        """Energy densities of the points [Pa]."""
        return np.array([s.W for s in self.steps])

    @property
    def switch(self) -> NDArray:
        """Branch-switch flags of the points."""
        return np.array([s.switch for s in self.steps], dtype=bool)

    def _column(self, name: str, dtype: Any = None) -> NDArray:
        return np.array([getattr(s, name) for s in self.steps], dtype=dtype)

    def to_curve(
        self, material: AnyMaterial, geometry: dict[str, Any], provenance: Provenance
    ) -> EnergyCurve:
        """The :class:`EnergyCurve` of the points (stored/dissipated only if recorded)."""
        col = self._column
        stored, dissipated = col("stored"), col("dissipated")
        if not np.any(np.isfinite(stored)):
            stored, dissipated = np.zeros(0), np.zeros(0)
        return EnergyCurve(
            eps_vol=col("eps"),
            W=col("W"),
            P=col("P").reshape(-1, 2, 2),
            branch=col("branch", np.int64),
            newton_iters=col("iters", np.int64),
            residual=col("residual"),
            cutbacks=col("cutbacks", np.int64),
            line_search_evals=col("line_search", np.int64),
            penetration=col("penetration"),
            neg_pivots=col("n_neg", np.int64),
            branch_switch=col("switch", bool),
            stored=stored,
            dissipated=dissipated,
            polish=col("polish", np.int64),
            material=material,
            geometry=geometry,
            provenance=provenance,
        )
