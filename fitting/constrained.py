r"""A polynomial double well with the curve's open well and barrier height built in.

The fit of :func:`fit_shape_constrained` is

.. math::
    \chi'(\varepsilon) = \varepsilon\,(\varepsilon - \hat\varepsilon_b)\,
        (\varepsilon - \varepsilon_s)\, q(\varepsilon), \qquad
    \chi(\varepsilon) = \int_0^\varepsilon \chi'(t)\,dt ,

with a polynomial :math:`q` of degree ``degree - 4`` (Chebyshev basis on the fitted
domain, for conditioning) that is **positive** on the domain. Then, by construction,

- :math:`\chi(0) = \chi'(0) = 0` (the closed state is the reference) and :math:`\chi` is
  increasing on :math:`(0, \hat\varepsilon_b)`, decreasing on
  :math:`(\hat\varepsilon_b, \varepsilon_s)` and increasing past :math:`\varepsilon_s`:
  exactly the closed well, one barrier and the open well, and no spurious extremum;
- two linear equalities make :math:`\chi(\varepsilon_s) = \chi_s` and
  :math:`\chi(\hat\varepsilon_b) = \chi_b` exact, so the open well's strain and level
  and the barrier height seen from it, :math:`\chi_b - \chi_s`, are the curve's;
- a third, when the curve's closed-well curvature is given, makes
  :math:`\chi''(0) = \hat\varepsilon_b \varepsilon_s q(0)` the curve's: the closed
  well, where every front starts, is the cell's and not whatever stiffness the misfit
  elsewhere would pick (left free, it comes out 8-14 times the cell's on the default
  latex cells);
- the remaining coefficients minimise the (weighted) misfit on the window
  :math:`[0, \varepsilon_{max}]`, subject to :math:`q \ge \eta > 0` on a grid: a
  least-squares problem with linear inequalities, solved exactly by the Lawson-Hanson
  reduction to a least-distance problem and non-negative least squares
  (:func:`scipy.optimize.nnls`).

The barrier strain :math:`\hat\varepsilon_b` is either the curve's ``eps_b``
(``barrier_at = "curve"``) or chosen by least squares on
:math:`[\varepsilon_b - 0.8 (\varepsilon_s - \varepsilon_b), \varepsilon_b]`
(``"free"``, the default). Why the second: a cell's FEA barrier is a kink where the
closed and the open branch cross (docs/fitting.md). A smooth function that is flat at
the kink and at the open well must fall :math:`\chi_b - \chi_s` within
:math:`\varepsilon_s - \varepsilon_b` and so be several times stiffer than the open
branch there; moving its maximum left of the kink widens that interval (the barrier
height and the open well stay exact).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.polynomial import Chebyshev, Polynomial
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import nnls

from fitting.double_well import DoubleWell, DoubleWellError
from fitting.polynomial import WINDOW_FLOOR, WINDOW_SAMPLES, FitResult
from fitting.spec import BARRIER_AT

__all__ = ["BARRIER_AT", "EXACT_DEGREES", "fit_shape_constrained", "lsi"]

logger = logging.getLogger(__name__)

EXACT_DEGREES = (6, 8, 10, 12, 14)  # degrees tried by the exact method when none are given
_ETA = 1e-3  # q >= _ETA q_ref: strict barrier and wells (q_ref: the constant q through chi_b)
_N_GRID = 1000  # grid of the positivity constraint on the domain
#: q > 0 also on [-_COMPRESSION D, 0]: chi rises in compression, so the closed state is a
#: well on both sides (a degree-8 fit with q > 0 on [0, D] only fell to -7.6 kPa at
#: eps = -0.3 on samm run's c009, past a maximum at -0.006, and the strip's Newton diverged)
_COMPRESSION = 0.5
_N_SCAN = 17  # barrier strains tried with barrier_at = "free"
_SCAN_LEFT = 0.8  # ... over [eps_b - 0.8 (eps_s - eps_b), eps_b]
_FIXED_RTOL = 1e-4  # slack of lsi's inequalities when the equalities fix every coefficient
_ROOT_ATOL = 1e-5  # [-] a stationary point this close to eps_b_hat / eps_s is that one


def lsi(A: NDArray, y: NDArray, E: NDArray, d: NDArray, G: NDArray, h: NDArray) -> NDArray:
    """``argmin |A x - y|`` subject to ``E x = d`` and ``G x >= h`` (Lawson-Hanson).

    The equalities are eliminated by their null space, the rest becomes a least-distance
    problem ``min |u|, G' u >= h'`` solved by non-negative least squares. ``A`` restricted
    to the null space must have full column rank.

    Raises
    ------
    ValueError
        When the constraints cannot all hold.
    """
    x0 = np.linalg.lstsq(E, d, rcond=None)[0]
    _, sv, vt = np.linalg.svd(E)
    N = vt[int(np.sum(sv > sv[0] * 1e-12)):].T
    if N.shape[1] == 0:  # the equalities fix x: it holds the inequalities or nothing does
        # up to _FIXED_RTOL of x's size: equalities taken from sampled features (a quartic's
        # own, recovered to 3e-7 in strain) leave 3e-5 of round-off in its zero terms
        if np.all(G @ x0 >= h - _FIXED_RTOL * float(np.max(np.abs(x0)))):
            return x0
        raise ValueError("the inequality constraints cannot all hold")
    Q, R = np.linalg.qr(A @ N)
    f = Q.T @ (y - A @ x0)
    Gr = np.linalg.solve(R.T, (G @ N).T).T  # G N R^-1
    hr = h - G @ x0 - Gr @ f
    nrm = np.linalg.norm(Gr, axis=1)
    nrm[nrm == 0.0] = 1.0
    Gr, hr = Gr / nrm[:, None], hr / nrm
    k = Gr.shape[1]
    M = np.vstack([Gr.T, hr[None, :]])
    rhs = np.zeros(k + 1)
    rhs[-1] = 1.0
    v, _ = nnls(M, rhs, maxiter=50 * M.shape[1])
    r = M @ v - rhs
    if np.linalg.norm(r) < 1e-10 or abs(r[k]) < 1e-14:
        raise ValueError("the inequality constraints cannot all hold")
    u = -r[:k] / r[k]
    return x0 + N @ np.linalg.solve(R, u + f)


def _basis(degree: int, xb: float, xs: float) -> tuple[NDArray, NDArray]:
    """Monomial coefficients (in x = eps / D) of chi for each Chebyshev term of q."""
    m = degree - 4
    w3 = Polynomial([0.0, xb * xs, -(xb + xs), 1.0])
    C = np.zeros((degree + 1, m + 1))
    for j in range(m + 1):
        qj = Chebyshev.basis(j, domain=[0.0, 1.0]).convert(kind=Polynomial)
        P = (w3 * qj).integ(lbnd=0.0)
        C[: P.coef.size, j] = P.coef
    x = np.linspace(-_COMPRESSION, 1.0, _N_GRID)
    Q = np.column_stack([Chebyshev.basis(j, domain=[0.0, 1.0])(x) for j in range(m + 1)])
    lead = np.zeros((1, m + 1))
    lead[0, m] = 1.0  # q's leading coefficient >= 0: chi bounded below past the domain
    return C, np.vstack([Q, lead])


def _solve(g: NDArray, y: NDArray, sw: NDArray, degree: int, D: float, eb: float,
           chi_b: float, eps_s: float, chi_s: float, closed: float | None) -> NDArray:
    """Coefficients (c2..cn) of the constrained fit with its barrier at ``eb``.

    ``closed``: chi''(0) to hold exactly [Pa], or ``None``.
    """
    xb, xs = eb / D, eps_s / D
    C, Q = _basis(degree, xb, xs)
    pw = np.arange(degree + 1)
    A = ((g / D)[:, None] ** pw @ C) * sw[:, None]
    E = np.array([xb**pw @ C, xs**pw @ C])
    d = np.array([chi_b, chi_s])
    if closed is not None:  # chi''(0) = 2 c2 = 2 p2 / D^2
        E, d = np.vstack([E, C[2]]), np.r_[d, 0.5 * closed * D**2]
    q_ref = chi_b / (xb**3 * (xs / 6.0 - xb / 12.0))  # the constant q with chi(eb) = chi_b
    h = np.r_[np.full(Q.shape[0] - 1, _ETA * abs(q_ref)), 0.0]
    p = C @ lsi(A, y * sw, E, d, Q, h)
    # a negative leading term within lsi's slack is a zero one (a quartic fitted with a
    # degree-6 basis whose equalities fix it): dropped, not refused as unbounded
    tiny = _FIXED_RTOL * float(np.max(np.abs(p)))
    if p[-1] < 0.0 and -p[-1] <= tiny:
        q = p.copy()
        while q.size > 5 and abs(q[-1]) <= tiny and (q.size % 2 == 0 or q[-1] <= 0.0):
            q = q[:-1]
        p = q if q.size % 2 == 1 else p  # an even degree (odd length) or nothing dropped
    return p[2:] / D ** pw[2 : p.size]


def fit_shape_constrained(
    eps: ArrayLike,
    chi: ArrayLike,
    degree: int,
    *,
    eps_b: float,
    chi_b: float,
    eps_s: float,
    chi_s: float,
    eps_max: float | None = None,
    weight: str = "relative",
    barrier_at: str = "free",
    closed: float | None = None,
    n_samples: int = WINDOW_SAMPLES,
    name: str = "",
) -> FitResult:
    r"""The double well with the curve's open well and barrier height exact (module doc).

    Parameters
    ----------
    eps, chi
        Samples, chi in Pa (``chi = W / 3``); their largest strain ends the domain on
        which ``q > 0`` is imposed.
    degree
        Even degree of chi, ``>= 6`` (degree 4 leaves q a constant, which cannot meet both
        equalities).
    eps_b, chi_b, eps_s, chi_s
        The curve's barrier and open well (chi units [Pa]), ``0 < eps_b < eps_s``,
        ``chi_b > chi_s``.
    eps_max
        End of the least-squares window (default: the largest sample).
    weight
        ``"relative"`` (weights ``1 / (chi + 0.1 max chi)^2``) or ``"uniform"``.
    barrier_at
        ``"free"``: the barrier strain minimising the misfit; ``"curve"``: ``eps_b``.
    closed
        The curve's closed-well curvature :math:`\chi''(0)` [Pa] (``> 0``), held exactly;
        ``None`` leaves it to the misfit.
    n_samples
        The window is resampled on this many uniform strains, as in
        :func:`fitting.polynomial.fit_window`.
    name
        Label of the well.

    Returns
    -------
    FitResult
        ``method = "exact"``; ``eps_b_shift`` is the barrier strain minus ``eps_b``;
        residuals over the resampled window [Pa].

    Raises
    ------
    DoubleWellError
        When no polynomial of this degree meets the constraints.

    Examples
    --------
    >>> e = np.linspace(0.0, 0.34, 137)
    >>> chi = np.minimum(4e5 * e**2, 13850.0 + 7e6 * (e - 0.267) ** 2) / 3  # a kink
    >>> r = fit_shape_constrained(e, chi, 12, eps_b=0.23334, chi_b=7259.9, eps_s=0.267,
    ...                           chi_s=4616.7, eps_max=0.30)
    >>> f = r.well.features
    >>> round(f.eps_s, 4), round(f.barrier, 1)
    (0.267, 2643.2)
    """
    if not (isinstance(degree, int) and degree >= 6 and degree % 2 == 0):
        raise ValueError(f"degree: an even integer >= 6 for the exact fit, got {degree!r}")
    if not 0.0 < eps_b < eps_s:
        raise ValueError(f"eps_b, eps_s: need 0 < eps_b < eps_s, got {eps_b}, {eps_s}")
    if not chi_b > chi_s:
        raise ValueError(f"chi_b, chi_s: need a barrier chi_b > chi_s, got {chi_b}, {chi_s}")
    if weight not in ("relative", "uniform"):
        raise ValueError(f"weight: 'relative' or 'uniform', got {weight!r}")
    if barrier_at not in BARRIER_AT:
        raise ValueError(f"barrier_at: one of {list(BARRIER_AT)}, got {barrier_at!r}")
    if closed is not None and not (math.isfinite(closed) and closed > 0.0):
        raise ValueError(f"closed: the closed well's curvature chi''(0) > 0 [Pa] or None, "
                         f"got {closed!r}")
    e = np.asarray(eps, dtype=float).ravel()
    x = np.asarray(chi, dtype=float).ravel()
    order = np.argsort(e, kind="stable")
    e, x = e[order], x[order]
    D = float(e.max())
    hi = D if eps_max is None else min(float(eps_max), D)
    if not eps_s < hi:
        raise ValueError(f"eps_max: the window must reach past eps_s = {eps_s:.4g}, got {hi:.4g}")
    g = np.linspace(float(e.min()), hi, int(n_samples))
    y = np.interp(g, e, x)
    sw = np.ones_like(y)
    if weight == "relative":
        sw = 1.0 / (np.abs(y) + WINDOW_FLOOR * float(np.max(np.abs(y))))
    tops = [eps_b] if barrier_at == "curve" else list(
        np.linspace(eps_b - _SCAN_LEFT * (eps_s - eps_b), eps_b, _N_SCAN))
    best: tuple[float, float, DoubleWell] | None = None
    why = "no barrier strain tried"
    for eb in (t for t in tops if t > 0.0):
        try:
            well = _admissible(_solve(g, y, sw, degree, D, eb, chi_b, eps_s, chi_s, closed),
                               eb, eps_s, D, name)
        except (ValueError, DoubleWellError, np.linalg.LinAlgError) as exc:
            why = str(exc)
            continue
        rms = float(np.sqrt(np.mean((sw * (well.chi(g) - y)) ** 2)))
        if best is None or rms < best[0]:
            best = (rms, eb, well)
    if best is None:
        held = "open well, barrier height" + (" and closed well chi''(0)" if closed else "")
        raise DoubleWellError(f"no degree-{degree} polynomial has the curve's {held} with "
                              f"one barrier between them ({why})")
    _, eb, well = best
    r = well.chi(g) - y
    exact = ("chi(0) = 0", "chi'(0) = 0", f"chi({eps_s:.6g}) = {chi_s:.6g}",
             f"chi'({eps_s:.6g}) = 0", f"chi({eb:.6g}) = {chi_b:.6g}", f"chi'({eb:.6g}) = 0",
             f"chi' > 0 on (0, {eb:.4g}) and ({eps_s:.4g}, {D:.4g}], < 0 between",
             f"barrier strain {'of the curve' if barrier_at == 'curve' else 'by least squares'}",
             f"window [{g[0]:.4g}, {hi:.4g}], {weight} weights")
    if closed is not None:
        exact += (f"chi''(0) = {closed:.6g}",)
    logger.debug("exact degree %d: %s", degree, well.describe())
    return FitResult(well, "exact", exact, eb - eps_b, float(np.sqrt(np.mean(r**2))),
                     float(np.max(np.abs(r))))


def _admissible(coeffs: NDArray, eb: float, eps_s: float, D: float, name: str) -> DoubleWell:
    """The DoubleWell of ``coeffs`` if its only stationary points on (0, D] are eb, eps_s."""
    well = DoubleWell(tuple(coeffs), name=name, domain=(0.0, D))
    sp = [r for r in well.stationary_points() if 0.0 < r <= D]
    f = well.features
    if (len(sp) != 2 or not math.isclose(f.eps_b, eb, abs_tol=_ROOT_ATOL)
            or not math.isclose(f.eps_s, eps_s, abs_tol=_ROOT_ATOL)):
        raise DoubleWellError(f"stationary points {np.round(sp, 5).tolist()} on (0, {D:.4g}] "
                              f"are not just the barrier {eb:.5g} and the well {eps_s:.5g}")
    return well
