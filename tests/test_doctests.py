"""The docstring examples of every module of cellfea, fitting, continuum and pipelines run.

Each module is one test: its examples are collected by :mod:`doctest` and must pass as
written (``NORMALIZE_WHITESPACE``; numbers are printed rounded in the examples
themselves, so no other option is needed).
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

PACKAGES = ("core", "cellfea", "fitting", "continuum", "pipelines")


def _modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        for info in pkgutil.walk_packages(mod.__path__, prefix=f"{pkg}."):
            names.append(info.name)
    return sorted(names)


MODULES = _modules()


def test_every_package_has_modules_with_examples():
    finder = doctest.DocTestFinder()
    with_examples = [
        m for m in MODULES
        if any(t.examples for t in finder.find(importlib.import_module(m)))
    ]
    # the fits and features, and the run status, carry examples
    assert {"fitting.fit", "fitting.features", "continuum.result"} <= set(with_examples)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    tests = [t for t in finder.find(module) if t.examples]
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed"
