r"""From optimised wells to cells to cut, and the closed loop through the cell FEA.

Every well of a designed scene is a *site*: a design that a region names (a branch, a
band, the base), or one layer of a layered grading (its coefficient blend). A site's
cell, for a well of the paper's quartic family, is the design map's inverse lookup
(:meth:`fitting.maps.DesignMap.inverse`, over the logarithms of the cell's lengths and
of W_s: :func:`log_map`) of its open well: :math:`\varepsilon_s` and :math:`W_s = 3\,
\chi(\varepsilon_s) / k`, with ``k`` the energy scale from the map's cells to the
scene's (``[cells] chi_scale``); for a member of a map family
(:class:`pipelines.design_family.MapFamily`) it is the map's cell at the member's value
(:func:`map_cells`).

The closed loop computes every site's cell with the cell FEA exactly as the map's points
were computed (:func:`fitting.maps.map_points.cell_job`: the map's mesh, material and
strain path; ``[cells] mesh`` coarsens or refines it), fits its double well as the
family says (a map family: as the map fitted its points; the quartic family: as ``samm
run`` fits a cell), scales it by ``k``, and re-runs the structure with these wells: a
layered grading becomes one region per layer, each with its cell's well.
"""

from __future__ import annotations

import io
import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from cellfea.job import CellJob, run_cell
from continuum.scene import Box, Region, Scene
from fitting import DoubleWell, DoubleWellError
from fitting.fit import FitError
from fitting.maps import Axis, CellCache, DesignMap, Executor
from fitting.maps.executors import run_point
from fitting.maps.map_points import cell_job
from pipelines.design_family import MapFamily, QuarticFamily

__all__ = ["CELL_POINTS", "CellSite", "blend_wells", "cell_sites", "closed_loop_scene",
           "draw_cells", "fea_point", "fea_wells", "layer_links", "log_map", "lookup_cells",
           "map_cells", "split_layers"]

logger = logging.getLogger(__name__)

Family = QuarticFamily | MapFamily

CELL_POINTS = ("fitting.maps.map_points.cell_point",  # the point function of a cell-FEA
               "fitting.map_points.cell_point")  # design map (and its name in older maps)


@dataclass(frozen=True)
class CellSite:
    """A well of a designed scene that a cell has to realise.

    Attributes
    ----------
    name
        The design's name, or ``"<region>.layer<j>"`` (1 = the grading's start side).
    used_by
        The regions that use it (``"material"``, ``"regions[0]"``, ...).
    well
        Its double well (scene units).
    """

    name: str
    used_by: tuple[str, ...]
    well: DoubleWell


def _layered(reg: Region) -> bool:
    g = reg.grading
    return g is not None and g.layers >= 2 and g.sections < 2


def _where(i: int, reg: Region) -> str:
    return "material" if i == 0 else (reg.name or f"regions[{i - 1}]")


def blend_wells(a: DoubleWell, b: DoubleWell, s: float, name: str = "") -> DoubleWell:
    """The coefficient blend ``(1 - s) a + s b`` (a grading's layer between its ends)."""
    ca, cb = np.asarray(a.coeffs), np.asarray(b.coeffs)
    n = max(ca.size, cb.size)
    ca, cb = np.pad(ca, (0, n - ca.size)), np.pad(cb, (0, n - cb.size))
    return DoubleWell(tuple(float(v) for v in (1.0 - s) * ca + s * cb), name=name)


def layer_links(scene: Scene) -> dict[str, tuple[str, str, float]]:
    """Every layer of the scene's layered gradings: ``name -> (start, end, fraction)``.

    Layer ``j`` (1 = the start side) of the grading of region ``where`` is
    ``"<where>.layer<j>"``, its fraction ``(j - 1) / (layers - 1)`` of the way to ``end``.
    """
    out = {}
    for i, reg in enumerate((scene.material, *scene.regions)):
        if _layered(reg):
            g = reg.grading
            assert g is not None
            for j in range(g.layers):
                out[f"{_where(i, reg)}.layer{j + 1}"] = (g.start, g.end, j / (g.layers - 1))
    return out


def cell_sites(scene: Scene) -> list[CellSite]:
    """Every well of ``scene`` a cell must realise (see the module docstring).

    A grading without layers (continuous) or with sections contributes its two end
    designs: its cells are the end points, the structure blends between them.
    """
    sites: dict[str, CellSite] = {}
    links = layer_links(scene)

    def add(name: str, where: str, well: DoubleWell) -> None:
        s = sites.get(name)
        sites[name] = CellSite(name, (*s.used_by, where) if s else (where,), well)

    for i, reg in enumerate((scene.material, *scene.regions)):
        where = _where(i, reg)
        if reg.design is not None:
            add(reg.design, where, scene.designs[reg.design])
        elif reg.grading is not None and _layered(reg):
            for name, (a, b, s) in links.items():
                if name.startswith(f"{where}.layer"):
                    add(name, where, blend_wells(scene.designs[a], scene.designs[b], s, name))
        elif reg.grading is not None:
            for d in (reg.grading.start, reg.grading.end):
                add(d, where, scene.designs[d])
    return list(sites.values())


def log_map(dmap: DesignMap) -> DesignMap:
    """The map over ``log`` of its two dimensions, with ``log W_s`` for ``W_s``.

    The open-state energy is a power of the cell's lengths (W_s ~ c^2.9 along the hinge
    thickness, ~ b^-0.8 along the hinge length: the maps' READMEs), a straight line in
    these coordinates, while eps_s is linear in a (nearly linear in log a over the maps'
    +-15 %). Bilinear interpolation in the lengths themselves overestimates W_s between
    grid points (by 7-9 % at c = 0.0077-0.0081 L on the Fig. 2E map, against the cell FEA
    there; 0.6-0.9 % in these coordinates).
    """
    W = np.asarray(dmap.fields["W_s"], dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        logW = np.where(W > 0.0, np.log(np.where(W > 0.0, W, 1.0)), np.nan)
    return replace(dmap, x=Axis(dmap.x.name, tuple(np.log(dmap.x.array))),
                   y=Axis(dmap.y.name, tuple(np.log(dmap.y.array))),
                   fields={**dmap.fields, "W_s": logW})


def lookup_cells(sites: list[CellSite], dmap: DesignMap, chi_scale: float
                 ) -> list[dict[str, Any]]:
    """The cell dimensions of every site from the map's inverse (open-well strain and energy).

    The inverse runs on :func:`log_map` of ``dmap`` (mismatch scales: 0.001 in eps_s,
    0.1 % in W_s). Returns one record per site: ``a``, ``b``, ``c`` [m] and over ``L``, the
    map's prediction, its relative mismatch and the full parameter set of the map's point.
    """
    L = float(dmap.fixed.get("L", 0.027))
    lm = log_map(dmap)
    out = []
    for s in sites:
        f = s.well.features
        W_s = 3.0 * float(f.chi_s) / chi_scale
        targets = {"eps_s": float(f.eps_s), "W_s": W_s}
        m = lm.inverse({"eps_s": targets["eps_s"], "W_s": math.log(W_s)},
                       scales={"eps_s": 1e-3, "W_s": 1e-3})
        params = {**m.params, dmap.x.name: math.exp(m.params[dmap.x.name]),
                  dmap.y.name: math.exp(m.params[dmap.y.name])}
        pred = {"eps_s": m.predicted["eps_s"], "W_s": math.exp(m.predicted["W_s"])}
        m = replace(m, params=params, predicted=pred,
                    rel_error={k: (pred[k] - v) / v for k, v in targets.items()},
                    targets=targets)
        dims = {k: float(m.params[k]) for k in ("a", "b", "c") if k in m.params}
        out.append({
            "site": s.name, "used_by": list(s.used_by), "chi_s": float(f.chi_s),
            "eps_s": float(f.eps_s), "chi_b": float(f.chi_b), "eps_b": float(f.eps_b),
            **dims, "over_L": {k: v / L for k, v in dims.items()}, "L": L,
            "map_targets": targets, "map_predicted": m.predicted,
            "map_rel_error": m.rel_error, "map_error": m.error,
            "params": {k: v for k, v in m.params.items()},
        })
        m = replace(m, error=float(np.sqrt(np.mean(np.square(list(m.rel_error.values()))))))
        if m.error > 0.01:
            logger.warning("cell %s: chi(eps_s) = %.1f Pa, eps_s = %.4f lie outside the design "
                           "map (the nearest cell misses by %.1f %% rms)", s.name, f.chi_s,
                           f.eps_s, 100 * m.error)
        logger.info("cell %s: a = %.4g L, b = %.4g L, c = %.4g L (map mismatch %.2g)", s.name,
                    dims.get("a", math.nan) / L, dims.get("b", math.nan) / L,
                    dims.get("c", math.nan) / L, m.error)
    return out


def map_cells(sites: list[CellSite], family: MapFamily, values: dict[str, float]
              ) -> list[dict[str, Any]]:
    """The cells of a map family's sites: each site is the map's cell at its value.

    The same records as :func:`lookup_cells`; the map's prediction is the family's own
    interpolated features, so the mismatch is 0 by construction.
    """
    out = []
    for s in sites:
        if s.name not in values:
            raise ValueError(f"cell {s.name}: its well is not a member of the family (no value)")
        v = values[s.name]
        params = family.cell(v)
        L = family.L
        dims = {k: float(params[k]) for k in ("a", "b", "c") if k in params}
        f = s.well.features
        pred = family.cell_features(v)
        targets = {"eps_s": float(f.eps_s), "W_s": 3.0 * float(f.chi_s) / family.chi_scale}
        out.append({
            "site": s.name, "used_by": list(s.used_by), "chi_s": float(f.chi_s),
            "eps_s": float(f.eps_s), "chi_b": float(f.chi_b), "eps_b": float(f.eps_b),
            "value": v, "unit": family.unit,
            **dims, "over_L": {k: x / L for k, x in dims.items()}, "L": L,
            "map_targets": targets, "map_predicted": {k: pred[k] for k in targets},
            "map_rel_error": {k: (pred[k] - t) / t for k, t in targets.items()},
            "map_error": 0.0, "map_interpolated": pred, "params": params,
        })
        logger.info("cell %s: %s = %.5g L on the map's line %s = %.4g L", s.name, family.vary,
                    v, family.other, family.at / L)
    return out


def fea_point(params: dict[str, Any]) -> dict[str, Any]:
    """Executor entry point: run one :class:`cellfea.job.CellJob` into its cache entry."""
    run = run_cell(CellJob.from_dict(params["job"]))
    if not run.complete:
        logger.warning("cell FEA stopped early (partial curve kept): %s", run.failure)
    CellCache(params["cache"], params["version"]).put(run)
    return {"wall_s": run.wall_s, "failure": run.failure}


def fea_wells(cells: list[dict[str, Any]], chi_scale: float, mesh: dict[str, float],
              cache_dir: Path, executor: Executor | None, family: Family
              ) -> list[dict[str, Any]]:
    """Compute each cell with the cell FEA, fit its double well, scale it to the scene.

    The job of a cell is the map's point job (:func:`fitting.maps.map_points.cell_job`
    of the map's fixed settings, the cell's dimensions and ``mesh``); its curve is cached
    in ``cache_dir`` (:class:`fitting.maps.CellCache`: a rerun reads it) and fitted as
    the family says (:meth:`~pipelines.design_family.MapFamily.fit_cell`: a map family's
    cells as the map fitted its points, the paper's quartic's cells as ``samm run`` fits
    a cell).

    Returns per cell ``{"site", "well" (scene units, or None), "curve_features" (W units),
    "fit", "failure", "cached", "wall_s"}``.
    """
    cache = CellCache(cache_dir)
    jobs = [cell_job({**c["params"], **mesh})[0] for c in cells]
    todo = [k for k, j in enumerate(jobs) if cache.get(j) is None]
    wall: dict[int, float] = {}
    if todo:
        logger.info("closed loop: cell FEA of %d cell(s)%s", len(todo),
                    f" on {executor.name}" if executor is not None and len(todo) > 1 else "")
        items = [{"job": jobs[k].to_dict(), "cache": str(cache.root), "version": cache.version}
                 for k in todo]
        if executor is None or len(todo) == 1:
            done = ((j, run_point(fea_point, it)) for j, it in enumerate(items))
        else:
            done = executor.run(fea_point, items)
        for j, rec in done:
            if not rec.ok:
                logger.warning("cell FEA of %s failed: %s", cells[todo[j]]["site"], rec.error)
            wall[todo[j]] = rec.wall_s
    out = []
    for k, c in enumerate(cells):
        entry: dict[str, Any] = {"site": c["site"], "cached": k not in wall,
                                 "wall_s": wall.get(k, 0.0), "well": None, "failure": None}
        hit = cache.get(jobs[k])
        if hit is None:
            entry["failure"] = "the cell FEA gave no curve"
            out.append(entry)
            continue
        try:
            cf = family.fit_cell(hit.curve, name=c["site"])
            entry["curve_features"] = cf.features
            entry["fit"] = cf.method
            entry["well"] = DoubleWell(tuple(chi_scale * float(v) for v in cf.well.coeffs),
                                       name=c["site"])
            entry["fea_failure"] = hit.failure
        except (FitError, DoubleWellError, ValueError) as exc:
            entry["failure"] = f"{type(exc).__name__}: {exc}"
        out.append(entry)
    return out


def closed_loop_scene(scene: Scene, wells: dict[str, DoubleWell]) -> Scene:
    """``scene`` with every site's well replaced; a layered grading becomes layer regions.

    ``wells`` maps site names (:func:`cell_sites`) to wells. Layer ``j`` of a grading
    along ``y`` over ``[lo, hi]`` in ``m`` layers is the box ``lo + (j - 1) w <= y <=
    lo + j w``, ``w = (hi - lo) / m``, intersected with the graded region's own box.
    """
    designs = dict(scene.designs)
    for name, w in wells.items():
        if name in designs:
            designs[name] = replace(w, name=name)
    material = scene.material
    regions: list[Region] = []
    for i, reg in enumerate((scene.material, *scene.regions)):
        where = _where(i, reg)
        if not _layered(reg):
            if i > 0:
                regions.append(reg)
            continue
        g = reg.grading
        assert g is not None
        x0, y0, x1, y1 = scene.geometry.bounds
        box = reg.where or Box()
        if box.polygon is not None:
            raise ValueError(f"{where}: a layered grading inside a polygon cannot be split "
                             "into layer regions")
        lo_d, hi_d = ((max(box.x_min, x0), min(box.x_max, x1)) if g.along == "x"
                      else (max(box.y_min, y0), min(box.y_max, y1)))
        lo = g.lo if g.lo is not None else lo_d
        hi = g.hi if g.hi is not None else hi_d
        width = (hi - lo) / g.layers
        layers = []
        for j in range(g.layers):
            name = f"{where}.layer{j + 1}"
            designs[name] = replace(wells[name], name=name)
            a = -math.inf if j == 0 else lo + j * width  # the ends reach past lo, hi (clip)
            b = math.inf if j == g.layers - 1 else lo + (j + 1) * width
            k0, k1 = f"{g.along}_min", f"{g.along}_max"
            cut = replace(box, **{k0: max(getattr(box, k0), a), k1: min(getattr(box, k1), b)})
            layers.append(Region(where=cut, design=name, mu=reg.mu, beta=reg.beta,
                                 rho=reg.rho, name=name))
        if i == 0:
            material = replace(reg, grading=None, design=layers[0].design)
            regions.extend(layers[1:])
        else:
            regions.extend(layers)
    return replace(scene, name=f"{scene.name}-closed-loop", designs=designs,
                   material=material, regions=tuple(regions))


def split_layers(scene: Scene) -> Scene:
    """``scene`` with each layered grading as layer regions of its own designs.

    The layers' wells are the grading's coefficient blends (:func:`blend_wells`), so the
    split scene is the graded one, element by element; each layer is then a design
    (``"<where>.layer<j>"``) that a search or a cell can set on its own.
    """
    wells = {s.name: s.well for s in cell_sites(scene) if s.name in layer_links(scene)}
    return replace(closed_loop_scene(scene, wells), name=scene.name)


def draw_cells(path: Path, cells: list[dict[str, Any]]) -> None:
    """``cells.png``: :func:`cellfea.geom.drawing.draw_cell` of every distinct cell, stacked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from cellfea.geom.drawing import draw_cell
    from cellfea.geom.geometry import CellGeometry

    images = []
    for c in cells:
        g = CellGeometry.from_dict({"L": c["L"], "a": c["a"], "b": c["b"], "c": c["c"]})
        fig = draw_cell(g)
        canvas = FigureCanvasAgg(fig)
        buf = io.BytesIO()
        canvas.print_png(buf)
        buf.seek(0)
        images.append((c, plt.imread(buf)))
    fig, axes = plt.subplots(len(images), 1, figsize=(13, 5 * len(images)), squeeze=False)
    for ax, (c, img) in zip(axes[:, 0], images, strict=True):
        ax.imshow(img)
        ax.set_axis_off()
        o = c["over_L"]
        ax.set_title(f"{c['site']} (used by {', '.join(c['used_by'])}): chi(eps_s) = "
                     f"{c['chi_s']:.1f} Pa -> a = {o['a']:.4f} L, b = {o['b']:.4f} L, "
                     f"c = {o['c']:.5f} L", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
