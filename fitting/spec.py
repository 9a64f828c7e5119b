r"""How a double well is fitted to a cell's energy curve: :class:`FitSpec`.

A fit of :math:`\chi = W / 3` (docs/conventions.md) to a curve computes the curve's
features, the paper's quartic through them, a least-squares fit, and optionally richer
fits with the features exact (:func:`fitting.fit.fit`). The specification says how the
least-squares fit is made and which of these is handed on to the continuum
(:attr:`fitting.fit.CurveFit.primary`):

``method = "features"``
    the paper's quartic through the barrier and the open well
    (:func:`fitting.fit.fit_quartic_to_features`);
``method = "lsq"``
    the least-squares fit of ``degree``: over the samples as they are
    (:func:`fitting.fit.fit_polynomial`), or with ``window`` on
    :math:`[\varepsilon_{min}, \varepsilon_{max}]` resampled on uniform strains with
    ``weight`` (:func:`fitting.fit.fit_window`); ``eps_max = None`` there means
    :math:`\varepsilon_s + (\varepsilon_s - \varepsilon_b)` of the curve's features, or
    the whole curve when it is monostable;
``method = "exact"``
    the first of ``extra_degrees``, least squares with chi and chi' = 0 imposed at
    eps_b and eps_s.

With ``fallback`` a missing fit (no quartic for a monostable curve, an inadmissible
least-squares polynomial) hands on the other one (quartic <-> least squares); without
it, a missing fit is a :class:`fitting.fit.FitError`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

__all__ = ["FIT_METHODS", "FIT_WEIGHTS", "FitSpec"]

FIT_METHODS = ("features", "lsq", "exact")
FIT_WEIGHTS = ("relative", "uniform")


@dataclass(frozen=True)
class FitSpec:
    """A frozen, validated fit specification (see the module docstring).

    Attributes
    ----------
    method
        ``"features"``, ``"lsq"`` or ``"exact"``: the fit handed on.
    degree
        Even degree of the least-squares fit (``>= 2``; ``>= 4`` with ``window``).
    window
        Least squares on a strain window resampled uniformly (:func:`fitting.fit.fit_window`)
        instead of over the samples as they are.
    eps_max
        Upper end of the window (``> 0``); ``None``: from the curve's features.
    weight
        Window weights, ``"relative"`` or ``"uniform"``.
    extra_degrees
        Degrees of the least-squares fits with the features exact (even, ``>= 6``; a
        degree that cannot meet the four conditions is reported in ``failures``).
    fallback
        Hand on the other fit when the method's is missing.

    Examples
    --------
    >>> s = FitSpec.from_dict({"method": "lsq", "degree": 8, "window": True})
    >>> s.weight, s.eps_max, FitSpec.from_dict(s.to_dict()) == s
    ('uniform', None, True)
    """

    method: str = "features"
    degree: int = 4
    window: bool = False
    eps_max: float | None = None
    weight: str = "uniform"
    extra_degrees: tuple[int, ...] = ()
    fallback: bool = True

    def __post_init__(self) -> None:
        if self.method not in FIT_METHODS:
            raise ValueError(f"method: one of {list(FIT_METHODS)}, got {self.method!r}")
        lo = 4 if self.window else 2
        if not _even_int(self.degree, lo):
            raise ValueError(f"degree: an even integer >= {lo}, got {self.degree!r}")
        if self.weight not in FIT_WEIGHTS:
            raise ValueError(f"weight: one of {list(FIT_WEIGHTS)}, got {self.weight!r}")
        if self.eps_max is not None:
            em = self.eps_max
            if isinstance(em, bool) or not isinstance(em, int | float) or not (
                math.isfinite(em) and em > 0
            ):
                raise ValueError(f"eps_max: a strain > 0 or None, got {em!r}")
            object.__setattr__(self, "eps_max", float(em))
        extra = tuple(self.extra_degrees)
        if not all(isinstance(d, int) and not isinstance(d, bool) and d > 0 for d in extra):
            raise ValueError(f"extra_degrees: positive integers, got {list(extra)}")
        object.__setattr__(self, "extra_degrees", extra)
        for name in ("window", "fallback"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: true or false, got {getattr(self, name)!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (every field)."""
        d = asdict(self)
        d["extra_degrees"] = list(self.extra_degrees)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FitSpec:
        """Inverse of :meth:`to_dict`; missing keys keep their defaults."""
        if not isinstance(data, dict):
            raise ValueError(f"fit spec: expected a dict, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"fit spec: unknown key(s) {unknown}; allowed keys are "
                             f"{sorted(known)}")
        kw = dict(data)
        if "extra_degrees" in kw:
            kw["extra_degrees"] = tuple(kw["extra_degrees"])
        return cls(**kw)


def _even_int(x: Any, lo: int) -> bool:
    return not isinstance(x, bool) and isinstance(x, int) and x >= lo and x % 2 == 0
