r"""Elastic-limit check of a cell run: the largest strain or stress along the path, and where.

A hyperelastic cell is only as good as its material stays elastic. Each preset material
has an elastic limit (:func:`elastic_limit`, docs/homogenisation.md):

- ``acetal``: the von Mises Kirchhoff stress at the initial yield stress 40.62 MPa of the
  J2 model's acetal table (:meth:`cellfea.materials.plasticity.J2Material.acetal`), i.e. a uniaxial
  yield strain 40.62 / 2306 = 1.76 %;
- ``latex``: a largest principal engineering strain ``|lambda - 1|`` of 3 (stretch 4), where
  the neo-Hookean model leaves measured rubber behaviour (finite-extensibility
  stiffening sets in) although natural latex breaks only near 700 %.

:func:`elastic_limit_check` evaluates both measures at every quadrature point of every kept
state (:class:`cellfea.solver.states.PathStates`), reports the largest value of the material's
measure along the path with its strain, branch and region (the mesh's ``hinge<i>``
subdomain, else ``"block"``), and warns (``logging.WARNING``) when it exceeds the limit.
Elastoplastic materials (:class:`cellfea.materials.plasticity.J2Material`) are reported, never
warned about: yielding is their model.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.materials.material import out_of_plane_stretch

if TYPE_CHECKING:
    from cellfea.fe.problem import CellProblem
    from cellfea.solver.states import PathStates

__all__ = ["MEASURES", "ElasticLimit", "LimitReport", "elastic_limit", "elastic_limit_check"]

logger = logging.getLogger(__name__)

MEASURES = ("principal_strain", "von_mises_kirchhoff")
LATEX_STRAIN_LIMIT = 3.0  # [-] largest |lambda - 1| (docs/homogenisation.md)


@dataclass(frozen=True)
class ElasticLimit:
    """An elastic limit: ``measure`` (one of :data:`MEASURES`) may not exceed ``value``.

    ``value`` is dimensionless for ``principal_strain`` and in Pa for
    ``von_mises_kirchhoff``.
    """

    measure: str
    value: float
    source: str = ""

    def __post_init__(self) -> None:
        if self.measure not in MEASURES:
            raise ValueError(
                f"ElasticLimit: measure must be one of {MEASURES}, got {self.measure!r}"
            )
        if not (np.isfinite(self.value) and self.value > 0):
            raise ValueError(f"ElasticLimit: value must be finite and > 0, got {self.value!r}")


def elastic_limit(material: Any) -> ElasticLimit | None:
    """The preset limit of ``material`` by its ``name`` (None: unknown, no check).

    >>> from cellfea.materials.material import Material
    >>> elastic_limit(Material.latex()).value
    3.0
    """
    name = getattr(material, "name", "")
    if name.startswith("acetal"):
        from cellfea.materials.plasticity import J2Material

        tau_y = J2Material.acetal().yield_stress
        return ElasticLimit("von_mises_kirchhoff", tau_y, "acetal initial yield (J2 table)")
    if name == "latex":
        return ElasticLimit("principal_strain", LATEX_STRAIN_LIMIT, "neo-Hookean validity")
    return None


def _is_elastoplastic(material: Any) -> bool:
    return getattr(material, "model", "neo-hookean") != "neo-hookean"


def state_measures(problem: CellProblem, q: NDArray, eps: float) -> dict[str, NDArray]:
    """Both measures at every quadrature point, ``(n_elems, n_qp)`` each.

    ``principal_strain``: ``max |lambda_i - 1|`` over the in-plane principal stretches and
    the out-of-plane stretch ``s``; ``von_mises_kirchhoff``: of the Kirchhoff stress
    ``tau_i = mu (lambda_i^2 - 1) + lam ln(J2 s)`` (``tau_3 = 0``, plane stress) [Pa].
    """
    w_e = problem.fluctuation(q)[:, problem.edofs]
    F = problem.Fbar(eps)[:, :, None, None] + np.einsum("iae,aJeq->iJeq", w_e, problem.G)
    C00 = F[0, 0] ** 2 + F[1, 0] ** 2
    C11 = F[0, 1] ** 2 + F[1, 1] ** 2
    C01 = F[0, 0] * F[0, 1] + F[1, 0] * F[1, 1]
    half_tr, rad = 0.5 * (C00 + C11), np.sqrt(0.25 * (C00 - C11) ** 2 + C01**2)
    l1, l2 = np.sqrt(half_tr + rad), np.sqrt(np.maximum(half_tr - rad, 0.0))
    J2 = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    mat = problem.material
    mu, lam = mat.mu, mat.lam
    s = out_of_plane_stretch(J2, mu, lam)  # elastic plane stress (an estimate under plasticity)
    strain = np.maximum.reduce([np.abs(l1 - 1), np.abs(l2 - 1), np.abs(s - 1)])
    p = lam * np.log(J2 * s)
    t1, t2 = mu * (l1**2 - 1) + p, mu * (l2**2 - 1) + p
    return {"principal_strain": strain, "von_mises_kirchhoff": np.sqrt(t1**2 - t1 * t2 + t2**2)}


@dataclass(frozen=True)
class LimitReport:
    """The largest value of the limit's measure along a path, and where.

    Attributes
    ----------
    measure
        The measure reported (:data:`MEASURES`).
    limit
        The limit value (None: no limit known for the material).
    max_value
        Largest value over all states and quadrature points.
    eps, point, branch
        Strain, curve point index and branch of that state.
    region
        ``"hinge<i>"`` of the element (the mesh's ligament subdomains), else ``"block"``.
    element
        Element index.
    elastoplastic
        The material is elastoplastic (reported, never warned about).
    per_point
        The largest value at each state, ``(n,)``.
    """

    measure: str
    limit: float | None
    max_value: float
    eps: float
    point: int
    branch: int
    region: str
    element: int
    elastoplastic: bool
    per_point: NDArray

    @property
    def exceeded(self) -> bool:
        """The elastic limit is exceeded (never for an elastoplastic material)."""
        return self.limit is not None and not self.elastoplastic and self.max_value > self.limit

    @property
    def used(self) -> float | None:
        """The fraction of the elastic limit used, ``max_value / limit`` (0.695: 69.5 %).

        Below 1: elastic everywhere; None without a limit.
        """
        return None if self.limit is None else self.max_value / self.limit

    def message(self) -> str:
        """One line for the CLI."""
        if self.used is None:
            lim = "no limit known"
        else:
            lim = f"limit {self.limit:.4g}, {100 * self.used:.3g} % of it used"
        verdict = " EXCEEDED" if self.exceeded else ""
        return (
            f"elastic limit ({self.measure}): max {self.max_value:.4g} ({lim}){verdict} in "
            f"{self.region} at eps {self.eps:.5g} (branch {self.branch}, point {self.point})"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (``per_point`` as a list)."""
        return {
            "measure": self.measure,
            "limit": self.limit,
            "max_value": self.max_value,
            "eps": self.eps,
            "point": self.point,
            "branch": self.branch,
            "region": self.region,
            "element": self.element,
            "elastoplastic": self.elastoplastic,
            "exceeded": self.exceeded,
            "used": self.used,
            "per_point": np.asarray(self.per_point).tolist(),
        }


def _region(subdomains: dict[str, NDArray], element: int) -> str:
    for key in sorted(subdomains):
        if key.startswith("hinge") and key != "hinge" and np.any(subdomains[key] == element):
            return key
    return "block"


def elastic_limit_check(
    problem: CellProblem,
    states: PathStates,
    branch: NDArray | None = None,
    limit: ElasticLimit | None = None,
) -> LimitReport:
    """The largest strain or stress along the path of ``states``; warn past the limit.

    Parameters
    ----------
    problem
        The discretised cell of the solve.
    states
        The solve's states (``solve_cell(..., on_point=states)``).
    branch
        Branch label per state (e.g. ``curve.branch``); default all 0.
    limit
        Overrides :func:`elastic_limit` of the problem's material.

    Returns
    -------
    LimitReport
    """
    n = len(states)
    if n == 0:
        raise ValueError("elastic_limit_check: states is empty (pass solve_cell(on_point=...))")
    br = np.zeros(n, dtype=np.int64) if branch is None else np.asarray(branch, dtype=np.int64)
    if br.shape != (n,):
        raise ValueError(f"elastic_limit_check: branch must have shape ({n},), got {br.shape}")
    lim = limit if limit is not None else elastic_limit(problem.material)
    measure = lim.measure if lim is not None else "principal_strain"
    per_point, arg = np.zeros(n), np.zeros(n, dtype=np.int64)
    for i, (eps, q) in enumerate(zip(states.eps, states.q, strict=True)):
        v = np.max(state_measures(problem, q, eps)[measure], axis=1)
        arg[i] = int(np.argmax(v))
        per_point[i] = v[arg[i]]
    i = int(np.argmax(per_point))
    rep = LimitReport(
        measure=measure,
        limit=None if lim is None else float(lim.value),
        max_value=float(per_point[i]),
        eps=float(states.eps[i]),
        point=i,
        branch=int(br[i]),
        region=_region(problem.mesh.subdomains, int(arg[i])),
        element=int(arg[i]),
        elastoplastic=_is_elastoplastic(problem.material),
        per_point=per_point,
    )
    if rep.exceeded:
        logger.warning("%s", rep.message())
    else:
        logger.info("%s", rep.message())
    return rep
