"""Cell FEA hand-over checks: features before/after ligament contact, mu, limits.

For the default cell (latex, P2) on one mesh, solves the path forward to 0.35 and back
(``solve_cell(..., on_point=PathStates())``) with and without the ligament-side contact
pairs, and writes one JSON record per case::

    {case, ligament_contact, h_hinge, h_corner, n_elems, wall_s, eps_b, W_b, eps_s, W_s,
     open_well_exact, max_penetration_over_kerf, mu (closed/open, G1, G2, anisotropy),
     limit (latex and acetal margins, where), lowest_well, stress_check (max |tr P / dW/deps - 1|)}

``eps_s``, ``W_s`` and the open-state mu are those of the open well found exactly
(:func:`cellfea.post.well.find_open_well`; ``open_well_exact`` false: the features' values,
when the backward sweep has no well to find).

Run (minutes per case on 2 shared cores; the coarse mesh by default)::

    python benchmarks/bench_cell_mu.py --out benchmarks/results/bench_cell_mu.json
    python benchmarks/bench_cell_mu.py --h-hinge 0.6 --h-corner 0.06 ...   # samm cell's mesh

Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from cellfea.fe.problem import CellProblem
from cellfea.geom.geometry import CellGeometry
from cellfea.geom.meshing import build_cell_mesh
from cellfea.materials.material import Material
from cellfea.post.branches import lowest_open_well
from cellfea.post.homogenise import cell_mu, energy_slope_fd
from cellfea.post.limits import elastic_limit_check
from cellfea.solver.solve import SolverOptions, solve_cell
from cellfea.solver.states import PathStates
from fitting.features import curve_features

logger = logging.getLogger("bench_cell_mu")


def _stress_check(prob: CellProblem, curve, states: PathStates, every: int = 6) -> float:
    """Largest ``|tr P / (dW/deps) - 1|`` over every ``every``-th point (Richardson FD)."""
    worst = 0.0
    h = 1e-4
    for i in range(1, curve.n, every):
        if curve.branch_switch[i]:
            continue
        fd = energy_slope_fd(prob, states.q[i], states.eps[i], h)
        worst = max(worst, abs(np.trace(curve.P[i]) / fd - 1))
    return worst


def run_case(g: CellGeometry, h_hinge: float, h_corner: float, lig: bool, stress: bool) -> dict:
    """One solve and its checks."""
    mesh = build_cell_mesh(g, h_hinge=h_hinge, h_max=0.1, h_corner=h_corner, ligament_contact=lig)
    mat = Material.latex()
    states = PathStates()
    t0 = time.perf_counter()
    curve = solve_cell(
        mesh, mat, 0.35, options=SolverOptions(), backward=True, eps_min_backward=0.15,
        on_point=states,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    f = curve_features(curve)
    prob = CellProblem(mesh, mat, SolverOptions())
    mu = cell_mu(prob, curve, states)  # at the open well found exactly (cellfea.post.well)
    lim = elastic_limit_check(prob, states, curve.branch)
    lim_ac = elastic_limit_check(CellProblem(mesh, Material.acetal(), SolverOptions()), states)
    well = mu.well
    eps_s, W_s = (well.eps_s, well.W_s) if well is not None else (f.eps_s, f.W_s)
    i_s = states.nearest(eps_s, np.asarray(curve.branch) == 1)
    rec = {
        "case": f"h{h_hinge}_c{h_corner}_{'lig' if lig else 'slits'}",
        "ligament_contact": lig,
        "h_hinge": h_hinge,
        "h_corner": h_corner,
        "n_elems": int(mesh.t.shape[1]),
        "wall_s": wall,
        "eps_b": f.eps_b, "W_b": f.W_b, "eps_s": eps_s, "W_s": W_s,
        "open_well_exact": well is not None,
        "max_penetration_over_kerf": float(np.max(curve.penetration) / g.kerf),
        "mu": mu.to_dict(),
        "limit_latex": {**lim.to_dict(), "at_open_well": float(lim.per_point[i_s])},
        "limit_acetal_kinematics": {**lim_ac.to_dict(), "at_open_well": lim_ac.per_point[i_s]},
        "lowest_well": lowest_open_well(prob, curve, states, g).to_dict(),
    }
    for k in ("limit_latex", "limit_acetal_kinematics"):
        rec[k].pop("per_point")
    if stress:
        rec["stress_check"] = _stress_check(prob, curve, states)
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_cell_mu.json"))
    ap.add_argument("--h-hinge", type=float, default=1.0)
    ap.add_argument("--h-corner", type=float, default=0.1)
    ap.add_argument("--no-before", action="store_true", help="skip the slit-only case")
    ap.add_argument("--stress", action="store_true", help="also the stress check (slow)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    g = CellGeometry.default()
    cases = [True] if args.no_before else [False, True]
    out = [run_case(g, args.h_hinge, args.h_corner, lig, args.stress) for lig in cases]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2, default=float))
    for r in out:
        logger.warning(
            "%s: eps_b %.5f W_b %.5g eps_s %.5f W_s %.5g pen/kerf %.4f mu %.5g / %.5g",
            r["case"], r["eps_b"], r["W_b"], r["eps_s"], r["W_s"],
            r["max_penetration_over_kerf"], r["mu"]["mu_closed"], r["mu"]["mu_open"],
        )  # fmt: skip


if __name__ == "__main__":
    main()
