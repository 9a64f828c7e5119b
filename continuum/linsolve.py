r"""Linear solves of the continuum's Newton tangents, with the sparsity pattern kept.

Every Newton iteration solves ``K du = -r`` with the tangent ``K`` on the free dofs. On one
mesh ``K`` always has the same sparsity pattern (the element connectivity, the bars and,
with a length, the constant blocks of :mod:`continuum.gradient`); only its values change.
The default, ``"auto"``, is a :class:`KeptPatternLDL`: qdldl's LDL^T (the
`qdldl <https://github.com/osqp/qdldl-python>`_ wheel, Apache-2.0; AMD ordering, no
pivoting) whose ordering and symbolic analysis are done once per pattern, and whose
numeric factorisation is redone per tangent (``qdldl.Solver.update``). Its upper
triangle is gathered from the CSR data by positions precomputed for the pattern: for a
symmetric ``K`` the lower triangle of each CSR row is the upper triangle of that CSC
column, so no ``triu`` or format conversion is done per tangent.

Why it is faster than SuperLU (``benchmarks/README.md``, section 3): SuperLU computes
``L`` and ``U`` (twice the flops of ``L D L^T``) and redoes the ordering and the symbolic
analysis at every call. Without pivoting, LDL^T has the same stability as SuperLU in its
symmetric mode (``diag_pivot_thresh = 0``), the project's previous default.

**Safety.** ``qdldl.Solver.update`` trusts its input: a matrix with another pattern, or a
zero pivot, gives a wrong answer without an error. So every call

- compares the pattern (``indptr`` and ``indices``) with the kept one and redoes the
  ordering and the analysis when it changed (a new mesh after a remesh, bars added): the
  pattern is part of the factorisation object, never assumed;
- checks the solve: a non-finite solution or a relative residual
  ``|K x - b| / |b|`` above :data:`RESIDUAL_TOL` sends this tangent to SuperLU;

and a failure (qdldl raising on a zero pivot, or the checks above) is logged with its
reason, counted (:attr:`KeptPatternLDL.n_fallback`, :attr:`KeptPatternLDL.last_fallback`)
and solved by SuperLU, whose ``RuntimeError`` on an exactly singular matrix is what
:class:`continuum.solve.Stepper` expects. Without the qdldl package ``"auto"`` is
SuperLU (logged once).
"""

from __future__ import annotations

import importlib.util
import logging
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

__all__ = [
    "DEFAULT_SOLVER",
    "LINEAR_SOLVERS",
    "RESIDUAL_TOL",
    "KeptPatternLDL",
    "SuperLU",
    "TimingRecord",
    "check_solver_name",
    "make_solver",
    "qdldl_available",
]

logger = logging.getLogger(__name__)

DEFAULT_SOLVER = "auto"
# relative residual above which a qdldl solve is redone by SuperLU: a backward-stable
# direct solve of these tangents leaves 1e-13 to 1e-11 (benchmarks/results/linsolve_*.json);
# 1e-8 leaves Newton's quadratic convergence untouched and catches a wrong factor
RESIDUAL_TOL = 1e-8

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


def qdldl_available() -> bool:
    """Whether the qdldl package can be imported."""
    return importlib.util.find_spec("qdldl") is not None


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
        Symmetric mode: diagonal pivots and the symmetric ordering (``benchmarks/README.md``).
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


class KeptPatternLDL:
    """qdldl's LDL^T of symmetric CSR tangents, ordering and analysis kept per pattern.

    Call it as ``x = solver(K, b, rec)``. The first call on a pattern orders and analyses
    it (:attr:`n_symbolic` counts these); later calls on the same pattern only refactor
    numerically (:attr:`n_numeric`). See the module docstring for the checks and the
    SuperLU fallback.
    """

    def __init__(self) -> None:
        self.fallback = SuperLU()
        self._indptr: NDArray | None = None
        self._indices: NDArray | None = None
        self._sel: NDArray | None = None  # CSR positions of the lower triangle
        self._u_indices: NDArray | None = None
        self._u_indptr: NDArray | None = None
        self._solver: Any = None
        self.n_symbolic = 0
        self.n_numeric = 0
        self.n_fallback = 0
        self.n_pattern_changes = 0
        self.last_fallback: str | None = None

    def reset(self) -> None:
        """Forget the kept pattern and factor (the next call analyses afresh)."""
        self._indptr = self._indices = self._sel = None
        self._solver = None

    def _same_pattern(self, k: sp.csr_matrix) -> bool:
        return (self._indptr is not None and self._indices is not None
                and k.indptr.size == self._indptr.size and k.indices.size == self._indices.size
                and np.array_equal(k.indptr, self._indptr)
                and np.array_equal(k.indices, self._indices))

    def _set_pattern(self, k: sp.csr_matrix) -> None:
        if self._indptr is not None:
            self.n_pattern_changes += 1
            logger.debug("linear solver: the tangent's pattern changed (%d -> %d nonzeros); "
                         "ordering and analysis redone", self._indices.size, k.indices.size)
        n = k.shape[0]
        row = np.repeat(np.arange(n), np.diff(k.indptr))
        low = k.indices <= row
        self._sel = np.flatnonzero(low)
        self._u_indices = k.indices[low].astype(np.int32)
        self._u_indptr = np.concatenate([[0], np.cumsum(np.bincount(row[low], minlength=n))]
                                        ).astype(np.int32)
        self._indptr, self._indices = k.indptr.copy(), k.indices.copy()
        self._solver = None

    def _factor(self, k: sp.csr_matrix) -> None:
        import qdldl

        if not self._same_pattern(k):
            self._set_pattern(k)
        n = k.shape[0]
        upper = sp.csc_matrix((k.data[self._sel], self._u_indices, self._u_indptr),
                              shape=(n, n))
        if self._solver is None:
            self._solver = qdldl.Solver(upper, upper=True)
            self.n_symbolic += 1
        else:
            self._solver.update(upper, upper=True)
        self.n_numeric += 1

    def __call__(self, k: sp.csr_matrix, b: NDArray, rec: TimingRecord) -> NDArray:
        """``K^{-1} b`` (``K`` symmetric CSR); ``RuntimeError`` when ``K`` is singular."""
        if not k.has_sorted_indices:
            k = k.sorted_indices()
        t0 = time.perf_counter()
        reason = None
        try:
            self._factor(k)
        except RuntimeError as exc:  # qdldl: a zero pivot ("not quasi-definite")
            reason = f"qdldl factorisation failed ({exc})"
            self._solver = None  # its state after a failure is not reusable
        t1 = time.perf_counter()
        rec.t_factor += t1 - t0
        if reason is None:
            x = self._solver.solve(b)
            if not np.all(np.isfinite(x)):
                reason = "non-finite solution (zero or tiny pivot)"
            else:
                bn = float(np.linalg.norm(b))
                res = float(np.linalg.norm(k @ x - b))
                if res > RESIDUAL_TOL * bn:
                    reason = f"relative residual {res / max(bn, 1e-300):.2e} > {RESIDUAL_TOL:g}"
            rec.t_solve += time.perf_counter() - t1
            if reason is None:
                return x
        self.n_fallback += 1
        self.last_fallback = reason
        logger.info("linear solver: %s; SuperLU solves this tangent (n = %d)", reason,
                    k.shape[0])
        return self.fallback(k, b, rec)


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

    ``"auto"`` and ``"qdldl"`` give a new :class:`KeptPatternLDL` (one per mesh: the
    caller keeps it as long as its mesh); ``"auto"`` gives SuperLU when qdldl does not
    import (logged once).
    """
    global _warned_missing
    check_solver_name(name)
    if name in _STATELESS:
        return _STATELESS[name]
    if qdldl_available():
        return KeptPatternLDL()
    if not _warned_missing:
        logger.info("linear solver 'auto': qdldl is not installed; SuperLU factors the tangents")
        _warned_missing = True
    return _STATELESS["superlu"]
