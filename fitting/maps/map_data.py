"""The design map: features of the cell's double well over a grid of two cell parameters.

:class:`DesignMap` holds the arrays a :func:`fitting.maps.design_map.sweep` collects, writes
and reads them (``stem.npz`` + ``stem.json``) and inverts them
(:meth:`DesignMap.inverse`: the cell parameters closest to target features). Re-exported
by :mod:`fitting.maps.design_map` and :mod:`fitting.maps`.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from core.jsonio import atomic_write_text, jsonable
from fitting.maps.executors import DesignMapError

__all__ = ["FIELDS", "SCHEMA", "Axis", "DesignMap", "InverseMatch", "axis"]

logger = logging.getLogger(__name__)

SCHEMA = 1
# scalar fields of a map, from a point record (energies in W units [Pa], strains [-]);
# open_* / eps_cross / eps_fold / hidden_open_well come from the FEA's branches (cell_point)
FIELDS: tuple[str, ...] = (
    "bistable",
    "eps_b",
    "W_b",
    "eps_s",
    "W_s",
    "barrier",
    "barrier_closed",
    "stiffness_open",
    "stiffness_past",
    "eps_b_shift",
    "residual_rms",
    "open_eps_s",
    "open_W_s",
    "eps_cross",
    "eps_fold",
    "W_fold",
    "hidden_open_well",
    "fea_complete",
    "wall_s",
)
STATUS_OK, STATUS_FAILED, STATUS_MISSING = 0, 1, 2


# -- the map -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Axis:
    """One swept parameter.

    Attributes
    ----------
    name
        Parameter name as the point function knows it (``"a"``, ``"b"``, ``"c"``, ...).
    values
        Grid values, strictly increasing [m for lengths].
    """

    name: str
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        v = tuple(float(x) for x in self.values)
        object.__setattr__(self, "values", v)
        if not self.name:
            raise DesignMapError("axis name: must not be empty")
        if len(v) < 1 or not all(math.isfinite(x) for x in v):
            raise DesignMapError(f"axis {self.name!r}: need finite values, got {v}")
        if any(b <= a for a, b in itertools.pairwise(v)):
            raise DesignMapError(f"axis {self.name!r}: values must increase, got {v}")

    @property
    def array(self) -> NDArray:
        """Values as an array."""
        return np.asarray(self.values)


@dataclass(frozen=True, eq=False)
class DesignMap:
    """Features of the double well over a grid of two cell parameters.

    Attributes
    ----------
    x, y
        The two swept axes; arrays below have shape ``(len(x), len(y))``.
    fields
        ``name -> array`` for every name in :data:`FIELDS` (``nan`` where missing;
        ``bistable`` is 1.0/0.0). Energies are W [Pa] (chi = W / 3).
    coeffs
        Double-well coefficients ``(c2, ..., cn)`` [Pa] per point,
        shape ``(len(x), len(y), n_coef)``, ``nan``-padded.
    status
        ``0`` ok, ``1`` failed, ``2`` not computed; shape ``(len(x), len(y))``.
    errors
        ``"i,j" -> error message`` of the failed points.
    fixed
        The parameters held fixed.
    point
        Name of the point function.
    provenance
        Code version, executor, timing, creation record.
    name
        Label.
    """

    x: Axis
    y: Axis
    fields: dict[str, NDArray]
    coeffs: NDArray
    status: NDArray
    errors: dict[str, str]
    fixed: dict[str, Any]
    point: str
    provenance: dict[str, Any] = field(default_factory=dict)
    name: str = ""
    schema: int = SCHEMA

    @property
    def shape(self) -> tuple[int, int]:
        """``(len(x), len(y))``."""
        return (len(self.x.values), len(self.y.values))

    def params(self, i: int, j: int) -> dict[str, Any]:
        """All parameters of grid point ``(i, j)``."""
        return {**self.fixed, self.x.name: self.x.values[i], self.y.name: self.y.values[j]}

    @property
    def bistable(self) -> NDArray:
        """Boolean mask of the bistable points."""
        return np.asarray(self.fields["bistable"] == 1.0)

    def well(self, i: int, j: int) -> Any:
        """The :class:`~fitting.DoubleWell` of point ``(i, j)`` (``None`` if it failed)."""
        from fitting.double_well import DoubleWell

        c = self.coeffs[i, j]
        c = c[np.isfinite(c)]
        if self.status[i, j] != STATUS_OK or c.size == 0:
            return None
        return DoubleWell(tuple(c), allow_monostable=True, name=f"{self.name}[{i},{j}]")

    def same_as(self, other: DesignMap, *, compare_timing: bool = False) -> bool:
        """Whether two maps hold the same grid, features, coefficients and failures."""
        if (self.x, self.y, self.point) != (other.x, other.y, other.point):
            return False
        if self.fixed != other.fixed or self.errors != other.errors:
            return False
        if not np.array_equal(self.status, other.status):
            return False
        if self.coeffs.shape != other.coeffs.shape or not np.array_equal(
            self.coeffs, other.coeffs, equal_nan=True
        ):
            return False
        names = [n for n in FIELDS if compare_timing or n != "wall_s"]
        return all(np.array_equal(self.fields[n], other.fields[n], equal_nan=True) for n in names)

    # -- IO ------------------------------------------------------------------------------
    def save(self, stem: str | Path) -> tuple[Path, Path]:
        """Write ``stem.npz`` (arrays) and ``stem.json`` (metadata); returns both paths."""
        stem = Path(stem)
        stem.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"field_{k}": np.asarray(v, dtype=float) for k, v in self.fields.items()}
        npz = stem.with_name(stem.name + ".npz")
        with open(npz, "wb") as fh:
            np.savez(
                fh,
                x=self.x.array,
                y=self.y.array,
                coeffs=self.coeffs,
                status=self.status,
                **arrays,
            )
        meta = {
            "schema": self.schema,
            "kind": "design_map",
            "name": self.name,
            "x": self.x.name,
            "y": self.y.name,
            "fields": sorted(self.fields),
            "fixed": jsonable(self.fixed),
            "point": self.point,
            "errors": self.errors,
            "provenance": jsonable(self.provenance),
        }
        js = stem.with_name(stem.name + ".json")
        atomic_write_text(js, json.dumps(meta, indent=2) + "\n")
        return npz, js

    @classmethod
    def load(cls, stem: str | Path) -> DesignMap:
        """Read a map written by :meth:`save`; refuses an unknown schema or kind."""
        stem = Path(stem)
        if stem.suffix in (".npz", ".json"):
            stem = stem.with_suffix("")
        meta = json.loads(stem.with_name(stem.name + ".json").read_text())
        if meta.get("schema") != SCHEMA:
            raise DesignMapError(f"schema: expected {SCHEMA}, got {meta.get('schema')!r}")
        if meta.get("kind") != "design_map":
            raise DesignMapError(f"kind: expected 'design_map', got {meta.get('kind')!r}")
        with np.load(stem.with_name(stem.name + ".npz")) as z:
            fields = {k: z[f"field_{k}"].copy() for k in meta["fields"]}
            return cls(
                x=Axis(meta["x"], tuple(z["x"].tolist())),
                y=Axis(meta["y"], tuple(z["y"].tolist())),
                fields=fields,
                coeffs=z["coeffs"].copy(),
                status=z["status"].copy(),
                errors=dict(meta["errors"]),
                fixed=dict(meta["fixed"]),
                point=meta["point"],
                provenance=dict(meta["provenance"]),
                name=meta.get("name", ""),
            )

    # -- inverse use ---------------------------------------------------------------------
    def inverse(
        self,
        targets: Mapping[str, float],
        *,
        scales: Mapping[str, float] | None = None,
        bistable_only: bool = True,
        refine: int = 8,
    ) -> InverseMatch:
        r"""Cell parameters whose interpolated features come closest to ``targets``.

        Minimises :math:`\sum_k ((f_k(x, y) - t_k) / s_k)^2` over the map's rectangle,
        with :math:`f_k` the bilinear interpolant of field ``k`` over the grid and
        :math:`s_k` = ``scales[k]`` (default ``|t_k|``): a coarse search over the grid
        refined ``refine`` times per cell, then a bounded Nelder-Mead polish.

        Parameters
        ----------
        targets
            Field name -> wanted value, e.g. ``{"W_s": 6000.0, "eps_s": 0.25}``.
        scales
            Field name -> scale of its mismatch (same units as the field).
        bistable_only
            Only consider cells whose four corners are bistable.
        refine
            Subdivisions per grid interval for the coarse search.

        Returns
        -------
        InverseMatch
        """
        return _inverse(self, targets, scales, bistable_only, refine)


@dataclass(frozen=True)
class InverseMatch:
    """The closest design on a map to some target features.

    Attributes
    ----------
    params
        All cell parameters of the match (fixed ones included).
    predicted
        Interpolated features there.
    targets
        The targets asked for.
    rel_error
        ``(predicted - target) / scale`` per target.
    error
        RMS of ``rel_error``: 0 for a target the map reaches.
    nearest
        ``(i, j)`` of the nearest grid point.
    """

    params: dict[str, Any]
    predicted: dict[str, float]
    targets: dict[str, float]
    rel_error: dict[str, float]
    error: float
    nearest: tuple[int, int]


def _inverse(
    dm: DesignMap,
    targets: Mapping[str, float],
    scales: Mapping[str, float] | None,
    bistable_only: bool,
    refine: int,
) -> InverseMatch:
    from scipy.interpolate import RegularGridInterpolator
    from scipy.optimize import minimize

    if not targets:
        raise DesignMapError("targets: give at least one feature")
    unknown = [k for k in targets if k not in dm.fields]
    if unknown:
        raise DesignMapError(f"targets: unknown fields {unknown}; known: {sorted(dm.fields)}")
    x, y = dm.x.array, dm.y.array
    if x.size < 2 or y.size < 2:
        raise DesignMapError("inverse: needs at least two values on each axis")
    sc = {k: float((scales or {}).get(k, abs(t) or 1.0)) for k, t in targets.items()}
    ok = dm.status == STATUS_OK
    if bistable_only:
        ok &= dm.bistable
    interps = {}
    for k in targets:
        vals = np.where(ok, dm.fields[k], np.nan)
        interps[k] = RegularGridInterpolator((x, y), vals, bounds_error=False, fill_value=np.nan)

    def cost(pt: NDArray) -> NDArray:
        pts = np.atleast_2d(pt)
        c = np.zeros(pts.shape[0])
        for k, t in targets.items():
            c += ((interps[k](pts) - t) / sc[k]) ** 2
        return np.where(np.isfinite(c), c, np.inf)

    xf = np.interp(np.linspace(0, x.size - 1, refine * (x.size - 1) + 1), np.arange(x.size), x)
    yf = np.interp(np.linspace(0, y.size - 1, refine * (y.size - 1) + 1), np.arange(y.size), y)
    XX, YY = np.meshgrid(xf, yf, indexing="ij")
    grid = np.column_stack([XX.ravel(), YY.ravel()])
    cg = cost(grid)
    if not np.isfinite(cg).any():
        raise DesignMapError("inverse: no admissible (bistable, computed) cell on the map")
    start = grid[int(np.argmin(cg))]
    span = np.array([x[-1] - x[0], y[-1] - y[0]])

    def f(z: NDArray) -> float:
        v = float(cost(start + z * span)[0])
        return v if math.isfinite(v) else 1e300

    lo = (np.array([x[0], y[0]]) - start) / span
    hi = (np.array([x[-1], y[-1]]) - start) / span
    res = minimize(
        f,
        np.zeros(2),
        method="Nelder-Mead",
        bounds=list(zip(lo, hi, strict=True)),
        options={"xatol": 1e-9, "fatol": 1e-14, "initial_simplex": [[0, 0], [0.02, 0], [0, 0.02]]},
    )
    best = start + res.x * span if res.fun <= cg.min() else start
    pred = {k: float(interps[k](best[None, :])[0]) for k in targets}
    rel = {k: (pred[k] - float(t)) / sc[k] for k, t in targets.items()}
    err = float(np.sqrt(np.mean(np.square(list(rel.values())))))
    nearest = (int(np.argmin(np.abs(x - best[0]))), int(np.argmin(np.abs(y - best[1]))))
    params = {**dm.fixed, dm.x.name: float(best[0]), dm.y.name: float(best[1])}
    logger.info("inverse: %s -> %s (rms relative error %.3g)", dict(targets), params, err)
    return InverseMatch(params, pred, {k: float(v) for k, v in targets.items()}, rel, err, nearest)


def axis(name: str, values: Iterable[float] | ArrayLike) -> Axis:
    """Shorthand: :class:`Axis` from any iterable of values."""
    return Axis(name, tuple(float(v) for v in np.asarray(list(values), dtype=float)))
