"""The checked readers of a design target's tables: numbers in a range, strings from a set.

Every reader raises :class:`DesignError`, whose message names the key (``where.key``) and
what it allows; :mod:`pipelines.design_target` and :mod:`pipelines.design_objectives` read
their tables with them.
"""

from __future__ import annotations

import math
from typing import Any

from pipelines.errors import InputError

__all__ = ["DesignError", "number", "text"]


class DesignError(InputError):
    """A target file that cannot be run; the message names the key and the allowed range."""


def number(
    t: dict[str, Any],
    key: str,
    where: str,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    open_lo: bool = False,
    default: float | None = None,
    integer: bool = False,
) -> float:
    """``t[key]`` checked to lie in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``).

    Raises :class:`DesignError` naming ``where.key`` and the range; ``default`` when the key
    is missing (required when ``default`` is ``None``).
    """
    name = f"{where}.{key}"
    if key not in t:
        if default is None:
            raise DesignError(f"{name}: required")
        return default
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or (integer and int(v) != v):
        kind = "an integer" if integer else "a number"
        raise DesignError(f"{name}: expected {kind}, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or v > hi or (v <= lo if open_lo else v < lo):
        lb = "(" if open_lo or math.isinf(lo) else "["
        rb = ")" if math.isinf(hi) else "]"
        raise DesignError(f"{name}: must be in {lb}{lo:g}, {hi:g}{rb}, got {v!r}")
    return int(v) if integer else v


def text(
    t: dict[str, Any],
    key: str,
    where: str,
    choices: tuple[str, ...] | None = None,
    default: str | None = None,
) -> str:
    """``t[key]`` checked to be a string (one of ``choices``)."""
    name = f"{where}.{key}"
    if key not in t:
        if default is None:
            raise DesignError(f"{name}: required")
        return default
    v = t[key]
    if not isinstance(v, str) or (choices is not None and v not in choices):
        allowed = f"one of {list(choices)}" if choices is not None else "a string"
        raise DesignError(f"{name}: must be {allowed}, got {v!r}")
    return v
