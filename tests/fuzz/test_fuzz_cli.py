"""Property-based fuzzing of every ``samm`` command, in-process through ``main``.

Hypothesis generates hostile-but-fair inputs: scenes (a small valid strip with some keys
replaced by hostile values, the error control and remeshing keys among them; random
polygons, monitors, probes, defects, impacts), cell arguments, curve tables, design-map
configs (closed-form points, and cell maps whose swept or fixed mesh sizes and cell
settings are hostile) and symbolic links planted inside ``--out``. Each case runs through
:func:`pipelines.cli.main` in a fresh folder and must

- exit with a documented status: 0, 2 (bad input), or 1 where the command's computation
  may fail on valid input (a simulation that fails, a fit without a well); never 3
  (internal error), never an exception;
- print no traceback (the log is captured);
- write only standard JSON (no NaN, no Infinity) and nothing outside ``--out``;
- finish within :data:`WALL_S`.

Expensive paths stay out: scenes run at most 3 steps and ``--max-elements 3000``, the cell
FEA is replaced by a stub once the command's checks have passed (so only validation
runs; also for cell maps), design maps run serially. Budget: :data:`CI_EXAMPLES`
cases per strategy in the default run (a few seconds), :data:`SLOW_EXAMPLES` under
``-m slow``; docs/robustness.md reports the outcome.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipelines.cli import main

CI_EXAMPLES = {"scene": 6, "cell": 12, "table": 12, "map": 3, "cell_map": 6, "links": 4}
SLOW_EXAMPLES = 300
OUTCOMES: dict[tuple[str, int], int] = {}  # (command, exit status) -> cases, for the docs
WALL_S = 60.0
PAPER = [585000.0, -3677630.0, 6041910.0]

HOSTILE = st.one_of(
    st.sampled_from([0, -1, 1, 0.0, -0.0, 1e-300, -1e300, 1e300, math.inf, -math.inf,
                     math.nan, True, False, "", "x", "../../etc", [], [1], {}, {"a": 1},
                     10**30, -(10**30)]),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-(10**12), max_value=10**12),
    st.text(max_size=8),
)


class ReachedSolve(BaseException):
    """The cell command got past its checks into the FEA (the stub raises it)."""


def _base_scene() -> dict[str, Any]:
    return {
        "schema": 1, "name": "fuzz",
        "geometry": {"kind": "rectangle", "length": 1.5, "width": 0.3, "mesh_size": 0.05,
                     "mesher": "crossed"},
        "designs": {"paper": {"quartic": list(PAPER)}},
        "material": {"design": "paper", "mu": 1.0e6, "beta": 200.0},
        "impact": {"x_max": 0.3},
        "time": {"dt": 1.0e-3, "t_end": 0.003, "max_steps": 3},
        "output": {"xt": False},
    }


# (table path, key) pairs the scene mutations may hit; time.max_steps stays 3
SCENE_KEYS = [("geometry", "kind"), ("geometry", "length"), ("geometry", "width"),
              ("geometry", "mesh_size"), ("geometry", "mesher"), ("geometry", "vertices"),
              ("designs", "paper"), ("material", "mu"), ("material", "beta"),
              ("material", "rho"), ("material", "design"), ("impact", "x_max"),
              ("impact", "x_min"), ("time", "dt"), ("time", "t_end"), ("output", "probe"),
              ("output", "snapshots"), ("output", "every"), ("solver", "rtol"),
              ("solver", "max_iter"), ("model", "length"), ("stop", "front_stalled"),
              ("solver", "accuracy"), ("solver", "adapt_mesh"), ("solver", "front_size"),
              ("solver", "max_elements"), ("solver", "mesh_error")]

# coordinates mostly in and around the 1.5 m x 0.3 m strip
xs = st.floats(min_value=-0.3, max_value=1.8, allow_nan=False, allow_infinity=False)
ys = st.floats(min_value=-0.1, max_value=0.4, allow_nan=False, allow_infinity=False)
point = st.tuples(xs, ys).map(list)
box = st.fixed_dictionaries({}, optional={"x_min": xs, "x_max": xs, "y_min": ys, "y_max": ys})
sometimes = st.sampled_from([True, False, False])
monitor = st.one_of(
    st.fixed_dictionaries({"kind": st.just("arrival"), "at": point},
                          optional={"name": st.sampled_from(["m", "n"])}),
    st.fixed_dictionaries({"kind": st.just("profile"),
                           "line": st.lists(point, min_size=2, max_size=2)},
                          optional={"name": st.sampled_from(["m", "n"])}),
    st.fixed_dictionaries({"kind": st.sampled_from(["switched", "lateral", "bend_angle",
                                                    "bogus"]), "where": box},
                          optional={"name": st.sampled_from(["m", "n"])}),
)


@st.composite
def scenes(draw: Any) -> dict[str, Any]:
    t = _base_scene()
    for table, key in draw(st.lists(st.sampled_from(SCENE_KEYS), max_size=2, unique=True)):
        tab = t.setdefault(table, {})
        if draw(st.booleans()) and key in tab:
            del tab[key]
        else:
            tab[key] = draw(HOSTILE)
    if draw(sometimes):  # a random polygon, often self-intersecting or degenerate
        t["geometry"] = {"kind": "polygon", "mesh_size": 0.1,
                         "vertices": draw(st.lists(point, min_size=0, max_size=5))}
    if draw(sometimes):
        t["monitors"] = draw(st.lists(monitor, max_size=3))
    if draw(sometimes):
        t["defects"] = [{"polyline": draw(st.lists(point, min_size=0, max_size=3))}]
    if draw(sometimes):
        t["impact"] = draw(box)
    if draw(sometimes):
        t["regions"] = [{"where": draw(box), "mu": 2.0e6}]
    return t


def _json_ok(path: Path) -> None:
    def refuse(token: str) -> None:
        raise AssertionError(f"{path}: non-standard JSON constant {token}")

    json.loads(path.read_text(), parse_constant=refuse)


def _run(argv: list[str], root: Path, allowed: set[int]) -> int:
    """Run ``samm argv`` in-process with ``--out root/out``; check the contract."""
    before = {p for p in root.rglob("*") if "out" not in p.relative_to(root).parts}
    err = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a user sees them printed; here they are not errors
        try:
            code = main([*argv, "--out", str(root / "out")])
        except ReachedSolve:
            code = 0
        except SystemExit as exc:  # argparse refused a value: its usage line, status 2
            code = exc.code if isinstance(exc.code, int) else -1
    wall = time.perf_counter() - t0
    text = err.getvalue()
    OUTCOMES[(argv[0], code)] = OUTCOMES.get((argv[0], code), 0) + 1
    assert code in allowed, f"exit {code} for {argv}:\n{text}"
    assert "Traceback" not in text, text
    assert wall < WALL_S, f"{argv}: {wall:.1f} s"
    after = {p for p in root.rglob("*") if "out" not in p.relative_to(root).parts}
    assert after == before, f"written outside --out: {sorted(map(str, after - before))}"
    for p in (root / "out").rglob("*.json"):
        if not p.is_symlink():  # a link planted by the case is not samm's file
            _json_ok(p)
    return code


def _budget(kind: str, slow: bool) -> settings:
    return settings(max_examples=SLOW_EXAMPLES if slow else CI_EXAMPLES[kind], deadline=None,
                    database=None, derandomize=not slow, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _scene_case(t: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        scene = root / "scene.toml"
        try:
            scene.write_text(tomli_w.dumps(t))
        except (TypeError, ValueError):  # TOML cannot hold it (NaN keys, None): skip
            return
        _run(["simulate", str(scene), "--no-progress", "--max-elements", "3000"], root,
             {0, 1, 2})


@st.composite
def cell_args(draw: Any) -> list[str]:
    flags = ["--eps-max", "--d-eps-max", "--h-hinge", "--h-max", "--h-corner", "--penalty",
             "--E", "--nu", "--L", "--a", "--b", "--c", "--kerf", "--eps-min-backward",
             "--order", "--max-elements", "--material"]
    argv = []
    for f in draw(st.lists(st.sampled_from(flags), min_size=1, max_size=4, unique=True)):
        v = draw(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
                           st.sampled_from(["nan", "inf", "-inf", "1e-300", "x", "latex",
                                            "acetal", "/nonexistent.json"])))
        argv += [f, str(v)]
    return argv


def _cell_case(argv: list[str]) -> None:
    with tempfile.TemporaryDirectory() as d:
        _run(["cell", *argv], Path(d), {0, 2})


tables = st.integers(min_value=0, max_value=40).flatmap(lambda n: st.tuples(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=n, max_size=n),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=n, max_size=n)))
wells = st.tuples(st.floats(0.0, 0.5), st.floats(-1e7, 1e7), st.floats(-1e7, 1e8),
                  st.integers(3, 40), st.floats(-1.0, 2.0))


def _table_case(eps: list[float], W: list[float], extra: list[str]) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        p = root / "t.csv"
        np.savetxt(p, np.column_stack([eps, W]) if eps else np.zeros((0, 2)), delimiter=",")
        _run(["fit", str(p), *extra], root, {0, 1, 2})


def _well_table(w: tuple[float, float, float, int, float]) -> tuple[list[float], list[float]]:
    """A plausible table: a quartic sampled on [0, top] (often a double well)."""
    c2, c3, c4, n, top = w
    e = np.linspace(0.0, top, n)
    return e.tolist(), (3.0 * (c2 * 1e6 * e**2 + c3 * e**3 + c4 * e**4)).tolist()


MAP_KEYS = [("x", "name"), ("x", "values"), ("x", "start"), ("x", "num"), ("y", "name"),
            ("y", "values"), ("fixed", "L"), ("fixed", "c"), ("fixed", "a"), ("executor",
            "workers"), ("plot", "fields"), ("plot", "wells"), ("", "schema"), ("", "point"),
            ("", "lengths"), ("cell", "h_hinge")]


@st.composite
def map_configs(draw: Any) -> dict[str, Any]:
    t: dict[str, Any] = {"schema": 1, "point": "analytic",
                         "fixed": {"L": 0.027, "c": 0.025},
                         "x": {"name": "a", "values": [0.45, 0.55]},
                         "y": {"name": "b", "values": [0.06, 0.1]}}
    for table, key in draw(st.lists(st.sampled_from(MAP_KEYS), max_size=3, unique=True)):
        tab = t if not table else t.setdefault(table, {})
        val = draw(st.one_of(HOSTILE, st.sampled_from(["a", "b", "c", "L", "cell",
                                                       "kinematic"]),
                             st.lists(st.floats(-1, 2), max_size=4)))
        if val == "cell":  # the FEA point is expensive: never fuzzed
            val = "bogus"
        tab[key] = val
    return t


def _map_case(t: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        cfg = root / "m.toml"
        try:
            cfg.write_text(tomli_w.dumps(t))
        except (TypeError, ValueError):
            return
        _run(["design-map", str(cfg), "--no-progress", "--executor", "serial"], root,
             {0, 1, 2})


CELL_MAP_KEYS = [("cell", "h_hinge"), ("cell", "h_max"), ("cell", "h_hinje"),
                 ("cell", "material"), ("cell", "eps_max"), ("cell", "eps_min_backward"),
                 ("cell", "rtol"), ("cell", "order"), ("fixed", "c"), ("fixed", "b")]


@st.composite
def cell_map_configs(draw: Any) -> dict[str, Any]:
    """A cell map: a swept parameter (often a mesh size) and hostile cell settings."""
    name = draw(st.sampled_from(["a", "h_hinge", "h_max", "eps_max"]))
    values = draw(st.one_of(
        st.lists(st.floats(-0.1, 1.0), min_size=1, max_size=3, unique=True).map(sorted),
        st.sampled_from([[1e-3, 0.3], [0.01, 0.3], [1e-300, 1.0], [0.3, 0.6]])))
    t: dict[str, Any] = {"schema": 1, "point": "cell", "fixed": {"L": 0.027, "c": 0.025},
                         "x": {"name": name, "values": values},
                         "y": {"name": "b", "values": [0.06, 0.1]}}
    for table, key in draw(st.lists(st.sampled_from(CELL_MAP_KEYS), max_size=2, unique=True)):
        if key != name:
            t.setdefault(table, {})[key] = draw(st.one_of(HOSTILE, st.sampled_from(
                ["steel", "latex", 1e-3, 0.3, 0.06])))
    return t


def _cell_map_case(t: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        cfg = root / "m.toml"
        try:
            cfg.write_text(tomli_w.dumps(t))
        except (TypeError, ValueError):
            return
        code = _run(["design-map", str(cfg), "--no-progress", "--executor", "serial"], root,
                    {0, 1, 2})
        if code == 2:  # refused before any point: nothing computed, nothing cached
            assert not list((root / "out").glob("cache/*.json"))


LINKED = ["summary.json", "fields/fields_0000.vtu", "curve.npz", "design_map.png",
          "cache/x.json", "report.md", "cells/q", "a/b/c/d.png"]


def _links_case(cmd: str, rel: str, to_folder: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        target = root / "outside"
        if to_folder:
            target.mkdir()
        else:
            target.write_text("mine\n")
        link = root / "out" / rel
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(target, target_is_directory=to_folder)
        argv = {"simulate": ["simulate", "--no-progress"], "cell": ["cell"],
                "design-map": ["design-map", str(root / "m.toml")]}[cmd]
        assert _run(argv, root, {2}) == 2
        assert (to_folder and not list(target.iterdir())) or target.read_text() == "mine\n"


# -- the tests: a small budget in CI, a large one under -m slow -----------------------------
@pytest.fixture
def stub_fea(monkeypatch):
    import cellfea.job
    import fitting.maps.map_points

    def stub(job: Any) -> Any:
        raise ReachedSolve

    monkeypatch.setattr(cellfea.job, "run_cell", stub)
    monkeypatch.setattr(fitting.maps.map_points, "run_cell", stub)


def _tests(slow: bool) -> dict[str, Any]:
    @_budget("scene", slow)
    @given(scenes())
    def scene(t: dict[str, Any]) -> None:
        _scene_case(t)

    @_budget("cell", slow)
    @given(cell_args())
    def cell(argv: list[str]) -> None:
        _cell_case(argv)

    @_budget("table", slow)
    @given(st.one_of(tables, wells.map(_well_table)),
           st.lists(st.sampled_from(["--use", "lsq", "features", "--min-depth", "nan", "0",
                                     "1e300", "--lsq-degree", "6", "-2", "--extra-degree"]),
                    max_size=3))
    def table(ew: tuple[list[float], list[float]], extra: list[str]) -> None:
        _table_case(ew[0], ew[1], extra)

    @_budget("map", slow)
    @given(map_configs())
    def design_map(t: dict[str, Any]) -> None:
        _map_case(t)

    @_budget("cell_map", slow)
    @given(cell_map_configs())
    def cell_map(t: dict[str, Any]) -> None:
        _cell_map_case(t)

    @_budget("links", slow)
    @given(st.sampled_from(["simulate", "cell", "design-map"]), st.sampled_from(LINKED),
           st.booleans())
    def links(cmd: str, rel: str, to_folder: bool) -> None:
        _links_case(cmd, rel, to_folder)

    return {"scene": scene, "cell": cell, "table": table, "map": design_map,
            "cell_map": cell_map, "links": links}


KINDS = ["scene", "cell", "table", "map", "cell_map", "links"]


@pytest.mark.parametrize("kind", KINDS)
def test_fuzz_ci(kind, stub_fea):
    _tests(slow=False)[kind]()


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_fuzz_slow(kind, stub_fea):
    _tests(slow=True)[kind]()
    print(f"fuzz outcomes so far (command, exit status): cases = {sorted(OUTCOMES.items())}")
