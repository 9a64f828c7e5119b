"""fitting: from energy curves W(eps_vol) to the double well chi(eps), and design maps.

The one fit of a curve is :func:`fitting.fit.fit` ``(samples, spec)`` (not re-exported
here: the name ``fitting.fit`` stays the module).
"""

from fitting.design_map import Axis, DesignMap, InverseMatch, LocalExecutor, axis, sweep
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
    "Axis",
    "BranchFeatures",
    "CurveFeatures",
    "CurveFit",
    "DesignMap",
    "DoubleWell",
    "DoubleWellError",
    "EnvelopeSamples",
    "FeatureReason",
    "FitError",
    "FitResult",
    "FitSpec",
    "InverseMatch",
    "LocalExecutor",
    "MonostableError",
    "OutsideDomainWarning",
    "W_from_chi",
    "WellFeatures",
    "axis",
    "branch_features",
    "chi_from_W",
    "curve_features",
    "energy_features",
    "fit_curve",
    "fit_energy_curve",
    "fit_polynomial",
    "fit_quartic_to_features",
    "fit_window",
    "sweep",
]
