r"""Design maps: features of the cell's double well over a grid of two cell parameters.

The paper's Fig. 2C and 2E (Khajehtourian & Kochmann, Front. Robot. AI 8:673478 (2021),
doi 10.3389/frobt.2021.673478) map the open-state energy W(eps_s), the barrier
W(eps_b) - W(eps_s) and the open-state strain eps_s over (a, b) at c = 0.025 L and over
(a, c) at b = 0.1 L. A map here is a sweep of a *point function* ``params -> record``
over the grid of any two parameters (the others fixed):

- :func:`fitting.maps.map_points.cell_point` builds the cell, runs the cell FEA and fits it;
- :func:`fitting.maps.map_points.analytic_point` is a closed-form family of double wells
  with the paper's trends, for tests, demos and benchmarks.

The sweep is embarrassingly parallel. An :class:`Executor` runs the points: local
processes by default (:class:`LocalExecutor`, :mod:`concurrent.futures`), or a Dask
distributed cluster (:class:`DaskExecutor`, imported only when used). Every finished
point is written atomically (temporary file, then :func:`os.replace`) to a
:class:`PointCache` keyed by the point function, its parameters and the code version, so
a killed sweep resumes where it stopped. A point that raises is recorded with its error
(and cached, unless ``retry_failed``) while the others go on. The executors live in
:mod:`fitting.maps.executors`, the cache in :mod:`fitting.maps.point_cache`; both are
re-exported here.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import socket
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellfea.provenance import Provenance
from fitting.io import atomic_write_text, jsonable
from fitting.maps.executors import (
    DaskExecutor,
    DesignMapError,
    Executor,
    LocalExecutor,
    PointFunction,
    PointRecord,
    PointStatus,
    make_executor,
)
from fitting.maps.point_cache import PointCache, code_version

__all__ = [
    "FIELDS",
    "Axis",
    "DaskExecutor",
    "DesignMap",
    "DesignMapError",
    "Executor",
    "InverseMatch",
    "LocalExecutor",
    "PointCache",
    "PointOutcome",
    "PointRecord",
    "PointStatus",
    "axis",
    "code_version",
    "make_executor",
    "map_trends",
    "sweep",
]

logger = logging.getLogger(__name__)

SCHEMA = 1
CLAIM_POLL_S = 0.5  # how often a sweep looks for points another sweep is computing [s]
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


@dataclass(frozen=True)
class PointOutcome:
    """What the sweep learned about one grid point.

    Attributes
    ----------
    index
        ``(i, j)``: position along the x and y axes.
    params
        All parameters of the point (fixed and swept).
    record
        The :class:`PointRecord` (status, result or error, wall time).
    cached
        Whether it came from the cache (not recomputed).
    """

    index: tuple[int, int]
    params: dict[str, float]
    record: PointRecord
    cached: bool

    @property
    def ok(self) -> bool:
        """Whether the point function returned."""
        return self.record.ok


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


# -- the sweep -----------------------------------------------------------------------------
def _point_name(fn: Callable[..., Any]) -> str:
    name = getattr(fn, "point_name", None)
    if name:
        return str(name)
    mod = getattr(fn, "__module__", "?")
    qual = getattr(fn, "__qualname__", type(fn).__name__)
    return f"{mod}.{qual}"


def _assemble(
    x: Axis,
    y: Axis,
    fixed: dict[str, Any],
    point: str,
    outcomes: dict[tuple[int, int], PointOutcome],
    provenance: dict[str, Any],
    name: str,
) -> DesignMap:
    shape = (len(x.values), len(y.values))
    fields = {k: np.full(shape, np.nan) for k in FIELDS}
    status = np.full(shape, STATUS_MISSING, dtype=np.int8)
    errors: dict[str, str] = {}
    rows: dict[tuple[int, int], list[float]] = {}
    for (i, j), out in outcomes.items():
        rec = out.record
        if not rec.ok:
            status[i, j] = STATUS_FAILED
            errors[f"{i},{j}"] = rec.error
            continue
        status[i, j] = STATUS_OK
        res = rec.result
        for k in FIELDS:
            v = rec.wall_s if k == "wall_s" else res.get(k)
            if v is None:
                continue
            fields[k][i, j] = float(v)
        rows[(i, j)] = [float(c) for c in res.get("coeffs", [])]
    n_coef = max((len(c) for c in rows.values()), default=0)
    coeffs = np.full((*shape, n_coef), np.nan)
    for (i, j), c in rows.items():
        coeffs[i, j, : len(c)] = c
    return DesignMap(x, y, fields, coeffs, status, errors, fixed, point, provenance, name)


def _compute(
    point_fn: PointFunction,
    ex: Executor,
    todo: list[tuple[tuple[int, int], dict[str, Any]]],
    cache: PointCache | None,
    outcomes: dict[tuple[int, int], PointOutcome],
    on_point: Callable[[PointOutcome, int, int], None] | None,
    total: int,
) -> tuple[int, int]:
    """Run the ``todo`` points into ``outcomes`` (and the cache); ``(n_computed, n_failed)``."""
    n_computed = n_failed = 0
    if not todo:
        return 0, 0
    for k, rec in ex.run(point_fn, [params for _, params in todo]):
        ij, params = todo[k]
        if rec.ok and rec.result.get(ELSEWHERE):
            continue  # another sweep computes it (see _Claimed)
        out = PointOutcome(ij, params, rec, cached=False)
        outcomes[ij] = out
        n_computed += 1
        if not out.ok:
            n_failed += 1
            logger.warning("point %s %s failed: %s", ij, params, rec.error)
        if cache is not None:
            if rec.cacheable:
                cache.put(params, rec)
            cache.release(params)
        if on_point is not None:
            on_point(out, len(outcomes), total)
    return n_computed, n_failed


ELSEWHERE = "__claimed_elsewhere__"  # result key: another sweep holds (or finished) the point


@dataclass(frozen=True)
class _Claimed:
    """A point function that first claims its point for the sweep (run in the worker).

    Claiming where the point starts, not when the sweep submits it, lets two sweeps on
    one cache split the grid as they go. A point another sweep holds, or has finished,
    returns ``{ELSEWHERE: True}`` at once; the sweep then waits for it.
    """

    fn: PointFunction
    cache: PointCache
    owner: tuple[str, int]
    retry_failed: bool = False

    def __call__(self, params: dict[str, Any]) -> dict[str, Any]:
        if not self.cache.claim(params, owner=self.owner):
            return {ELSEWHERE: True}
        if _usable(self.cache.get(params), self.retry_failed):  # finished meanwhile
            self.cache.release(params, owner=self.owner)
            return {ELSEWHERE: True}
        return self.fn(params)


def _claim_and_compute(
    point_fn: PointFunction,
    ex: Executor,
    todo: list[tuple[int, int]],
    params_of: dict[tuple[int, int], dict[str, Any]],
    cache: PointCache | None,
    cached: Callable[[tuple[int, int]], PointRecord | None],
    outcomes: dict[tuple[int, int], PointOutcome],
    on_point: Callable[[PointOutcome, int, int], None] | None,
    total: int,
    retry_failed: bool = False,
) -> tuple[int, int, int]:
    """Compute the ``todo`` points this sweep can claim; wait for those another sweep holds.

    Returns ``(n_computed, n_failed, n_shared)``, ``n_shared``: points another sweep on the
    same cache computed. A point whose claim is released without a result (the other
    sweep was interrupted) or goes stale is claimed and computed here.
    """
    n_computed = n_failed = n_shared = 0

    def take(ij: tuple[int, int], rec: PointRecord) -> None:
        nonlocal n_shared
        outcomes[ij] = PointOutcome(ij, params_of[ij], rec, cached=True)
        n_shared += 1
        if on_point is not None:
            on_point(outcomes[ij], len(outcomes), total)

    fn: PointFunction = point_fn
    if cache is not None:
        fn = _Claimed(point_fn, cache, (socket.gethostname(), os.getpid()), retry_failed)
    batch = list(todo)
    while True:
        if batch:
            nc, nf = _compute(fn, ex, [(ij, params_of[ij]) for ij in batch], cache, outcomes,
                              on_point, total)
            n_computed, n_failed = n_computed + nc, n_failed + nf
        for ij in todo:
            if ij not in outcomes and (rec := cached(ij)) is not None:
                take(ij, rec)  # finished by another sweep on the same cache
        left = [ij for ij in todo if ij not in outcomes]
        if not left:
            return n_computed, n_failed, n_shared
        # points whose claim was released without a result, or went stale: ours now
        batch = [ij for ij in left if cache is None or not cache.held(params_of[ij])]
        if not batch:  # the others are computing them: look again shortly
            time.sleep(CLAIM_POLL_S)


def sweep(
    point_fn: PointFunction,
    x: Axis,
    y: Axis,
    *,
    fixed: Mapping[str, Any] | None = None,
    cache_dir: str | Path | None = None,
    executor: Executor | None = None,
    version: str | None = None,
    retry_failed: bool = False,
    on_point: Callable[[PointOutcome, int, int], None] | None = None,
    name: str = "",
) -> DesignMap:
    """Run ``point_fn`` over the grid ``x`` by ``y`` and collect a :class:`DesignMap`.

    Parameters
    ----------
    point_fn
        ``params -> record`` with the keys of :data:`FIELDS` (missing ones become ``nan``)
        and ``"coeffs"``; must be picklable for process or Dask executors.
    x, y
        The swept axes (their names must differ and not be in ``fixed``).
    fixed
        The parameters held fixed.
    cache_dir
        Folder of the point cache; ``None`` keeps nothing (no resume).
    executor
        Where points run (default: :class:`LocalExecutor` with processes).
    version
        Code version in the cache key (default :func:`code_version` of the packages in
        ``point_fn.code_packages``, else of ``cellfea`` and ``fitting``).
    retry_failed
        Recompute points cached as failed.
    on_point
        Called as ``on_point(outcome, n_done, n_total)`` after every point, cached or not
        (progress bars).
    name
        Label of the map.

    Returns
    -------
    DesignMap
    """
    fixed = dict(fixed or {})
    if x.name == y.name:
        raise DesignMapError(f"axes: x and y must differ, both are {x.name!r}")
    clash = {x.name, y.name} & set(fixed)
    if clash:
        raise DesignMapError(f"fixed: {sorted(clash)} are also swept")
    point = _point_name(point_fn)
    if version is None:
        version = code_version(getattr(point_fn, "code_packages", ("cellfea", "fitting")))
    cache = PointCache(cache_dir, point, version) if cache_dir is not None else None
    grid = [(i, j) for i in range(len(x.values)) for j in range(len(y.values))]
    params_of = {ij: {**fixed, x.name: x.values[ij[0]], y.name: y.values[ij[1]]} for ij in grid}
    total = len(grid)
    outcomes: dict[tuple[int, int], PointOutcome] = {}
    todo: list[tuple[int, int]] = []

    def cached(ij: tuple[int, int]) -> PointRecord | None:
        rec = cache.get(params_of[ij]) if cache is not None else None
        if rec is not None and not _valid_result(rec):
            logger.warning("ignoring cache file %s (recomputing the point): a field is not a "
                           "number", cache.path(params_of[ij]))  # type: ignore[union-attr]
        return rec if _usable(rec, retry_failed) else None

    for ij in grid:
        rec = cached(ij)
        if rec is not None:
            outcomes[ij] = PointOutcome(ij, params_of[ij], rec, cached=True)
            if on_point is not None:
                on_point(outcomes[ij], len(outcomes), total)
        else:
            todo.append(ij)
    logger.info(
        "sweep %s: %d points, %d cached, %d to compute (%s over %s x %s)",
        name or point,
        total,
        total - len(todo),
        len(todo),
        point,
        x.name,
        y.name,
    )
    own = executor is None
    ex: Executor = executor if executor is not None else LocalExecutor()
    t0 = time.perf_counter()
    try:
        n_computed, n_failed, n_shared = _claim_and_compute(
            point_fn, ex, todo, params_of, cache, cached, outcomes, on_point, total,
            retry_failed)
    finally:
        if cache is not None:
            for ij in todo:
                cache.release(params_of[ij])
        if own:
            ex.close()
    if n_shared:
        logger.info("sweep %s: %d points computed by another sweep on the same cache",
                    name or point, n_shared)
    wall = time.perf_counter() - t0
    prov = Provenance(
        settings={
            "code_version": version,
            "executor": getattr(ex, "name", type(ex).__name__),
            "n_points": total,
            "n_computed": n_computed,
            "n_cached": total - len(todo),
            "n_shared": n_shared,
            "n_failed": n_failed,
            "sweep_wall_s": wall,
            "cache_dir": None if cache_dir is None else str(cache_dir),
        }
    ).to_dict()
    return _assemble(x, y, fixed, point, outcomes, prov, name)


def _usable(rec: PointRecord | None, retry_failed: bool) -> bool:
    """Whether a cached record is served (valid, and not a failure to retry)."""
    return rec is not None and _valid_result(rec) and (rec.ok or not retry_failed)


def _valid_result(rec: PointRecord) -> bool:
    """Whether a cached record's fields are what :func:`_assemble` reads (numbers)."""
    if not rec.ok:
        return True
    res = rec.result
    num = (int, float)
    if any(not (res.get(k) is None or isinstance(res.get(k), num)) for k in FIELDS):
        return False
    co = res.get("coeffs", [])
    return isinstance(co, list) and all(isinstance(c, num) and not isinstance(c, bool)
                                        for c in co)


def axis(name: str, values: Iterable[float] | ArrayLike) -> Axis:
    """Shorthand: :class:`Axis` from any iterable of values."""
    return Axis(name, tuple(float(v) for v in np.asarray(list(values), dtype=float)))


def _axis_trends(
    dm: DesignMap,
    Ws: NDArray,
    es: NDArray,
    prefix: str,
    scale: float,
    spread: Callable[[NDArray], float | None],
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for ax_k, ax in enumerate((dm.x, dm.y)):
        p = ax.array
        sp, ll, sl, r2 = [], [], [], []
        for m in range(dm.shape[1 - ax_k]):
            w = Ws[:, m] if ax_k == 0 else Ws[m, :]
            e = es[:, m] if ax_k == 0 else es[m, :]
            good = np.isfinite(w) & np.isfinite(e)
            if good.sum() < 2:
                continue
            s = spread(w[good])
            if s is not None:
                sp.append(s)
            if (w[good] > 0).all() and (p[good] > 0).all():
                ll.append(np.polyfit(np.log(p[good]), np.log(w[good]), 1)[0])
            coef = np.polyfit(p[good] / scale, e[good], 1)
            sl.append(coef[0])
            resid = e[good] - np.polyval(coef, p[good] / scale)
            tot = np.sum((e[good] - e[good].mean()) ** 2)
            if good.sum() >= 3 and tot > (1e-9 * np.abs(e[good]).mean()) ** 2 * good.sum():
                r2.append(1.0 - np.sum(resid**2) / tot)
        out[f"{prefix}W_s_rel_spread_along_{ax.name}"] = float(np.mean(sp)) if sp else None
        out[f"{prefix}W_s_loglog_slope_{ax.name}"] = float(np.mean(ll)) if ll else None
        out[f"{prefix}eps_s_slope_{ax.name}"] = float(np.mean(sl)) if sl else None
        out[f"{prefix}eps_s_linearity_{ax.name}"] = float(np.mean(r2)) if r2 else None
    return out


def map_trends(dm: DesignMap) -> dict[str, Any]:
    """The paper's Fig. 2 trends, as numbers computed on a map.

    Over the bistable points:

    - ``W_s_rel_spread``: ``(max - min) / mean`` of W(eps_s) over the whole map (the
      paper: nearly constant over (a, b) at fixed c);
    - ``W_s_rel_spread_along_<p>``: the same along each axis, averaged over the other;
    - ``W_s_loglog_slope_<p>``: d ln W_s / d ln p, averaged over the other axis (the
      paper: W_s grows with c; a c^3 hinge-bending law gives 3);
    - ``eps_s_slope_<p>``: d eps_s / d (p / L) and ``eps_s_linearity_<p>``: R^2 of a line
      (the paper: eps_s grows about linearly with a);
    - ``stiffness_past_rel_spread``: ``(max - min) / mean`` of the stiffness past the
      open state (the paper: approximately independent of the parameters);
    - ``open_*``: the same from the open branch's own minimum (``open_W_s``,
      ``open_eps_s``) of cell FEA maps, defined also where the envelope hides the well.

    Parameters
    ----------
    dm
        The map.

    Returns
    -------
    dict
        Numbers (``None`` where the map has too few bistable points).
    """
    ok = (dm.status == STATUS_OK) & dm.bistable
    L = dm.fixed.get("L")
    scale = float(L) if isinstance(L, int | float) and L > 0 else 1.0
    out: dict[str, Any] = {"n_bistable": int(ok.sum()), "n_points": int(ok.size)}

    def spread(v: NDArray) -> float | None:
        v = v[np.isfinite(v)]
        return float(np.ptp(v) / np.mean(v)) if v.size >= 2 and np.mean(v) != 0 else None

    Ws = np.where(ok, dm.fields["W_s"], np.nan)
    es = np.where(ok, dm.fields["eps_s"], np.nan)
    out["W_s_rel_spread"] = spread(Ws)
    out["stiffness_past_rel_spread"] = spread(np.where(ok, dm.fields["stiffness_past"], np.nan))
    out.update(_axis_trends(dm, Ws, es, "", scale, spread))
    if "open_W_s" in dm.fields and np.isfinite(dm.fields["open_W_s"]).any():
        # the open branch's own minimum (cell FEA): defined also where the envelope hides it
        done = dm.status == STATUS_OK
        Wo = np.where(done, dm.fields["open_W_s"], np.nan)
        eo = np.where(done, dm.fields["open_eps_s"], np.nan)
        out["open_W_s_rel_spread"] = spread(Wo)
        out.update(_axis_trends(dm, Wo, eo, "open_", scale, spread))
    return out
