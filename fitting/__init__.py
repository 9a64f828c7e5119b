"""fitting: from energy curves W(eps_vol) to the double well chi(eps), and design maps."""

from fitting.double_well import DoubleWell, DoubleWellError, WellFeatures

__all__ = ["DoubleWell", "DoubleWellError", "WellFeatures"]
