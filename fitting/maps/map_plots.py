"""Plots of design maps and fits, as in Fig. 2 of the paper.

Khajehtourian & Kochmann, Front. Robot. AI 8:673478 (2021), doi 10.3389/frobt.2021.673478:
Fig. 2C/E are filled contour maps of the open-state energy, the barrier and the
open-state strain over two cell parameters; Fig. 2D/F the double wells of chosen points.

Figures are built with :class:`matplotlib.figure.Figure` (no pyplot, no global state), so
they work in worker processes and without a display; the caller saves them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from fitting.fit import W_from_chi

if TYPE_CHECKING:  # pragma: no cover
    from fitting.fit import CurveFit, FitResult
    from fitting.maps.design_map import DesignMap

__all__ = ["FIELD_LABELS", "plot_design_map", "plot_fit", "plot_map_wells"]

logger = logging.getLogger(__name__)

FIELD_LABELS: dict[str, str] = {
    "W_s": r"$W(\varepsilon_s)$ [Pa]",
    "barrier": r"$W(\varepsilon_b) - W(\varepsilon_s)$ [Pa]",
    "eps_s": r"$\varepsilon_s$",
    "eps_b": r"$\varepsilon_b$",
    "W_b": r"$W(\varepsilon_b)$ [Pa]",
    "barrier_closed": r"$W(\varepsilon_b) - W(0)$ [Pa]",
    "stiffness_open": r"$W''(\varepsilon_s)$ [Pa]",
    "stiffness_past": r"stiffness past $\varepsilon_s$ [Pa]",
    "wall_s": "wall time per point [s]",
}


def _axis_scale(dm: DesignMap) -> tuple[float, str]:
    L = dm.fixed.get("L")
    if isinstance(L, int | float) and L > 0:
        return float(L), "/ L"
    return 1.0, "[m]"


def plot_design_map(
    dm: DesignMap,
    fields: Sequence[str] = ("W_s", "barrier", "eps_s"),
    *,
    marks: Sequence[tuple[int, int]] = (),
    levels: int = 12,
) -> Figure:
    """Filled contours of ``fields`` over the map's two parameters (Fig. 2C/E).

    Monostable points are marked with a grey ``x``, failed points with a red ``!``,
    points whose FEA stopped early (``fea_complete = 0``) with an orange ``?``;
    ``marks`` (grid indices) get coloured circles matching :func:`plot_map_wells`.

    Parameters
    ----------
    dm
        The design map.
    fields
        Field names, one panel each.
    marks
        Grid points ``(i, j)`` to highlight.
    levels
        Contour levels per panel.

    Returns
    -------
    Figure
    """
    fig = Figure(figsize=(4.2 * len(fields), 3.6), layout="constrained")
    axes = fig.subplots(1, len(fields), squeeze=False)[0]
    s, unit = _axis_scale(dm)
    x, y = dm.x.array / s, dm.y.array / s
    X, Y = np.meshgrid(x, y, indexing="ij")
    incomplete = (dm.status == 0) & (dm.fields.get("fea_complete", np.ones(dm.shape)) == 0.0)
    mono = (dm.status == 0) & ~dm.bistable & ~incomplete
    failed = dm.status == 1
    colors = [f"C{k}" for k in range(10)]
    for ax, name in zip(axes, fields, strict=True):
        Z = np.asarray(dm.fields[name], dtype=float)
        finite = np.isfinite(Z)
        if finite.sum() >= 4 and x.size >= 2 and y.size >= 2 and np.ptp(Z[finite]) > 0:
            cs = ax.contourf(X, Y, np.ma.masked_invalid(Z), levels=levels, cmap="viridis")
            fig.colorbar(cs, ax=ax, label=FIELD_LABELS.get(name, name))
        elif finite.any():
            sc = ax.scatter(X[finite], Y[finite], c=Z[finite], cmap="viridis")
            fig.colorbar(sc, ax=ax, label=FIELD_LABELS.get(name, name))
        ax.plot(X.ravel(), Y.ravel(), ".", color="k", ms=2, alpha=0.4)
        if mono.any():
            ax.plot(X[mono], Y[mono], "x", color="0.4", ms=6, label="monostable")
        if incomplete.any():
            ax.plot(
                X[incomplete],
                Y[incomplete],
                ls="none",
                marker="$?$",
                color="C1",
                ms=8,
                label="FEA incomplete",
            )
        if failed.any():
            ax.plot(X[failed], Y[failed], ls="none", marker="$!$", color="r", ms=8, label="failed")
        for k, (i, j) in enumerate(marks):
            ax.plot(X[i, j], Y[i, j], "o", mfc="none", mec=colors[k % 10], mew=2, ms=9)
        ax.set_xlabel(f"{dm.x.name} {unit}")
        ax.set_ylabel(f"{dm.y.name} {unit}")
        ax.set_title(FIELD_LABELS.get(name, name), fontsize=9)
        if mono.any() or failed.any() or incomplete.any():
            ax.legend(loc="best", fontsize=7)
    fig.suptitle(dm.name or f"design map over ({dm.x.name}, {dm.y.name})", fontsize=10)
    return fig


def plot_map_wells(
    dm: DesignMap, points: Sequence[tuple[int, int]], *, eps_max: float | None = None
) -> Figure:
    """Double wells W = 3 chi of chosen grid points overlaid (Fig. 2D/F).

    Parameters
    ----------
    dm
        The design map.
    points
        Grid indices ``(i, j)``.
    eps_max
        Right end of the strain axis (default: 1.25 times the largest eps_s shown).

    Returns
    -------
    Figure
    """
    fig = Figure(figsize=(5.0, 3.6), layout="constrained")
    ax = fig.subplots()
    s, unit = _axis_scale(dm)
    wells = [(ij, dm.well(*ij)) for ij in points]
    es = [w.features.eps_s for _, w in wells if w is not None and w.bistable]
    top = eps_max or (1.25 * max(es) if es else 0.4)
    e = np.linspace(0.0, top, 300)
    for k, ((i, j), w) in enumerate(wells):
        if w is None:
            logger.warning("point (%d, %d) has no fit; not plotted", i, j)
            continue
        p = dm.params(i, j)
        lab = f"{dm.x.name} = {p[dm.x.name] / s:.3g}, {dm.y.name} = {p[dm.y.name] / s:.3g}" + (
            "" if w.bistable else " (monostable)"
        )
        ax.plot(e, W_from_chi(w.chi(e)), color=f"C{k % 10}", label=lab)
        if w.bistable:
            f = w.features
            ax.plot([f.eps_b, f.eps_s], W_from_chi([f.chi_b, f.chi_s]), "o", color=f"C{k % 10}")
    ax.set_xlabel(r"$\varepsilon_{vol}$")
    ax.set_ylabel(r"$W = 3\chi$ [Pa]")
    ax.axhline(0.0, color="0.7", lw=0.5)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, title=f"lengths {unit}", title_fontsize=7)
    else:
        ax.text(
            0.5, 0.5, "no fitted double wells at these points", ha="center", transform=ax.transAxes
        )
    return fig


def plot_fit(fit: CurveFit, *, title: str = "") -> Figure:
    """Data, fits and features of one curve (for ``samm fit``).

    Parameters
    ----------
    fit
        The result of :func:`~fitting.fit.fit_energy_curve`.
    title
        Figure title.

    Returns
    -------
    Figure
        Left: W data, the paper's quartic, the least-squares fit (and extra fits), the
        features. Right: residuals ``3 chi_fit - W`` [Pa].
    """
    fig = Figure(figsize=(9.5, 3.8), layout="constrained")
    ax, axr = fig.subplots(1, 2)
    e = np.linspace(float(fit.eps.min()), float(fit.eps.max()), 400)
    ax.plot(fit.eps, fit.W, "k.", ms=4, label="data (lower envelope)")
    fits: list[tuple[str, FitResult | None]] = [("quartic (features)", fit.quartic)]
    if fit.lsq is not None:
        fits.append((f"lsq degree {fit.lsq.well.powers[-1]}", fit.lsq))
    fits += [(f"lsq degree {r.well.powers[-1]}, features exact", r) for r in fit.extra]
    for k, (lab, r) in enumerate(fits):
        if r is None:
            continue
        ax.plot(e, W_from_chi(r.well.chi(e)), color=f"C{k}", label=lab)
        axr.plot(
            fit.eps,
            W_from_chi(r.well.chi(fit.eps)) - fit.W,
            ".-",
            color=f"C{k}",
            ms=3,
            label=f"{lab}: rms {W_from_chi(r.residual_rms):.3g} Pa",
        )
    f = fit.features
    if f.bistable:
        ax.plot([f.eps_b], [f.W_b], "v", color="C3", ms=8, label=r"barrier $\varepsilon_b$")
        ax.plot([f.eps_s], [f.W_s], "^", color="C2", ms=8, label=r"open well $\varepsilon_s$")
        ax.annotate(
            f"barrier {f.barrier:.3g} Pa",
            (f.eps_s, f.W_s),
            textcoords="offset points",
            xytext=(5, 10),
            fontsize=7,
        )
    else:
        ax.text(0.05, 0.9, f"monostable: {f.reason}", transform=ax.transAxes, fontsize=7, wrap=True)
    ax.set_xlabel(r"$\varepsilon_{vol}$")
    ax.set_ylabel("W [Pa]")
    ax.legend(fontsize=7)
    axr.axhline(0.0, color="0.7", lw=0.5)
    axr.set_xlabel(r"$\varepsilon_{vol}$")
    axr.set_ylabel(r"$3\chi_{fit} - W$ [Pa]")
    axr.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig
