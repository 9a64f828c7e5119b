"""``samm design-map CONFIG.toml --out DIR``: sweep two cell parameters, map the features.

Also ``python -m pipelines.design_map CONFIG.toml --out DIR``. The config (TOML, SI
units; lengths in units of L when ``lengths = "L"``)::

    schema = 1
    name = "small"
    point = "cell"            # "cell": FEA + fit; "kinematic": pin model; "analytic": family
    lengths = "L"             # "L": a, b, c, d, kerf, pocket, notch_length in units of L; "m"

    [fixed]                   # parameters held fixed (L always in m)
    L = 0.027
    c = 0.025

    [x]                       # first swept parameter: values = [...] or start/stop/num
    name = "a"
    values = [0.45, 0.50, 0.55]

    [y]
    name = "b"
    start = 0.06
    stop = 0.14
    num = 3

    [executor]
    kind = "process"          # "process", "thread", "serial" or "dask"
    workers = 2
    address = ""              # Dask scheduler address; given -> Dask

    [cell]                    # settings for point = "cell" (see fitting.maps.map_points)
    material = "latex"
    eps_max = 0.34

    [plot]
    fields = ["W_s", "barrier", "eps_s"]
    wells = [[0, 0], [2, 2]]  # grid points whose double wells are overlaid

Writes ``design_map.npz`` + ``design_map.json`` (the :class:`fitting.maps.DesignMap`),
``design_map.png`` (Fig. 2C/E style), ``wells.png`` (Fig. 2D/F style), ``trends.json``
(the paper's trends as numbers), ``inverse.json`` (with ``--target``), ``config.toml``
and ``run.json``. Finished points are cached under ``DIR/cache`` (or ``--cache``), so a
killed run resumes.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import math
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.jsonio import write_json
from core.provenance import Provenance
from fitting.io import check_keys
from pipelines.errors import InputError, command

if TYPE_CHECKING:
    from fitting.maps.executors import Executor
    from fitting.maps.map_data import Axis, DesignMap

__all__ = ["ConfigError", "MapConfig", "add_parser", "load_config", "main", "run"]

logger = logging.getLogger(__name__)

SCHEMA = 1
# lengths given in units of L when lengths = "L"
LENGTH_KEYS = frozenset({"a", "b", "c", "d", "kerf", "pocket", "notch_length"})
_TOP = {"schema", "name", "point", "lengths", "fixed", "x", "y", "executor", "cell", "plot"}
_AXIS = {"name", "values", "start", "stop", "num"}
_EXEC = {"kind", "workers", "address"}
_PLOT = {"fields", "wells"}
MAX_AXIS = 1000  # values on one axis (a 1000 x 1000 map is a million cell FEAs)


class ConfigError(ValueError):
    """A design-map config that is malformed; the message names the key."""


@dataclass(frozen=True)
class MapConfig:
    """A parsed design-map config (lengths already in m).

    Attributes
    ----------
    name
        Map label.
    point
        ``"cell"``, ``"kinematic"`` or ``"analytic"`` (see :mod:`fitting.maps.map_points`).
    fixed
        Fixed parameters (geometry in m, plus the ``[cell]`` settings for cell maps).
    x, y
        ``(name, values in m)`` of the swept parameters.
    executor
        ``{"kind", "workers", "address"}``.
    plot_fields, plot_wells
        Panels of the contour figure and points of the well figure.
    """

    name: str
    point: str
    fixed: dict[str, Any]
    x: tuple[str, tuple[float, ...]]
    y: tuple[str, tuple[float, ...]]
    executor: dict[str, Any] = field(default_factory=dict)
    plot_fields: tuple[str, ...] = ("W_s", "barrier", "eps_s")
    plot_wells: tuple[tuple[int, int], ...] = ()


def _check_keys(table: dict[str, Any], allowed: set[str] | frozenset[str], where: str) -> None:
    check_keys(table, allowed, where, ConfigError)


def _axis_values(t: dict[str, Any], where: str) -> tuple[str, list[float]]:
    _check_keys(t, _AXIS, where)
    if "name" not in t:
        raise ConfigError(f"{where}.name: missing")
    if not isinstance(t["name"], str) or not t["name"]:
        raise ConfigError(f"{where}.name: a parameter name (text), got {t['name']!r}")
    try:
        if "values" in t:
            if {"start", "stop", "num"} & set(t):
                raise ConfigError(f"{where}: give either values or start/stop/num, not both")
            if not isinstance(t["values"], list):
                raise ConfigError(f"{where}.values: a list of numbers, got {t['values']!r}")
            vals = [_number(v, f"{where}.values") for v in t["values"]]
        else:
            num = t["num"]
            if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_AXIS:
                raise ConfigError(f"{where}.num: an integer in [1, {MAX_AXIS}], got {num!r}")
            lo, hi = _number(t["start"], f"{where}.start"), _number(t["stop"], f"{where}.stop")
            vals = np.linspace(lo, hi, num).tolist()
    except KeyError as exc:
        raise ConfigError(f"{where}: need values or start/stop/num ({exc} missing)") from exc
    if not vals:
        raise ConfigError(f"{where}: no values")
    if len(vals) > MAX_AXIS:
        raise ConfigError(f"{where}.values: at most {MAX_AXIS} values, got {len(vals)}")
    if any(b <= a for a, b in itertools.pairwise(vals)):
        raise ConfigError(f"{where}: values must increase strictly, got {vals}")
    return t["name"], vals


def _number(v: Any, where: str) -> float:
    try:
        x = float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan
    except OverflowError:  # an integer beyond the float range
        x = math.nan
    if not math.isfinite(x):
        raise ConfigError(f"{where}: expected finite numbers, got {v!r}")
    return x


def load_config(path: str | Path) -> MapConfig:
    """Read and check a design-map config (see the module docstring).

    Parameters
    ----------
    path
        TOML file.

    Returns
    -------
    MapConfig

    Raises
    ------
    ConfigError
        Unknown keys, a wrong schema, missing parameters.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config: no such file {str(path)!r}")
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    _check_keys(data, _TOP, "config")
    if data.get("schema") != SCHEMA:
        raise ConfigError(f"schema: expected {SCHEMA}, got {data.get('schema')!r}")
    point = data.get("point", "cell")
    if point not in ("cell", "kinematic", "analytic"):
        raise ConfigError(f"point: 'cell', 'kinematic' or 'analytic', got {point!r}")
    lengths = data.get("lengths", "L")
    if lengths not in ("L", "m"):
        raise ConfigError(f"lengths: 'L' or 'm', got {lengths!r}")
    fixed = _table(data, "fixed")
    if "L" not in fixed:
        raise ConfigError("fixed.L: the block size L [m] is required")
    L = _number(fixed["L"], "fixed.L")
    if not L > 0:
        raise ConfigError(f"fixed.L: must be > 0, got {L}")
    scale = L if lengths == "L" else 1.0

    def _scaled(k: str, v: Any) -> Any:
        return float(v) * scale if k in LENGTH_KEYS and isinstance(v, int | float) else v

    fixed = {k: (L if k == "L" else _scaled(k, v)) for k, v in fixed.items()}
    xn, xv = _axis_values(_table(data, "x"), "x")
    yn, yv = _axis_values(_table(data, "y"), "y")
    if "L" in (xn, yn):
        raise ConfigError("x/y: sweeping L itself is not supported (lengths scale with it)")
    if xn == yn:
        raise ConfigError(f"x.name, y.name: the two swept parameters must differ, both are "
                          f"{xn!r}")
    cell = _table(data, "cell")
    if cell and point != "cell":
        raise ConfigError("cell: settings given but point is not 'cell'")
    fixed.update({k: _scaled(k, v) for k, v in cell.items()})
    clash = sorted({xn, yn} & set(fixed))
    if clash:
        raise ConfigError(f"fixed: {clash} also swept (as x or y); give each parameter once")
    ex = _table(data, "executor")
    _check_keys(ex, _EXEC, "executor")
    w = ex.get("workers")
    if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 1):
        raise ConfigError(f"executor.workers: an integer >= 1, got {w!r}")
    plot = _table(data, "plot")
    _check_keys(plot, _PLOT, "plot")
    _check_plot(plot)
    return MapConfig(
        name=str(data.get("name", Path(path).stem)),
        point=point,
        fixed=fixed,
        x=(xn, tuple(_scaled(xn, v) for v in xv)),
        y=(yn, tuple(_scaled(yn, v) for v in yv)),
        executor={
            "kind": str(ex.get("kind", "process")),
            "workers": ex.get("workers"),
            "address": str(ex.get("address", "")) or None,
        },
        plot_fields=tuple(plot.get("fields", ("W_s", "barrier", "eps_s"))),
        plot_wells=tuple((int(i), int(j)) for i, j in plot.get("wells", ())),
    )


def _table(data: dict[str, Any], key: str) -> dict[str, Any]:
    t = data.get(key, {})
    if not isinstance(t, dict):
        raise ConfigError(f"{key}: expected a table [{key}], got {type(t).__name__}")
    return dict(t)


def _check_plot(plot: dict[str, Any]) -> None:
    from fitting.maps.map_data import FIELDS

    fields = plot.get("fields", [])
    if not isinstance(fields, list) or any(f not in FIELDS for f in fields):
        raise ConfigError(f"plot.fields: a list of map fields {list(FIELDS)}, got {fields!r}")
    wells = plot.get("wells", [])
    if not isinstance(wells, list) or not all(
            isinstance(ij, list) and len(ij) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in ij)
            for ij in wells):
        raise ConfigError(f"plot.wells: a list of grid indices [[i, j], ...], got {wells!r}")


def _sample_points(cfg: MapConfig) -> list[tuple[str, dict[str, Any]]]:
    """``(where, params)`` of every swept value (the other axis at its first value).

    The first is the grid's first point (an error there is most likely the fixed
    settings'), then ``x.values[i]`` and ``y.values[j]``.
    """
    (xn, xv), (yn, yv) = cfg.x, cfg.y
    pts = [(f"[cell]/[fixed] at the first grid point ({xn} = {xv[0]:g}, {yn} = {yv[0]:g})",
            {**cfg.fixed, xn: xv[0], yn: yv[0]})]
    pts += [(f"x.values[{i}] ({xn} = {v:g})", {**cfg.fixed, xn: v, yn: yv[0]})
            for i, v in enumerate(xv) if i]
    pts += [(f"y.values[{j}] ({yn} = {v:g})", {**cfg.fixed, xn: xv[0], yn: v})
            for j, v in enumerate(yv) if j]
    return pts


def _check_cell_config(cfg: MapConfig) -> None:
    """Refuse a cell map whose ``[cell]`` or ``[fixed]`` settings no point could run.

    Every swept value goes through :func:`fitting.maps.map_points.check_cell_settings`
    (unknown keys, material, mesh, solver and sweep settings), and the geometry through
    :class:`cellfea.geom.geometry.CellGeometry` at the grid's four corners: a geometry no
    corner can build is a config error, one only some corners cannot build is left to
    those points (a map may reach past the family's range).
    """
    if cfg.point != "cell":
        return
    from cellfea.geom.geometry import CellGeometry
    from fitting.maps.map_points import GEO_FIELDS, check_cell_settings

    for where, params in _sample_points(cfg):
        try:
            check_cell_settings(params)
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    (xn, xv), (yn, yv) = cfg.x, cfg.y
    errors = []
    for x in dict.fromkeys((xv[0], xv[-1])):
        for y in dict.fromkeys((yv[0], yv[-1])):
            geo = {k: v for k, v in {**cfg.fixed, xn: x, yn: y}.items() if k in GEO_FIELDS}
            try:
                CellGeometry.from_dict(geo)
            except (ValueError, TypeError) as exc:
                errors.append(f"({xn} = {x:g}, {yn} = {y:g}): {exc}")
            else:
                return
    raise ConfigError(f"[fixed]: no corner of the grid is a valid cell geometry; {errors[0]}")


def _check_cost(cfg: MapConfig, max_elements: int | None) -> None:
    """Refuse a cell map whose finest mesh would be too large (before any point runs).

    The estimate (:func:`pipelines.errors.check_cell_cost`) falls with both sizes, so
    the largest mesh of the grid is the one at the smallest ``h_hinge`` and ``h_max``
    over the swept values (or the fixed value, or the map default).
    """
    if cfg.point != "cell":
        return
    from fitting.maps.map_points import MAP_MESH_DEFAULTS
    from pipelines.errors import check_cell_cost

    sizes = {}
    for k in ("h_hinge", "h_max"):
        axis = next((ax for ax in (cfg.x, cfg.y) if ax[0] == k), None)
        values = axis[1] if axis is not None else (cfg.fixed.get(k, MAP_MESH_DEFAULTS[k]),)
        where = f"{'x' if axis is cfg.x else 'y'}.values" if axis is not None else f"cell.{k}"
        nums = [_number(v, where) for v in values]
        bad = [v for v in nums if not v > 0]
        if bad:
            raise ConfigError(f"{where}: {k} must be > 0, got {bad[0]!r}")
        sizes[k] = min(nums)
    check_cell_cost(sizes["h_hinge"], sizes["h_max"], max_elements)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``samm design-map``."""
    p = sub.add_parser(
        "design-map",
        help="sweep two cell parameters and map the double-well features (Fig. 2)",
        description=(
            "Run the cell FEA and the double-well fit over a grid of two cell parameters "
            "(locally in processes, or on a Dask cluster), caching every finished point so "
            "that a killed run resumes. Writes design_map.{npz,json,png}, wells.png, "
            "trends.json, config.toml and run.json."
        ),
    )
    p.add_argument("config", type=Path, help="design-map TOML config")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/design_map"),
        help="output directory (default: out/design_map)",
    )
    p.add_argument(
        "--cache", type=Path, default=None, help="point cache folder (default: OUT/cache)"
    )
    p.add_argument("--workers", type=int, default=None, help="override executor.workers")
    p.add_argument(
        "--executor",
        choices=["process", "thread", "serial", "dask"],
        default=None,
        help="override executor.kind",
    )
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (implies dask)")
    p.add_argument("--retry-failed", action="store_true", help="recompute cached failures")
    p.add_argument(
        "--target",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="inverse use: find the cell closest to these features "
        "(repeatable, e.g. --target W_s=6000 --target eps_s=0.25)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--max-elements", type=int, default=None,
                   help="refuse cell meshes estimated beyond this many triangles (default "
                        "100000)")
    p.set_defaults(run=run)
    return p


def _point_function(point: str) -> Any:
    from fitting.maps.map_points import analytic_point, cell_point, kinematic_point

    return {"cell": cell_point, "kinematic": kinematic_point, "analytic": analytic_point}[point]


@command
def run(args: argparse.Namespace) -> int:
    """Run the command; 0 when every point finished, 1 when some failed, 2 on bad input.

    3 on an internal error, 130 when interrupted (finished points stay in the cache).
    """
    from fitting.maps.design_map import make_executor
    from fitting.maps.map_data import Axis

    try:
        cfg = _read_config(args)
    except (ConfigError, OSError, tomllib.TOMLDecodeError, ValueError) as exc:
        logger.error("%s: %s", args.config, exc)
        return 2
    targets = _read_targets(args.target, cfg)  # InputError: status 2, naming --target
    exc_cfg = _executor_config(cfg, args)  # InputError for --workers < 1
    out: Path = args.out
    _copy_config(args.config, out / "config.toml")
    try:
        executor = make_executor(exc_cfg["kind"], exc_cfg["workers"], exc_cfg["address"])
    except (ValueError, OSError) as exc:  # DesignMapError, unreachable scheduler
        logger.error("executor %s: %s", exc_cfg, exc)
        return 2
    x, y = Axis(cfg.x[0], cfg.x[1]), Axis(cfg.y[0], cfg.y[1])
    dm = _run_sweep(cfg, args, executor, x, y)
    _write_outputs(dm, cfg, args, exc_cfg, targets)
    return _report(dm, out)


# -- the steps of run ----------------------------------------------------------------------
def _read_config(args: argparse.Namespace) -> MapConfig:
    """The checked config (its cell settings and mesh cost too); raises before any work."""
    cfg = load_config(args.config)
    _check_cell_config(cfg)
    _check_cost(cfg, args.max_elements)
    return cfg


def _read_targets(given: list[str], cfg: MapConfig) -> dict[str, float]:
    """``--target FIELD=VALUE`` as ``{field: value}``; :class:`InputError` naming the flag."""
    from fitting.maps.map_data import FIELDS

    targets: dict[str, float] = {}
    for t in given:
        k, eq, v = (part.strip() for part in t.partition("="))
        if not eq or not k:
            raise InputError(f"--target {t!r}: expected FIELD=VALUE, e.g. --target W_s=6000")
        if k not in FIELDS:
            raise InputError(f"--target {t!r}: {k!r} is not a map field; known: "
                             f"{', '.join(FIELDS)}")
        try:
            targets[k] = float(v)
        except ValueError:
            raise InputError(f"--target {t!r}: the value {v!r} is not a number") from None
        if not math.isfinite(targets[k]):
            raise InputError(f"--target {t!r}: the value must be finite")
    if targets and min(len(cfg.x[1]), len(cfg.y[1])) < 2:
        raise InputError("--target: the inverse needs at least two values on each axis "
                         f"(x has {len(cfg.x[1])}, y has {len(cfg.y[1])})")
    return targets


def _copy_config(src: Path, dst: Path) -> None:
    """``OUT/config.toml``: the config as read (nothing to do when it is that file).

    Written as a new file (:func:`core.jsonio.atomic_write_text`): a link at ``dst`` is
    replaced, never followed.
    """
    from core.jsonio import atomic_write_text

    text = Path(src).read_text(encoding="utf-8")
    if dst.is_file() and not dst.is_symlink() and dst.resolve() == Path(src).resolve():
        return  # resuming from the sweep's own copy
    atomic_write_text(dst, text)


def _executor_config(cfg: MapConfig, args: argparse.Namespace) -> dict[str, Any]:
    """The config's ``[executor]`` with the command line's overrides, workers capped.

    ``--workers`` must be >= 1; a local pool is capped at the cores this process may use
    (:func:`pipelines.errors.cap_workers`, with a note on the log).
    """
    from pipelines.errors import cap_workers

    exc_cfg = dict(cfg.executor)
    if args.executor:
        exc_cfg["kind"] = args.executor
    if args.workers is not None:
        if args.workers < 1:
            raise InputError(f"--workers: need an integer >= 1, got {args.workers}")
        exc_cfg["workers"] = args.workers
    if args.scheduler:
        exc_cfg["address"] = args.scheduler
    local = not exc_cfg.get("address") and exc_cfg.get("kind") in ("process", "thread")
    if local and exc_cfg.get("workers") is not None:
        flag = "--workers" if args.workers is not None else "executor.workers"
        exc_cfg["workers"] = cap_workers(int(exc_cfg["workers"]), flag)
    return exc_cfg


def _run_sweep(cfg: MapConfig, args: argparse.Namespace, executor: Executor, x: Axis,
               y: Axis) -> DesignMap:
    """The sweep under a progress bar; closes the bar and ``executor`` however it ends."""
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    from fitting.maps.design_map import sweep

    bar = tqdm(
        total=len(x.values) * len(y.values),
        unit="pt",
        desc=cfg.name,
        disable=args.no_progress,
        dynamic_ncols=True,
        smoothing=0.1,
    )

    def on_point(outcome: Any, done: int, n: int) -> None:
        bar.update(1)
        if not outcome.ok:
            bar.set_postfix_str("failed: " + outcome.record.error[:40])

    try:
        with logging_redirect_tqdm():
            return sweep(
                _point_function(cfg.point),
                x,
                y,
                fixed=cfg.fixed,
                cache_dir=args.cache or (args.out / "cache"),
                executor=executor,
                retry_failed=args.retry_failed,
                on_point=on_point,
                name=cfg.name,
            )
    finally:
        bar.close()
        executor.close()


def _write_outputs(dm: DesignMap, cfg: MapConfig, args: argparse.Namespace, exc_cfg: dict[str, Any],
                   targets: dict[str, float]) -> None:
    """The map, its plots, trends, the inverse (with ``--target``) and ``run.json``."""
    from fitting.maps.map_plots import plot_design_map, plot_map_wells
    from fitting.maps.trends import map_trends

    out: Path = args.out
    dm.save(out / "design_map")
    marks = [ij for ij in cfg.plot_wells if ij[0] < dm.shape[0] and ij[1] < dm.shape[1]]
    plot_design_map(dm, cfg.plot_fields, marks=marks).savefig(out / "design_map.png", dpi=130)
    corners = [(i, j) for i in (0, dm.shape[0] - 1) for j in (0, dm.shape[1] - 1)]
    wells = marks or list(dict.fromkeys(corners))
    plot_map_wells(dm, wells).savefig(out / "wells.png", dpi=130)
    trends = map_trends(dm)
    write_json(out / "trends.json", trends)
    if targets:
        try:
            m = dm.inverse(targets)
            write_json(out / "inverse.json", {
                "targets": m.targets, "params": m.params, "predicted": m.predicted,
                "rel_error": m.rel_error, "error": m.error, "nearest": list(m.nearest)})
        except ValueError as exc:
            logger.error("inverse: %s", exc)
    prov = Provenance(
        settings={
            "command": "design-map",
            "config": str(args.config),
            "executor_config": exc_cfg,
            **dm.provenance.get("settings", {}),
        }
    )
    write_json(out / "run.json", {"provenance": prov.to_dict(), "argv": sys.argv[1:]})


def _report(dm: DesignMap, out: Path) -> int:
    """Log the summary and the failed points; the exit status (1 when some failed)."""
    n_failed = int((dm.status == 1).sum())
    logger.info(
        "wrote %s: %d points, %d bistable, %d failed, %d computed, %d from cache",
        out,
        dm.shape[0] * dm.shape[1],
        int(dm.bistable.sum()),
        n_failed,
        dm.provenance["settings"]["n_computed"],
        dm.provenance["settings"]["n_cached"],
    )
    for key, msg in dm.errors.items():
        logger.warning("point %s failed: %s", key, msg)
    return 1 if n_failed else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m pipelines.design_map``: same as ``samm design-map``."""
    from pipelines.cli import main as cli_main

    return cli_main(["design-map", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
