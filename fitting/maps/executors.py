"""Executors for design-map sweeps: local processes or threads, or a Dask cluster.

An executor runs a point function on many parameter sets and yields ``(index, record)``
as points finish. :func:`run_point` wraps the point function so that an ``Exception``
becomes a failed record (the sweep goes on) while a ``BaseException`` (a kill, Ctrl-C)
escapes. ``distributed`` is imported only by :class:`DaskExecutor`.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import math
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = [
    "DaskExecutor",
    "DesignMapError",
    "Executor",
    "LocalExecutor",
    "PointFunction",
    "make_executor",
    "run_point",
]

logger = logging.getLogger(__name__)

PointFunction = Callable[[dict[str, float]], dict[str, Any]]


class DesignMapError(ValueError):
    """A bad sweep specification or an unreadable design-map file."""


def run_point(fn: PointFunction, params: dict[str, float]) -> dict[str, Any]:
    """Run ``fn(params)``; an ``Exception`` becomes a failed record (BaseException escapes)."""
    t0 = time.perf_counter()
    try:
        result = fn(dict(params))
    except Exception as exc:
        return {
            "ok": False,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
            "wall_s": time.perf_counter() - t0,
        }
    return {"ok": True, "result": dict(result), "wall_s": time.perf_counter() - t0}


class Executor(Protocol):
    """Runs point functions; yields ``(item index, record)`` as points finish."""

    name: str

    def run(
        self, fn: PointFunction, items: Sequence[dict[str, float]]
    ) -> Iterator[tuple[int, dict[str, Any]]]:
        """Run ``fn`` on every item, in any order; a crash of a worker gives an error record."""
        ...

    def close(self) -> None:
        """Release workers."""
        ...


def _crash_record(exc: BaseException) -> dict[str, Any]:
    return {
        "ok": False,
        "error": f"{type(exc).__name__}: {exc} (executor failure, not cached)",
        "infrastructure": True,
        "wall_s": math.nan,
    }


_WORKER_LIMITS: list[Any] = []  # keeps the worker's threadpool limits alive


def _init_worker(blas_threads: int | None) -> None:
    """Process-pool initializer: cap BLAS/OpenMP threads in this worker."""
    if blas_threads is None:
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return
    _WORKER_LIMITS.append(threadpool_limits(limits=blas_threads))


@dataclass
class LocalExecutor:
    """Points on this machine: ``"process"`` pool (default), ``"thread"`` pool or ``"serial"``.

    Parameters
    ----------
    kind
        ``"process"``, ``"thread"`` or ``"serial"`` (in this process, in order: debugging).
    workers
        Pool size (default: ``os.cpu_count()``).
    start_method
        Multiprocessing start method for ``"process"``; ``"spawn"`` by default, since gmsh
        and threaded BLAS are not fork-safe. The point function must then be importable
        (a module-level function).
    blas_threads
        BLAS/OpenMP threads per worker process (``threadpoolctl``), 1 by default so that
        ``workers`` processes do not oversubscribe the cores; ``None`` leaves them.
    """

    kind: str = "process"
    workers: int | None = None
    start_method: str = "spawn"
    blas_threads: int | None = 1
    name: str = field(init=False, default="local")

    def __post_init__(self) -> None:
        if self.kind not in ("process", "thread", "serial"):
            raise DesignMapError(f"kind: 'process', 'thread' or 'serial', got {self.kind!r}")
        if self.workers is not None and self.workers < 1:
            raise DesignMapError(f"workers: need >= 1, got {self.workers}")
        self.name = f"local-{self.kind}"

    def run(
        self, fn: PointFunction, items: Sequence[dict[str, float]]
    ) -> Iterator[tuple[int, dict[str, Any]]]:
        """Yield ``(index, record)`` as points finish."""
        if self.kind == "serial":
            for k, params in enumerate(items):
                yield k, run_point(fn, params)
            return
        n = self.workers or os.cpu_count() or 1
        pool: cf.Executor
        if self.kind == "thread":
            pool = cf.ThreadPoolExecutor(max_workers=n)
        else:
            ctx = multiprocessing.get_context(self.start_method)
            pool = cf.ProcessPoolExecutor(
                max_workers=n,
                mp_context=ctx,
                initializer=_init_worker,
                initargs=(self.blas_threads,),
            )
        try:
            futures = {pool.submit(run_point, fn, params): k for k, params in enumerate(items)}
            for fut in cf.as_completed(futures):
                k = futures[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # worker died (BrokenProcessPool), pickling, ...
                    logger.error("point %d: executor failure: %s", k, exc)
                    rec = _crash_record(exc)
                yield k, rec
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        """Nothing to release (a pool lives for one :meth:`run`)."""


class DaskExecutor:
    """Points on a Dask distributed cluster (``dask[distributed]``, imported lazily).

    Parameters
    ----------
    address
        Scheduler address (``"tcp://host:8786"``) or anything ``distributed.Client``
        accepts (e.g. a ``LocalCluster``). Ignored when ``client`` is given.
    client
        An existing ``distributed.Client`` (not closed by :meth:`close`).
    """

    name = "dask"

    def __init__(self, address: Any = None, *, client: Any = None) -> None:
        try:
            import distributed
        except ImportError as exc:  # pragma: no cover - dask is a test dependency
            raise DesignMapError(
                "the Dask executor needs dask[distributed]: pip install 'samm[dask]'"
            ) from exc
        self._distributed = distributed
        if client is None:
            if address is None:
                raise DesignMapError("DaskExecutor: give a scheduler address or a client")
            client = distributed.Client(address)
            self._owns = True
        else:
            self._owns = False
        self.client = client

    def run(
        self, fn: PointFunction, items: Sequence[dict[str, float]]
    ) -> Iterator[tuple[int, dict[str, Any]]]:
        """Yield ``(index, record)`` as points finish on the cluster."""
        futures = [self.client.submit(run_point, fn, p, pure=False) for p in items]
        index = {f.key: k for k, f in enumerate(futures)}
        try:
            for fut in self._distributed.as_completed(futures):
                k = index[fut.key]
                try:
                    rec = fut.result()
                except Exception as exc:  # worker lost, deserialisation, ...
                    logger.error("point %d: dask failure: %s", k, exc)
                    rec = _crash_record(exc)
                yield k, rec
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        """Close the client if this executor opened it."""
        if self._owns:
            self.client.close()


def make_executor(
    kind: str = "process", workers: int | None = None, address: str | None = None
) -> Executor:
    """An executor from a config: a Dask one when ``address`` is given, else local.

    Parameters
    ----------
    kind
        ``"process"``, ``"thread"``, ``"serial"`` or ``"dask"``.
    workers
        Local pool size.
    address
        Dask scheduler address; implies ``kind = "dask"``.

    Returns
    -------
    Executor
    """
    if address or kind == "dask":
        if not address:
            raise DesignMapError("executor kind 'dask' needs a scheduler address")
        return DaskExecutor(address)
    return LocalExecutor(kind=kind, workers=workers)
