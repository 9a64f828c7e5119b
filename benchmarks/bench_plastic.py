"""Elastoplastic (J2) acetal default cell: cost against the elastic acetal and mesh convergence.

For each mesh ``order:h_hinge:h_max`` the default cell is solved in J2 acetal (preset
``acetal``) along the physical load path: forward from the virgin closed state to
``--eps-max``, back (unloading, from the state reached with its history) to
``--eps-min-backward``, and, with ``--reload``, forward again. On the first mesh the elastic
acetal (``acetal-elastic``) runs the same path in the same process, for the cost ratio.
Writes ``benchmarks/results/plastic.json`` (features per mesh, timings) and saves the
curves next to it (``plastic_<mesh>_<material>.npz/.json``).

Other cells: ``--b`` and ``--c`` (over L) change the ligaments, ``--grading`` and
``--hinge-zone`` the mesh around them (thin ligaments, ``benchmarks/cell.md``), and
``--materials`` takes preset names or material JSON files. ``--verbose`` logs every step;
the progress log carries eps, the work, tr P, the stored and dissipated parts and the
largest plastic strain of every converged point, so a run stopped by hand still reports.

Features of an elastoplastic curve (``plastic_features``): loading work ``W`` and its
dissipated part at a few strains, the loading sweep's branch switches (a snap), and on the
unloading branch the rest strain where ``tr P = 0`` (the unloaded equilibrium), with the
tangent's negative pivots there (0: stable). Run from the repository root:
``PYTHONPATH=$PWD python benchmarks/bench_plastic.py``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

_EPS_REPORT = (0.1, 0.2, 0.25, 0.3, 0.34)


def _extrema(curve: Any, idx: np.ndarray) -> list[dict[str, Any]]:
    """Stationary points of ``W`` along a sweep: sign changes of ``tr P = dW/deps``.

    A change from ``+`` to ``-`` in increasing ``eps`` (whichever way the sweep runs) is a
    barrier (a maximum of ``W(eps)``), from ``-`` to ``+`` a well; a branch switch between
    the two samples (a snap) is marked, its ``W`` jumps there. ``W`` and the dissipated
    part are interpolated linearly in ``tr P``.
    """
    trP = np.trace(curve.P[idx], axis1=1, axis2=2)
    e = curve.eps_vol[idx]
    plastic = np.asarray(curve.dissipated).size > 0
    out = []
    sg = np.sign(trP)
    for k in np.nonzero((sg[1:] * sg[:-1]) < 0)[0]:  # a zero (the closed state) is no change
        t = trP[k] / (trP[k] - trP[k + 1])
        i, j = idx[k], idx[k + 1]
        below = trP[k] if e[k] < e[k + 1] else trP[k + 1]  # tr P on the smaller-eps side
        rec = {"kind": "barrier" if below > 0 else "well",
               "eps": float(e[k] + t * (e[k + 1] - e[k])),
               "W": float(curve.W[i] + t * (curve.W[j] - curve.W[i])),
               "snap": bool(np.asarray(curve.branch_switch)[j])}  # fmt: skip
        if plastic:
            D = curve.dissipated[i] + t * (curve.dissipated[j] - curve.dissipated[i])
            rec["dissipated_fraction"] = float(D / rec["W"]) if rec["W"] else float("nan")
        out.append(rec)
    return out


def plastic_features(curve: Any) -> dict[str, Any]:
    """Loading, snap and unloading features of an (elastoplastic or elastic) cell curve."""
    b = np.asarray(curve.branch)
    e0, W0 = curve.eps_vol[b == 0], curve.W[b == 0]
    out: dict[str, Any] = {"eps_reached": float(e0.max())}
    plastic = np.asarray(curve.dissipated).size > 0
    D0 = curve.dissipated[b == 0] if plastic else np.zeros_like(W0)
    for e in _EPS_REPORT:
        if e <= e0.max() + 1e-12:
            out[f"W_load_{e:g}"] = float(np.interp(e, e0, W0))
            out[f"D_load_{e:g}"] = float(np.interp(e, e0, D0))
    out["loading_extrema"] = _extrema(curve, np.nonzero(b == 0)[0])
    sw = np.asarray(curve.branch_switch)
    out["loading_switches"] = [float(v) for v in curve.eps_vol[(b == 0) & sw]]
    out["unloading_switches"] = [float(v) for v in curve.eps_vol[(b == 1) & sw]]
    if np.any(b == 1):
        idx = np.nonzero(b == 1)[0]
        trP = np.trace(curve.P[idx], axis1=1, axis2=2)
        e1 = curve.eps_vol[idx]
        # first sign change of tr P from the end state: tension (> 0) to compression
        ch = np.nonzero(np.sign(trP[1:]) != np.sign(trP[:-1]))[0]
        rest = []
        for k in ch:
            t = trP[k] / (trP[k] - trP[k + 1])
            rest.append({
                "eps": float(e1[k] + t * (e1[k + 1] - e1[k])),
                "W": float(curve.W[idx[k]] + t * (curve.W[idx[k + 1]] - curve.W[idx[k]])),
                "stable": bool(curve.neg_pivots[idx[k]] == 0 and curve.neg_pivots[idx[k + 1]] == 0),
                "sign": "tension->compression" if trP[k] > 0 else "compression->tension",
            })  # fmt: skip
        out["unloading_rest_states"] = rest
        out["unloading_extrema"] = _extrema(curve, idx)
        out["eps_unloading_end"] = float(e1[-1])
        if plastic:
            out["D_unloading_end"] = float(curve.dissipated[idx[-1]])
            out["stored_unloading_end"] = float(curve.stored[idx[-1]])
    if plastic and np.any(b == 2):
        i2 = np.nonzero(b == 2)[0]
        out["W_reload_end"] = float(curve.W[i2[-1]])
        out["D_reload_end"] = float(curve.dissipated[i2[-1]])
        out["eps_reload_end"] = float(curve.eps_vol[i2[-1]])
        # the trained (second) loading: its barrier and well, if any; W and D from the
        # virgin state (the unloaded cell's work is the constant the reloading starts from)
        out["reloading_extrema"] = _extrema(curve, i2)
        out["reloading_switches"] = [float(v) for v in curve.eps_vol[(b == 2) & sw]]
    return out


class _Progress:
    """Logs each converged point and keeps the largest equivalent plastic strain on the path."""

    def __init__(self, mesh: Any) -> None:
        self.mesh = mesh
        self.alpha_max, self.elem, self.eps_at = 0.0, -1, float("nan")

    def __call__(self, pt: Any) -> None:
        a = 0.0
        if pt.history is not None:
            am = np.asarray(pt.history.alpha).max(axis=1)
            k = int(np.argmax(am))
            a = float(am[k])
            if a > self.alpha_max:
                self.alpha_max, self.elem, self.eps_at = a, k, float(pt.eps)
        ev = pt.ev
        logger.info("point eps %.4f Pi %.6g alpha_max %.4g trP %.6g stored %s dissipated %s",
                    pt.eps, ev.Pi, a, np.trace(ev.dPi_dFbar), ev.stored, ev.dissipated)

    def record(self) -> dict[str, Any]:
        """Largest alpha on the path, where (hinge subdomain or piece) and at which eps."""
        where = "piece"
        for name, els in self.mesh.subdomains.items():
            if name.startswith("hinge") and name != "hinge" and self.elem in set(els):
                where = name
        return {"alpha_max": self.alpha_max, "eps": self.eps_at, "where": where,
                "element": self.elem}  # fmt: skip


def _run(mesh, name: str, args, stem: Path, order: int) -> dict[str, Any]:
    from cellfea.materials.material import material_from_spec
    from cellfea.solver.solve import CellSolveError, SolverOptions, solve_cell

    progress = _Progress(mesh)
    t0 = time.perf_counter()
    failure = None
    extra = {} if args.penalty is None else {"penalty": args.penalty}
    opts = SolverOptions(order=order, d_eps_max=args.d_eps_max, **extra)
    try:
        curve = solve_cell(
            mesh, material_from_spec(name), args.eps_max, options=opts,
            backward=not args.no_backward, eps_min_backward=args.eps_min_backward,
            stop_past_crossing=False, reload=args.reload and not args.no_backward,
            geometry=args.geometry.to_dict(), on_point=progress,
        )  # fmt: skip
    except CellSolveError as exc:
        curve, failure = exc.curve, str(exc)
    wall = time.perf_counter() - t0
    curve.save(stem.parent / f"{stem.name}_{Path(name).stem}")
    rec = {
        "material": Path(name).stem if name.endswith(".json") else name,
        "wall_s": wall,
        "n_points": curve.n,
        "newton_iters": int(np.sum(curve.newton_iters)),
        "cutbacks": int(np.sum(curve.cutbacks)),
        "timing": curve.provenance.settings.get("timing", {}),
        "failure": failure,
        "features": plastic_features(curve),
        "plastic_strain": progress.record(),
    }
    logger.info("%s %s: %.1f s, %d points", stem.name, name, wall, curve.n)
    return rec


def main() -> None:
    """Run the meshes and write the record."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/plastic.json"))
    ap.add_argument("--meshes", default="1:1.0:0.2,1:0.6:0.15", help="order:h_hinge:h_max,...")
    ap.add_argument("--eps-max", type=float, default=0.34)
    ap.add_argument("--eps-min-backward", type=float, default=0.0)
    ap.add_argument("--reload", action="store_true")
    ap.add_argument("--no-backward", action="store_true", help="the loading sweep only")
    ap.add_argument("--no-elastic", action="store_true", help="skip the elastic reference")
    ap.add_argument("--materials", default="acetal-elastic,acetal",
                    help="materials on the first mesh (the later meshes run the last one)")
    ap.add_argument("--b", type=float, default=None, help="hinge length / L (default design's)")
    ap.add_argument("--c", type=float, default=None, help="hinge thickness / L (default's)")
    ap.add_argument("--grading", type=float, default=0.15, help="size-field grading / L")
    ap.add_argument("--hinge-zone", type=float, default=None,
                    help="refined zone around each ligament's axis / c (default: the ball)")
    ap.add_argument("--d-eps-max", type=float, default=None, help="largest strain increment")
    ap.add_argument("--penalty", type=float, default=None,
                    help="contact penalty (default: SolverOptions.penalty's; 1 for the thin "
                         "c = 0.001 L cell)")
    ap.add_argument("--verbose", action="store_true", help="log the path's steps and cut-backs")
    ap.add_argument("--prefix", default="plastic", help="file-name prefix of the curves")
    args = ap.parse_args()  # fmt: skip
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    logging.getLogger("cellfea.solver.path").setLevel(
        logging.INFO if args.verbose else logging.WARNING
    )
    from dataclasses import replace

    from cellfea.geom.geometry import CellGeometry
    from cellfea.geom.meshing import build_cell_mesh

    geo = CellGeometry.default()
    L = geo.L
    geo = replace(geo, **{k: getattr(args, k) * L for k in ("b", "c") if getattr(args, k)})
    args.geometry = geo
    materials = args.materials.split(",")
    records = []
    for k, spec in enumerate(args.meshes.split(",")):
        order, hh, hm = spec.split(":")
        mesh = build_cell_mesh(geo, h_hinge=float(hh), h_max=float(hm), grading=args.grading,
                               hinge_zone=args.hinge_zone)  # fmt: skip
        stem = args.out.parent / f"{args.prefix}_P{order}_h{hh}_{hm}"
        rec = {"mesh": spec, "n_elems": int(mesh.t.shape[1]), "runs": []}
        names = materials[-1:] if (k > 0 or args.no_elastic) else materials
        for name in names:
            rec["runs"].append(_run(mesh, name, args, stem, int(order)))
        if len(rec["runs"]) == 2:
            rec["cost_ratio_plastic_over_elastic"] = (
                rec["runs"][1]["wall_s"] / rec["runs"][0]["wall_s"]
            )
        records.append(rec)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        head = vars(args) | {"out": str(args.out), "geometry": geo.to_dict()}
        args.out.write_text(json.dumps({"args": head, "meshes": records}, indent=1))


if __name__ == "__main__":
    main()
