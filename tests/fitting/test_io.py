"""fitting.io: the key checker; the layers the stages keep."""

from __future__ import annotations

import doctest
import subprocess
import sys
from pathlib import Path

import pytest

import fitting.io
from fitting.io import check_keys

ROOT = Path(__file__).resolve().parents[2]


def test_docstring_examples():
    res = doctest.testmod(fitting.io)
    assert res.attempted >= 2
    assert res.failed == 0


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


@pytest.mark.parametrize(("modules", "absent"), [
    ("core, core.ldl, core.gmsh_session", ("cellfea", "fitting", "continuum", "pipelines")),
    ("core", ("scipy", "gmsh")),
])
def test_core_imports_no_other_samm_package(modules, absent):
    # the bottom layer: every stage imports it, it imports none of them; plain `import
    # core` (provenance, JSON) loads no solver
    code = (f"import sys, {modules}; bad = sorted({{m.split('.')[0] for m in sys.modules}} "
            f"& set({absent!r})); assert not bad, bad")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
