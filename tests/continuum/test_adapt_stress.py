"""Stress tests of the adaptive path: fronts that stall, reverse, split, meet and run out.

Small scenes: the 0.2 m wide strip of ``test_adapt.py`` (mesh 0.05 m, ``front_size``
0.02 m, ``ell`` = 0.027 m), a second or a few each. Every run must end with a clear
status, finite fields and monitors, the backward-Euler energy inequality across its
remeshes, and a bounded stored-energy change per remesh (:data:`TRANSFER_BOUND`).

The bound. The transfer's error is local to a front: the coupling term of the projected
strains and the interpolated ``phi`` where ``eps_vol`` varies (``docs/continuum_adapt.md``).
Its scale is the front's own energy, not the strip's (which falls to zero or below as
the strip switches, or is negative where the open well is the lower one): the barrier
energy of a band one ``ell`` wide across the strip, ``E_front = 3 chi_b W ell`` = 63 J/m
for the paper's quartic. :data:`TRANSFER_BOUND` is 8 % of it per front, 5.0 J/m: about
the absolute size of the existing bound on this strip (3.7-4.3 J/m, 0.5 % of its 740-850
J/m stored energy at the remesh times, ``test_adapt.py::
test_transfer_energy_change_is_bounded``), but one that does not shrink as the strip
switches. Measured here: +0.4 to +2.9 J/m per remesh, at most 0.42 of the bound that
applies (``docs/continuum_adapt.md``, "Stress tests").
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pytest

import continuum.mesh_state as mesh_state_module
from continuum.adapt import (
    GRADING,
    MeshAdapter,
    adapt,
    adapted_properties,
    for_scene,
    front_elements,
)
from continuum.mesh import build_mesh, defect_bars
from continuum.model import CSTMesh
from continuum.scene import scene_from_dict
from continuum.simulate import SimulationResult, simulate
from continuum.solve import Stepper
from fitting import DoubleWell

PAPER = [585000.0, -3677630.0, 6041910.0]
EPS_S = 0.289  # the paper quartic's open well [-]
WIDTH, ELL, H_FRONT, H_MAX = 0.2, 0.027, 0.02, 0.05  # [m]
PAD = 8.0 * H_FRONT  # the adapter's refined half-width (PAD_ELEMENTS front elements)
CHI_B = DoubleWell(tuple(PAPER)).features.chi_b  # 3886 Pa
E_FRONT = 3.0 * CHI_B * WIDTH * ELL  # [J/m] the barrier energy of an ell-wide band
TRANSFER_BOUND = 0.08 * E_FRONT  # [J/m] per front and remesh (module docstring)


def _quartic(chi_s: float, eps_s: float = EPS_S, c2: float = PAPER[0]) -> list[float]:
    """``c2 e^2 + c3 e^3 + c4 e^4`` with a well ``chi(eps_s) = chi_s``, ``chi'(eps_s) = 0``.

    Same ``c2`` and ``eps_s`` as the paper's quartic; ``chi_s < 0`` makes the open well the
    lower one.

    >>> np.allclose(_quartic(2237.6), PAPER, rtol=1e-4)
    True
    """
    return [c2, (4.0 * chi_s - 2.0 * c2 * eps_s**2) / eps_s**3,
            (c2 * eps_s**2 - 3.0 * chi_s) / eps_s**4]


def _table(length: float = 0.6, dt: float = 1e-3, t_end: float = 0.01,
           accuracy: float | None = 0.05, **extra: object) -> dict:
    solver: dict = {"adapt_mesh": True, "front_size": H_FRONT}
    if accuracy is not None:
        solver["accuracy"] = accuracy
    t = {"schema": 1, "name": "stress",
         "geometry": {"kind": "rectangle", "length": length, "width": WIDTH,
                      "mesh_size": H_MAX},
         "designs": {"p": {"quartic": PAPER}},
         "material": {"design": "p", "mu": 1e6, "beta": 200.0},
         "impact": {"x_max": 0.1}, "time": {"dt": dt, "t_end": t_end},
         "model": {"length": ELL}, "output": {"xt": False}, "solver": solver}
    t.update(extra)
    return t


@dataclass
class Remesh:
    """One remesh of a run, seen as it happened."""

    t: float
    front_xy: np.ndarray  # centroids of the old mesh's front elements
    mesh: CSTMesh  # the new mesh
    bars: np.ndarray | None  # (2, n_bars) node pairs of the new stepper's bars


@pytest.fixture
def remeshes(monkeypatch) -> list[Remesh]:
    """Every remesh ``simulate`` makes: its time, the front it followed, the new mesh."""
    seen: list[Remesh] = []
    real = mesh_state_module.adapt_mesh

    def spy(adapter, t, front_xy, stepper, x_hist):
        out = real(adapter, t, front_xy, stepper, x_hist)
        mesh, _, new, _ = out
        bars = None if new.bars is None else new.bars[0][[0, 2]] // 2  # dofs -> nodes
        seen.append(Remesh(t, front_xy.copy(), mesh, bars))
        return out

    monkeypatch.setattr(mesh_state_module, "adapt_mesh", spy)
    return seen


def _run(t: dict) -> SimulationResult:
    return simulate(scene_from_dict(t), progress=False)


def _h(mesh: CSTMesh) -> np.ndarray:
    """Element sizes ``sqrt(2 A)`` (0.93 of the edge of an equilateral triangle)."""
    return np.sqrt(2.0 * mesh.area)


def _check_run(res: SimulationResult, n_fronts: int) -> dict:
    """Finite fields, the energy inequality across remeshes, bounded transfers.

    Returns the ``solver.adapt`` summary.
    """
    for name in ("u", "eps_vol", "times", "stored_energy", "dissipated", "kinetic",
                 "profiles", "probe_s"):
        a = getattr(res, name)
        assert np.all(np.isfinite(a)), f"{name}: not finite at {np.flatnonzero(~np.isfinite(a))}"
    for name, a in res.monitor_series.items():
        assert np.all(np.isfinite(a)), f"monitor {name}: not finite"
    assert not np.any(np.isinf(res.front_positions))  # nan (no front) is allowed, inf not
    assert np.all(np.diff(res.times) > 0.0)
    ad = res.solver_stats["adapt"]
    assert len(ad["transfers"]) == ad["remeshes"]
    for r in ad["transfers"]:
        assert np.isfinite(r["energy_change"])
        assert abs(r["energy_change"]) < n_fronts * TRANSFER_BOUND, (
            f"remesh at t = {r['t']:.4g} s changed the stored energy by "
            f"{r['energy_change']:+.3g} J/m (bound {n_fronts * TRANSFER_BOUND:.3g} J/m)")
    # backward Euler's update is a minimisation: E_{n+1} + dt Phi <= E_n step by step
    # (``dissipated`` counts 2 dt Phi), with a remesh's energy change added after the step
    # it followed; 1e-8 of the initial energy covers Newton's tolerance
    e, d, t = res.stored_energy, res.dissipated, res.times
    jump = np.zeros_like(e)
    for r in ad["transfers"]:
        jump[int(np.argmin(np.abs(t - r["t"])))] += r["energy_change"]
    excess = e[1:] + 0.5 * np.diff(d) - (e[:-1] + jump[:-1])
    tol = 1e-8 * abs(e[0])
    assert np.all(excess <= tol), (
        f"energy inequality violated by {excess.max():.3g} J/m at t = {t[1 + excess.argmax()]:.4g}")
    return ad


@pytest.mark.timeout(120)
@pytest.mark.parametrize("eps_deep", [EPS_S, 0.25])
def test_front_stalled_by_a_deep_region(remeshes, eps_deep):
    """A region whose open well lies below the closed one stops the front at its edge.

    The deep region (x > 0.5 m, chi_s = -500 Pa; its open well at the base's strain or at
    0.25, which marks its edge as a strain jump from t = 0) cannot be invaded by the
    closed phase: the run ends ``stalled`` with the front at the region's edge, the last
    remesh is before the stall window (the mesh is left alone while the front stands),
    the mesh behind the front is coarse again and the mesh at the front is fine.
    """
    x_deep = 0.5
    t = _table(length=0.8, t_end=0.1, stop={"front_stalled": 10},
               regions=[{"design": "deep", "where": {"x_min": x_deep}}])
    t["designs"]["deep"] = {"quartic": _quartic(-500.0, eps_s=eps_deep)}
    res = _run(t)
    assert res.status == "stalled", res.status
    assert res.stop_reason.startswith("front moved <"), res.stop_reason
    ad = _check_run(res, 1)
    x_end = float(res.front_positions[-1])
    # the half-switched point sits at the edge, less than half the front's profile inside
    # (0.13 m = 4.9 ell from 10 to 90 % in uniaxial strain, docs/continuum_length.md);
    # measured 0.510 and 0.519 m
    assert x_deep - H_FRONT < x_end < x_deep + 2.0 * ELL, x_end
    # not refining forever: one remesh per pad/2 of travel (+1), none while stalled
    travel = x_end - 0.1
    assert 1 <= ad["remeshes"] <= int(travel / (0.5 * PAD)) + 1, ad["remeshes"]
    window_start = res.times[-1] - 10 * t["time"]["dt"]
    assert all(r.t < window_start for r in remeshes), [r.t for r in remeshes]
    # coarse again behind (beyond pad and the grading to h_max from the last remesh's
    # front), where the first remesh was fine; fine at the front. (sqrt(2 A) of a
    # triangle of edge h is 0.93 h for an equilateral one: 0.7 h_max tells coarse from
    # h_front = 0.4 h_max)
    h, c = _h(res.mesh), res.mesh.centroids
    x_far = remeshes[-1].front_xy[0].min() - PAD - (H_MAX - H_FRONT) / GRADING - H_MAX
    behind = c[0] < x_far
    assert np.median(h[behind]) > 0.7 * H_MAX, (x_far, np.median(h[behind]))
    first = remeshes[0].mesh
    assert np.median(_h(first)[first.centroids[0] < x_far]) < 0.5 * H_MAX
    at_front = np.abs(c[0] - x_end) < H_FRONT
    assert np.median(h[at_front]) == pytest.approx(H_FRONT, rel=0.3)


@pytest.mark.timeout(120)
def test_front_reverses_when_the_open_well_is_the_lower_one(remeshes):
    """Open well below the closed one (chi_s = -500 Pa): the impact's closed phase recedes.

    The front runs backward to x = 0, the remeshes follow it (each one's front lies behind
    the last one's), the closed phase vanishes (``stalled: no front``) and the strip ends
    in its homogeneous open state, whose energy is ``3 chi_s`` per area.
    """
    chi_s = -500.0
    t = _table(t_end=0.08, stop={"front_stalled": 10}, impact={"x_max": 0.3})
    t["designs"]["p"] = {"quartic": _quartic(chi_s)}
    res = _run(t)
    assert res.status == "stalled", res.status
    assert res.stop_reason == "no front for 10 steps", res.stop_reason
    ad = _check_run(res, 1)
    x = res.front_positions[np.isfinite(res.front_positions)]
    assert x[0] > 0.28, x[0]
    assert x[-1] < 0.1, x[-1]
    # backward all the way (a mesh-level wobble of a quarter front element allowed)
    assert np.all(np.diff(x) < 0.25 * H_FRONT), np.diff(x).max()
    assert ad["remeshes"] >= 2
    centres = [float(np.mean(r.front_xy[0])) for r in remeshes]
    assert np.all(np.diff(centres) < -0.5 * H_FRONT), centres
    assert np.all(res.eps_vol > 0.5 * res.props.eps_open)  # nothing closed is left
    area = float(res.mesh.area.sum())
    assert res.stored_energy[-1] == pytest.approx(3.0 * chi_s * area, rel=1e-6)


def _crossings(s: np.ndarray, f: np.ndarray, level: float) -> np.ndarray:
    """Where ``f`` crosses ``level`` along ``s`` (linear between samples)."""
    g = f - level
    i = np.flatnonzero(np.sign(g[:-1]) != np.sign(g[1:]))
    return s[i] - g[i] * (s[i + 1] - s[i]) / (g[i + 1] - g[i])


@pytest.mark.timeout(120)
def test_impact_in_the_middle_splits_into_two_refined_fronts(remeshes):
    """An impact in the middle of a 1 m strip sends two fronts out, both followed.

    At the last remesh the front elements lie in two groups, one each side of the impact;
    the new mesh is fine at both and coarse in the closed middle between them. The fronts
    run out symmetrically (the scene is mirror-symmetric; the gmsh meshes are not).
    """
    t = _table(length=1.0, t_end=0.012, impact={"x_min": 0.4, "x_max": 0.6})
    res = _run(t)
    assert res.status == "completed", res.status
    assert res.stop_reason == "reached t_end = 0.012 s", res.stop_reason
    ad = _check_run(res, 2)
    assert ad["remeshes"] >= 2
    last = remeshes[-1]
    fx = last.front_xy[0]
    left, right = fx[fx < 0.5], fx[fx > 0.5]
    assert left.size > 0, "the left front must be marked"
    assert right.size > 0, "the right front must be marked"
    h, c = _h(last.mesh), last.mesh.centroids
    for group in (left, right):
        near = np.abs(c[0] - np.median(group)) < H_FRONT
        assert np.median(h[near]) == pytest.approx(H_FRONT, rel=0.3), np.median(h[near])
    middle = np.abs(c[0] - 0.5) < 0.05
    assert np.median(h[middle]) > 0.7 * H_MAX, np.median(h[middle])
    # both fronts ran out by more than 0.25 m, mirror images of each other
    half = 0.5 * EPS_S
    xl, xr = _crossings(res.probe_s, res.profiles[-1], half)[[0, -1]]
    assert xl < 0.4 - 0.25, xl
    assert xr > 0.6 + 0.25, xr
    assert xl == pytest.approx(1.0 - xr, abs=H_FRONT), (xl, xr)
    assert float(res.front_positions[-1]) == pytest.approx(xr, abs=1e-6)  # same profile


@pytest.mark.timeout(120)
def test_fronts_from_both_ends_meet_and_everything_switches(remeshes):
    """Impacts at both ends: two fronts run towards each other and annihilate.

    The run stops ``completed: all elements switched`` before ``t_end``, its monitors
    finite; every remesh is bounded by two fronts' bound.
    """
    t = _table(t_end=0.05, impact=[{"x_max": 0.1}, {"x_min": 0.5}],
               stop={"all_switched": True},
               monitors=[{"kind": "switched", "name": "all", "where": {"x_min": 0.0}},
                         {"kind": "profile", "name": "axis",
                          "line": [[0.0, 0.1], [0.6, 0.1]]}])
    res = _run(t)
    assert res.status == "completed", res.status
    assert res.stop_reason == "all elements switched", res.stop_reason
    assert res.times[-1] < 0.05
    ad = _check_run(res, 2)
    assert ad["remeshes"] >= 1
    assert res.monitor_series["all"][-1] == pytest.approx(1.0)
    assert np.all(res.eps_vol < 0.5 * res.props.eps_open)
    # both fronts were marked at the first remesh, one each side of the middle
    fx = remeshes[0].front_xy[0]
    assert np.any(fx < 0.3)
    assert np.any(fx > 0.3)


@pytest.mark.timeout(120)
def test_front_reaching_the_end_stops_cleanly(remeshes):
    """``front_reached = "end"``: stops two front elements before the end, fields finite."""
    t = _table(t_end=0.05, stop={"front_reached": "end"})
    res = _run(t)
    assert res.status == "completed", res.status
    reach = 0.6 - 2.0 * H_FRONT  # the rule uses the front's element size when adapting
    assert res.stop_reason == f"front reached {reach:.4g} m", res.stop_reason
    assert res.front_positions[-1] >= reach
    assert np.all(res.front_positions[-2] < reach)
    _check_run(res, 1)
    assert max(r.front_xy[0].max() for r in remeshes) > reach - PAD


@pytest.mark.timeout(120)
def test_front_running_out_of_the_strip_leaves_it_closed(remeshes):
    """No stop rule: the front runs into the end, the strip closes, the mesh is left alone.

    Once no element is in a front there is nothing to remesh around; the run reaches
    ``t_end`` with the whole strip closed and its energy (the closed state's 0) decayed.
    """
    t = _table(t_end=0.03)
    res = _run(t)
    assert res.status == "completed", res.status
    assert res.stop_reason == "reached t_end = 0.03 s", res.stop_reason
    _check_run(res, 1)
    assert np.all(res.eps_vol < 0.5 * res.props.eps_open)
    assert not np.any(front_elements(res.mesh, res.eps_vol, res.props.eps_open))
    i_out = int(np.argmax(res.front_positions >= res.probe_s[-1]))
    assert i_out > 0
    assert all(r.t < res.times[i_out] for r in remeshes)
    assert res.stored_energy[-1] < 1e-6 * res.stored_energy[0]


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("dt", "accuracy", "t_end"), [
    (1e-5, None, 2e-3),  # x0.1 of the small scene's fixed dt (1e-4 s)
    (1e-3, None, 1e-2),  # x10 of it
    (1e-4, 0.05, 1e-2),  # x0.1 of the scenes' dt (1e-3 s), the controller's largest step
    (1e-2, 0.05, 1e-2),  # x10 of it
])
def test_time_step_extremes(remeshes, dt, accuracy, t_end):
    """Tiny and huge steps, fixed and controlled: a clear status, finite fields.

    A step that needed sub-steps is noted; a controlled step that missed the tolerance at
    ``dt_min`` is told in the status, and otherwise every accepted estimate met it.
    """
    res = _run(_table(dt=dt, t_end=t_end, accuracy=accuracy))
    assert not res.outcome.failed, res.status
    assert res.times[-1] == pytest.approx(t_end, rel=1e-9)
    ad = _check_run(res, 1)
    assert np.all(np.isfinite(res.front_positions))
    assert res.front_positions[-1] > 0.1 + 0.5 * H_FRONT  # the front ran
    cut = res.solver_stats["steps_cut"]
    assert (cut > 0) == any("needed sub-steps" in n for n in res.notes), res.notes
    tc = res.solver_stats.get("time_control")
    if accuracy is None:
        assert tc is None
        assert res.status == "completed", res.status
    else:
        missed = "missed the time tolerance" in res.status
        assert missed == (tc["not_met"] > 0), (res.status, tc)
        if not missed:
            assert res.status == "completed"
            assert tc["error_max"] <= tc["tolerance"] * (1 + 1e-12), tc
        assert res.times[-1] / res.steps < dt * (1 + 1e-12)
    if t_end >= 1e-2:
        assert ad["remeshes"] >= 1


def _on_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of points ``p`` (2, n) to the polyline ``line`` (m, 2)."""
    d = np.full(p.shape[1], np.inf)
    for a, b in itertools.pairwise(line):
        ab = b - a
        s = np.clip(((p - a[:, None]).T @ ab) / (ab @ ab), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(p - (a[:, None] + ab[:, None] * s), axis=0))
    return d


DEFECTS = [np.array([[0.05, 0.04], [0.05, 0.16]]),
           np.array([[0.1, 0.03], [0.2, 0.1], [0.12, 0.17]])]  # straight, and bent


def _assert_bars_on_the_polylines(mesh: CSTMesh, nodes: np.ndarray) -> None:
    """Each bar lies on one polyline, both nodes on it; per polyline the lengths add up."""
    x = mesh.p[:, nodes]  # (2, 2, n_bars)
    length = np.linalg.norm(x[:, 1] - x[:, 0], axis=0)
    mid = 0.5 * (x[:, 0] + x[:, 1])
    owner = np.full(nodes.shape[1], -1)
    for i, line in enumerate(DEFECTS):
        on = np.all([_on_polyline(x[:, k], line) < 1e-9 for k in (0, 1)], axis=0)
        on &= _on_polyline(mid, line) < 1e-9
        assert not np.any(on & (owner >= 0)), "a bar on two polylines"
        owner[on] = i
        want = float(np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1)))
        assert length[on].sum() == pytest.approx(want, rel=1e-12), (i, length[on].sum(), want)
    assert np.all(owner >= 0), "a bar off every polyline"


def _defect_table(**kw: object) -> dict:
    return _table(impact={"x_max": 0.3},
                  defects=[{"polyline": line.tolist()} for line in DEFECTS], **kw)


@pytest.mark.timeout(120)
def test_defect_bars_survive_coarsening_behind_the_front(remeshes):
    """Defects in the closed region behind the front: the mesh coarsens over them.

    At every remesh the bars are the polylines' edges, all of them (lengths add up to each
    polyline's length, every node on its line); the bars get fewer as the mesh coarsens;
    the transfer keeps the bars' strains (the projection once strained them: +35 J/m).
    """
    res = _run(_defect_table(t_end=0.009))
    assert res.status == "completed", res.status
    _check_run(res, 1)
    assert len(remeshes) >= 2
    n_bars = [res.info["bars"]]
    for r in remeshes:
        assert r.bars is not None
        _assert_bars_on_the_polylines(r.mesh, r.bars)
        n_bars.append(r.bars.shape[1])
    assert n_bars[-1] < n_bars[0], n_bars  # coarsened along the lines


@pytest.mark.timeout(120)
def test_defect_bars_kept_when_driving_the_adapter():
    """Remeshes around a front sweeping away from the defects, driven directly.

    Each mesh (refined over the defects, then ever coarser there) keeps every bar on its
    polyline, and a homogeneous stretch's bar energy (bars in series: ``EA l eps^2 / 2``
    per polyline, independent of the subdivision) is carried by every transfer.
    """
    sc = scene_from_dict(_defect_table())
    adapter = for_scene(sc)
    assert isinstance(adapter, MeshAdapter)
    mesh0 = build_mesh(sc.geometry, lines=adapter.lines)
    props0 = adapted_properties(sc, mesh0)  # the coarse mesh: ell not resolved, no warning
    u0 = np.zeros(2 * mesh0.n_nodes)  # the bars' rest state
    stepper = Stepper(mesh0, props0, 0.0, u0, bars=defect_bars(sc, mesh0, props0))
    adapter.bar_rest = (mesh0, u0)
    eps = 0.01  # homogeneous equibiaxial stretch: every bar strained by eps
    u = np.zeros_like(u0)
    u[0::2], u[1::2] = eps * mesh0.p[0], eps * mesh0.p[1]
    stepper.x = np.concatenate([u, stepper._phi_of(u)])
    stepper.g = mesh0.strain(u)
    ea = float(defect_bars(sc, mesh0, props0)[1][0])
    total = sum(float(np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1))) for line in DEFECTS)
    want = 0.5 * ea * total * eps**2
    assert stepper._bar_terms(stepper.x)[0] == pytest.approx(want, rel=1e-9)
    counts = []
    for x in (0.15, 0.3, 0.45, 0.6):  # the front sweeps away from the defects
        front = np.vstack([np.full(11, x), np.linspace(0.0, WIDTH, 11)])
        mesh, _, stepper, _ = adapt(adapter, 0.0, front, stepper, None)
        nodes = stepper.bars[0][[0, 2]] // 2
        _assert_bars_on_the_polylines(mesh, nodes)
        counts.append(nodes.shape[1])
        assert stepper._bar_terms(stepper.x)[0] == pytest.approx(want, rel=1e-6)
    assert counts[0] > counts[-1], counts
    assert np.all(np.isfinite(stepper.x))
