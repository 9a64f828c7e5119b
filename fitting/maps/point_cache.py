r"""The result cache of design-map points and of ``samm run``'s cell FEAs: one key, two stores.

Every cached result is keyed by :func:`cache_key`: a SHA-256 of what computes it (a point
function's name, or ``"cellfea.job.run_cell"``), its inputs as canonical JSON (a point's
parameters; a :class:`cellfea.job.CellJob`'s ``to_dict``) and :func:`code_version`, a
hash of the sources of the packages that compute it. A changed source file therefore
changes every key, and results of older code are recomputed, never served.

- :class:`PointCache`: one JSON file per finished design-map point (a
  :class:`~fitting.maps.executors.PointRecord`), read back into the type and validated;
  a malformed file is recomputed. A point being computed has a claim file
  (:meth:`PointCache.claim`), so that two sweeps on one cache share the points instead
  of both computing every one. A claim names its sweep (:class:`ClaimOwner`: host, boot
  id, pid, the process's start time and a random sweep id), and the sweep keeps a
  heartbeat file (:meth:`PointCache.alive`) fresh while it runs: a claim whose sweep's
  heartbeat is older than :data:`CLAIM_STALE_S`, or whose process is gone or is another
  process with the same pid, is stale and taken over.
- :class:`CellCache`: one folder per cell job (``curve.npz/json``, ``mesh.vtu``,
  ``fea.json``), written as a whole (a temporary folder, then renamed).

Files are written through a temporary file in the same folder and :func:`os.replace`\ d
(:func:`fitting.io.atomic_write_text`), so a reader never sees a torn file.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import logging
import os
import secrets
import shutil
import socket
import threading
import time
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cellfea.curve import EnergyCurve
from cellfea.job import CellJob, CellRun
from core.jsonio import atomic_write_text, jsonable, write_json
from core.provenance import samm_version
from fitting.io import write_vtu
from fitting.maps.executors import PointRecord

__all__ = [
    "CELL_JOB",
    "CLAIM_HEARTBEAT_S",
    "CLAIM_STALE_S",
    "CachedCell",
    "CellCache",
    "ClaimOwner",
    "PointCache",
    "atomic_write_text",
    "cache_key",
    "code_version",
    "jsonable",
]

logger = logging.getLogger(__name__)

CELL_JOB = "cellfea.job.run_cell"  # what computes a CellCache entry
CELL_PACKAGES = ("cellfea",)  # whose sources a cell curve depends on
CLAIM_HEARTBEAT_S = 5.0  # [s] a running sweep touches its heartbeat file this often
CLAIM_STALE_S = 60.0  # [s] a claim whose sweep's heartbeat is older than this is stale
CLAIM_GRACE_S = 10.0  # [s] a claim file that cannot be read yet (being written) is kept
_LIVE_SWEEPS: set[str] = set()  # sweep ids of this process that are running
ENTRY_FILES = ("curve.npz", "curve.json", "mesh.vtu", "fea.json")  # of a CellCache entry


def code_version(packages: Sequence[str] = ("cellfea", "fitting")) -> str:
    """``samm`` version plus a hash of the sources a result depends on.

    Parameters
    ----------
    packages
        Import packages whose ``.py`` files are hashed (default: the cell FEA and fitting).

    Returns
    -------
    str
        ``"<version>+<sha256[:12]>"``; a changed source file changes it, so cached results
        of older code are not reused.
    """
    h = hashlib.sha256()
    for name in packages:
        mod = importlib.import_module(name)
        root = Path(mod.__file__ or "").parent
        for path in sorted(root.rglob("*.py")):
            h.update(path.relative_to(root.parent).as_posix().encode())
            h.update(path.read_bytes())
    return f"{samm_version()}+{h.hexdigest()[:12]}"


def cache_key(what: str, inputs: Mapping[str, Any], version: str) -> str:
    """SHA-256 (24 hex digits) of ``what`` computes, its ``inputs`` and the code ``version``."""
    text = json.dumps(
        {"point": what, "version": version, "params": jsonable(dict(inputs))},
        sort_keys=True,
        allow_nan=False,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _canonical_params(params: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in sorted(params):
        v = params[k]
        out[k] = float(v) if isinstance(v, int | float | np.floating | np.integer) else v
    return out


class PointCache:
    """One JSON file per finished point, keyed by point function, parameters and code.

    Parameters
    ----------
    root
        Cache folder (created on demand).
    point
        Name of the point function (``module.qualname``).
    version
        Code version (see :func:`code_version`).
    """

    def __init__(self, root: str | Path, point: str, version: str) -> None:
        self.root = Path(root)
        self.point = point
        self.version = version

    def key(self, params: Mapping[str, Any]) -> str:
        """:func:`cache_key` of the point (numbers as floats)."""
        return cache_key(self.point, _canonical_params(params), self.version)

    def path(self, params: Mapping[str, Any]) -> Path:
        """File of the point ``params``."""
        return self.root / f"{self.key(params)}.json"

    def get(self, params: Mapping[str, Any]) -> PointRecord | None:
        """The cached record of ``params``, or ``None`` (also for a malformed file)."""
        p = self.path(params)
        if not p.exists():
            return None
        try:
            data = json.loads(p.read_text())
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
            if data.get("params") != jsonable(_canonical_params(params)):
                raise ValueError("it holds other parameters")
            rec = PointRecord.from_dict(data)
            if not rec.cacheable:
                raise ValueError("it holds an executor failure")
        except (OSError, ValueError) as exc:  # JSONDecodeError is a ValueError
            logger.warning("ignoring cache file %s (recomputing the point): %s", p, exc)
            return None
        return rec

    def put(self, params: Mapping[str, Any], record: PointRecord) -> Path | None:
        """Write ``record`` for ``params`` atomically; returns its path.

        A cache file that cannot be written (a folder in its place, a full disk) is a
        warning, not an error: the sweep keeps the result, only a rerun recomputes it.
        ``None`` then.
        """
        if not record.cacheable:
            raise ValueError("PointCache.put: executor failures are not cached")
        p = self.path(params)
        if p.is_dir() and not p.is_symlink():
            logger.warning("cache file %s is a folder: the point is not cached (remove the "
                           "folder)", p)
            return None
        data = {
            **jsonable(record.to_dict()),
            "params": jsonable(_canonical_params(params)),
            "point": self.point,
            "version": self.version,
        }
        try:
            write_json(p, data, indent=1, sort_keys=True)
        except OSError as exc:
            logger.warning("the point is not cached: %s: %s", p, exc.strerror or exc)
            return None
        return p

    def __len__(self) -> int:
        return sum(1 for _ in self.root.glob("*.json")) if self.root.exists() else 0

    # -- claims: two sweeps on one cache share the work -----------------------------------
    def claim_path(self, params: Mapping[str, Any]) -> Path:
        """Claim file of the point ``params`` (``<key>.claim``)."""
        return self.root / f"{self.key(params)}.claim"

    def heartbeat_path(self, owner: ClaimOwner) -> Path:
        """Heartbeat file of the sweep ``owner`` (``<sweep id>.sweep``)."""
        return self.root / f"{owner.sweep}.sweep"

    @contextmanager
    def alive(self, owner: ClaimOwner, period_s: float = CLAIM_HEARTBEAT_S
              ) -> Iterator[None]:
        """While inside, ``owner``'s heartbeat file is touched every ``period_s`` seconds.

        The sweep ``owner`` runs inside: its claims are live while its heartbeat is
        fresher than :data:`CLAIM_STALE_S` (a killed or hung sweep stops touching it; its
        claims are then taken over). The file is removed on exit.
        """
        hb = self.heartbeat_path(owner)
        self.root.mkdir(parents=True, exist_ok=True)
        for old in self.root.glob("*.sweep"):  # of killed sweeps, long dead
            if (age := _age(old)) is not None and age > 100 * CLAIM_STALE_S:
                old.unlink(missing_ok=True)
        write_json(hb, owner.to_dict())
        _LIVE_SWEEPS.add(owner.sweep)
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(period_s):
                try:
                    os.utime(hb)
                except FileNotFoundError:  # removed by someone: write it again
                    write_json(hb, owner.to_dict())
                except OSError as exc:  # pragma: no cover - a cache that went away
                    logger.warning("sweep heartbeat %s: %s", hb, exc)

        thread = threading.Thread(target=beat, name=f"sweep-heartbeat-{owner.sweep}",
                                  daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(timeout=2 * period_s)
            _LIVE_SWEEPS.discard(owner.sweep)
            hb.unlink(missing_ok=True)

    def claim(self, params: Mapping[str, Any], stale_s: float = CLAIM_STALE_S,
              owner: ClaimOwner | None = None) -> bool:
        """Claim the point for a sweep; ``False`` if another live sweep holds it.

        The claim is a file created with ``O_CREAT | O_EXCL`` (atomic on local and NFSv3+
        file systems) holding its :class:`ClaimOwner` and the time; ``owner`` is the
        sweep's (default: :meth:`ClaimOwner.of_this_process`), so that a pool worker
        claims for its sweep. A claim held by another live sweep is kept; a stale one
        (see :func:`claim_is_stale`) is taken over.
        """
        owner = owner if owner is not None else ClaimOwner.of_this_process()
        p = self.claim_path(params)
        self.root.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(p, os.O_CREAT | os.O_EXCL | os.O_WRONLY | _NOFOLLOW, 0o644)
            except FileExistsError:
                why = claim_is_stale(p, stale_s, self)
                if not why:
                    return False
                logger.warning("taking over the claim %s: %s", p, why)
                p.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as fh:
                json.dump({**owner.to_dict(), "time": time.time()}, fh)
            return True
        return False

    def release(self, params: Mapping[str, Any], owner: ClaimOwner | None = None) -> None:
        """Remove the claim of ``params`` if ``owner`` (default: this process) holds it."""
        owner = owner if owner is not None else ClaimOwner.of_this_process()
        p = self.claim_path(params)
        info = _claim_info(p)
        if info is not None and owner.holds(info):
            p.unlink(missing_ok=True)

    def held(self, params: Mapping[str, Any], stale_s: float = CLAIM_STALE_S) -> bool:
        """Whether a live sweep holds the claim of ``params`` (any sweep, this one too)."""
        p = self.claim_path(params)
        return p.exists() and not claim_is_stale(p, stale_s, self)

    def holder(self, params: Mapping[str, Any]) -> dict[str, Any] | None:
        """The claim record of ``params`` (host, pid, sweep, ...), ``None`` if unclaimed."""
        return _claim_info(self.claim_path(params))


_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


@dataclass(frozen=True)
class ClaimOwner:
    """Who holds a claim: one sweep of one process on one machine.

    A pid alone is no identity: after a SIGKILL or a restarted container the same pid
    may be a live, unrelated process, or this very sweep. ``boot_id`` and ``start`` (the
    process's start time since boot, in clock ticks) tell a reused pid from its first
    owner, and ``sweep`` (random, one per sweep) tells two sweeps of one process apart.

    Attributes
    ----------
    host
        Host name.
    pid
        Process id of the sweep.
    boot_id
        The kernel's boot id (``/proc/sys/kernel/random/boot_id``; ``""`` where none).
    start
        The process's start time (``/proc/PID/stat`` field 22; ``""`` where unknown).
    sweep
        A random id of the sweep (``""``: any sweep of this process).
    """

    host: str
    pid: int
    boot_id: str = ""
    start: str = ""
    sweep: str = ""

    @classmethod
    def of_this_process(cls, sweep: str = "") -> ClaimOwner:
        """The owner of claims made by this process (with a sweep id when given)."""
        pid = os.getpid()
        return cls(socket.gethostname(), pid, _boot_id(), _start_time(pid), sweep)

    @classmethod
    def new_sweep(cls) -> ClaimOwner:
        """The owner of a new sweep of this process (a fresh random sweep id)."""
        return cls.of_this_process(secrets.token_hex(8))

    def to_dict(self) -> dict[str, Any]:
        """The claim file's owner fields."""
        return asdict(self)

    def holds(self, info: Mapping[str, Any]) -> bool:
        """Whether the claim record ``info`` is this owner's."""
        return (info.get("host") == self.host and info.get("pid") == self.pid
                and info.get("sweep", "") == self.sweep
                and info.get("start", "") == self.start)


def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _start_time(pid: int) -> str:
    """Start time of process ``pid`` since boot (clock ticks), ``""`` if unknown or gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]  # field 22 (after pid, comm, state)
    except (OSError, IndexError):
        return ""


def _claim_info(p: Path) -> dict[str, Any] | None:
    try:
        info = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _age(p: Path) -> float | None:
    """Seconds since ``p`` was modified; ``None`` if it does not exist."""
    try:
        return time.time() - p.stat().st_mtime
    except FileNotFoundError:
        return None


def claim_is_stale(p: Path, stale_s: float = CLAIM_STALE_S, cache: PointCache | None = None
                   ) -> str:
    """Why the claim file ``p`` belongs to no live sweep; ``""`` when a live sweep holds it.

    Stale: released meanwhile; unreadable and older than :data:`CLAIM_GRACE_S`; its
    process is gone, or its pid now names another process (another start time), or
    names this process whose sweep has ended; its sweep's heartbeat (``cache``'s
    :meth:`PointCache.heartbeat_path`) is older than ``stale_s``, or missing while the
    claim itself is older than ``stale_s``.
    """
    age = _age(p)
    if age is None:
        return "released meanwhile"
    info = _claim_info(p)
    if info is None:  # being written, or garbage: stale once it is a few seconds old
        return f"unreadable for {age:.0f} s" if age > CLAIM_GRACE_S else ""
    pid, host = info.get("pid"), info.get("host")
    boot = info.get("boot_id", "")
    if (host == socket.gethostname() and (not boot or boot == _boot_id())
            and isinstance(pid, int) and not isinstance(pid, bool)):
        start = str(info.get("start", ""))
        if not _pid_alive(pid):
            return f"its process {pid} is gone"
        if start and _start_time(pid) not in ("", start):
            return f"pid {pid} is another process now (started at another time)"
        sweep = info.get("sweep", "")
        if pid == os.getpid() and start == _start_time(pid) and sweep and \
                sweep not in _LIVE_SWEEPS:
            return "this process holds it for a sweep that has ended"
    sweep = info.get("sweep", "")
    hb = cache.root / f"{sweep}.sweep" if cache is not None and sweep else None
    hb_age = _age(hb) if hb is not None else None
    if hb_age is None:  # no heartbeat to go by: the claim's own age
        return f"no heartbeat and {age:.0f} s old" if age > stale_s else ""
    return f"its sweep's heartbeat is {hb_age:.0f} s old" if hb_age > stale_s else ""


def _check_vtu(path: Path) -> None:
    """``ValueError`` unless ``path`` is a whole VTU file (it ends with ``</VTKFile>``)."""
    with path.open("rb") as fh:
        fh.seek(max(0, path.stat().st_size - 64))
        tail = fh.read()
    if b"</VTKFile>" not in tail:
        raise ValueError(f"{path.name} is truncated (no closing </VTKFile>)")


@dataclass(frozen=True)
class CachedCell:
    """A :class:`CellCache` entry read back.

    Attributes
    ----------
    path
        The entry's folder (``curve.npz``, ``curve.json``, ``mesh.vtu``, ``fea.json``).
    curve
        The energy curve (partial when ``failure``).
    failure
        Why the solve stopped early, or ``None``.
    wall_s
        Wall time of the original computation [s].
    n_elems
        Triangles of the mesh.
    """

    path: Path
    curve: EnergyCurve
    failure: str | None
    wall_s: float
    n_elems: int


class CellCache:
    """One folder per cell job, keyed by the job and the cell FEA's code.

    Parameters
    ----------
    root
        Cache folder (created on demand).
    version
        Code version in the key (default :func:`code_version` of ``cellfea``).
    """

    def __init__(self, root: str | Path, version: str | None = None) -> None:
        self.root = Path(root)
        self.version = code_version(CELL_PACKAGES) if version is None else version

    def path(self, job: CellJob) -> Path:
        """The entry folder of ``job``."""
        return self.root / cache_key(CELL_JOB, job.to_dict(), self.version)

    def get(self, job: CellJob) -> CachedCell | None:
        """The cached entry of ``job``, or ``None`` (also for a malformed entry)."""
        entry = self.path(job)
        if not (entry / "fea.json").is_file():
            return None
        try:
            rec = json.loads((entry / "fea.json").read_text())
            if not isinstance(rec, dict) or rec.get("job") != jsonable(job.to_dict()):
                raise ValueError("it holds another job")
            failure, wall, n = rec.get("failure"), rec.get("wall_s"), rec.get("n_elems")
            if not (failure is None or isinstance(failure, str)):
                raise ValueError(f"failure must be a text or null, got {failure!r}")
            if isinstance(wall, bool) or not isinstance(wall, int | float):
                raise ValueError(f"wall_s must be a number, got {wall!r}")
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"n_elems must be a positive integer, got {n!r}")
            missing = [f for f in ENTRY_FILES if not (entry / f).is_file()]
            if missing:
                raise ValueError(f"missing {missing}")
            _check_vtu(entry / "mesh.vtu")
            curve = EnergyCurve.load(entry / "curve")
            if curve.n < 1:
                raise ValueError("the curve has no point")
            if not np.all(np.isfinite(curve.W)) or not np.all(np.isfinite(curve.eps_vol)):
                raise ValueError("the curve holds non-finite strains or energies")
        except (OSError, ValueError, KeyError, TypeError, IndexError, EOFError,
                zipfile.BadZipFile) as exc:  # a truncated curve.npz is a BadZipFile
            logger.warning("ignoring cache entry %s (recomputing the cell): %s", entry, exc)
            return None
        return CachedCell(entry, curve, failure, float(wall), n)

    def put(self, run: CellRun) -> Path:
        """Write the entry of ``run`` as a whole; returns its folder."""
        entry = self.path(run.job)
        tmp = entry.with_name(entry.name + ".part")  # a killed run leaves no half entry
        _remove(tmp)
        tmp.mkdir(parents=True)
        run.curve.save(tmp / "curve")
        write_vtu(tmp / "mesh.vtu", run.mesh.p, run.mesh.t,
                  cell_data={"subdomain": run.mesh.subdomain_tags()})
        write_json(tmp / "fea.json", {"job": run.job.to_dict(), "failure": run.failure,
                                      "wall_s": run.wall_s, "n_elems": int(run.mesh.t.shape[1]),
                                      "code_version": self.version})
        _remove(entry)  # an older entry, or a file or link in its place
        tmp.rename(entry)
        return entry


def _remove(path: Path) -> None:
    """Remove ``path``: a folder with its files, or a file or link (never its target)."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)
