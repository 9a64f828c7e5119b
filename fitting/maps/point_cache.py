r"""The design-map point cache: one JSON file per finished point, written atomically.

A point is keyed by the point function's name, the code version and its parameters
(SHA-256), so a killed sweep resumes without recomputing and a code change recomputes.
Files are written to a temporary file in the same folder and :func:`os.replace`\ d, so
a reader never sees a torn file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cellfea.provenance import samm_version

__all__ = ["PointCache", "atomic_write_text", "code_version", "jsonable"]

logger = logging.getLogger(__name__)

_FILE_MODE = 0o644  # permissions of cache and map files


def code_version(packages: Sequence[str] = ("cellfea", "fitting")) -> str:
    """``samm`` version plus a hash of the sources a point depends on.

    Parameters
    ----------
    packages
        Import packages whose ``.py`` files are hashed (default: the cell FEA and fitting).

    Returns
    -------
    str
        ``"<version>+<sha256[:12]>"``; a changed source file changes it, so cached points
        of older code are not reused.
    """
    import importlib

    h = hashlib.sha256()
    for name in packages:
        mod = importlib.import_module(name)
        root = Path(mod.__file__ or "").parent
        for path in sorted(root.rglob("*.py")):
            h.update(path.relative_to(root.parent).as_posix().encode())
            h.update(path.read_bytes())
    return f"{samm_version()}+{h.hexdigest()[:12]}"


def _canonical_params(params: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in sorted(params):
        v = params[k]
        out[k] = float(v) if isinstance(v, int | float | np.floating | np.integer) else v
    return out


def jsonable(x: Any) -> Any:
    """Record values as JSON: nan -> None, numpy scalars and arrays -> Python."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return None if not math.isfinite(float(x)) else float(x)
    return x


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and os.replace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _FILE_MODE)  # mkstemp makes 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
        """SHA-256 (24 hex digits) of point name, code version and parameters."""
        text = json.dumps(
            {"point": self.point, "version": self.version, "params": _canonical_params(params)},
            sort_keys=True,
        )
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    def path(self, params: Mapping[str, Any]) -> Path:
        """File of the point ``params``."""
        return self.root / f"{self.key(params)}.json"

    def get(self, params: Mapping[str, Any]) -> dict[str, Any] | None:
        """The cached record of ``params``, or ``None`` (also for an unreadable file)."""
        p = self.path(params)
        if not p.exists():
            return None
        try:
            rec = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:  # a torn file cannot exist, but be safe
            logger.warning("ignoring unreadable cache file %s: %s", p, exc)
            return None
        if rec.get("params") != jsonable(_canonical_params(params)):
            logger.warning("cache file %s holds other parameters; ignoring it", p)
            return None
        return dict(rec)

    def put(self, params: Mapping[str, Any], record: Mapping[str, Any]) -> Path:
        """Write ``record`` for ``params`` atomically; returns its path."""
        p = self.path(params)
        data = {
            **jsonable(dict(record)),
            "params": jsonable(_canonical_params(params)),
            "point": self.point,
            "version": self.version,
        }
        atomic_write_text(p, json.dumps(data, indent=1, sort_keys=True) + "\n")
        return p

    def __len__(self) -> int:
        return sum(1 for _ in self.root.glob("*.json")) if self.root.exists() else 0
