"""fitting: from energy curves W(eps_vol) to the double well chi(eps).

The one fit of a curve is :func:`fitting.fit.fit` ``(samples, spec)`` (not re-exported
here: the name ``fitting.fit`` stays the module).

Only the curve -> well half: it needs neither the cell FEA nor a solver (the continuum
model imports :class:`DoubleWell` from here). Design maps, which run the cell FEA, are
the subpackage :mod:`fitting.maps` (``from fitting.maps import DesignMap, sweep``).
"""

from fitting.double_well import (
    DoubleWell,
    DoubleWellError,
    MonostableError,
    OutsideDomainWarning,
    WellFeatures,
)
from fitting.features import (
    BranchFeatures,
    CurveFeatures,
    FeatureReason,
    branch_features,
    curve_features,
    energy_features,
)
from fitting.fit import (
    CHI_PER_W,
    CurveFit,
    FitError,
    FitResult,
    W_from_chi,
    chi_from_W,
    fit_curve,
    fit_energy_curve,
    fit_polynomial,
    fit_quartic_to_features,
    fit_window,
)
from fitting.samples import EnvelopeSamples
from fitting.spec import FitSpec

__all__ = [
    "CHI_PER_W",
    "BranchFeatures",
    "CurveFeatures",
    "CurveFit",
    "DoubleWell",
    "DoubleWellError",
    "EnvelopeSamples",
    "FeatureReason",
    "FitError",
    "FitResult",
    "FitSpec",
    "MonostableError",
    "OutsideDomainWarning",
    "W_from_chi",
    "WellFeatures",
    "branch_features",
    "chi_from_W",
    "curve_features",
    "energy_features",
    "fit_curve",
    "fit_energy_curve",
    "fit_polynomial",
    "fit_quartic_to_features",
    "fit_window",
]
