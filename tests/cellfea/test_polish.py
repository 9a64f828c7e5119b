"""The recorded stress agrees with dW/deps (solver.polish): differences of W along the path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from testmeshes import slit_cell

from cellfea.materials.material import Material
from cellfea.post.homogenise import energy_slope_fd, relaxed_energy
from cellfea.solver.newton import DecrementTest, factor_pd, newton
from cellfea.solver.polish import POLISH_RTOL, PolishStatus, polish
from cellfea.solver.solve import CellProblem, SolverOptions, solve_cell
from cellfea.solver.states import PathStates


def test_recorded_stress_is_the_derivative_of_the_energy_along_the_path():
    mesh = slit_cell(8, 0.01)
    m = Material.latex()
    states = PathStates()
    curve = solve_cell(mesh, m, 0.1, on_point=states)
    prob = CellProblem(mesh, m, SolverOptions())
    # every point polished, and so recorded
    assert curve.polish.shape == (curve.n,)
    assert np.all(curve.polish == PolishStatus.POLISHED), curve.polish
    assert np.all(curve.residual <= POLISH_RTOL), curve.residual.max()
    for i in range(1, curve.n):
        fd = energy_slope_fd(prob, states.q[i], states.eps[i])
        # Richardson differences of W: truncation and round-off below 1e-8 of the stress
        assert np.trace(curve.P[i]) == pytest.approx(fd, rel=1e-6), (i, curve.eps_vol[i])


def test_polish_turns_a_loose_state_into_a_tight_stress():
    mesh = slit_cell(8, 0.01)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    eps = 0.05
    loose = DecrementTest(tol=1e-3 * prob.f_ref, etol=1e-3, e_floor=0.0)
    res = newton(prob, np.zeros(prob.n_dofs), eps, 40, test=loose)
    assert res.converged
    P_t = prob.evaluate(relaxed_energy(prob, res.q, eps, np.zeros((2, 2)))[1], eps).dPi_dFbar
    err0 = np.linalg.norm(res.ev.dPi_dFbar - P_t) / np.linalg.norm(P_t)
    out = polish(prob, res, eps)
    assert out.status is PolishStatus.POLISHED
    pol = out.result
    err1 = np.linalg.norm(pol.ev.dPi_dFbar - P_t) / np.linalg.norm(P_t)
    # the loose state's stress is off by 5e-5; one Newton step: 5e-7 (measured)
    assert err0 > 1e-5
    assert err1 < min(0.03 * err0, 1e-6)
    assert pol.residual < res.residual
    assert pol.ev.Pi <= res.ev.Pi


def test_polish_leaves_unconverged_results_alone():
    prob = CellProblem(slit_cell(4, 0.01), Material.latex(), SolverOptions())
    res = newton(prob, np.zeros(prob.n_dofs), 0.05, 1)
    assert not res.converged
    out = polish(prob, res, 0.05)
    assert out.result is res
    assert out.status is PolishStatus.NOT_CONVERGED
    assert out.steps == 0


def test_a_factor_of_another_tangent_is_replaced():
    # the factor handed on is the rest state's: its steps gain little at eps 0.08 on the
    # slit cell, so the tangent is factored afresh there
    prob = CellProblem(slit_cell(8, 0.01), Material.latex(), SolverOptions())
    eps = 0.08
    res = newton(prob, np.zeros(prob.n_dofs), eps, 40)
    assert res.converged
    stale = replace(res, lu=factor_pd(prob.evaluate(np.zeros(prob.n_dofs), 0.0), prob.factor).lu)
    out = polish(prob, stale, eps)
    assert out.status is PolishStatus.POLISHED, out.to_dict()
    assert out.refactored
    assert out.result.residual <= POLISH_RTOL
    assert out.to_dict()["status"] == "polished"
