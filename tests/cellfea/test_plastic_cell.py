"""The J2 kernel in the cell solve: history along the path (see docs/plasticity.md)."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from testmeshes import block_cell

from cellfea.curve import EnergyCurve
from cellfea.fe.options import SolverOptions, StepSizes
from cellfea.fe.problem import CellProblem
from cellfea.materials.material import Material, material_from_spec
from cellfea.materials.plasticity import J2Material, PlasticHistory, j2_response
from cellfea.solver.newton import factor_pd, relax
from cellfea.solver.path import PathPoint, _attempt
from cellfea.solver.solve import solve_cell


def _start(problem: CellProblem) -> PathPoint:
    q = np.zeros(problem.n_dofs)
    ev = problem.evaluate(q, 0.0)
    return PathPoint(q, 0.0, ev, factor_pd(ev, problem.factor).lu, history=problem.history)


def test_homogeneous_cell_is_the_integration_point():
    # a slit-free periodic block under Fbar = (1 + eps) I deforms homogeneously (w = 0),
    # so every sample of W and P is the point's: W = psi + Phi(alpha) replayed along the
    # same strains (backward Euler from the committed history at each step)
    mat = J2Material.acetal()
    opts = SolverOptions(order=1, d_eps0=0.004, d_eps_max=0.004)
    c = solve_cell(block_cell(2), mat, 0.04, options=opts, backward=True, eps_min_backward=0.0)
    assert c.branch.max() == 1
    assert c.dissipated.shape == (c.n,)
    h = PlasticHistory.initial(())
    for k in range(c.n):
        r = j2_response((1.0 + c.eps_vol[k]) * np.eye(2), h, mat)
        h = r.history
        W = float(r.psi) + float(mat.hardening.plastic_work(h.alpha))
        # round-off: W is a sum over 8 elements of psi ~ 1e6 Pa
        assert abs(c.W[k] - W) <= 1e-10 * abs(W) + 1e-6, k
        assert np.allclose(c.P[k], r.P, rtol=1e-10, atol=1e-10 * mat.yield_stress), k
        assert np.isclose(c.stored[k], float(r.psi), rtol=1e-10, atol=1e-6)
    # it yielded (equibiaxial: q = E eps / (1 - nu) > 40.6 MPa from eps = 1.1 %) and the
    # unloaded state keeps the dissipation: W(0) on the way back is all dissipated + residual
    assert c.dissipated[c.branch == 0][-1] > 1e5
    assert np.all(np.diff(c.dissipated) >= -1e-9 * c.dissipated.max())
    assert np.allclose(c.W, c.stored + c.dissipated, rtol=1e-13)


def _hole_problem() -> CellProblem:
    return CellProblem(block_cell(4, hole_radius=0.3), J2Material.acetal(), SolverOptions(order=2))


def test_newton_converges_quadratically_in_a_plastic_cell(caplog):
    # the solver's Newton (energy line search) from the rest state to eps = 3 %: a plastic
    # zone round the hole (mean strain 1.7 yield strains); the consistent tangent makes
    # the last steps quadratic (full steps, alpha = 1)
    problem = CellProblem(
        block_cell(4, hole_radius=0.3), J2Material.acetal(),
        SolverOptions(order=2, rtol=1e-13, etol=1e-16),
    )  # fmt: skip
    with caplog.at_level(logging.DEBUG, logger="cellfea.solver.newton"):
        _q, ev = relax(problem, np.zeros(problem.n_dofs), 0.03)
    r = np.array(
        [float(m.split("|r|/f_ref=")[1].split()[0]) for m in caplog.messages if "|r|/f_ref=" in m]
    )
    logging.getLogger(__name__).info("plastic cell Newton residuals |r|/f_ref %s", r)
    assert np.any(ev.history.alpha > 1e-3)
    assert ev.dissipated > 0.0
    assert r[-1] < 1e-13, r
    # the rate p in r_k+1 ~ r_k^p on the last two steps that end above round-off
    # (1e-14 f_ref); found 2.2 and 1.9 (r: 3.5e-3, 1.7e-4, 2.1e-7, 6.7e-13, 3e-16)
    p = np.log(r[2:] / r[1:-1]) / np.log(r[1:-1] / r[:-2])
    last = np.nonzero(r[2:] > 1e-14)[0][-2:]
    assert last.size == 2, r
    assert np.all(p[last] > 1.7), (r, p)


def test_rejected_attempt_leaves_no_trace():
    # B tries a too-large increment first (discarded, as a cut-back would), then the
    # right one; A only the right one: same bits, same committed history
    sizes = StepSizes.for_span(SolverOptions(), 0.05)
    pa, pb = _hole_problem(), _hole_problem()
    sa, sb = _start(pa), _start(pb)
    big = _attempt(pb, sb, 0.08, 0.08, sizes)
    assert big.converged
    assert np.max(big.ev.history.alpha) > 0.05
    ra = _attempt(pa, sa, 0.02, 0.02, sizes)
    rb = _attempt(pb, sb, 0.02, 0.02, sizes)
    assert ra.converged
    assert rb.converged
    assert np.array_equal(ra.q, rb.q)
    assert ra.ev.Pi == rb.ev.Pi
    assert np.array_equal(ra.ev.history.alpha, rb.ev.history.alpha)
    assert np.array_equal(ra.ev.history.Cp_inv, rb.ev.history.Cp_inv)
    # nothing was committed by the attempts: the problem still holds the virgin history
    assert pb.history is sb.history
    assert not np.any(pb.history.alpha)


def test_sweeps_carry_history_and_work_balances():
    # forward, back to 0 and reload on the holed block: dissipation only grows, each
    # sweep continues from the last one's history, and the work increments are the
    # trapezoid of tr(P) deps (O(deps^3) per step, docs/plasticity.md)
    mat = J2Material.acetal()
    opts = SolverOptions(order=1, d_eps0=0.002, d_eps_max=0.002)
    c = solve_cell(
        block_cell(4, hole_radius=0.3), mat, 0.03, options=opts, backward=True,
        eps_min_backward=0.0, stop_past_crossing=False, reload=True,
    )  # fmt: skip
    assert set(np.unique(c.branch)) == {0, 1, 2}
    D = c.dissipated
    assert np.all(np.diff(D) >= -1e-9 * D.max())
    assert D[-1] > D[c.branch == 0][-1] * (1 - 1e-9)
    back = c.branch == 1
    # unloaded to eps = 0: the stored energy left is the residual stress field, small
    # against the dissipation of the loading
    i0 = np.nonzero(back)[0][-1]
    assert c.eps_vol[i0] == pytest.approx(0.0, abs=1e-12)
    assert 0.0 < c.stored[i0] < D[i0]
    trP = np.trace(c.P, axis1=1, axis2=2)
    dW = np.diff(c.W)
    trap = 0.5 * (trP[1:] + trP[:-1]) * np.diff(c.eps_vol)
    assert np.allclose(dW, trap, rtol=0.0, atol=2e-3 * np.max(np.abs(dW))), np.max(
        np.abs(dW - trap)
    ) / np.max(np.abs(dW))
    # the loading curve is what the fitter reads
    e, _W = c.lower_envelope()
    assert np.array_equal(e, c.eps_vol[c.branch == 0])


def test_curve_records_the_model_and_old_files_load(tmp_path):
    mat = J2Material.acetal()
    c = solve_cell(block_cell(2), mat, 0.02, options=SolverOptions(order=1))
    c.save(tmp_path / "c")
    meta = json.loads((tmp_path / "c.json").read_text())
    assert meta["material"]["model"] == "j2-hencky"
    assert meta["material"]["hardening"]["tau_y"][0] == mat.yield_stress
    d = EnergyCurve.load(tmp_path / "c")
    assert d == c
    assert isinstance(d.material, J2Material)
    assert d.dissipated.shape == (c.n,)
    # a file written before stored/dissipated existed (elastic) loads with empty arrays
    e = solve_cell(block_cell(2), Material.latex(), 0.02, options=SolverOptions(order=1))
    assert e.stored.shape == (0,)
    e.save(tmp_path / "old")
    with np.load(tmp_path / "old.npz") as z:
        arrays = {k: z[k] for k in z.files if k not in ("stored", "dissipated")}
    np.savez(tmp_path / "old.npz", **arrays)
    assert EnergyCurve.load(tmp_path / "old") == e


def test_presets_and_material_specs(tmp_path):
    assert isinstance(Material.preset("acetal"), J2Material)
    assert Material.preset("acetal-elastic") == Material.acetal()
    assert Material.from_dict(J2Material.acetal().to_dict()) == J2Material.acetal()
    spec = {"E": 2.0e9, "nu": 0.3, "hardening": {"alpha": [0, 0.1], "tau_y": [40e6, 50e6]}}
    m = material_from_spec(spec)
    assert isinstance(m, J2Material)
    assert m.yield_stress == 40e6
    (tmp_path / "m.json").write_text(json.dumps(spec))
    assert material_from_spec(str(tmp_path / "m.json")) == m


@pytest.mark.parametrize(
    ("hardening", "match"),
    [
        ({"alpha": [0, 0.1, 0.05], "tau_y": [40e6, 50e6, 60e6]}, r"alpha must be strictly"),
        ({"alpha": [0, 0.1], "tau_y": [40e6, -50e6]}, r"tau_y must be finite and > 0"),
        ({"alpha": [0, 0.1], "tau_y": [40e6, 30e6]}, r"tau_y must be non-decreasing"),
        ({"alpha": [0, 0.1]}, r"field 'hardening' must be a table"),
        ({"alpha": [0, "x"], "tau_y": [40e6, 50e6]}, r"field 'hardening.alpha' must be numeric"),
        ({"alpha": [0, 0.1], "tau_y": [40.0, 50.0]}, r"yield strain"),  # MPa for Pa
    ],
)
def test_bad_hardening_table_names_the_field(hardening, match):
    with pytest.raises(ValueError, match=match):
        material_from_spec({"E": 2.0e9, "nu": 0.3, "hardening": hardening})


def test_yield_stress_must_match_the_table():
    spec = {"E": 2e9, "nu": 0.3, "yield_stress": 30e6,
            "hardening": {"alpha": [0, 0.1], "tau_y": [40e6, 50e6]}}  # fmt: skip
    with pytest.raises(ValueError, match=r"tau_y\[0\].*must equal yield_stress"):
        material_from_spec(spec)


def test_cli_bad_hardening_is_bad_input(tmp_path, capfd):
    from pipelines.cell import main

    bad = {"E": 2e9, "nu": 0.3, "hardening": {"alpha": [0.0, 0.1], "tau_y": [40e6, 20e6]}}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    assert main(["--material", str(tmp_path / "bad.json"), "--out", str(tmp_path)]) == 2
    assert "tau_y must be non-decreasing" in capfd.readouterr().err
    assert main(["--material", "steel", "--out", str(tmp_path)]) == 2
    assert "acetal-elastic" in capfd.readouterr().err


@pytest.mark.slow
@pytest.mark.gmsh
def test_default_cell_in_acetal_loading_unloading_reloading():
    # the physical load path of the default cell in J2 acetal on a coarse P1 mesh
    # (benchmarks/results/plastic_path.json, about 3 min): forward from the virgin closed
    # state to 0.34, back to 0, forward again. Found: no snap on loading (the hinges yield
    # at 1.8 % strain and turn plastic: W rises monotonically, 94 % of it dissipated at
    # 0.34); unloaded, the cell rests open at eps = 0.330 (tr P = 0, no negative pivot)
    # and must be pushed closed against compression; dissipation only grows.
    pytest.importorskip("gmsh")
    from cellfea.geom.geometry import CellGeometry
    from cellfea.geom.meshing import build_cell_mesh

    mesh = build_cell_mesh(CellGeometry.default(), h_hinge=1.0, h_max=0.2)
    c = solve_cell(
        mesh, Material.preset("acetal"), 0.34, options=SolverOptions(order=1), backward=True,
        eps_min_backward=0.0, stop_past_crossing=False, reload=True,
    )  # fmt: skip
    assert set(np.unique(c.branch)) == {0, 1, 2}
    assert np.allclose(c.W, c.stored + c.dissipated, rtol=1e-12)
    D = c.dissipated
    assert np.all(np.diff(D) >= -1e-9 * D.max())
    load = c.branch == 0
    assert not np.any(c.branch_switch[load])  # no snap: plastic hinges, not a fold
    assert D[load][-1] > 0.8 * c.W[load][-1]
    back = np.nonzero(c.branch == 1)[0]
    trP = np.trace(c.P[back], axis1=1, axis2=2)
    k = int(np.nonzero(trP < 0)[0][0])  # the unloaded rest state lies between k-1 and k
    assert 0.30 < c.eps_vol[back[k]] < 0.34
    assert c.neg_pivots[back[k - 1]] == 0
    assert c.neg_pivots[back[k]] == 0
