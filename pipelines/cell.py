"""``samm cell --out DIR``: the energy curve W(eps_vol) of one periodic kirigami cell.

Builds the cell (:class:`cellfea.geom.geometry.CellGeometry`, the default bistable design unless
dimensions are given), meshes it with gmsh, and runs the finite-strain periodic solve
(:func:`cellfea.solver.solve.solve_cell`) forward from the closed state to ``--eps-max`` and,
unless ``--no-backward``, back from the end state. Writes

- ``curve.npz`` + ``curve.json``: the :class:`cellfea.curve.EnergyCurve` (for ``samm fit``);
- ``curve.png``: W(eps_vol) of both branches and their lower envelope;
- ``mesh.vtu``: the reference mesh (meshio), with subdomain tags;
- ``states.pvd`` + ``states/*.vtu`` + ``states.json``: the deformed states along the path
  (displacement, principal strain, von Mises stress; every ``--states-every``-th sample
  plus the rest state, barrier, fold and open well; all with ``--all-states``;
  :mod:`pipelines.cell_states`);
- ``cell_states.png``, ``cell_dimensions.png`` with ``--plot``: drawings of the cell;
- ``run.json``: provenance, timings, step counts, branch switches, failure if any.

Exit status: 0 on success (also when only the backward sweep stopped early: a warning,
and ``failure`` in ``run.json``), 1 if the forward sweep stopped early (the partial curve
is written), 2 on bad input, 130 when interrupted (Ctrl-C, SIGTERM) during the solve: the
curve so far is written (``curve.npz/json``, ``curve.png``, ``mesh.vtu``, ``run.json``),
marked ``"complete": false`` and ``"interrupted": true`` in ``curve.json`` and
``run.json``. Every finished run's ``curve.json`` and ``run.json`` say ``"complete"``
(both sweeps reached their ends).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.cell_progress import path_progress
from pipelines.errors import Interrupted, command
from pipelines.plots import plot_curve

__all__ = ["add_parser", "main", "plot_curve", "run", "verdict_line"]

logger = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``samm cell``."""
    p = sub.add_parser(
        "cell",
        help="finite-strain FEA of one periodic cell: W(eps_vol), plot and mesh",
        description=(
            "Mesh the periodic kirigami cell (gmsh) and compute its stored energy per "
            "reference volume W(eps_vol) under Fbar = (1 + eps_vol) I (plane stress, "
            "finite strain, penalty contact), forward from the closed state and back from the "
            "end state, and says whether the cell is bistable: the barrier (eps_b, W_b) of the "
            "branches' lower envelope and the open well (eps_s, W_s), the stable state of the "
            "open branch with tr P = 0 (an elastoplastic cell is bistable only if, unloaded "
            "from past the snap, it rests open in an elastic well). Writes curve.npz/.json "
            "(with the verdict and features), curve.png, mesh.vtu and run.json."
        ),
    )
    p.add_argument("--out", type=Path, default=Path("out/cell"),
                   help="output directory (default: out/cell)")
    p.add_argument(
        "--material",
        default="latex",
        help="material preset or a .json material dictionary (default latex: neo-Hookean, "
        "E = 1.5 MPa, nu = 0.45, which tolerates the design's large hinge rotations; "
        "acetal: elastoplastic J2 acetal, E = 2.306 GPa, nu = 0.35, yield 40.62 MPa, Jin et "
        "al.'s hardening; acetal-elastic: the neo-Hookean acetal; a dictionary with a "
        "'hardening' table {'alpha': [...], 'tau_y': [...] Pa} is elastoplastic)",
    )
    p.add_argument(
        "--reload",
        action="store_true",
        help="after the backward sweep, reload forward to --eps-max (elastoplastic "
        "loading / unloading / reloading; use with --full-backward)",
    )
    p.add_argument("--E", type=float, default=None,
                   help="Young's modulus [Pa] (default: the material's)")
    p.add_argument("--nu", type=float, default=None,
                   help="Poisson's ratio [-] (default: the material's)")
    _add_dimension_options(p)
    _add_path_options(p)
    _add_mesh_options(p)
    p.add_argument("--plot", action="store_true",
                   help="also draw the cell: cell_dimensions.png, cell_states.png")
    p.add_argument("--max-elements", type=int, default=None,
                   help="refuse cell meshes estimated beyond this many triangles (default "
                        "100000; the default mesh has about 4300)")
    # the deformed states along the path (states.pvd, pipelines.cell_states)
    p.add_argument("--progress-every", type=float, default=30.0, metavar="S",
                   help="log the path's progress (strain reached of the target, an estimate "
                   "of the time left) every S seconds of solving (default 30)")
    p.add_argument("--states-every", type=int, default=5,
                   help="write every k-th sample's deformed state to states.pvd (default 5; "
                   "the rest state, barrier, fold and open well always)")
    p.add_argument("--all-states", action="store_true",
                   help="write every sample's deformed state (states.pvd)")
    p.set_defaults(run=run)
    return p



def _add_dimension_options(p: argparse.ArgumentParser) -> None:
    """``samm cell``'s cell dimensions (:data:`_DIMENSIONS`)."""
    g = p.add_argument_group(
        "cell dimensions",
        "Lengths in metres, or as fractions of the block side L with a trailing L "
        "(--c 0.012L). Unset dimensions keep the default bistable design scaled to L "
        "(docs/cell_design.md draws them).",
    )
    for name, meaning, default in _DIMENSIONS:
        g.add_argument(f"--{name}", type=_length, default=None, metavar="LENGTH",
                       help=f"{meaning} (default: {default})")


def _add_path_options(p: argparse.ArgumentParser) -> None:
    """``samm cell``'s strain path: the forward and backward sweeps."""
    s = p.add_argument_group("strain path", "eps_vol = tr(eps) / 2 of the cell, 0 = closed")
    s.add_argument("--eps-max", type=float, default=0.35,
                   help="largest eps_vol of the forward sweep (default: 0.35)")
    s.add_argument("--no-backward", action="store_true",
                   help="skip the backward sweep (the open branch; needed for the open well)")
    s.add_argument(
        "--eps-min-backward",
        type=float,
        default=0.15,
        help="end of the backward sweep (default: 0.15; the open well of the default cell "
        "lies near 0.27, and below 0.2 its open branch runs into contact)",
    )
    s.add_argument(
        "--full-backward",
        action="store_true",
        help="sweep back all the way to --eps-min-backward (default: stop two points past "
        "the crossing with the closed branch, below which no feature reads the open branch)",
    )
    s.add_argument(
        "--d-eps-max",
        type=float,
        default=None,
        help="largest strain increment (default: 1/40 of each sweep's range)",
    )


def _add_mesh_options(p: argparse.ArgumentParser) -> None:
    """``samm cell``'s mesh and solver options."""
    m = p.add_argument_group(
        "mesh and solver",
        "The defaults give eps_b, eps_s, W_s of the default cell within 0.2 % of their "
        "extrapolated mesh limits and W_b 1.2 % above its limit. For a quick look use --order 1 "
        "--h-hinge 2 --h-max 0.3 (about 20 s of CPU; the stiff P1 hinges put the energies "
        "about 1.7x too high, the strains less so).",
    )
    m.add_argument("--order", type=int, choices=[1, 2], default=2,
                   help="element order: 1 (linear, fast, stiff hinges) or 2 (quadratic) "
                   "(default: 2)")
    # the defaults: the fastest of the timed candidates (benchmarks/cell.md, cell
    # mechanics); measured against the extrapolated limits: eps_b -0.16 %, W_b +1.2 %,
    # eps_s -0.08 %, W_s +0.14 %
    m.add_argument("--h-hinge", type=float, default=0.6,
                   help="mesh size in the hinges, as a fraction of the hinge thickness c "
                   "(default: 0.6, i.e. 0.6 c)")
    m.add_argument("--h-max", type=float, default=0.1,
                   help="largest mesh size, as a fraction of L (default: 0.1, i.e. 0.1 L)")
    m.add_argument(
        "--h-corner",
        type=float,
        default=None,
        help="mesh size at the ligaments' re-entrant corners, as a fraction of c "
        "(default: h_hinge / 10; 0: no corner refinement)",
    )
    m.add_argument("--hinge-zone", type=float, default=None,
                   help="refine a zone of this radius around each ligament's axis, as a "
                   "fraction of c, instead of the disc of radius b/2 + c around its centre "
                   "(default: the disc; long thin ligaments, b / c of 30 or more, need far "
                   "fewer elements with a zone of 2 c)")
    m.add_argument("--grading", type=float, default=0.15,
                   help="distance over which the mesh size grows from the hinge size to "
                   "--h-max, as a fraction of L (default: 0.15)")
    m.add_argument("--penalty", type=float, default=10.0,
                   help="contact penalty kappa h / E [-] (default: 10)")
    m.add_argument(
        "--linear-solver",
        choices=["auto", "qdldl", "superlu"],
        default="auto",
        help="factorisation of the tangent (default: auto, qdldl's LDL^T if installed, "
        "else SuperLU)",
    )


#: (option, meaning, default) of the cell dimensions ``samm cell`` accepts
_DIMENSIONS: tuple[tuple[str, str, str], ...] = (
    ("L", "block side: the edge length of the triangle tiling", "0.027 m = 27 mm"),
    ("a", "position of the tuning hinge along its slit, from the slit's end", "0.552 L"),
    ("b", "hinge length: the span of the ligament bridging the slit", "0.06 L"),
    ("c", "hinge thickness: the ligament's width along the slit", "0.01 L"),
    ("kerf", "slit width", "0.01 L"),
)


def _length(text: str) -> tuple[float, bool]:
    """``(value, relative)`` of a length option: ``0.0003`` [m] or ``0.012L`` (of L)."""
    t = text.strip().replace(" ", "")
    rel = t[-1:] in ("L", "l") and t not in ("L", "l")
    num = t[:-1].rstrip("*") if rel else t
    try:
        v = float(num)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: a length in metres (0.00027) or a fraction of L (0.01L)") from None
    return v, rel  # finite and > 0: checked by _check_args, naming the option


def _geometry(args: argparse.Namespace):
    """The cell of the command line: lengths in m, or fractions of L (``0.012L``)."""
    from cellfea.geom.geometry import CellGeometry

    L_opt = args.L
    if L_opt is not None and L_opt[1]:
        raise ValueError("--L: the block side itself is given in metres (0.027), not in L")
    g = CellGeometry.default(L=L_opt[0]) if L_opt is not None else CellGeometry.default()
    changes = {}
    for k in ("a", "b", "c", "kerf"):
        v = getattr(args, k)
        if v is not None:
            changes[k] = v[0] * g.L if v[1] else v[0]
    return dataclasses.replace(g, **changes) if changes else g


def _material(args: argparse.Namespace):
    from cellfea.materials.material import Material, material_from_spec

    m = material_from_spec(args.material)
    if m.model == "j2-hencky" and (args.E is not None or args.nu is not None):
        m = dataclasses.replace(
            m,
            E=args.E if args.E is not None else m.E,
            nu=args.nu if args.nu is not None else m.nu,
            name="user",
        )
    elif args.E is not None or args.nu is not None:
        m = Material(
            E=args.E if args.E is not None else m.E,
            nu=args.nu if args.nu is not None else m.nu,
            name="user",
        )
    return m


def _check_args(args: argparse.Namespace) -> None:
    """Early checks of the numbers (``InputError``): finite, positive where they must be."""
    from pipelines.errors import check_finite

    for name in ("E", "nu", "eps_min_backward", "h_corner"):
        check_finite(f"--{name.replace('_', '-')}", getattr(args, name))
    for name in ("eps_max", "d_eps_max", "h_hinge", "h_max", "penalty", "grading",
                 "hinge_zone"):
        check_finite(f"--{name.replace('_', '-')}", getattr(args, name), positive=True)
    for name in ("L", "a", "b", "c", "kerf"):  # lengths: (value, relative to L) or None
        length = getattr(args, name)
        check_finite(f"--{name}", None if length is None else length[0], positive=True)


def _job(args: argparse.Namespace):
    """The :class:`cellfea.job.CellJob` of the command line (``ValueError`` on bad input)."""
    from cellfea.geom.meshspec import MeshSpec
    from cellfea.job import CellJob, SweepSpec
    from cellfea.solver.solve import SolverOptions

    _check_args(args)
    h_corner = args.h_hinge / 10.0 if args.h_corner is None else (args.h_corner or None)
    return CellJob(
        geometry=_geometry(args),
        material=_material(args),
        mesh=MeshSpec(h_hinge=args.h_hinge, h_max=args.h_max, h_corner=h_corner,
                      grading=args.grading, hinge_zone=args.hinge_zone),
        solver=SolverOptions(
            order=args.order,
            penalty=args.penalty,
            d_eps_max=args.d_eps_max,
            linear_solver=args.linear_solver,
        ),
        sweep=SweepSpec(
            eps_max=args.eps_max,
            backward=not args.no_backward,
            eps_min_backward=args.eps_min_backward,
            stop_past_crossing=not args.full_backward,
            reload=args.reload and not args.no_backward,
        ),
    )


@command
def run(args: argparse.Namespace) -> int:
    """Run the command; 0 on success, 1 if the solve stopped early, 2 on bad input.

    3 on an internal error (:mod:`pipelines.errors`).
    """
    from cellfea.job import CellRunInterrupted, run_cell
    from core.jsonio import write_json
    from fitting.io import write_vtu
    from pipelines.errors import check_cell_cost

    try:
        if args.states_every < 1:
            raise ValueError(f"--states-every: need an integer >= 1, got {args.states_every}")
        every = getattr(args, "progress_every", 30.0)
        if not (math.isfinite(every) and every > 0):
            raise ValueError(f"--progress-every: need seconds > 0, got {every!r}")
        job = _job(args)
        check_cell_cost(job.mesh.h_hinge, job.mesh.h_max, getattr(args, "max_elements", None))
    except (ValueError, TypeError) as exc:
        logger.error("%s", exc)
        return 2
    try:
        with path_progress(job.sweep, f"cell FEA ({job.material.name})", every):
            cell = run_cell(job)
    except CellRunInterrupted as exc:
        _write_interrupted(args, job, exc.run)
        raise Interrupted(
            f"the curve so far ({exc.run.curve.n} points) is written to {args.out} "
            "(curve.json and run.json: complete = false, interrupted = true)") from exc
    except ValueError as exc:  # the mesher refused the geometry
        logger.error("%s", exc)
        return 2
    except RuntimeError as exc:  # pragma: no cover - failed before the first point
        logger.error("%s", exc)
        return 1
    geometry, mesh, curve = job.geometry, cell.mesh, cell.curve
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_vtu(out / "mesh.vtu", mesh.p, mesh.t, cell_data={"subdomain": mesh.subdomain_tags()})
    status, failure = 0, cell.failure
    if not cell.forward_complete:
        logger.error("forward sweep stopped early (partial curve written): %s", failure)
        status = 1
    elif not cell.complete:
        logger.warning("backward sweep stopped early (curve kept): %s", failure)
    curve.save(out / "curve")
    feat = _features(curve)
    plastic = _plastic_verdict(curve, feat)
    verdict = _store_verdict(out / "curve.json", feat, plastic, complete=cell.complete)
    states, state_files = _write_states(out, cell, args, feat)
    plot_curve(curve, out / "curve.png", states)
    files = ["curve.npz", "curve.json", "curve.png", "mesh.vtu", *state_files]
    _log_handover(cell)
    if args.plot:
        from cellfea.geom.drawing import save_drawings

        files += [p.name for p in save_drawings(out, geometry)]
    record = _run_record(args, job, cell, files, verdict, feat)
    write_json(out / "run.json", {**record, "complete": cell.complete, "interrupted": False})
    logger.info(
        "samm cell: %d points, %d branch switch(es), written to %s",
        curve.n,
        int(np.sum(curve.branch_switch)),
        out,
    )
    print(verdict_line(feat, curve.material.name, plastic))
    return status


def _write_interrupted(args: argparse.Namespace, job: Any, cell: Any) -> None:
    """The curve so far of an interrupted run: mesh, curve, plot, ``run.json`` (incomplete).

    Features and the verdict are those of the points so far (a forward sweep cut short
    has no open branch: ``unknown`` or ``monostable`` says nothing about the cell).
    """
    from core.jsonio import write_json
    from fitting.io import write_vtu

    out: Path = args.out
    mesh, curve = cell.mesh, cell.curve
    write_vtu(out / "mesh.vtu", mesh.p, mesh.t, cell_data={"subdomain": mesh.subdomain_tags()})
    curve.save(out / "curve")
    feat = _features(curve) if curve.n >= 3 else None
    verdict = _store_verdict(out / "curve.json", feat, None, complete=False, interrupted=True)
    files = ["curve.npz", "curve.json", "mesh.vtu"]
    if curve.n >= 2:
        plot_curve(curve, out / "curve.png")
        files.append("curve.png")
    record = _run_record(args, job, cell, files, verdict, feat)
    write_json(out / "run.json", {**record, "complete": False, "interrupted": True})
    logger.warning("samm cell interrupted after %d points (eps up to %.4g): the curve so far "
                   "is written (incomplete)", curve.n, float(np.max(curve.eps_vol)))


def _run_record(args: argparse.Namespace, job: Any, cell: Any, files: list[str], verdict: str,
                feat: Any) -> dict[str, Any]:
    """``run.json``: provenance, the job, counts, timings, failure, files and the verdict."""
    from core.provenance import Provenance

    material, mesh, curve, failure = job.material, cell.mesh, cell.curve, cell.failure
    settings = curve.provenance.settings
    return Provenance(
        settings={
            "command": "samm cell",
            "args": {
                k: (str(v) if isinstance(v, Path) else v)
                for k, v in vars(args).items()
                if k != "run"
            },
            "job": job.to_dict(),
            "material": material.to_dict(),
            "geometry": mesh.meta.get("geometry", {}),
            "n_elems": int(mesh.t.shape[1]),
            "n_dofs": settings.get("n_dofs"),
            "n_points": curve.n,
            "n_branch_switches": int(np.sum(curve.branch_switch)),
            "eps_branch_switches": [float(e) for e in curve.eps_vol[curve.branch_switch]],
            "newton_iters_total": int(np.sum(curve.newton_iters)),
            "cutbacks_total": int(np.sum(curve.cutbacks)),
            "max_penetration_m": float(np.max(curve.penetration)) if curve.n else 0.0,
            "timing_s": {
                "mesh": cell.mesh_s,
                "solve": settings.get("wall_s"),
                **settings.get("timing", {}),
            },
            "failure": failure,
            "backward_end_eps": (
                float(curve.eps_vol[curve.branch == 1][-1]) if np.any(curve.branch == 1) else None
            ),
            "files": files,
            "verdict": verdict,
            "features_W": None if feat is None else feat.to_dict(),
            **_energies(curve),
        }
    ).to_dict()


def _features(curve: Any):
    """The envelope's :class:`fitting.features.CurveFeatures`, ``None`` if unreadable."""
    from fitting.features import curve_features

    try:
        return curve_features(curve)
    except ValueError as exc:  # too few points (a forward sweep that stopped at once)
        logger.warning("no features: %s", exc)
        return None


def _plastic_verdict(curve: Any, feat: Any):
    """:func:`fitting.plastic.plastic_verdict` of an elastoplastic curve, else ``None``."""
    if not curve.elastoplastic:
        return None
    from fitting.plastic import plastic_verdict

    pv = plastic_verdict(curve, feat)
    logger.info("samm cell: %s", pv.reason)
    return pv


def _store_verdict(path: Path, feat: Any, plastic: Any = None, *, complete: bool = True,
                   interrupted: bool = False) -> str:
    """Add ``verdict``, ``features_W``, ``complete`` and ``interrupted`` to ``curve.json``.

    Returns the verdict. ``complete``: both sweeps reached their ends; ``interrupted``:
    the run was stopped by Ctrl-C or SIGTERM (the curve holds the points so far).

    ``verdict`` is ``"bistable"``, ``"monostable"`` or ``"unknown"`` (no features) for an
    elastic cell; for an elastoplastic one (``plastic``, a
    :class:`fitting.plastic.PlasticVerdict`, also stored as ``plastic_verdict``)
    ``"bistable"`` or ``"not_bistable"`` by its rest state after unloading past the snap,
    whatever the loading work's features. ``features_W`` holds the features in W units
    (Pa, JSON null where missing; of the loading work for an elastoplastic cell).
    :meth:`cellfea.curve.EnergyCurve.load` ignores these keys.
    """
    if plastic is not None:
        verdict = "bistable" if plastic.bistable else "not_bistable"
    else:
        verdict = "unknown" if feat is None else ("bistable" if feat.bistable else "monostable")
    from core.jsonio import write_json

    meta = json.loads(path.read_text())
    meta.update(verdict=verdict, features_W=None if feat is None else feat.to_dict(),
                complete=bool(complete), interrupted=bool(interrupted))
    if plastic is not None:
        meta["plastic_verdict"] = plastic.to_dict()
    write_json(path, meta, sort_keys=True)
    return verdict


def verdict_line(feat: Any, material: str = "", plastic: Any = None) -> str:
    """One line saying what the cell is: bistable with its features (units), or why not.

    Numbers to 4 significant digits; ``W`` is the energy per reference volume [Pa].
    ``plastic``: the :class:`fitting.plastic.PlasticVerdict` of an elastoplastic cell,
    which decides (its loading work's dip alone is reported as a dip).
    """
    head = "samm cell" + (f" ({material})" if material else "")
    if plastic is not None:
        tag = "BISTABLE" if plastic.bistable else "NOT BISTABLE"
        return f"{head}: {tag} (elastoplastic): {plastic.reason}"
    if feat is None:
        return f"{head}: verdict unknown: too few points for features (see run.json failure)"
    if not feat.bistable:
        return (f"{head}: NOT BISTABLE (monostable): {feat.reason}. samm fit refuses it and "
                "a scene accepts it only with monostable = true")
    kind = ("a kink: the fold where the closed and open branches cross"
            if feat.barrier_kink else "a smooth maximum")
    well = ("the stable equilibrium with tr P = 0" if feat.open_well_exact
            else "interpolated between samples")
    return (f"{head}: BISTABLE: barrier eps_b = {feat.eps_b:.4g}, W_b = {feat.W_b:.4g} Pa "
            f"({kind}); open well eps_s = {feat.eps_s:.6g}, W_s = {feat.W_s:.6g} Pa ({well}); "
            "barrier "
            f"from the open state W_b - W_s = {feat.barrier:.4g} Pa "
            f"({100 * feat.barrier / feat.W_b:.3g} % of W_b)")


def _log_handover(cell: Any) -> None:
    """Log mu (closed, open) with units and the elastic-limit margin line."""
    h = cell.curve.homogenised
    if not h or cell.handover is None:
        logger.warning("samm cell: no hand-over (mu, elastic limit) for this curve")
        return
    mo, well = h.get("mu_open"), h.get("open_well")
    at = "" if well is None else f" at eps_s {well['eps_s']:.8g}"
    logger.info("samm cell: Eq. 5 mu: closed %.6g Pa, open %s%s (curve.json homogenised)",
                h["mu_closed"], "- (no open well)" if mo is None else f"{mo:.6g} Pa", at)
    logger.info("samm cell: %s", cell.handover.limit.message())


def _write_states(out: Path, cell: Any, args: argparse.Namespace, feat: Any
                  ) -> tuple[dict[str, Any] | None, list[str]]:
    """``states.pvd`` of the path; ``(states.json record, files)``, ``(None, [])`` if none.

    ``feat``: the curve's features (:func:`_features`), whose barrier and open well are
    always written; ``None`` if there are none.
    """
    from pipelines.cell_states import write_state_series

    if cell.states is None or len(cell.states) != cell.curve.n:
        logger.warning("samm cell: no states kept; states.pvd not written")
        return None, []
    bistable = feat is not None and feat.bistable
    eps_b, eps_s = (feat.eps_b, feat.eps_s) if bistable else (None, None)
    every = 1 if args.all_states else args.states_every
    files = write_state_series(out, cell, every, eps_b, eps_s)
    return json.loads((out / "states.json").read_text()), files


def _energies(curve: Any) -> dict[str, Any]:
    """Stored and dissipated energy at each sweep's end (elastoplastic curves), logged."""
    if not np.asarray(curve.dissipated).size:
        return {}
    ends = {}
    for b in (int(v) for v in np.unique(curve.branch)):
        i = int(np.nonzero(curve.branch == b)[0][-1])
        ends[str(b)] = {"eps": float(curve.eps_vol[i]), "W": float(curve.W[i]),
                        "stored": float(curve.stored[i]),
                        "dissipated": float(curve.dissipated[i])}  # fmt: skip
        logger.info(
            "branch %d ends at eps %.4g: W %.6g Pa = stored %.6g + dissipated %.6g",
            b, curve.eps_vol[i], curve.W[i], curve.stored[i], curve.dissipated[i],
        )  # fmt: skip
    return {"energies_at_sweep_ends": ends, "fit_input": "loading curve (branch 0)"}


def main(argv: list[str] | None = None) -> int:
    """Run ``samm cell`` with ``argv`` (in-process entry for tests)."""
    from pipelines.cli import main as cli_main

    return cli_main(["cell", *(argv or [])])
