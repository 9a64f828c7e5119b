"""The Kelvin-Voigt base material (cellfea.post.viscous, CellProblem.set_viscous).

Central differences check the step's incremental dissipation, its residual and tangent
(step 1e-7 of the fluctuation; truncation ~1e-9 relative, round-off ~1e-8); the
dissipation vanishes at the last accepted state and for a pure rotation (frame
indifference); beta is (2/3) eta k with k a closed form for a homogeneous solid.
"""

from __future__ import annotations

import numpy as np
import pytest
from testmeshes import RHOMBUS, block_cell

from cellfea import Material, SolverOptions
from cellfea.fe.kernels import green_lagrange, viscous_energy
from cellfea.fe.problem import CellProblem
from cellfea.post.viscous import check_eta, dissipation_factor
from cellfea.sheet.overdamped import overdamped_step


@pytest.fixture(scope="module")
def problem():
    return CellProblem(block_cell(4, lattice=RHOMBUS, size=0.027), Material.latex(),
                       SolverOptions())


def check_derivatives(problem, q, eps, rng):
    """Residual against the energy, tangent and load vector against the residual (differences)."""
    ev = problem.evaluate(q, eps)
    d = rng.standard_normal(problem.n_dofs)
    h = 1e-7
    fd = (problem.energy(q + h * d, eps)[0] - problem.energy(q - h * d, eps)[0]) / (2 * h)
    assert ev.r @ d == pytest.approx(fd, rel=1e-6)
    r1 = problem.evaluate(q + h * d, eps).r
    r0 = problem.evaluate(q - h * d, eps).r
    Kd = ev.K @ d
    assert np.allclose(Kd, (r1 - r0) / (2 * h), rtol=0, atol=1e-6 * np.abs(Kd).max())
    fe = (problem.evaluate(q, eps + h).r - problem.evaluate(q, eps - h).r) / (2 * h)
    assert np.allclose(ev.r_eps, fe, rtol=0, atol=1e-6 * max(np.abs(ev.r_eps).max(), 1e-30))
    return ev


def test_viscous_terms_by_differences(problem):
    rng = np.random.default_rng(7)
    q_n = 2e-4 * rng.standard_normal(problem.n_dofs)
    q = q_n + 2e-4 * rng.standard_normal(problem.n_dofs)
    elastic = problem.energy(q_n, 0.05)[0]
    problem.set_viscous(3e5, q_n, 0.05)
    try:
        assert problem.energy(q_n, 0.05)[0] == pytest.approx(elastic, rel=1e-14)
        check_derivatives(problem, q, 0.06, rng)
    finally:
        problem.set_viscous(0.0)
    assert problem.viscous is None


def test_dissipation_vanishes_at_rest_and_under_rotation(problem):
    w_e = problem.element_values(np.zeros(problem.n_dofs))
    E_n = green_lagrange(problem.G, w_e, 1.1 * np.eye(2))
    assert np.max(viscous_energy(problem.G, problem.dx, w_e, 1.1 * np.eye(2), E_n, 1e5)) == 0.0
    th = 0.4
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    D = viscous_energy(problem.G, problem.dx, w_e, 1.1 * R, E_n, 1e5)
    assert np.max(np.abs(D)) < 1e-20


def test_dissipation_factor_of_a_solid_block(problem):
    """A solid block under Fbar = (1 + eps) I, w = 0: k = |Edot|^2 = 2 (1 + eps)^2.

    Edot = sym(F^T I) = (1 + eps) I per unit rate, over the whole (solid) cell area.
    """
    eps = 0.1
    k = dissipation_factor(problem, np.zeros(problem.n_dofs), eps, np.zeros(problem.n_dofs))
    assert k == pytest.approx(2 * (1 + eps) ** 2, rel=1e-10)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "1", True])
def test_bad_eta(bad):
    with pytest.raises(ValueError, match="eta"):
        check_eta(bad)


def test_proximal_terms_by_differences(problem):
    """The relaxation path's proximal term: zero at the last state, derivatives by differences."""
    rng = np.random.default_rng(11)
    q_n = 2e-4 * rng.standard_normal(problem.n_dofs)
    q = q_n + 2e-4 * rng.standard_normal(problem.n_dofs)
    elastic = problem.evaluate(q, 0.06)
    problem.set_proximal(2e5, q_n)
    try:
        # at the last state the term vanishes: the energy is the elastic one
        problem.set_proximal(0.0)
        base = problem.energy(q_n, 0.06)[0]
        problem.set_proximal(2e5, q_n)
        assert problem.energy(q_n, 0.06)[0] == pytest.approx(base, rel=1e-14)
        ev = check_derivatives(problem, q, 0.06, rng)
        assert ev.Pi > elastic.Pi
    finally:
        problem.set_proximal(0.0)
    assert problem.proximal is None


def test_backward_euler_step_finished_by_the_proximal_path(problem):
    """A step whose Newton solve is cut short is finished on the same incremental energy.

    From a perturbed state the step's Newton needs several iterations; with one allowed,
    :func:`cellfea.sheet.overdamped.overdamped_step` falls back to the proximal path. The block
    is a convex solid at this strain, so both must reach the one minimiser: energies to
    1e-10 relative, states to 1e-6 of the perturbation (the solves stop at rtol 1e-6).
    """
    rng = np.random.default_rng(5)
    q_n = 3e-4 * rng.standard_normal(problem.n_dofs)
    full = overdamped_step(problem, q_n, 0.05, 1e3, 1e-3, max_iter=40, fallback=False)
    short = overdamped_step(problem, q_n, 0.05, 1e3, 1e-3, max_iter=1, fallback=False)
    assert full.converged
    assert full.iters > 1
    assert not short.converged
    res = overdamped_step(problem, q_n, 0.05, 1e3, 1e-3, max_iter=1)
    assert res.converged
    assert res.iters > 1
    assert problem.viscous is None  # the step leaves the problem static
    problem.set_viscous(1e3 / 1e-3, q_n, 0.05)
    try:
        e_full, e_res = problem.energy(full.q, 0.05)[0], problem.energy(res.q, 0.05)[0]
    finally:
        problem.set_viscous(0.0)
    assert e_res == pytest.approx(e_full, rel=1e-10)
    assert np.max(np.abs(res.q - full.q)) < 1e-6 * np.max(np.abs(q_n))
