r"""Compressible neo-Hookean material in plane stress (S33 = 0 enforced exactly).

The three-dimensional stored energy per reference volume is

.. math::
    \psi_{3D}(\mathbf F_3) = \tfrac{\mu}{2}(I_1 - 3) - \mu \ln J + \tfrac{\lambda}{2}(\ln J)^2,
    \qquad I_1 = \operatorname{tr}(\mathbf F_3^T \mathbf F_3), \quad J = \det \mathbf F_3 .

In plane stress the sheet deforms as :math:`\mathbf F_3 = \operatorname{diag}(\mathbf F, s)`
with the in-plane deformation gradient :math:`\mathbf F` (2 x 2) and the out-of-plane
stretch :math:`s`. The condition :math:`S_{33} = 0`, i.e. :math:`\partial\psi_{3D}/\partial s
= 0`, reads

.. math:: g(x) = \mu (e^{2x} - 1) + \lambda (\ln J_2 + x) = 0, \qquad x = \ln s,
          \quad J_2 = \det \mathbf F ,

and is solved at every quadrature point by a vectorised Newton iteration (``g`` is convex in
``x``, so Newton converges monotonically after its first step). The plane-stress energy is
:math:`\psi(\mathbf F) = \psi_{3D}(\operatorname{diag}(\mathbf F, s(\mathbf F)))`. Because
:math:`\partial \psi_{3D}/\partial s = 0` at the solution, the first Piola stress is the
in-plane block at fixed ``s``, and the tangent follows by static condensation of ``s``:

.. math::
    P_{iJ} = \mu F_{iJ} + (\lambda L - \mu) F^{-1}_{Ji}, \qquad L = \ln(J_2 s),

    A_{iJkL} = \mu \delta_{ik}\delta_{JL} + \lambda^* F^{-1}_{Ji}F^{-1}_{Lk}
               + (\mu - \lambda L) F^{-1}_{Jk} F^{-1}_{Li},
    \qquad \lambda^* = \frac{2\mu s^2 \lambda}{2 \mu s^2 + \lambda}.

In the small-strain limit :math:`\lambda^* \to 2\mu\lambda/(2\mu + \lambda)`, the
plane-stress Lamé constant.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.materials.isotropic import ACETAL_E, ACETAL_NU, LATEX_E, LATEX_NU, LameConstants

if TYPE_CHECKING:
    from cellfea.materials.plasticity import J2Material

__all__ = [
    "PRESETS",
    "Material",
    "material_from_spec",
    "neo_hookean_P",
    "neo_hookean_psi",
    "neo_hookean_response",
    "neo_hookean_tangent",
    "out_of_plane_stretch",
]

logger = logging.getLogger(__name__)

# preset names: "acetal" is the elastoplastic (J2) acetal of cellfea.materials.plasticity, the
# neo-Hookean acetal of earlier samm versions is "acetal-elastic"
PRESETS = ("acetal", "acetal-elastic", "latex")

_S_TOL = 1e-14  # relative tolerance on g / (mu + |lam|) of the local plane-stress solve
_S_MAX_ITER = 60


@dataclass(frozen=True)
class Material(LameConstants):
    """Compressible neo-Hookean sheet material in plane stress.

    Attributes
    ----------
    E
        Young's modulus [Pa], ``E > 0``.
    nu
        Poisson's ratio [-], ``-1 < nu < 0.5``.
    name
        Label for provenance (``"acetal"``, ``"latex"``, ``"user"``).
    model
        Constitutive model; only ``"neo-hookean"`` exists.

    Examples
    --------
    >>> m = Material.acetal()
    >>> round(m.mu / 1e6, 3)
    854.074
    """

    E: float
    nu: float
    name: str = "user"
    model: str = "neo-hookean"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.E) and self.E > 0):
            raise ValueError(f"Material: E must be a finite value > 0 Pa, got E = {self.E!r}")
        if not (np.isfinite(self.nu) and -1.0 < self.nu < 0.5):
            raise ValueError(
                f"Material: nu must lie in the open range (-1, 0.5), got nu = {self.nu!r}"
            )
        if self.model != "neo-hookean":
            raise ValueError(f"Material: model must be 'neo-hookean', got {self.model!r}")

    @classmethod
    def acetal(cls) -> Material:
        """Elastic (neo-Hookean) acetal, E = 2.306 GPa, nu = 0.35: preset ``acetal-elastic``.

        Valid only below acetal's yield strain (1.76 %); ``Material.preset("acetal")`` is
        the elastoplastic model (:meth:`cellfea.materials.plasticity.J2Material.acetal`).
        """
        return cls(E=ACETAL_E, nu=ACETAL_NU, name="acetal")

    @classmethod
    def latex(cls) -> Material:
        """Natural latex rubber, E = 1.5 MPa, nu = 0.45."""
        return cls(E=LATEX_E, nu=LATEX_NU, name="latex")

    @classmethod
    def preset(cls, name: str) -> Material | J2Material:
        """Return the preset ``"acetal"``, ``"acetal-elastic"`` or ``"latex"``.

        ``"acetal"`` is the elastoplastic acetal (:class:`cellfea.materials.plasticity.J2Material`,
        Jin et al.'s hardening table), ``"acetal-elastic"`` the neo-Hookean one
        (:meth:`acetal`), ``"latex"`` neo-Hookean latex.
        """
        if name not in PRESETS:
            raise ValueError(f"Material.preset: name must be one of {list(PRESETS)}, got {name!r}")
        if name == "acetal":
            from cellfea.materials.plasticity import J2Material

            return J2Material.acetal()
        return cls.acetal() if name == "acetal-elastic" else cls.latex()

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-serialisable dictionary."""
        return {"E": self.E, "nu": self.nu, "name": self.name, "model": self.model}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Material | J2Material:
        """Inverse of :meth:`to_dict` (and of :meth:`materials.plasticity.J2Material.to_dict`).

        A dictionary with ``model = "j2-hencky"`` is an elastoplastic material.
        """
        if data.get("model") == "j2-hencky":
            from cellfea.materials.plasticity import J2Material

            return J2Material.from_dict(data)
        return cls(E=float(data["E"]), nu=float(data["nu"]), name=data["name"], model=data["model"])

    def psi(self, F: NDArray) -> NDArray:
        """Plane-stress energy density, see :func:`neo_hookean_psi`."""
        return neo_hookean_psi(F, self.mu, self.lam)

    def P(self, F: NDArray) -> NDArray:
        """First Piola stress, see :func:`neo_hookean_P`."""
        return neo_hookean_P(F, self.mu, self.lam)

    def tangent(self, F: NDArray) -> NDArray:
        """Tangent ``dP/dF``, see :func:`neo_hookean_tangent`."""
        return neo_hookean_tangent(F, self.mu, self.lam)


def material_from_spec(spec: str | Path | dict[str, Any]) -> Material | J2Material:
    """A material from a preset name, a JSON file of a material dictionary, or the dictionary.

    A dictionary with ``model = "j2-hencky"`` (or a ``hardening`` table) is elastoplastic
    (:meth:`cellfea.materials.plasticity.J2Material.from_dict`); else neo-Hookean with ``E``,
    ``nu``.
    Errors name the field (``ValueError``).

    >>> material_from_spec("latex").E
    1500000.0
    """
    if isinstance(spec, str) and spec in PRESETS:
        return Material.preset(spec)
    if isinstance(spec, (str, Path)):
        path = Path(spec)
        if path.suffix != ".json" or not path.is_file():
            raise ValueError(
                f"material: must be a preset {list(PRESETS)} or an existing .json file of a "
                f"material dictionary, got {str(spec)!r}"
            )
        try:
            spec = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"material: {path} is not valid JSON: {exc}") from exc
    if not isinstance(spec, dict):
        raise ValueError(f"material: must be a preset name or a dictionary, got {spec!r}")
    if spec.get("model") == "j2-hencky" or "hardening" in spec:
        from cellfea.materials.plasticity import J2Material

        return J2Material.from_dict({"model": "j2-hencky", **spec})
    for key in ("E", "nu"):
        if key not in spec:
            raise ValueError(f"material: field {key!r} is missing in {spec!r}")
    try:
        E, nu = float(spec["E"]), float(spec["nu"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"material: E and nu must be numbers, got {spec!r}") from exc
    return Material(E=E, nu=nu, name=str(spec.get("name", "user")),
                    model=str(spec.get("model", "neo-hookean")))  # fmt: skip


def _inv2(F: NDArray, J: NDArray) -> NDArray:
    return np.stack([np.stack([F[1, 1], -F[0, 1]]), np.stack([-F[1, 0], F[0, 0]])]) / J


def out_of_plane_stretch(J2: NDArray, mu: float, lam: float) -> NDArray:
    r"""Out-of-plane stretch ``s`` with S33 = 0 for in-plane area ratio ``J2``.

    Solves :math:`\mu (s^2 - 1) + \lambda \ln(J_2 s) = 0` for ``x = ln s`` by Newton.

    Parameters
    ----------
    J2
        In-plane Jacobian ``det F > 0``, any shape.
    mu, lam
        Lamé parameters [Pa].

    Returns
    -------
    NDArray
        ``s``, the shape of ``J2``; NaN where no root exists (``nu < 0`` under extreme
        compression), which the solver treats as an inadmissible state.

    Examples
    --------
    >>> float(out_of_plane_stretch(np.array(1.0), 1.0, 1.0))
    1.0
    """
    return np.exp(_log_stretch(np.log(np.asarray(J2, dtype=float)), mu, lam))


def _log_stretch(lnJ2: NDArray, mu: float, lam: float) -> NDArray:
    """``x = ln s`` from ``ln J2`` (see :func:`out_of_plane_stretch`)."""
    # linearised guess; g is convex in x, so after the first Newton step the iterates
    # decrease monotonically onto the (largest) root wherever g' > 0
    x = -lam * lnJ2 / (2.0 * mu + lam)
    if lam < 0.0:
        # g has its minimum at x_star; start right of it so Newton finds the largest root
        x_star = 0.5 * np.log(-lam / (2.0 * mu))
        x = np.maximum(x, x_star + 0.5)
        g_star = mu * np.expm1(2.0 * x_star) + lam * (lnJ2 + x_star)
        x = np.where(g_star > 0.0, np.nan, x)  # no plane-stress state exists
    scale = mu + abs(lam)
    for _ in range(_S_MAX_ITER):
        g = mu * np.expm1(2.0 * x) + lam * (lnJ2 + x)
        if np.all((np.abs(g) <= _S_TOL * scale) | np.isnan(g)):
            break
        x = x - g / (2.0 * mu * np.exp(2.0 * x) + lam)
    else:  # pragma: no cover - convex Newton always converges for admissible input
        logger.warning("out_of_plane_stretch: local Newton did not reach %.1e", _S_TOL)
    return x


def _kinematics(F: NDArray, mu: float, lam: float):
    """``(J2, x = ln s, L = ln(J2 s))`` computed without cancellation near ``F = I``."""
    H00, H11 = F[0, 0] - 1.0, F[1, 1] - 1.0
    a = H00 + H11 + H00 * H11 - F[0, 1] * F[1, 0]  # J2 - 1
    lnJ2 = np.log1p(a)
    x = _log_stretch(lnJ2, mu, lam)
    return 1.0 + a, a, lnJ2, x, lnJ2 + x


def neo_hookean_psi(F: NDArray, mu: float, lam: float) -> NDArray:
    r"""Stored energy per reference volume in plane stress.

    .. math:: \psi = \tfrac{\mu}{2}(\operatorname{tr}\mathbf F^T\mathbf F + s^2 - 3)
              - \mu \ln(J_2 s) + \tfrac{\lambda}{2} \ln^2(J_2 s)

    evaluated as :math:`\tfrac{\mu}{2}|\mathbf H|^2 - \mu \det\mathbf H
    + \mu (a - \ln(1 + a)) + \tfrac{\mu}{2}(e^{2x} - 1 - 2x) + \tfrac{\lambda}{2} L^2`
    with :math:`\mathbf H = \mathbf F - \mathbf I`, :math:`a = J_2 - 1`, :math:`x = \ln s`,
    so that every term is of second order and small strains keep full relative accuracy.

    Parameters
    ----------
    F
        In-plane deformation gradient, shape ``(2, 2, ...)``, ``det F > 0``.
    mu, lam
        Lamé parameters [Pa] (three-dimensional ``lam``).

    Returns
    -------
    NDArray
        psi, shape ``F.shape[2:]`` [Pa].

    Examples
    --------
    >>> float(neo_hookean_psi(np.eye(2), 1.0, 1.0))
    0.0
    """
    return _psi(F, mu, lam, _kinematics(F, mu, lam))


def _psi(F: NDArray, mu: float, lam: float, kin: tuple) -> NDArray:
    _, a, lnJ2, x, L = kin
    H00, H11 = F[0, 0] - 1.0, F[1, 1] - 1.0
    HH = H00**2 + H11**2 + F[0, 1] ** 2 + F[1, 0] ** 2
    detH = H00 * H11 - F[0, 1] * F[1, 0]
    return (
        0.5 * mu * HH
        - mu * detH
        + mu * (a - lnJ2)
        + 0.5 * mu * (np.expm1(2.0 * x) - 2.0 * x)
        + 0.5 * lam * L**2
    )


def neo_hookean_P(F: NDArray, mu: float, lam: float) -> NDArray:
    r"""First Piola stress :math:`P = \partial\psi/\partial F` in plane stress.

    .. math:: P_{iJ} = \mu F_{iJ} + (\lambda \ln(J_2 s) - \mu) F^{-1}_{Ji}

    Parameters
    ----------
    F
        Shape ``(2, 2, ...)``.
    mu, lam
        Lamé parameters [Pa].

    Returns
    -------
    NDArray
        P, shape ``F.shape`` [Pa].
    """
    return _P(F, mu, lam, _kinematics(F, mu, lam))


def _P(F: NDArray, mu: float, lam: float, kin: tuple) -> NDArray:
    J2, _, _, _, L = kin
    FinvT = np.swapaxes(_inv2(F, J2), 0, 1)
    return mu * F + (lam * L - mu) * FinvT


def neo_hookean_tangent(F: NDArray, mu: float, lam: float) -> NDArray:
    r"""Tangent :math:`A_{iJkL} = \partial P_{iJ}/\partial F_{kL}` with ``s`` condensed.

    Parameters
    ----------
    F
        Shape ``(2, 2, ...)``.
    mu, lam
        Lamé parameters [Pa].

    Returns
    -------
    NDArray
        A, shape ``(2, 2, 2, 2) + F.shape[2:]`` [Pa], major-symmetric.
    """
    return _A(F, mu, lam, _kinematics(F, mu, lam))


def _A(F: NDArray, mu: float, lam: float, kin: tuple) -> NDArray:
    J2, _, _, x, L = kin
    s = np.exp(x)
    Finv = _inv2(F, J2)  # Finv[J, i]
    lam_star = 2.0 * mu * s**2 * lam / (2.0 * mu * s**2 + lam)
    eye = np.eye(2)
    batch = F.shape[2:]
    A = mu * np.einsum("ik,JL->iJkL", eye, eye).reshape((2, 2, 2, 2) + (1,) * len(batch))
    A = A + lam_star * np.einsum("Ji...,Lk...->iJkL...", Finv, Finv)
    A = A + (mu - lam * L) * np.einsum("Jk...,Li...->iJkL...", Finv, Finv)
    return A


def neo_hookean_response(F: NDArray, mu: float, lam: float) -> tuple[NDArray, NDArray, NDArray]:
    """``(psi, P, A)``: the three functions above with one local solve for ``s``.

    The out-of-plane stretch is a local Newton solve; the element kernels need all three
    at once and share it (:func:`neo_hookean_psi`, :func:`neo_hookean_P`,
    :func:`neo_hookean_tangent`).
    """
    kin = _kinematics(F, mu, lam)
    return _psi(F, mu, lam, kin), _P(F, mu, lam, kin), _A(F, mu, lam, kin)


if TYPE_CHECKING:
    AnyMaterial = Material | J2Material
