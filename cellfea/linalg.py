r"""Symmetric sparse factorisations with inertia for the cell's Newton solver.

Newton needs three things from the factorisation of the tangent ``K``: solves, the number
of negative pivots (its inertia, which tells a stable state from a saddle) and, at a
saddle, a direction of negative curvature. Both backends factor ``K = P L D L^T P^T``
without pivoting (the tangent is symmetric and, where it matters, nearly definite):

- ``"qdldl"`` (the `qdldl <https://github.com/osqp/qdldl-python>`_ wheel, Apache-2.0):
  LDL^T of the upper triangle with an AMD ordering. The tangent's sparsity pattern is
  fixed by the mesh except for the contact entries, so the factoriser keeps one pattern,
  the union of all it has seen, and refactors numerically on it (``update``): the
  ordering and the symbolic analysis are done once per pattern instead of once per
  Newton iteration: about twice as fast as SuperLU on the default cell's tangents (a whole
  curve 1.95x).
- ``"superlu"`` (SciPy): symmetric-mode LU with ``diag_pivot_thresh = 0``, whose
  ``U`` diagonal is ``D``; the fallback when qdldl is not installed.

``"auto"`` picks qdldl when it imports. Both give the same inertia and, to round-off,
the same solves (tested).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import splu, spsolve_triangular

logger = logging.getLogger(__name__)

__all__ = ["BACKENDS", "Factor", "Factoriser", "assemble_parts", "available_backend"]

BACKENDS = ("auto", "qdldl", "superlu")

# symmetric-mode SuperLU of the tangent. relax = panel_size = 1 (no relaxed supernodes,
# one-column panels; SuperLU's defaults are 10 and 20) factors these 2D P2 tangents
# about 1.4 times faster, with the same fill
_SPLU = {
    "permc_spec": "MMD_AT_PLUS_A",
    "diag_pivot_thresh": 0.0,
    "relax": 1,
    "panel_size": 1,
    "options": {"SymmetricMode": True},
}


def available_backend(name: str = "auto") -> str:
    """The backend ``name`` resolves to here (``"auto"``: qdldl if it imports)."""
    if name not in BACKENDS:
        raise ValueError(f"linear_solver must be one of {BACKENDS}, got {name!r}")
    if name == "superlu":
        return name
    try:
        import qdldl  # noqa: F401
    except ImportError:
        if name == "qdldl":
            raise ImportError(
                "linear_solver = 'qdldl' needs the qdldl package (pip install qdldl); "
                "'auto' falls back to SciPy's SuperLU"
            ) from None
        return "superlu"
    return "qdldl"


def assemble_parts(parts: tuple[sp.csc_matrix, NDArray, NDArray, NDArray]) -> sp.csc_matrix:
    """``K_fixed + sum of the triplets`` as one CSC matrix (duplicates summed in CSR)."""
    K_fixed, rows, cols, vals = parts
    if rows.size == 0:
        return K_fixed
    return K_fixed + sp.csr_matrix((vals, (rows, cols)), shape=K_fixed.shape).tocsc()


class Factor:
    """One factorisation ``K = P L D L^T P^T``: solves, inertia, negative curvature.

    Attributes
    ----------
    d
        The pivots ``D`` (``None`` if SuperLU pivoted off the diagonal).
    n_neg
        Number of negative pivots, ``-1`` if unknown (off-diagonal pivoting), at least 1
        if a pivot is zero or not finite.
    """

    def __init__(self, d: NDArray | None, solve, lower_unit: Any, perm: NDArray | None):
        self.d = d
        self._solve = solve
        self._L = lower_unit  # strictly lower (qdldl) or unit lower (SuperLU) factor
        self._perm = perm  # x = y[perm] (SuperLU) / x[perm] = y (qdldl), see direction()
        if d is None:
            self.n_neg = -1
        else:
            self.n_neg = int(np.count_nonzero(d < 0))
            if not np.all(np.isfinite(d)) or np.any(d == 0):
                self.n_neg = max(self.n_neg, 1)

    def solve(self, b: NDArray) -> NDArray:
        """``K^{-1} b``."""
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

    def _back_substitute(self, e: NDArray) -> NDArray:
        raise NotImplementedError


class _SuperLUFactor(Factor):
    def __init__(self, K: sp.csc_matrix) -> None:
        lu = splu(K, **_SPLU)
        symmetric = np.array_equal(lu.perm_r, lu.perm_c)
        super().__init__(lu.U.diagonal() if symmetric else None, lu.solve, lu, lu.perm_r)

    def _back_substitute(self, e: NDArray) -> NDArray:
        lu = self._L
        y = spsolve_triangular(lu.L.T.tocsr(), e, lower=False, unit_diagonal=True)
        return y[self._perm]


class _QDLDLFactor(Factor):
    def __init__(self, owner: Factoriser, U: sp.csc_matrix) -> None:
        L, d, p = owner._solver.factors()
        self._owner = owner
        self._generation = owner._generation
        self._U = U  # kept to refactor if the shared solver has moved on (stale)
        self._own: Any = None
        super().__init__(np.asarray(d), self._solve_checked, L, np.asarray(p))

    def _solve_checked(self, b: NDArray) -> NDArray:
        if self._generation == self._owner._generation:
            return self._owner._solver.solve(b)
        if self._own is None:  # the shared factor was updated since: factor on our own
            import qdldl

            logger.debug("qdldl: refactoring a superseded factorisation for a solve")
            self._own = qdldl.Solver(self._U, upper=True)
        return self._own.solve(b)

    def _back_substitute(self, e: NDArray) -> NDArray:
        n = e.size
        I_L = (sp.identity(n, format="csr") + self._L.T.tocsr()).tocsr()
        y = spsolve_triangular(I_L, e, lower=False, unit_diagonal=True)
        x = np.empty(n)
        x[self._perm] = y
        return x


class Factoriser:
    """Factors a sequence of symmetric tangents; keeps qdldl's symbolic analysis.

    Parameters
    ----------
    backend
        ``"auto"``, ``"qdldl"`` or ``"superlu"`` (see the module docstring).
    """

    def __init__(self, backend: str = "auto") -> None:
        self.backend = available_backend(backend)
        self._solver: Any = None
        self._generation = 0
        self._n = -1
        self._keys: NDArray | None = None  # column-major keys of the kept upper pattern
        self._indices: NDArray | None = None
        self._indptr: NDArray | None = None
        self._fixed_ref: tuple[NDArray, NDArray] | None = None
        self._fixed_pos: NDArray | None = None
        self.n_symbolic = 0  # how many times the pattern (ordering, analysis) was built
        self.n_numeric = 0

    def __call__(
        self,
        K: sp.spmatrix | None = None,
        *,
        parts: tuple[sp.csc_matrix, NDArray, NDArray, NDArray] | None = None,
        diag_shift: NDArray | None = None,
    ) -> Factor:
        """Factor the symmetric ``K + diag(diag_shift)``.

        Parameters
        ----------
        K
            The matrix (any SciPy sparse format); assembled from ``parts`` when ``None``.
        parts
            ``K`` as ``(K_fixed, rows, cols, vals)``: a CSC matrix whose sparsity pattern
            stays the same from call to call plus triplets (duplicates summed). With it,
            qdldl maps the values into its kept pattern by precomputed positions instead
            of assembling ``K`` and extracting and searching its upper triangle.
        diag_shift
            Added to the diagonal before factoring (``None``: nothing).

        A zero pivot stops qdldl; that matrix is then factored by SuperLU, which raises
        ``RuntimeError`` if it is singular.
        """
        if K is None and parts is None:
            raise ValueError("Factoriser: give K or its parts")
        self.n_numeric += 1
        if self.backend == "qdldl":
            try:
                if parts is not None:
                    return self._qdldl_parts(*parts, diag_shift)
                return self._qdldl(K if diag_shift is None else K + sp.diags(diag_shift))
            except RuntimeError as exc:
                logger.debug("qdldl: %s; SuperLU factors this tangent", exc)
                self._forget_pattern()
        if K is None:
            K = assemble_parts(parts)  # type: ignore[arg-type]
        K = sp.csc_matrix(K if diag_shift is None else K + sp.diags(diag_shift))
        return _SuperLUFactor(K)

    # ------------------------------------------------------------------ qdldl

    def _forget_pattern(self) -> None:
        """Drop the kept pattern and solver (a failed factorisation leaves them unusable)."""
        self._solver = None
        self._keys = None
        self._fixed_ref = None
        self._fixed_pos = None

    def _set_pattern(self, keys: NDArray, n: int) -> None:
        self._n = n
        self._keys = keys
        self._indices = (keys % n).astype(np.int32)
        self._indptr = np.searchsorted(keys // n, np.arange(n + 1)).astype(np.int32)
        self._solver = None
        self._fixed_pos = None

    def _refactor(self, data: NDArray) -> Factor:
        import qdldl

        n = self._n
        U_kept = sp.csc_matrix((data, self._indices, self._indptr), shape=(n, n))
        if self._solver is None:
            self._solver = qdldl.Solver(U_kept, upper=True)
            self.n_symbolic += 1
        else:
            self._solver.update(U_kept, upper=True)
        self._generation += 1
        return _QDLDLFactor(self, U_kept)

    def _contains(self, keys: NDArray) -> NDArray | None:
        """Positions of ``keys`` in the kept pattern, ``None`` if one is missing."""
        if self._keys is None:
            return None
        pos = np.searchsorted(self._keys, keys)
        pos_ok = np.minimum(pos, self._keys.size - 1)
        return pos if np.all(self._keys[pos_ok] == keys) else None

    def _qdldl(self, K: sp.spmatrix) -> Factor:
        self._fixed_ref = None  # the kept pattern need not contain a fixed part's any more
        U = sp.triu(K, format="csc")
        U.sort_indices()
        n = U.shape[0]
        keys = np.repeat(np.arange(n, dtype=np.int64), np.diff(U.indptr)) * n + U.indices
        pos = self._contains(keys) if n == self._n else None
        if pos is None:
            grown = keys if self._keys is None or n != self._n else np.union1d(self._keys, keys)
            self._set_pattern(grown, n)
            pos = np.searchsorted(grown, keys)
        data = np.zeros(self._keys.size)  # type: ignore[union-attr]
        data[pos] = U.data
        return self._refactor(data)

    def _qdldl_parts(self, K_fixed, rows, cols, vals, diag_shift) -> Factor:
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
            self._set_pattern(np.union1d(self._keys, c_keys), n)
            c_pos = np.searchsorted(self._keys, c_keys)
        if self._fixed_pos is None:
            self._fixed_pos = np.searchsorted(self._keys, self._fixed_keys)
            self._diag_pos = np.searchsorted(self._keys, np.arange(n, dtype=np.int64) * (n + 1))
        data = np.zeros(self._keys.size)
        data[self._fixed_pos] = K_fixed.data[self._fixed_sel]
        if c_pos.size:
            data += np.bincount(c_pos, weights=vals[up], minlength=data.size)
        if diag_shift is not None:
            data[self._diag_pos] += diag_shift
        return self._refactor(data)
