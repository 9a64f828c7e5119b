"""Executors for design-map sweeps: local processes or threads, or a Dask cluster.

An executor runs a point function on many parameter sets and yields ``(index, record)``
as points finish, each record a :class:`PointRecord`. :func:`run_point` wraps the point
function so that an ``Exception`` becomes a failed record (status ``FAILED``: the sweep
goes on, and the failure is cached like a result) while a ``BaseException`` (a kill,
Ctrl-C) escapes; a worker that dies gives status ``INFRASTRUCTURE`` (never cached).
``distributed`` is imported only by :class:`DaskExecutor`.
"""

from __future__ import annotations

import concurrent.futures as cf
import enum
import logging
import math
import multiprocessing
import os
import signal
import threading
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
    "PointRecord",
    "PointStatus",
    "make_executor",
    "run_point",
]

logger = logging.getLogger(__name__)

PointFunction = Callable[[dict[str, float]], dict[str, Any]]


class DesignMapError(ValueError):
    """A bad sweep specification or an unreadable design-map file."""


class PointStatus(enum.Enum):
    """How a point ended."""

    OK = "ok"  # the point function returned its record
    FAILED = "failed"  # it raised (bad parameters, a solve that failed): cached
    INFRASTRUCTURE = "infrastructure"  # the executor failed (worker lost): not cached


@dataclass(frozen=True)
class PointRecord:
    """The outcome of one point function call.

    Attributes
    ----------
    status
        :class:`PointStatus`.
    result
        The point function's record (``OK`` only; ``{}`` otherwise).
    error
        ``"ExceptionType: message"`` of a failure (``""`` when ``OK``).
    traceback
        The failure's traceback text, if any.
    wall_s
        Wall time of the call [s] (``nan`` when unknown).
    """

    status: PointStatus
    result: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    traceback: str = ""
    wall_s: float = math.nan

    def __post_init__(self) -> None:
        if not isinstance(self.status, PointStatus):
            raise TypeError(f"PointRecord: status must be a PointStatus, got {self.status!r}")
        if self.status is PointStatus.OK and self.error:
            raise ValueError("PointRecord: an OK record carries no error")
        if self.status is not PointStatus.OK and not self.error:
            raise ValueError(f"PointRecord: a {self.status.value} record needs its error")

    @property
    def ok(self) -> bool:
        """Whether the point function returned."""
        return self.status is PointStatus.OK

    @property
    def cacheable(self) -> bool:
        """Results and failures of the point itself are cached; executor failures not."""
        return self.status is not PointStatus.INFRASTRUCTURE

    def to_dict(self) -> dict[str, Any]:
        """The cache file's form: ``{"ok", "result" | "error", "traceback", "wall_s"}``."""
        if self.ok:
            return {"ok": True, "result": dict(self.result), "wall_s": self.wall_s}
        out: dict[str, Any] = {"ok": False, "error": self.error, "traceback": self.traceback,
                               "wall_s": self.wall_s}
        if self.status is PointStatus.INFRASTRUCTURE:
            out["infrastructure"] = True
        return out

    @classmethod
    def from_dict(cls, d: Any) -> PointRecord:
        """Inverse of :meth:`to_dict`; ``ValueError`` for a malformed record."""
        if not isinstance(d, dict) or not isinstance(d.get("ok"), bool):
            raise ValueError("point record: need a table with a boolean 'ok'")
        wall = d.get("wall_s")
        if wall is None:
            wall = math.nan
        if isinstance(wall, bool) or not isinstance(wall, int | float):
            raise ValueError(f"point record: wall_s must be a number, got {wall!r}")
        if d["ok"]:
            res = d.get("result")
            if not isinstance(res, dict):
                raise ValueError("point record: an ok record needs a 'result' table")
            return cls(PointStatus.OK, dict(res), wall_s=float(wall))
        err, tb = d.get("error"), d.get("traceback", "")
        if not isinstance(err, str) or not err or not isinstance(tb, str):
            raise ValueError("point record: a failed record needs an 'error' text")
        infra = d.get("infrastructure", False) is True
        status = PointStatus.INFRASTRUCTURE if infra else PointStatus.FAILED
        return cls(status, error=err, traceback=tb, wall_s=float(wall))


def run_point(fn: PointFunction, params: dict[str, float]) -> PointRecord:
    """Run ``fn(params)``; an ``Exception`` becomes a failed record (BaseException escapes)."""
    t0 = time.perf_counter()
    try:
        result = fn(dict(params))
    except Exception as exc:
        return PointRecord(
            PointStatus.FAILED,
            error=f"{type(exc).__name__}: {exc}",
            traceback=traceback.format_exc(),
            wall_s=time.perf_counter() - t0,
        )
    return PointRecord(PointStatus.OK, dict(result), wall_s=time.perf_counter() - t0)


class Executor(Protocol):
    """Runs point functions; yields ``(item index, record)`` as points finish."""

    name: str

    def run(
        self, fn: PointFunction, items: Sequence[dict[str, float]]
    ) -> Iterator[tuple[int, PointRecord]]:
        """Run ``fn`` on every item, in any order; a crash of a worker gives an error record."""
        ...

    def close(self) -> None:
        """Release workers."""
        ...


def _crash_record(exc: BaseException) -> PointRecord:
    return PointRecord(
        PointStatus.INFRASTRUCTURE,
        error=f"{type(exc).__name__}: {exc} (executor failure, not cached)",
    )


_WORKER_LIMITS: list[Any] = []  # keeps the worker's threadpool limits alive


WATCHDOG_S = 1.0  # how often a pool worker checks that its parent is alive [s]


def _watch_parent(parent: int) -> None:
    """Exit this worker as soon as its parent process is gone (it was killed, SIGKILL)."""
    while True:
        time.sleep(WATCHDOG_S)
        if os.getppid() != parent:
            os._exit(70)


def _init_worker(blas_threads: int | None, parent: int | None = None) -> None:
    """Process-pool initializer: ignore Ctrl-C, watch the parent, cap BLAS threads.

    Ctrl-C in a terminal reaches the whole process group; the parent handles it (it
    terminates the workers), so a worker ignores SIGINT instead of printing a traceback.
    A watchdog thread ends the worker when its parent dies (no orphaned workers).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent is not None:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                         name="samm-parent-watchdog").start()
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
    ) -> Iterator[tuple[int, PointRecord]]:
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
                initargs=(self.blas_threads, os.getpid()),
            )
        finished = False
        futures: dict[cf.Future, int] = {}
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
            finished = True
        finally:
            if finished:
                pool.shutdown(wait=True)
            else:  # interrupted (Ctrl-C, SIGTERM) or abandoned: stop now, not after the points
                _abort(pool, futures)

    def close(self) -> None:
        """Nothing to release (a pool lives for one :meth:`run`)."""


def _abort(pool: cf.Executor, futures: dict[cf.Future, int], grace_s: float = 5.0) -> None:
    """Cancel the pending points and terminate the running ones (process pools).

    A thread pool's running points cannot be stopped; they finish in the background and
    their results are dropped.
    """
    for fut in futures:
        fut.cancel()
    procs = list((getattr(pool, "_processes", None) or {}).values())  # CPython: {pid: Process}
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + grace_s
    for proc in procs:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():  # pragma: no cover - ignored SIGTERM
            proc.kill()
    if procs:
        logger.warning("sweep interrupted: %d worker process(es) terminated, %d point(s) "
                       "cancelled", len(procs), sum(not f.done() or f.cancelled()
                                                    for f in futures))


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
    ) -> Iterator[tuple[int, PointRecord]]:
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
