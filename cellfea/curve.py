"""The cell stage's result: the energy density W(eps_vol) of a periodic cell.

An :class:`EnergyCurve` is what ``cellfea.solve_cell`` returns and what the fitter reads.
Arrays go to ``stem.npz``, metadata to ``stem.json``; ``load(save(c)) == c`` exactly.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.materials.material import Material
from core.jsonio import write_json
from core.provenance import Provenance

if TYPE_CHECKING:
    from cellfea.materials.material import AnyMaterial

__all__ = ["SCHEMA", "EnergyCurve"]

logger = logging.getLogger(__name__)

SCHEMA = 1

_ARRAYS = (
    "eps_vol",
    "W",
    "P",
    "branch",
    "newton_iters",
    "residual",
    "cutbacks",
    "line_search_evals",
    "penetration",
    "neg_pivots",
    "branch_switch",
    "stored",
    "dissipated",
    "polish",
)


def _empty_int() -> NDArray:
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class EnergyCurve:
    """Stored energy of a periodic cell along ``Fbar = (1 + eps_vol) I``.

    Attributes
    ----------
    eps_vol
        ``(n,)`` applied volumetric strain, in path order (forward then backward).
    W
        ``(n,)`` stored energy per reference volume [Pa] (energy / (cell area * d);
        plane stress per unit thickness: energy per cell area).
    P
        ``(n, 2, 2)`` homogenised first Piola stress [Pa]; ``dW/deps = tr P``.
    branch
        ``(n,)`` 0 for the forward sweep, 1 for the backward sweep.
    newton_iters, residual, cutbacks, line_search_evals
        ``(n,)`` per-step Newton records: iterations, final ``|r| / (mu sqrt(A))``,
        cut-backs before the step converged, energy evaluations in line searches.
    penetration
        ``(n,)`` largest contact penetration [m].
    neg_pivots
        ``(n,)`` negative pivots of the converged tangent (``> 0``: unstable state).
    branch_switch
        ``(n,)`` True where the step jumped to another equilibrium branch.
    stored, dissipated
        ``(n,)`` for an elastoplastic cell, else ``(0,)``: the stored energy (elastic and
        contact) and the plastic dissipation since the virgin state [Pa];
        ``W = stored + dissipated`` is the work done along the path
        (``docs/plasticity.md``). Files written before they existed load with ``(0,)``.
    polish
        ``(n,)`` the outcome of the stress polish at each point, a
        :class:`cellfea.solver.polish.PolishStatus` (0: polished, the residual at or below
        ``POLISH_RTOL f_ref``; otherwise the code says why not). Files written before it
        existed load with ``(0,)``.
    material
        The sheet material, :class:`cellfea.materials.material.Material` (neo-Hookean) or
        :class:`cellfea.materials.plasticity.J2Material` (its JSON records the model and table).
    geometry
        JSON description of the cell (L, a, b, c, d, kerf, ... as given by the mesher).
    provenance
        Version, git state, time, mesh size, element order, tolerances, input hash.
    homogenised
        Optional JSON record of what the cell hands the continuum besides W: ``mu_closed``,
        ``mu_open`` [Pa] (:class:`cellfea.post.homogenise.CellMu`) and the run's checks
        (:class:`cellfea.post.limits.LimitReport`, :class:`cellfea.post.branches.LowestWell`).
    schema
        File format version.
    """

    eps_vol: NDArray
    W: NDArray
    P: NDArray
    branch: NDArray
    material: AnyMaterial
    newton_iters: NDArray = field(default_factory=_empty_int)
    residual: NDArray = field(default_factory=lambda: np.zeros(0))
    cutbacks: NDArray = field(default_factory=_empty_int)
    line_search_evals: NDArray = field(default_factory=_empty_int)
    penetration: NDArray = field(default_factory=lambda: np.zeros(0))
    neg_pivots: NDArray = field(default_factory=_empty_int)
    branch_switch: NDArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    stored: NDArray = field(default_factory=lambda: np.zeros(0))
    dissipated: NDArray = field(default_factory=lambda: np.zeros(0))
    polish: NDArray = field(default_factory=_empty_int)
    geometry: dict[str, Any] = field(default_factory=dict)
    provenance: Provenance = field(default_factory=Provenance)
    schema: int = SCHEMA
    # the homogenised hand-over (cellfea.post.homogenise.CellMu.to_dict(): mu_closed, mu_open,
    # ...) and its checks (elastic limit, lowest well); JSON, optional ({} where a file has none)
    homogenised: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = np.asarray(self.eps_vol).shape[0]
        if np.asarray(self.W).shape != (n,):
            raise ValueError(f"EnergyCurve: W must have shape ({n},), got {np.shape(self.W)}")
        if np.asarray(self.P).shape != (n, 2, 2):
            raise ValueError(f"EnergyCurve: P must have shape ({n}, 2, 2), got {np.shape(self.P)}")
        if np.asarray(self.branch).shape != (n,):
            raise ValueError(f"EnergyCurve: branch must have shape ({n},)")
        for name in _ARRAYS[4:]:
            a = np.asarray(getattr(self, name))
            if a.shape not in ((n,), (0,)):
                raise ValueError(f"EnergyCurve: {name} must have shape ({n},) or (0,)")

    @property
    def n(self) -> int:
        """Number of points."""
        return int(np.asarray(self.eps_vol).shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EnergyCurve):
            return NotImplemented
        same_arrays = all(
            np.array_equal(np.asarray(getattr(self, k)), np.asarray(getattr(other, k)))
            and np.asarray(getattr(self, k)).dtype == np.asarray(getattr(other, k)).dtype
            for k in _ARRAYS
        )
        return (
            same_arrays
            and self.material == other.material
            and self.geometry == other.geometry
            and self.provenance == other.provenance
            and self.schema == other.schema
            and self.homogenised == other.homogenised
        )

    __hash__ = None  # type: ignore[assignment]

    def branch_curve(self, branch: int) -> tuple[NDArray, NDArray]:
        """Return ``(eps, W)`` of one branch, sorted by ``eps``."""
        m = np.asarray(self.branch) == branch
        e, W = np.asarray(self.eps_vol)[m], np.asarray(self.W)[m]
        order = np.argsort(e, kind="stable")
        return e[order], W[order]

    @property
    def elastoplastic(self) -> bool:
        """The curve is the work along a path of an elastoplastic cell (not a potential)."""
        return getattr(self.material, "model", "") == "j2-hencky"

    def loading_curve(self) -> tuple[NDArray, NDArray]:
        """``(eps, W)`` of the loading sweep (branch 0) from the virgin state, path order."""
        m = np.asarray(self.branch) == 0
        return np.asarray(self.eps_vol)[m], np.asarray(self.W)[m]

    def lower_envelope(self) -> tuple[NDArray, NDArray]:
        """Lower envelope of W over the branches, for the fitter: samples only.

        For an elastoplastic curve (:attr:`elastoplastic`) the branches are works along
        different paths, not samples of one potential, and the fitter receives the
        **loading curve** (branch 0, the forward sweep from the virgin closed state past
        the snap), as in the paper (``docs/plasticity.md``).

        A sample of one branch is kept where no other branch lies below it (the other
        branches are interpolated linearly between their own samples for the test), so
        every point of the envelope is a computed equilibrium. Interpolated values are
        never inserted: a chord between two samples lies above a convex well, and such
        points next to the open well's minimum moved eps_s by 0.8 % in the cell FEA. The
        kink where the branches cross is located separately
        (:func:`fitting.features.branch_crossings`).

        Returns
        -------
        tuple of NDArray
            ``(eps, W)``, ``eps`` strictly increasing (at equal strains the lower sample).
        """
        if self.elastoplastic:
            e, w = self.loading_curve()
            e, idx = np.unique(e, return_index=True)
            return e, w[idx]
        curves = []
        for b in np.unique(np.asarray(self.branch)):
            e, w = self.branch_curve(int(b))
            e, idx = np.unique(e, return_index=True)
            curves.append((e, w[idx]))
        keep_e, keep_w = [], []
        for i, (e, w) in enumerate(curves):
            ok = np.ones(e.shape, dtype=bool)
            for j, (e2, w2) in enumerate(curves):
                if j == i:
                    continue
                inside = (e >= e2[0]) & (e <= e2[-1])
                other = np.interp(e[inside], e2, w2)
                tol = 1e-9 * np.maximum(np.abs(other), np.abs(w[inside]))
                ok[inside] &= w[inside] <= other + tol
            keep_e.append(e[ok])
            keep_w.append(w[ok])
        eps = np.concatenate(keep_e)
        W = np.concatenate(keep_w)
        order = np.lexsort((W, eps))
        eps, W = eps[order], W[order]
        first = np.concatenate([[True], np.diff(eps) > 0])
        return eps[first], W[first]

    # ---------------------------------------------------------------- I/O

    def _meta(self) -> dict[str, Any]:
        return {
            "schema": self.schema,
            "kind": "EnergyCurve",
            "material": self.material.to_dict(),
            "geometry": self.geometry,
            "provenance": self.provenance.to_dict(),
            "n_points": self.n,
            "homogenised": self.homogenised,
        }

    def save(self, stem: str | Path) -> None:
        """Write ``stem.npz`` (arrays) and ``stem.json`` (metadata, standard JSON, atomically).

        ``stem`` may contain dots (``b0.06_c0.01``): only a trailing ``.npz``/``.json``
        is taken as a suffix.
        """
        npz, js = _paths(stem)
        npz.parent.mkdir(parents=True, exist_ok=True)
        np.savez(npz, **{k: np.asarray(getattr(self, k)) for k in _ARRAYS})
        write_json(js, self._meta(), sort_keys=True)
        logger.debug("saved EnergyCurve to %s.{npz,json}", stem)

    @classmethod
    def load(cls, stem: str | Path) -> EnergyCurve:
        """Read a curve written by :meth:`save`; refuse an unknown schema."""
        npz, js = _paths(stem)
        meta = json.loads(js.read_text())
        if meta.get("schema") != SCHEMA or meta.get("kind", "EnergyCurve") != "EnergyCurve":
            raise ValueError(
                f"EnergyCurve.load: unknown schema {meta.get('schema')!r} "
                f"(kind {meta.get('kind')!r}) in {js}; this version reads schema {SCHEMA}"
            )
        with np.load(npz, allow_pickle=False) as data:
            arrays = {k: data[k] for k in _ARRAYS if k in data.files}
        known = {f.name for f in fields(cls)}
        return cls(
            **{k: v for k, v in arrays.items() if k in known},
            material=Material.from_dict(meta["material"]),
            geometry=meta["geometry"],
            provenance=Provenance.from_dict(meta["provenance"]),
            schema=meta["schema"],
            homogenised=meta.get("homogenised", {}),
        )


def _paths(stem: str | Path) -> tuple[Path, Path]:
    """``(stem.npz, stem.json)``; a trailing ``.npz``/``.json`` on ``stem`` is dropped."""
    stem = Path(stem)
    if stem.suffix in (".npz", ".json"):
        stem = stem.with_suffix("")
    return stem.parent / (stem.name + ".npz"), stem.parent / (stem.name + ".json")
