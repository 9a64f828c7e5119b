r"""The samples a double well is fitted to: strains, energy densities, kinks, noise floor.

A cell FEA gives an :class:`cellfea.curve.EnergyCurve` of several branches (the closed
branch swept forward, the open branch swept backward). What the fits read from it is

- its lower envelope :math:`W(\varepsilon)` (``EnergyCurve.lower_envelope``), the
  energy density per reference volume [Pa] at the volumetric strains
  :math:`\varepsilon = \operatorname{tr}\varepsilon / 2` (docs/conventions.md);
- the crossings of the branches, which are the envelope's kinks
  (:func:`fitting.features.curve_kinks`);
- the envelope's noise floor: extrema shallower than ``min_depth`` are the steps contact
  events leave, not wells (:func:`fitting.features.envelope_min_depth`).

:class:`EnvelopeSamples` holds the four, derived once (:meth:`EnvelopeSamples.from_curve`,
or :meth:`EnvelopeSamples.from_table` for a plain ``eps, W`` table without kinks), and
:func:`fitting.fit.fit` fits them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve

__all__ = ["EnvelopeSamples"]


@dataclass(frozen=True)
class EnvelopeSamples:
    """Samples of a cell's energy density W(eps) with their kinks and noise floor.

    Attributes
    ----------
    eps
        Volumetric strains, finite and non-decreasing, shape ``(n,)``.
    W
        Energy density per reference volume at ``eps`` [Pa], finite, shape ``(n,)``.
    kinks
        Known kinks ``(eps, W)`` of the curve (the crossings of an FEA curve's branches),
        sorted by strain; empty for a table.
    min_depth
        Extrema pairs shallower than this [Pa] are sampling noise (``>= 0``).
    open_well
        The open well the cell stage found as an equilibrium (an FEA curve's
        ``homogenised["open_well"]``), which the features take instead of the interpolated
        one (:func:`fitting.features.exact_open_well`); ``None`` for a table.

    Examples
    --------
    >>> s = EnvelopeSamples.from_table([0.2, 0.0, 0.1], [4.0, 0.0, 1.0])
    >>> s.eps.tolist(), s.W.tolist(), s.kinks, s.min_depth
    ([0.0, 0.1, 0.2], [0.0, 1.0, 4.0], (), 0.0)
    """

    eps: NDArray
    W: NDArray
    kinks: tuple[tuple[float, float], ...] = ()
    min_depth: float = 0.0
    open_well: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        e = np.array(self.eps, dtype=float)
        w = np.array(self.W, dtype=float)
        if e.ndim != 1 or w.shape != e.shape:
            raise ValueError(
                f"eps, W: need two 1-d arrays of the same length, got shapes {e.shape} and "
                f"{w.shape}"
            )
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(w))):
            bad = int(np.sum(~(np.isfinite(e) & np.isfinite(w))))
            raise ValueError(f"eps, W: every sample must be finite, got {bad} non-finite")
        if e.size and np.any(np.diff(e) < 0.0):
            raise ValueError("eps: need non-decreasing strains (from_table sorts a table)")
        md = float(self.min_depth)
        if not (math.isfinite(md) and md >= 0.0):
            raise ValueError(f"min_depth: a finite energy density >= 0 [Pa], got {md}")
        kinks = tuple(sorted((float(k[0]), float(k[1])) for k in self.kinks))
        if not all(math.isfinite(a) and math.isfinite(b) for a, b in kinks):
            raise ValueError(f"kinks: need finite (eps, W) pairs, got {kinks}")
        e.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "eps", e)
        object.__setattr__(self, "W", w)
        object.__setattr__(self, "kinks", kinks)
        object.__setattr__(self, "min_depth", md)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.eps.size)

    @classmethod
    def from_curve(cls, curve: EnergyCurve) -> EnvelopeSamples:
        """The lower envelope of ``curve``'s branches, their crossings and its noise floor."""
        from fitting.features import curve_kinks, envelope_min_depth

        eps, W = curve.lower_envelope()
        return cls(eps, W, tuple(curve_kinks(curve)), envelope_min_depth(W),
                   open_well=(curve.homogenised or {}).get("open_well"))

    @classmethod
    def from_table(
        cls,
        eps: ArrayLike,
        W: ArrayLike,
        *,
        kinks: Sequence[Sequence[float]] = (),
        min_depth: float = 0.0,
    ) -> EnvelopeSamples:
        """Samples of a plain ``eps, W [Pa]`` table, sorted by strain (stable)."""
        e = np.asarray(eps, dtype=float).ravel()
        w = np.asarray(W, dtype=float).ravel()
        if e.shape != w.shape:
            raise ValueError(f"eps and W: need the same length, got {e.size} and {w.size}")
        order = np.argsort(e, kind="stable")
        return cls(e[order], w[order], tuple(tuple(k) for k in kinks), min_depth)

    def check_plausible(self, where: str = "curve") -> EnvelopeSamples:
        """``self`` if it looks like a cell's W(eps) table, else ``ValueError`` saying why.

        A user's table is read as ``eps_vol, W [Pa]``; this catches what fits quietly but
        means something else: at least 3 distinct strains; strains in ``(-1, 1)``
        (``eps_vol <= -1`` is a collapsed cell, and a column of thousands is an energy:
        the columns are then swapped); no strain given twice with different energies
        (the table would not be a function); ``W >= 0`` at the strain nearest 0 (the
        reference state stores no energy; a little noise, 1 % of max |W|, is allowed).
        """
        e, w = self.eps, self.W
        if np.unique(e).size < 3:
            raise ValueError(f"{where}: need at least 3 distinct strains, got {np.unique(e).size}")
        big = np.abs(e) >= 1.0
        if np.any(big):
            swapped = np.all(np.abs(w) < 1.0) and np.ptp(e) > 1.0
            hint = (" The columns look swapped: give eps_vol first, then W [Pa]." if swapped
                    else " Strains are dimensionless eps_vol (0.3 is 30 %), not percent.")
            raise ValueError(f"{where}: {int(big.sum())} strain(s) outside (-1, 1), e.g. "
                             f"{float(e[big][0]):g}.{hint}")
        same = np.diff(e) == 0.0
        if np.any(same & (np.diff(w) != 0.0)):
            k = int(np.flatnonzero(same & (np.diff(w) != 0.0))[0])
            raise ValueError(f"{where}: strain {float(e[k]):g} is given twice with different "
                             f"energies ({float(w[k]):g}, {float(w[k + 1]):g} Pa)")
        i0 = int(np.argmin(np.abs(e)))
        scale = float(np.max(np.abs(w)))
        if w[i0] < -0.01 * scale:
            raise ValueError(f"{where}: W = {float(w[i0]):g} Pa < 0 at eps = {float(e[i0]):g}, "
                             "the strain nearest 0: the reference state stores no energy "
                             "(shift W so that W(0) = 0)")
        return self

    def to_dict(self) -> dict[str, Any]:
        """The kinks and the noise floor (what a report says about the samples)."""
        return {"kinks": [list(k) for k in self.kinks], "min_depth": self.min_depth}
