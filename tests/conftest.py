from __future__ import annotations

import copy
from typing import Any

import pytest

PAPER = [585000.0, -3677630.0, 6041910.0]


def strip_table(**over: Any) -> dict[str, Any]:
    """A small strip scene table (coarse crossed mesh); keyword paths like geometry__width."""
    t: dict[str, Any] = {
        "schema": 1,
        "name": "test-strip",
        "geometry": {"kind": "rectangle", "length": 1.5, "width": 0.3, "mesh_size": 0.05,
                     "mesher": "crossed"},
        "designs": {"paper": {"quartic": list(PAPER)}},
        "material": {"design": "paper", "mu": 1.0e6, "beta": 200.0},
        "impact": {"x_max": 0.3},
        "time": {"dt": 1.0e-3, "t_end": 0.3},
        "stop": {"front_reached": "end", "front_stalled": 60},
        "output": {"xt": False},
    }
    t = copy.deepcopy(t)
    for key, val in over.items():
        parts = key.split("__")
        d = t
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        if val is None:
            d.pop(parts[-1], None)
        else:
            d[parts[-1]] = val
    return t


@pytest.fixture
def strip() -> Any:
    return strip_table
