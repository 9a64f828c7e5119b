"""``samm design``: a tiny layered strip bent to a target angle, its cache, its refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from pipelines.cli import main
from pipelines.design_cells import cell_sites, closed_loop_scene
from pipelines.design_core import design_scene
from pipelines.design_readers import DesignError
from pipelines.design_target import load_target

ROOT = Path(__file__).resolve().parents[2]
MAP = ROOT / "examples" / "design_maps" / "results" / "paper_fig2e" / "design_map"

# a strip of 1.0 x 0.2 m in two layers on a 0.067 m crossed mesh (Eq. 5, no length): under
# a second a run; its steady bend grows from 0.4 deg (top chi_s 2300 Pa) to 5.0 deg (3300 Pa)
SCENE = """
schema = 1
name = "tiny-bend"
[geometry]
kind = "rectangle"
length = 1.0
width = 0.2
mesh_size = 0.0667
mesher = "crossed"
[designs.bottom]
quartic = [585000.0, -3677630.0, 6041910.0]
[designs.top]
quartic = [540601.0, -3287519.0, 5295305.0]
[material]
grading = { start = "bottom", end = "top", along = "y", layers = 2 }
mu = 1.0e6
beta = 200.0
[impact]
x_max = 0.2
[[monitors]]
kind = "bend_angle"
name = "bend"
[time]
dt = 1.0e-3
t_end = 0.1
[stop]
front_reached = "end"
front_stalled = 50
[output]
xt = false
"""

TARGET = f"""
schema = 1
name = "tiny"
scene = "scene.toml"
[[variables]]
design = "top"
lo = 2300.0
hi = 3300.0
[objective]
kind = "bend"
target = 3.0
tolerance = 0.1
[search]
method = "powell"
max_evaluations = 15
workers = 1
[cells]
map = "{MAP.as_posix()}"
"""


def _write(tmp_path: Path, target: str = TARGET) -> Path:
    (tmp_path / "scene.toml").write_text(SCENE)
    p = tmp_path / "target.toml"
    p.write_text(target)
    return p


def test_reaches_the_bend_and_resumes_from_its_cache(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    target = _write(tmp_path)
    out = tmp_path / "out"
    assert main(["design", str(target), "--out", str(out), "--no-closed-loop"]) == 0
    doc = json.loads((out / "design.json").read_text())
    for key in ("target", "achieved", "closed_loop", "evaluations", "wall_s", "cells"):
        assert key in doc, f"design.json lacks {key!r}: {sorted(doc)}"
    a = doc["achieved"]
    bend = a["measured"]["bend_deg"]
    # the tolerance of the target file, 0.1 deg
    assert abs(bend - 3.0) <= 0.1, f"steady bend {bend} deg, target 3.0 +- 0.1"
    assert a["within_tolerance"], a
    assert 2300.0 <= a["x"]["top"] <= 3300.0, a
    assert doc["closed_loop"] is None
    assert doc["closed_loop_reason"] == "--no-closed-loop"
    ev = doc["evaluations"]
    assert 1 <= ev["computed"] <= ev["total"] <= 15, ev
    # two layers: two cells, the bottom one the paper's quartic (chi_s 2237.6 Pa), on the map
    cells = doc["cells"]
    assert [c["site"] for c in cells] == ["material.layer1", "material.layer2"], cells
    assert abs(cells[0]["chi_s"] - 2237.6) < 1.0, cells[0]
    assert all(c["map_error"] < 1e-3 for c in cells), [c["map_error"] for c in cells]
    assert cells[1]["c"] > cells[0]["c"], "a higher open-state energy needs a thicker hinge"
    for f in ("convergence.png", "cells.png", "scene.toml", "run.json"):
        assert (out / f).is_file(), f
    printed = capsys.readouterr().out
    assert "cells to cut" in printed, printed
    assert "material.layer2" in printed, printed
    # the same target again: every design comes from the cache, the answer is the same
    assert main(["design", str(target), "--out", str(out), "--no-closed-loop"]) == 0
    doc2 = json.loads((out / "design.json").read_text())
    assert doc2["evaluations"]["computed"] == 0, doc2["evaluations"]
    assert doc2["achieved"]["x"] == a["x"]


@pytest.mark.parametrize(("edit", "key"), [
    (("[objective]", "[objective]\ntargt = 1.0"), "objective"),
    (("lo = 2300.0", "lo = 5000.0"), "variables[0].lo"),
    (("design = \"top\"", "design = \"nope\""), "variables[0].design"),
    (("method = \"powell\"", "method = \"newton\""), "search.method"),
    (("tolerance = 0.1", "tolerance = -1.0"), "objective.tolerance"),
    (("[search]", "[serach]"), "target"),
    (("kind = \"bend\"", "kind = \"logic\""), "logic"),
    (("[[variables]]", "[overrides]\n\"time.t_endd\" = 0.1\n[[variables]]"), "overrides"),
])
def test_bad_targets_are_refused_before_any_run(tmp_path: Path, edit: tuple[str, str],
                                                key: str, caplog: pytest.LogCaptureFixture
                                                ) -> None:
    target = _write(tmp_path, TARGET.replace(*edit))
    with pytest.raises(DesignError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_target(target)
    out = tmp_path / "out"
    assert main(["design", str(target), "--out", str(out)]) == 2
    assert not (out / "design.json").exists()
    assert not (out / "cache").exists()


def test_closed_loop_scene_splits_the_grading_into_layers(tmp_path: Path) -> None:
    t = load_target(_write(tmp_path))
    scene = design_scene(t, [3000.0])
    sites = cell_sites(scene)
    wells = {s.name: s.well for s in sites}
    split = closed_loop_scene(scene, wells)
    # the same wells, layer by layer: the split scene is the graded one, element by element
    from continuum.mesh import build_mesh, element_properties

    mesh = build_mesh(scene.geometry)
    a, b = element_properties(scene, mesh), element_properties(split, mesh)
    assert math.isclose(float(abs(a.coeffs - b.coeffs).max()), 0.0, abs_tol=1e-6), \
        "layer regions differ from the grading they replace"
    assert split.material.grading is None
    assert len(split.regions) == 1


class _Analytic:
    """An evaluator whose designs cost nothing: the error is a known function of x."""

    def __init__(self, error) -> None:
        self.error, self.history = error, []

    def evaluate(self, xs):
        from pipelines.design_core import Evaluation

        out = []
        for x in xs:
            ev = Evaluation(len(self.history), tuple(float(v) for v in x), {},
                            self.error(x), False, 0.0)
            self.history.append(ev)
            out.append(ev)
        return out


def test_window_search_brackets_the_or_window_to_its_tolerance() -> None:
    from pipelines.design_core import window_search

    t = load_target(ROOT / "examples" / "design" / "or_gate.toml")
    lo, hi = 960.0, 2350.0  # a window like the OR gate's band (scenes/or_gate.toml)
    res = window_search(t, _Analytic(lambda x: 0.0 if lo <= x[0] <= hi else 1.0))
    w, tol = res.window, t.objective.tolerance
    assert lo - 1e-9 <= w["lo"] <= lo + tol, w
    assert hi - tol <= w["hi"] <= hi + 1e-9, w
    assert abs(res.best.x[0] - 0.5 * (lo + hi)) <= tol, res.best.x
    assert res.reached, "a window 1390 Pa wide has the 250 Pa margin asked for"
    assert len(res.history) <= t.search.max_evaluations, len(res.history)


@pytest.mark.parametrize("method", ["nelder-mead", "powell", "differential-evolution"])
def test_each_method_reaches_a_tolerance_on_a_smooth_objective(tmp_path: Path,
                                                              method: str) -> None:
    from dataclasses import replace

    from pipelines.design_core import search

    t = load_target(_write(tmp_path))
    t = replace(t, search=replace(t.search, method=method, max_evaluations=60))
    # a bend rising smoothly with chi_s, 3.0 deg at 2950 Pa: |bend - 3| within 0.1 deg
    res = search(t, _Analytic(lambda x: abs(0.005 * (x[0] - 2950.0) + 1e-6 * (x[0] - 2950.0)
                                            ** 2)))
    assert res.reached, (method, res.best)
    assert res.best.error <= 0.1, res.best


def test_a_grid_points_own_well_looks_up_its_own_cell() -> None:
    import numpy as np

    from fitting import DoubleWell
    from fitting.maps import DesignMap
    from pipelines.design_cells import CellSite, lookup_cells

    dm = DesignMap.load(MAP)
    k = 1537.3  # any scale: the lookup divides it out again
    c = dm.coeffs[1, 1]
    site = CellSite("p11", ("material",), DoubleWell(tuple(k * c[np.isfinite(c)])))
    (cell,) = lookup_cells([site], dm, k)
    # the map's quartic has the curve's open well exactly: the inverse lands on the point
    assert math.isclose(cell["a"], dm.x.values[1], rel_tol=1e-4), cell
    assert math.isclose(cell["c"], dm.y.values[1], rel_tol=1e-4), cell
    assert cell["map_error"] < 1e-4, cell


def test_arrival_and_speed_errors_measure_the_largest_deviation() -> None:
    from continuum.scene import load_scene
    from pipelines.design_objectives import ArrivalObjective, SpeedObjective

    t = load_target(ROOT / "examples" / "design" / "comb.toml")
    obj = t.objective
    assert isinstance(obj, ArrivalObjective)
    assert obj.reference == "b0"
    times = {"b0": 0.2, "b2": 0.1505, "b4": 0.175, "b3": 0.225, "b1": 0.252}
    # delays -49.5, -25, +25, +52 ms against -50, -25, +25, +50: the largest miss is 2 ms
    assert math.isclose(obj.error({"times": times}), 0.002, abs_tol=1e-12)
    assert obj.error({"times": {**times, "b1": None}}) == math.inf
    scene = load_scene(ROOT / "scenes" / "bending.toml")
    sp = SpeedObjective.from_table({"kind": "speed", "profile": [[0.5, 10.0], [1.5, 12.0]],
                                    "tolerance": 0.1}, scene)
    prof = [[0.4, 9.0], [1.0, 10.0], [2.0, 11.0]]  # interpolated: 9.1667 at 0.5, 10.5 at 1.5
    assert math.isclose(sp.error({"velocity_profile": prof}), 1.5, rel_tol=1e-12)
    assert sp.error({"velocity_profile": [[0.6, 9.0], [1.0, 10.0]]}) == math.inf


class _AnalyticComb(_Analytic):
    """Arrival times that fall linearly with each branch's chi_s, weakly coupled."""

    def __init__(self, target) -> None:
        self.target = target
        super().__init__(None)

    def evaluate(self, xs):
        from pipelines.design_core import Evaluation

        out = []
        names = ("b2", "b4", "b3", "b1")
        for x in xs:
            x = [float(v) for v in x]
            mean = sum(x) / len(x)
            # 80 us per Pa of its own branch, 5 us per Pa of the mean (the spine they share)
            times = {n: 0.4 - 8e-5 * xi - 5e-6 * mean for n, xi in zip(names, x, strict=True)}
            times["b0"] = 0.4 - 8e-5 * 3000.0 - 5e-6 * mean
            m = {"times": times}
            ev = Evaluation(len(self.history), tuple(x), m, self.target.objective.error(m),
                            False, 0.0)
            self.history.append(ev)
            out.append(ev)
        return out


def test_least_squares_solves_four_delays_in_few_evaluations() -> None:
    from pipelines.design_core import search

    t = load_target(ROOT / "examples" / "design" / "comb.toml")
    assert t.search.method == "least-squares"
    ev = _AnalyticComb(t)
    res = search(t, ev)
    assert res.reached, res.best
    assert res.best.error <= t.objective.tolerance, res.best
    # a linear problem: the start, one Jacobian batch of 4 and one Gauss-Newton step (the
    # coupling is in the Jacobian): at most 6 evaluations
    assert len(ev.history) <= 6, [e.x for e in ev.history]
    # the delays asked for: -50 / -25 / +25 / +50 ms -> x = 3000 + 625 / 312.5 / -312.5 / -625
    for name, want in zip(("c3400", "c3200", "c2800", "c2600"), (3625.0, 3312.5, 2687.5,
                                                                  2375.0), strict=True):
        i = [v.design for v in t.variables].index(name)
        assert abs(res.best.x[i] - want) < 1.0e-3 / 8e-5, (name, res.best.x)


ACETAL_PER_LATEX = 1537.3  # E of acetal / E of latex: the examples' chi_scale


def test_map_family_member_at_a_map_point_is_that_points_quartic() -> None:
    import numpy as np

    from fitting.maps import DesignMap
    from pipelines.design_family import MapFamily

    dm = DesignMap.load(MAP)
    fam = MapFamily.from_map(dm, MAP, at=0.55, chi_scale=ACETAL_PER_LATEX)
    assert fam.admissible() == pytest.approx((0.006, 0.015)), fam.admissible()
    # at a node the interpolation returns the node: the member is the map point's own fit
    for j, c in enumerate((0.006, 0.009, 0.012, 0.015)):
        got = np.array(fam.well(c).coeffs) / ACETAL_PER_LATEX
        assert np.allclose(got, dm.coeffs[1, j], rtol=1e-9), (c, got, dm.coeffs[1, j])
    # value_of inverts well through the open-state energy
    for c in (0.0065, 0.0083, 0.0131):
        assert math.isclose(fam.value_of(fam.well(c)), c, rel_tol=1e-9), c
    # chi(eps_s) grows with the hinge thickness (about c^2.9 on this line)
    chi = [fam.well(c).features.chi_s for c in (0.006, 0.012)]
    slope = math.log(chi[1] / chi[0]) / math.log(2.0)
    assert 2.6 < slope < 3.2, f"chi_s ~ c^{slope:.3f}"
    with pytest.raises(ValueError, match=r"family\.at"):
        MapFamily.from_map(dm, MAP, at=0.7, chi_scale=1.0)


def test_bend_example_grades_its_cells_along_the_map() -> None:
    from continuum.scene import load_scene
    from pipelines.design_cells import map_cells
    from pipelines.design_family import MapFamily

    t = load_target(ROOT / "examples" / "design" / "bend.toml")
    fam = t.family
    assert isinstance(fam, MapFamily)
    # the bottom keeps the shipped bottom's chi(eps_s) (2237.6 Pa), as a cell of the line
    c0 = t.fixed["bottom"]
    own = load_scene(ROOT / "scenes" / "bending.toml").designs["bottom"].features.chi_s
    assert math.isclose(fam.well(c0).features.chi_s, own, rel_tol=1e-9), (c0, own)
    top = 0.0095
    scene = design_scene(t, [top])
    sites = cell_sites(scene)
    assert [s.name for s in sites] == [f"material.layer{j}" for j in (1, 2, 3, 4)], sites
    cells = map_cells(sites, fam, t.values([top]))
    want = [c0 + (top - c0) * j / 3 for j in range(4)]
    got = [c["over_L"]["c"] for c in cells]
    assert got == pytest.approx(want, rel=1e-9), got
    assert all(c["over_L"]["a"] == pytest.approx(0.55) for c in cells), cells
    # a map of the cell FEA, so that the closed loop can compute its cells again
    from fitting.maps import DesignMap
    from pipelines.design_cells import CELL_POINTS

    assert DesignMap.load(t.cells.map).point in CELL_POINTS
    # each layer's well is the member of its c (not a coefficient blend of the ends)
    for s, c in zip(sites, want, strict=True):
        assert s.well.coeffs == pytest.approx(fam.well(c).coeffs, rel=1e-12), s.name


def test_a_layer_variable_sets_its_own_layer(tmp_path: Path) -> None:
    target = TARGET.replace('design = "top"', 'design = "material.layer1"')
    t = load_target(_write(tmp_path, target))
    assert set(t.layers) == {"material.layer1", "material.layer2"}, t.layers
    scene = design_scene(t, [2500.0])
    chi = {s.name: s.well.features.chi_s for s in cell_sites(scene)}
    assert math.isclose(chi["material.layer1"], 2500.0, rel_tol=1e-6), chi
    # the other layer keeps its grading's blend: the top design's 2737.6 Pa
    assert math.isclose(chi["material.layer2"], 2737.6, abs_tol=0.5), chi


def test_a_map_family_needs_a_map_and_a_line_on_it(tmp_path: Path) -> None:
    fam = '[family]\nkind = "map"\nat = 0.55\n[[variables]]'
    base = TARGET.replace("[[variables]]", fam).replace("lo = 2300.0", "lo = 0.008") \
        .replace("hi = 3300.0", "hi = 0.011")
    no_map = base.replace(f'[cells]\nmap = "{MAP.as_posix()}"', "")
    with pytest.raises(DesignError, match=r"cells\.map"):
        load_target(_write(tmp_path, no_map))
    with pytest.raises(DesignError, match=r"family\.at"):
        load_target(_write(tmp_path, base.replace("at = 0.55", "at = 0.9")))
    with pytest.raises(DesignError, match=r"variables\[0\]\.hi"):
        load_target(_write(tmp_path, base.replace("hi = 0.011", "hi = 0.02")))
    t = load_target(_write(tmp_path, base))
    assert t.variables[0].unit == "c/L"
    assert math.isclose(t.family.well(t.fixed["bottom"]).features.chi_s, 2237.6,
                        abs_tol=0.05), t.fixed


def test_closed_loop_difference_is_taken_number_by_number() -> None:
    from pipelines.design import _difference

    a = {"bend_deg": 0.31, "status": "completed", "times": {"b0": 0.2, "b1": None}}
    b = {"bend_deg": 0.30, "status": "completed", "times": {"b0": 0.19, "b1": 0.25}}
    d = _difference(a, b)
    assert d["bend_deg"] == pytest.approx(0.01)
    assert d["times"] == {"b0": pytest.approx(0.01)}
    assert "status" not in d


@pytest.mark.slow
def test_closed_loop_recomputes_a_map_point_as_the_map_did(tmp_path: Path) -> None:
    """The closed loop's cell at a map point: the map's own features (one cell FEA)."""
    from fitting.maps import DesignMap
    from pipelines.design_cells import fea_wells
    from pipelines.design_family import MapFamily

    dm = DesignMap.load(MAP)
    fam = MapFamily.from_map(dm, MAP, at=0.55, chi_scale=1.0)
    (got,) = fea_wells([{"site": "a055_c009", "params": fam.cell(0.009)}], 1.0, {},
                       tmp_path, None, fam)
    assert got["well"] is not None, got
    f = got["curve_features"]
    # the same job and fit as the map's point (1, 1): what differs is the code since the
    # map was computed; 1 % in the energies, 0.003 in strain (the sweep's step)
    for k, tol in (("W_s", 0.01), ("W_b", 0.01)):
        want = float(dm.fields[k][1, 1])
        assert abs(f[k] / want - 1.0) < tol, (k, f[k], want)
    for k in ("eps_s", "eps_b"):
        assert abs(f[k] - float(dm.fields[k][1, 1])) < 3e-3, (k, f[k])
