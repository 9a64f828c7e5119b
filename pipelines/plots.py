r"""The pipelines' figures of cells and fits: ``curve.png``, ``fit.png``, ``chi.png``.

Each figure marks the numbers its command reports, at those numbers, on the curve they
belong to, and scales its axes to the data it shows:

- :func:`curve_figure` (``samm cell``'s ``curve.png``): W of every branch, their lower
  envelope, and the barrier and the open well at the features' ``(eps_b, W_b)`` and
  ``(eps_s, W_s)``. The envelope is drawn through those two points: a kinked barrier is
  the crossing of the branches, which lies above the chord between the envelope's
  samples on either side, so the drawn envelope has its corner at the reported height;
- :func:`fit_figure` (``samm fit``'s ``fit.png``), in chi units (:math:`\chi = W / 3`,
  as ``samm fit`` logs them): the samples, every candidate by the name and with the rms
  of the log (:func:`candidate_label`), the residuals over the rms window, the curve's
  features. The axes span the samples; a candidate that leaves them is clipped and says so
  in its label;
- :func:`cell_fit_figure` (``samm run``'s ``cells/NAME/curve.png``): a cell's samples,
  its fitted ``3 chi`` and both wells' features;
- :func:`wells_figure` (``samm run``'s ``chi.png``): the fitted wells, each on an axis of
  its own energy scale (wells within a factor :data:`SCALE_GROUP` of each other share
  one), with the barrier and open well marked, so a 2 Pa cell well is not drawn beside a
  3.9 kPa quartic.

Figures are :class:`matplotlib.figure.Figure` objects (no pyplot state), which the
``plot_*`` functions save. Markers carry a ``gid`` (``"barrier"``, ``"open_well"``,
``"barrier:NAME"``, ...) so that what they mark can be read back from the figure.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve
    from fitting.candidates import Candidate
    from fitting.double_well import DoubleWell
    from fitting.features import CurveFeatures
    from fitting.fit import CurveFit

__all__ = [
    "SCALE_GROUP",
    "candidate_label",
    "cell_fit_figure",
    "curve_figure",
    "fit_figure",
    "plot_cell_fit",
    "plot_curve",
    "plot_wells",
    "scale_groups",
    "wells_figure",
]

logger = logging.getLogger(__name__)

#: wells whose energy scales (barrier height, or chi at 0.3 for a monostable one) differ by
#: more than this factor are drawn on separate axes of chi.png
SCALE_GROUP = 10.0
_MARGIN = 0.08  # fraction of the data's span added above and below
_EPS_LABEL = r"$\varepsilon_{vol}$ = tr $\varepsilon$ / 2 [-]"
_BRANCHES = {0: "forward (from closed)", 1: "backward (from end state)", 2: "reloading"}


def _limits(lo: float, hi: float, margin: float = _MARGIN) -> tuple[float, float]:
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    return lo - margin * span, hi + margin * span


def _through(e: NDArray, w: NDArray, points: list[tuple[float, float]]) -> tuple[NDArray, NDArray]:
    """Samples ``e, w`` with ``points`` inserted in strain order (a polyline through them)."""
    pts = [(float(a), float(b)) for a, b in points if math.isfinite(a) and math.isfinite(b)]
    if not pts:
        return e, w
    ee = np.concatenate([e, [p[0] for p in pts]])
    ww = np.concatenate([w, [p[1] for p in pts]])
    order = np.argsort(ee, kind="stable")
    return ee[order], ww[order]


def _mark_features(
    ax: Axes, feat: CurveFeatures, scale: float = 1.0, unit: str = "W", suffix: str = ""
) -> None:
    """The barrier (down triangle) and open well (up triangle) at ``scale`` times W."""
    wb, ws = scale * feat.W_b, scale * feat.W_s
    ax.plot(
        [feat.eps_b],
        [wb],
        "v",
        color="C3",
        ms=8,
        zorder=5,
        gid="barrier" + suffix,
        label=f"barrier eps_b = {feat.eps_b:.4g}, {unit}_b = {wb:.4g} Pa",
    )
    ax.plot(
        [feat.eps_s],
        [ws],
        "^",
        color="C2",
        ms=8,
        zorder=5,
        gid="open_well" + suffix,
        label=f"open well eps_s = {feat.eps_s:.4g}, {unit}_s = {ws:.4g} Pa",
    )


# -- samm cell: curve.png --------------------------------------------------------------------------
def curve_figure(curve: EnergyCurve, states: dict[str, Any] | None = None) -> Figure:
    """W(eps) of the branches and their lower envelope; a second panel zooms on the well.

    ``states``: ``states.json``'s record; its samples are marked and named by file.
    """
    from fitting.features import curve_features

    try:
        feat = curve_features(curve)
    except ValueError:
        feat = None
    well = feat is not None and feat.bistable
    fig = Figure(figsize=(10 if well else 6, 4.2), layout="constrained")
    axes = fig.subplots(1, 2 if well else 1, squeeze=False)[0]
    e_env, W_env = curve.lower_envelope()
    if well:  # the envelope's corner at the reported barrier, its bottom at the open well
        e_env, W_env = _through(e_env, W_env, [(feat.eps_b, feat.W_b), (feat.eps_s, feat.W_s)])
    sw = np.asarray(curve.branch_switch)
    for ax in axes:
        for b in np.unique(curve.branch):
            e, W = curve.branch_curve(int(b))
            ax.plot(
                e,
                W,
                "o-",
                ms=2.5,
                lw=1,
                label=_BRANCHES.get(int(b), f"branch {b}"),
                gid=f"branch{int(b)}",
            )
        ax.plot(e_env, W_env, "k--", lw=0.8, label="lower envelope", gid="envelope")
        if np.any(sw):
            ax.plot(curve.eps_vol[sw], curve.W[sw], "rx", label="branch switch")
        if well:
            _mark_features(ax, feat)
        _mark_states(ax, states)
        ax.set_xlabel(_EPS_LABEL)
        ax.set_ylabel(r"$W$ [Pa] (per reference volume)")
        ax.grid(alpha=0.3)
    verdict = "bistable" if well else "not bistable"
    axes[0].set_title(f"cell energy W(eps_vol), {curve.material.name}: {verdict}")
    axes[0].legend(fontsize=8)
    if well:
        ax = axes[1]
        lo, hi = feat.eps_b - 0.05, min(feat.eps_s + 0.04, float(curve.eps_vol.max()))
        m = (e_env >= lo) & (e_env <= hi)
        ax.set_xlim(lo, hi)
        ax.set_ylim(*_limits(float(W_env[m].min()), float(W_env[m].max()), 0.3))
        ax.set_title(
            f"the well: barrier {feat.barrier:.4g} Pa from the open state "
            f"({100 * feat.barrier / feat.W_s:.0f} % of W_s)",
            fontsize=9,
        )
    if states:
        named = [
            f"{Path(r['file']).name}: {'+'.join(r['tags'])}" for r in states["states"] if r["tags"]
        ]
        fig.get_layout_engine().set(rect=(0, 0.04, 1, 0.96))
        fig.text(
            0.01,
            0.005,
            "deformed states (ParaView): states.pvd, "
            f"{len(states['states'])} files; " + ", ".join(named),
            fontsize=6,
        )
    return fig


def _mark_states(ax: Axes, states: dict[str, Any] | None) -> None:
    """Open circles at the samples written to ``states.pvd``."""
    if not states:
        return
    e = [r["eps_vol"] for r in states["states"]]
    W = [r["W"] for r in states["states"]]
    ax.plot(e, W, "o", mfc="none", mec="0.3", ms=6, lw=0, label="in states.pvd", gid="states")


def plot_curve(curve: EnergyCurve, path: Path, states: dict[str, Any] | None = None) -> None:
    """Write :func:`curve_figure` to ``path``."""
    curve_figure(curve, states).savefig(path, dpi=120)


# -- samm fit: fit.png -----------------------------------------------------------------------------
def candidate_label(c: Candidate) -> str:
    """``NAME: rms X Pa``, the candidate as ``samm fit`` logs and ``fit.png`` labels it.

    The rms is that of ``chi_fit - chi`` over the window's samples [Pa]
    (:attr:`fitting.candidates.Candidate.rms`).
    """
    return f"{c.name}: rms {c.rms:.3g} Pa"


def fit_figure(cf: CurveFit, *, title: str = "") -> Figure:
    r"""Samples, candidates, features and residuals of one fit, in chi units.

    Left: chi = W / 3 of the samples and every candidate that was fitted (the chosen one
    bold), on axes that span the samples; middle: the same around the barrier and the
    open well; right: :math:`\chi_{fit} - \chi` at the samples of the rms window
    :math:`[0, \varepsilon_{max}]`, on an axis that spans the chosen fit's residuals (or
    every fit's, when none is chosen).
    """
    from fitting.fit import chi_from_W

    f = cf.features
    e, chi = np.asarray(cf.eps), chi_from_W(cf.W)
    em = float(cf.spec.eps_max) if cf.spec.eps_max is not None else float(e.max())
    win = e <= em
    fig = Figure(figsize=(14, 4.2), layout="constrained")
    ax, axw, axr = fig.subplots(1, 3, width_ratios=[1.2, 1.0, 1.0])
    grid = np.linspace(float(e.min()), float(e.max()), 600)
    ylim = _limits(float(chi.min()), float(chi.max()))
    drawn = [c for c in cf.candidates if c.result is not None]
    res_all = {c.name: c.result.well.chi(e[win]) - chi[win] for c in drawn}
    chosen = res_all.get(cf.chosen)
    ref = chosen if chosen is not None else np.concatenate([*res_all.values(), [0.0]])
    rlim = 1.15 * max(float(np.max(np.abs(ref))), 1e-12)
    for k, c in enumerate(drawn):
        y = c.result.well.chi(grid)
        out = float(y.min()) < ylim[0] or float(y.max()) > ylim[1]
        clipped = bool(np.any(np.abs(res_all[c.name]) > rlim))
        state = (
            "chosen"
            if c.name == cf.chosen
            else "meets the rules"
            if c.meets
            else ("outside the rules" if c.admissible else "not admissible")
        )
        lab = f"{candidate_label(c)} ({state}" + (", leaves the axes" if out else "") + ")"
        lw = 2.2 if c.name == cf.chosen else 1.0
        for a in (ax, axw):
            a.plot(grid, y, color=f"C{k % 10}", lw=lw, label=lab, gid=f"fit:{c.name}")
        axr.plot(
            e[win],
            res_all[c.name],
            ".-",
            color=f"C{k % 10}",
            ms=3,
            lw=lw,
            gid=f"residual:{c.name}",
            label=candidate_label(c) + (" (clipped)" if clipped else ""),
        )
    for a in (ax, axw):
        a.plot(
            e,
            chi,
            "k.",
            ms=4,
            label="samples chi = W / 3 (lower envelope)",
            zorder=4,
            gid="samples",
        )
        if f.bistable:
            _mark_features(a, f, 1.0 / 3.0, "chi")
        a.axvline(em, color="0.6", ls=":", lw=0.8)
        a.set_xlabel(_EPS_LABEL)
        a.set_ylabel(r"$\chi$ [Pa]")
        a.grid(alpha=0.3)
    ax.set_ylim(*ylim)
    ax.legend(fontsize=6)
    if f.bistable:
        lo, hi = f.eps_b - 0.06, min(f.eps_s + 0.04, float(e.max()))
        m = (e >= lo) & (e <= hi)
        axw.set_xlim(lo, hi)
        axw.set_ylim(*_limits(float(chi[m].min()), float(chi[m].max()), 0.4))
        axw.set_title(f"the well: barrier from the open well {f.barrier / 3.0:.4g} Pa", fontsize=9)
    else:
        axw.set_title(f"monostable: {f.reason}", fontsize=7, wrap=True)
    axr.axhline(0.0, color="0.7", lw=0.5)
    axr.set_ylim(-rlim, rlim)
    axr.set_xlabel(_EPS_LABEL)
    axr.set_ylabel(r"$\chi_{fit} - \chi$ [Pa]")
    axr.set_title(f"residuals on the rms window [0, {em:.4g}]", fontsize=9)
    axr.legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


# -- samm run: cells/NAME/curve.png and chi.png ----------------------------------------------------
def cell_fit_figure(
    name: str, eps: Any, W: Any, well: DoubleWell | None, features: CurveFeatures | None = None
) -> Figure:
    """A cell's samples W, its fitted ``3 chi`` and both wells' features.

    The axes span the samples (the fit past them is clipped); the curve's barrier and
    open well (``features``, the fit's record of the curve, as ``cell.json`` reports it;
    default :func:`fitting.features.energy_features` of the samples) and the fit's own
    are marked (gids ``barrier``, ``open_well``, ``barrier:fit``, ``open_well:fit``).
    """
    from fitting.features import energy_features

    e, w = np.asarray(eps, dtype=float), np.asarray(W, dtype=float)
    fig = Figure(figsize=(5.6, 3.9), layout="constrained")
    ax = fig.subplots()
    ax.plot(e, w, ".", ms=3, color="k", label="W (curve)", gid="samples")
    feat = features
    if feat is None:
        try:
            feat = energy_features(e, w)
        except ValueError:
            feat = None
    if feat is not None and feat.bistable:
        _mark_features(ax, feat)
    if well is not None:
        g = np.linspace(0.0, float(e.max()), 400)
        ax.plot(g, 3.0 * well.chi(g), "-", lw=1, color="C0", label="3 chi (fit)", gid="fit")
        wf = well.features
        if wf.bistable:
            ax.plot(
                [wf.eps_b],
                [3.0 * wf.chi_b],
                "v",
                mfc="none",
                mec="C3",
                ms=9,
                gid="barrier:fit",
                label=f"fit's barrier eps = {wf.eps_b:.4g}",
            )
            ax.plot(
                [wf.eps_s],
                [3.0 * wf.chi_s],
                "^",
                mfc="none",
                mec="C2",
                ms=9,
                gid="open_well:fit",
                label=f"fit's open well eps = {wf.eps_s:.4g}",
            )
    ax.set_ylim(*_limits(float(w.min()), float(w.max())))
    ax.set_xlabel(_EPS_LABEL)
    ax.set_ylabel("W [Pa]")
    ax.set_title(f"cell {name}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def plot_cell_fit(
    path: Path,
    name: str,
    eps: Any,
    W: Any,
    well: DoubleWell | None,
    features: CurveFeatures | None = None,
) -> None:
    """Write :func:`cell_fit_figure` to ``path``."""
    cell_fit_figure(name, eps, W, well, features).savefig(path, dpi=120)


def _well_scale(well: DoubleWell) -> float:
    f = well.features
    s = f.chi_b if f.bistable else float(abs(well.chi(0.3)))
    return s if math.isfinite(s) and s > 0.0 else 1.0


def scale_groups(cells: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """The cells with a well, grouped by energy scale (within :data:`SCALE_GROUP`)."""
    withwell = sorted(
        (c for c in cells if c.get("well") is not None), key=lambda c: _well_scale(c["well"])
    )
    groups: list[list[dict[str, Any]]] = []
    for c in withwell:
        if groups and _well_scale(c["well"]) <= SCALE_GROUP * _well_scale(groups[-1][0]["well"]):
            groups[-1].append(c)
        else:
            groups.append([c])
    return groups


def wells_figure(cells: list[dict[str, Any]], eps_max: float = 0.36) -> Figure:
    r"""The fitted wells :math:`\chi(\varepsilon)`, one axis per energy scale.

    ``cells``: records with ``name`` and ``well`` (a :class:`~fitting.DoubleWell` or
    ``None``). Each axis runs from the lowest chi of its wells to twice their largest
    barrier (the steep rise past the open well runs off the top); each well's barrier
    and open well are marked (gids ``barrier:NAME``, ``open_well:NAME``).
    """
    groups = scale_groups(cells) or [[]]
    fig = Figure(figsize=(5.2 * len(groups) + 0.6, 3.9), layout="constrained")
    axes = fig.subplots(1, len(groups), squeeze=False)[0]
    e = np.linspace(0.0, eps_max, 400)
    k = 0
    for ax, group in zip(axes, groups, strict=True):
        lo, hi = 0.0, 0.0
        for c in group:
            w, col = c["well"], f"C{k % 10}"
            k += 1
            chi = w.chi(e)
            ax.plot(e, chi, lw=1.2, color=col, label=c["name"], gid=f"well:{c['name']}")
            f = w.features
            lo = min(lo, float(chi.min()))
            if f.bistable:
                ax.plot([f.eps_b], [f.chi_b], "v", color=col, ms=6, gid=f"barrier:{c['name']}")
                ax.plot([f.eps_s], [f.chi_s], "^", color=col, ms=6, gid=f"open_well:{c['name']}")
            hi = max(hi, 2.0 * _well_scale(w))
        if hi > lo:
            ax.set_ylim(lo - 0.04 * (hi - lo), hi)
        ax.set_xlabel(_EPS_LABEL)
        ax.set_ylabel(r"$\chi$ [Pa]")
        ax.grid(alpha=0.3)
        if group:
            ax.legend(fontsize=8, title="v barrier, ^ open well", title_fontsize=7)
    fig.suptitle(
        r"fitted double wells $\chi(\varepsilon_{vol})$ = W / 3, per cell"
        + (" (one axis per energy scale)" if len(groups) > 1 else ""),
        fontsize=10,
    )
    return fig


def plot_wells(path: Path, cells: list[dict[str, Any]]) -> None:
    """Write :func:`wells_figure` to ``path``."""
    wells_figure(cells).savefig(path, dpi=120)
