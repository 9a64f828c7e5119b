r"""Point functions for design maps: ``params -> record`` of features and coefficients.

A point function takes the cell parameters of one grid point (a dict of floats, lengths
in m) and returns :meth:`fitting.fit.CurveFit.point_record`: the features of W(eps) (W
units, Pa), the fitted coefficients (chi units, Pa) and fit diagnostics. It must be a
module-level function so that process pools and Dask can ship it.

- :func:`cell_point`: the real thing: build the cell, mesh it, run the cell FEA forward
  (and backward from the open state) through :func:`cellfea.job.run_cell`, fit the lower
  envelope.
- :func:`analytic_point`: a closed-form family of double wells with the trends the paper
  reports for Fig. 2 (eps_s linear in a; W(eps_s) set by the hinge thickness c, nearly
  independent of a and b; the barrier closing as b grows, monostable beyond), sampled and
  run through the same feature extraction and fits. For tests, demos and benchmarks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from cellfea.curve import EnergyCurve
from cellfea.geom.geometry import CellGeometry
from cellfea.geom.kinematics import frustration_curve
from cellfea.geom.meshspec import MeshSpec
from cellfea.job import CellJob, SweepSpec, run_cell
from cellfea.materials.material import Material
from cellfea.solver.solve import SolverOptions
from fitting.features import curve_branch_features, cut_off_well, energy_features, sweep_segments
from fitting.fit import fit_curve, fit_energy_curve

__all__ = [
    "ANALYTIC_CHI_S",
    "GEO_FIELDS",
    "MAP_MESH_DEFAULTS",
    "IncompleteCurveError",
    "PointTimeoutError",
    "analytic_point",
    "analytic_well",
    "cell_job",
    "cell_point",
    "check_cell_settings",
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
# the design maps' own defaults where they differ from cellfea.job's (passed explicitly, so
# that maps computed before the one CellJob keep their numbers): the "ungraded" mesh preset
# of cellfea.geom.meshspec (hinges 0.25 c, far field 0.06 L, no corner refinement; the defaults
# of build_cell_mesh) and a forward sweep to 0.34, past the open well
MAP_MESH_DEFAULTS: dict[str, Any] = dataclasses.asdict(MeshSpec.preset("ungraded"))
_CELL_DEFAULTS: dict[str, Any] = {
    "material": "latex",  # cellfea.materials.material.Material preset
    "eps_max": 0.34,  # [-] end of the forward sweep, past the open well
    "backward": True,  # also sweep back from eps_max (the open branch)
    "eps_min_backward": 0.15,  # [-] end of the backward sweep: the open well of the
    # default cell family lies near 0.23 - 0.31; below 0.2 its open branch runs into contact
    "timeout_s": 0.0,  # [s] give up on a point after this long (0: never; main thread only)
    "on_solver_error": "fail",  # "fail": a solve that stops early fails the point; "keep":
    #                             its partial curve (e.g. the closed branch up to its fold)
}
GEO_FIELDS = frozenset(f.name for f in dataclasses.fields(CellGeometry))  # a point's geometry keys
_MESH_KEYS = frozenset(f.name for f in dataclasses.fields(MeshSpec))
_SOLVER_KEYS = frozenset(f.name for f in dataclasses.fields(SolverOptions))


class IncompleteCurveError(RuntimeError):
    """The cell solve stopped early and ``on_solver_error = "fail"`` (the default)."""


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


def _split(params: dict[str, Any]) -> tuple[dict[str, Any], ...]:
    """``(geometry, mesh, solver, settings)`` tables of flat point parameters.

    Raises ``ValueError`` naming an unknown key or a bad ``on_solver_error``.
    """
    geo: dict[str, Any] = {}
    mesh: dict[str, Any] = dict(MAP_MESH_DEFAULTS)
    solver: dict[str, Any] = {}
    settings = dict(_CELL_DEFAULTS)
    for k, v in params.items():
        if k in GEO_FIELDS:
            geo[k] = v
        elif k in settings:
            settings[k] = v
        elif k in _MESH_KEYS:
            mesh[k] = v
        elif k in _SOLVER_KEYS:
            solver[k] = v
        else:
            raise ValueError(
                f"cell_point: unknown parameter {k!r}; geometry fields are "
                f"{sorted(GEO_FIELDS)}, mesh settings {sorted(_MESH_KEYS)}, solver settings "
                f"{sorted(_SOLVER_KEYS)}, others {sorted(_CELL_DEFAULTS)}"
            )
    policy = settings["on_solver_error"]
    if policy not in ("fail", "keep"):
        raise ValueError(f"cell_point: on_solver_error must be 'fail' or 'keep', got {policy!r}")
    return geo, mesh, solver, settings


def _settings_job(mesh: dict[str, Any], solver: dict[str, Any], settings: dict[str, Any]
                  ) -> tuple[Material, MeshSpec, SolverOptions, SweepSpec, dict[str, Any]]:
    """Everything of a point's job but its geometry (``ValueError`` / ``TypeError``)."""
    material = Material.preset(str(settings["material"]))
    sweep = SweepSpec(
        eps_max=float(settings["eps_max"]),
        backward=bool(settings["backward"]),
        eps_min_backward=float(settings["eps_min_backward"]),
        handover=False,  # a map point records features, not mu: skip the shear solves
    )
    own = {"timeout_s": float(settings["timeout_s"]),
           "on_solver_error": settings["on_solver_error"]}
    return material, MeshSpec(**mesh), SolverOptions(**solver), sweep, own


def check_cell_settings(params: dict[str, Any]) -> None:
    """Check a cell point's parameters except its geometry, without running anything.

    Unknown keys, a material that is no preset, mesh and solver settings and the sweep
    (``eps_max``, ``eps_min_backward``) are checked as :func:`cell_job` builds them: a
    sweep calls this before any point, so that a typo in a config is bad input, not a
    grid of failed (and cached) points. The geometry is left to the point: its
    parameters are what a map sweeps, and a combination that does not exist is a
    failed point.

    Raises
    ------
    ValueError
        Naming the key and what is allowed (a ``TypeError`` of a wrongly typed value
        is raised as a ``ValueError`` naming the keys given).
    """
    _, mesh, solver, settings = _split(params)
    try:
        _settings_job(mesh, solver, settings)
    except TypeError as exc:
        keys = sorted(set(params) - GEO_FIELDS)
        raise ValueError(f"cell_point: a setting of the wrong type among {keys}: {exc}"
                         ) from exc


def cell_job(params: dict[str, Any]) -> tuple[CellJob, dict[str, Any]]:
    """The :class:`cellfea.job.CellJob` of a cell point, and the point's own settings.

    Parameters
    ----------
    params
        Flat parameters: geometry fields, mesh and solver settings, ``material``,
        ``eps_max``, ``backward``, ``eps_min_backward``, ``timeout_s``,
        ``on_solver_error`` (see :func:`cell_point`).

    Returns
    -------
    tuple
        The job (unset values: :data:`MAP_MESH_DEFAULTS` and ``_CELL_DEFAULTS``, then
        the :class:`~cellfea.job.CellJob` defaults) and ``{"timeout_s",
        "on_solver_error"}``.
    """
    geo, mesh, solver, settings = _split(params)
    material, mesh_spec, options, sweep, own = _settings_job(mesh, solver, settings)
    job = CellJob(geometry=CellGeometry.from_dict(geo), material=material, mesh=mesh_spec,
                  solver=options, sweep=sweep)
    return job, own


def cell_point(params: dict[str, Any]) -> dict[str, Any]:
    """Design-map record of the cell FEA at ``params``.

    Builds the :class:`cellfea.job.CellJob` of ``params`` (:func:`cell_job`), runs it
    (:func:`cellfea.job.run_cell`: mesh, forward and backward sweeps) and fits the lower
    envelope of the branches.

    Parameters
    ----------
    params
        Geometry fields (``L``, ``a``, ``b``, ``c``, ``d``, ``kerf``, ... in m; unset ones
        keep the :class:`~cellfea.geom.geometry.CellGeometry` defaults), mesh settings
        (``h_hinge``, ``h_max``, ... of :class:`~cellfea.geom.meshspec.MeshSpec`; unset:
        :data:`MAP_MESH_DEFAULTS`), solver options (``rtol``, ``d_eps_max``, ...) and
        ``material`` (a preset name), ``eps_max``, ``backward``, ``eps_min_backward``,
        ``timeout_s`` (give up after this long: the point is then recorded as failed;
        works in process-pool workers, not in threads), ``on_solver_error`` (``"fail"``,
        default: a solve that stops early fails the point, :class:`IncompleteCurveError`;
        ``"keep"``: the converged part of the curve (at least 4 points) is fitted and
        recorded with ``fea_complete = False``). Unknown keys raise.

    Returns
    -------
    dict
        :meth:`~fitting.fit.CurveFit.point_record` of the lower envelope plus the
        branches' own features (``open_eps_s``, ``open_W_s``: the open branch's minimum;
        ``eps_cross``: where the branches cross; ``eps_fold``, ``W_fold``: the forward
        branch's last point before it snaps (its end when it never does); ``hidden_open_well``;
        ``fea_complete``), ``n_steps``, ``fea_wall_s`` and ``n_elems``.
    """
    job, settings = cell_job(params)
    with _time_limit(settings["timeout_s"]):
        run = run_cell(job)
    if not run.complete:
        if settings["on_solver_error"] == "fail" or run.curve.n < 4:
            raise IncompleteCurveError(run.failure)
        logger.warning("cell point %s: keeping the partial curve: %s", params, run.failure)
    rec = _curve_record(run.curve, params)
    rec["fea_complete"] = run.complete
    if not run.complete:
        rec["fea_error"] = run.failure
        rec["reason"] = f"FEA incomplete ({run.failure}); {rec.get('reason', '')}"
    rec["n_steps"] = int(run.curve.n)
    rec["n_elems"] = int(run.mesh.t.shape[1])
    rec["fea_wall_s"] = run.wall_s
    logger.info(
        "cell point %s: %s in %.1f s",
        params,
        "bistable" if rec["bistable"] else "monostable",
        run.wall_s,
    )
    return rec


def _curve_record(curve: EnergyCurve, params: dict[str, Any]) -> dict[str, Any]:
    """The fit of the envelope plus the branches' own features (see :func:`cell_point`)."""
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
    rec["branches"] = bf.to_dict()
    return rec


_KIN_EPS = np.linspace(0.0, 0.36, 37)  # strains of the rigid-unit frustration curve


def kinematic_point(params: dict[str, Any]) -> dict[str, Any]:
    r"""Design-map record of the rigid-unit (pin) model of the cell: no FEA, ~0.1 s.

    Computes the hinge mismatch :math:`g(\varepsilon)` of
    :func:`cellfea.geom.kinematics.frustration_curve` (pieces rigid, hinges pins) for
    ``cellfea.geom.geometry.CellGeometry(**params)`` and runs it through
    :func:`~fitting.features.energy_features`: ``eps_s`` is the compatible open state
    (the FEA's open well sits near it), ``eps_b`` the strain of largest frustration.
    The "energies" ``W_b``, ``W_s``, ``barrier`` are values of ``g`` (a dimensionless
    mismatch), not Pa, and ``coeffs`` is empty: use it to check bistability and place
    eps_s over a map before running the FEA (bistability is designed in and checked
    before any FEA: docs/cell_design.md).

    Parameters
    ----------
    params
        Geometry fields of ``CellGeometry`` [m].

    Returns
    -------
    dict
    """
    unknown = sorted(set(params) - GEO_FIELDS)
    if unknown:
        raise ValueError(
            f"kinematic_point: unknown parameters {unknown}; known {sorted(GEO_FIELDS)}"
        )
    geometry = CellGeometry.from_dict(dict(params))
    g, _ = frustration_curve(geometry.pattern(), _KIN_EPS, n_starts=4)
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
