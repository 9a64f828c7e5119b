"""fitting.io: the one JSON cleaner/writer and key checker; the layers they keep."""

from __future__ import annotations

import doctest
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fitting.io
from fitting.io import check_keys, jsonable, write_json

ROOT = Path(__file__).resolve().parents[2]


def test_docstring_examples():
    res = doctest.testmod(fitting.io)
    assert res.attempted >= 3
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
    with pytest.raises(TypeError):
        write_json(tmp_path / "y.json", {"path": Path("x")})  # not JSON: refused
    assert not (tmp_path / "y.json").exists()
    assert jsonable(np.float64(2.5)) == 2.5
    assert type(jsonable(np.float64(2.5))) is float


def test_check_keys_names_the_table_and_its_keys():
    class MyError(ValueError):
        pass

    check_keys({"a": 1}, {"a"}, "t")
    with pytest.raises(MyError, match=r"t\.u: unknown key\(s\) \['x', 'y'\]; allowed keys are"):
        check_keys({"a": 1, "y": 2, "x": 3}, {"a"}, "t.u", MyError)
    with pytest.raises(MyError, match="t: expected a table, got list"):
        check_keys([1], {"a"}, "t", MyError)


@pytest.mark.parametrize(
    "modules",
    ["continuum.scene, continuum.simulate", "fitting, fitting.fit, fitting.features"],
)
def test_continuum_and_fitting_do_not_import_the_cell_fea(modules):
    # the layers: continuum needs only the double well from fitting, and fitting's curve
    # -> well half needs no cell FEA (a fresh interpreter: sys.modules of this one is full)
    code = f"import sys, {modules}; assert 'cellfea' not in sys.modules, 'cellfea imported'"
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
