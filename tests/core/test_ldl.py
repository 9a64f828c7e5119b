"""The kept-pattern LDL^T: backends agree on solves, inertia and curvature; checks, fallback."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import scipy.sparse as sp

from core.ldl import KeptPatternLDL, available_backend

qdldl = pytest.importorskip("qdldl")


def _symmetric(n: int, shift: float, seed: int) -> sp.csc_matrix:
    B = sp.random(n, n, density=0.05, random_state=seed)
    return (B @ B.T + sp.diags(np.linspace(1.0, 2.0, n)) - shift * sp.eye(n)).tocsc()


@pytest.mark.parametrize("shift", [0.0, 1.5])
def test_backends_agree_on_solve_and_inertia(shift):
    K = _symmetric(80, shift, 3)
    b = np.random.default_rng(0).normal(size=80)
    eig = np.linalg.eigvalsh(K.toarray())
    results = {}
    for backend in ("qdldl", "superlu"):
        f = KeptPatternLDL(backend)(K)
        x = f.solve(b)
        # relative residual at round-off of the condition number (< 1e4 here)
        assert np.linalg.norm(K @ x - b) <= 1e-10 * np.linalg.norm(b)
        # Sylvester: the pivots' signs are the eigenvalues' signs
        assert f.n_neg == int(np.count_nonzero(eig < 0))
        results[backend] = x
        x_nc = f.negative_curvature_direction(K)
        if f.n_neg == 0:
            assert x_nc is None
        else:
            # x^T K x is the most negative pivot exactly (to round-off)
            assert float(x_nc @ (K @ x_nc)) == pytest.approx(float(np.min(f.d)), rel=1e-8)
    assert np.allclose(results["qdldl"], results["superlu"], rtol=1e-9, atol=1e-12)


def test_pattern_is_kept_and_grown():
    n = 60
    K = sp.diags([-np.ones(n - 1), 3.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csc")
    fac = KeptPatternLDL("qdldl")
    fac(K)
    fac(2.0 * K)  # same pattern: numeric refactorisation only
    assert fac.n_symbolic == 1
    # a new coupling (a contact pair) grows the kept pattern once
    extra = sp.csc_matrix(([0.1, 0.1], ([0, 59], [59, 0])), shape=(n, n))
    K2 = (K + extra).tocsc()
    f2 = fac(K2)
    assert fac.n_symbolic == 2
    # and the old pattern is a subset of the grown one: numeric only
    f3 = fac(K)
    assert fac.n_symbolic == 2
    b = np.arange(n, dtype=float)
    assert np.allclose(K @ f3.solve(b), b, rtol=1e-10, atol=1e-10)
    # f2 was superseded by f3 on the shared solver: it still solves with K2
    assert np.allclose(K2 @ f2.solve(b), b, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("backend", ["qdldl", "superlu"])
def test_singular_tangent_raises_runtime_error(backend):
    """A singular tangent: qdldl hands it to SuperLU, which refuses it.

    Newton catches the RuntimeError and cuts the step back.
    """
    K = sp.csc_matrix(np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 2.0]]))
    with pytest.raises(RuntimeError, match="singular"):
        KeptPatternLDL(backend)(K)


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="linear_solver must be one of"):
        available_backend("cholmod")
    assert available_backend("auto") == "qdldl"


def test_a_failed_factorisation_leaves_the_factoriser_usable():
    """After a zero pivot on the parts path the next tangent is factored from scratch."""
    n = 30
    K = sp.diags([-np.ones(n - 1), 3.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csc")
    bad = K.copy()
    bad.data[bad.indptr[0] : bad.indptr[1]] = 0.0  # column 0 explicitly zero: singular
    none = np.zeros(0, dtype=np.int64)
    fac = KeptPatternLDL("qdldl")
    with pytest.raises(RuntimeError):
        fac(parts=(bad, none, none, np.zeros(0)))
    f = fac(parts=(K, none, none, np.zeros(0)))
    b = np.arange(n, dtype=float)
    assert np.allclose(K @ f.solve(b), b, rtol=1e-10, atol=1e-10)
    assert f.n_neg == 0


def test_csr_and_csc_give_the_same_factor():
    """A CSR row's lower triangle is the CSC column's upper one: the same data, bit for bit."""
    K = _symmetric(60, 0.5, 4)
    b = np.random.default_rng(1).normal(size=60)
    f_csc = KeptPatternLDL("qdldl")(K)
    f_csr = KeptPatternLDL("qdldl")(K.tocsr())
    np.testing.assert_array_equal(f_csc.solve(b), f_csr.solve(b))
    np.testing.assert_array_equal(f_csc.d, f_csr.d)


def test_parts_and_matrix_agree():
    K = _symmetric(50, 0.0, 5)
    rows = np.array([0, 49, 3, 3])
    cols = np.array([49, 0, 3, 3])
    vals = np.array([0.2, 0.2, 1.0, 0.5])
    shift = np.full(50, 0.25)
    parts = (K, rows, cols, vals)
    full = (K + sp.csr_matrix((vals, (rows, cols)), shape=K.shape) + sp.diags(shift)).tocsc()
    b = np.arange(50.0)
    x = KeptPatternLDL("qdldl")(parts=parts, diag_shift=shift).solve(b)
    # same matrix, two assembly orders: round-off of a well-conditioned solve (cond < 1e3)
    np.testing.assert_allclose(x, KeptPatternLDL("qdldl")(full).solve(b), rtol=1e-12)
    assert np.linalg.norm(full @ x - b) <= 1e-12 * np.linalg.norm(b)


@pytest.mark.parametrize("value", [np.nan, 1.0])
def test_a_bad_qdldl_solve_is_redone_by_superlu(value, caplog):
    """A wrong or non-finite answer (forced) fails the residual check: SuperLU solves."""
    K = _symmetric(40, 0.0, 6)
    b = np.random.default_rng(2).normal(size=40)
    ldl = KeptPatternLDL("qdldl")
    f = ldl(K)
    assert f.backend == "qdldl"
    f._solve = lambda rhs: np.full_like(rhs, value)
    with caplog.at_level(logging.INFO, logger="core.ldl"):
        x = f.solve(b)
    ref = KeptPatternLDL("superlu")(K).solve(b)
    np.testing.assert_array_equal(x, ref)
    assert f.backend == "superlu"
    assert ldl.n_fallback == 1
    reason = "non-finite" if np.isnan(value) else "relative residual"
    assert reason in ldl.last_fallback
    assert any("SuperLU solves this tangent" in m for m in caplog.messages)


def test_zero_pivot_of_a_nonsingular_matrix_is_factored_by_superlu():
    K = sp.csr_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))
    ldl = KeptPatternLDL("qdldl")
    f = ldl(K)
    np.testing.assert_allclose(f.solve(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, 1.5], rtol=1e-14)
    assert f.backend == "superlu"
    assert ldl.n_fallback == 1
    assert "qdldl factorisation failed" in ldl.last_fallback
