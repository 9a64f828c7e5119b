r"""Small shared readers and writers: JSON records, table-key checks, the samm version.

The one JSON cleaner and writer and the one key checker of the project. Standard library
and numpy only, so that every stage (``cellfea`` excepted, which sits below ``fitting``
and needs none of it) may import it without pulling a solver:

- :func:`jsonable`: a JSON-safe copy (numpy scalars and arrays to Python, NaN and
  infinities to ``None``, tuples to lists);
- :func:`write_json` / :func:`atomic_write_text`: standard JSON written atomically (a
  temporary file in the same folder, then :func:`os.replace`\ d), so a reader never sees a
  torn file;
- :func:`check_keys`: a table (a dict read from TOML or JSON) holds only known keys;
- :func:`samm_version`: the installed ``samm`` version.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Collection
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "atomic_write_text",
    "check_keys",
    "jsonable",
    "samm_version",
    "write_json",
    "write_vtu",
]

FILE_MODE = 0o644  # permissions of written files (mkstemp makes 0600; results are shared)


def samm_version() -> str:
    """The installed version of the ``samm`` distribution (``"unknown"`` if absent)."""
    try:
        return metadata.version("samm")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare tree
        return "unknown"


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


def check_keys(
    table: Any,
    allowed: Collection[str],
    where: str,
    error: type[Exception] = ValueError,
) -> None:
    """Raise ``error`` unless ``table`` is a dict whose keys all lie in ``allowed``.

    Parameters
    ----------
    table
        The table read from a file.
    allowed
        Its known keys.
    where
        Where the table sits (``"cells[0].fit"``); starts the message.
    error
        Exception class to raise (each reader has its own, a ``ValueError`` subclass).

    Examples
    --------
    >>> check_keys({"a": 1}, {"a", "b"}, "t")
    >>> check_keys({"c": 1}, {"a", "b"}, "t")
    Traceback (most recent call last):
    ...
    ValueError: t: unknown key(s) ['c']; allowed keys are ['a', 'b']
    """
    if not isinstance(table, dict):
        raise error(f"{where}: expected a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; allowed keys are {sorted(allowed)}")

def write_vtu(path: str | Path, p: NDArray, t: NDArray, *,
              point_data: dict[str, NDArray] | None = None,
              cell_data: dict[str, NDArray] | None = None) -> None:
    """Write a triangle mesh with its fields to one VTU file (meshio), for ParaView.

    The one VTU writer of samm: the continuum's field series
    (:class:`continuum.output.VtuSeries`), the cell FEA's reference mesh (``samm cell``'s
    ``mesh.vtu``) and the design-map point cache all go through it. meshio is imported
    on first use.

    Parameters
    ----------
    path
        File to write (``.vtu``).
    p
        Node coordinates, shape ``(2, n_nodes)`` [m]; written with z = 0.
    t
        Triangles (node indices), shape ``(3, n_elems)`` (linear: the corner nodes).
    point_data, cell_data
        Fields per node, shape ``(n_nodes, ...)``, and per triangle, shape
        ``(n_elems, ...)``.
    """
    import meshio

    pts = np.asarray(p)
    points = np.column_stack([pts.T, np.zeros(pts.shape[1])])
    mesh = meshio.Mesh(points, [("triangle", np.asarray(t).T)],
                       point_data=dict(point_data or {}),
                       cell_data={k: [np.asarray(v)] for k, v in (cell_data or {}).items()})
    mesh.write(path)
