"""core.jsonio: the one JSON cleaner and atomic writer."""

from __future__ import annotations

import doctest
import json
import math
from pathlib import Path

import numpy as np
import pytest

import core.jsonio
from core.jsonio import jsonable, write_json


def test_docstring_examples():
    res = doctest.testmod(core.jsonio)
    assert res.attempted >= 1
    assert res.failed == 0


def test_write_json_writes_standard_json(tmp_path):
    data = {"a": np.arange(3), "b": (np.float32(0.5), math.inf, -math.inf, math.nan),
            "c": {1: np.bool_(False)}, "d": np.int64(7), "e": np.array([[1.0, np.nan]])}
    p = tmp_path / "sub" / "x.json"
    write_json(p, data)
    text = p.read_text()
    assert "NaN" not in text
    assert "Infinity" not in text
    assert json.loads(text) == {"a": [0, 1, 2], "b": [0.5, None, None, None],
                                "c": {"1": False}, "d": 7, "e": [[1.0, None]]}
    assert not list(p.parent.glob(".*tmp"))  # no temporary file left
    assert p.stat().st_mode & 0o777 == core.jsonio.FILE_MODE
    with pytest.raises(TypeError):
        write_json(tmp_path / "y.json", {"path": Path("x")})  # not JSON: refused
    assert not (tmp_path / "y.json").exists()
    assert jsonable(np.float64(2.5)) == 2.5
    assert type(jsonable(np.float64(2.5))) is float
