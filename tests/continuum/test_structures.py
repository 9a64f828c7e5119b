"""The five structures of Figs. 3D-F and 4 (scenes/*.toml): each one's qualitative claim.

The shipped scenes are the lattice of the sheet's cells (``docs/structure_models.md``).
The default tests run them at a fixed dt = 1e-3 s (their largest step; the claims are
directions, orders and sign patterns, which the time error of about 13 % on the speed
does not change) and the paper's Eq. 5 (``scenes/eq5``) on coarse crossed meshes (4
elements across h, 3 for the comb): a few seconds each. The ``slow`` tests run the
lattice scenes under their own error control, with their measured numbers, and the
length-model scenes (``scenes/length``) at their shipped resolution.
Thresholds are claims of the paper, not fitted numbers: a direction, an order, a sign
pattern, a logic table; the regularised scenes' numbers are asserted where their mesh
change is measured under 5 % (``benchmarks/continuum.md``).
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import numpy as np
import pytest

from continuum.scene import Scene, load_scene
from continuum.simulate import SimulationResult, simulate
from continuum.studies import bend_map, design_quartic, logic_table, steady_bend

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def _scene(name: str, mesh_size: float | None = None, mesher: str = "crossed") -> Scene:
    s = load_scene(SCENES / name)
    if mesh_size is None:
        return s
    return dc.replace(s, geometry=dc.replace(s.geometry, mesh_size=mesh_size, mesher=mesher))


def _fixed_dt(name: str) -> Scene:
    """A shipped lattice scene at its largest step, dt fixed."""
    s = load_scene(SCENES / name)
    assert s.model.lattice is not None, f"{name} is not on the lattice"
    return dc.replace(s, solver=dc.replace(s.solver, accuracy=None))


# -- claims, shared by the coarse and the shipped-resolution tests ------------------------------
def _check_bending(s: Scene, ms: list[int], ds: list[float]) -> None:
    bm = bend_map(s, ms, ds)
    assert all(st == "completed" for row in bm.status for st in row), bm.status
    # bends toward the top (the high-energy side, where the front runs ahead): positive
    assert np.all(bm.max_deg > 0.5), f"bend angles {bm.max_deg} [deg]"
    # grows with delta_chi at every m (steady bend and largest bend)
    assert np.all(np.diff(bm.steady_deg, axis=1) > 0), f"steady bend {bm.steady_deg}"
    assert np.all(np.diff(bm.max_deg, axis=1) > 0), f"max bend {bm.max_deg}"
    # shrinks as m grows at fixed thickness, at every delta_chi
    assert np.all(np.diff(bm.steady_deg, axis=0) < 0), f"steady bend {bm.steady_deg}"


def _check_accelerating(s: Scene, gain: float = 2.0) -> np.ndarray:
    r = simulate(s, None, progress=False)
    assert r.status == "completed", r.stop_reason
    vp = r.velocity_profile
    assert vp.shape[0] >= 6, vp
    # the front speeds up all along the slab: every bin faster than the one before
    # (pinning noise on the coarse mesh is a few % of a bin-to-bin rise of >= 7 %)
    assert np.all(np.diff(vp[:, 1]) > 0), f"velocity profile {vp.tolist()}"
    assert vp[-1, 1] > gain * vp[0, 1], f"velocity profile {vp.tolist()}"
    return vp


def _check_or_gate(s: Scene) -> None:
    lt = logic_table(s)
    table = {(r["A"], r["B"]): r["out"] for r in lt.table()}
    assert table == {(0, 0): 0, (1, 0): 1, (0, 1): 1, (1, 1): 1}, lt.markdown()
    # the full table with the input branches: no impact, nothing switches (the rigid
    # defect alone does not start a front); a front from one input does not run back up
    # the other
    assert lt.table() == [
        {"A": 0, "B": 0, "out": 0, "A_branch": 0, "B_branch": 0},
        {"A": 1, "B": 0, "out": 1, "A_branch": 1, "B_branch": 0},
        {"A": 0, "B": 1, "out": 1, "A_branch": 0, "B_branch": 1},
        {"A": 1, "B": 1, "out": 1, "A_branch": 1, "B_branch": 1},
    ], lt.markdown()


def _check_or_window(s: Scene, chi_s: float, out: bool, runs_back: bool) -> None:
    # case A with the bands' chi(eps_s) set to chi_s: does the output switch, does the
    # front run back up input B
    assert s.logic is not None
    case = dc.replace(s, impact=(s.logic.inputs["A"],),
                      designs={**s.designs, "barrier": design_quartic(chi_s, name="barrier")})
    mon = simulate(case, None, progress=False).monitors
    assert mon["A_branch"]["switched"], mon
    assert mon["out"]["switched"] == out, mon
    assert mon["B_branch"]["switched"] == runs_back, mon


def _check_comb(s: Scene, ref: dict[str, float] | None = None) -> dict[str, float]:
    r = simulate(s, None, progress=False)
    arr = {k: v["time"] for k, v in r.monitors.items() if v["kind"] == "arrival"}
    assert all(t is not None for t in arr.values()), arr
    chi_s = {f"b{k}": s.designs[reg.design].features.chi_s  # type: ignore[index]
             for k, reg in enumerate(s.regions)}
    by_energy = sorted(arr, key=lambda b: -chi_s[b])
    by_time = sorted(arr, key=lambda b: arr[b])
    assert by_time == by_energy, f"arrivals {arr}, chi_s {chi_s}"
    assert r.monitors["right_edge"]["switched_fraction"] == 1.0
    for b, t in (ref or {}).items():  # measured arrival times [s], 2 %: see the callers
        assert arr[b] == pytest.approx(t, rel=0.02), (b, arr)
    return arr


def _check_serpentine(s: Scene) -> SimulationResult:
    r = simulate(s, None, progress=False)
    assert r.status == "completed", r.stop_reason
    lat = r.monitors["lateral"]
    # four sections, four swings of alternating sign: three sign changes over time
    assert lat["deflection_signs"] in ([1, -1, 1, -1], [-1, 1, -1, 1]), lat["deflection_signs"]
    assert lat["sign_changes_t"] == 3
    bend = np.asarray(r.monitor_series["bend"])
    assert bend.max() > 1.0, f"bend range {bend.min()}, {bend.max()}"
    assert bend.min() < -1.0, f"bend range {bend.min()}, {bend.max()}"
    return r


# -- coarse meshes (default test set) -----------------------------------------------------------
def test_bending_grows_with_delta_chi_and_shrinks_with_m() -> None:
    # Eq. 5 (scenes/eq5): the shipped scene's length needs mesh_size <= 0.027 m
    _check_bending(_scene("eq5/bending.toml", 0.075), [2, 4], [250.0, 1000.0])


def test_accelerating_front() -> None:
    # Eq. 5 (scenes/eq5): the shipped scene's length needs mesh_size <= 0.027 m, > 20 s
    _check_accelerating(_scene("eq5/accelerating.toml", 0.075))


def test_or_gate_table() -> None:
    # Eq. 5 (scenes/eq5): the shipped gate's length needs mesh_size <= 0.027 m, minutes
    _check_or_gate(_scene("eq5/or_gate.toml", 0.05))


def test_comb_arrival_order_follows_energy_release() -> None:
    # Eq. 5 (scenes/eq5): the shipped comb's length runs adaptively (gmsh), 2-3 min
    _check_comb(_scene("eq5/timed_comb.toml", 0.1))


def test_serpentine_alternates() -> None:
    # Eq. 5 (scenes/eq5): the shipped scene's length needs mesh_size <= 0.027 m
    _check_serpentine(_scene("eq5/serpentine.toml", 0.075))


# -- the lattice of cells at fixed dt (default test set) ---------------------------------------
def test_lattice_bending_grows_with_delta_chi_and_shrinks_with_m() -> None:
    _check_bending(_fixed_dt("bending.toml"), [2, 4], [250.0, 1000.0])


def test_lattice_accelerating_front() -> None:
    _check_accelerating(_fixed_dt("accelerating.toml"))


def test_lattice_or_gate_table() -> None:
    _check_or_gate(_fixed_dt("or_gate.toml"))


def test_lattice_comb_arrival_order_follows_energy_release() -> None:
    _check_comb(_fixed_dt("timed_comb.toml"))


def test_lattice_serpentine_alternates() -> None:
    _check_serpentine(_fixed_dt("serpentine.toml"))


# -- shipped resolution -------------------------------------------------------------------------
@pytest.mark.slow
def test_bending_shipped_trends() -> None:
    # the regularised scene (crossed 0.025 m): steady bend 0.52 / 2.37 deg (m = 2) and
    # 0.41 / 1.84 deg (m = 4) at delta_chi = 250 / 1000 Pa (benchmarks/continuum.md); 3 min
    _check_bending(_scene("length/bending.toml"), [2, 4], [250.0, 1000.0])


@pytest.mark.slow
def test_bending_shipped_is_mesh_objective() -> None:
    s = _scene("length/bending.toml")
    assert s.model.length == 0.027
    assert s.geometry.mesher == "crossed"
    assert s.solver.accuracy == 0.05
    assert not s.solver.adapt_mesh
    r = simulate(s, None, progress=False)
    assert r.status == "completed", r.stop_reason
    bend = steady_bend(r)
    # ell = 0.027 m, crossed 0.025 m, error-controlled dt: steady bend 0.8186 deg; 0.8159 at
    # 0.0125 m and accuracy 0.025 (-0.3 %, benchmarks/continuum.md). The crossed mesh is the
    # project's own (no mesher version): 1 % is the platform's room (the step sizes the
    # controller picks), far below the 3.3 % that the fixed dt = 1e-3 s added
    assert bend == pytest.approx(0.8186, rel=0.01), bend
    # half the mesh size and half the accuracy, cut at t = 0.03 s (front at 1.27 m, past
    # the steady window's start): the 5 %
    fine = _scene("length/bending.toml", 0.0125, mesher="crossed")
    fine = dc.replace(fine, time=dc.replace(fine.time, t_end=0.03),
                      solver=dc.replace(fine.solver, accuracy=0.025))
    rf = simulate(fine, None, progress=False)
    assert steady_bend(rf) == pytest.approx(bend, rel=0.05), (steady_bend(rf), bend)


@pytest.mark.slow
def test_accelerating_shipped() -> None:
    s = _scene("length/accelerating.toml")
    assert s.model.length == 0.027
    assert s.solver.adapt_mesh
    # adaptive at accuracy 0.05: the front gains 1.60x over the slab (the former uniform
    # run at fixed dt = 1e-3 s: 1.77x, its dt error growing with the speed); 1.5 leaves
    # room for gmsh versions' meshes and remesh times
    vp = _check_accelerating(s, gain=1.5)
    # first / last bin 27.95 / 44.81 m/s (x = 0.53 / 2.73 m, benchmarks/continuum.md); 2 %
    # covers gmsh versions' meshes and remesh times
    assert vp[0, 1] == pytest.approx(27.95, rel=0.02), vp.tolist()
    assert vp[-1, 1] == pytest.approx(44.81, rel=0.02), vp.tolist()


@pytest.mark.slow
def test_or_gate_shipped() -> None:
    s = _scene("length/or_gate.toml")
    assert s.model.length == 0.027
    assert s.solver.adapt_mesh
    assert s.defects  # the crotch's defect, kept on its polyline by every remesh
    _check_or_gate(s)


@pytest.mark.slow
@pytest.mark.parametrize(("chi_s", "out", "runs_back"),
                         [(800.0, False, False), (1900.0, True, False), (2650.0, True, True)])
def test_or_gate_window_shipped(chi_s: float, out: bool, runs_back: bool) -> None:
    # the band's tuning window of the shipped (adaptive) scene, case A (benchmarks/continuum.md,
    # "Design lines and the layered scenes"): its lower edge lies in 925-960 Pa (below it
    # the front stops at A's own band), its upper edge in 2325-2400 Pa (above it the front
    # also runs back up input B). The points lie 10-17 % outside the edges and mid-window:
    # room for gmsh versions' meshes and remesh times
    _check_or_window(_scene("length/or_gate.toml"), chi_s, out, runs_back)


@pytest.mark.slow
def test_comb_shipped() -> None:
    s = _scene("length/timed_comb.toml")
    assert s.model.length == 0.027
    assert s.solver.adapt_mesh
    # adaptive at accuracy 0.05: 59.6 / 65.1 / 70.7 / 76.5 / 83.6 ms for b2 / b4 / b0 / b3 /
    # b1, within 5 % of accuracy 0.025 (benchmarks/continuum.md, "Regularised continuum"); 2 %
    # covers gmsh versions' meshes and remesh times, as for the accelerating slab
    _check_comb(s, ref={"b2": 0.05959, "b4": 0.06513, "b0": 0.07073, "b3": 0.07647,
                        "b1": 0.08355})


@pytest.mark.slow
def test_serpentine_shipped_is_mesh_objective() -> None:
    s = _scene("length/serpentine.toml")
    assert s.model.length == 0.027
    lat = _check_serpentine(s).monitors["lateral"]
    # ell = 0.027 m, crossed 0.025 m, error-controlled dt: swings [-1, 1, -1, 1], max
    # deflection 15.85 mm; 15.81 mm at 0.0125 m and accuracy 0.025 (-0.3 %,
    # benchmarks/continuum.md); 1 %: the platform's room on the
    # project's own crossed mesh. The finer mesh at half the accuracy (about 2 CPU min):
    # the same swings, the 5 %
    assert lat["deflection_signs"] == [-1, 1, -1, 1], lat["deflection_signs"]
    assert lat["max_deflection"] == pytest.approx(0.01585, rel=0.01), lat["max_deflection"]
    fine = _scene("length/serpentine.toml", 0.0125, mesher="crossed")
    fine = dc.replace(fine, solver=dc.replace(fine.solver, accuracy=0.025))
    fine = simulate(fine, None, progress=False).monitors["lateral"]
    assert fine["deflection_signs"] == lat["deflection_signs"], fine["deflection_signs"]
    assert fine["max_deflection"] == pytest.approx(lat["max_deflection"], rel=0.05), (
        fine["max_deflection"], lat["max_deflection"])


# -- the lattice of cells under the shipped error control (slow) ------------------------------
@pytest.mark.slow
def test_lattice_or_gate_shipped() -> None:
    s = _scene("or_gate.toml")
    assert s.model.lattice is not None
    assert s.solver.accuracy == 0.05
    assert s.defects  # the crotch's defect: lattice edges along its polyline
    _check_or_gate(s)


@pytest.mark.slow
def test_lattice_accelerating_shipped() -> None:
    s = _scene("accelerating.toml")
    assert s.model.lattice is not None
    vp = _check_accelerating(s)
    # first / last bin 8.04 / 17.21 m/s (benchmarks/lattice.md); 2 % is the platform's room
    # (the steps the controller picks)
    assert vp[0, 1] == pytest.approx(8.04, rel=0.02), vp.tolist()
    assert vp[-1, 1] == pytest.approx(17.21, rel=0.02), vp.tolist()


@pytest.mark.slow
def test_lattice_comb_shipped() -> None:
    s = _scene("timed_comb.toml")
    assert s.model.lattice is not None
    # 147.4 / 180.4 / 198.0 / 225.0 / 272.2 ms (benchmarks/lattice.md); 2 % as above
    _check_comb(s, ref={"b2": 0.1474, "b4": 0.1804, "b0": 0.1980, "b3": 0.2250, "b1": 0.2722})


@pytest.mark.slow
def test_lattice_bending_and_serpentine_shipped() -> None:
    b = simulate(_scene("bending.toml"), None, progress=False)
    assert b.status == "completed", b.stop_reason
    # largest bend 3.13 deg (benchmarks/lattice.md); toward the top (the high-energy side)
    assert b.monitors["bend"]["signed_deg"] == pytest.approx(3.13, rel=0.03), b.monitors
    lat = _check_serpentine(_scene("serpentine.toml")).monitors["lateral"]
    assert lat["deflection_signs"] == [-1, 1, -1, 1], lat["deflection_signs"]
    assert lat["max_deflection"] == pytest.approx(0.0414, rel=0.03), lat["max_deflection"]


@pytest.mark.slow
@pytest.mark.parametrize(("chi_s", "out", "runs_back"),
                         [(1000.0, False, False), (1500.0, True, False), (2100.0, True, True)])
def test_lattice_or_gate_window_shipped(chi_s: float, out: bool, runs_back: bool) -> None:
    # the bands' window of the shipped lattice gate, case A (benchmarks/lattice.md, "The OR
    # gate"): below it the front stops at A's own band, above it the front also runs back up
    # input B; 1500 Pa is the shipped band
    _check_or_window(_scene("or_gate.toml"), chi_s, out, runs_back)
