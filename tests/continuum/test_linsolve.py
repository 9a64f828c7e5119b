"""The kept-pattern LDL^T (the default linear solver) against SuperLU, its reuse and fallback."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import scipy.sparse as sp

from continuum import linsolve
from continuum.linsolve import LDLSolve, SuperLU, make_solver
from continuum.mesh import build_mesh, element_properties, select
from continuum.scene import SceneError, scene_from_dict
from continuum.simulate import initial_displacement, simulate
from continuum.solve import NewtonOptions, NewtonRecord, Stepper

PAPER = [585000.0, -3677630.0, 6041910.0]
EPS = np.finfo(float).eps


def _tiny_strip(length: float = 0.0, solver: str | None = None) -> dict:
    """The 0.6 x 0.15 m crossed strip (h = 0.05 m) of the frozen length = 0 run."""
    t = {"schema": 1, "name": "ls",
         "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.15, "mesh_size": 0.05,
                      "mesher": "crossed"},
         "designs": {"paper": {"quartic": PAPER}},
         "material": {"design": "paper", "mu": 1e6, "beta": 200.0}, "impact": {"x_max": 0.15},
         "time": {"dt": 1e-3, "t_end": 0.02}, "output": {"xt": False},
         "model": {"length": length}}
    if solver is not None:
        t["solver"] = {"linear_solver": solver}
    return t


def _tangents(length: float, steps: int = 3
              ) -> tuple[Stepper, list[tuple[sp.csr_matrix, np.ndarray]]]:
    """Full and modified tangents with their residuals after ``steps`` steps of the strip."""
    sc = scene_from_dict(_tiny_strip(length, "superlu"))
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    closed = np.zeros(mesh.n_elems, dtype=bool)
    for box in sc.impact:  # the impact starts closed, the rest in the open well
        closed |= select(box, mesh.centroids)
    target = np.where(closed, 0.0, props.eps_open)
    st = Stepper(mesh, props, 0.0, initial_displacement(mesh, target), sc.solver.options())
    out = []
    for _ in range(steps):
        st.step(1e-3)
        r, _, D, _ = st._residual(st.x + 1e-4 * np.sin(np.arange(st.x.size)), 1e-3, None, True)
        out += [(st._tangent(D, 1e-3, False), r), (st._tangent(D, 1e-3, True), r)]
    return st, out


@pytest.fixture(scope="module", params=[0.0, 0.1], ids=["eq5", "length"])
def tangents(request):
    return _tangents(request.param)


def test_ldl_matches_superlu_on_real_tangents(tangents):
    """Both are backward-stable direct solves: they differ by at most ~cond(K) eps."""
    _, ks = tangents
    ldl = LDLSolve()
    for k, r in ks:
        x = ldl(k, -r, NewtonRecord())
        ref = SuperLU()(k, -r, NewtonRecord())
        cond = np.linalg.cond(k.toarray())
        assert np.linalg.norm(k @ x + r) <= 1e-12 * np.linalg.norm(r) * max(1.0, cond * EPS * 1e4)
        # forward error of two backward-stable solves: <= c n cond eps; 100 cond eps here
        assert np.linalg.norm(x - ref) <= 100.0 * cond * EPS * np.linalg.norm(ref)
    assert ldl.ldl.n_symbolic == 1, "one pattern per mesh: analysed once"
    assert ldl.ldl.n_numeric == len(ks)
    assert ldl.ldl.n_fallback == 0
    assert ldl.ldl.last_fallback is None


def test_symbolic_reuse_equals_a_fresh_factorisation(tangents):
    """Refactoring on the kept analysis gives the same numbers as analysing afresh."""
    _, ks = tangents
    kept = LDLSolve()
    for k, r in ks:
        x_kept = kept(k, -r, NewtonRecord())
        x_fresh = LDLSolve()(k, -r, NewtonRecord())
        np.testing.assert_array_equal(x_kept, x_fresh)  # same ordering, same operations
    assert kept.ldl.n_symbolic == 1
    assert kept.ldl.n_numeric == len(ks)


def test_pattern_change_is_detected(tangents):
    """A new entry (a new mesh, a bar) grows the pattern: analysed afresh, never reused."""
    _, ks = tangents
    k, r = ks[0]
    n = k.shape[0]
    extra = sp.csr_matrix(([1e3, 1e3], ([0, n - 1], [n - 1, 0])), shape=(n, n))
    k2 = (k + extra).tocsr()  # couples the first and last dof: a new pair in the pattern
    assert k2[0, n - 1] == 1e3
    assert k[0, n - 1] == 0.0
    ldl = LDLSolve()
    ldl(k, -r, NewtonRecord())
    x2 = ldl(k2, -r, NewtonRecord())
    assert ldl.ldl.n_pattern_changes == 1
    assert ldl.ldl.n_symbolic == 2
    np.testing.assert_allclose(x2, SuperLU()(k2, -r, NewtonRecord()), rtol=1e-9, atol=0)
    # back to the first tangent (inside the grown pattern) and the same without its
    # explicit zeros (what a SciPy sum drops): mapped into the kept pattern, no analysis
    x = ldl(k, -r, NewtonRecord())
    k0 = k.copy()
    k0.eliminate_zeros()
    assert k0.nnz < k.nnz, "the tangent stores structural zeros"
    x0 = ldl(k0, -r, NewtonRecord())
    assert ldl.ldl.n_symbolic == 2
    assert ldl.ldl.n_pattern_changes == 1
    np.testing.assert_allclose(x, SuperLU()(k, -r, NewtonRecord()), rtol=1e-9, atol=0)
    np.testing.assert_array_equal(x0, x)
    # a new mesh: another size
    small = sp.csr_matrix(k[:-3, :-3])
    xs = ldl(small, -r[:-3], NewtonRecord())
    assert ldl.ldl.n_symbolic == 3
    assert ldl.ldl.n_pattern_changes == 2
    assert np.linalg.norm(small @ xs + r[:-3]) <= 1e-10 * np.linalg.norm(r)


def test_singular_tangent_falls_back_to_superlu_and_logs(tangents, caplog):
    """qdldl stops on the zero pivot; SuperLU then says singular (what Newton expects)."""
    _, ks = tangents
    k = ks[0][0].tolil()
    k[0, :] = 0.0
    k[:, 0] = 0.0
    k = k.tocsr()
    ldl = LDLSolve()
    b = np.ones(k.shape[0])
    with caplog.at_level(logging.INFO, logger="core.ldl"), \
            pytest.raises(RuntimeError, match=r"(?i)singular"):
        ldl(k, b, NewtonRecord())
    assert ldl.ldl.n_fallback == 1
    assert "qdldl" in ldl.ldl.last_fallback
    assert any("SuperLU solves this tangent" in m for m in caplog.messages)


def test_zero_pivot_of_a_nonsingular_matrix_is_solved_by_superlu():
    """Zero diagonals: LDL^T without pivoting cannot start; SuperLU's answer is used."""
    k = sp.csr_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))
    ldl = LDLSolve()
    x = ldl(k, np.array([1.0, 2.0, 3.0]), NewtonRecord())
    np.testing.assert_allclose(x, [2.0, 1.0, 1.5], rtol=1e-14)
    assert ldl.ldl.n_fallback == 1
    assert "qdldl factorisation failed" in ldl.ldl.last_fallback


def test_a_bad_qdldl_solve_is_caught(tangents, monkeypatch):
    """A wrong or non-finite qdldl answer (forced) is detected by the checks and redone."""
    _, ks = tangents
    k, r = ks[0]
    ldl = LDLSolve()
    ldl(k, -r, NewtonRecord())
    factor = ldl.ldl

    ref = SuperLU()(k, -r, NewtonRecord())
    for value, reason in ((np.nan, "non-finite"), (1.0, "relative residual")):
        def broken(*args, value=value, **kwargs):
            f = factor(*args, **kwargs)
            f._solve = lambda b: np.full_like(b, value)
            return f

        monkeypatch.setattr(ldl, "ldl", broken)
        x = ldl(k, -r, NewtonRecord())
        assert reason in factor.last_fallback
        np.testing.assert_array_equal(x, ref)
    assert factor.n_fallback == 2


def test_default_is_kept_pattern_ldl_and_one_per_stepper():
    """The default solver is qdldl's with a kept pattern; a new Stepper (mesh) gets its own."""
    assert NewtonOptions().linear_solver == "auto"
    sc = scene_from_dict(_tiny_strip(0.1))
    assert sc.solver.linear_solver == "auto"
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    a = Stepper(mesh, props, 0.0, np.zeros(2 * mesh.n_nodes))
    b = Stepper(mesh, props, 0.0, np.zeros(2 * mesh.n_nodes))
    assert isinstance(a.linear_solver, LDLSolve)
    assert a.linear_solver is not b.linear_solver
    assert isinstance(make_solver("superlu"), SuperLU)


def test_stepper_analyses_its_pattern_once():
    st, _ = _tangents(0.1, steps=0)
    st = Stepper(st.mesh, st.props, 0.0, st.u.copy())
    n_it = 0
    for _ in range(3):
        rec, _ = st.step(1e-3)
        n_it += rec.iterations
    assert n_it > 0
    assert st.linear_solver.ldl.n_symbolic == 1
    assert st.linear_solver.ldl.n_numeric >= n_it  # + the modified retries
    assert st.linear_solver.ldl.n_fallback == 0


def test_names_are_validated_and_qdldl_can_be_missing(strip, monkeypatch, caplog):
    with pytest.raises(SceneError, match=r"solver.linear_solver: must be one of \['auto'"):
        scene_from_dict(strip(solver={"linear_solver": "cholesky"}))
    monkeypatch.setattr(linsolve, "qdldl_available", lambda: False)
    with pytest.raises(ValueError, match=r"needs the qdldl package"):
        NewtonOptions(linear_solver="qdldl")
    monkeypatch.setattr(linsolve, "_warned_missing", False)
    with caplog.at_level(logging.INFO, logger="continuum.linsolve"):
        assert isinstance(make_solver("auto"), SuperLU)
    assert any("qdldl is not installed" in m for m in caplog.messages)


def test_default_run_agrees_with_the_frozen_superlu_run():
    """The length = 0 strip with the default solver against SuperLU (the frozen run).

    Newton stops at |r| <= 1e-8 |f_int| with quadratic convergence, so the last step leaves
    a residual far below that; two solvers that agree to ~1e-13 per solve take the same
    iterations and end within round-off of each other. 1e-9 relative bounds what round-off
    amplified through 20 steps can do (measured: 1e-14 at most, the dissipation).
    """
    ref = simulate(scene_from_dict(_tiny_strip(0.0, "superlu")), progress=False)
    new = simulate(scene_from_dict(_tiny_strip(0.0)), progress=False)
    assert new.newton_iterations == ref.newton_iterations
    np.testing.assert_allclose(new.front_positions, ref.front_positions, rtol=1e-9)
    np.testing.assert_allclose(new.stored_energy, ref.stored_energy, rtol=1e-9)
    np.testing.assert_allclose(new.dissipated, ref.dissipated, rtol=1e-9)
    assert new.velocity == pytest.approx(ref.velocity, rel=1e-9)


def test_a_remesh_brings_its_own_pattern():
    """The adaptive transfer builds a new Stepper, so a new solver analyses the new mesh."""
    from continuum.adapt import AdaptSettings, adapted_properties, remesh, transfer

    t = _tiny_strip(0.027)
    t["geometry"].pop("mesher")
    t["solver"] = {"adapt_mesh": True, "front_size": 0.025}
    sc = scene_from_dict(t)
    st = AdaptSettings(h_front=0.025, h_max=0.05, pad=0.05)
    old = remesh(sc.geometry, np.array([[0.15], [0.07]]), st)
    new = remesh(sc.geometry, np.array([[0.3], [0.07]]), st)
    props_old = adapted_properties(sc, old)
    target = np.where(old.centroids[0] <= 0.15, 0.0, props_old.eps_open)
    a = Stepper(old, props_old, 0.0, initial_displacement(old, target))
    a.step(1e-3)
    b, _ = transfer(a, new, adapted_properties(sc, new), 0.0, NewtonOptions(), None)
    assert b.linear_solver is not a.linear_solver
    assert b.pattern.n_free != a.pattern.n_free
    b.step(1e-3)
    for s in (a, b):
        assert s.linear_solver.ldl.n_symbolic == 1
        assert s.linear_solver.ldl.n_pattern_changes == 0
        assert s.linear_solver.ldl.n_fallback == 0
