"""Isotropic elastic constants: ``mu`` and ``lam`` from ``E`` and ``nu``, and the sheets' values.

Below both material models (:mod:`cellfea.materials.material`, neo-Hookean, and
:mod:`cellfea.materials.plasticity`, J2), which build on :class:`LameConstants`.
"""

from __future__ import annotations

__all__ = ["ACETAL_E", "ACETAL_NU", "LATEX_E", "LATEX_NU", "LameConstants"]

ACETAL_E = 2.306e9  # [Pa], Khajehtourian & Kochmann (2021)
ACETAL_NU = 0.35  # [-]
LATEX_E = 1.5e6  # [Pa], natural latex rubber
LATEX_NU = 0.45  # [-]


class LameConstants:
    """``mu`` and ``lam`` of an isotropic solid from its ``E`` and ``nu`` attributes."""

    E: float
    nu: float

    @property
    def mu(self) -> float:
        """Shear modulus ``E / (2 (1 + nu))`` [Pa]."""
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def lam(self) -> float:
        """Three-dimensional Lamé constant ``E nu / ((1 + nu)(1 - 2 nu))`` [Pa]."""
        return self.E * self.nu / ((1.0 + self.nu) * (1.0 - 2.0 * self.nu))
