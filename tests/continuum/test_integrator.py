"""Variable-step BDF2 as a variational update (continuum/bdf2.py) against closed forms.

The closed form is the homogeneous relaxation of tests/continuum/test_timestep.py: a free
square of the paper's well dilated to ``v0`` relaxes by ``beta v' = -chi'(v)``.
"""

from __future__ import annotations

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from continuum import bdf2
from continuum.clock import FixedClock
from continuum.mesh import _crossed_mesh
from continuum.model import CSTMesh, ElementProperties
from continuum.scene import SceneError, load_scene, scene_from_dict
from continuum.simulate import simulate
from continuum.solve import Reference, Stepper
from continuum.timestep import TimeControl, TimeController
from fitting import DoubleWell

PAPER = DoubleWell.quartic(585000.0, -3677630.0, 6041910.0)
BETA = 200.0
V0 = 0.2
SCENES = Path(__file__).resolve().parents[2] / "scenes"


def _roots() -> list[float]:
    c2, c3, c4 = PAPER.coeffs
    a, d = 4.0 * c4, math.sqrt(9.0 * c3 * c3 - 32.0 * c2 * c4)
    return [0.0, (-3.0 * c3 - d) / (2.0 * a), (-3.0 * c3 + d) / (2.0 * a)]


def _t_of(v: float, v0: float) -> float:
    """Closed form of beta v' = -chi'(v): t(v) by partial fractions of 1/chi'."""
    r, a = _roots(), 4.0 * PAPER.coeffs[2]
    s = 0.0
    for i in range(3):
        den = math.prod(r[i] - r[j] for j in range(3) if j != i)
        s += (math.log(abs(v - r[i])) - math.log(abs(v0 - r[i]))) / den
    return -BETA / a * s


def _v_of(t: float, v0: float = V0) -> float:
    if t <= 0.0:
        return v0
    vf = _roots()[2]
    return brentq(lambda v: _t_of(v, v0) - t, v0, vf - (vf - v0) * 1e-12, xtol=1e-15)


def _rate(v: float) -> float:
    c2, c3, c4 = PAPER.coeffs
    return -(2 * c2 * v + 3 * c3 * v**2 + 4 * c4 * v**3) / BETA


def _homogeneous(v0: float = V0) -> Stepper:
    p, t = _crossed_mesh(0.1, 0.1, 0.05)
    mesh = CSTMesh.from_arrays(p, t)
    n = mesh.n_elems
    props = ElementProperties(np.repeat(np.asarray(PAPER.coeffs)[:, None], n, axis=1),
                              np.full(n, 1e6), np.full(n, BETA), np.full(n, PAPER.eps_open))
    return Stepper(mesh, props, 0.0, _dilation(mesh, v0))


def _dilation(mesh: CSTMesh, v: float) -> np.ndarray:
    u = np.zeros(2 * mesh.n_nodes)
    u[0::2], u[1::2] = v * mesh.p[0], v * mesh.p[1]
    return u


def _ev(st: Stepper) -> float:
    ev = 0.5 * (st.g[0] + st.g[1])
    assert np.ptp(ev) < 1e-9  # stays homogeneous
    return float(ev.mean())


def _fixed(integrator: str, dt: float, t_end: float) -> tuple[float, float, float]:
    """Error of v at t_end, stored energy released and energy dissipated, fixed dt."""
    st = _homogeneous()
    clock = FixedClock(st, dt, t_end, 10**6, integrator)
    w0, dissipated = st.stored_energy(), 0.0
    for n in range(1, clock.n_steps + 1):
        dissipated += clock.step(n).dissipated
    return abs(_ev(st) - _v_of(clock.n_steps * dt)), w0 - st.stored_energy(), dissipated


def test_a_reference_at_x_n_is_the_backward_euler_step():
    """``Reference(g_n, dt, x_n)`` is backward Euler: the same minimiser, bit for bit."""
    a, b = _homogeneous(), _homogeneous()
    a.step(2e-4)
    b.step(2e-4, Reference(g=b.g.copy(), dt=2e-4, guess=b.x.copy()))
    np.testing.assert_array_equal(a.x, b.x)


def test_coefficients_reduce_to_constant_step_bdf2_and_are_consistent():
    a, b, c = bdf2.coefficients(1.0)
    assert (a, b, c) == pytest.approx((4 / 3, 1 / 3, 2 / 3), rel=1e-15)
    for omega in (0.3, 1.0, 2.0):
        a, b, c = bdf2.coefficients(omega)
        assert a - b == pytest.approx(1.0, rel=1e-14)  # x_hat of a constant is the constant
        # the formula is exact for x = t^2 (t_{n+1} = 0, x' = 2t): x_hat = x_{n+1} - c dt 0
        h, hp = 1.0, 1.0 / omega
        assert a * h**2 - b * (h + hp) ** 2 == pytest.approx(0.0, abs=1e-13)
        # and for x = t^3 (order 2 only): the residual is the LTE constant
        res = 0.0 - (a * (-h) ** 3 - b * (-h - hp) ** 3) - 0.0
        lte = -((1 + omega) ** 2) / (6 * omega * (1 + 2 * omega)) * 6.0  # x''' = 6
        assert res == pytest.approx(lte, rel=1e-12)


def test_bdf2_converges_at_second_order():
    """Fixed dt, closed form at t = 2 ms: observed order of BDF2 within 0.15 of 2.

    Measured 2.09 on these steps (backward Euler on the same: 1.09).
    """
    dts = np.array([1e-4, 5e-5, 2.5e-5, 1.25e-5])
    err = np.array([_fixed("bdf2", dt, 2e-3)[0] for dt in dts])
    rate = np.polyfit(np.log(dts), np.log(err), 1)[0]
    assert abs(rate - 2.0) < 0.15, f"observed BDF2 order {rate:.3f}, errors {err}"
    be = np.array([_fixed("backward_euler", dt, 2e-3)[0] for dt in dts[:2]])
    assert np.all(err[:2] < 0.5 * be), f"BDF2 {err[:2]} against BE {be}"


@pytest.mark.parametrize("omega", [0.5, 1.0, 2.0])
def test_milne_estimate_matches_the_true_local_error(omega):
    """One BDF2 step from the exact ``x_{n-1}, x_n`` and slope: estimate against truth.

    The true local error is the step's ``v`` less the closed form at ``t_{n+1}``; Milne's
    ``(1+omega)/(2+3 omega) (x_{n+1} - x^p)`` equals it at leading order, the ratio is
    ``1 + O(dt)``. At ``t_n = 0.5 ms`` (``x''' != 0``), ``dt = 2.5e-5 s``: measured 1.016
    at each ``omega``; 1.09-1.10 at 4 x the step.
    """
    st = _homogeneous()
    t_n, dt = 5e-4, 2.5e-5
    dt_old = dt / omega
    x_old, x_now = (_dilation(st.mesh, _v_of(t)) for t in (t_n - dt_old, t_n))
    v_now = _dilation(st.mesh, _rate(_v_of(t_n)))
    st.x, st.g = x_now, st.mesh.strain(x_now)
    ref, _ = bdf2.reference(st, x_old, x_now, v_now, dt_old, dt)
    tc = TimeController(st, TimeControl(0.1, 1e-3, 1e-9, integrator="bdf2"))
    st.step(dt, ref)
    v_pred = float(np.mean(0.5 * (st.mesh.strain(ref.guess)[0] + st.mesh.strain(ref.guess)[1])))
    true = _ev(st) - _v_of(t_n + dt)
    est = bdf2.error_factor(omega) * (_ev(st) - v_pred)
    assert est / true == pytest.approx(1.0, abs=0.05), f"estimate {est:.3e}, true {true:.3e}"
    # the controller's relative measure is the same number over the increment
    e = tc.estimate_bdf2(ref.guess, x_now, st.x, omega)
    assert e == pytest.approx(abs(est) / abs(_ev(st) - _v_of(t_n)), rel=1e-6)


def test_controlled_bdf2_meets_the_tolerance_in_fewer_steps():
    """tol 0.005 over 3 ms: the error of v within the tolerance, far fewer steps than BE.

    Measured: BDF2 0.15 % of the total change in 121 steps, BE 0.16 % in 1091.
    """
    out = {}
    for integrator in ("backward_euler", "bdf2"):
        st = _homogeneous()
        tc = TimeController(st, TimeControl(0.005, 1e-3, 1e-9, integrator=integrator))
        tt, n, err = 0.0, 0, 0.0
        while tt < 3e-3 * (1 - 1e-12):
            tt += tc.step(3e-3 - tt).dt
            n += 1
            err = max(err, abs(_ev(st) - _v_of(tt)))
        out[integrator] = (err / (_roots()[2] - V0), n)
    e2, n2 = out["bdf2"]
    assert e2 < 0.5 * 0.005, out
    assert n2 < 0.25 * out["backward_euler"][1], out


def test_energy_balance_closes_at_second_order():
    """Released stored energy = dissipated energy, to O(dt^2) with BDF2 (O(dt) with BE).

    The dissipation of a step is ``2 dt Phi`` of its own increment (the midpoint rule of
    the dissipated power). Measured imbalance (relative to the released energy) at dt =
    1.25e-5 / 6.25e-6 s: BDF2 5.4e-5 / 1.4e-5 (order 1.93; 1.58 and 1.85 at the two
    coarser pairs, not yet asymptotic), BE 2.2e-3 / 1.1e-3.
    """
    gaps = {}
    for integrator in ("backward_euler", "bdf2"):
        rel = []
        for dt in (1.25e-5, 6.25e-6):
            _, released, dissipated = _fixed(integrator, dt, 2e-3)
            rel.append(abs(released - dissipated) / released)
        gaps[integrator] = rel
    order = math.log2(gaps["bdf2"][0] / gaps["bdf2"][1])
    assert abs(order - 2.0) < 0.15, f"imbalance {gaps}"
    assert gaps["bdf2"][1] < 0.1 * gaps["backward_euler"][1], f"imbalance {gaps}"


def _strip(integrator: str, accuracy: float | None, dt: float) -> float:
    """A 1.2 m lattice strip (the shipped strip, shortened), front speed [m/s]."""
    s = load_scene(SCENES / "strip.toml")
    s = dc.replace(s, geometry=dc.replace(s.geometry, length=1.2),
                   time=dc.replace(s.time, dt=dt, t_end=0.08),
                   output=dc.replace(s.output, vtu=False, every=0, snapshots=()),
                   solver=dc.replace(s.solver, integrator=integrator, accuracy=accuracy))
    r = simulate(s, None, progress=False)
    assert not r.outcome.failed, r.stop_reason
    return float(r.velocity)


@pytest.mark.slow
def test_lattice_strip_bdf2_agrees_with_backward_euler_at_small_dt():
    """BDF2 against backward Euler at 1e-4 / 5e-5 s extrapolated to dt -> 0 (first order).

    Measured (about 25 CPU s): BE 7.8596 / 7.8173 m/s, extrapolated 7.7750; BDF2 at the
    fixed 1e-4 s 7.7728 (-0.03 %), under error control at accuracy 0.01 7.7512 (-0.31 %,
    within its time share 0.33 %; the 3 m strip: -0.30 %). The room: 0.2 % for BDF2's
    own dt^2 error at 1e-4 s and BE's second-order remainder, and the time share of 0.01
    plus that.
    """
    v1, v2 = (_strip("backward_euler", None, dt) for dt in (1e-4, 5e-5))
    v_ref = 2.0 * v2 - v1
    v_fixed = _strip("bdf2", None, 1e-4)
    v_ctrl = _strip("bdf2", 0.01, 1e-3)
    assert v_fixed == pytest.approx(v_ref, rel=0.002), f"BDF2 {v_fixed:.4f}, ref {v_ref:.4f}"
    assert v_ctrl == pytest.approx(v_ref, rel=0.0055), f"BDF2 {v_ctrl:.4f}, ref {v_ref:.4f}"


def _tiny(**solver: object) -> dict:
    return {"schema": 1, "name": "tc",
            "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.15, "mesh_size": 0.05,
                         "mesher": "crossed"},
            "designs": {"paper": {"quartic": list(PAPER.coeffs)}},
            "material": {"design": "paper", "mu": 1e6, "beta": 200.0},
            "impact": {"x_max": 0.15}, "time": {"dt": 1e-3, "t_end": 0.01},
            "output": {"xt": False}, "solver": dict(solver)}


@pytest.mark.parametrize("bad", ["bdf3", "BE", 2])
def test_bad_integrator_names_the_key_and_the_choices(bad):
    with pytest.raises(SceneError, match=r"solver\.integrator.*'backward_euler', 'bdf2'"):
        scene_from_dict(_tiny(integrator=bad))


def test_integrator_round_trips_and_is_backward_euler_by_default():
    s = scene_from_dict(_tiny(integrator="bdf2", accuracy=0.05))
    assert s.solver.integrator == "bdf2"
    assert s.solver.to_dict()["integrator"] == "bdf2"
    assert scene_from_dict(_tiny()).solver.integrator == "backward_euler"
    assert "integrator" not in scene_from_dict(_tiny()).solver.to_dict()


def test_bdf2_with_a_mass_is_refused():
    d = _tiny(integrator="bdf2")
    d["material"]["rho"] = 100.0
    with pytest.raises(SceneError, match=r"solver\.integrator"):
        simulate(scene_from_dict(d), progress=False)


def test_scene_run_with_bdf2_reports_it():
    res = simulate(scene_from_dict(_tiny(integrator="bdf2", accuracy=0.05)), progress=False)
    assert not res.outcome.failed
    tc = res.solver_stats["time_control"]
    assert tc["integrator"] == "bdf2"
    assert tc["error_max"] <= tc["tolerance"] or tc["not_met"] > 0
    assert res.times[-1] == pytest.approx(0.01, rel=1e-12)
