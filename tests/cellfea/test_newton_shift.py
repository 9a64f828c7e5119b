"""The PD modification of the cell's Newton: the smallest definite shift, found from the last."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

from cellfea.solver.newton import factor_pd
from core.ldl import KeptPatternLDL, assemble_parts

_EMPTY_I = np.zeros(0, dtype=np.int64)


def _tangent(a: float, n_blocks: int = 10) -> SimpleNamespace:
    """Blocks [[1, a], [a, 1]] (eigenvalues 1 -+ a) as an Evaluation's parts."""
    K = sp.block_diag([np.array([[1.0, a], [a, 1.0]])] * n_blocks, format="csc")
    K.sort_indices()
    parts = (K, _EMPTY_I, _EMPTY_I, np.zeros(0))
    return SimpleNamespace(parts=parts, K=assemble_parts(parts))


def _ladder_tau(a: float) -> float:
    """The smallest tau in 1e-4 * 10^k with 1 - a + tau > 0 (diag|K| = 1)."""
    tau = 1e-4
    while 1.0 - a + tau <= 0.0:
        tau *= 10.0
    return tau


@pytest.mark.parametrize("backend", ["auto", "superlu"])
def test_shift_is_the_smallest_definite_one_from_any_start(backend):
    # lowest eigenvalues -0.05 (tau 0.1), -0.05 again, -5e-5 (tau 1e-4), -5 (tau 10):
    # the shift walks down and up from the last one and lands where the ladder from
    # 1e-4 does
    factor = KeptPatternLDL(backend)
    for a in (1.05, 1.05, 1.00005, 6.0):
        fac = factor_pd(_tangent(a), factor)
        assert fac.n_neg == 10, f"negative pivots {fac.n_neg} (one per block)"
        assert fac.lu.n_neg == 0
        b = np.arange(20.0)
        x = sp.linalg.spsolve(sp.csc_matrix(_tangent(a).K + fac.tau * sp.identity(20)), b)
        np.testing.assert_allclose(fac.lu.solve(b), x, rtol=1e-10, atol=0)
        assert fac.tau == pytest.approx(_ladder_tau(a), rel=1e-12), f"a={a}: tau {fac.tau}"


def test_a_repeated_shift_costs_two_factorisations_not_the_ladder():
    factor = KeptPatternLDL("auto")
    factor_pd(_tangent(1.05), factor)  # unshifted + 1e-4, 1e-3, 1e-2, 0.1
    first = factor.n_numeric
    factor_pd(_tangent(1.05), factor)  # unshifted + 1e-2 (indefinite), 0.1
    assert first == 5, f"first tangent: {first} factorisations"
    assert factor.n_numeric - first == 3, f"second tangent: {factor.n_numeric - first}"


def test_a_definite_tangent_is_factored_once_and_keeps_the_hint():
    factor = KeptPatternLDL("auto")
    factor_pd(_tangent(1.05), factor)
    n0 = factor.n_numeric
    fac = factor_pd(_tangent(0.5), factor)
    assert (fac.tau, fac.n_neg, factor.n_numeric - n0) == (0.0, 0, 1)
    assert factor.shift_index == 3, f"hint {factor.shift_index} (tau 0.1)"
