"""Homogenised deviatoric stiffness (cellfea.post.homogenise): closed forms and differences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from testmeshes import RHOMBUS, block_cell, layer_cell, slit_cell

from cellfea.fe.affine import affine_derivatives
from cellfea.materials.material import Material, out_of_plane_stretch
from cellfea.post.homogenise import (
    MU_PER_G,
    SHEAR_DIRECTIONS,
    TANGENT_DIRECTIONS,
    cell_mu,
    deviatoric_stiffness,
    homogenised_tangent,
    relaxed_energy,
)
from cellfea.solver.newton import relax
from cellfea.solver.solve import CellProblem, SolverOptions, solve_cell
from cellfea.solver.states import PathStates


def _neo_hookean_G(m: Material, eps: float) -> float:
    """``d2 psi / d gamma2`` at ``F = (1 + eps) I`` along a symmetric traceless ``S``.

    ``S : A : S`` with the plane-stress tangent: ``mu S:S + (mu - lam L) S:S / f^2``
    (the ``lam*`` term vanishes, ``tr S = 0``), ``S:S = 2``, ``L = ln(f^2 s)``.
    """
    f = 1.0 + eps
    s = float(out_of_plane_stretch(np.array(f * f), m.mu, m.lam))
    return 2.0 * (m.mu + (m.mu - m.lam * np.log(f * f * s)) / f**2)


@pytest.mark.parametrize("eps", [0.0, 0.1, 0.25])
def test_slit_free_cell_gives_the_neo_hookean_shear_modulus(eps):
    m = Material.latex()
    prob = CellProblem(block_cell(3, 0.01, lattice=RHOMBUS), m, SolverOptions())
    q, _ = relax(prob, np.zeros(prob.n_dofs), eps)
    st = deviatoric_stiffness(prob, q, eps)
    G = _neo_hookean_G(m, eps)
    # homogeneous state: exact up to round-off
    assert st.G1 == pytest.approx(G, rel=1e-10)
    assert st.G2 == pytest.approx(G, rel=1e-10)
    assert st.mu == pytest.approx(MU_PER_G * G, rel=1e-10)
    assert st.n_neg == 0
    if eps == 0.0:
        # a linear sheet stores mu_L e_dev:e_dev = 2 mu_L gamma^2: mu = (2/3) 4 mu_L
        assert st.mu == pytest.approx(8.0 / 3.0 * m.mu, rel=1e-12)


def test_condensed_stiffness_matches_relaxed_energy_differences():
    # a hole: the fluctuation relaxes the shear (G below its affine bound)
    prob = CellProblem(
        block_cell(8, 0.01, lattice=RHOMBUS, hole_radius=0.3), Material.latex(), SolverOptions()
    )
    eps, h = 0.05, 1e-3
    q, _ = relax(prob, np.zeros(prob.n_dofs), eps)
    st = deviatoric_stiffness(prob, q, eps)
    W0, q0 = relaxed_energy(prob, q, eps, np.zeros((2, 2)))
    for S, G, G_aff in zip(
        SHEAR_DIRECTIONS, (st.G1, st.G2), (st.G1_affine, st.G2_affine), strict=True
    ):
        Wp, _ = relaxed_energy(prob, q0, eps, h * S)
        Wm, _ = relaxed_energy(prob, q0, eps, -h * S)
        # central difference: truncation O(h^2 W''''/G) ~ 1e-6, measured 1e-7
        assert (Wp + Wm - 2.0 * W0) / h**2 == pytest.approx(G, rel=1e-5)
        assert G < 0.8 * G_aff


def test_shear_derivatives_with_contact_match_differences():
    # two layers pressed together across the periodic seam: the contact carries load; a
    # pre-shear H0 moves the slave nodes off the master segments' joints, where the
    # node-to-segment tangent is one-sided
    base = CellProblem(layer_cell(4, 0.01, n_cut=1), Material.latex(), SolverOptions())
    H0 = np.array([[0.0, 0.2], [0.0, 0.0]])
    prob = base.with_offset(H0)
    eps = -0.3  # compresses the 25 % gap shut
    q, ev = relax(prob, np.zeros(prob.n_dofs), eps)
    assert ev.n_contacts > 0
    h = 1e-6
    for S in SHEAR_DIRECTIONS:
        d1, d2, r_S = affine_derivatives(prob, q, eps, S)
        evp = base.with_offset(H0 + h * S).evaluate(q, eps)
        evm = base.with_offset(H0 - h * S).evaluate(q, eps)
        # central differences: O(h^2) truncation, round-off ~1e-16 |r| / h
        fd = (evp.r - evm.r) / (2 * h)
        assert np.linalg.norm(fd - r_S) < 1e-6 * np.linalg.norm(r_S)
        assert (evp.Pi - evm.Pi) / (2 * h) == pytest.approx(d1, rel=1e-6)
        assert (evp.Pi + evm.Pi - 2 * ev.Pi) / h**2 == pytest.approx(d2, rel=1e-3)


def test_cell_mu_of_a_monostable_cell_has_no_open_well():
    m = Material.latex()
    mesh = block_cell(3, 0.01, lattice=RHOMBUS)
    states = PathStates()
    curve = solve_cell(mesh, m, 0.05, backward=True, eps_min_backward=0.0, on_point=states)
    assert len(states) == curve.n
    res = cell_mu(CellProblem(mesh, m, SolverOptions()), curve, states)
    assert res.open is None
    assert res.mu_open is None
    assert res.mu_closed == pytest.approx(8.0 / 3.0 * m.mu, rel=1e-12)
    # an explicit well strain re-solves there
    res2 = cell_mu(CellProblem(mesh, m, SolverOptions()), curve, states, eps_s=0.03)
    assert res2.mu_open == pytest.approx(MU_PER_G * _neo_hookean_G(m, 0.03), rel=1e-9)
    assert set(res2.to_dict()) >= {"mu_closed", "mu_open"}


def test_bad_input():
    prob = CellProblem(block_cell(2, 0.01), Material.latex(), SolverOptions())
    with pytest.raises(ValueError, match="q must have shape"):
        deviatoric_stiffness(prob, np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="no offset"):
        deviatoric_stiffness(prob.with_offset(0.1 * np.eye(2)), np.zeros(prob.n_dofs), 0.0)
    with pytest.raises(ValueError, match="H must be a finite 2 x 2"):
        prob.with_offset(np.zeros(3))


def test_curve_carries_mu_and_old_files_load(tmp_path):
    import json

    m = Material.latex()
    mesh = block_cell(2, 0.01, lattice=RHOMBUS)
    states = PathStates()
    curve = solve_cell(mesh, m, 0.02, on_point=states)
    mu = cell_mu(CellProblem(mesh, m, SolverOptions()), curve, states)
    c2 = replace(curve, homogenised=mu.to_dict())
    c2.save(tmp_path / "c")
    back = type(curve).load(tmp_path / "c")
    assert back == c2
    assert back.homogenised["mu_closed"] == pytest.approx(8.0 / 3.0 * m.mu, rel=1e-12)
    # a file written before the field existed loads with an empty record
    js = tmp_path / "c.json"
    meta = json.loads(js.read_text())
    del meta["homogenised"]
    js.write_text(json.dumps(meta))
    assert type(curve).load(tmp_path / "c").homogenised == {}


def test_cell_handover_fills_the_curve_record(tmp_path):
    from cellfea.handover import cell_handover

    m = Material.latex()
    mesh = block_cell(2, 0.01, lattice=RHOMBUS)
    states = PathStates()
    curve = solve_cell(mesh, m, 0.04, backward=True, eps_min_backward=0.0, on_point=states)
    out = cell_handover(mesh, m, curve, states, eps_s=0.02)
    rec = out.curve.homogenised
    assert rec["mu_closed"] == pytest.approx(8.0 / 3.0 * m.mu, rel=1e-12)
    assert rec["mu_open"] == pytest.approx(MU_PER_G * _neo_hookean_G(m, 0.02), rel=1e-9)
    assert rec["elastic_limit"]["limit"] == 3.0
    assert rec["elastic_limit"]["exceeded"] is False
    # the full tangent at both states; the open state taken at the given strain, no well
    assert rec["open_well"] is None
    closed, opened = rec["tangent"]["closed"], rec["tangent"]["open"]
    assert closed["eps"] == 0.0
    assert opened["eps"] == 0.02
    assert closed["mu"] == pytest.approx(rec["mu_closed"], rel=1e-12)
    assert opened["mu"] == pytest.approx(rec["mu_open"], rel=1e-12)
    c = m.E / (1 - m.nu**2)
    assert closed["voigt"][0][1] == pytest.approx(m.nu * c, rel=1e-10)
    out.curve.save(tmp_path / "c")
    assert type(curve).load(tmp_path / "c").homogenised["mu_closed"] == rec["mu_closed"]


def test_tangent_of_a_homogeneous_sheet_is_plane_stress_linear_elasticity():
    # a slit-free cell at rest: the sheet's own small-strain tangent, in Voigt form
    # (e11, e22, 2 e12): E / (1 - nu^2) [[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]]
    m = Material.latex()
    prob = CellProblem(block_cell(3, 0.01, lattice=RHOMBUS), m, SolverOptions())
    t = homogenised_tangent(prob, np.zeros(prob.n_dofs), 0.0)
    c = m.E / (1 - m.nu**2)
    C = c * np.array([[1, m.nu, 0], [m.nu, 1, 0], [0, 0, (1 - m.nu) / 2]])
    np.testing.assert_allclose(t.voigt, C, rtol=1e-10, atol=1e-10 * c)
    # isotropic: no couplings, the shears equal, the volumetric part E / (1 - nu) * 2
    assert t.volumetric == pytest.approx(2 * m.E / (1 - m.nu), rel=1e-10)
    assert t.volumetric_shear_free == pytest.approx(t.volumetric, rel=1e-10)
    assert t.mu == pytest.approx(8.0 / 3.0 * m.mu, rel=1e-10)
    assert t.stress == {"trP": 0.0, "P11_minus_P22": 0.0, "P12": 0.0}


def test_full_tangent_matches_relaxed_energy_differences():
    # a slit cell: anisotropic, volumetric and shear coupled; every entry of D against
    # second differences of the relaxed W along Fbar = (1 + eps) I + h (D_a +- D_b)
    prob = CellProblem(slit_cell(8, 0.01), Material.latex(), SolverOptions())
    eps, h = 0.05, 1e-3
    q, _ = relax(prob, np.zeros(prob.n_dofs), eps)
    t = homogenised_tangent(prob, q, eps)
    scale = np.max(np.abs(t.D))
    assert abs(t.D[0, 1]) > 1e-3 * scale  # a coupling to check
    W0, q0 = relaxed_energy(prob, q, eps, np.zeros((2, 2)))
    dirs = TANGENT_DIRECTIONS
    for a in range(3):
        for b in range(a, 3):
            w = {}
            for sa in (1, -1):
                for sb in (1, -1):
                    H = h * (sa * dirs[a] + sb * dirs[b])
                    w[sa, sb] = relaxed_energy(prob, q0, eps, H)[0]
            fd = (w[1, 1] - w[1, -1] - w[-1, 1] + w[-1, -1]) / (4 * h * h)
            if a == b:  # along 2 D_a: the second difference is over step 2h
                fd = (w[1, 1] + w[-1, -1] - 2 * W0) / (4 * h * h)
            # central differences: truncation O(h^2 W''''), measured 4e-6 of max |D|
            assert fd == pytest.approx(t.D[a, b], abs=1e-5 * scale), (a, b, fd, t.D[a, b])
    # the first derivatives are the stress: dW/dg_a = P : D_a
    P = t.P
    d1 = [np.sum(P * D) for D in dirs]
    assert d1[0] == pytest.approx(t.stress["trP"], rel=1e-12)
    assert d1[1] == pytest.approx(t.stress["P11_minus_P22"], rel=1e-12)
    assert d1[2] == pytest.approx(2 * t.stress["P12"], rel=1e-12)
    # the shear-free volumetric stiffness: the Schur complement, below the held one
    assert 0 < t.volumetric_shear_free < t.volumetric
