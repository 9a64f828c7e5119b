from __future__ import annotations

import logging

import numpy as np
import pytest
from testmeshes import RHOMBUS, block_cell, layer_cell

from cellfea.materials.material import Material
from cellfea.solver.solve import (
    CellProblem,
    CellSolveError,
    SolverOptions,
    element_energy,
    element_residual_tangent,
    solve_cell,
)


def test_element_residual_and_tangent_by_finite_differences():
    mesh = block_cell(2, lattice=RHOMBUS)
    prob = CellProblem(mesh, Material.latex(), SolverOptions(order=2, intorder=4))
    rng = np.random.default_rng(0)
    w_e = 0.01 * rng.standard_normal((2, prob.n_loc, prob.G.shape[2]))
    Fbar = np.array([[1.1, 0.05], [-0.02, 0.95]])
    _e, r, K, _, _, _ = element_residual_tangent(prob.G, prob.dx, w_e, Fbar, prob.material)
    h = 1e-7
    mu = prob.material.mu
    for i in range(2):
        for a in range(prob.n_loc):
            dw = np.zeros_like(w_e)
            dw[i, a] = h
            ep, _ = element_energy(prob.G, prob.dx, w_e + dw, Fbar, prob.material)
            em, _ = element_energy(prob.G, prob.dx, w_e - dw, Fbar, prob.material)
            # central differences: truncation h^2 ~ 1e-14, round-off 1e-16 |e| / h ~ 1e-9 mu
            assert np.allclose((ep - em) / (2 * h), r[i, a], atol=1e-7 * mu), (i, a)
            _, rp, *_ = element_residual_tangent(prob.G, prob.dx, w_e + dw, Fbar, prob.material)
            _, rm, *_ = element_residual_tangent(prob.G, prob.dx, w_e - dw, Fbar, prob.material)
            assert np.allclose((rp - rm) / (2 * h), K[:, :, i, a], atol=1e-6 * mu), (i, a)


@pytest.mark.parametrize("builder", ["hole", "layer-contact"])
def test_assembled_periodic_system_by_finite_differences(builder):
    if builder == "hole":
        mesh = block_cell(3, lattice=RHOMBUS, hole_radius=0.25)
        eps = 0.05
    else:
        mesh = layer_cell(4)
        eps = -0.1
    prob = CellProblem(mesh, Material.latex(), SolverOptions(order=2))
    rng = np.random.default_rng(1)
    q = 2e-3 * rng.standard_normal(prob.n_dofs)
    if builder == "layer-contact":
        # grow the layer into its image below: contact active across the seam
        w = np.zeros_like(prob.X)
        w[1] = 0.4 * (prob.X[1] - 0.25)
        q = q + np.linalg.lstsq(prob.pmap.matrix().toarray(), w.T.ravel(), rcond=None)[0]
    ev = prob.evaluate(q, eps)
    if builder == "layer-contact":
        assert ev.n_contacts > 0
        assert ev.penetration > 1e-3, ev.penetration
    h = 1e-7
    f = np.max(np.abs(ev.r))
    Kd = ev.K.toarray()
    for j in rng.choice(prob.n_dofs, 10, replace=False):
        dq = np.zeros(prob.n_dofs)
        dq[j] = h
        fd = (prob.energy(q + dq, eps)[0] - prob.energy(q - dq, eps)[0]) / (2 * h)
        assert abs(fd - ev.r[j]) < 1e-5 * f, (j, fd, ev.r[j])
        col = (prob.evaluate(q + dq, eps).r - prob.evaluate(q - dq, eps).r) / (2 * h)
        assert np.max(np.abs(col - Kd[:, j])) < 1e-5 * np.max(np.abs(Kd)), j
    # load vector and homogenised stress: derivatives with respect to eps at fixed q
    he = 1e-7
    evp, evm = prob.evaluate(q, eps + he), prob.evaluate(q, eps - he)
    r_eps_fd = (evp.r - evm.r) / (2 * he)
    assert np.max(np.abs(r_eps_fd - ev.r_eps)) < 1e-5 * np.max(np.abs(ev.r_eps)) + 1e-9 * f
    dPi_fd = (evp.Pi - evm.Pi) / (2 * he)
    assert abs(dPi_fd - np.trace(ev.dPi_dFbar)) < 1e-6 * abs(dPi_fd), (dPi_fd, ev.dPi_dFbar)


def test_newton_converges_quadratically(caplog):
    mesh = block_cell(4, hole_radius=0.3)
    with caplog.at_level(logging.DEBUG, logger="cellfea.solver.newton"):
        solve_cell(
            mesh,
            Material.latex(),
            0.2,
            options=SolverOptions(d_eps0=0.2, d_eps_max=0.2, d_eps_fold=1.0),
        )
    res = [float(m.split("|r|=")[1].split()[0]) for m in caplog.messages if "newton eps=0.2 " in m]
    assert len(res) >= 3, res
    r = np.array(res)
    # last iterations: |r_k+1| <~ C |r_k|^2 (observed rate close to 2)
    big = r[r > 1e-12 * r[0]]
    rates = np.log(big[2:] / big[1:-1]) / np.log(big[1:-1] / big[:-2])
    assert rates.size, r
    assert rates[-1] > 1.6, (r, rates)


def test_bad_input():
    mesh = block_cell(2)
    with pytest.raises(ValueError, match="eps_max must be a finite value > 0"):
        solve_cell(mesh, Material.latex(), 0.0)
    with pytest.raises(ValueError, match="eps_max"):
        solve_cell(mesh, Material.latex(), -0.1)
    with pytest.raises(ValueError, match="eps_min_backward must lie in"):
        solve_cell(mesh, Material.latex(), 0.1, backward=True, eps_min_backward=0.2)
    with pytest.raises(ValueError, match="order must be 1 or 2"):
        SolverOptions(order=3)


@pytest.mark.parametrize("material", [Material.latex(), Material.acetal()], ids=["latex", "acetal"])
def test_large_steps_converge_or_fail_cleanly(material):
    mesh = block_cell(4, hole_radius=0.3)
    opts = SolverOptions(d_eps0=0.4, d_eps_max=0.4)
    curve = solve_cell(mesh, material, 0.4, options=opts)
    assert np.all(np.isfinite(curve.W))
    assert np.all(np.isfinite(curve.P))
    assert np.isclose(curve.eps_vol[-1], 0.4)
    assert np.all(np.diff(curve.W) > 0)


def test_failure_message_names_step_eps_and_residual():
    mesh = block_cell(4, hole_radius=0.3)
    opts = SolverOptions(max_iter=1, rtol=1e-30, d_eps_min=0.05)
    with pytest.raises(CellSolveError, match=r"at step 1 .*eps = 0 .*residual") as info:
        solve_cell(mesh, Material.latex(), 0.2, options=opts)
    assert info.value.curve is not None
    assert info.value.curve.n == 1  # the reference point


def test_inverting_state_is_rejected():
    mesh = block_cell(2)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    q = np.zeros(prob.n_dofs)
    Pi, _ = prob.energy(q, -0.5)  # Fbar = 0.5 I: admissible
    assert np.isfinite(Pi)
    w = np.zeros_like(prob.X)
    w[0] = -1.5 * prob.X[0]  # folds the cell over in x
    q2 = np.linalg.lstsq(prob.pmap.matrix().toarray(), w.T.ravel(), rcond=None)[0]
    Pi2, J2 = prob.energy(q2, 0.0)
    assert J2 <= 0
    assert Pi2 == np.inf


def testnegative_curvature_direction():
    import scipy.sparse as sp

    from cellfea.solver.newton import negative_curvature_direction

    n = 60
    B = sp.random(n, n, density=0.1, random_state=4)
    K = (B @ B.T + sp.diags(np.linspace(1.0, 2.0, n))).tocsc()
    assert negative_curvature_direction(K) is None  # positive definite
    K2 = (K - 1.5 * sp.eye(n)).tocsc()
    x = negative_curvature_direction(K2)
    assert x is not None
    assert float(x @ (K2 @ x)) < 0


def test_newton_gives_up_once_the_energy_falls_below_pi_abort():
    """A snap on a too-large increment is rejected without being converged."""
    from cellfea.solver.newton import newton

    mesh = block_cell(4, hole_radius=0.3)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    q0 = np.zeros(prob.n_dofs)
    Pi0, _ = prob.energy(q0, 0.1)  # the affine state; relaxing the hole lowers it
    converged = newton(prob, q0, 0.1, 40)
    assert converged.converged
    assert converged.ev.Pi < Pi0
    # a threshold between the start and the minimum: the first iterate below it stops
    res = newton(prob, q0, 0.1, 40, Pi_abort=0.5 * (Pi0 + converged.ev.Pi))
    assert not res.converged
    assert "energy jump" in res.message
    assert res.iters < converged.iters


def test_backward_sweep_stop_after_the_crossing():
    from cellfea.solver.path import past_crossing
    from cellfea.solver.records import PathRecord, StepRecord

    def point(e: float, W: float, switch: bool) -> StepRecord:
        counts = dict(iters=0, residual=0.0, cutbacks=0, line_search=0, n_neg=0, mismatch=0.0)
        return StepRecord(e, W, np.zeros((2, 2)), 0, penetration=0.0, switch=switch, **counts)

    rec = PathRecord()
    e_f = np.linspace(0.0, 0.3, 31)
    for i, e in enumerate(e_f):  # closed branch W = 100 e^2, switch at 0.3
        rec.add(point(float(e), 100.0 * e**2 if e < 0.295 else 1.0, bool(i == 30)))
    stop = past_crossing(rec)
    assert stop is not None
    # the open branch W = 4 + 300 (0.25 - e) (flat at 4 above 0.25) on the way down:
    # below the closed one down to 0.25, crossing it at 0.2438, above it from 0.24
    seq = [(e, 4.0 + 300.0 * max(0.25 - e, 0.0)) for e in np.arange(0.29, 0.15, -0.01)]
    stops = [e for e, W in seq if stop(e, W)]
    assert stops, seq
    assert stops[0] == pytest.approx(0.23), seq  # 0.24 and 0.23 lie above it
    # no switch forward: nothing to cross, never stop
    rec.steps[30] = point(0.3, 1.0, False)
    assert past_crossing(rec) is None


def test_step_sizes_defaults_and_overrides():
    from cellfea.fe.options import StepSizes

    s = StepSizes.for_span(SolverOptions(), 0.4)  # span / 40 each
    assert (s.d_eps0, s.d_eps_max, s.d_eps_min, s.d_eps_fold) == pytest.approx(
        (0.01, 0.01, 4e-7, 1e-3), rel=1e-15
    )
    s = StepSizes.for_span(SolverOptions(), 0.4, 20.0)  # the forward sweep's largest
    assert (s.d_eps0, s.d_eps_max) == pytest.approx((0.01, 0.02), rel=1e-15)
    s = StepSizes.for_span(SolverOptions(d_eps0=0.002, d_eps_max=0.05), 0.4, 20.0)
    assert (s.d_eps0, s.d_eps_max) == (0.002, 0.05)
    with pytest.raises(ValueError, match="max_divisor"):
        StepSizes.for_span(SolverOptions(), 0.4, 0.5)


def test_newton_plugins_are_used():
    """A line search and a convergence test given to newton replace the defaults."""
    from cellfea.solver.newton import DecrementTest, energy_line_search, newton

    mesh = block_cell(4, hole_radius=0.3)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    q0 = np.zeros(prob.n_dofs)
    calls = []

    def counted(*args):
        calls.append(1)
        return energy_line_search(*args)

    ref = newton(prob, q0, 0.1, 40)
    res = newton(prob, q0, 0.1, 40, line_search=counted)
    assert res.converged
    assert len(calls) == ref.iters  # one line search per Newton step
    assert np.array_equal(res.q, ref.q)
    loose = DecrementTest(tol=np.inf, etol=np.inf, e_floor=0.0)  # accepts the start
    assert newton(prob, q0, 0.1, 40, test=loose).iters == 0
