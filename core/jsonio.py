r"""The one JSON cleaner and atomic writer of samm.

Standard library and numpy only, so that every stage may import it without pulling a
solver:

- :func:`jsonable`: a JSON-safe copy (numpy scalars and arrays to Python, NaN and
  infinities to ``None``, tuples to lists);
- :func:`write_json` / :func:`atomic_write_text`: standard JSON written atomically (a
  temporary file in the same folder, then :func:`os.replace`\ d), so a reader never sees a
  torn file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FILE_MODE", "atomic_write_text", "jsonable", "write_json"]

FILE_MODE = 0o644  # permissions of written files (mkstemp makes 0600; results are shared)


def jsonable(x: Any) -> Any:
    """JSON-safe copy of ``x``: NaN/inf -> ``None``, numpy -> Python, tuples -> lists.

    Dict keys become strings. Other objects are returned as they are (and
    :func:`write_json` then refuses them: it writes standard JSON only).

    Examples
    --------
    >>> jsonable({"a": np.float64(1.5), "b": (np.int64(2), float("nan")), 3: np.bool_(True)})
    {'a': 1.5, 'b': [2, None], '3': True}
    """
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
        return float(x) if math.isfinite(float(x)) else None
    return x


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(
    path: str | Path, data: Any, *, indent: int | None = 2, sort_keys: bool = False
) -> None:
    """Write ``jsonable(data)`` to ``path`` atomically as standard JSON (NaN -> ``null``).

    Raises
    ------
    TypeError
        When ``data`` holds an object JSON cannot represent (a path, a dataclass, ...).
    """
    text = json.dumps(jsonable(data), indent=indent, sort_keys=sort_keys, allow_nan=False)
    atomic_write_text(path, text + "\n")
