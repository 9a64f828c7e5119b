r"""The double-well interaction energy chi(eps) consumed by the continuum.

.. math:: \chi(\varepsilon) = \sum_{k=2}^{n} c_k \varepsilon^k
          \quad\text{(the paper's quartic: } n = 4\text{)}

chi(0) = chi'(0) = 0 by construction: the closed (as-cut) state is the reference.
A bistable chi has, on eps > 0, a maximum at the barrier strain ``eps_b`` followed by
a second minimum at the open-state strain ``eps_s``. Units: chi in Pa (J/m^3),
strains dimensionless. The continuum stores ``Psi = 3 chi(eps_vol)`` in a
homogeneous state (docs/conventions.md, "chi = W / 3").
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DoubleWell",
    "DoubleWellError",
    "MonostableError",
    "OutsideDomainWarning",
    "WellFeatures",
]

SCHEMA = 1
_ROOT_IMAG_TOL = 1e-10  # relative imaginary part below which a root of chi' is real


class DoubleWellError(ValueError):
    """A polynomial that is not an admissible (double-)well energy."""


class MonostableError(DoubleWellError):
    """An admissible energy (bounded below, a well at eps = 0) without a second well.

    Raised by :class:`DoubleWell` unless ``allow_monostable``; catch it to accept a
    monostable polynomial (``allow_monostable=True``) and let every other
    :class:`DoubleWellError` through.
    """


class OutsideDomainWarning(UserWarning):
    """A fitted double well evaluated at strains outside the interval it was fitted on."""


@dataclass(frozen=True)
class WellFeatures:
    """Stationary points of chi on eps > 0.

    Attributes
    ----------
    eps_b, chi_b
        Barrier strain and chi there [Pa]; ``nan`` when monostable.
    eps_s, chi_s
        Open-state strain and chi there [Pa]; ``nan`` when monostable.
    barrier
        ``chi_b - chi_s``: the barrier seen from the open state [Pa] (the paper's
        ``chi(eps_b) - chi(eps_s)``); ``nan`` when monostable.
    bistable
        Whether the open well exists.
    """

    eps_b: float
    chi_b: float
    eps_s: float
    chi_s: float
    barrier: float
    bistable: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (``None`` for the missing features of a monostable well)."""

        def _f(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        return {
            "eps_b": _f(self.eps_b),
            "chi_b": _f(self.chi_b),
            "eps_s": _f(self.eps_s),
            "chi_s": _f(self.chi_s),
            "barrier": _f(self.barrier),
            "bistable": self.bistable,
        }


@dataclass(frozen=True)
class DoubleWell:
    r"""Polynomial double well :math:`\chi(\varepsilon) = \sum_k c_k \varepsilon^k`, k = 2..n.

    Parameters
    ----------
    coeffs
        ``(c2, c3, ..., cn)`` [Pa]. Three numbers give the paper's quartic.
    allow_monostable
        Accept a polynomial with a single well at eps = 0 (otherwise it is rejected).
    name
        Label used in plots and reports.
    fit
        How it was obtained (method, conditions, residuals, source); free-form JSON.
    domain
        Strain interval over which it was fitted, if any.
    handover
        What the cell hands the continuum besides chi, if known (``samm fit`` of a cell
        FEA curve): ``{"mu_closed", "mu_open"}`` [Pa] (Eq. 5's mu at the closed state and
        the open well, docs/homogenisation.md) and ``"L"`` [m] (the cell size, the
        continuum's ``[model] length``, docs/continuum_length.md). Written to JSON only
        when given; older files without it load with ``None``.

    Examples
    --------
    >>> dw = DoubleWell((585000.0, -3677630.0, 6041910.0))
    >>> round(dw.features.eps_s, 4), round(dw.features.chi_s, 1)
    (0.289, 2237.6)
    """

    coeffs: tuple[float, ...]
    allow_monostable: bool = False
    name: str = ""
    fit: dict[str, Any] = field(default_factory=dict, compare=False)
    domain: tuple[float, float] | None = None
    handover: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        c = tuple(float(x) for x in self.coeffs)
        object.__setattr__(self, "coeffs", c)
        if len(c) < 1:
            raise DoubleWellError("coeffs: need at least c2, got an empty list")
        if not all(math.isfinite(x) for x in c):
            raise DoubleWellError(f"coeffs: every coefficient must be finite, got {c}")
        while len(c) > 1 and c[-1] == 0.0:
            c = c[:-1]
        degree = len(c) + 1
        if c[0] <= 0.0:
            raise DoubleWellError(
                "coeffs: c2 must be > 0 so that the closed state eps = 0 is a well, "
                f"got c2 = {c[0]}"
            )
        if degree % 2 == 1 or c[-1] <= 0.0:
            raise DoubleWellError(
                f"coeffs: chi must be bounded below, i.e. of even degree with a positive leading "
                f"coefficient; got degree {degree} with leading coefficient {c[-1]}"
            )
        if self.domain is not None:
            lo, hi = (float(x) for x in self.domain)
            if not lo < hi:
                raise DoubleWellError(f"domain: need lo < hi, got {self.domain}")
            object.__setattr__(self, "domain", (lo, hi))
        feats = self._compute_features()
        object.__setattr__(self, "_features", feats)
        if not feats.bistable and not self.allow_monostable:
            raise MonostableError(
                f"coeffs {self.coeffs}: chi has no second well on eps > 0 (chi' has no "
                "positive maximum followed by a minimum), so the design is monostable; "
                "pass allow_monostable=True (scene key 'monostable = true') to accept it"
            )

    # -- construction ----------------------------------------------------------------
    @classmethod
    def quartic(cls, c2: float, c3: float, c4: float, **kwargs: Any) -> DoubleWell:
        """The paper's form ``c2 e^2 + c3 e^3 + c4 e^4`` [Pa]."""
        return cls((c2, c3, c4), **kwargs)

    # -- evaluation (vectorised) -------------------------------------------------------
    @property
    def powers(self) -> NDArray:
        """Exponents ``(2, 3, ..., n)``."""
        return np.arange(2, len(self.coeffs) + 2)

    def chi(self, eps: ArrayLike) -> NDArray:
        """chi(eps) [Pa], any shape."""
        e = np.asarray(eps, dtype=float)
        out = np.zeros_like(e)
        for ck in reversed(self.coeffs):
            out = (out + ck) * e
        return out * e

    def dchi(self, eps: ArrayLike) -> NDArray:
        """chi'(eps) [Pa], any shape."""
        e = np.asarray(eps, dtype=float)
        out = np.zeros_like(e)
        for k, ck in zip(reversed(self.powers), reversed(self.coeffs), strict=True):
            out = out * e + k * ck
        return out * e

    def d2chi(self, eps: ArrayLike) -> NDArray:
        """chi''(eps) [Pa], any shape."""
        e = np.asarray(eps, dtype=float)
        out = np.zeros_like(e)
        for k, ck in zip(reversed(self.powers), reversed(self.coeffs), strict=True):
            out = out * e + k * (k - 1) * ck
        return out

    def check_domain(self, eps: ArrayLike, *, stacklevel: int = 2) -> bool:
        """Warn (:class:`OutsideDomainWarning`) if any ``eps`` lies outside ``domain``.

        ``chi`` itself never checks (it runs inside the continuum's Newton loop); call this
        once on the strains a simulation reaches.

        Parameters
        ----------
        eps
            Strains, any shape.
        stacklevel
            Passed on to :func:`warnings.warn`.

        Returns
        -------
        bool
            ``True`` when every strain lies inside ``domain`` (or no domain is set).
        """
        if self.domain is None:
            return True
        e = np.asarray(eps, dtype=float)
        if e.size == 0:
            return True
        lo, hi = self.domain
        e_min, e_max = float(np.min(e)), float(np.max(e))
        if e_min >= lo and e_max <= hi:
            return True
        warnings.warn(
            f"DoubleWell {self.name or ''}: strains [{e_min:.4g}, {e_max:.4g}] reach outside "
            f"the fitted domain [{lo:.4g}, {hi:.4g}]; the polynomial is extrapolated there",
            OutsideDomainWarning,
            stacklevel=stacklevel,
        )
        return False

    # -- features ----------------------------------------------------------------------
    @property
    def features(self) -> WellFeatures:
        """Barrier and open well (computed once, at construction)."""
        return self._features  # type: ignore[attr-defined, no-any-return]

    @property
    def bistable(self) -> bool:
        """Whether chi has an open well on eps > 0."""
        return self.features.bistable

    @property
    def eps_open(self) -> float:
        """The strain of the state a structure starts in: eps_s, or 0 when monostable."""
        f = self.features
        return f.eps_s if f.bistable else 0.0

    def stationary_points(self) -> NDArray:
        """Real roots of chi'(e)/e, sorted (eps = 0 itself is always stationary)."""
        # chi'(e)/e = sum_k k c_k e^(k-2); numpy.roots wants the highest power first
        poly = [k * ck for k, ck in zip(self.powers, self.coeffs, strict=True)][::-1]
        if len(poly) == 1:
            return np.empty(0)
        roots = np.roots(poly)
        scale = np.maximum(np.abs(roots), 1.0)
        real = roots[np.abs(roots.imag) <= _ROOT_IMAG_TOL * scale].real
        return np.sort(real)

    def _compute_features(self) -> WellFeatures:
        pos = [r for r in self.stationary_points() if r > 0.0]
        # Walk right from the closed well: the first maximum and the minimum after it.
        for i, r in enumerate(pos):
            if self.d2chi(r) < 0.0:
                mins = [s for s in pos[i + 1 :] if self.d2chi(s) > 0.0]
                if mins:
                    eb, es = float(r), float(mins[0])
                    cb, cs = float(self.chi(eb)), float(self.chi(es))
                    return WellFeatures(eb, cb, es, cs, cb - cs, True)
                break
        nan = float("nan")
        return WellFeatures(nan, nan, nan, nan, nan, False)

    def describe(self) -> str:
        """One line: coefficients and features."""
        f = self.features
        cs = ", ".join(f"{c:.6g}" for c in self.coeffs)
        if not f.bistable:
            return f"DoubleWell({cs}) Pa: monostable"
        return (
            f"DoubleWell({cs}) Pa: eps_b = {f.eps_b:.5f}, chi_b = {f.chi_b:.1f} Pa, "
            f"eps_s = {f.eps_s:.5f}, chi_s = {f.chi_s:.1f} Pa, barrier = {f.barrier:.1f} Pa"
        )

    # -- JSON ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dictionary (features included for readers; recomputed on load)."""
        return {
            "schema": SCHEMA,
            "kind": "polynomial",
            "powers": [int(p) for p in self.powers],
            "coeffs": list(self.coeffs),
            "allow_monostable": self.allow_monostable,
            "name": self.name,
            "domain": None if self.domain is None else list(self.domain),
            "features": self.features.to_dict(),
            "fit": self.fit,
            **({} if self.handover is None else {"handover": dict(self.handover)}),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DoubleWell:
        """Inverse of :meth:`to_dict`; refuses an unknown schema or kind, or no coefficients."""
        if not isinstance(data, dict):
            raise DoubleWellError(f"expected a JSON object, got {type(data).__name__}")
        co = data.get("coeffs")
        if not isinstance(co, list) or not all(
                isinstance(c, int | float) and not isinstance(c, bool) for c in co):
            raise DoubleWellError(f"coeffs: expected a list of numbers [Pa], got {co!r}")
        if data.get("schema") != SCHEMA:
            raise DoubleWellError(f"schema: expected {SCHEMA}, got {data.get('schema')!r}")
        if data.get("kind", "polynomial") != "polynomial":
            raise DoubleWellError(f"kind: expected 'polynomial', got {data.get('kind')!r}")
        powers = list(data.get("powers", range(2, len(data["coeffs"]) + 2)))
        if powers != list(range(2, len(data["coeffs"]) + 2)):
            raise DoubleWellError(f"powers: expected 2, 3, ..., n, got {powers}")
        dom = data.get("domain")
        return cls(
            tuple(data["coeffs"]),
            allow_monostable=bool(data.get("allow_monostable", False)),
            name=str(data.get("name", "")),
            fit=dict(data.get("fit", {})),
            domain=None if dom is None else (float(dom[0]), float(dom[1])),
            handover=None if data.get("handover") is None else dict(data["handover"]),
        )

    def save(self, path: str | Path) -> None:
        """Write standard JSON to ``path`` (non-finite numbers in ``fit`` become null)."""
        from core.jsonio import write_json

        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> DoubleWell:
        """Read JSON written by :meth:`save`."""
        return cls.from_dict(json.loads(Path(path).read_text()))
