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

import logging
import math
import time
from typing import Any

import numpy as np

from fitting.fit import fit_energy_curve

__all__ = ["ANALYTIC_CHI_S", "analytic_point", "analytic_well", "cell_point"]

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
    "mesh_size": None,  # [m] passed to the geometry if it takes one
}


def cell_point(params: dict[str, float]) -> dict[str, Any]:
    """Design-map record of the cell FEA at ``params``.

    Builds ``cellfea.geometry.CellGeometry(**geometry params)``, meshes it with
    ``cellfea.geometry.build_cell_mesh``, solves
    ``cellfea.solve.solve_cell(mesh, material, eps_max, backward=...)`` and fits the
    lower envelope of the curve's branches. Keys of ``params`` that are not geometry
    fields but in ``material``, ``eps_max``, ``backward``, ``mesh_size`` set the solve.

    Parameters
    ----------
    params
        Geometry fields (``L``, ``a``, ``b``, ``c``, ``d``, ... in m) and solve settings.

    Returns
    -------
    dict
        :meth:`~fitting.fit.CurveFit.point_record` plus ``n_steps`` and ``fea_wall_s``.

    Raises
    ------
    ImportError
        When ``cellfea.geometry`` (the mesher) is not available.
    """
    import dataclasses

    from cellfea.material import Material
    from cellfea.solve import solve_cell

    try:
        from cellfea.geometry import CellGeometry, build_cell_mesh
    except ImportError as exc:
        raise ImportError(
            "cell_point needs cellfea.geometry (CellGeometry, build_cell_mesh), "
            f"which is not available: {exc}"
        ) from exc

    settings = {**_CELL_DEFAULTS}
    geo_fields = {f.name for f in dataclasses.fields(CellGeometry)}
    geo: dict[str, Any] = {}
    for k, v in params.items():
        if k in geo_fields:
            geo[k] = v
        elif k in settings:
            settings[k] = v
        else:
            raise ValueError(
                f"cell_point: unknown parameter {k!r}; geometry fields are "
                f"{sorted(geo_fields)}, solve settings {sorted(settings)}"
            )
    if settings["mesh_size"] is not None and "mesh_size" in geo_fields:
        geo["mesh_size"] = settings["mesh_size"]
    geometry = CellGeometry(**geo)
    material = Material.preset(str(settings["material"]))
    t0 = time.perf_counter()
    mesh = build_cell_mesh(geometry)
    curve = solve_cell(
        mesh, material, float(settings["eps_max"]), backward=bool(settings["backward"])
    )
    wall = time.perf_counter() - t0
    eps, W = curve.lower_envelope()
    rec = fit_energy_curve(eps, W).point_record()
    rec["n_steps"] = int(curve.n)
    rec["fea_wall_s"] = wall
    logger.info(
        "cell point %s: %s in %.1f s", params, "bistable" if rec["bistable"] else "monostable", wall
    )
    return rec
