r"""The open well found exactly: the stable equilibrium of the open branch with tr P = 0.

A sweep samples the open branch at the strains its step control chose, so its lowest
sample lies a fraction of an increment away from the well, at a strain that changes with
the run (thread count, cut-backs). The well itself is a property of the cell: the strain
where the homogenised stress vanishes,

.. math:: g(\varepsilon) = \operatorname{tr}\bar{\mathbf P}(\varepsilon)
          = \frac{dW}{d\varepsilon} = 0, \qquad
          g'(\varepsilon) = W''(\varepsilon)
          = \frac1A\Big(\frac{\partial^2\Pi}{\partial\varepsilon^2}
          - \mathbf r_\varepsilon^T \mathbf K^{-1} \mathbf r_\varepsilon\Big)

(static condensation, :func:`cellfea.fe.affine.affine_hessian` along ``I``).
:func:`find_open_well` brackets the root between the two backward-sweep samples around
the branch's lowest sample where ``tr P`` changes sign, and runs a safeguarded Newton
iteration on ``g``: each trial strain is relaxed tightly (residual below ``1e-10 f_ref``,
then polished, :func:`cellfea.solver.polish.polish`) from the nearest open-branch sample, a
step that leaves the bracket is replaced by bisection, and the bracket shrinks with the
sign of ``g``. The well is the state where the Newton step falls below ``1e-13`` in
strain; its stability is checked by the lowest eigenvalue of its tangent (shift-invert
Lanczos with a fixed start vector) and by the inertia of its factor.

``eps_s``, ``W_s`` and everything evaluated there (Eq. 5's ``mu``, the full tangent,
:mod:`cellfea.post.homogenise`) then depend on the cell and the mesh only, not on how the
sweep was sampled: two runs of one job agree to round-off
(``tests/cellfea/test_well.py``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from cellfea.fe.affine import affine_hessian
from cellfea.fe.options import CellSolveError
from cellfea.solver.newton import DecrementTest, NewtonResult, newton
from cellfea.solver.polish import polish

if TYPE_CHECKING:
    from cellfea.curve import EnergyCurve
    from cellfea.fe.problem import CellProblem
    from cellfea.solver.states import PathStates

__all__ = ["OpenWell", "find_open_well", "lowest_eigenvalue", "relax_tight", "stress_slope"]

logger = logging.getLogger(__name__)

_EPS_TOL = 1e-13  # Newton step in strain at which the well counts as found
_MAX_ITER = 40


def relax_tight(problem: CellProblem, q: NDArray, eps: float) -> NewtonResult:
    """Newton at ``eps`` from ``q`` to ``|r| <= 1e-10 f_ref``, then polished to ``1e-13``.

    Raises
    ------
    CellSolveError
        Newton did not converge.
    """
    floor = 1e-14 * problem.material.mu * problem.cell_area
    test = DecrementTest(tol=1e-10 * problem.f_ref, etol=1e-14, e_floor=floor)
    res = newton(problem, np.asarray(q, dtype=float), float(eps), 4 * problem.options.max_iter,
                 test=test)
    if not res.converged:
        raise CellSolveError(f"relax_tight: eps = {eps:.10g}: {res.message}")
    return polish(problem, res, eps, rtol=1e-13).result


def stress_slope(problem: CellProblem, res: NewtonResult, eps: float) -> tuple[float, NDArray]:
    """``(W''(eps), K^-1 r_eps)`` at the converged ``res``: the relaxed volumetric stiffness.

    ``W''`` [Pa]; the second is the fluctuation's rate ``-dq/deps``.
    """
    _, d2, r_D = affine_hessian(problem, res.q, eps, [np.eye(2)])
    lu = problem.factor(parts=res.ev.parts)
    x = lu.solve(r_D[0])
    return float(d2[0, 0] - r_D[0] @ x) / problem.cell_area, x


def lowest_eigenvalue(problem: CellProblem, q: NDArray, eps: float) -> float:
    """The lowest eigenvalue of the tangent ``K`` at ``(q, eps)`` [Pa].

    Shift-invert Lanczos about a small negative shift, from a fixed start vector (so the
    result does not depend on a random seed).
    """
    K = problem.evaluate(q, eps).K
    d = np.abs(K.diagonal())
    sigma = -1e-8 * float(np.mean(d)) if d.size else 0.0
    v0 = np.ones(K.shape[0]) / np.sqrt(K.shape[0])
    vals = spla.eigsh(K, k=1, sigma=sigma, which="LM", v0=v0, return_eigenvectors=False)
    return float(vals[0])


@dataclass(frozen=True)
class OpenWell:
    """The open well of a cell: the stable open-branch equilibrium with ``tr P = 0``.

    Attributes
    ----------
    eps_s
        Its strain.
    W_s
        Its energy density [Pa].
    trP
        ``tr P`` left there [Pa] (the root's residual).
    stiffness
        ``W''(eps_s)`` [Pa] (relaxed, shears held at zero).
    lowest_eigenvalue
        Lowest eigenvalue of the tangent there [Pa] (``> 0``: stable).
    n_neg
        Negative pivots of its factor (0: stable).
    iterations
        Newton iterations on the strain.
    bracket
        The two backward-sweep samples' strains that bracketed the root.
    sample_eps, sample_W
        The backward sweep's lowest sample (what the well is taken at without this).
    residual
        ``|r| / f_ref`` of the state.
    q
        The state (reduced fluctuation); not in :meth:`to_dict`.
    """

    eps_s: float
    W_s: float
    trP: float
    stiffness: float
    lowest_eigenvalue: float
    n_neg: int
    iterations: int
    bracket: tuple[float, float]
    sample_eps: float
    sample_W: float
    residual: float
    q: NDArray = field(repr=False, compare=False)

    @property
    def stable(self) -> bool:
        """The state is a minimum (lowest eigenvalue and every pivot positive)."""
        return self.lowest_eigenvalue > 0 and self.n_neg == 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (without ``q``)."""
        return {
            "eps_s": self.eps_s,
            "W_s": self.W_s,
            "trP": self.trP,
            "stiffness": self.stiffness,
            "lowest_eigenvalue": self.lowest_eigenvalue,
            "n_neg": self.n_neg,
            "stable": self.stable,
            "iterations": self.iterations,
            "bracket": list(self.bracket),
            "sample_eps": self.sample_eps,
            "sample_W": self.sample_W,
            "residual": self.residual,
        }


def _bracket(e: NDArray, W: NDArray, g: NDArray) -> tuple[int, int] | None:
    """Adjacent samples (sorted by strain) around the lowest one where ``g`` turns positive."""
    k = int(np.argmin(W))
    if k in (0, e.size - 1):
        return None
    for lo in (k - 1, k) if g[k] > 0 else (k, k - 1):
        if g[lo] < 0 < g[lo + 1]:
            return lo, lo + 1
    return None


def find_open_well(
    problem: CellProblem, curve: EnergyCurve, states: PathStates, max_iter: int = _MAX_ITER
) -> OpenWell | None:
    """The open well of a solved curve: ``tr P = 0`` on the backward sweep, found by Newton.

    Parameters
    ----------
    problem
        The discretised cell of the solve (``CellProblem(mesh, material, options)``).
    curve, states
        The solve's curve and its states, one per point.
    max_iter
        Newton iterations on the strain before giving up.

    Returns
    -------
    OpenWell or None
        None when the backward sweep has no interior lowest sample with ``tr P``
        changing sign beside it (no open well on the sampled branch).

    Raises
    ------
    ValueError
        ``states`` does not match the curve.
    CellSolveError
        A trial state did not converge, or the iteration did not in ``max_iter``.
    """
    if len(states) != curve.n:
        raise ValueError(
            f"find_open_well: states must hold one state per curve point ({curve.n}), "
            f"got {len(states)}"
        )
    back = np.flatnonzero(np.asarray(curve.branch) == 1)
    if back.size < 3:
        return None
    e_all = np.asarray(curve.eps_vol)[back]
    order = np.argsort(e_all, kind="stable")
    idx, e = back[order], e_all[order]
    W = np.asarray(curve.W)[idx]
    g_s = np.trace(np.asarray(curve.P)[idx], axis1=1, axis2=2)
    br = _bracket(e, W, g_s)
    if br is None:
        return None
    lo, hi = br
    a, b, ga, gb = float(e[lo]), float(e[hi]), float(g_s[lo]), float(g_s[hi])
    eps = a - ga * (b - a) / (gb - ga)  # secant between the bracketing samples
    i0 = int(idx[lo] if abs(eps - a) <= abs(eps - b) else idx[hi])
    q = states.q[i0]
    A = problem.cell_area
    for it in range(1, max_iter + 1):
        res = relax_tight(problem, q, eps)
        g = float(np.trace(res.ev.dPi_dFbar)) / A
        Wpp, x = stress_slope(problem, res, eps)
        if g < 0:
            a = eps
        elif g > 0:
            b = eps
        new = eps - g / Wpp if Wpp > 0 else np.nan
        if not (a < new < b) and g != 0:
            new = 0.5 * (a + b)  # the Newton step left the bracket: bisect
        step = new - eps
        logger.debug("open well: iter %d eps %.15g tr P %.3e Pa W'' %.6g Pa step %.2e",
                     it, eps, g, Wpp, step)
        if g == 0 or abs(step) <= _EPS_TOL * max(1.0, abs(eps)):
            return _well(problem, res, eps, g, Wpp, it, (float(e[lo]), float(e[hi])),
                         float(e[int(np.argmin(W))]), float(np.min(W)))
        # the nearest sample starts the next trial, moved along the path's tangent
        j = int(idx[lo] if abs(new - e[lo]) <= abs(new - e[hi]) else idx[hi])
        q = res.q - x * step if abs(step) < abs(new - states.eps[j]) else states.q[j]
        eps = new
    raise CellSolveError(f"find_open_well: no convergence in {max_iter} iterations "
                         f"(bracket [{a:.10g}, {b:.10g}])")


def _well(problem: CellProblem, res: NewtonResult, eps: float, g: float, Wpp: float, it: int,
          bracket: tuple[float, float], e_sample: float, W_sample: float) -> OpenWell:
    lam = lowest_eigenvalue(problem, res.q, eps)
    n_neg = int(problem.factor(parts=res.ev.parts).n_neg)
    well = OpenWell(
        eps_s=float(eps),
        W_s=res.ev.Pi / problem.cell_area,
        trP=g,
        stiffness=Wpp,
        lowest_eigenvalue=lam,
        n_neg=n_neg,
        iterations=it,
        bracket=bracket,
        sample_eps=e_sample,
        sample_W=W_sample,
        residual=float(np.linalg.norm(res.ev.r) / problem.f_ref),
        q=res.q,
    )
    log = logger.info if well.stable else logger.warning
    log("open well: eps_s %.10g, W_s %.10g Pa (tr P %.2e Pa, W'' %.6g Pa, lowest eigenvalue "
        "%.3e Pa%s; lowest sample eps %.6g, W %.10g Pa)", well.eps_s, well.W_s, g, Wpp, lam,
        "" if well.stable else ", NOT STABLE", e_sample, W_sample)
    return well
