"""Files a simulation writes: summary.json, PNG plots, a VTU series for ParaView."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum.model import CSTMesh
from continuum.monitors import MONITORS
from core.jsonio import jsonable
from fitting.io import write_vtu

__all__ = [
    "GAP_FACTOR",
    "VtuSeries",
    "energy_balance",
    "energy_check",
    "front_figure",
    "plot_front",
    "plot_monitors",
    "plot_snapshots",
    "plot_velocity_profile",
    "plot_xt",
    "quantity",
    "snapshots_figure",
    "write_vtu",
    "xt_figure",
]


_clean = jsonable  # the project's one JSON cleaner (fitting.io)


def quantity(value: float | None, unit: str = "", digits: int = 4) -> str:
    """``value`` for a log or report line: ``digits`` significant digits and its unit.

    A missing value (``None``, ``nan``, ``inf``) is written ``null``, as in the JSON files.

    >>> quantity(8.574123, "m/s"), quantity(float("nan"), "m"), quantity(0.1336, "m")
    ('8.574 m/s', 'null', '0.1336 m')
    """
    if value is None or not math.isfinite(float(value)):
        return "null"
    text = f"{float(value):.{digits}g}"
    return f"{text} {unit}" if unit else text


def energy_balance(stored: NDArray, dissipated: NDArray, kinetic: NDArray, dt: float,
                   velocity: float, width: float) -> dict[str, Any]:
    """Energy released against energy dissipated over a run [J per unit thickness].

    ``released = stored[0] - stored[-1] - kinetic[-1]``. The discrete balance is not exact:
    each variational (backward-Euler) step loses the second-order remainder of the stored
    energy along its increment, so the gap ``(released - dissipated) / released`` is first
    order in ``dt``. Its expected size is of the order of ``dt / tau``, with
    ``tau = width / velocity`` the time the front takes to pass one of its own widths
    (``expected_gap_scale``; ``None`` without a measured front). Halving ``dt`` should
    about halve the gap; a gap far above that scale points at a solver problem.
    """
    released = float(stored[0] - stored[-1] - kinetic[-1])
    diss = float(dissipated[-1])
    gap = (released - diss) / released if released > 0 else None
    scale = None
    if math.isfinite(velocity) and math.isfinite(width) and width > 0 and velocity > 0:
        scale = dt * velocity / width
    return {"released": released, "dissipated": diss, "relative_gap": gap,
            "expected_gap_scale": scale,
            "note": "J per unit thickness; relative_gap = (released - dissipated) / released, "
                    "first order in dt; expected_gap_scale = dt velocity / width"}


#: a relative energy-balance gap beyond this many times its expected size (mean step x
#: velocity / width, the first-order scale of the time discretisation's loss) gets a note
GAP_FACTOR = 3.0


def _finite(x: Any) -> float | None:
    """``x`` as a float, ``None`` when missing or not finite."""
    return None if x is None or not math.isfinite(float(x)) else float(x)


def energy_check(balance: dict[str, Any], steps: int, t_final: float, velocity: Any,
                 width: Any, stored: NDArray, dissipated: NDArray, kinetic: NDArray
                 ) -> dict[str, Any]:
    """The energy-balance gap against its expected size, and the first step's part of it.

    The gap ``(released - dissipated) / released`` is first order in the step: of the
    order of ``dt_mean velocity / width`` with the run's mean step ``dt_mean = t_final /
    steps`` (:func:`energy_balance`'s ``expected_gap_scale`` takes the scene's ``time.dt``,
    the largest step of an error-controlled run, and is larger).

    Parameters
    ----------
    balance
        :func:`energy_balance` of the run (``summary.json``'s ``energy.balance``).
    steps, t_final, velocity, width
        The run's accepted steps, its end time [s], front velocity [m/s] and width [m]
        (``None`` or ``nan`` when not measured).
    stored, dissipated, kinetic
        The run's history [J per thickness] at t = 0 and after each step (``dissipated``
        cumulative).

    Returns
    -------
    dict
        ``relative_gap``, ``dt_mean`` [s], ``expected_gap`` (``None`` without a measured
        front), ``ratio`` (``|gap| / expected_gap``), ``factor`` (:data:`GAP_FACTOR`),
        ``exceeded``, ``first_step_gap`` ((released - dissipated) in the first step / all
        released) and ``note`` (the words of the run's note when exceeded, else ``None``).
    """
    gap, released = balance.get("relative_gap"), balance.get("released")
    velocity, width = _finite(velocity), _finite(width)
    first = None
    if len(stored) > 1 and released:
        first = float((stored[0] - stored[1] - kinetic[1]) - dissipated[1]) / released
    dt_mean = t_final / steps if steps else None
    expected = (dt_mean * velocity / width if dt_mean and velocity and width else None)
    ratio = None if gap is None or not expected else abs(gap) / expected
    exceeded = ratio is not None and ratio > GAP_FACTOR
    note = None
    if exceeded:
        part = ("" if first is None else
                f"; the first step alone leaves {first:.3g} of the released energy "
                f"undissipated ({100.0 * first / gap:.0f} % of the gap)")
        note = (f"energy balance: the relative gap {gap:.3g} is {ratio:.3g}x its expected "
                f"size {expected:.3g} (mean step {dt_mean:.3g} s x velocity / width; more "
                f"than {GAP_FACTOR:g}x){part}. The gap is first order in dt: a smaller dt (or "
                "[solver] accuracy) should shrink it in proportion; one that does not points "
                "at the solver")
    return {"relative_gap": gap, "dt_mean": dt_mean, "expected_gap": expected, "ratio": ratio,
            "factor": GAP_FACTOR, "exceeded": exceeded, "first_step_gap": first, "note": note}


def _mpl():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(figsize: tuple[float, float], **kw: Any) -> Any:
    """A matplotlib ``Figure`` outside pyplot (nothing global to close)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, **kw)


def xt_figure(s: NDArray, times: NDArray, profiles: NDArray, title: str,
              front: NDArray | None = None) -> Any:
    """The x-t diagram's figure: eps_vol along the probe (distance on x, time upward).

    The map is the ``QuadMesh`` with gid ``"eps_vol"`` (``profiles[k]`` at ``times[k]``
    over ``s``); ``front`` (the front's position along the probe at each time, ``nan``
    where there is none) is drawn over it as the line with gid ``"front"``.
    """
    fig = _figure((6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    mesh = ax.pcolormesh(s, times, profiles, shading="nearest", cmap="viridis")
    mesh.set_gid("eps_vol")
    fig.colorbar(mesh, ax=ax, label=r"$\varepsilon_{vol}$")
    if front is not None and np.any(np.isfinite(front)):
        ax.plot(front, times, "w.", ms=2, gid="front", label="front position")
        ax.legend(loc="upper left", fontsize=8)
    ax.set_xlabel("distance along probe line [m]")
    ax.set_ylabel("t [s]")
    ax.set_title(title)
    return fig


def plot_xt(path: Path, s: NDArray, times: NDArray, profiles: NDArray, title: str,
            front: NDArray | None = None) -> None:
    """Write :func:`xt_figure` to ``path``."""
    xt_figure(s, times, profiles, title, front).savefig(path, dpi=130)


def front_figure(t: NDArray, x: NDArray, velocity: float, title: str) -> Any:
    """Front position over time (gid ``"positions"``), with the fitted steady velocity.

    The fit is drawn as the line of slope ``velocity`` through the mean of the finite
    positions (gid ``"velocity_fit"``), where ``velocity`` is finite.
    """
    fig = _figure((5.0, 3.6), layout="constrained")
    ax = fig.subplots()
    ax.plot(t, x, ".", ms=3, label="front position", gid="positions")
    ok = np.isfinite(x)
    if math.isfinite(velocity) and ok.any():
        tm, xm = float(np.mean(t[ok])), float(np.mean(x[ok]))
        ax.plot(t[ok], xm + velocity * (t[ok] - tm), "-", lw=1,
                label=f"fit: v = {velocity:.3g} m/s", gid="velocity_fit")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("front position [m]")
    ax.set_title(title)
    ax.legend()
    return fig


def plot_front(path: Path, t: NDArray, x: NDArray, velocity: float, title: str) -> None:
    """Write :func:`front_figure` to ``path``."""
    front_figure(t, x, velocity, title).savefig(path, dpi=130)


def snapshots_figure(mesh: CSTMesh, frames: list[tuple[Any, ...]], vmax: float,
                     title: str) -> Any:
    """eps_vol on the deformed mesh (true scale) at each frame ``(t, u, eps_vol)``.

    A frame ``(t, u, eps_vol, frame_mesh)`` is drawn on its own mesh (adaptive runs).
    Panel k (``fig.axes[k]``) is titled ``t = ...`` and holds one ``PolyCollection``
    (gid ``"snapshot"``) whose face colours are the frame's ``eps_vol``.
    """
    n = len(frames)
    x0, x1 = float(mesh.p[0].min()), float(mesh.p[0].max())
    y0, y1 = float(mesh.p[1].min()), float(mesh.p[1].max())
    aspect = (y1 - y0) / max(x1 - x0, 1e-300)
    # each panel at least 0.95 in tall, so that the y ticks and their label fit
    fig = _figure((7.5, 0.9 + n * max(0.95, 6.5 * aspect * 1.6)), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False, sharex=True)
    art = None
    for ax, frame in zip(axes[:, 0], frames, strict=True):
        t, u, ev = frame[:3]
        m = frame[3] if len(frame) > 3 else mesh
        xd = m.p[0] + u[0::2]
        yd = m.p[1] + u[1::2]
        art = ax.tripcolor(xd, yd, m.t.T, facecolors=ev, vmin=0.0, vmax=vmax, cmap="viridis")
        art.set_gid("snapshot")
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:.4g} s", fontsize=9)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=8)
    axes[-1, 0].set_xlabel("x [m] (deformed positions, true scale)", fontsize=8)
    if art is not None:
        fig.colorbar(art, ax=axes[:, 0].tolist(),
                     label=r"$\varepsilon_{vol}$ = tr $\varepsilon$ / 2 [-]", shrink=0.8)
    fig.suptitle(title, fontsize=10)
    return fig


def plot_snapshots(path: Path, mesh: CSTMesh, frames: list[tuple[Any, ...]],
                   vmax: float, title: str) -> None:
    """Write :func:`snapshots_figure` to ``path`` (no label cut off)."""
    snapshots_figure(mesh, frames, vmax, title).savefig(path, dpi=130, bbox_inches="tight",
                                                        pad_inches=0.08)


def plot_monitors(path: Path, times: NDArray, series: dict[str, NDArray],
                  summary: dict[str, Any], title: str) -> None:
    """One panel per monitor: scalar series over time; lateral profiles at the peak."""
    plt = _mpl()
    names = list(series)
    fig, axes = plt.subplots(len(names), 1, figsize=(6.0, 2.4 * len(names)), squeeze=False,
                             constrained_layout=True)
    for ax, name in zip(axes[:, 0], names, strict=True):
        MONITORS[summary[name]["kind"]].plot(ax, times, series[name], summary[name])
        ax.set_title(name, fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=130)
    plt.close(fig)




class VtuSeries:
    """A time series of VTU files plus a ``.pvd`` collection that ParaView opens."""

    def __init__(self, directory: Path, stem: str = "fields") -> None:
        self.dir = directory
        self.stem = stem
        (directory / stem).mkdir(parents=True, exist_ok=True)
        self.entries: list[tuple[float, str]] = []

    def write(self, t: float, mesh: CSTMesh, u: NDArray, cell_data: dict[str, NDArray]) -> None:
        """Add one frame (displacement as point data, element fields as cell data)."""
        name = f"{self.stem}/{self.stem}_{len(self.entries):05d}.vtu"
        disp = np.column_stack([u[0::2], u[1::2], np.zeros(mesh.n_nodes)])
        write_vtu(self.dir / name, mesh.p, mesh.t, point_data={"displacement": disp},
                  cell_data=cell_data)
        self.entries.append((t, name))
        self._write_pvd()

    def _write_pvd(self) -> None:
        rows = "\n".join(
            f'    <DataSet timestep="{t:.9g}" group="" part="0" file="{f}"/>'
            for t, f in self.entries
        )
        text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
                f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")
        (self.dir / f"{self.stem}.pvd").write_text(text)


def plot_velocity_profile(path: Path, profile: NDArray, title: str) -> None:
    """Local front velocity against front position (``[[x, v], ...]``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.6), constrained_layout=True)
    ax.plot(profile[:, 0], profile[:, 1], "o-", ms=4)
    ax.set_xlabel("front position along probe [m]")
    ax.set_ylabel("front velocity [m/s]")
    ax.set_title(title)
    fig.savefig(path, dpi=130)
    plt.close(fig)
