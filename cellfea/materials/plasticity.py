r"""Finite-strain J2 plasticity in plane stress: the integration-point kernel.

Formulation (Simo 1992, doi:10.1016/0045-7825(92)90170-O; de Souza Neto, Peric & Owen,
*Computational Methods for Plasticity*, 2008, ch. 14, doi:10.1002/9780470694626), derived in
``docs/plasticity.md``:

* multiplicative split :math:`\mathbf F = \mathbf F^e\mathbf F^p`, elastic left
  Cauchy-Green tensor :math:`\mathbf b^e = \mathbf F\,\mathbf C_p^{-1}\mathbf F^T`;
* Hencky elasticity :math:`\psi = \tfrac{K}{2}(\operatorname{tr}\boldsymbol\varepsilon^e)^2
  + G\,|\operatorname{dev}\boldsymbol\varepsilon^e|^2`,
  :math:`\boldsymbol\varepsilon^e = \tfrac12\ln\mathbf b^e`, Kirchhoff stress
  :math:`\boldsymbol\tau = \partial\psi/\partial\boldsymbol\varepsilon^e`;
* Mises yield :math:`q = \sqrt{3/2}\,|\operatorname{dev}\boldsymbol\tau| \le \tau_y(\alpha)`
  with the table of :mod:`cellfea.materials.hardening`, associative isochoric flow integrated by the
  exponential map: the return is the small-strain radial return in principal log strains;
* plane stress: :math:`\mathbf F_3 = \operatorname{diag}(\mathbf F, s)`; the out-of-plane
  stretch ``s`` solves :math:`\tau_{33} = 0` by a safeguarded Newton iteration in
  :math:`x = \ln s` around the return map, vectorised over all points.

The algorithmic stress is the derivative of the incremental energy
:math:`\psi(\mathbf F) + \Phi(\alpha_{n+1}) - \Phi(\alpha_n)` at fixed committed history, so
the consistent tangent is major-symmetric and the cell solver keeps its energy line search.
History is passed in and the updated history returned; nothing is mutated.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellfea.materials.hardening import (
    ACETAL_HARDENING_ALPHA,
    ACETAL_HARDENING_TAU,
    IsotropicHardening,
)
from cellfea.materials.isotropic import ACETAL_E, ACETAL_NU, LameConstants

__all__ = [
    "J2Material",
    "J2Response",
    "PlasticHistory",
    "j2_response",
]

logger = logging.getLogger(__name__)

_X_TOL = 1e-10  # Newton step on x = ln s after which one last step is taken [-]
_X_MAX_ITER = 60
_YIELD_STRAIN_RANGE = (1e-5, 0.2)  # admissible tau_y(0) / E [-]
_SQRT6 = np.sqrt(6.0)


@dataclass(frozen=True)
class J2Material(LameConstants):
    """Elastoplastic sheet: Hencky elasticity (E, nu) and J2 flow with a hardening table.

    Attributes
    ----------
    E
        Young's modulus [Pa], ``E > 0``.
    nu
        Poisson's ratio [-], ``-1 < nu < 0.5``.
    yield_stress
        Initial yield stress [Pa]; must equal ``hardening.tau_y[0]`` (relative 1e-9), and
        ``yield_stress / E`` must lie in [1e-5, 0.2] (catches a unit slip between MPa and
        Pa; past 0.2 the elastic strains are not small and a Hencky solid is no model).
    hardening
        Kirchhoff flow stress against equivalent plastic strain.
    name
        Label for provenance.
    model
        ``"j2-hencky"``.

    Examples
    --------
    >>> m = J2Material.acetal()
    >>> round(m.yield_stress / m.E, 5)
    0.01761
    """

    E: float
    nu: float
    yield_stress: float
    hardening: IsotropicHardening
    name: str = "user"
    model: str = "j2-hencky"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.E) and self.E > 0):
            raise ValueError(f"J2Material: E must be a finite value > 0 Pa, got E = {self.E!r}")
        if not (np.isfinite(self.nu) and -1.0 < self.nu < 0.5):
            raise ValueError(
                f"J2Material: nu must lie in the open range (-1, 0.5), got nu = {self.nu!r}"
            )
        if not (np.isfinite(self.yield_stress) and self.yield_stress > 0):
            raise ValueError(
                f"J2Material: yield_stress must be finite and > 0 Pa, got {self.yield_stress!r}"
            )
        t0 = self.hardening.tau_y[0]
        if abs(t0 - self.yield_stress) > 1e-9 * self.yield_stress:
            raise ValueError(
                f"J2Material: hardening.tau_y[0] = {t0!r} Pa must equal yield_stress = "
                f"{self.yield_stress!r} Pa"
            )
        lo, hi = _YIELD_STRAIN_RANGE
        if not lo <= self.yield_stress / self.E <= hi:
            raise ValueError(
                f"J2Material: the yield strain yield_stress / E must lie in [{lo}, {hi}], got "
                f"{self.yield_stress / self.E:.3e} (yield_stress = {self.yield_stress!r} Pa, "
                f"E = {self.E!r} Pa; both in Pa?)"
            )
        if self.model != "j2-hencky":
            raise ValueError(f"J2Material: model must be 'j2-hencky', got {self.model!r}")

    @property
    def K(self) -> float:
        """Bulk modulus ``E / (3 (1 - 2 nu))`` [Pa]."""
        return self.E / (3.0 * (1.0 - 2.0 * self.nu))

    @classmethod
    def acetal(cls) -> J2Material:
        """Acetal (POM): E = 2306 MPa, nu = 0.35, yield 40.62 MPa, Jin et al. (2020) table."""
        hard = IsotropicHardening(alpha=ACETAL_HARDENING_ALPHA, tau_y=ACETAL_HARDENING_TAU)
        return cls(
            E=ACETAL_E, nu=ACETAL_NU, yield_stress=hard.yield_stress, hardening=hard,
            name="acetal-j2",
        )  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-serialisable dictionary."""
        return {
            "E": self.E, "nu": self.nu, "yield_stress": self.yield_stress,
            "hardening": {"alpha": list(self.hardening.alpha),
                          "tau_y": list(self.hardening.tau_y), "measure": "kirchhoff"},
            "name": self.name, "model": self.model,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> J2Material:
        """Inverse of :meth:`to_dict`; a bad or missing field raises ``ValueError`` naming it.

        ``yield_stress`` defaults to ``hardening.tau_y[0]``, ``name`` to ``"user"``; a
        ``hardening.measure`` other than ``"kirchhoff"`` is refused (convert a Cauchy table
        with :meth:`cellfea.materials.hardening.IsotropicHardening.from_uniaxial_cauchy`).
        """
        for key in ("E", "nu", "hardening"):
            if key not in data:
                raise ValueError(f"J2Material: field {key!r} is missing in the material {data!r}")
        h = data["hardening"]
        if not isinstance(h, dict) or "alpha" not in h or "tau_y" not in h:
            raise ValueError(
                "J2Material: field 'hardening' must be a table {'alpha': [...], 'tau_y': [...]} "
                f"(equivalent plastic strain, Kirchhoff flow stress in Pa), got {h!r}"
            )
        if h.get("measure", "kirchhoff") != "kirchhoff":
            raise ValueError(
                f"J2Material: field 'hardening.measure' must be 'kirchhoff', got {h['measure']!r}"
            )
        vals = {}
        for key, raw in (
            ("E", data["E"]),
            ("nu", data["nu"]),
            ("hardening.alpha", h["alpha"]),
            ("hardening.tau_y", h["tau_y"]),
        ):
            try:
                vals[key] = (
                    tuple(float(v) for v in raw) if key.startswith("hardening") else float(raw)
                )
            except (TypeError, ValueError) as exc:
                raise ValueError(f"J2Material: field {key!r} must be numeric, got {raw!r}") from exc
        hard = IsotropicHardening(alpha=vals["hardening.alpha"], tau_y=vals["hardening.tau_y"])
        y = data.get("yield_stress", hard.yield_stress)
        return cls(
            E=vals["E"], nu=vals["nu"], yield_stress=float(y), hardening=hard,
            name=str(data.get("name", "user")), model=str(data.get("model", "j2-hencky")),
        )  # fmt: skip


@dataclass(frozen=True)
class PlasticHistory:
    r"""Committed history per integration point (a state: never mutated).

    Attributes
    ----------
    Cp_inv
        In-plane block of :math:`\mathbf C_p^{-1} = \mathbf F_p^{-1}\mathbf F_p^{-T}`,
        shape ``(2, 2, ...)``, symmetric positive definite. The out-of-plane component is
        ``1 / det(Cp_inv)`` (plastic incompressibility, kept exactly by the exponential
        map), and the mixed components vanish in plane stress.
    alpha
        Equivalent plastic strain, shape ``Cp_inv.shape[2:]`` [-].
    """

    Cp_inv: NDArray
    alpha: NDArray

    @classmethod
    def initial(cls, shape: tuple[int, ...]) -> PlasticHistory:
        """Virgin material (``Cp_inv = I``, ``alpha = 0``) at points of batch ``shape``."""
        eye = np.broadcast_to(np.eye(2).reshape((2, 2) + (1,) * len(shape)), (2, 2, *shape))
        return cls(Cp_inv=eye.copy(), alpha=np.zeros(shape))


@dataclass(frozen=True)
class J2Response:
    """Everything the kernel returns at a batch of points (see :func:`j2_response`).

    Attributes
    ----------
    P
        First Piola stress, in-plane block, ``(2, 2, ...)`` [Pa]; ``P33 = 0``.
    A
        Consistent tangent ``dP_iJ / dF_kL`` of the plane-stress problem,
        ``(2, 2, 2, 2, ...)`` [Pa]; ``None`` when not asked for.
    psi
        Stored (elastic) energy per reference volume ``(...)`` [Pa].
    dissipation
        Plastic work of the increment, ``Phi(alpha_n+1) - Phi(alpha_n) >= 0`` [Pa].
    history
        The updated history (commit it only if the step is accepted).
    s
        Out-of-plane stretch ``(...)`` [-].
    tau
        In-plane Kirchhoff stress ``(2, 2, ...)`` [Pa] (``tau33 = 0``).
    plastic
        Boolean ``(...)``: the point yields in this increment.
    """

    P: NDArray
    A: NDArray | None
    psi: NDArray
    dissipation: NDArray
    history: PlasticHistory
    s: NDArray
    tau: NDArray
    plastic: NDArray


def _eig_sym2(b: NDArray) -> tuple[NDArray, NDArray]:
    """Eigenvalues ``(2, ...)`` (descending) and eigenvectors ``n[a, i]`` of symmetric 2 x 2."""
    a, c, d = b[0, 0], 0.5 * (b[0, 1] + b[1, 0]), b[1, 1]
    r = np.hypot(0.5 * (a - d), c)
    b1 = 0.5 * (a + d) + r
    b2 = (a * d - c * c) / b1  # no cancellation when b1 >> b2
    phi = 0.5 * np.arctan2(c, 0.5 * (a - d))
    cs, sn = np.cos(phi), np.sin(phi)
    return np.stack([b1, b2]), np.stack([np.stack([cs, sn]), np.stack([-sn, cs])])


def _ln_ratio_over_diff(b1: NDArray, b2: NDArray) -> NDArray:
    r"""``theta = (eps_1 - eps_2) / (b_1 - b_2) = ln(b_1 / b_2) / (2 (b_1 - b_2))``, smooth."""
    t = (b1 - b2) / b2
    small = np.abs(t) < 1e-4
    ts = np.where(small, 1.0, t)
    series = 1.0 - t / 2.0 + t**2 / 3.0 - t**3 / 4.0  # log1p(t) / t, error t^4 / 5
    return 0.5 * np.where(small, series, np.log1p(ts) / ts) / b2


def _principal_return(e: NDArray, alpha_n: NDArray, mat: J2Material) -> dict[str, NDArray]:
    """Radial return in principal log strains ``e (3, ...)`` -> tau, D, dgamma, beta, psi."""
    K, G = mat.K, mat.mu
    tr = e.sum(axis=0)
    e_dev = e - tr / 3.0
    norm = np.sqrt(np.sum(e_dev**2, axis=0))
    q_tr = _SQRT6 * G * norm
    plastic = q_tr > mat.hardening.flow_stress(alpha_n)
    dgamma, H = mat.hardening.radial_return(q_tr, alpha_n, 3.0 * G)
    dgamma = np.where(plastic, dgamma, 0.0)
    q_safe = np.where(plastic, q_tr, 1.0)
    beta = np.where(plastic, 1.0 - 3.0 * G * dgamma / q_safe, 1.0)
    tau = K * tr + 2.0 * G * beta * e_dev
    N = e_dev / np.where(norm > 0.0, norm, 1.0)
    one = np.ones(3)
    I_dev = np.eye(3) - np.outer(one, one) / 3.0
    pad = (1,) * tr.ndim
    c_NN = np.where(plastic, 6.0 * G**2 * (dgamma / q_safe - 1.0 / (3.0 * G + H)), 0.0)
    D = (
        (K * np.outer(one, one)).reshape((3, 3, *pad))
        + 2.0 * G * beta * I_dev.reshape((3, 3, *pad))
        + c_NN * N[:, None] * N[None, :]
    )
    psi = 0.5 * K * tr**2 + G * beta**2 * norm**2
    return {"tau": tau, "D": D, "dgamma": dgamma, "beta": beta, "psi": psi, "plastic": plastic,
            "tr": tr, "e_dev": e_dev}  # fmt: skip


def _plane_stress_solve(ln_b: NDArray, ln_c33: NDArray, alpha_n: NDArray, mat: J2Material):
    """Newton on ``x = ln s`` for ``tau33 = 0`` around the return; bisection safeguard.

    ``tau33`` increases strictly with ``x`` (``D33 > 0``) and is smooth between the yield
    onset and the table points, so Newton converges quadratically after at most a few
    steps; a step that leaves the bracket of sign changes seen so far is replaced by
    bisection. Once every step is below ``_X_TOL`` one more Newton step is taken, which
    leaves ``x`` at round-off (``|dx| ~ 1e-20``).
    """
    lam, G = mat.lam, mat.mu
    e12 = 0.5 * ln_b
    x = -lam * (e12[0] + e12[1]) / (lam + 2.0 * G) - 0.5 * ln_c33  # elastic plane stress
    lo = np.full_like(x, -np.inf)
    hi = np.full_like(x, np.inf)
    polish = False
    for it in range(_X_MAX_ITER):
        out = _principal_return(np.stack([e12[0], e12[1], x + 0.5 * ln_c33]), alpha_n, mat)
        if polish:
            out["x"], out["iterations"] = x, it
            return out
        g, dg = out["tau"][2], out["D"][2, 2]
        step = g / dg
        done = ~(np.abs(step) >= _X_TOL)  # NaN (no admissible state) does not block
        if np.all(done):
            x, polish = x - np.where(np.isfinite(step), step, 0.0), True
            continue
        # g > 0 bounds the root from above, g < 0 from below
        hi = np.where(g > 0.0, np.minimum(hi, x), hi)
        lo = np.where(g < 0.0, np.maximum(lo, x), lo)
        x_new = x - step
        outside = ~((x_new > lo) & (x_new < hi)) & np.isfinite(lo) & np.isfinite(hi)
        x = np.where(done, x, np.where(outside, 0.5 * (lo + hi), x_new))
    logger.warning("j2_response: plane-stress Newton did not reach |dx| < %.0e", _X_TOL)
    out["x"], out["iterations"] = x, _X_MAX_ITER
    return out


def _inv2(F: NDArray) -> tuple[NDArray, NDArray]:
    J = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    return np.stack([np.stack([F[1, 1], -F[0, 1]]), np.stack([-F[1, 0], F[0, 0]])]) / J, J


def j2_response(
    F: NDArray, history: PlasticHistory, material: J2Material, tangent: bool = True
) -> J2Response:
    r"""Stress, consistent tangent, energies and updated history for one increment.

    The increment goes from the committed ``history`` (at the last accepted step) to the
    in-plane deformation gradient ``F``; the result depends on ``F`` and ``history`` only,
    so every Newton iterate, rejected step or cut-back starts again from the same committed
    history.

    Parameters
    ----------
    F
        In-plane deformation gradient, ``(2, 2, ...)``, ``det F > 0``.
    history
        Committed history with batch shape ``F.shape[2:]``.
    material
        The elastoplastic material.
    tangent
        Compute the consistent tangent (``False`` for energy-only evaluations).

    Returns
    -------
    J2Response
        ``P`` and ``A`` derive from the incremental energy ``psi + dissipation`` at fixed
        ``history``; NaN where ``det F <= 0``.

    Examples
    --------
    >>> m = J2Material.acetal()
    >>> r = j2_response(np.eye(2), PlasticHistory.initial(()), m)
    >>> float(np.abs(r.P).max()), float(r.psi), bool(r.plastic)
    (0.0, 0.0, False)
    """
    F = np.asarray(F, dtype=float)
    Cpi, alpha_n = history.Cp_inv, history.alpha
    if Cpi.shape != F.shape or alpha_n.shape != F.shape[2:]:
        raise ValueError(
            f"j2_response: history shapes Cp_inv {Cpi.shape}, alpha {alpha_n.shape} must "
            f"match F {F.shape} and its batch {F.shape[2:]}"
        )
    Finv, J = _inv2(F)
    with np.errstate(invalid="ignore", divide="ignore"):
        Finv = np.where(J > 0.0, Finv, np.nan)
        b = np.einsum("iK...,KL...,jL...->ij...", F, Cpi, F)
        bv, n = _eig_sym2(b)
        ln_c33 = -np.log(Cpi[0, 0] * Cpi[1, 1] - Cpi[0, 1] * Cpi[1, 0])
        out = _plane_stress_solve(np.log(bv), ln_c33, alpha_n, material)
    tau_p, beta, plastic = out["tau"], out["beta"], out["plastic"]
    E_a = n[:, :, None] * n[:, None, :]  # E_a[a, i, j] = n_a,i n_a,j
    tau = np.einsum("a...,aij...->ij...", tau_p[:2], E_a)
    P = np.einsum("ij...,Jj...->iJ...", tau, Finv)
    # updated history: b_e = sum exp(2 eps_e,a) n_a n_a, Cp_inv = F^-1 b_e F^-T
    eps_e = out["tr"] / 3.0 + beta * out["e_dev"][:2]
    be = np.einsum("a...,aij...->ij...", np.exp(2.0 * eps_e), E_a)
    Cpi_new = np.where(plastic, np.einsum("Ii...,ij...,Jj...->IJ...", Finv, be, Finv), Cpi)
    alpha = alpha_n + out["dgamma"]
    hard = material.hardening
    diss = np.where(plastic, hard.plastic_work(alpha) - hard.plastic_work(alpha_n), 0.0)
    bad = ~(J > 0.0)
    psi = np.where(bad, np.nan, out["psi"])
    diss = np.where(bad, np.nan, diss)
    A = None
    if tangent:
        A = _tangent(F, Finv, Cpi, bv, n, tau, out, material.mu)
    return J2Response(
        P=P, A=A, psi=psi, dissipation=diss,
        history=PlasticHistory(Cp_inv=Cpi_new, alpha=alpha), s=np.exp(out["x"]), tau=tau,
        plastic=plastic,
    )  # fmt: skip


def _tangent(F, Finv, Cpi, bv, n, tau, out, G: float) -> NDArray:
    r"""Consistent tangent with the out-of-plane stretch condensed.

    .. math::
        \frac{\partial\tau_{ij}}{\partial F_{kL}} = \sum_{a,b}\frac{\tilde D_{ab}}{b_b}
        n^a_i n^a_j\, n^b_k m^b_L + 2G\beta\theta\,(n^1_i n^2_j + n^2_i n^1_j)
        (n^1_k m^2_L + n^2_k m^1_L),
        \qquad A_{iJkL} = \frac{\partial\tau_{ij}}{\partial F_{kL}} F^{-1}_{Jj}
        - \tau_{ij}F^{-1}_{Jk}F^{-1}_{Lj},

    with :math:`\mathbf m^b = \mathbf C_p^{-1}\mathbf F^T\mathbf n^b`, the Schur complement
    :math:`\tilde D_{ab} = D_{ab} - D_{a3}D_{3b}/D_{33}` (plane stress) and
    :math:`\theta = (\varepsilon_1-\varepsilon_2)/(b_1-b_2)`.
    """
    D = out["D"]
    Dt = D[:2, :2] - D[:2, 2:3] * D[2:3, :2] / D[2, 2]
    m = np.einsum("KL...,jL...,aj...->aK...", Cpi, F, n)
    E_a = n[:, :, None] * n[:, None, :]
    nm = n[:, :, None] * m[:, None, :]  # nm[b, k, L] = n_b,k m_b,L
    dtau = np.einsum("ab...,aij...,bkL...->ijkL...", Dt / bv[None], E_a, nm)
    sym12 = n[0][:, None] * n[1][None, :] + n[1][:, None] * n[0][None, :]
    cross = n[0][:, None] * m[1][None, :] + n[1][:, None] * m[0][None, :]
    coef = 2.0 * G * out["beta"] * _ln_ratio_over_diff(bv[0], bv[1])
    dtau = dtau + coef * sym12[:, :, None, None] * cross[None, None]
    A = np.einsum("ijkL...,Jj...->iJkL...", dtau, Finv)
    return A - np.einsum("ij...,Jk...,Lj...->iJkL...", tau, Finv, Finv)


# --------------------------------------------------------------------------- solver hook
