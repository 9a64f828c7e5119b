r"""The front map of the paper's Fig. 3B: front speed and width against strip width and mu.

The paper's Fig. 3A strip (length 3 m, ``beta = 200`` Pa s, the paper's quartic) is run for
strip widths ``h`` and deviatoric moduli ``mu``; its statements are that speed and width
grow close to linearly with ``h`` and that both grow with ``mu``. The study runs one base
scene per structure model (``docs/structure_models.md``: the lattice of cells, Eq. 5 on a
mesh, the length model), each case derived with :func:`dataclasses.replace`, and keeps per
run ``{model, h, mu, velocity, width, error}`` in SI units (``error``: the run's own
relative error estimate of the speed, ``None`` when it has none).

Trends are read as log-log slopes, ``d ln v / d ln h`` (1 is linear), from a straight-line
fit over the swept widths (:meth:`FrontMap.slope`).
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from continuum.scene import Scene
from continuum.simulate import simulate
from core.jsonio import write_json

__all__ = ["FrontMap", "FrontMapRow", "front_map", "plot_front_map", "strip_case"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrontMapRow:
    """One run of the map (SI units)."""

    model: str
    h: float  # strip width [m]
    mu: float  # [Pa]
    velocity: float  # steady front speed [m/s] (nan: no steady front)
    width: float  # front width [m]
    error: float | None  # the run's relative speed-error estimate
    cells: int  # elements (the cells, on the lattice)
    steps: int
    status: str
    wall_s: float

    def to_dict(self) -> dict[str, Any]:
        """JSON form (nan as ``None``)."""
        d = dict(self.__dict__)
        for k in ("velocity", "width"):
            if not math.isfinite(d[k]):
                d[k] = None
        return d


@dataclass(frozen=True)
class FrontMap:
    """All runs of a front map."""

    rows: tuple[FrontMapRow, ...]

    def select(self, model: str, mu: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``h``, velocity, width of one model at one ``mu``, sorted by ``h``."""
        rs = sorted((r for r in self.rows if r.model == model and r.mu == mu),
                    key=lambda r: r.h)
        return (np.array([r.h for r in rs]), np.array([r.velocity for r in rs]),
                np.array([r.width for r in rs]))

    def slope(self, model: str, mu: float, of: str = "velocity") -> float:
        """Log-log slope ``d ln (of) / d ln h`` over the swept widths (1: linear)."""
        h, v, w = self.select(model, mu)
        y = v if of == "velocity" else w
        ok = np.isfinite(y) & (y > 0)
        if np.count_nonzero(ok) < 2:
            return float("nan")
        return float(np.polyfit(np.log(h[ok]), np.log(y[ok]), 1)[0])

    def to_dict(self) -> dict[str, Any]:
        """``{"rows": [...], "slopes": [...]}``."""
        slopes = [{"model": m, "mu": mu, "velocity_vs_h": self.slope(m, mu),
                   "width_vs_h": self.slope(m, mu, "width")}
                  for m in sorted({r.model for r in self.rows})
                  for mu in sorted({r.mu for r in self.rows if r.model == m})]
        return {"rows": [r.to_dict() for r in self.rows], "slopes": slopes}

    def save(self, path: str | Path) -> None:
        """Write ``front_map.json``."""
        write_json(Path(path), self.to_dict())


def strip_case(scene: Scene, h: float, mu: float) -> Scene:
    """The strip ``scene`` at width ``h`` [m] and deviatoric modulus ``mu`` [Pa].

    The probe (the front's measuring line) stays on the centre line; regions keep their
    own ``mu`` only where they set none.
    """
    geom = replace(scene.geometry, width=float(h))  # a rectangle: the origin stays (0, 0)
    out = replace(scene.output, probe=None)
    return replace(scene, geometry=geom, material=replace(scene.material, mu=float(mu)),
                   output=out, name=f"{scene.name}-h{h:g}-mu{mu:g}")


def _run(args: tuple[str, Scene]) -> FrontMapRow:
    model, sc = args
    r = simulate(sc, None, progress=False)
    err = r.velocity_error_estimate
    e = None if err is None else err.get("total")
    if e is None and err is not None:
        e = err.get("time")
    h = float(sc.geometry.width)  # type: ignore[arg-type]
    return FrontMapRow(model=model, h=h, mu=float(sc.material.mu or 0.0),
                       velocity=float(r.velocity), width=float(r.width), error=e,
                       cells=r.mesh.n_elems, steps=r.steps, status=r.status, wall_s=r.wall_s)


def front_map(models: dict[str, Scene], hs: list[float], mus: list[float], *,
              workers: int = 1, progress: bool = True) -> FrontMap:
    """Run every model's strip at every ``(h, mu)``.

    Parameters
    ----------
    models
        Base strip scene per model name (e.g. ``{"lattice": load_scene("scenes/strip.toml")}``).
    hs, mus
        Strip widths [m] and deviatoric moduli [Pa].
    workers
        Processes to run cases in parallel (1: in this process).
    progress
        Show a progress bar.
    """
    from tqdm import tqdm

    for name, sc in models.items():
        if sc.geometry.kind != "rectangle":
            raise ValueError(f"front_map: model {name!r}: the base scene must be a rectangle "
                             f"strip, got geometry.kind = {sc.geometry.kind!r}")
    cases = [(m, strip_case(sc, h, mu)) for m, sc in models.items() for mu in mus for h in hs]
    bar = tqdm(total=len(cases), desc="front map", unit="run", disable=None if progress else True)
    rows: list[FrontMapRow] = []
    try:
        if workers <= 1:
            for c in cases:
                rows.append(_run(c))
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                for row in pool.map(_run, cases):
                    rows.append(row)
                    bar.update(1)
    finally:
        bar.close()
    for r in rows:
        logger.info("%s h = %g m, mu = %g Pa: v = %.4g m/s, width = %.4g m (%s)", r.model, r.h,
                    r.mu, r.velocity, r.width, r.status)
    return FrontMap(tuple(rows))


def plot_front_map(fm: FrontMap, path: str | Path) -> None:
    """Speed and width against ``h`` per ``mu`` (one line style per model), like Fig. 3B."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (av, aw) = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    styles = {"lattice": "-o", "eq5": "--s", "length": ":^"}
    models = sorted({r.model for r in fm.rows})
    mus = sorted({r.mu for r in fm.rows})
    colours = plt.get_cmap("viridis")(np.linspace(0.1, 0.85, max(len(mus), 1)))
    for m in models:
        for c, mu in zip(colours, mus, strict=True):
            h, v, w = fm.select(m, mu)
            if h.size == 0:
                continue
            lab = f"{m}, mu = {mu / 1e6:g} MPa"
            av.plot(h, v, styles.get(m, "-x"), color=c, label=lab, ms=4)
            aw.plot(h, w, styles.get(m, "-x"), color=c, label=lab, ms=4)
    av.set(xlabel="strip width h [m]", ylabel="front speed [m/s]", title="front speed")
    aw.set(xlabel="strip width h [m]", ylabel="front width [m]", title="front width")
    av.set_ylim(bottom=0.0)
    aw.set_ylim(bottom=0.0)
    av.legend(fontsize=7)
    fig.savefig(path, dpi=130)
    plt.close(fig)
