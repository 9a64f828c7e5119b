"""Cell FEA: features and wall time against mesh size and element order.

Runs ``solve_cell`` on the default bistable cell (``CellGeometry.default()``) for a ladder
of hinge mesh sizes and element orders, forward to ``--eps-max`` and back, and writes one
JSON record per case::

    {case, order, h_hinge, h_max, n_elems, n_dofs, wall_s, t_mesh_s, t_assembly_s,
     t_contact_s, t_linear_s, newton_iters, n_points, n_switch, eps_fold, W_fold,
     eps_open, W_open, W_at, commit, python, numpy}

``eps_fold``/``W_fold``: the first branch switch of the forward sweep (the closed branch's
fold); ``eps_open``/``W_open``: the minimum of the backward (open) branch; ``W_at``: W of
the forward branch at fixed strains. Run::

    python benchmarks/bench_cell.py --out benchmarks/results/bench_cell.json [--quick]

Not part of the test suite (minutes per case on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from pathlib import Path

import numpy as np

from cellfea.geometry import CellGeometry, build_cell_mesh
from cellfea.material import Material
from cellfea.provenance import git_describe
from cellfea.solve import CellSolveError, SolverOptions, solve_cell

logger = logging.getLogger("bench_cell")

W_AT = (0.05, 0.1, 0.2)


def _features(curve) -> dict:
    out: dict = {}
    fwd = curve.branch == 0
    sw = np.nonzero(curve.branch_switch & fwd)[0]
    if sw.size:
        i = sw[0]
        out["eps_fold"], out["W_fold"] = float(curve.eps_vol[i - 1]), float(curve.W[i - 1])
    e0, W0 = curve.branch_curve(0)
    out["W_at"] = {str(e): float(np.interp(e, e0, W0)) for e in W_AT if e <= e0[-1]}
    if np.any(curve.branch == 1):
        e1, W1 = curve.branch_curve(1)
        m = e1 > 0.05
        if np.count_nonzero(m) >= 3:
            k = int(np.argmin(np.where(m, W1, np.inf)))
            if 0 < k < e1.size - 1:
                # parabola through the three points around the discrete minimum
                c = np.polyfit(e1[k - 1 : k + 2], W1[k - 1 : k + 2], 2)
                e_min = -c[1] / (2 * c[0]) if c[0] > 0 else e1[k]
                out["eps_open"], out["W_open"] = float(e_min), float(np.polyval(c, e_min))
    return out


def run_case(order: int, h_hinge: float, h_max: float, eps_max: float, material: Material):
    """Mesh and solve one case; return its JSON record."""
    t0 = time.perf_counter()
    mesh = build_cell_mesh(CellGeometry.default(), h_hinge=h_hinge, h_max=h_max)
    t_mesh = time.perf_counter() - t0
    rec = {
        "case": f"P{order}-hh{h_hinge}-hm{h_max}",
        "order": order,
        "h_hinge": h_hinge,
        "h_max": h_max,
        "material": material.to_dict(),
        "n_elems": int(mesh.t.shape[1]),
        "t_mesh_s": t_mesh,
        "commit": git_describe(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    try:
        curve = solve_cell(
            mesh, material, eps_max, options=SolverOptions(order=order), backward=True
        )
        rec["failure"] = None
    except CellSolveError as exc:
        curve = exc.curve
        rec["failure"] = str(exc)
    s = curve.provenance.settings
    rec.update(
        {
            "n_dofs": s["n_dofs"],
            "wall_s": s["wall_s"] + t_mesh,
            "t_assembly_s": s["timing"]["assembly_s"],
            "t_contact_s": s["timing"]["contact_s"],
            "t_linear_s": s["timing"]["linear_solve_s"],
            "newton_iters": int(np.sum(curve.newton_iters)),
            "n_points": curve.n,
            "n_switch": int(np.sum(curve.branch_switch)),
            **_features(curve),
        }
    )
    logger.info("%s", json.dumps(rec))
    return rec


def main(argv: list[str] | None = None) -> int:
    """Run the ladder and write the records."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_cell.json"))
    ap.add_argument("--quick", action="store_true", help="two coarse P1/P2 cases only")
    ap.add_argument("--eps-max", type=float, default=0.35)
    ap.add_argument("--material", choices=["latex", "acetal"], default="latex")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    material = Material.preset(args.material)
    if args.quick:
        cases = [(1, 1.0, 0.2), (2, 1.0, 0.2)]
    else:
        cases = [(o, hh, 0.1) for o in (1, 2) for hh in (1.0, 0.7, 0.5, 0.35)]
    records = [run_case(o, hh, hm, args.eps_max, material) for o, hh, hm in cases]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(records, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
