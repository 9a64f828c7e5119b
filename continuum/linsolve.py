r"""Linear solves of the continuum's Newton tangents, with the sparsity pattern kept.

Every Newton iteration solves ``K du = -r`` with the tangent ``K`` on the free dofs. On one
mesh ``K`` always has the same sparsity pattern (the element connectivity, the bars and,
with a length, the constant blocks of :mod:`continuum.gradient`); only its values change.
The default, ``"auto"``, is an :class:`LDLSolve`: the kept-pattern LDL^T of
:class:`core.ldl.KeptPatternLDL` (qdldl, AMD ordering, no pivoting), whose ordering and
symbolic analysis are done once per pattern and whose numeric factorisation is redone
per tangent. Its upper triangle is gathered from the CSR data by positions precomputed
for the pattern: for a symmetric ``K`` the lower triangle of each CSR row is the upper
triangle of that CSC column, so no ``triu`` or format conversion is done per tangent.

Why it is faster than SuperLU (``benchmarks/continuum.md``, section 3): SuperLU computes
``L`` and ``U`` (twice the flops of ``L D L^T``) and redoes the ordering and the symbolic
analysis at every call. Without pivoting, LDL^T has the same stability as SuperLU in its
symmetric mode (``diag_pivot_thresh = 0``), the project's previous default.

**Safety** (:mod:`core.ldl`): the pattern of every tangent is compared with the kept one
(a new entry, a new mesh, makes the kept pattern their union and redoes the analysis),
and every solve is checked (a non-finite solution, or a relative residual above
:data:`core.ldl.RESIDUAL_TOL`); a failure is logged with its reason, counted
(``LDLSolve.ldl.n_fallback``, ``.last_fallback``) and solved by SuperLU, whose
``RuntimeError`` on an exactly singular matrix is what :class:`continuum.solve.Stepper`
expects. Without the qdldl package ``"auto"`` is SuperLU (logged once).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from core.ldl import SUPERLU_SYMMETRIC, KeptPatternLDL, qdldl_available

__all__ = [
    "DEFAULT_SOLVER",
    "LINEAR_SOLVERS",
    "LDLSolve",
    "SuperLU",
    "TimingRecord",
    "check_solver_name",
    "make_solver",
    "qdldl_available",
]

logger = logging.getLogger(__name__)

DEFAULT_SOLVER = "auto"

LINEAR_SOLVERS = {
    "auto": "qdldl LDL^T with the pattern kept when qdldl imports, else superlu (default)",
    "qdldl": "qdldl LDL^T with the pattern kept (needs the qdldl package)",
    "superlu": "SciPy SuperLU, MMD_AT_PLUS_A, symmetric mode (the fallback)",
    "superlu-pivot": "SciPy SuperLU, MMD_AT_PLUS_A, partial pivoting",
    "superlu-colamd": "SciPy SuperLU, COLAMD, partial pivoting",
    "spsolve": "scipy.sparse.linalg.spsolve (COLAMD SuperLU, factor and solve together)",
    "pypardiso": "MKL PARDISO through pypardiso (optional extra)",
}


class TimingRecord(Protocol):
    """What a solve writes its times into (:class:`continuum.solve.NewtonRecord`)."""

    t_factor: float
    t_solve: float


Solve = Callable[[sp.csr_matrix, NDArray, TimingRecord], NDArray]


def check_solver_name(name: str) -> None:
    """Raise ``ValueError`` naming ``solver.linear_solver`` and the allowed values."""
    if name not in LINEAR_SOLVERS:
        raise ValueError(f"solver.linear_solver: must be one of {sorted(LINEAR_SOLVERS)}, "
                         f"got {name!r}")
    if name == "qdldl" and not qdldl_available():
        raise ValueError("solver.linear_solver = 'qdldl' needs the qdldl package "
                         "(pip install qdldl); 'auto' falls back to SuperLU without it")


class SuperLU:
    """SciPy's SuperLU, factored afresh per tangent (stateless).

    Parameters
    ----------
    permc
        SuperLU's ``permc_spec``.
    symmetric
        Symmetric mode: diagonal pivots and the symmetric ordering (``benchmarks/continuum.md``).
    """

    def __init__(self, permc: str = "MMD_AT_PLUS_A", symmetric: bool = True) -> None:
        self.kw: dict[str, Any] = {"permc_spec": permc}
        if symmetric:
            self.kw.update(diag_pivot_thresh=0.0, options={"SymmetricMode": True})

    def __call__(self, k: sp.csr_matrix, b: NDArray, rec: TimingRecord) -> NDArray:
        """``K^{-1} b``; ``RuntimeError`` when SuperLU finds ``K`` singular."""
        t0 = time.perf_counter()
        lu = spla.splu(k.tocsc(), **self.kw)
        t1 = time.perf_counter()
        x = lu.solve(b)
        rec.t_factor += t1 - t0
        rec.t_solve += time.perf_counter() - t1
        return x


def _spsolve(k: sp.csr_matrix, b: NDArray, rec: TimingRecord) -> NDArray:
    t0 = time.perf_counter()
    x = spla.spsolve(k.tocsc(), b, use_umfpack=False)
    rec.t_factor += time.perf_counter() - t0
    return np.asarray(x)


def _pypardiso(k: sp.csr_matrix, b: NDArray, rec: TimingRecord) -> NDArray:
    import pypardiso  # optional extra; brings MKL

    t0 = time.perf_counter()
    x = pypardiso.spsolve(k.tocsr(), b)
    rec.t_factor += time.perf_counter() - t0
    return np.asarray(x)


class LDLSolve:
    """The kept-pattern LDL^T of symmetric CSR tangents (:class:`core.ldl.KeptPatternLDL`).

    Call it as ``x = solver(K, b, rec)``; the factorisation's time goes to
    ``rec.t_factor``, the checked solve's (with a SuperLU fallback's) to ``rec.t_solve``.
    The factoriser, with its counters (``n_symbolic``, ``n_numeric``, ``n_fallback``,
    ``last_fallback``, ``n_pattern_changes``), is :attr:`ldl`.
    """

    def __init__(self) -> None:
        self.ldl = KeptPatternLDL("qdldl", SUPERLU_SYMMETRIC)

    def __call__(self, k: sp.csr_matrix, b: NDArray, rec: TimingRecord) -> NDArray:
        """``K^{-1} b`` (``K`` symmetric CSR); ``RuntimeError`` when ``K`` is singular."""
        t0 = time.perf_counter()
        try:
            factor = self.ldl(k)
        finally:
            rec.t_factor += time.perf_counter() - t0
        t1 = time.perf_counter()
        x = factor.solve(b)
        rec.t_solve += time.perf_counter() - t1
        return x


_STATELESS: dict[str, Solve] = {
    "superlu": SuperLU("MMD_AT_PLUS_A", symmetric=True),
    "superlu-pivot": SuperLU("MMD_AT_PLUS_A", symmetric=False),
    "superlu-colamd": SuperLU("COLAMD", symmetric=False),
    "spsolve": _spsolve,
    "pypardiso": _pypardiso,
}
_warned_missing = False


def make_solver(name: str = DEFAULT_SOLVER) -> Solve:
    """A solve ``(K, b, rec) -> x`` for ``name`` (one of :data:`LINEAR_SOLVERS`).

    ``"auto"`` and ``"qdldl"`` give a new :class:`LDLSolve` (one per mesh: the
    caller keeps it as long as its mesh); ``"auto"`` gives SuperLU when qdldl does not
    import (logged once).
    """
    global _warned_missing
    check_solver_name(name)
    if name in _STATELESS:
        return _STATELESS[name]
    if qdldl_available():
        return LDLSolve()
    if not _warned_missing:
        logger.info("linear solver 'auto': qdldl is not installed; SuperLU factors the tangents")
        _warned_missing = True
    return _STATELESS["superlu"]
