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
:mod:`fitting.maps.executors`, the cache in :mod:`fitting.maps.point_cache`, the
:class:`DesignMap` type (save, load, inverse) in :mod:`fitting.maps.map_data` and
:func:`map_trends` in :mod:`fitting.maps.trends`; all are re-exported here.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.provenance import Provenance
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
from fitting.maps.map_data import (
    FIELDS,
    STATUS_FAILED,
    STATUS_MISSING,
    STATUS_OK,
    Axis,
    DesignMap,
    InverseMatch,
    axis,
)
from fitting.maps.map_data import SCHEMA as SCHEMA
from fitting.maps.point_cache import CLAIM_STALE_S, ClaimOwner, PointCache, code_version
from fitting.maps.trends import map_trends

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

CLAIM_POLL_S = 0.5  # how often a sweep looks for points another sweep is computing [s]
WAIT_LOG_S = 30.0  # [s] how often a waiting sweep says on the log what it waits for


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
    owner: ClaimOwner | None = None,
) -> tuple[int, int]:
    """Run the ``todo`` points into ``outcomes`` (and the cache); ``(n_computed, n_failed)``.

    ``owner``: the sweep whose claims are released as the points finish.
    """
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
            cache.release(params, owner)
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
    owner: ClaimOwner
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
    owner: ClaimOwner | None = None,
) -> tuple[int, int, int]:
    """Compute the ``todo`` points this sweep can claim; wait for those another sweep holds.

    Returns ``(n_computed, n_failed, n_shared)``, ``n_shared``: points another sweep on the
    same cache computed. A point whose claim is released without a result (the other
    sweep was interrupted) or goes stale is claimed and computed here. While it waits,
    the sweep says on the log (every :data:`WAIT_LOG_S`) how many points and whose.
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
        owner = owner if owner is not None else ClaimOwner.new_sweep()
        fn = _Claimed(point_fn, cache, owner, retry_failed)
    batch = list(todo)
    logged = -math.inf
    while True:
        if batch:
            nc, nf = _compute(fn, ex, [(ij, params_of[ij]) for ij in batch], cache, outcomes,
                              on_point, total, owner)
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
            if time.monotonic() - logged >= WAIT_LOG_S:
                logged = time.monotonic()
                _log_waiting(cache, [params_of[ij] for ij in left])
            time.sleep(CLAIM_POLL_S)


def _log_waiting(cache: PointCache | None, params: list[dict[str, Any]]) -> None:
    """One line: how many points this sweep waits for, and which sweep holds them."""
    holders = sorted({f"pid {h.get('pid')} on {h.get('host')}" for p in params
                      if cache is not None and (h := cache.holder(p)) is not None})
    logger.info("waiting for %d point(s) that another sweep on this cache is computing "
                "(%s); its claims are taken over if its heartbeat stops for %g s",
                len(params), ", ".join(holders[:3]) or "claims being written", CLAIM_STALE_S)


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
    fixed = _check_grid(x, y, fixed)
    point = _point_name(point_fn)
    if version is None:
        version = code_version(getattr(point_fn, "code_packages", ("cellfea", "fitting")))
    cache = PointCache(cache_dir, point, version) if cache_dir is not None else None
    grid = [(i, j) for i in range(len(x.values)) for j in range(len(y.values))]
    params_of = {ij: {**fixed, x.name: x.values[ij[0]], y.name: y.values[ij[1]]} for ij in grid}
    total = len(grid)
    outcomes: dict[tuple[int, int], PointOutcome] = {}
    cached = _cache_reader(cache, params_of, retry_failed)
    todo = _serve_cached(grid, params_of, cached, outcomes, on_point)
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
    ex: Executor = executor if executor is not None else LocalExecutor()
    owner = ClaimOwner.new_sweep()
    t0 = time.perf_counter()
    try:
        with cache.alive(owner) if cache is not None else contextlib.nullcontext():
            counts = _claim_and_compute(point_fn, ex, todo, params_of, cache, cached,
                                        outcomes, on_point, total, retry_failed, owner)
    finally:  # claims released (and our executor closed) whatever happened
        if cache is not None:
            for ij in todo:
                cache.release(params_of[ij], owner)
        if executor is None:
            ex.close()
    if counts[2]:
        logger.info("sweep %s: %d points computed by another sweep on the same cache",
                    name or point, counts[2])
    wall = time.perf_counter() - t0
    prov = _sweep_provenance(version, ex, total, len(todo), counts, wall, cache_dir)
    return _assemble(x, y, fixed, point, outcomes, prov, name)


# -- the sweep's phases ------------------------------------------------------------------
def _check_grid(x: Axis, y: Axis, fixed: Mapping[str, Any] | None) -> dict[str, Any]:
    """The fixed parameters as a dict, once the axes and them do not clash."""
    fixed = dict(fixed or {})
    if x.name == y.name:
        raise DesignMapError(f"axes: x and y must differ, both are {x.name!r}")
    clash = {x.name, y.name} & set(fixed)
    if clash:
        raise DesignMapError(f"fixed: {sorted(clash)} are also swept")
    return fixed


def _cache_reader(
    cache: PointCache | None,
    params_of: dict[tuple[int, int], dict[str, Any]],
    retry_failed: bool,
) -> Callable[[tuple[int, int]], PointRecord | None]:
    """``ij -> record`` the cache serves for a point (``None``: compute it)."""

    def cached(ij: tuple[int, int]) -> PointRecord | None:
        rec = cache.get(params_of[ij]) if cache is not None else None
        if rec is not None and not _valid_result(rec):
            logger.warning("ignoring cache file %s (recomputing the point): a field is not a "
                           "number", cache.path(params_of[ij]))  # type: ignore[union-attr]
        return rec if _usable(rec, retry_failed) else None

    return cached


def _serve_cached(
    grid: list[tuple[int, int]],
    params_of: dict[tuple[int, int], dict[str, Any]],
    cached: Callable[[tuple[int, int]], PointRecord | None],
    outcomes: dict[tuple[int, int], PointOutcome],
    on_point: Callable[[PointOutcome, int, int], None] | None,
) -> list[tuple[int, int]]:
    """Put the cached points into ``outcomes``; returns the points left to compute."""
    todo: list[tuple[int, int]] = []
    for ij in grid:
        rec = cached(ij)
        if rec is not None:
            outcomes[ij] = PointOutcome(ij, params_of[ij], rec, cached=True)
            if on_point is not None:
                on_point(outcomes[ij], len(outcomes), len(grid))
        else:
            todo.append(ij)
    return todo


def _sweep_provenance(
    version: str,
    ex: Executor,
    total: int,
    n_todo: int,
    counts: tuple[int, int, int],
    wall: float,
    cache_dir: str | Path | None,
) -> dict[str, Any]:
    """The map's provenance record of one sweep."""
    n_computed, n_failed, n_shared = counts
    return Provenance(
        settings={
            "code_version": version,
            "executor": getattr(ex, "name", type(ex).__name__),
            "n_points": total,
            "n_computed": n_computed,
            "n_cached": total - n_todo,
            "n_shared": n_shared,
            "n_failed": n_failed,
            "sweep_wall_s": wall,
            "cache_dir": None if cache_dir is None else str(cache_dir),
        }
    ).to_dict()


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
