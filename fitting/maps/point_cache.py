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
  of both computing every one.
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
import shutil
import socket
import time
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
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
    "CachedCell",
    "CellCache",
    "PointCache",
    "atomic_write_text",
    "cache_key",
    "code_version",
    "jsonable",
]

logger = logging.getLogger(__name__)

CELL_JOB = "cellfea.job.run_cell"  # what computes a CellCache entry
CELL_PACKAGES = ("cellfea",)  # whose sources a cell curve depends on
CLAIM_STALE_S = 6 * 3600.0  # a claim older than this is stale even if its process lives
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

    def put(self, params: Mapping[str, Any], record: PointRecord) -> Path:
        """Write ``record`` for ``params`` atomically; returns its path."""
        if not record.cacheable:
            raise ValueError("PointCache.put: executor failures are not cached")
        p = self.path(params)
        data = {
            **jsonable(record.to_dict()),
            "params": jsonable(_canonical_params(params)),
            "point": self.point,
            "version": self.version,
        }
        write_json(p, data, indent=1, sort_keys=True)
        return p

    def __len__(self) -> int:
        return sum(1 for _ in self.root.glob("*.json")) if self.root.exists() else 0

    # -- claims: two sweeps on one cache share the work -----------------------------------
    def claim_path(self, params: Mapping[str, Any]) -> Path:
        """Claim file of the point ``params`` (``<key>.claim``)."""
        return self.root / f"{self.key(params)}.claim"

    def claim(self, params: Mapping[str, Any], stale_s: float = CLAIM_STALE_S,
              owner: tuple[str, int] | None = None) -> bool:
        """Claim the point for a sweep; ``False`` if another live sweep holds it.

        The claim is a file created with ``O_CREAT | O_EXCL`` (atomic on local and NFSv3+
        file systems) holding the owner's host, pid and time; ``owner`` is the sweep's
        ``(host, pid)`` (default: this process), so that a pool worker claims for its
        sweep. A claim is stale, and taken over, when its process is gone (same host) or
        it is older than ``stale_s``.
        """
        host, pid = owner if owner is not None else (socket.gethostname(), os.getpid())
        p = self.claim_path(params)
        self.root.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(p, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                if not _stale(p, stale_s):
                    return False
                logger.warning("taking over the stale claim %s", p)
                p.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as fh:
                json.dump({"host": host, "pid": pid, "time": time.time()}, fh)
            return True
        return False

    def release(self, params: Mapping[str, Any], owner: tuple[str, int] | None = None) -> None:
        """Remove the claim of ``params`` if ``owner`` (default: this process) holds it."""
        host, pid = owner if owner is not None else (socket.gethostname(), os.getpid())
        p = self.claim_path(params)
        info = _claim_info(p)
        if info is not None and info.get("pid") == pid and info.get("host") == host:
            p.unlink(missing_ok=True)

    def held(self, params: Mapping[str, Any], stale_s: float = CLAIM_STALE_S) -> bool:
        """Whether a live sweep holds the claim of ``params`` (any sweep, this one too)."""
        p = self.claim_path(params)
        return p.exists() and not _stale(p, stale_s)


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


def _stale(p: Path, stale_s: float) -> bool:
    """Whether the claim file ``p`` belongs to no live sweep."""
    try:
        age = time.time() - p.stat().st_mtime
    except FileNotFoundError:
        return True  # released meanwhile
    if age > stale_s:
        return True
    info = _claim_info(p)
    if info is None:  # being written, or garbage: stale once it is a few seconds old
        return age > 10.0
    pid = info.get("pid")
    if info.get("host") == socket.gethostname() and isinstance(pid, int) and \
            not isinstance(pid, bool):
        return not _pid_alive(pid)
    return False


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
            curve = EnergyCurve.load(entry / "curve")
            if curve.n < 1:
                raise ValueError("the curve has no point")
        except (OSError, ValueError, KeyError, TypeError, IndexError, EOFError,
                zipfile.BadZipFile) as exc:  # a truncated curve.npz is a BadZipFile
            logger.warning("ignoring cache entry %s (recomputing the cell): %s", entry, exc)
            return None
        return CachedCell(entry, curve, failure, float(wall), n)

    def put(self, run: CellRun) -> Path:
        """Write the entry of ``run`` as a whole; returns its folder."""
        entry = self.path(run.job)
        tmp = entry.with_name(entry.name + ".part")  # a killed run leaves no half entry
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        run.curve.save(tmp / "curve")
        write_vtu(tmp / "mesh.vtu", run.mesh.p, run.mesh.t,
                  cell_data={"subdomain": run.mesh.subdomain_tags()})
        write_json(tmp / "fea.json", {"job": run.job.to_dict(), "failure": run.failure,
                                      "wall_s": run.wall_s, "n_elems": int(run.mesh.t.shape[1]),
                                      "code_version": self.version})
        if entry.exists():
            shutil.rmtree(entry)
        tmp.rename(entry)
        return entry
