"""The default cell's hand-over checks (issue 16): ligament contact, stress, mu, lowest well.

The fast tests build the coarse mesh only; the slow ones solve the default cell (latex,
P2) on a coarse corner-refined mesh (h_hinge 1.0 c, h_corner 0.1 c: about 2400
elements, 2-5 min on 2 shared cores) once per module.
"""

from __future__ import annotations

import numpy as np
import pytest

from cellfea.branches import lowest_open_well
from cellfea.contact import prepare_contact
from cellfea.geometry import CellGeometry, build_cell_mesh
from cellfea.homogenise import cell_mu, relaxed_energy
from cellfea.limits import elastic_limit_check
from cellfea.material import Material
from cellfea.solve import CellProblem, SolverOptions, solve_cell
from cellfea.states import PathStates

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
        D = []
        for hh in (h, 2 * h):
            Wp, _ = relaxed_energy(prob, states.q[i], states.eps[i] + hh, np.zeros((2, 2)))
            Wm, _ = relaxed_energy(prob, states.q[i], states.eps[i] - hh, np.zeros((2, 2)))
            D.append((Wp - Wm) / (2 * hh))
        fd = (4 * D[0] - D[1]) / 3  # Richardson: truncation O(h^4)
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
