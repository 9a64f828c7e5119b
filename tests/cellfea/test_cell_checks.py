"""The default cell's hand-over checks: ligament contact, stress, mu, lowest well.

The fast tests solve a short piece of the default cell's path (latex, P2, a coarser mesh:
h_max 0.2 L, h_corner 0.3 c, about 1300 elements): the closed branch in four large
increments to eps 0.22 (no contact yet: the energy-jump test relaxed, the branch is
unique there), then 0.22 -> 0.24 at the path's settings, across the barrier (eps_b
0.233) where the h1 ligament's sides press into the opposite block's pocket end. About
10 s on 2 shared cores. The slow ones solve the whole path on a finer corner-refined mesh
(h_hinge 1.0 c, h_corner 0.1 c: about 2400 elements, 2-5 min on 2 shared cores) once per
module.
"""

from __future__ import annotations

import numpy as np
import pytest

import cellfea.solver.path
from cellfea.fe.contact import prepare_contact
from cellfea.fe.options import StepSizes
from cellfea.geom.geometry import CellGeometry
from cellfea.geom.meshing import build_cell_mesh
from cellfea.materials.material import Material
from cellfea.post.branches import lowest_open_well, lowest_state
from cellfea.post.homogenise import cell_mu, energy_slope_fd
from cellfea.post.limits import elastic_limit_check
from cellfea.solver.newton import factor_pd
from cellfea.solver.path import PathPoint, sweep
from cellfea.solver.polish import Polished, PolishStatus
from cellfea.solver.records import PathRecord
from cellfea.solver.solve import CellProblem, SolverOptions, solve_cell
from cellfea.solver.states import PathStates, contact_fields

pytestmark = pytest.mark.gmsh

_COARSE = {"h_hinge": 1.0, "h_max": 0.1, "h_corner": 0.1}


@pytest.fixture(scope="module")
def coarse_mesh():
    return build_cell_mesh(CellGeometry.default(), **_COARSE)


def test_every_ligament_side_is_paired_with_both_faces_of_its_slit(coarse_mesh):
    g = CellGeometry.default()
    n_hinges = len(g.pattern().hinges)
    names = [c.name for c in coarse_mesh.contact]
    for i in range(n_hinges):
        mine = [n for n in names if n.startswith(f"hinge{i}_")]
        assert any("_a_" in n for n in mine)
        assert any("_b_" in n for n in mine)
    # ligament sides in no pair before: the option restores the slit pairs alone
    old = build_cell_mesh(g, ligament_contact=False, **_COARSE)
    assert [c.name for c in old.contact] == [n for n in names if n.startswith("slit")]
    np.testing.assert_array_equal(old.p, coarse_mesh.p)


def test_no_node_is_a_slave_of_a_face_it_belongs_to(coarse_mesh):
    from skfem import MeshTri

    sk = MeshTri(coarse_mesh.p, coarse_mesh.t)
    shared_before = 0
    for pair in coarse_mesh.contact:
        if pair.shift_b == (0, 0):
            shared_before += np.intersect1d(pair.facets_a, pair.facets_b).size
    assert shared_before > 0  # the ligament corners: vertices of both faces
    for surf in prepare_contact(coarse_mesh, sk, order=2):
        for side in surf.sides:
            if not np.any(side.shift):
                assert np.intersect1d(side.slaves, side.segments).size == 0


_FAST = {"h_hinge": 1.0, "h_max": 0.2, "h_corner": 0.3}


def _point(prob: CellProblem, q, eps: float) -> PathPoint:
    ev = prob.evaluate(q, eps)
    return PathPoint(q=q, eps=eps, ev=ev, lu=factor_pd(ev, prob.factor).lu)


def _segment(prob: CellProblem, start: PathPoint, eps1: float, d: float):
    """The path from ``start`` to ``eps1`` in increments ``d``: (records, states)."""
    rec, states = PathRecord(), PathStates()
    sweep(prob, start, eps1, 0, rec, StepSizes(d, d, 1e-6, 6e-4), on_point=states)
    return rec, states



@pytest.fixture(scope="module")
def barrier_segment():
    """The closed branch from eps 0.22 across the barrier, three ways.

    With the ligament pairs (the default, to 0.26), without them (the slit pairs alone,
    from the same state at 0.22, to 0.24) and with the ligament pairs but no polishing step
    (to 0.24).
    """
    g = CellGeometry.default()
    mesh = build_cell_mesh(g, **_FAST)
    old = build_cell_mesh(g, ligament_contact=False, **_FAST)
    mat = Material.latex()
    prob = CellProblem(mesh, mat, SolverOptions())
    # the approach: no contact below 0.2275, one branch; large steps, energy jumps allowed
    rough = CellProblem(mesh, mat, SolverOptions(jump_rtol=0.1))
    rest = _point(rough, np.zeros(rough.n_dofs), 0.0)
    at22 = sweep(rough, rest, 0.22, 0, PathRecord(), StepSizes(0.055, 0.055, 1e-6, 6e-4))
    new = _segment(prob, _point(prob, at22.q, 0.22), 0.26, 0.01)
    p_old = CellProblem(old, mat, SolverOptions())
    slits = _segment(p_old, _point(p_old, at22.q, 0.22), 0.24, 0.01)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cellfea.solver.path, "polish",
                   lambda problem, res, eps: Polished(res, PolishStatus.NOT_CONVERGED, 0, 0, False))
        raw = _segment(prob, _point(prob, at22.q, 0.22), 0.23, 0.01)
    return g, prob, new, slits, raw


@pytest.mark.timeout(300)
def test_ligament_sides_keep_the_penetration_below_two_percent_at_the_barrier(barrier_segment):
    g, prob, (rec, states), (_, st_old), _ = barrier_segment
    assert np.allclose(states.eps, [0.23, 0.24, 0.25, 0.26])
    # measured 0.03 % to 0.15 % of the kerf (bound: 2 %)
    assert max(s.penetration for s in rec.steps) < 0.02 * g.kerf
    # without the ligament pairs the sides press into the pocket end: 38 % and 46 % of
    # the kerf measured (with the ligament pairs' search, on the same nodes)
    pen_old = [prob.evaluate(q, e).penetration for q, e in zip(st_old.q, st_old.eps, strict=True)]
    assert min(pen_old) > 0.1 * g.kerf


@pytest.mark.timeout(300)
def test_recorded_stress_at_the_barrier_is_the_derivative_of_the_energy(barrier_segment):
    _, prob, (rec, states), _, (raw, _) = barrier_segment
    # every state of the path across the barrier (ligament contact active from 0.2275)
    for step, q, eps in zip(rec.steps, states.q, states.eps, strict=True):
        assert step.polish == PolishStatus.POLISHED, (eps, step.residual)
        fd = energy_slope_fd(prob, q, eps)
        # measured 4e-8 polished
        assert np.trace(step.P) == pytest.approx(fd, rel=1e-6), eps
    # the Newton state's stress alone misses by 2.7e-4 at eps 0.23
    fd = energy_slope_fd(prob, states.q[0], states.eps[0])
    assert abs(np.trace(raw.steps[0].P) / fd - 1) > 1e-5


@pytest.mark.timeout(300)
def test_the_lowest_state_past_the_barrier_is_the_open_one(barrier_segment):
    g, prob, (_, states), _, _ = barrier_segment
    q, eps = states.q[-1], states.eps[-1]  # eps 0.26: closed branch past the crossing
    assert eps == pytest.approx(0.26)
    # without a probe the sweep's own state is all there is
    alone = lowest_state(prob, q, eps, None, amplitudes=())
    assert not alone.metastable
    assert alone.W_lowest == alone.W_sweep
    lw = lowest_state(prob, q, eps, g, amplitudes=())
    assert lw.source == "independent"
    assert lw.metastable
    assert lw.W_lowest == lw.W_independent
    # the open branch, far below the closed one (measured 9.28 Pa against 20.12 Pa)
    assert lw.W_lowest < 0.7 * lw.W_sweep
    # the state handed back is that equilibrium
    assert prob.energy(lw.q, eps)[0] / prob.cell_area == pytest.approx(lw.W_lowest, rel=1e-12)


@pytest.fixture(scope="module")
def solved(coarse_mesh):
    mat = Material.latex()
    states = PathStates()
    curve = solve_cell(
        coarse_mesh, mat, 0.35, backward=True, eps_min_backward=0.15, on_point=states
    )
    return coarse_mesh, mat, curve, states, CellProblem(coarse_mesh, mat, SolverOptions())


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the module's solve: 2-7 min on 2 shared cores
def test_penetration_stays_below_two_percent_of_the_kerf(solved):
    _, _, curve, _, _ = solved
    kerf = CellGeometry.default().kerf
    # measured 0.35 % with the ligament pairs (the sides reached 80 % without them)
    assert np.max(curve.penetration) < 0.02 * kerf


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the module's solve: 2-7 min on 2 shared cores
def test_recorded_stress_is_the_derivative_of_the_energy(solved):
    _, _, curve, states, prob = solved
    h = 1e-4
    for i in range(1, curve.n, 6):
        if curve.branch_switch[i]:
            continue
        fd = energy_slope_fd(prob, states.q[i], states.eps[i], h)  # Richardson: O(h^4)
        assert np.trace(curve.P[i]) == pytest.approx(fd, rel=1e-6)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the module's solve: 2-7 min on 2 shared cores
def test_mu_closed_is_isotropic_and_both_states_are_stable(solved):
    _, _, curve, states, prob = solved
    res = cell_mu(prob, curve, states)
    # the closed cell: G1 and G2 within 2 % (1.1 % measured; the mesh breaks the symmetry)
    assert res.closed.anisotropy < 0.02
    assert res.closed.n_neg == 0
    assert res.open is not None
    assert res.open.n_neg == 0
    # a mechanism cell: far below the sheet's own 8/3 mu_L (1.2 % of mu_L measured)
    assert 0 < res.mu_closed < 0.05 * prob.material.mu


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the module's solve: 2-7 min on 2 shared cores
def test_lowest_open_well_agrees_with_an_independent_minimisation(solved):
    _, _, curve, states, prob = solved
    lw = lowest_open_well(prob, curve, states, CellGeometry.default())
    assert lw.W_independent is not None
    assert lw.W_lowest <= lw.W_sweep
    assert lw.W_lowest == pytest.approx(lw.W_independent, rel=5e-4)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the module's solve: 2-7 min on 2 shared cores
def test_latex_stays_within_its_elastic_limit_acetal_does_not(solved):
    mesh, _, curve, states, prob = solved
    rep = elastic_limit_check(prob, states, curve.branch)
    assert not rep.exceeded
    assert rep.region.startswith("hinge")
    rep_ac = elastic_limit_check(CellProblem(mesh, Material.acetal(), SolverOptions()), states)
    assert rep_ac.exceeded


@pytest.mark.timeout(300)
def test_contact_gap_and_pressure_of_the_states(barrier_segment):
    _, prob, (rec, states), _, _ = barrier_segment
    on_face = np.zeros(prob.X.shape[1], dtype=bool)
    on_face[prob.search.slaves] = True
    for step, q, eps in zip(rec.steps, states.q, states.eps, strict=True):
        gap, p = contact_fields(prob, q, eps)
        # a gap on every contact-face node, none elsewhere; no pull, nothing where open
        assert np.all(np.isfinite(gap[on_face]))
        assert np.all(np.isnan(gap[~on_face]))
        assert np.all(p >= 0.0)
        assert np.all(p[gap > 0.0] == 0.0)
        # the deepest penetration is the one the path records
        assert -np.nanmin(gap) == pytest.approx(step.penetration, rel=1e-9)
        # the penalty's pressure kappa (-g) at the touching nodes (below the taper; one node,
        # the h1 ligament's corner, on this mesh: 12 kPa at eps 0.23, 55 kPa at 0.26)
        touch = (gap < 0.0) & (-gap < 0.5 * prob.gap_max) & (p > 0.0)
        assert touch.any()
        np.testing.assert_allclose(p[touch], prob.kappa * -gap[touch], rtol=1e-9)  # 2e-15
