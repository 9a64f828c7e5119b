"""The recorded stress agrees with dW/deps (cellfea.polish): differences of W along the path."""

from __future__ import annotations

import numpy as np
import pytest

from cellfea.homogenise import energy_slope_fd, relaxed_energy
from cellfea.material import Material
from cellfea.newton import DecrementTest, newton
from cellfea.polish import polish
from cellfea.solve import CellProblem, SolverOptions, solve_cell
from cellfea.states import PathStates
from cellfea.testmeshes import slit_cell


def test_recorded_stress_is_the_derivative_of_the_energy_along_the_path():
    mesh = slit_cell(8, 0.01)
    m = Material.latex()
    states = PathStates()
    curve = solve_cell(mesh, m, 0.1, on_point=states)
    prob = CellProblem(mesh, m, SolverOptions())
    for i in range(2, curve.n, 6):
        fd = energy_slope_fd(prob, states.q[i], states.eps[i])
        assert np.trace(curve.P[i]) == pytest.approx(fd, rel=1e-6)


def test_polish_turns_a_loose_state_into_a_tight_stress():
    mesh = slit_cell(8, 0.01)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    eps = 0.05
    loose = DecrementTest(tol=1e-3 * prob.f_ref, etol=1e-3, e_floor=0.0)
    res = newton(prob, np.zeros(prob.n_dofs), eps, 40, test=loose)
    assert res.converged
    P_t = prob.evaluate(relaxed_energy(prob, res.q, eps, np.zeros((2, 2)))[1], eps).dPi_dFbar
    err0 = np.linalg.norm(res.ev.dPi_dFbar - P_t) / np.linalg.norm(P_t)
    pol = polish(prob, res, eps)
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
    assert polish(prob, res, 0.05) is res
