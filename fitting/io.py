"""Small shared readers and writers of the stages above the cell: table keys, VTU files.

Standard library and numpy only (meshio on first use), so that every stage may import it
without pulling a solver:

- :func:`check_keys`: a table (a dict read from TOML or JSON) holds only known keys;
- :func:`write_vtu`: a triangle mesh with its fields, for ParaView.

JSON records are written by :func:`core.jsonio.write_json`.
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["check_keys", "write_vtu"]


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
