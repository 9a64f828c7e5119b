r"""Point functions for design maps: ``params -> record`` of features and coefficients.

A point function takes the cell parameters of one grid point (a dict of floats, lengths
in m) and returns :meth:`fitting.fit.CurveFit.point_record`: the features of W(eps) (W
units, Pa), the fitted coefficients (chi units, Pa) and fit diagnostics. It must be a
module-level function so that process pools and Dask can ship it.

- :func:`cell_point`: the real thing: build the cell, mesh it, run the cell FEA forward
  (and backward from the open state), fit the lower envelope. Imports ``cellfea``'s
  geometry and solver lazily.
- :func:`analytic_point`: a closed-form family of double wells with the trends the paper
  reports for Fig. 2 (eps_s linear in a; W(eps_s) set by the hinge thickness c, nearly
  independent of a and b; the barrier closing as b grows, monostable beyond), sampled and
  run through the same feature extraction and fits. For tests, demos and benchmarks.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from fitting.fit import fit_curve, fit_energy_curve

__all__ = [
    "ANALYTIC_CHI_S",
    "PointTimeoutError",
    "analytic_point",
    "analytic_well",
    "cell_point",
    "kinematic_point",
]

logger = logging.getLogger(__name__)

ANALYTIC_CHI_S = 2237.6  # [Pa] chi(eps_s) of the family at c = 0.025 L (the paper's Fig. 3)
_R0 = 0.04  # [-] half-distance eps_s - eps_b of the family at b -> 0.05 L
_N_SAMPLES = 81  # samples of W per analytic point


def analytic_well(params: dict[str, float]) -> tuple[float, float, float]:
    r"""Coefficients ``(c2, c3, c4)`` [Pa] of the synthetic family at ``params``.

    .. math::
        \chi'(\varepsilon) = 4 c_4\, \varepsilon\, ((\varepsilon - m)^2 - q), \quad
        m = 0.05 + 0.3\, a/L, \quad
        q = r_0^2 \Big(1 - \frac{b/L - 0.05}{0.15}\Big)

    so :math:`\varepsilon_{b,s} = m \mp \sqrt q` (bistable for ``b < 0.2 L``), and
    :math:`c_4 \propto (c/L)^3` is set so that :math:`\chi(\varepsilon_s) =`
    :data:`ANALYTIC_CHI_S` :math:`(c / 0.025 L)^3` at ``b = 0.1 L``.

    Parameters
    ----------
    params
        ``a``, ``b``, ``c`` [m] and optionally ``L`` [m] (default 0.027 m).

    Returns
    -------
    tuple of float
    """
    L = float(params.get("L", 0.027))
    alpha, beta, gamma = params["a"] / L, params["b"] / L, params["c"] / L
    if not (alpha > 0 and gamma > 0 and beta > 0):
        raise ValueError(f"analytic_well: a, b, c must be > 0, got {params}")
    m = 0.05 + 0.3 * alpha
    q = _R0**2 * (1.0 - (beta - 0.05) / 0.15)
    q_ref = _R0**2 * (1.0 - (0.1 - 0.05) / 0.15)
    es, eb = m + math.sqrt(q_ref), m - math.sqrt(q_ref)
    chi_s = ANALYTIC_CHI_S * (gamma / 0.025) ** 3
    c4 = 3.0 * chi_s / (es**3 * (2.0 * eb - es))
    if c4 <= 0 or m * m <= q:
        raise ValueError(f"analytic_well: parameters {params} leave the family's range")
    return (2.0 * c4 * (m * m - q), -8.0 / 3.0 * c4 * m, c4)


def analytic_point(params: dict[str, float]) -> dict[str, Any]:
    """Design-map record of the synthetic family (see :func:`analytic_well`).

    ``W = 3 chi`` is sampled at 81 strains on ``[0, 1.3 (m + r0)]`` and run through
    :func:`~fitting.fit.fit_energy_curve`. An optional ``sleep_s`` parameter delays the
    point (to emulate a costly FEA point in benchmarks).

    Parameters
    ----------
    params
        ``a``, ``b``, ``c``, optional ``L`` [m], optional ``sleep_s`` [s].

    Returns
    -------
    dict
        :meth:`~fitting.fit.CurveFit.point_record`.
    """
    c2, c3, c4 = analytic_well(params)
    L = float(params.get("L", 0.027))
    m = 0.05 + 0.3 * params["a"] / L
    eps = np.linspace(0.0, 1.3 * (m + _R0), _N_SAMPLES)
    W = 3.0 * (c2 * eps**2 + c3 * eps**3 + c4 * eps**4)
    delay = float(params.get("sleep_s", 0.0))
    if delay > 0:
        time.sleep(delay)
    return fit_energy_curve(eps, W).point_record()


analytic_point.code_packages = ("fitting",)  # type: ignore[attr-defined]


# the cell FEA point ----------------------------------------------------------------------
_CELL_DEFAULTS: dict[str, Any] = {
    "material": "latex",  # cellfea.material.Material preset
    "eps_max": 0.34,  # [-] end of the forward sweep, past the open well
    "backward": True,  # also sweep back from eps_max (the open branch)
    "eps_min_backward": 0.15,  # [-] end of the backward sweep: the open well of the
    # default cell family lies near 0.23 - 0.31; below 0.2 its open branch runs into contact
    "timeout_s": 0.0,  # [s] give up on a point after this long (0: never; main thread only)
    "on_solver_error": "fail",  # "fail": a CellSolveError fails the point; "keep": its partial
    #                             curve (e.g. the closed branch up to its fold) is recorded
}


class PointTimeoutError(TimeoutError):
    """A cell point ran past its ``timeout_s``."""


@contextlib.contextmanager
def _time_limit(seconds: float) -> Iterator[None]:
    """Raise :class:`PointTimeoutError` after ``seconds`` (SIGALRM; main thread only)."""
    usable = seconds > 0 and hasattr(signal, "setitimer")
    if usable and threading.current_thread() is not threading.main_thread():
        logger.warning("timeout_s = %g ignored: not in the main thread", seconds)
        usable = False
    if not usable:
        yield
        return

    def _raise(signum: int, frame: Any) -> None:
        raise PointTimeoutError(f"cell point exceeded timeout_s = {seconds:g} s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def _split_cell_params(
    params: dict[str, Any], geo_fields: set[str], mesh_keys: set[str], solver_keys: set[str]
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], dict[str, Any]]:
    geo: dict[str, Any] = {}
    mesh: dict[str, Any] = {}
    solver: dict[str, Any] = {}
    settings = dict(_CELL_DEFAULTS)
    for k, v in params.items():
        if k in geo_fields:
            geo[k] = tuple(v) if isinstance(v, list) else v
        elif k in settings:
            settings[k] = v
        elif k in mesh_keys:
            mesh[k] = v
        elif k in solver_keys:
            solver[k] = v
        else:
            raise ValueError(
                f"cell_point: unknown parameter {k!r}; geometry fields are "
                f"{sorted(geo_fields)}, mesh settings {sorted(mesh_keys)}, solver settings "
                f"{sorted(solver_keys)}, others {sorted(_CELL_DEFAULTS)}"
            )
    return geo, mesh, solver, settings


def cell_point(params: dict[str, Any]) -> dict[str, Any]:
    """Design-map record of the cell FEA at ``params``.

    Builds ``cellfea.geometry.CellGeometry(**geometry)`` (unset fields keep the class
    defaults), meshes it with ``cellfea.geometry.build_cell_mesh(geometry, **mesh)``,
    solves ``cellfea.solve.solve_cell(mesh, material, eps_max, backward=...,
    options=SolverOptions(**solver))`` and fits the lower envelope of the branches.

    Parameters
    ----------
    params
        Geometry fields (``L``, ``a``, ``b``, ``c``, ``d``, ``kerf``, ... in m), mesh
        settings (``h_hinge``, ``h_max``, ...), solver options (``rtol``, ``d_eps_max``,
        ...) and ``material`` (a preset name), ``eps_max``, ``backward``,
        ``eps_min_backward``, ``timeout_s`` (give up after this long: the point is then
        recorded as failed; works in process-pool workers, not in threads),
        ``on_solver_error`` (``"fail"``, default: a ``CellSolveError`` fails the point;
        ``"keep"``: the converged part of the curve, ``CellSolveError.curve``, is fitted
        and recorded with ``fea_complete = False``). Unknown keys raise.

    Returns
    -------
    dict
        :meth:`~fitting.fit.CurveFit.point_record` of the lower envelope plus the
        branches' own features (``open_eps_s``, ``open_W_s``: the open branch's minimum;
        ``eps_cross``: where the branches cross; ``eps_fold``, ``W_fold``: the forward
        branch's last point before it snaps (its end when it never does); ``hidden_open_well``;
        ``fea_complete``), ``n_steps``, ``fea_wall_s`` and ``n_elems``.

    Raises
    ------
    ImportError
        When ``cellfea.geometry`` (the mesher) is not available.
    """
    import dataclasses
    import inspect

    from cellfea.material import Material
    from cellfea.solve import CellSolveError, SolverOptions, solve_cell

    try:
        from cellfea.geometry import CellGeometry, build_cell_mesh
    except ImportError as exc:
        raise ImportError(
            "cell_point needs cellfea.geometry (CellGeometry, build_cell_mesh), "
            f"which is not available: {exc}"
        ) from exc

    geo_fields = {f.name for f in dataclasses.fields(CellGeometry)}
    mesh_keys = set(inspect.signature(build_cell_mesh).parameters) - {"geometry"}
    solver_keys = {f.name for f in dataclasses.fields(SolverOptions)}
    geo, mesh_kw, solver_kw, settings = _split_cell_params(
        params, geo_fields, mesh_keys, solver_keys
    )
    geometry = CellGeometry(**geo)
    material = Material.preset(str(settings["material"]))
    policy = str(settings["on_solver_error"])
    if policy not in ("fail", "keep"):
        raise ValueError(f"cell_point: on_solver_error must be 'fail' or 'keep', got {policy!r}")
    t0 = time.perf_counter()
    fea_error = ""
    with _time_limit(float(settings["timeout_s"])):
        mesh = build_cell_mesh(geometry, **mesh_kw)
        try:
            curve = solve_cell(
                mesh,
                material,
                float(settings["eps_max"]),
                options=SolverOptions(**solver_kw),
                backward=bool(settings["backward"]),
                eps_min_backward=float(settings["eps_min_backward"]),
            )
        except CellSolveError as exc:
            partial = getattr(exc, "curve", None)
            if policy == "fail" or partial is None or partial.n < 4:
                raise
            curve, fea_error = partial, str(exc)
            logger.warning("cell point %s: keeping the partial curve: %s", params, exc)
    wall = time.perf_counter() - t0
    from fitting.features import curve_branch_features, cut_off_well, sweep_segments

    rec = fit_curve(curve).point_record()  # the envelope, its kinks and noise floor
    cut = cut_off_well(curve, float(rec["eps_s"])) if rec.get("bistable") else ""
    if cut:
        rec["bistable"] = False
        rec["reason"] = cut
        logger.warning("cell point %s: %s", params, cut)
    bf = curve_branch_features(curve)
    opened = bf.branch_minima.get(1)
    rec["open_eps_s"] = opened[0] if opened else math.nan
    rec["open_W_s"] = opened[1] if opened else math.nan
    rec["eps_cross"] = bf.crossings[0][0] if bf.crossings else math.nan
    # the fold: the forward sweep's last point before its first branch switch (after it
    # the sweep runs on the open branch); its end when it never switched
    fwd = sweep_segments(curve).get(0, np.zeros(0, dtype=int))
    i_fold = fwd[-1] if fwd.size else None
    rec["eps_fold"] = float(curve.eps_vol[i_fold]) if i_fold is not None else math.nan
    rec["W_fold"] = float(curve.W[i_fold]) if i_fold is not None else math.nan
    rec["hidden_open_well"] = bool(bf.hidden_open_well)
    rec["fea_complete"] = not fea_error
    if fea_error:
        rec["fea_error"] = fea_error
        rec["reason"] = f"FEA incomplete ({fea_error}); {rec.get('reason', '')}"
    rec["branches"] = bf.to_dict()
    rec["n_steps"] = int(curve.n)
    rec["n_elems"] = int(mesh.t.shape[1])
    rec["fea_wall_s"] = wall
    logger.info(
        "cell point %s: %s in %.1f s",
        params,
        "bistable" if rec["bistable"] else "monostable",
        wall,
    )
    return rec


_KIN_EPS = np.linspace(0.0, 0.36, 37)  # strains of the rigid-unit frustration curve


def kinematic_point(params: dict[str, Any]) -> dict[str, Any]:
    r"""Design-map record of the rigid-unit (pin) model of the cell: no FEA, ~0.1 s.

    Computes the hinge mismatch :math:`g(\varepsilon)` of
    :func:`cellfea.kinematics.frustration_curve` (pieces rigid, hinges pins) for
    ``cellfea.geometry.CellGeometry(**params)`` and runs it through
    :func:`~fitting.features.energy_features`: ``eps_s`` is the compatible open state
    (the FEA's open well sits near it), ``eps_b`` the strain of largest frustration.
    The "energies" ``W_b``, ``W_s``, ``barrier`` are values of ``g`` (a dimensionless
    mismatch), not Pa, and ``coeffs`` is empty: use it to check bistability and place
    eps_s over a map before running the FEA (DESIGN.md: "bistability must be designed
    in, and checked before any FEA").

    Parameters
    ----------
    params
        Geometry fields of ``CellGeometry`` [m].

    Returns
    -------
    dict
    """
    import dataclasses

    from cellfea.geometry import CellGeometry
    from cellfea.kinematics import frustration_curve

    fields = {f.name for f in dataclasses.fields(CellGeometry)}
    unknown = sorted(set(params) - fields)
    if unknown:
        raise ValueError(f"kinematic_point: unknown parameters {unknown}; known {sorted(fields)}")
    geometry = CellGeometry(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    )
    g, _ = frustration_curve(geometry.pattern(), _KIN_EPS, n_starts=4)
    from fitting.features import energy_features

    f = energy_features(_KIN_EPS, g)
    rec: dict[str, Any] = {
        k: (math.nan if v is None else v)
        for k, v in f.to_dict().items()
        if k not in ("domain", "reason")
    }
    rec["reason"] = f.reason
    rec["coeffs"] = []
    rec["units"] = "g (dimensionless mismatch), not Pa"
    return rec


kinematic_point.code_packages = ("cellfea", "fitting")  # type: ignore[attr-defined]
