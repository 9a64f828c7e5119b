r"""Symmetric sparse LDL^T with the sparsity pattern kept: solves, inertia, checks, fallback.

Both Newton solvers (the cell's, :mod:`cellfea.solver.newton`, and the continuum's,
:mod:`continuum.solve`) factor a sequence of symmetric tangents ``K`` whose sparsity
pattern hardly changes: fixed by the mesh, plus the cell's contact couplings. They need
three things from a factorisation ``K = P L D L^T P^T`` without pivoting (the tangents
are symmetric and, where it matters, nearly definite): solves, the number of negative
pivots (the inertia, Sylvester's law: a stable state from a saddle) and, at a saddle, a
direction of negative curvature. :class:`KeptPatternLDL` gives them with two backends:

- ``"qdldl"`` (the `qdldl <https://github.com/osqp/qdldl-python>`_ wheel, Apache-2.0):
  LDL^T of the upper triangle with an AMD ordering. The factoriser keeps one pattern,
  the union of all it has seen, and refactors numerically on it
  (``qdldl.Solver.update``): the ordering and the symbolic analysis are done once per
  pattern instead of once per tangent. A pattern inside the kept one (SciPy's sums drop
  explicit zeros) is mapped into it; one with a new entry (a new contact pair, a new
  mesh) makes the kept pattern the union and redoes the analysis.
- ``"superlu"`` (SciPy): symmetric-mode LU with ``diag_pivot_thresh = 0``, whose ``U``
  diagonal is ``D``; the fallback, and the backend when qdldl is not installed.

``"auto"`` picks qdldl when it imports.

**Checks.** ``qdldl.Solver.update`` trusts its input: a zero pivot or a wrong pattern
gives a wrong answer without an error. So a qdldl factorisation that raises (a zero
pivot) is redone by SuperLU, and every solve is checked: a non-finite solution or a
relative residual ``|K x - b| / |b|`` above :data:`RESIDUAL_TOL` refactors this tangent
with SuperLU and solves again. Each fallback is logged (INFO) with its reason and
counted (:attr:`KeptPatternLDL.n_fallback`, :attr:`KeptPatternLDL.last_fallback`).
SuperLU raises ``RuntimeError`` on an exactly singular matrix; both Newton solvers catch
it (a cut-back, or the modified tangent).
"""

from __future__ import annotations

import importlib.util
import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import splu, spsolve_triangular

logger = logging.getLogger(__name__)

__all__ = [
    "BACKENDS",
    "RESIDUAL_TOL",
    "SUPERLU_SYMMETRIC",
    "SUPERLU_SYMMETRIC_NARROW",
    "Factor",
    "KeptPatternLDL",
    "Parts",
    "assemble_parts",
    "available_backend",
    "qdldl_available",
]

BACKENDS = ("auto", "qdldl", "superlu")

# relative residual above which a qdldl solve is redone by SuperLU: a backward-stable
# direct solve of the continuum's tangents leaves 1e-13 to 1e-11
# (benchmarks/results/linsolve_*.json); 1e-8 leaves Newton's quadratic convergence
# untouched and catches a wrong factor
RESIDUAL_TOL = 1e-8

# symmetric-mode SuperLU: diagonal pivots, the symmetric ordering (the continuum's fallback)
SUPERLU_SYMMETRIC: dict[str, Any] = {
    "permc_spec": "MMD_AT_PLUS_A",
    "diag_pivot_thresh": 0.0,
    "options": {"SymmetricMode": True},
}
# the same with relax = panel_size = 1 (no relaxed supernodes, one-column panels;
# SuperLU's defaults are 10 and 20): factors the cell's 2D P2 tangents about 1.4 times
# faster, with the same fill (the cell's fallback)
SUPERLU_SYMMETRIC_NARROW: dict[str, Any] = {**SUPERLU_SYMMETRIC, "relax": 1, "panel_size": 1}

# a tangent given as (K_fixed, rows, cols, vals): a CSC matrix whose sparsity pattern
# stays the same from call to call plus triplets (duplicates summed)
Parts = tuple[sp.csc_matrix, NDArray, NDArray, NDArray]


def qdldl_available() -> bool:
    """Whether the qdldl package can be imported."""
    return importlib.util.find_spec("qdldl") is not None


def available_backend(name: str = "auto") -> str:
    """The backend ``name`` resolves to here (``"auto"``: qdldl if it imports)."""
    if name not in BACKENDS:
        raise ValueError(f"linear_solver must be one of {BACKENDS}, got {name!r}")
    if name == "superlu":
        return name
    if not qdldl_available():
        if name == "qdldl":
            raise ImportError(
                "linear_solver = 'qdldl' needs the qdldl package (pip install qdldl); "
                "'auto' falls back to SciPy's SuperLU"
            )
        return "superlu"
    return "qdldl"


def assemble_parts(parts: Parts) -> sp.csc_matrix:
    """``K_fixed + sum of the triplets`` as one CSC matrix (duplicates summed in CSR)."""
    K_fixed, rows, cols, vals = parts
    if rows.size == 0:
        return K_fixed
    return K_fixed + sp.csr_matrix((vals, (rows, cols)), shape=K_fixed.shape).tocsc()


class Factor:
    """One factorisation ``K = P L D L^T P^T``: checked solves, inertia, negative curvature.

    Attributes
    ----------
    d
        The pivots ``D`` (``None`` if SuperLU pivoted off the diagonal).
    n_neg
        Number of negative pivots, ``-1`` if unknown (off-diagonal pivoting), at least 1
        if a pivot is zero or not finite.
    backend
        ``"qdldl"`` or ``"superlu"``: what factored ``K`` (after a fallback, SuperLU).
    """

    def __init__(
        self,
        owner: KeptPatternLDL,
        matrix: Callable[[], sp.spmatrix],
        matvec: Callable[[NDArray], NDArray],
    ) -> None:
        self._owner = owner
        self._matrix = matrix  # the factored K (assembled on demand, for the fallback)
        self._matvec = matvec  # x -> K x, for the residual check
        self.backend = "superlu"
        self.d: NDArray | None = None
        self.n_neg = -1
        self._solve: Callable[[NDArray], NDArray] = _unset
        self._back_substitute: Callable[[NDArray], NDArray] = _unset

    def _set_pivots(self, d: NDArray | None) -> None:
        self.d = d
        if d is None:
            self.n_neg = -1
            return
        self.n_neg = int(np.count_nonzero(d < 0))
        if not np.all(np.isfinite(d)) or np.any(d == 0):
            self.n_neg = max(self.n_neg, 1)

    def _use_superlu(self, K: sp.spmatrix) -> None:
        """Factor ``K`` with SuperLU (``RuntimeError`` when singular) and solve with it."""
        lu = splu(sp.csc_matrix(K), **self._owner.superlu)
        symmetric = np.array_equal(lu.perm_r, lu.perm_c)
        self.backend = "superlu"
        self._set_pivots(lu.U.diagonal() if symmetric else None)
        self._solve = lu.solve

        def back_substitute(e: NDArray) -> NDArray:
            y = spsolve_triangular(lu.L.T.tocsr(), e, lower=False, unit_diagonal=True)
            return y[lu.perm_r]

        self._back_substitute = back_substitute

    def solve(self, b: NDArray) -> NDArray:
        """``K^{-1} b``, checked; a failed qdldl solve is redone by SuperLU (logged).

        After such a fallback the factor is SuperLU's, its pivots (:attr:`d`,
        :attr:`n_neg`) included; ``RuntimeError`` if SuperLU finds ``K`` singular.
        """
        x = self._solve(b)
        if self.backend == "superlu":
            return x
        if not np.all(np.isfinite(x)):
            reason = "non-finite solution (zero or tiny pivot)"
        else:
            bn = float(np.linalg.norm(b))
            res = float(np.linalg.norm(self._matvec(x) - b))
            if res <= RESIDUAL_TOL * bn:
                return x
            reason = f"relative residual {res / max(bn, 1e-300):.2e} > {RESIDUAL_TOL:g}"
        K = self._matrix()
        self._owner._note_fallback(reason, K.shape[0])
        self._use_superlu(K)
        return self._solve(b)

    def negative_curvature_direction(self, K: sp.spmatrix) -> NDArray | None:
        """A direction ``x`` with ``x^T K x < 0``, or ``None`` (definite, or no ``D``).

        With ``y = L^{-T} e_j`` for the most negative pivot ``D_jj``, ``x = P y`` gives
        ``x^T K x = D_jj`` (Sylvester).
        """
        if self.d is None:
            return None
        j = int(np.argmin(self.d))
        if not self.d[j] < 0:
            return None
        e = np.zeros(self.d.size)
        e[j] = 1.0
        x = self._back_substitute(e)
        return x if float(x @ (K @ x)) < 0 else None


def _unset(b: NDArray) -> NDArray:  # pragma: no cover - replaced before any use
    raise RuntimeError("Factor: not factored")


def _merge_keys(keys: NDArray, new: NDArray) -> NDArray:
    """``np.union1d(keys, new)`` for sorted unique ``keys`` and a few ``new``, in O(n).

    >>> _merge_keys(np.array([1, 4, 9]), np.array([9, 2, 2, 12])).tolist()
    [1, 2, 4, 9, 12]
    """
    pos = np.minimum(np.searchsorted(keys, new), max(keys.size - 1, 0))
    missing = np.unique(new[keys[pos] != new]) if keys.size else np.unique(new)
    return np.insert(keys, np.searchsorted(keys, missing), missing)


def _symmetric_matvec(U: sp.csc_matrix) -> Callable[[NDArray], NDArray]:
    """``x -> K x`` for the symmetric ``K`` whose upper triangle is ``U``."""
    diag = U.diagonal()
    return lambda x: U @ x + U.T @ x - (diag * x.T).T


class KeptPatternLDL:
    """Factors a sequence of symmetric tangents; keeps qdldl's ordering and analysis.

    Call it as ``factor = ldl(K)`` or ``ldl(parts=..., diag_shift=...)``; the
    :class:`Factor` solves (checked), counts negative pivots and gives a direction of
    negative curvature. See the module docstring for the backends, checks and fallback.

    Parameters
    ----------
    backend
        ``"auto"``, ``"qdldl"`` or ``"superlu"``.
    superlu
        Keyword arguments of :func:`scipy.sparse.linalg.splu` for SuperLU, as backend and
        as fallback (a symmetric mode: its ``U`` diagonal is ``D``).

    Attributes
    ----------
    n_symbolic
        How many times a pattern was ordered and analysed.
    n_numeric
        Factorisations asked for.
    n_pattern_changes
        Times a tangent with an entry outside the kept pattern (or of another size) made
        the kept pattern grow or be replaced.
    n_fallback, last_fallback
        SuperLU fallbacks and the reason of the last one.
    shift_index
        Kept for a caller that shifts indefinite tangents (the index of the last diagonal
        shift that made one definite); the factoriser does not read it.
    """

    def __init__(self, backend: str = "auto", superlu: dict[str, Any] | None = None) -> None:
        self.backend = available_backend(backend)
        self.superlu = dict(SUPERLU_SYMMETRIC if superlu is None else superlu)
        self.n_symbolic = 0
        self.n_numeric = 0
        self.n_pattern_changes = 0
        self.n_fallback = 0
        self.last_fallback: str | None = None
        self.shift_index = 0
        self.reset()

    def reset(self) -> None:
        """Forget the kept pattern and factor (the next tangent is analysed afresh)."""
        self._solver: Any = None
        self._generation = 0
        self._n = -1
        self._keys: NDArray | None = None  # sorted keys col * n + row of the kept upper part
        self._indices: NDArray | None = None
        self._indptr: NDArray | None = None
        self._seen: tuple[NDArray, NDArray, NDArray, NDArray] | None = None
        self._fixed_ref: tuple[NDArray, NDArray] | None = None
        self._fixed_pos: NDArray | None = None

    def __call__(
        self,
        K: sp.spmatrix | None = None,
        *,
        parts: Parts | None = None,
        diag_shift: NDArray | None = None,
    ) -> Factor:
        """Factor the symmetric ``K + diag(diag_shift)``.

        Parameters
        ----------
        K
            The matrix: CSR or CSC with sorted indices are read as they are (for a
            symmetric ``K`` the lower triangle of a CSR row is the upper triangle of that
            CSC column), any other format is converted. Assembled from ``parts`` when
            ``None``.
        parts
            ``K`` as ``(K_fixed, rows, cols, vals)`` (:data:`Parts`). With it, qdldl maps
            the values into its kept pattern by precomputed positions instead of
            assembling ``K`` and extracting its upper triangle.
        diag_shift
            Added to the diagonal before factoring (``None``: nothing).

        Raises
        ------
        RuntimeError
            SuperLU found the matrix singular (after qdldl stopped on a zero pivot).
        """
        if K is None and parts is None:
            raise ValueError("KeptPatternLDL: give K or its parts")
        self.n_numeric += 1
        if K is not None:
            if diag_shift is not None:
                K = sp.csc_matrix(K + sp.diags(diag_shift))
            elif not (sp.isspmatrix_csr(K) or sp.isspmatrix_csc(K)):
                K = sp.csc_matrix(K)
            if not K.has_sorted_indices:
                K = K.sorted_indices()
            parts = None
        full: list[sp.spmatrix] = [] if K is None else [K]

        def matrix() -> sp.spmatrix:  # K + diag(shift), assembled from the parts on demand
            if not full:
                A = assemble_parts(parts)  # type: ignore[arg-type]
                full.append(A if diag_shift is None else A + sp.diags(diag_shift))
            return full[0]

        if self.backend == "qdldl":
            try:
                if parts is not None:
                    U = self._upper_of_parts(*parts, diag_shift)
                    return self._refactor(U, matrix, _symmetric_matvec(U))
                return self._refactor(self._upper_of(K), matrix, K.__matmul__)  # type: ignore
            except RuntimeError as exc:  # qdldl: a zero pivot ("not quasi-definite")
                self._solver = None  # its state after a failure is not reusable
                self._note_fallback(f"qdldl factorisation failed ({exc})", matrix().shape[0])
        f = Factor(self, matrix, lambda x: matrix() @ x)
        f._use_superlu(matrix())
        return f

    def _note_fallback(self, reason: str, n: int) -> None:
        self.n_fallback += 1
        self.last_fallback = reason
        logger.info("linear solver: %s; SuperLU solves this tangent (n = %d)", reason, n)

    # ------------------------------------------------------------------ qdldl

    def _set_pattern(self, keys: NDArray, n: int) -> None:
        if self._keys is not None:
            self.n_pattern_changes += 1
            logger.debug("linear solver: the tangent's pattern changed (n = %d, %d upper "
                         "entries); ordering and analysis redone", n, keys.size)
        self._n = n
        self._keys = keys
        self._indices = (keys % n).astype(np.int32)
        self._indptr = np.searchsorted(keys // n, np.arange(n + 1)).astype(np.int32)
        self._solver = None
        self._fixed_pos = None

    def _contains(self, keys: NDArray) -> NDArray | None:
        """Positions of ``keys`` in the kept pattern, ``None`` if one is missing."""
        if self._keys is None:
            return None
        pos = np.searchsorted(self._keys, keys)
        pos_ok = np.minimum(pos, self._keys.size - 1)
        return pos if np.array_equal(self._keys[pos_ok], keys) else None

    def _refactor(
        self, U: sp.csc_matrix, matrix: Callable[[], sp.spmatrix], matvec: Callable
    ) -> Factor:
        import qdldl

        if self._solver is None:
            self._solver = qdldl.Solver(U, upper=True)
            self.n_symbolic += 1
        else:
            self._solver.update(U, upper=True)
        self._generation += 1
        f = Factor(self, matrix, matvec)
        f.backend = "qdldl"
        L, d, p = self._solver.factors()
        f._set_pivots(np.asarray(d))
        generation, solver, own = self._generation, self._solver, [None]

        def solve(b: NDArray) -> NDArray:
            if generation == self._generation and solver is self._solver:
                return solver.solve(b)
            if own[0] is None:  # the kept solver was refactored since: factor on our own
                logger.debug("qdldl: refactoring a superseded factorisation for a solve")
                own[0] = qdldl.Solver(U, upper=True)
            return own[0].solve(b)

        perm = np.asarray(p)

        def back_substitute(e: NDArray) -> NDArray:
            n = e.size
            I_L = (sp.identity(n, format="csr") + L.T.tocsr()).tocsr()
            y = spsolve_triangular(I_L, e, lower=False, unit_diagonal=True)
            x = np.empty(n)
            x[perm] = y
            return x

        f._solve, f._back_substitute = solve, back_substitute
        return f

    def _upper_of(self, K: sp.spmatrix) -> sp.csc_matrix:
        """The upper triangle of the symmetric ``K`` (CSR or CSC, sorted) on the kept pattern.

        The last pattern seen is cached (the usual case: one pattern per mesh).
        """
        self._fixed_ref = None  # the kept pattern need not contain a fixed part's any more
        seen = self._seen
        if (seen is not None and K.indptr.size == seen[0].size
                and K.indices.size == seen[1].size and np.array_equal(K.indptr, seen[0])
                and np.array_equal(K.indices, seen[1])):
            sel, pos = seen[2], seen[3]
        else:
            n = K.shape[0]
            major = np.repeat(np.arange(n, dtype=np.int64), np.diff(K.indptr))
            tri = K.indices <= major  # upper CSC triangle = lower CSR triangle
            keys = major[tri] * n + K.indices[tri]
            pos = self._contains(keys) if n == self._n else None
            if pos is None:
                grown = keys if self._keys is None or n != self._n else np.union1d(self._keys,
                                                                                   keys)
                self._set_pattern(grown, n)
                pos = np.searchsorted(grown, keys)
            sel = np.flatnonzero(tri)
            self._seen = (K.indptr.copy(), K.indices.copy(), sel, pos)
        assert self._keys is not None
        if pos.size == self._keys.size:  # the kept pattern itself: a gather
            data = K.data[sel]
        else:
            data = np.zeros(self._keys.size)
            data[pos] = K.data[sel]
        n = self._n
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(n, n))

    def _upper_of_parts(self, K_fixed, rows, cols, vals, diag_shift) -> sp.csc_matrix:
        """The upper triangle of ``parts`` (plus the shift) on the kept pattern."""
        self._seen = None
        n = K_fixed.shape[0]
        ref = self._fixed_ref
        if ref is None or not (
            ref[0].shape == K_fixed.indices.shape
            and np.array_equal(ref[0], K_fixed.indices)
            and np.array_equal(ref[1], K_fixed.indptr)
        ):
            col = np.repeat(np.arange(n, dtype=np.int64), np.diff(K_fixed.indptr))
            up = K_fixed.indices <= col
            self._fixed_ref = (K_fixed.indices.copy(), K_fixed.indptr.copy())
            self._fixed_sel = np.flatnonzero(up)
            self._fixed_keys = col[up] * n + K_fixed.indices[up]
            self._set_pattern(self._fixed_keys, n)
        up = rows <= cols
        c_keys = cols[up].astype(np.int64) * n + rows[up]
        c_pos = self._contains(c_keys)
        if c_pos is None:  # contact couples new pairs of unknowns: grow the pattern
            self._set_pattern(_merge_keys(self._keys, c_keys), n)
            c_pos = np.searchsorted(self._keys, c_keys)
        assert self._keys is not None
        if self._fixed_pos is None:
            self._fixed_pos = np.searchsorted(self._keys, self._fixed_keys)
            self._diag_pos = np.searchsorted(self._keys, np.arange(n, dtype=np.int64) * (n + 1))
        data = np.zeros(self._keys.size)
        data[self._fixed_pos] = K_fixed.data[self._fixed_sel]
        if c_pos.size:
            data += np.bincount(c_pos, weights=vals[up], minlength=data.size)
        if diag_shift is not None:
            data[self._diag_pos] += diag_shift
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(n, n))
