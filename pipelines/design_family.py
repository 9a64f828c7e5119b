r"""Design families of ``samm design``: one number per well, and the well it stands for.

An optimiser needs one number per design; a scene's designs are polynomials. A family
turns a number (the *value* of a design variable) into a double well and back:

:class:`QuarticFamily` (``[family] kind = "quartic"``, the default)
    the paper's quartic through a barrier point and an open well, the value its
    open-state energy :math:`\chi(\varepsilon_s)` [Pa]. Linear in the value, so a
    grading's coefficient blend of two members is a member.
:class:`MapFamily` (``[family] kind = "map"``)
    the wells of a design map's cells along one line of the map (``at`` one value of one
    axis, the other, ``vary``, free), the value that cell dimension over L (the hinge
    thickness c / L). Every member is a cell the map can name, and its well is the one the
    map fits to such a cell, so the closed loop (:mod:`pipelines.design_cells`) computes
    the cell and fits it exactly as the member was made: what is left between them is the
    interpolation between the map's points. Not linear: a layered grading becomes one
    member per layer, the value blended linearly from one end design to the other.

Both give :meth:`well` (value -> scene well), :meth:`value_of` (a scene well -> the value
of the member with the same open-state energy, ``nan`` outside the family),
:meth:`admissible` (the range of values), :meth:`fit_cell` (a cell's FEA curve -> its
well, in the map's units) and :meth:`to_dict`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cellfea.curve import EnergyCurve
from fitting import DoubleWell, DoubleWellError, chi_from_W, fit_curve, fit_quartic_to_features
from fitting.fit import fit
from fitting.maps import DesignMap
from fitting.maps.map_data import STATUS_OK
from fitting.samples import EnvelopeSamples
from fitting.spec import FitSpec

__all__ = ["FAMILIES", "MAP_FEATURES", "CellFit", "MapFamily", "QuarticFamily"]

MAP_FEATURES = ("eps_b", "W_b", "eps_s", "W_s")  # what a map member is made from


@dataclass(frozen=True)
class CellFit:
    """The closed loop's well of one cell: the well (map units, W / 3), how, the features."""

    well: DoubleWell
    method: str
    features: dict[str, Any]


@dataclass(frozen=True)
class QuarticFamily:
    r"""The paper's quartic through a barrier point and an open well, one member per chi_s.

    :math:`\chi(\varepsilon) = c_2\varepsilon^2 + c_3\varepsilon^3 + c_4\varepsilon^4` with
    :math:`\chi(\varepsilon_b) = \chi_b`, :math:`\chi'(\varepsilon_s) = 0` and
    :math:`\chi(\varepsilon_s) = \chi_s` (:func:`fitting.fit_quartic_to_features`): linear
    in :math:`\chi_s`, so a scene's coefficient blend of two members (a grading) is again a
    member. Every design of the shipped layered scenes belongs to it with the defaults
    (the paper's Fig. 3 quartic: eps_b = 0.16752, chi_b = 3886.1 Pa, eps_s = 0.289).

    Attributes
    ----------
    eps_b, chi_b
        A point of the barrier [-, Pa].
    eps_s
        Open-state strain [-].
    """

    eps_b: float = 0.16752
    chi_b: float = 3886.1
    eps_s: float = 0.289
    kind: ClassVar[str] = "quartic"
    unit: ClassVar[str] = "Pa (chi at eps_s)"
    linear: ClassVar[bool] = True

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        return {"kind": self.kind, "eps_b": self.eps_b, "chi_b": self.chi_b,
                "eps_s": self.eps_s, "unit": self.unit}

    def well(self, chi_s: float, name: str = "") -> DoubleWell:
        """The member with open-state energy ``chi_s`` [Pa]; ``DoubleWellError`` if monostable."""
        fit_ = fit_quartic_to_features(self.eps_b, self.chi_b, self.eps_s, chi_s, name=name)
        dw = DoubleWell(tuple(float(c) for c in fit_.well.coeffs), name=name)
        f = dw.features
        if not (f.bistable and abs(f.eps_s - self.eps_s) < 1e-6 and f.barrier > 0.0):
            raise DoubleWellError(f"chi_s = {chi_s:g} Pa: no open well at eps_s = "
                                  f"{self.eps_s:g} ({f.to_dict()})")
        return dw

    def value_of(self, dw: DoubleWell) -> float:
        """The variable of a scene design: its chi(eps_s) [Pa] (the well's own open well)."""
        f = dw.features
        return float(f.chi_s) if f.bistable else math.nan

    def admissible(self, n: int = 400) -> tuple[float, float]:
        """The interval of chi_s [Pa] whose members are bistable with eps_s where asked."""
        ok = []
        for c in np.linspace(0.0, self.chi_b, n + 1)[1:-1]:
            try:
                self.well(float(c))
                ok.append(float(c))
            except DoubleWellError:
                if ok:
                    break
        if not ok:
            raise ValueError(f"family: no bistable member for chi_s in (0, chi_b = "
                             f"{self.chi_b:g} Pa) with {self.to_dict()}")
        return ok[0], ok[-1]

    def fit_cell(self, curve: EnergyCurve, name: str = "") -> CellFit:
        """A cell's well as ``samm run`` fits it (:func:`fitting.fit.fit`, ``FitSpec()``).

        The family's quartic is not what a cell gives, so its cells are fitted with the
        best candidate for the curve (docs/design.md, "The closed loop").
        """
        cf = fit(EnvelopeSamples.from_curve(curve), FitSpec(), name=name)
        return CellFit(cf.primary.well, cf.chosen, cf.features.to_dict())


@dataclass(frozen=True)
class MapFamily:
    r"""The wells of a design map's cells along one line: one member per cell dimension.

    The line holds the map's axis ``other`` at ``at`` [m] and runs along ``vary``; its
    nodes are the map's bistable points there (a value of ``at`` between two grid lines:
    each feature interpolated linearly in :math:`\log` at between them). The member at a
    value :math:`v` (``vary`` / L) is the quartic the map fits to a cell (the paper's
    quartic through the cell's barrier point :math:`(\varepsilon_b, W_b / 3)` and open
    well :math:`(\varepsilon_s, W_s / 3)`: :func:`fitting.fit_curve`, a map point's
    ``coeffs``), times the energy scale ``chi_scale``, with the four features
    interpolated between the nodes by monotone cubics (PCHIP) in :math:`\log v` of
    :math:`\varepsilon_b`, :math:`\log W_b`, :math:`\varepsilon_s`, :math:`\log W_s`
    (the energies are power laws of the hinge thickness, about :math:`c^{2.9}`). Left out
    of the Fig. 2E map's line a = 0.55 L, one interior point is predicted from the other
    three to 0.3 % in W_s, 0.5 % in W_b and 0.4 % in eps (linear interpolation: 3 % in
    W_b), at twice the map's spacing.

    Attributes
    ----------
    stem
        The design map (its stem).
    vary, other
        The map's axis that is the variable, and the one held at ``at``.
    at
        Value of ``other`` on the line [m].
    chi_scale
        Scene chi per map chi [-] (``[cells] chi_scale``).
    L
        Cell size [m] (the map's fixed ``L``).
    nodes
        ``vary`` at the line's bistable points [m], increasing.
    features
        ``eps_b``, ``W_b``, ``eps_s``, ``W_s`` [-, Pa] at the nodes.
    fixed
        The map's fixed cell parameters (b, L, material, mesh, ...).
    """

    stem: str
    vary: str
    other: str
    at: float
    chi_scale: float
    L: float
    nodes: tuple[float, ...]
    features: dict[str, tuple[float, ...]] = field(repr=False)
    fixed: dict[str, Any] = field(repr=False)
    kind: ClassVar[str] = "map"
    linear: ClassVar[bool] = False

    @property
    def unit(self) -> str:
        """The variable's unit: the cell dimension over L."""
        return f"{self.vary}/L"

    @classmethod
    def from_map(cls, dmap: DesignMap, stem: Path | str, *, at: float, chi_scale: float,
                 vary: str | None = None) -> MapFamily:
        """The line of ``dmap`` at ``other = at`` (``at`` over L), ``vary`` free (default y).

        Raises ``ValueError`` naming ``family.vary`` or ``family.at`` and the allowed range.
        """
        L = float(dmap.fixed.get("L", 0.027))
        names = (dmap.x.name, dmap.y.name)
        vary = names[1] if vary is None else vary
        if vary not in names:
            raise ValueError(f"family.vary: must be one of the map's axes {list(names)}, "
                             f"got {vary!r}")
        along_x = vary == dmap.x.name
        o_axis = dmap.y if along_x else dmap.x
        grid = np.asarray(o_axis.array) / L
        if not grid[0] - 1e-9 <= at <= grid[-1] + 1e-9:
            raise ValueError(f"family.at: {o_axis.name} / L must be in [{grid[0]:g}, "
                             f"{grid[-1]:g}] (the map's range), got {at!r}")
        if grid.size == 1:  # a map of one line
            cols = [(0, 1.0)]
        else:
            k = int(np.clip(np.searchsorted(grid, at), 1, grid.size - 1))
            w = (math.log(at) - math.log(grid[k - 1])) / (math.log(grid[k])
                                                          - math.log(grid[k - 1]))
            cols = [(k - 1, 1.0 - w), (k, w)] if 1e-9 < w < 1.0 - 1e-9 else \
                [(k - 1 if w <= 1e-9 else k, 1.0)]
        ok = dmap.bistable & (dmap.status == STATUS_OK)

        def line(name: str, j: int) -> tuple[float, bool]:
            vals, good = [], True
            for i, wt in cols:
                ij = (j, i) if along_x else (i, j)
                v = float(dmap.fields[name][ij])
                good &= bool(ok[ij]) and math.isfinite(v) and (v > 0 or name.startswith("eps"))
                vals.append((math.log(v) if name.startswith("W") and v > 0 else v, wt))
            z = sum(v * wt for v, wt in vals)
            return (math.exp(z) if name.startswith("W") else z), good

        v_axis = dmap.x if along_x else dmap.y
        rows = []
        for j, val in enumerate(v_axis.array):
            got = [line(n, j) for n in MAP_FEATURES]
            if all(g for _, g in got):
                rows.append((float(val), [v for v, _ in got]))
            elif rows:
                break  # the line's first run of bistable points
        if len(rows) < 2:
            raise ValueError(f"family.at: the map's line {o_axis.name} = {at:g} L has "
                             f"{len(rows)} bistable point(s) along {vary}; need 2 or more")
        feats = {n: tuple(r[1][m] for r in rows) for m, n in enumerate(MAP_FEATURES)}
        return cls(stem=str(stem), vary=vary, other=o_axis.name, at=float(at) * L,
                   chi_scale=float(chi_scale), L=L, nodes=tuple(r[0] for r in rows),
                   features=feats, fixed=dict(dmap.fixed))

    def to_dict(self) -> dict[str, Any]:
        """Table form (with the line's nodes)."""
        return {"kind": self.kind, "map": self.stem, "vary": self.vary,
                "at": {self.other: self.at, "over_L": self.at / self.L},
                "chi_scale": self.chi_scale, "unit": self.unit,
                "nodes_over_L": [n / self.L for n in self.nodes],
                "features": {k: list(v) for k, v in self.features.items()}}

    @cached_property
    def _interp(self) -> dict[str, Any]:
        from scipy.interpolate import PchipInterpolator

        t = np.log(np.asarray(self.nodes) / self.L)
        return {n: PchipInterpolator(t, np.log(v) if n.startswith("W") else np.asarray(v))
                for n, v in self.features.items()}

    def admissible(self) -> tuple[float, float]:
        """The values of the line [vary / L]: its first and last node."""
        return self.nodes[0] / self.L, self.nodes[-1] / self.L

    def cell_features(self, v: float) -> dict[str, float]:
        """eps_b, W_b, eps_s, W_s [-, Pa, map units] interpolated at ``v`` (vary / L)."""
        lo, hi = self.admissible()
        if not lo - 1e-12 <= v <= hi + 1e-12:
            raise DoubleWellError(f"{self.vary} = {v:g} L: outside the family's line "
                                  f"[{lo:g}, {hi:g}] L")
        t = math.log(v)
        out = {n: float(f(t)) for n, f in self._interp.items()}
        return {n: (math.exp(x) if n.startswith("W") else x) for n, x in out.items()}

    def well(self, v: float, name: str = "") -> DoubleWell:
        """The member at ``v`` (vary / L), in scene units; ``DoubleWellError`` outside."""
        f = self.cell_features(v)
        q = fit_quartic_to_features(f["eps_b"], float(chi_from_W(f["W_b"])), f["eps_s"],
                                    float(chi_from_W(f["W_s"])), name=name)
        return DoubleWell(tuple(self.chi_scale * float(c) for c in q.well.coeffs), name=name)

    def value_of(self, dw: DoubleWell) -> float:
        """The value whose member has the open-state energy of ``dw`` (``nan`` outside)."""
        from scipy.optimize import brentq

        f = dw.features
        if not f.bistable:
            return math.nan
        target = math.log(float(f.chi_s) / self.chi_scale / float(chi_from_W(1.0)))
        g = self._interp["W_s"]
        lo, hi = (math.log(x) for x in self.admissible())
        glo, ghi = float(g(lo)) - target, float(g(hi)) - target
        if glo * ghi > 0:
            return math.nan
        return math.exp(brentq(lambda t: float(g(t)) - target, lo, hi, xtol=1e-12))

    def cell(self, v: float) -> dict[str, Any]:
        """The map's cell parameters of the member at ``v`` (lengths in m)."""
        return {**self.fixed, self.vary: v * self.L, self.other: self.at}

    def fit_cell(self, curve: EnergyCurve, name: str = "") -> CellFit:
        """A cell's well as the map fits its points (:func:`fitting.fit_curve`)."""
        cf = fit_curve(curve, name=name)
        return CellFit(cf.primary.well, cf.primary.method, cf.features.to_dict())


FAMILIES: dict[str, type] = {c.kind: c for c in (QuarticFamily, MapFamily)}
