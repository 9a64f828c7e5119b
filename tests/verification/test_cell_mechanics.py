"""Physics checks of the cell mechanics solver (materials.material/periodic/contact/solve)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq
from testmeshes import RHOMBUS, block_cell

from cellfea.materials.material import Material
from cellfea.solver.newton import relax
from cellfea.solver.solve import CellProblem, SolverOptions, solve_cell


def _analytic_W(e: float, mat: Material) -> float:
    """Plane-stress neo-Hookean energy of F = (1 + e) I, out-of-plane stretch by bisection."""
    mu, lam = mat.mu, mat.lam
    J2 = (1 + e) ** 2
    s = brentq(lambda s: mu * (s**2 - 1) + lam * np.log(J2 * s), 1e-3, 10.0, xtol=1e-15, rtol=1e-15)
    L = np.log(J2 * s)
    return 0.5 * mu * (2 * (1 + e) ** 2 + s**2 - 3) - mu * L + 0.5 * lam * L**2


@pytest.mark.parametrize("mat", [Material.latex(), Material.acetal()], ids=["latex", "acetal"])
@pytest.mark.parametrize("lattice", [np.eye(2), RHOMBUS], ids=["square", "rhombus"])
def test_homogeneous_cell_reproduces_analytic_energy(mat, lattice):
    curve = solve_cell(block_cell(3, size=0.027, lattice=lattice), mat, 0.3)
    W_ref = np.array([_analytic_W(e, mat) for e in curve.eps_vol])
    rel = np.abs(curve.W[1:] - W_ref[1:]) / W_ref[1:]
    # quadrature of a uniform field is exact: only round-off and the S33 solve remain
    assert np.max(rel) < 1e-8, f"max relative error {np.max(rel):.2e}"
    # P = P(F) everywhere: tr P = dW/de of the analytic energy (central differences)
    h = 1e-6
    dW = np.array(
        [(_analytic_W(e + h, mat) - _analytic_W(e - h, mat)) / (2 * h) for e in curve.eps_vol[1:]]
    )
    assert np.allclose(np.trace(curve.P[1:], axis1=1, axis2=2), dW, rtol=1e-6)


def test_hill_mandel_along_the_path():
    mesh = block_cell(6, size=0.027, lattice=RHOMBUS, hole_radius=0.3)
    mat = Material.latex()
    curve = solve_cell(mesh, mat, 0.25)
    trP = np.trace(curve.P, axis1=1, axis2=2)
    # (1) integrating tr P along the path gives W. The trapezoid's error on the first step
    #     of W = c e^2 + d e^3 is d de / (2 c) relative: 2.6e-3 observed for de = 0.00625
    W_int = np.concatenate([[0.0], np.cumsum(0.5 * (trP[1:] + trP[:-1]) * np.diff(curve.eps_vol))])
    rel = np.max(np.abs(W_int[1:] - curve.W[1:]) / curve.W[1:])
    assert rel < 5e-3, f"trapezoid of tr P vs W: {rel:.2e}"
    # (2) pointwise: dW/deps by re-solving at eps +- h equals tr P
    prob = CellProblem(mesh, mat, SolverOptions())
    q = np.zeros(prob.n_dofs)
    for e in (0.05, 0.15, 0.25):
        q, ev = relax(prob, q, e)
        h = 1e-5
        _, evp = relax(prob, q, e + h)
        _, evm = relax(prob, q, e - h)
        dW = (evp.Pi - evm.Pi) / (2 * h * prob.cell_area)
        tr = np.trace(ev.dPi_dFbar) / prob.cell_area
        assert abs(dW - tr) < 1e-6 * abs(tr), (e, dW, tr)


def test_fluctuation_is_periodic_on_paired_nodes():
    mesh = block_cell(6, lattice=RHOMBUS, hole_radius=0.3)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    q, _ = relax(prob, np.zeros(prob.n_dofs), 0.2)
    w = prob.fluctuation(q)
    assert np.max(np.abs(w)) > 1e-3, "the hole should make the fluctuation nonzero"
    # pairs found geometrically from the dof locations, independently of the constraint
    X = prob.X
    A = mesh.lattice
    n_checked = 0
    for k in range(X.shape[1]):
        for n1, n2 in ((1, 0), (0, 1), (1, 1), (1, -1)):
            target = X[:, k] + n1 * A[:, 0] + n2 * A[:, 1]
            j = np.nonzero(np.linalg.norm(X - target[:, None], axis=0) < 1e-9)[0]
            for jj in j:
                assert np.array_equal(w[:, k], w[:, jj]), (k, jj)
                n_checked += 1
    assert n_checked >= 2 * 6 * 2, n_checked


def test_translating_the_origin_changes_nothing():
    mat = Material.acetal()
    kw = {"n": 6, "size": 0.027, "lattice": RHOMBUS, "hole_radius": 0.3}
    c0 = solve_cell(block_cell(**kw), mat, 0.1)
    c1 = solve_cell(block_cell(**kw, origin=(0.0131, -0.047)), mat, 0.1)
    assert np.array_equal(c0.eps_vol, c1.eps_vol)
    assert np.allclose(c1.W, c0.W, rtol=1e-9, atol=0), np.max(np.abs(c1.W / c0.W - 1)[1:])
    assert np.allclose(c1.P, c0.P, rtol=1e-8, atol=1e-10 * mat.E)


def test_small_strain_limit_is_linear_plane_stress_elasticity():
    mat = Material.acetal()
    e = 1e-5
    # homogeneous cell: W = E e^2 / (1 - nu) for the equi-biaxial strain e I
    c = solve_cell(block_cell(2), mat, e)
    W_lin = mat.E * e**2 / (1 - mat.nu)
    assert abs(c.W[-1] / W_lin - 1) < 1e-4, c.W[-1] / W_lin  # O(e) nonlinearity
    # holed cell: the linear FE problem with the tangent at F = I
    mesh = block_cell(6, lattice=RHOMBUS, hole_radius=0.3)
    prob = CellProblem(mesh, mat, SolverOptions())
    ev = prob.evaluate(np.zeros(prob.n_dofs), 0.0)
    from scipy.sparse.linalg import spsolve

    A = mat.tangent(np.eye(2)[:, :, None, None] * np.ones((1, 1, *prob.dx.shape)))
    K_ee = float(np.sum(np.einsum("iikk...->...", A) * prob.dx))
    W_fe_lin = 0.5 * e**2 * (K_ee - ev.r_eps @ spsolve(ev.K, ev.r_eps)) / prob.cell_area
    _, evn = relax(prob, np.zeros(prob.n_dofs), e)
    W_nl = evn.Pi / prob.cell_area
    assert abs(W_nl / W_fe_lin - 1) < 1e-3, W_nl / W_fe_lin
    # and the hole softens the cell relative to the solid sheet
    assert W_fe_lin < 0.8 * W_lin


def test_cell_energy_is_frame_invariant():
    # psi(QF) = psi(F) at every quadrature point of a deformed holed cell
    mesh = block_cell(4, hole_radius=0.3)
    prob = CellProblem(mesh, Material.latex(), SolverOptions())
    q, _ = relax(prob, np.zeros(prob.n_dofs), 0.15)
    w_e = prob.fluctuation(q)[:, prob.edofs]
    F = 1.15 * np.eye(2)[:, :, None, None] + np.einsum("iae,aJeq->iJeq", w_e, prob.G)
    rng = np.random.default_rng(0)
    for th in rng.uniform(0, 2 * np.pi, 3):
        Q = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        QF = np.einsum("ij,jk...->ik...", Q, F)
        assert np.allclose(prob.material.psi(QF), prob.material.psi(F), rtol=1e-11, atol=1e-9)


@pytest.mark.slow
@pytest.mark.gmsh
@pytest.mark.parametrize("preset", ["latex", "acetal-elastic"])
def test_default_cell_is_bistable(preset):
    # the default design (b = 0.06 L, c = 0.01 L): the closed branch folds (snaps open)
    # near eps = 0.29, the branch swept back from the end state has a strict minimum, and
    # the lower envelope of the two branches, what the fitter sees, has a barrier (the
    # branch crossing) and an open well. Observed on this coarse mesh (h_hinge = 1.0,
    # h_max = 0.12, P2), latex: crossing 0.232, open well 0.267 at 9.0 Pa, 5.4 Pa deep;
    # acetal the same strains and 1540 x the energies. The bounds are the kinematic
    # eps_s = 0.25 pushed open by the bent ligaments (0.26 - 0.29 on every mesh) and a
    # barrier of at least a fifth of the open energy (0.60 observed: a mesh cannot move it
    # by 3x; the ladder in benchmarks/cell.md moves it by a few per cent).
    pytest.importorskip("gmsh")
    from cellfea.geom.geometry import CellGeometry
    from cellfea.geom.meshing import build_cell_mesh
    from fitting.features import curve_features

    mesh = build_cell_mesh(CellGeometry.default(), h_hinge=1.0, h_max=0.12)
    curve = solve_cell(
        mesh, Material.preset(preset), 0.34, backward=True, eps_min_backward=0.15
    )
    fwd = (curve.branch == 0) & curve.branch_switch
    assert np.any(fwd), "no fold on the forward branch"
    i = np.nonzero(fwd)[0][0]
    assert 0.26 < curve.eps_vol[i - 1] < 0.32, curve.eps_vol[i - 1]
    f = curve_features(curve)
    assert f.bistable, f.reason
    assert 0.2 < f.eps_b < f.eps_s, (f.eps_b, f.eps_s)
    assert 0.25 < f.eps_s < 0.30, f.eps_s
    assert f.barrier > 0.2 * f.W_s, (f.barrier, f.W_s)
    # penetration of slit faces stays a small fraction of the kerf along the whole path
    kerf = CellGeometry.default().kerf
    assert np.max(curve.penetration) < 0.05 * kerf, np.max(curve.penetration) / kerf


@pytest.mark.slow
@pytest.mark.gmsh
def test_backward_sweep_follows_the_open_branch_to_eps_zero():
    # coarsest cell mesh (P1, h_max 0.2 L: tens of seconds): the backward sweep runs from
    # 0.35 to 0. The open branch of the default cell, swept back with contact on, snaps in
    # small steps where the notch faces meet (observed at eps 0.184 and 0.174 on this mesh)
    # and snaps back onto the closed branch near eps = 0.1 (observed 0.0967)
    pytest.importorskip("gmsh")
    from cellfea.geom.geometry import CellGeometry
    from cellfea.geom.meshing import build_cell_mesh

    mesh = build_cell_mesh(CellGeometry.default(), h_hinge=1.0, h_max=0.2)
    curve = solve_cell(
        mesh,
        Material.latex(),
        0.35,
        options=SolverOptions(order=1),
        backward=True,
        stop_past_crossing=False,  # the whole open branch, not only down to the crossing
    )
    b1 = np.nonzero(curve.branch == 1)[0]
    assert curve.eps_vol[b1][-1] == pytest.approx(0.0, abs=1e-12)
    back = b1[curve.branch_switch[b1]]
    assert 1 <= back.size <= 4, f"switches on the backward sweep at {curve.eps_vol[back]}"
    assert 0.06 < curve.eps_vol[back[-1]] < 0.15, curve.eps_vol[back[-1]]
    # after the last snap the sweep is on the closed branch: the same curve whichever way
    # it is swept. The two sweeps' strains differ: a cubic spline through the forward
    # points (spacing h <= 0.009, W ~ k eps^2) interpolates to well below 1e-3 of W for
    # eps >= 0.02
    from scipy.interpolate import CubicSpline

    e0, W0 = curve.branch_curve(0)
    fwd = curve.branch == 0
    first_switch = np.nonzero(curve.branch_switch & fwd)[0]
    closed = slice(0, first_switch[0]) if first_switch.size else slice(None)
    e0, W0 = curve.eps_vol[fwd][closed], curve.W[fwd][closed]
    after = b1[b1 > back[-1]]
    e_low, W_low = curve.eps_vol[after], curve.W[after]
    m = e_low >= 0.02
    W_fwd = CubicSpline(e0, W0)(e_low[m])
    rel = np.max(np.abs(W_low[m] - W_fwd) / W_fwd)
    assert rel < 1e-3, f"closed branch forward vs backward: {rel:.2e}"
