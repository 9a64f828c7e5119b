"""Checked readers of scene tables: the error type and the number, string and point readers.

Every reader names the offending key as ``table.key`` and the allowed range in its
:class:`SceneError`; :mod:`continuum.scene_shapes`, :mod:`continuum.scene_run` and
:mod:`continuum.scene` read their tables through them.
"""

from __future__ import annotations

import math
from typing import Any

from fitting.io import check_keys as check_table_keys

__all__ = ["SceneError", "check_keys", "drop_none", "num", "points", "text"]


class SceneError(ValueError):
    """A scene file that cannot be run; the message names the key."""


# -- small checked readers ---------------------------------------------------------------
def check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    """Raise :class:`SceneError` unless ``table`` is a table with keys in ``allowed``."""
    check_table_keys(table, allowed, where, SceneError)


def num(
    table: dict[str, Any],
    key: str,
    where: str,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    default: float | None = None,
    integer: bool = False,
) -> float:
    """``table[key]`` as a number in the given range (``default`` when absent, if given)."""
    name = f"{where}.{key}" if where else key
    if key not in table:
        if default is None:
            raise SceneError(f"{name}: required")
        return default
    val = table[key]
    if isinstance(val, bool) or not isinstance(val, int | float):
        raise SceneError(f"{name}: expected a number, got {val!r}")
    if integer and int(val) != val:
        raise SceneError(f"{name}: expected an integer, got {val!r}")
    try:
        val = float(val)
    except OverflowError:  # an integer beyond the float range
        val = math.inf
    bad = not math.isfinite(val) or val > hi or (val <= lo if lo_open else val < lo)
    if bad:
        lb = "(" if lo_open or math.isinf(lo) else "["
        rb = ")" if math.isinf(hi) else "]"
        finite = "a finite number " if not math.isfinite(val) else ""
        raise SceneError(f"{name}: must be {finite}in {lb}{lo:g}, {hi:g}{rb}, got {val!r}")
    return int(val) if integer else val


def text(table: dict[str, Any], key: str, where: str, choices: tuple[str, ...] | None = None,
         default: str | None = None) -> str:
    """``table[key]`` as a string, one of ``choices`` if given (``default`` when absent)."""
    name = f"{where}.{key}"
    if key not in table:
        if default is None:
            raise SceneError(f"{name}: required")
        return default
    val = table[key]
    if not isinstance(val, str):
        raise SceneError(f"{name}: expected a string, got {val!r}")
    if choices is not None and val not in choices:
        raise SceneError(f"{name}: must be one of {list(choices)}, got {val!r}")
    return val


def points(val: Any, name: str, min_len: int) -> tuple[tuple[float, float], ...]:
    """``val`` as at least ``min_len`` finite ``(x, y)`` points."""
    try:
        pts = tuple((float(x), float(y)) for x, y in val)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{name}: expected a list of [x, y] pairs, got {val!r}") from exc
    if len(pts) < min_len or not all(math.isfinite(c) for pt in pts for c in pt):
        raise SceneError(f"{name}: need at least {min_len} finite [x, y] points, got {val!r}")
    return pts


def drop_none(d: dict[str, Any]) -> dict[str, Any]:
    """``d`` without its ``None`` values (a table's optional keys)."""
    return {k: v for k, v in d.items() if v is not None}

