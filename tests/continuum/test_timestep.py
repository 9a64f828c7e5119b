"""Error-controlled time stepping against a closed form, its bounds and its status."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from continuum.mesh import _crossed_mesh
from continuum.model import CSTMesh, ElementProperties
from continuum.scene import SceneError, scene_from_dict
from continuum.simulate import simulate
from continuum.solve import Stepper
from continuum.timestep import TimeControl, TimeController, tolerance_for
from fitting import DoubleWell

PAPER = DoubleWell.quartic(585000.0, -3677630.0, 6041910.0)
BETA = 200.0


def _roots() -> list[float]:
    """Roots of chi'(v) = v (2 c2 + 3 c3 v + 4 c4 v^2)."""
    c2, c3, c4 = PAPER.coeffs
    a = 4.0 * c4
    d = math.sqrt(9.0 * c3 * c3 - 32.0 * c2 * c4)
    return [0.0, (-3.0 * c3 - d) / (2.0 * a), (-3.0 * c3 + d) / (2.0 * a)]


def _t_of(v: float, v0: float) -> float:
    """Closed form of beta v' = -chi'(v): t(v) by partial fractions of 1/chi'."""
    r, a = _roots(), 4.0 * PAPER.coeffs[2]
    s = 0.0
    for i in range(3):
        den = math.prod(r[i] - r[j] for j in range(3) if j != i)
        s += (math.log(abs(v - r[i])) - math.log(abs(v0 - r[i]))) / den
    return -BETA / a * s


def _v_of(t: float, v0: float) -> float:
    r = _roots()
    vf = r[2] if v0 > r[1] else r[0]
    return brentq(lambda v: _t_of(v, v0) - t, v0, vf - (vf - v0) * 1e-12, xtol=1e-15)


def _homogeneous(v0: float) -> Stepper:
    """A 0.1 m square of the paper's well, homogeneously at ``eps_vol = v0``, unloaded."""
    p, t = _crossed_mesh(0.1, 0.1, 0.05)
    mesh = CSTMesh.from_arrays(p, t)
    n = mesh.n_elems
    props = ElementProperties(np.repeat(np.asarray(PAPER.coeffs)[:, None], n, axis=1),
                              np.full(n, 1e6), np.full(n, BETA), np.full(n, PAPER.eps_open))
    u0 = np.zeros(2 * mesh.n_nodes)
    u0[0::2], u0[1::2] = v0 * mesh.p[0], v0 * mesh.p[1]
    return Stepper(mesh, props, 0.0, u0)


def _relax(tol: float | None, dt_max: float = 1e-3, t_end: float = 3e-3, v0: float = 0.2,
           dt_min: float = 1e-9) -> tuple[float, int, TimeController | None]:
    """A free square dilated to v0 relaxes homogeneously: sigma = 0 gives beta v' = -chi'(v).

    (W = 3 chi(v), Phi = 3/2 beta v'^2 under eps = v I.) Returns the largest error of v
    along the run relative to the total change, the number of steps and the controller.
    """
    st = _homogeneous(v0)
    tc = None if tol is None else TimeController(st, TimeControl(tol, dt_max, dt_min))
    tt, err, n_steps = 0.0, 0.0, 0
    while tt < t_end * (1 - 1e-12):
        if tc is None:
            st.step(dt_max)
            tt += dt_max
        else:
            tt += tc.step(t_end - tt).dt
        n_steps += 1
        ev = 0.5 * (st.g[0] + st.g[1])
        assert np.ptp(ev) < 1e-9  # stays homogeneous
        err = max(err, abs(float(ev.mean()) - _v_of(tt, v0)))
    return err / (_roots()[2] - v0), n_steps, tc


def test_closed_form_relaxation_itself():
    """t(v) solves beta v' = -chi'(v) (central difference of the inverse)."""
    v0, v, h = 0.2, 0.25, 1e-6
    dvdt = 2 * h / (_t_of(v + h, v0) - _t_of(v - h, v0))
    c2, c3, c4 = PAPER.coeffs
    assert dvdt == pytest.approx(-(2 * c2 * v + 3 * c3 * v**2 + 4 * c4 * v**3) / BETA, rel=1e-6)


def _chi2(v: float) -> float:
    c2, c3, c4 = PAPER.coeffs
    return 2.0 * c2 + 6.0 * c3 * v + 12.0 * c4 * v * v


@pytest.mark.parametrize("tol", [0.1, 0.03])
def test_estimate_matches_the_true_local_error(tol):
    """Each step's estimate against the exact local error of that step (closed form).

    True: start the exact relaxation from the step's initial state ``v_n`` and compare
    with the backward-Euler result, relative to the increment. Both are ``dt^2 x''/2`` at
    leading order for any step ratio ``dt / dt_p`` (BE's difference quotients are the
    end-point slopes, so the second difference of the BE trajectory is ``dt x''`` and the
    estimate's factor is 1/2); the next terms are relative ``O(k dt)`` with ``k dt ~ 2 e``,
    so the ratio is ``1 +- 2 tol``. Measured 0.96-1.11 at tol 0.1, 0.98-1.03 at 0.03 (the
    former factor ``dt/(dt + dt_p)`` gave 0.55-1.37: low after a cut, high after growth).
    Left out: steps near the inflection of the trajectory (``|chi''| < chi''(eps_s)/4``),
    where ``x''`` and both errors pass through 0 and their ratio means nothing.
    """
    st = _homogeneous(0.2)
    tc = TimeController(st, TimeControl(tol, 1e-3, 1e-9))
    v_s = _roots()[2]
    tt, ratios, grew, cut = 0.0, [], 0, 0
    while tt < 3e-3 * (1 - 1e-12):
        v_n, dt_p = float(np.mean(0.5 * (st.g[0] + st.g[1]))), tc.dt_old
        oc = tc.step(3e-3 - tt)
        tt += oc.dt
        v_be = float(np.mean(0.5 * (st.g[0] + st.g[1])))
        if (dt_p == 0.0 or not math.isfinite(oc.error) or v_s - v_n < 1e-3
                or abs(_chi2(v_n)) < 0.25 * abs(_chi2(v_s))):
            continue
        true = abs(v_be - _v_of(oc.dt, v_n)) / abs(v_be - v_n)
        ratios.append(oc.error / true)
        grew += oc.dt > 1.05 * dt_p
        cut += oc.dt < 0.95 * dt_p
    assert len(ratios) >= 15
    assert grew > 0
    assert cut > 0
    assert 1.0 - 2.0 * tol < min(ratios)
    assert max(ratios) < 1.0 + 2.0 * tol


def test_achieved_error_is_below_the_requested_accuracy():
    """tol 0.1: measured 1.6 % of the total change (fixed 1 ms: 14 %)."""
    e, n, _ = _relax(0.1)
    assert e < 0.5 * 0.1
    assert n < 100


@pytest.mark.slow
def test_achieved_error_follows_the_requested_accuracy():
    """Measured: tol 0.03 -> 0.79 %, tol 0.01 -> 0.29 % of the total change (a third of tol).

    The estimate is the relative error of each increment; the global error of this
    relaxation stays below half of it and falls with it (first order). The fixed
    scene dt (1 ms, three steps) is off by 14 %.
    """
    e_fixed, _, _ = _relax(None)
    assert e_fixed > 0.1
    e3, n3, tc3 = _relax(0.03)
    e1, n1, _ = _relax(0.01)
    assert e3 < 0.5 * 0.03
    assert e1 < 0.5 * 0.01
    assert 2.0 < e3 / e1 < 4.5  # first order: a third of the tolerance, a third of the error
    assert 2.0 < n1 / n3 < 4.5
    assert tc3 is not None
    assert tc3.dt_next <= 1e-3


def test_a_tolerance_out_of_reach_is_reported_not_hidden():
    """dt_min = dt_max: nothing to cut; the steps are taken and flagged."""
    tc = TimeController(_homogeneous(0.2), TimeControl(1e-3, 1e-4, 1e-4, 1.0))
    out = [tc.step(1.0) for _ in range(3)]
    assert all(o.dt == 1e-4 for o in out)
    assert not out[1].met
    assert out[1].error > 1e-3


def _tiny(**solver: object) -> dict:
    return {"schema": 1, "name": "tc",
            "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.15, "mesh_size": 0.05,
                         "mesher": "crossed"},
            "designs": {"paper": {"quartic": list(PAPER.coeffs)}},
            "material": {"design": "paper", "mu": 1e6, "beta": 200.0},
            "impact": {"x_max": 0.15}, "time": {"dt": 1e-3, "t_end": 0.01},
            "output": {"xt": False}, "solver": dict(solver)}


def test_scene_run_reports_the_time_control():
    res = simulate(scene_from_dict(_tiny(accuracy=0.05)), progress=False)
    assert not res.outcome.failed
    tc = res.solver_stats["time_control"]
    assert tc["tolerance"] == pytest.approx(tolerance_for(0.05), rel=1e-12)
    assert tc["error_max"] <= 0.05 or tc["not_met"] > 0
    assert res.times[-1] == pytest.approx(0.01, rel=1e-12)
    assert np.all(np.diff(res.times) <= 1e-3 * (1 + 1e-12))
    # the dissipation inequality holds step by step at any dt
    W = res.stored_energy
    assert np.all(W[1:] + 0.5 * np.diff(res.dissipated) - W[:-1] <= 1e-8 * W[0])
    fixed = simulate(scene_from_dict(_tiny()), progress=False)
    assert "time_control" not in fixed.solver_stats
    np.testing.assert_array_equal(fixed.times, np.arange(11) * 1e-3)


@pytest.mark.parametrize("bad", [0.0, -0.1, 0.7, math.nan])
def test_bad_accuracy_names_the_key(bad):
    with pytest.raises(SceneError, match=r"solver\.accuracy"):
        scene_from_dict(_tiny(accuracy=bad))


def test_accuracy_round_trips_and_is_absent_by_default():
    sc = scene_from_dict(_tiny(accuracy=0.02))
    assert scene_from_dict(sc.to_dict()).solver.accuracy == 0.02
    assert "accuracy" not in scene_from_dict(_tiny()).to_dict()["solver"]
