"""Time stepping: equilibria stay put, energy decays, Newmark balances, failures are reported."""

from __future__ import annotations

import numpy as np
import pytest

from continuum.scene import scene_from_dict
from continuum.simulate import simulate
from continuum.solve import NewtonOptions


def test_open_equilibrium_stays_put(strip):
    res = simulate(scene_from_dict(strip(impact=None, time__t_end=0.02, stop={})),
                   progress=False)
    assert res.status == "completed"
    eo = res.props.eps_open
    ev = res.eps_vol
    assert np.max(np.abs(ev - eo)) < 1e-10, f"drift {np.max(np.abs(ev - eo)):.2e}"
    assert res.newton_iterations == 0, "an exact equilibrium needs no Newton iteration"


def test_stored_energy_plus_dissipation_never_increases(strip):
    res = simulate(scene_from_dict(strip(time__t_end=0.08, stop={})), progress=False)
    W = res.stored_energy
    diss_step = np.diff(res.dissipated)  # 2 dt Phi per step
    # the minimiser beats the previous state: W_{n+1} + dt Phi_{n+1} <= W_n
    bound = W[1:] + 0.5 * diss_step - W[:-1]
    tol = 1e-8 * W[0]
    assert np.all(bound <= tol), f"largest increase {bound.max():.3e} J/m (tol {tol:.1e})"
    assert np.all(np.diff(W) <= tol), "stored energy rose during a gradient-flow step"
    assert diss_step.min() >= 0.0


def test_newmark_energy_balance_converges_with_dt(strip):
    errs = []
    for dt in (1e-3, 5e-4):
        sc = scene_from_dict(strip(material__rho=1000.0, time__dt=dt, time__t_end=0.04, stop={}))
        res = simulate(sc, progress=False)
        e0 = res.stored_energy[0]
        total = res.stored_energy + res.kinetic + res.dissipated
        assert res.kinetic.max() > 0.01 * e0, "the test needs real kinetic energy"
        errs.append(float(np.max(np.abs(total - e0)) / e0))
    # backward-Euler rates make the balance first order in dt (observed 1.3e-3 and 6e-4)
    assert errs[0] < 5e-3, errs
    assert errs[1] < 0.65 * errs[0], f"balance error does not drop with dt: {errs}"


def test_no_mass_matrix_when_overdamped(strip):
    from continuum.mesh import build_mesh, element_properties
    from continuum.solve import Stepper

    sc = scene_from_dict(strip())
    mesh = build_mesh(sc.geometry)
    st = Stepper(mesh, element_properties(sc, mesh), 0.0, np.zeros(2 * mesh.n_nodes))
    assert st.mass is None
    assert not st.dynamic
    assert st.bars is None
    assert st.fixed.size == 3


def test_failed_step_reports_step_time_and_residual(strip, tmp_path):
    sc = scene_from_dict(strip(solver={"max_iter": 1, "max_cutbacks": 0}))
    res = simulate(sc, tmp_path, progress=False)
    assert res.status.startswith("failed: step 1 (t = 0.001 s)"), res.status
    assert "residual" in res.status
    assert (tmp_path / "summary.json").is_file(), "results so far must be written"
    assert np.all(np.isfinite(res.stored_energy))


def test_stall_is_detected(strip):
    # at mu = 0.5 MPa the paper's quartic does not carry a front on this strip
    res = simulate(scene_from_dict(strip(material__mu=0.5e6)), progress=False)
    assert res.status == "stalled", res.status
    assert res.steps <= 61


def test_newton_options_validate():
    with pytest.raises(ValueError, match=r"solver\.linear_solver"):
        NewtonOptions(linear_solver="magic")
    with pytest.raises(ValueError, match=r"solver\.rtol"):
        NewtonOptions(rtol=0.5)


@pytest.mark.parametrize("solver", ["superlu", "superlu-pivot", "spsolve"])
def test_linear_solvers_agree(strip, solver):
    sc = scene_from_dict(strip(time__t_end=0.02, stop={}, solver={"linear_solver": solver}))
    res = simulate(sc, progress=False)
    ref = simulate(scene_from_dict(strip(time__t_end=0.02, stop={})), progress=False)
    np.testing.assert_allclose(res.eps_vol, ref.eps_vol, atol=1e-7)


def test_indefinite_tangent_falls_back_to_modified_newton(strip):
    """Indefinite element tangents are handled by the modified-Newton fallback.

    At beta/dt = 0.02 MPa, 3 chi'' + 3 beta/dt < 0 in the spinodal; the full Newton step is
    then not always a descent direction and the positive-definite modification must
    carry the step to a minimiser.
    """
    from continuum.mesh import build_mesh, element_properties
    from continuum.simulate import initial_displacement
    from continuum.solve import Stepper

    sc = scene_from_dict(strip(material__beta=20.0))
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    closed = mesh.centroids[0] <= 0.3
    st = Stepper(mesh, props, 0.0, initial_displacement(mesh, np.where(closed, 0, props.eps_open)))
    modified = 0
    w_prev = st.stored_energy()
    for _ in range(10):
        g_n = st.g
        rec, _ = st.step(1e-3)
        modified += rec.modified
        w = st.stored_energy()
        assert np.isfinite(w)
        assert w <= w_prev + 1e-9 * abs(w_prev)
        w_prev = w
        if rec.min_dt == 1e-3:  # one full step: its residual, viscous stress from g - g_n included
            g_new = st.g
            st.g = g_n
            r, scale, _, _ = st._residual(st.u, 1e-3, None, with_tangent=False)
            st.g = g_new
            assert np.linalg.norm(r) <= 1e-8 * scale + st._f_floor
    assert modified > 0, "the modified tangent was never needed: test state too benign"


def test_cut_back_is_remembered_and_reported(strip):
    # beta/dt = 0.02 MPa: the front runs through in a few steps, which Newton must halve
    sc = scene_from_dict(strip(material__beta=20.0, time__t_end=0.03, stop={}))
    res = simulate(sc, progress=False)
    st = res.solver_stats
    assert res.status == "completed"
    assert st["steps_cut"] > 0
    assert st["min_dt"] < 4e-3
    # remembered: later steps start halved, so far fewer failed attempts than cut steps
    assert st["cutbacks"] < st["steps_cut"], st
    assert any("sub-steps" in n for n in res.notes)


def test_defect_holds_its_cells_in_the_initial_open_state(strip):
    """A rigid defect is a spacer in the open state: an open strip with one stays put."""
    t = strip(impact=None, time__t_end=0.01, stop={})
    t["defects"] = [{"polyline": [[0.5, 0.1], [0.5, 0.2]]}]
    res = simulate(scene_from_dict(t), progress=False)
    assert res.info["bars"] > 0
    assert np.max(np.abs(res.eps_vol - res.props.eps_open)) < 1e-10


def test_newton_system_is_the_gradient_and_hessian_of_the_incremental_energy(strip):
    from continuum.mesh import build_mesh, element_properties
    from continuum.solve import Stepper

    sc = scene_from_dict(strip(geometry__length=0.3, geometry__width=0.1))
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    rng = np.random.default_rng(3)
    # a dilation to eps_vol = 0.15, between the wells, where chi'' < 0 (3 chi'' = -1.5 MPa)
    u0 = 0.15 * mesh.p.T.reshape(-1)
    u0 += 2e-3 * rng.standard_normal(u0.size)
    st = Stepper(mesh, props, 0.0, u0)
    dt = 0.1  # beta / dt = 2 kPa: too little viscosity to make the step convex
    K, r = st.newton_system(dt)
    free = st.pattern.free
    v = np.zeros(st.x.size)
    v[free] = rng.standard_normal(free.size) * 1e-3
    h = 1e-3

    def energy(s):
        return st.incremental_energy(st.x + s * h * v, dt, None)

    e0, ep, em = energy(0.0), energy(1.0), energy(-1.0)
    # the energy is a quartic in u: central differences err by h^2 times its third and
    # fourth derivatives along v, about 1e-6 of the first and second here
    slope = (ep - em) / (2 * h)
    curv = (ep - 2 * e0 + em) / h**2
    assert float(r @ v[free]) == pytest.approx(slope, rel=1e-5)
    assert float(v[free] @ (K @ v[free])) == pytest.approx(curv, rel=1e-4)
    Km = st.newton_system(dt, modified=True)[0].toarray()
    assert np.linalg.eigvalsh(Km).min() > 0.0
    assert np.linalg.eigvalsh(K.toarray()).min() < 0.0  # the test is on the non-convex part
    with pytest.raises(ValueError, match="dt must be > 0"):
        st.newton_system(0.0)


def test_bar_energy_of_a_uniformly_stretched_bar(strip):
    from continuum.mesh import build_mesh, element_properties
    from continuum.solve import Stepper

    sc = scene_from_dict(strip(geometry__length=0.3, geometry__width=0.1))
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    a = int(np.argmin(mesh.p[0] + mesh.p[1]))  # the lower-left corner
    b = int(np.argmin(np.abs(mesh.p[0] - 0.3) + mesh.p[1]))  # the lower-right corner
    eps, ea = 0.01, 5.0e4  # bar strain, stiffness EA [N]
    u0 = eps * np.repeat(mesh.p[0], 2) * np.tile([1.0, 0.0], mesh.n_nodes)
    bars = (np.array([[a], [b]]), np.array([ea]))
    st = Stepper(mesh, props, 0.0, u0, bars=bars, bar_rest=np.zeros_like(u0))
    # a bar of length 0.3 m at strain 0.01 stores EA L eps^2 / 2
    assert st.bar_energy == pytest.approx(0.5 * ea * 0.3 * eps**2, rel=1e-12)
    assert Stepper(mesh, props, 0.0, u0, bars=bars).bar_energy == 0.0  # at rest in u0
    assert Stepper(mesh, props, 0.0, u0).bar_energy == 0.0  # no bars
