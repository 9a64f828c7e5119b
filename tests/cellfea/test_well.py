"""The open well found exactly (cellfea.post.well): independent of how the sweep sampled it.

The default cell on a coarse P2 mesh (h_max 0.2 L, h_corner 0.3 c: about 1300 elements),
latex, forward to 0.3 and back to 0.2: the backward sweep brackets the open well near
0.2686. Two paths sample it differently: the default increments with BLAS threads at
their default, and increments of at most 0.0037 under ``threadpool_limits(1)``. About
20 s on 2 shared cores.
"""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from cellfea.geom.geometry import CellGeometry
from cellfea.geom.meshing import build_cell_mesh
from cellfea.materials.material import Material
from cellfea.post.homogenise import cell_mu
from cellfea.post.well import find_open_well
from cellfea.solver.solve import CellProblem, SolverOptions, solve_cell
from cellfea.solver.states import PathStates

pytestmark = pytest.mark.gmsh

_FAST = {"h_hinge": 1.0, "h_max": 0.2, "h_corner": 0.3}


def _run(mesh, options: SolverOptions):
    mat = Material.latex()
    states = PathStates()
    curve = solve_cell(mesh, mat, 0.3, options=options, backward=True, eps_min_backward=0.2,
                       on_point=states)
    prob = CellProblem(mesh, mat, SolverOptions())
    return curve, states, prob


@pytest.fixture(scope="module")
def two_paths():
    mesh = build_cell_mesh(CellGeometry.default(), **_FAST)
    a = _run(mesh, SolverOptions())
    with threadpool_limits(1):
        b = _run(mesh, SolverOptions(d_eps_max=0.0037))
    return a, b


@pytest.mark.timeout(600)
def test_the_open_well_does_not_depend_on_the_sampling(two_paths):
    (ca, sa, pa), (cb, sb, pb) = two_paths
    back_a = ca.eps_vol[ca.branch == 1]
    back_b = cb.eps_vol[cb.branch == 1]
    # the two sweeps sample the branch at different strains
    assert np.min(np.abs(back_a[:, None] - back_b[None, :])) > 1e-4
    mu_a, mu_b = cell_mu(pa, ca, sa), cell_mu(pb, cb, sb)
    wa, wb = mu_a.well, mu_b.well
    assert wa is not None
    assert wb is not None
    # round-off of the tight relaxation (|r| <= 1e-10 f_ref, polished): measured
    # 9e-12 in eps_s, 2e-13 relative in W_s, 9e-11 relative in mu_open
    assert abs(wa.eps_s - wb.eps_s) < 1e-9, (wa.eps_s, wb.eps_s)
    assert wa.W_s == pytest.approx(wb.W_s, rel=1e-9)
    assert mu_a.mu_open == pytest.approx(mu_b.mu_open, rel=1e-9)
    # the lowest samples differ, and mu there far more than at the well
    assert abs(wa.sample_eps - wb.sample_eps) > 1e-4


@pytest.mark.timeout(600)
def test_the_open_well_is_a_stable_root_of_the_stress(two_paths):
    (curve, states, prob), _ = two_paths
    w = find_open_well(prob, curve, states)
    assert w is not None
    assert w.stable
    assert w.lowest_eigenvalue > 0
    lo, hi = w.bracket
    assert lo < w.eps_s < hi
    # tr P at the root: round-off of the stress (measured 2e-10 Pa against W'' 6.5e3 Pa)
    assert abs(w.trP) < 1e-8 * w.stiffness
    # at or below every sample of the open branch (a minimum between two of them)
    assert w.W_s <= np.min(curve.W[curve.branch == 1]) + 1e-12
    # the stress there, evaluated afresh
    ev = prob.evaluate(w.q, w.eps_s)
    assert np.trace(ev.dPi_dFbar) / prob.cell_area == pytest.approx(w.trP, abs=1e-9)


def test_a_curve_without_a_backward_sweep_has_no_open_well():
    from testmeshes import RHOMBUS, block_cell

    mesh = block_cell(2, 0.01, lattice=RHOMBUS)
    states = PathStates()
    curve = solve_cell(mesh, Material.latex(), 0.02, on_point=states)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    assert find_open_well(prob, curve, states) is None
    with pytest.raises(ValueError, match="one state per curve point"):
        find_open_well(prob, curve, PathStates())


@pytest.mark.timeout(600)
def test_the_lowest_branch_probe_runs_at_the_open_well(two_paths):
    from cellfea.post.branches import lowest_open_well

    (curve, states, prob), _ = two_paths
    w = find_open_well(prob, curve, states)
    lw = lowest_open_well(prob, curve, states, CellGeometry.default(), n_modes=0, well=w)
    assert lw.eps == w.eps_s
    assert lw.W_sweep == pytest.approx(w.W_s, rel=1e-12)
    # the independent minimisation from the rigid-unit open state finds the same well
    # (the slow default-cell test: within 5e-4)
    assert lw.W_independent is not None
    assert lw.W_independent == pytest.approx(w.W_s, rel=5e-4)
    assert not lw.metastable


@pytest.mark.timeout(600)
def test_the_hand_over_carries_the_well_and_the_features_read_it(two_paths):
    from cellfea.handover import cell_handover
    from fitting.features import curve_features

    (curve, states, prob), _ = two_paths
    w = find_open_well(prob, curve, states)
    out = cell_handover(prob.mesh, prob.material, curve, states)
    rec = out.curve.homogenised
    assert rec["open_well"]["eps_s"] == w.eps_s
    assert rec["open_well"]["stable"] is True
    opened = rec["tangent"]["open"]
    assert opened["eps"] == w.eps_s
    assert opened["mu"] == pytest.approx(rec["mu_open"], rel=1e-12)
    assert abs(opened["trP"]) < 1e-8 * opened["volumetric"]
    # the anisotropic cell: a shear stress at the well, couplings, a softer shear-free W''
    assert opened["volumetric_shear_free"] < 0.5 * opened["volumetric"]
    f = curve_features(out.curve)
    assert f.open_well_exact
    assert (f.eps_s, f.W_s) == (w.eps_s, w.W_s)
    assert f.barrier == pytest.approx(f.W_b - w.W_s, rel=1e-12)
    # the sampled curve alone: the interpolated well, close to it
    g = curve_features(curve)
    assert not g.open_well_exact
    assert g.eps_s == pytest.approx(w.eps_s, abs=2e-3)
