"""Transition fronts in a strip (Fig. 3A-C): scaling, symmetry and the paper's trends.

Coarse crossed meshes (6 elements across h) keep each run to about a second; the
properties checked are exact (scaling, symmetry, independence of l) or qualitative
(trends of Fig. 3B), so the coarse mesh does not weaken them.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from continuum.scene import scene_from_dict
from continuum.simulate import simulate

PAPER = [585000.0, -3677630.0, 6041910.0]


def _strip(length: float, width: float, per_width: int = 6, mu: float = 1.0e6,
           t_end: float = 0.3, impact: float | None = None) -> dict[str, Any]:
    return copy.deepcopy({
        "schema": 1, "name": "v-strip",
        "geometry": {"kind": "rectangle", "length": length, "width": width,
                     "mesh_size": width / per_width, "mesher": "crossed"},
        "designs": {"paper": {"quartic": PAPER}},
        "material": {"design": "paper", "mu": mu, "beta": 200.0},
        "impact": {"x_max": impact if impact is not None else width},
        "time": {"dt": 1.0e-3, "t_end": t_end},
        "stop": {"front_reached": "end", "front_stalled": 60},
        "output": {"xt": False},
    })


def _run(table: dict[str, Any]):
    return simulate(scene_from_dict(table), progress=False)


def test_front_scales_exactly_with_h():
    """rho = 0 has no length but h: at fixed elements across h, x(t) scales with h."""
    a = _run(_strip(5 * 0.2, 0.2, t_end=0.05))
    b = _run(_strip(5 * 0.4, 0.4, t_end=0.05))
    assert a.status == b.status == "completed"
    n = min(a.times.size, b.times.size)
    xa, xb = a.front_positions[:n], b.front_positions[:n]
    ok = np.isfinite(xa)
    assert ok.sum() > 20
    np.testing.assert_allclose(xb[ok], 2.0 * xa[ok], rtol=1e-6,
                               err_msg="front position does not scale with h")
    np.testing.assert_allclose(b.eps_vol, a.eps_vol, atol=1e-8)


def test_front_does_not_depend_on_length():
    h = 0.3
    short = _run(_strip(1.5, h, t_end=0.1))
    long_ = _run(_strip(2.4, h, t_end=0.1))
    n = min(short.times.size, long_.times.size)
    xs, xl = short.front_positions[:n], long_.front_positions[:n]
    # compare while the short strip's front is more than 2 h from its free end
    sel = np.isfinite(xs) & (xs < 1.5 - 2 * h)
    assert sel.sum() > 30
    diff = np.max(np.abs(xs[sel] - xl[sel]))
    assert diff < 0.02 * (h / 6), f"front positions differ by {diff:.3e} m"


def test_solution_is_mirror_symmetric_about_the_centre_line():
    h = 0.3
    res = _run(_strip(1.5, h, t_end=0.06))
    xy = res.mesh.centroids
    key = np.round(xy / 1e-9).astype(np.int64)
    mirrored = np.round(np.vstack([xy[0], h - xy[1]]) / 1e-9).astype(np.int64)
    index = {tuple(k): i for i, k in enumerate(key.T)}
    partner = np.array([index[tuple(k)] for k in mirrored.T])
    asym = np.max(np.abs(res.eps_vol - res.eps_vol[partner]))
    assert asym < 1e-8, f"eps_vol is not symmetric: {asym:.2e}"
    assert np.ptp(res.eps_vol) > 0.2, "a front should be present"


def test_fig3b_velocity_and_width_grow_with_h_and_mu():
    runs_h = [_run(_strip(1.5, w, per_width=6, impact=0.3)) for w in (0.2, 0.3, 0.4)]
    runs_mu = [_run(_strip(1.5, 0.3, mu=mu)) for mu in (1.0e6, 2.0e6, 3.0e6)]
    for label, runs in (("h", runs_h), ("mu", runs_mu)):
        v = [r.velocity for r in runs]
        w = [r.width for r in runs]
        assert all(r.status == "completed" for r in runs), [r.status for r in runs]
        assert v[0] < v[1] < v[2], f"velocity vs {label}: {v}"
        assert w[0] < w[1] < w[2], f"width vs {label}: {w}"
    # velocity is about linear in h (Fig. 3B): v/h constant to a few percent
    vh = [r.velocity / w for r, w in zip(runs_h, (0.2, 0.3, 0.4), strict=True)]
    assert np.ptp(vh) / np.mean(vh) < 0.05, f"v/h = {vh}"


@pytest.mark.slow
def test_shipped_strip_front_velocity_and_width():
    from pathlib import Path

    from continuum.scene import load_scene

    root = Path(__file__).resolve().parents[2]
    res = simulate(load_scene(root / "scenes" / "eq5" / "strip.toml"), progress=False)
    assert res.status == "completed"
    # Eq. 5 (length = 0) at 12 elements across h (gmsh): v = 8.574 m/s, width = 0.134 m;
    # the benchmark (benchmarks/continuum.md) puts the mesh error of v at the percent level
    assert res.velocity == pytest.approx(8.57, rel=0.02)
    assert res.width == pytest.approx(0.134, rel=0.05)


@pytest.mark.slow
def test_shipped_regularised_strip_front_velocity_and_width():
    from pathlib import Path

    from continuum.scene import load_scene

    root = Path(__file__).resolve().parents[2]
    sc = load_scene(root / "scenes" / "length" / "strip.toml")
    assert sc.model.length == 0.027
    res = simulate(sc, progress=False)
    assert res.status == "completed"
    # adaptive at accuracy 0.05 (h_front = 0.71 ell): v = 27.22 m/s, width 0.193 m
    # (benchmarks/continuum.md, "Space-time adaptivity"); 1 % / 2 % cover gmsh versions'
    # meshes and remesh times. The stated accuracy against the converged 26.20 +- 0.06 m/s
    # (1 m strip, h and dt -> 0): measured +3.9 %, the run's own estimate 5.0 %.
    assert res.velocity == pytest.approx(27.22, rel=0.01)
    assert res.width == pytest.approx(0.1931, rel=0.02)
    assert abs(res.velocity / 26.20 - 1.0) < sc.solver.accuracy
    est = res.velocity_error_estimate
    assert est is not None
    assert est["total"] == pytest.approx(0.05, abs=0.005)
    # and far from Eq. 5's 8.57 m/s (scenes/eq5/strip.toml): the length sets the speed
    assert res.velocity > 2.5 * 8.57


# -- the lattice of cells (the shipped model, docs/structure_models.md) ----------------------
def test_shipped_lattice_strip_front_velocity_and_width():
    from pathlib import Path

    from continuum.scene import load_scene

    root = Path(__file__).resolve().parents[2]
    sc = load_scene(root / "scenes" / "strip.toml")
    assert sc.model.lattice is not None
    res = simulate(sc, progress=False)
    assert res.status == "completed", res.stop_reason
    assert res.mesh.n_elems == 2886  # 13 straight rows of whole rhombi, 111 per row
    # accuracy 0.05 (time only): v = 7.891 m/s, width 0.1343 m (benchmarks/lattice.md);
    # 1 % / 2 % are the platform's room (the steps the controller picks), far below the
    # 13 % that dt = 1e-3 s adds
    assert res.velocity == pytest.approx(7.891, rel=0.01)
    assert res.width == pytest.approx(0.1343, rel=0.02)
    est = res.velocity_error_estimate
    assert est is not None
    assert est["mesh"] == 0.0  # the elements are the cells
    assert 0.0 < est["time"] < sc.solver.accuracy
    # the length model on the same strip runs at 27.2 m/s: the lattice is 3.4x slower
    assert res.velocity < 27.2 / 3.0


@pytest.mark.slow
def test_fig3b_lattice_speed_and_width_grow_close_to_linearly_with_h_and_with_mu():
    """The paper's Fig. 3B statements on the lattice of cells (examples/ex04_front_map.py)."""
    from pathlib import Path

    from continuum.front_map import front_map
    from continuum.scene import load_scene

    root = Path(__file__).resolve().parents[2]
    base = load_scene(root / "scenes" / "strip.toml")
    fm = front_map({"lattice": base}, [0.15, 0.3, 0.6], [0.5e6, 1.0e6, 2.0e6], progress=False)
    assert all(r.status == "completed" for r in fm.rows), [r.status for r in fm.rows]
    for mu in (0.5e6, 1.0e6, 2.0e6):  # speed and width grow with h at every mu ...
        h, v, w = fm.select("lattice", mu)
        assert np.all(np.diff(v) > 0), (mu, v)
        assert np.all(np.diff(w) > 0), (mu, w)
    for mu in (1.0e6, 2.0e6):
        # ... close to linearly where the front spans several cells: log-log slopes 0.51
        # (speed) and 0.90 (width) at mu = 1 MPa (benchmarks/lattice.md); the length model's
        # speed slope is about 0.14. At mu = 0.5 MPa the front is 2-3 cells wide and the
        # speed's slope only about 0.16 (measured, not asserted beyond its sign)
        s_v, s_w = fm.slope("lattice", mu), fm.slope("lattice", mu, "width")
        assert 0.35 < s_v < 1.2, (mu, s_v)
        assert 0.6 < s_w < 1.2, (mu, s_w)
    for h in (0.15, 0.3, 0.6):  # both grow with mu
        rows = sorted((r for r in fm.rows if r.h == h), key=lambda r: r.mu)
        v = [r.velocity for r in rows]
        w = [r.width for r in rows]
        assert np.all(np.diff(v) > 0), (h, v)
        assert np.all(np.diff(w) > 0), (h, w)
