r"""How a double well is fitted to a cell's energy curve: :class:`FitSpec`.

A fit of :math:`\chi = W / 3` (docs/conventions.md) to a curve computes the curve's
features, the paper's quartic through them, a least-squares fit, and optionally richer
fits with the features exact (:func:`fitting.fit.fit`). The specification says how the
least-squares fit is made and which of these is handed on to the continuum
(:attr:`fitting.fit.CurveFit.primary`):

``method = "auto"`` (the default)
    every candidate below is fitted and measured on the curve
    (:mod:`fitting.candidates`: barrier strain and height seen from the open well, open
    well's strain and level, rms over the window); the one handed on is the admissible
    candidate within ``tolerance`` (relative, on the barrier height from the open well
    and on the open-well strain) with the smallest rms. None within it is a
    :class:`fitting.fit.FitError` that lists every candidate and why;
``method = "features"``
    the paper's quartic through the barrier and the open well
    (:func:`fitting.fit.fit_quartic_to_features`);
``method = "lsq"``
    the least-squares fit of ``degree``: with ``window`` (the default) on
    :math:`[\varepsilon_{min}, \varepsilon_{max}]` resampled on uniform strains with
    ``weight`` (:func:`fitting.fit.fit_window`), else over the samples as they are
    (:func:`fitting.fit.fit_polynomial`); ``eps_max = None`` means
    :math:`\varepsilon_s + (\varepsilon_s - \varepsilon_b)` of the curve's features, or
    the whole curve when it is monostable;
``method = "exact"``
    the shape-constrained polynomial with the open well and the barrier height exact
    (:func:`fitting.constrained.fit_shape_constrained`), of the degree in
    ``extra_degrees`` (default :data:`fitting.constrained.EXACT_DEGREES`) with the
    smallest rms; ``barrier_at`` says whether its barrier strain is the curve's or
    chosen by least squares.

A method other than ``auto`` hands on its fit when it is admissible (a warning when it
misses the tolerance); when it is not, that is a :class:`fitting.fit.FitError` naming
the fit ``auto`` would choose, or, with ``fallback``, the ``auto`` choice with a warning
naming both. A monostable curve is a :class:`fitting.fit.FitError` unless
``allow_monostable`` (then the least-squares fit, monostable, is handed on).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["BARRIER_AT", "FIT_METHODS", "FIT_WEIGHTS", "FitSpec", "check_fit_strains"]

FIT_METHODS = ("auto", "features", "lsq", "exact")
BARRIER_AT = ("free", "curve")
FIT_WEIGHTS = ("relative", "uniform")


@dataclass(frozen=True)
class FitSpec:
    """A frozen, validated fit specification (see the module docstring).

    Attributes
    ----------
    method
        ``"auto"``, ``"features"``, ``"lsq"`` or ``"exact"``: the fit handed on.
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
        Degrees of the fits with the features exact (even, ``>= 6``; default: those of
        :data:`fitting.constrained.EXACT_DEGREES` for ``auto`` and ``exact``); a degree
        that cannot meet the conditions is reported in ``failures``.
    fallback
        Hand on the ``auto`` choice, with a warning naming both, when the method's fit
        is not admissible (default: an error).
    tolerance
        Relative tolerance on the barrier height from the open well and on the open-well
        strain (``0 < tolerance < 1``).
    allow_monostable
        Hand on a monostable least-squares fit of a monostable curve.
    barrier_at
        ``"free"`` or ``"curve"``: the exact fit's barrier strain.

    Examples
    --------
    >>> s = FitSpec.from_dict({"method": "lsq", "degree": 8})
    >>> s.window, s.weight, s.eps_max, FitSpec.from_dict(s.to_dict()) == s
    (True, 'relative', None, True)
    """

    method: str = "auto"
    degree: int = 8
    window: bool = True
    eps_max: float | None = None
    weight: str = "relative"
    extra_degrees: tuple[int, ...] = ()
    fallback: bool = False
    tolerance: float = 0.05
    allow_monostable: bool = False
    barrier_at: str = "free"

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
        if not all(_even_int(d, 6) for d in extra):
            raise ValueError(f"extra_degrees: even integers >= 6, got {list(extra)}")
        object.__setattr__(self, "extra_degrees", extra)
        tol = self.tolerance
        if isinstance(tol, bool) or not isinstance(tol, int | float) or not 0.0 < tol < 1.0:
            raise ValueError(f"tolerance: a fraction in (0, 1), got {tol!r}")
        if self.barrier_at not in BARRIER_AT:
            raise ValueError(f"barrier_at: one of {list(BARRIER_AT)}, got {self.barrier_at!r}")
        for name in ("window", "fallback", "allow_monostable"):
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


def check_fit_strains(eps: ArrayLike, where: str = "eps_vol") -> None:
    """Raise ``ValueError`` unless the strains ``eps`` reach above 0, where a well is fitted.

    The double well is fitted from the closed state (``eps_vol = 0``) to past the open
    well (``eps_s > 0``); a fit's window ends at ``eps_max > 0`` (given, or from the
    curve's features, or the largest strain of a monostable curve). A table whose
    strains are all ``<= 0`` (a cell compressed, or a column of the wrong sign) has no
    part there: the message names ``where`` (the input) and the range allowed.

    >>> check_fit_strains([-0.3, -0.2, -0.1], "table.csv: eps_vol")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: table.csv: eps_vol: every strain is <= 0 (the largest is -0.1); a double ...
    """
    e = np.asarray(eps, dtype=float).ravel()
    if e.size and not np.any(e > 0.0):
        raise ValueError(
            f"{where}: every strain is <= 0 (the largest is {float(np.max(e)):g}); a double "
            "well is fitted on 0 <= eps_vol < 1, from the closed state at 0 to past the open "
            "well eps_s > 0: give strains above 0 (eps_vol > 0 opens the cell; check the "
            "column's sign)")
