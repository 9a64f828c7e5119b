"""``samm simulate SCENE.toml --out DIR``: run one continuum scene and write its outputs."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from continuum.history import NoteCode
from continuum.output import quantity
from continuum.preflight import preflight
from continuum.scene import Scene, SceneError, load_scene
from continuum.simulate import SimulationResult, simulate
from core.jsonio import jsonable, write_json
from core.provenance import Provenance
from pipelines.errors import InputError, command

__all__ = ["add_parser", "main", "run", "scene_that_ran", "summary_of"]

logger = logging.getLogger(__name__)


def default_scene_path() -> Path:
    """The built-in strip scene (Fig. 3A), shipped inside the package."""
    return Path(str(resources.files("pipelines") / "data" / "strip.toml"))


def scene_that_ran(scene: Scene, result: SimulationResult) -> Scene:
    """``scene`` as :func:`continuum.simulate.simulate` ran it.

    A ``time.dt`` too coarse for the error control was reduced (note
    ``time_dt_reduced``): the run, and its ``summary.json``, used the reduced step.
    """
    reduced = [n for n in result.notes_coded if n.code is NoteCode.TIME_DT_REDUCED]
    if not reduced:
        return scene
    return dataclasses.replace(scene, time=dataclasses.replace(
        scene.time, dt=reduced[-1].data["dt_used"]))


def summary_of(scene: Scene, result: SimulationResult) -> dict[str, Any]:
    """The content of the run's ``summary.json``, from the result in memory."""
    return jsonable(result.summary(scene_that_ran(scene, result)))


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``samm simulate``."""
    p = sub.add_parser(
        "simulate",
        help="run a continuum scene (transition fronts, Eq. 5)",
        description=(
            "Simulate a structure of bistable cells with the continuum model of Eq. 5 "
            "(constant-strain triangles, variational updates, Newton). Writes summary.json "
            "(front velocity, width, positions, status), an x-t diagram and snapshots (PNG), "
            "history.npz and, if the scene asks, a VTU series (fields.pvd, ending with the final "
            "state) for ParaView. Scene keys, units and ranges: README 'Scenes' and the "
            "annotated scenes/strip.toml; a walk-through: docs/tutorial.md."
        ),
    )
    p.add_argument("scene", nargs="?", type=Path, default=None,
                   help="scene TOML file (default: the built-in Fig. 3A strip)")
    p.add_argument("--out", type=Path, default=Path("out/simulate"),
                   help="output directory (default: out/simulate)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--max-elements", type=int, default=None,
                   help="refuse meshes estimated beyond this many triangles (default: the "
                        "scene's [solver] max_elements, 500000)")
    p.set_defaults(run=run)
    return p


@command
def run(args: argparse.Namespace) -> int:
    """Run the command; 0 on a completed or stalled run, 1 on a failed one, 2 on bad input.

    3 on an internal error (:mod:`pipelines.errors`).
    """
    path = args.scene if args.scene is not None else default_scene_path()
    try:
        scene = load_scene(path)
        if getattr(args, "max_elements", None) is not None:
            if args.max_elements < 1:
                raise InputError(f"--max-elements: must be >= 1, got {args.max_elements}")
            scene = dataclasses.replace(scene, solver=dataclasses.replace(
                scene.solver, max_elements=args.max_elements))
        preflight(scene)  # cost, impact, monitors, probe, defects: before any file
    except SceneError as exc:
        logger.error("%s", exc)
        return 2
    out: Path = args.out
    (out / "scene.toml").write_text(scene.dumps())
    prov = Provenance(settings={"command": "simulate", "scene": str(path)})
    write_json(out / "run.json", {"provenance": prov.to_dict(), "argv": sys.argv[1:]})
    result = simulate(scene, out, progress=not args.no_progress)
    summary = summary_of(scene, result)
    logger.info("wrote %s: status %s, front velocity %s, width %s", out, summary["status"],
                quantity(summary["front"]["velocity"], "m/s"),
                quantity(summary["front"]["width"], "m"))
    model = summary["model"]
    size = (f"{model['cells']} cells" if "cells" in model else f"{model['elements']} elements")
    logger.info("structure model: %s, %s", model["description"], size)
    est = summary["front"].get("velocity_error_estimate")
    if est is not None:  # the run had [solver] accuracy: the error estimates
        def pct(x: float | None) -> str:
            return "unknown" if x is None else f"{100.0 * x:.2g} %"

        logger.info("front velocity error estimate: %s (time %s, mesh %s) for accuracy %s "
                    "(the structure model's own error not included); mesh part: %s",
                    pct(est.get("total")), pct(est.get("time")), pct(est.get("mesh")),
                    pct(est.get("accuracy")), est.get("mesh_basis", "unknown"))
    bal = summary["energy"]["balance"]
    logger.info("energy balance: released %s, dissipated %s J/m, gap %s (expected of order %s)",
                quantity(bal["released"]), quantity(bal["dissipated"]),
                quantity(bal["relative_gap"], digits=2), quantity(bal["expected_gap_scale"],
                                                                  digits=2))
    return 1 if result.outcome.failed else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m pipelines.simulate``: same as ``samm simulate``."""
    from pipelines.cli import main as cli_main

    return cli_main(["simulate", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
