r"""Piecewise-linear isotropic hardening for J2 plasticity (see ``docs/plasticity.md``).

The flow stress :math:`\tau_y(\alpha)` is a table of the **Kirchhoff** Mises stress
:math:`q = \sqrt{3/2}\,|\operatorname{dev}\boldsymbol\tau|` against the equivalent plastic
(logarithmic) strain :math:`\alpha`, linear between the points and constant beyond the last.
Kirchhoff, because in the exponential-map formulation of :mod:`cellfea.materials.plasticity` the
Kirchhoff stress is the work conjugate of the logarithmic elastic strain, and the return map
is then exactly the small-strain radial return in principal log strains. In uniaxial stress
the Cauchy (true) stress differs by :math:`J = \exp((1 - 2\nu)\tau/E)` (plastic flow is
isochoric): 1.1 % at acetal's last point; :meth:`IsotropicHardening.from_uniaxial_cauchy`
converts a Cauchy table exactly for that test.

The plastic work (all of it dissipated, no stored cold work) has the closed form

.. math:: \Phi(\alpha) = \int_0^\alpha \tau_y(a)\,da ,

exact for the piecewise-linear table.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ACETAL_HARDENING_ALPHA", "ACETAL_HARDENING_TAU", "IsotropicHardening"]

logger = logging.getLogger(__name__)

# acetal (POM) after Jin et al. (2020), the table used by the Kochmann group
ACETAL_HARDENING_ALPHA = (  # equivalent plastic strain [-]
    0.0, 0.001133, 0.004183, 0.0080645, 0.012557, 0.020035, 0.030689, 0.038873,
    0.047114, 0.052610, 0.06083, 0.074477, 0.08799, 0.11457, 0.1276,
)  # fmt: skip
ACETAL_HARDENING_TAU = tuple(  # flow stress [Pa]
    1e6 * s
    for s in (
        40.62, 45.24, 52.62, 58.00, 61.87, 65.81, 69.19, 71.06,
        72.61, 73.54, 74.82, 76.74, 78.46, 81.58, 83.00,
    )
)  # fmt: skip


@dataclass(frozen=True)
class IsotropicHardening:
    """Flow stress table ``tau_y(alpha)``, piecewise linear, constant past the last point.

    Attributes
    ----------
    alpha
        Equivalent plastic strain at the points [-]: starts at 0, strictly increasing.
    tau_y
        Kirchhoff Mises flow stress at the points [Pa]: positive and non-decreasing
        (softening would make the local update non-unique and the cell problem
        mesh-dependent without a regularisation that samm does not have).

    Examples
    --------
    >>> h = IsotropicHardening(alpha=(0.0, 0.1), tau_y=(1.0, 2.0))
    >>> float(h.flow_stress(np.array(0.05))), float(h.flow_stress(np.array(1.0)))
    (1.5, 2.0)
    """

    alpha: tuple[float, ...]
    tau_y: tuple[float, ...]

    def __post_init__(self) -> None:
        a = np.asarray(self.alpha, dtype=float)
        t = np.asarray(self.tau_y, dtype=float)
        if a.ndim != 1 or a.size < 1:
            raise ValueError(f"IsotropicHardening: alpha must be a 1-D table, got {self.alpha!r}")
        if t.shape != a.shape:
            raise ValueError(
                f"IsotropicHardening: tau_y must have as many points as alpha "
                f"({a.size}), got {t.size}"
            )
        if not np.all(np.isfinite(a)) or a[0] != 0.0:
            raise ValueError(
                "IsotropicHardening: alpha must be finite and start at 0, "
                f"got alpha[0] = {float(a[0])!r}"
            )
        if np.any(np.diff(a) <= 0.0):
            k = int(np.argmax(np.diff(a) <= 0.0)) + 1
            raise ValueError(
                f"IsotropicHardening: alpha must be strictly increasing, "
                f"got alpha[{k}] = {float(a[k])!r} <= alpha[{k - 1}] = {float(a[k - 1])!r}"
            )
        if not (np.all(np.isfinite(t)) and np.all(t > 0.0)):
            raise ValueError(f"IsotropicHardening: tau_y must be finite and > 0 Pa, got {t}")
        if np.any(np.diff(t) < 0.0):
            k = int(np.argmax(np.diff(t) < 0.0)) + 1
            raise ValueError(
                f"IsotropicHardening: tau_y must be non-decreasing (no softening), "
                f"got tau_y[{k}] = {float(t[k])!r} < tau_y[{k - 1}] = {float(t[k - 1])!r}"
            )
        # tuples keep the dataclass hashable and its fields immutable
        object.__setattr__(self, "alpha", tuple(float(v) for v in a))
        object.__setattr__(self, "tau_y", tuple(float(v) for v in t))

    @classmethod
    def from_uniaxial_cauchy(
        cls, alpha: tuple[float, ...], sigma: tuple[float, ...], E: float, nu: float
    ) -> IsotropicHardening:
        r"""Table from a uniaxial *Cauchy* (true) stress curve, converted to Kirchhoff.

        In uniaxial stress the Hencky elastic strain has trace :math:`(1 - 2\nu)\tau/E` and
        plastic flow is isochoric, so :math:`\tau = J\sigma = \sigma\exp((1-2\nu)\tau/E)`;
        solved by fixed-point iteration (contraction factor ``(1 - 2 nu) tau / E << 1``).
        """
        s = np.asarray(sigma, dtype=float)
        tau = s.copy()
        for _ in range(50):
            tau = s * np.exp((1.0 - 2.0 * nu) * tau / E)
        return cls(alpha=tuple(alpha), tau_y=tuple(tau))

    @property
    def yield_stress(self) -> float:
        """Initial yield stress ``tau_y(0)`` [Pa]."""
        return self.tau_y[0]

    def _tables(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``(alpha_k, tau_k, H_k, Phi_k)``: points, segment slopes (0 past the last), work."""
        a = np.asarray(self.alpha)
        t = np.asarray(self.tau_y)
        H = np.append(np.diff(t) / np.diff(a), 0.0)
        Phi = np.concatenate([[0.0], np.cumsum(0.5 * (t[1:] + t[:-1]) * np.diff(a))])
        return a, t, H, Phi

    def _segment(self, alpha: NDArray) -> NDArray:
        """Index ``k`` of the segment ``[alpha_k, alpha_k+1)`` that holds ``alpha >= 0``."""
        return np.searchsorted(np.asarray(self.alpha), alpha, side="right") - 1

    def flow_stress(self, alpha: NDArray) -> NDArray:
        """``tau_y(alpha)`` [Pa], shape of ``alpha``."""
        a, t, H, _ = self._tables()
        k = self._segment(alpha)
        return t[k] + H[k] * (alpha - a[k])

    def slope(self, alpha: NDArray) -> NDArray:
        """Right slope ``d tau_y / d alpha`` [Pa] (0 past the last point)."""
        return self._tables()[2][self._segment(alpha)]

    def plastic_work(self, alpha: NDArray) -> NDArray:
        r"""Dissipated work :math:`\Phi(\alpha) = \int_0^\alpha \tau_y\,da` [Pa], exact."""
        a, t, H, Phi = self._tables()
        k = self._segment(alpha)
        da = alpha - a[k]
        return Phi[k] + t[k] * da + 0.5 * H[k] * da**2

    def radial_return(
        self, q_trial: NDArray, alpha_n: NDArray, three_G: float
    ) -> tuple[NDArray, NDArray]:
        r"""Plastic multiplier of the radial return, exact for the piecewise-linear table.

        Solves :math:`q^{tr} - 3G\,\Delta\gamma = \tau_y(\alpha_n + \Delta\gamma)` where
        :math:`q^{tr} > \tau_y(\alpha_n)`. The left side minus the right is strictly
        decreasing in :math:`a = \alpha_n + \Delta\gamma` and linear on every segment, so
        the segment is found by a sorted search and the root in closed form on it (no
        iteration, no tolerance).

        Parameters
        ----------
        q_trial
            Trial Mises stress [Pa], any shape.
        alpha_n
            Committed equivalent plastic strain, shape of ``q_trial``.
        three_G
            Three times the shear modulus [Pa].

        Returns
        -------
        tuple
            ``(dgamma, H)``: the increment of ``alpha`` (0 where ``q_trial`` is inside the
            yield surface) and the hardening slope of the segment at the end of the step.
        """
        a, t, H, _ = self._tables()
        # g(a) = 3 G a + tau_y(a) is strictly increasing and linear on every segment:
        # the root of g(a) = q_trial + 3 G alpha_n lies on the segment found by bisection
        g = three_G * a + t
        c = q_trial + three_G * alpha_n
        k = np.maximum(np.searchsorted(g, c, side="right") - 1, self._segment(alpha_n))
        dgamma = np.maximum(a[k] + (c - g[k]) / (three_G + H[k]) - alpha_n, 0.0)
        return dgamma, H[k]
