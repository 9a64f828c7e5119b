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

- compares the pattern (``indptr`` and ``indices``) with the kept one; a pattern inside
  it (SciPy's sums drop explicit zeros) is mapped into it, one with a new entry (a new
  mesh after a remesh, a new bar) makes the kept pattern their union and redoes the
  ordering and the analysis: the pattern is part of the factorisation object, never
  assumed;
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
        self._n = -1
        self._keys: NDArray | None = None  # sorted keys col * n + row of the kept upper part
        self._u_indices: NDArray | None = None
        self._u_indptr: NDArray | None = None
        self._seen: tuple[NDArray, NDArray, NDArray, NDArray] | None = None
        self._solver: Any = None
        self.n_symbolic = 0
        self.n_numeric = 0
        self.n_fallback = 0
        self.n_pattern_changes = 0
        self.last_fallback: str | None = None

    def reset(self) -> None:
        """Forget the kept pattern and factor (the next call analyses afresh)."""
        self._n, self._keys, self._seen, self._solver = -1, None, None, None

    def _map(self, k: sp.csr_matrix) -> tuple[NDArray, NDArray]:
        """``(sel, pos)``: ``upper_data[pos] = k.data[sel]`` on the kept pattern.

        The last CSR pattern seen is cached (the usual case: one pattern per mesh). A
        pattern inside the kept one (SciPy's sums drop explicit zeros) maps into it; one
        with an entry outside it (a new mesh, a new bar) grows it: ordering and analysis
        are redone (:attr:`n_pattern_changes`).
        """
        seen = self._seen
        if (seen is not None and k.indptr.size == seen[0].size
                and k.indices.size == seen[1].size and np.array_equal(k.indptr, seen[0])
                and np.array_equal(k.indices, seen[1])):
            return seen[2], seen[3]
        n = k.shape[0]
        row = np.repeat(np.arange(n, dtype=np.int64), np.diff(k.indptr))
        low = k.indices <= row  # lower CSR triangle = upper CSC triangle (symmetric K)
        keys = row[low] * n + k.indices[low]
        pos = None
        if n == self._n and self._keys is not None:
            pos = np.searchsorted(self._keys, keys)
            ok = np.minimum(pos, self._keys.size - 1)
            if not np.array_equal(self._keys[ok], keys):
                pos = None
        if pos is None:
            if self._keys is not None:
                self.n_pattern_changes += 1
                logger.debug("linear solver: the tangent's pattern changed (n = %d, %d upper "
                             "entries); ordering and analysis redone", n, keys.size)
            if n == self._n and self._keys is not None:
                keys_all = np.union1d(self._keys, keys)
            else:
                keys_all = keys
            self._n, self._keys = n, keys_all
            self._u_indices = (keys_all % n).astype(np.int32)
            self._u_indptr = np.searchsorted(keys_all // n, np.arange(n + 1)).astype(np.int32)
            self._solver = None
            pos = np.searchsorted(keys_all, keys)
        sel = np.flatnonzero(low)
        self._seen = (k.indptr.copy(), k.indices.copy(), sel, pos)
        return sel, pos

    def _factor(self, k: sp.csr_matrix) -> None:
        import qdldl

        sel, pos = self._map(k)
        assert self._keys is not None
        if pos.size == self._keys.size:  # the kept pattern itself: a gather
            data = k.data[sel]
        else:
            data = np.zeros(self._keys.size)
            data[pos] = k.data[sel]
        n = self._n
        upper = sp.csc_matrix((data, self._u_indices, self._u_indptr), shape=(n, n))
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
