r"""Studies: several runs of one scene (the bend map of Fig. 3E, the OR table of Fig. 4G).

A study takes a :class:`continuum.scene.Scene`, derives its cases with
:func:`dataclasses.replace` (no TOML round trip), runs each with
:func:`continuum.simulate.simulate` and condenses the runs into one small frozen
result that saves to JSON.

Designs of a family. :func:`design_quartic` gives the paper's quartic
:math:`\chi(\varepsilon) = c_2\varepsilon^2 + c_3\varepsilon^3 + c_4\varepsilon^4` through
a barrier point :math:`(\varepsilon_b, \chi_b)` and an open well
:math:`(\varepsilon_s, \chi_s)` (:func:`fitting.fit_quartic_to_features`). Three linear
conditions fix the coefficients, so the coefficient blend of two members with the same
:math:`\varepsilon_b, \chi_b, \varepsilon_s` (what a scene's ``grading`` does) is again
a member, with :math:`\chi_s` blended linearly: layer ``j`` of ``m`` has
:math:`\chi_j(\varepsilon_s) = \chi_1(\varepsilon_s) + \tfrac{j - 1}{m - 1}\,\delta\chi`.
Defaults: the paper's Fig. 3 quartic (eps_b = 0.16752, chi_b = 3886.1 Pa, eps_s = 0.289).
"""

from __future__ import annotations

import itertools
import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum.scene import Box, Scene, SceneError
from continuum.simulate import SimulationResult, simulate
from core.jsonio import write_json
from fitting import DoubleWell, DoubleWellError, fit_quartic_to_features

__all__ = [
    "PAPER_FEATURES",
    "BendMap",
    "LogicTable",
    "bend_map",
    "design_quartic",
    "logic_table",
    "steady_bend",
]

logger = logging.getLogger(__name__)

# the paper's Fig. 3 quartic (585000, -3677630, 6041910) Pa: eps_b, chi_b [Pa], eps_s
PAPER_FEATURES = (0.16752, 3886.1, 0.289)
PAPER_CHI_S = 2237.6  # chi(eps_s) of the paper's quartic [Pa]


def design_quartic(chi_s: float, *, eps_b: float = PAPER_FEATURES[0],
                   chi_b: float = PAPER_FEATURES[1], eps_s: float = PAPER_FEATURES[2],
                   name: str = "") -> DoubleWell:
    r"""The paper's quartic through a barrier point and an open well, checked bistable.

    The quartic passes through :math:`(\varepsilon_b, \chi_b)` and has its open well at
    :math:`(\varepsilon_s, \chi_s)`.

    Parameters
    ----------
    chi_s
        Open-state energy :math:`\chi(\varepsilon_s)` [Pa].
    eps_b, chi_b
        A point of the barrier [-, Pa] (the polynomial's own maximum moves a little).
    eps_s
        Open-state strain [-].
    name
        Label of the well.

    Returns
    -------
    DoubleWell
        Coefficients rounded to 1 Pa (as written in scene files).

    Raises
    ------
    ValueError
        When the quartic is not bistable or its open well is not at ``eps_s``.

    Examples
    --------
    >>> [round(c) for c in design_quartic(2237.6).coeffs]
    [585007, -3677683, 6042005]
    """
    try:
        fit = fit_quartic_to_features(eps_b, chi_b, eps_s, chi_s, name=name)
        dw = DoubleWell(tuple(float(round(c)) for c in fit.well.coeffs), name=name)
    except DoubleWellError as exc:
        raise ValueError(f"chi_s = {chi_s:g} Pa: the quartic is not bistable: {exc}") from exc
    f = dw.features
    if not f.bistable or abs(f.eps_s - eps_s) > 1e-3 or not f.barrier > 0.0:
        raise ValueError(f"chi_s = {chi_s:g} Pa: the quartic {dw.coeffs} is not bistable with "
                         f"its open well at eps_s = {eps_s:g} (features {f.to_dict()})")
    return dw


# -- the bend map (Fig. 3E) -------------------------------------------------------------
def steady_bend(res: SimulationResult, monitor: str = "bend",
                window: tuple[float, float] = (0.25, 0.85)) -> float:
    """Mean bend angle [deg] while the front runs through the middle of the structure.

    The largest angle over time picks up the mesh's pinning oscillation; the mean over
    the steps where the front has travelled between ``window`` fractions of its travel
    is the steady bend of the running front. ``nan`` without such steps.
    """
    ang = np.asarray(res.monitor_series[monitor], dtype=float)
    x = res.front_positions
    ok = np.isfinite(x)
    if ok.sum() < 3:
        return float("nan")
    x0, x1 = float(x[ok][0]), float(np.max(x[ok]))
    sel = ok & (x >= x0 + window[0] * (x1 - x0)) & (x <= x0 + window[1] * (x1 - x0))
    return float(np.mean(ang[sel])) if sel.any() else float("nan")


@dataclass(frozen=True)
class BendMap:
    """Bend angles over the number of layers ``m`` and the energy differential ``delta_chi``.

    Attributes
    ----------
    m
        Layer counts, shape ``(n_m,)``.
    delta_chi
        ``chi_m(eps_s) - chi_1(eps_s)`` [Pa], shape ``(n_d,)``.
    max_deg
        Largest bend angle over time [deg], shape ``(n_m, n_d)`` (signed: positive bends
        toward the top, the high-energy side).
    steady_deg
        Mean bend angle of the running front [deg] (:func:`steady_bend`), same shape.
    status
        Run status per case, same shape.
    base_chi_s
        ``chi_1(eps_s)`` of the bottom layer [Pa].
    """

    m: NDArray
    delta_chi: NDArray
    max_deg: NDArray
    steady_deg: NDArray
    status: tuple[tuple[str, ...], ...]
    base_chi_s: float

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"schema": 1, "m": self.m.tolist(), "delta_chi": self.delta_chi.tolist(),
                "max_deg": self.max_deg.tolist(), "steady_deg": self.steady_deg.tolist(),
                "status": [list(r) for r in self.status], "base_chi_s": self.base_chi_s}

    def save(self, path: Path) -> None:
        """Write :meth:`to_dict` as JSON."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: Path) -> BendMap:
        """Read a map written by :meth:`save`."""
        d = json.loads(Path(path).read_text())
        if d.get("schema") != 1:
            raise ValueError(f"{path}: unknown BendMap schema {d.get('schema')!r}")
        nan = float("nan")
        return cls(m=np.asarray(d["m"]), delta_chi=np.asarray(d["delta_chi"], float),
                   max_deg=np.asarray([[nan if v is None else v for v in r]
                                       for r in d["max_deg"]], float),
                   steady_deg=np.asarray([[nan if v is None else v for v in r]
                                          for r in d["steady_deg"]], float),
                   status=tuple(tuple(r) for r in d["status"]), base_chi_s=d["base_chi_s"])


def _bend_case(scene: Scene, m: int, delta_chi: float, base_chi_s: float) -> Scene:
    g = scene.material.grading
    if g is None or g.along != "y":
        raise SceneError("bend map: the scene's [material] needs grading = {along = 'y', ...}")
    designs = dict(scene.designs)
    designs[g.start] = design_quartic(base_chi_s, name=g.start)
    designs[g.end] = design_quartic(base_chi_s + delta_chi, name=g.end)
    mat = replace(scene.material, grading=replace(g, layers=int(m)))
    return replace(scene, name=f"{scene.name}-m{m}-d{delta_chi:g}", designs=designs,
                   material=mat)


def bend_map(scene: Scene, ms: list[int], delta_chis: list[float], *,
             base_chi_s: float = PAPER_CHI_S, monitor: str = "bend",
             out_dir: Path | None = None) -> BendMap:
    """Run the layered strip of Fig. 3D for every ``(m, delta_chi)``.

    The scene's ``[material]`` grading (along y, bottom ``start`` to top ``end``) gets
    ``layers = m`` and the designs :func:`design_quartic` ``(base_chi_s)`` and
    ``(base_chi_s + delta_chi)``; everything else (thickness, mesh, time) stays.

    Parameters
    ----------
    scene
        The bending scene (``scenes/bending.toml``), with a ``bend_angle`` monitor named
        ``monitor``.
    ms, delta_chis
        Layer counts (>= 2) and energy differentials [Pa].
    base_chi_s
        Bottom layer's open-state energy [Pa].
    monitor
        Name of the bend-angle monitor.
    out_dir
        Where each case writes its files (a folder per case) and ``bend_map.json``.
    """
    n_m, n_d = len(ms), len(delta_chis)
    mx = np.full((n_m, n_d), np.nan)
    st = np.full((n_m, n_d), np.nan)
    status = [["" for _ in delta_chis] for _ in ms]
    for (i, m), (j, d) in itertools.product(enumerate(ms), enumerate(delta_chis)):
        case = _bend_case(scene, m, d, base_chi_s)
        sub = None if out_dir is None else Path(out_dir) / f"m{m}_d{d:g}"
        res = simulate(case, sub, progress=False)
        if monitor not in res.monitors:
            raise SceneError(f"bend map: the scene has no bend_angle monitor named {monitor!r}")
        mx[i, j] = res.monitors[monitor]["signed_deg"]
        st[i, j] = steady_bend(res, monitor)
        status[i][j] = res.status
        logger.info("m = %d, delta_chi = %g Pa: max %.3f deg, steady %.3f deg (%s)", m, d,
                    mx[i, j], st[i, j], res.status)
    bm = BendMap(m=np.asarray(ms), delta_chi=np.asarray(delta_chis, float), max_deg=mx,
                 steady_deg=st, status=tuple(tuple(r) for r in status), base_chi_s=base_chi_s)
    if out_dir is not None:
        bm.save(Path(out_dir) / "bend_map.json")
    return bm


# -- the logic table (Fig. 4E-G) ---------------------------------------------------------------
@dataclass(frozen=True)
class LogicTable:
    """Outcome of every input case of a logic scene.

    Attributes
    ----------
    inputs
        Input names, in the scene's order.
    outputs
        Names of the ``switched`` monitors reported (the scene's ``logic.output`` first).
    rows
        One per case: ``(impacted, switched)``, tuples of booleans over ``inputs`` and
        ``outputs``.
    fractions
        Final switched fraction per case and output.
    status
        Run status per case.
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    rows: tuple[tuple[tuple[bool, ...], tuple[bool, ...]], ...]
    fractions: tuple[tuple[float, ...], ...]
    status: tuple[str, ...]

    def table(self) -> list[dict[str, int]]:
        """Rows as dicts ``{input: 0/1, ..., output: 0/1, ...}`` (1 = impacted / switched)."""
        return [{**{n: int(v) for n, v in zip(self.inputs, imp, strict=True)},
                 **{n: int(v) for n, v in zip(self.outputs, sw, strict=True)}}
                for imp, sw in self.rows]

    def markdown(self) -> str:
        """The table in Markdown (1 = impacted input / switched output)."""
        head = [*self.inputs, *self.outputs]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(str(r[k]) for k in head) + " |" for r in self.table()]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"schema": 1, "inputs": list(self.inputs), "outputs": list(self.outputs),
                "table": self.table(), "fractions": [list(f) for f in self.fractions],
                "status": list(self.status)}


def logic_table(scene: Scene, out_dir: Path | None = None) -> LogicTable:
    """Run a scene with a ``[logic]`` table once per subset of its inputs.

    Case ``k`` impacts the inputs whose bits are set in ``k`` (none, A, B, A and B for
    two inputs) and nothing else: the scene's own ``[impact]`` is replaced. The output
    is the ``switched`` monitor named ``logic.output``; every other ``switched``
    monitor is reported beside it (e.g. the input branches, to see whether a front
    from one input runs back up the other).
    """
    lg = scene.logic
    if lg is None:
        raise SceneError("logic table: the scene has no [logic] table")
    names = tuple(lg.inputs)
    outs = [m.name for m in scene.monitors if m.kind == "switched"]
    if lg.output not in outs:
        raise SceneError(f"logic.output: no switched monitor named {lg.output!r}; "
                         f"switched monitors are {outs}")
    outs.remove(lg.output)
    outputs = (lg.output, *outs)
    rows, fracs, status = [], [], []
    for k in range(2 ** len(names)):
        bits = tuple(bool(k >> i & 1) for i in range(len(names)))
        impact: tuple[Box, ...] = tuple(b for n, b, on in zip(names, lg.inputs.values(), bits,
                                                              strict=True) if on)
        label = "+".join(n for n, on in zip(names, bits, strict=True) if on) or "none"
        case = replace(scene, name=f"{scene.name}-{label}", impact=impact)
        sub = None if out_dir is None else Path(out_dir) / label
        res = simulate(case, sub, progress=False)
        sw = tuple(bool(res.monitors[o]["switched"]) for o in outputs)
        rows.append((bits, sw))
        fracs.append(tuple(float(res.monitors[o]["final_fraction"]) for o in outputs))
        status.append(res.status)
        logger.info("inputs %s: %s", label, dict(zip(outputs, sw, strict=True)))
    lt = LogicTable(inputs=names, outputs=outputs, rows=tuple(rows), fractions=tuple(fracs),
                    status=tuple(status))
    if out_dir is not None:
        write_json(Path(out_dir) / "logic_table.json", lt.to_dict())
        (Path(out_dir) / "logic_table.md").write_text(lt.markdown() + "\n")
    return lt
