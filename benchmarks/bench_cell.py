"""Cell FEA: features and wall time against mesh size and element order.

Runs ``solve_cell`` on the default bistable cell (``CellGeometry.default()``) for a ladder
of hinge mesh sizes and element orders, forward to ``--eps-max`` and back, and writes one
JSON record per case::

    {case, order, h_hinge, h_max, n_elems, n_dofs, wall_s, t_mesh_s, t_assembly_s,
     t_contact_s, t_linear_s, newton_iters, n_points, n_switch, eps_fold, W_fold,
     eps_open, W_open, eps_snap_back, eps_backward_end, W_at, commit, python, numpy}

``eps_fold``/``W_fold``: the first branch switch of the forward sweep (the closed branch's
fold); ``eps_open``/``W_open``: the minimum of the open branch (the backward sweep before
it snaps back at ``eps_snap_back``); ``W_at``: W of the forward branch at fixed strains.
Each case's curve is saved next to the JSON. Run::

    python benchmarks/bench_cell.py --out benchmarks/results/bench_cell.json [--quick]
    python benchmarks/bench_cell.py --analyse benchmarks/results/bench_cell.json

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
from numpy.typing import NDArray
from scipy.optimize import brentq

from cellfea.geom.geometry import CellGeometry
from cellfea.geom.meshing import build_cell_mesh
from cellfea.materials.material import Material
from cellfea.solver.solve import CellSolveError, SolverOptions, solve_cell
from core.provenance import git_describe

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
        # the open branch: the backward sweep up to its own snap back (if any)
        b1 = np.nonzero(curve.branch == 1)[0]
        back = np.nonzero(curve.branch_switch[b1])[0]
        if back.size:
            out["eps_snap_back"] = float(curve.eps_vol[b1[back[0]] - 1])
            b1 = b1[: back[0]]
        out["eps_backward_end"] = float(curve.eps_vol[curve.branch == 1][-1])
        order = np.argsort(curve.eps_vol[b1])
        e1, W1 = curve.eps_vol[b1][order], curve.W[b1][order]
        m = e1 > 0.05
        if np.count_nonzero(m) >= 3:
            k = int(np.argmin(np.where(m, W1, np.inf)))
            if 0 < k < e1.size - 1:
                # parabola through the three points around the discrete minimum
                c = np.polyfit(e1[k - 1 : k + 2], W1[k - 1 : k + 2], 2)
                e_min = -c[1] / (2 * c[0]) if c[0] > 0 else e1[k]
                out["eps_open"], out["W_open"] = float(e_min), float(np.polyval(c, e_min))
    # the lower envelope's features (what the fitter sees): barrier at the branch crossing
    try:
        from fitting.features import curve_features

        f = curve_features(curve)
        if f.bistable:
            out.update(
                eps_b=float(f.eps_b),
                W_b=float(f.W_b),
                eps_s=float(f.eps_s),
                W_s=float(f.W_s),
                barrier=float(f.barrier),
            )
        out["envelope_bistable"] = bool(f.bistable)
    except Exception as exc:  # a record, not a crash
        out["features_error"] = repr(exc)
    return out


def run_case(
    order: int,
    h_hinge: float,
    h_max: float,
    h_corner: float | None,
    eps_max: float,
    material: Material,
    curve_dir: Path | None = None,
    eps_min_backward: float = 0.0,
    series: str = "ladder",
):
    """Mesh and solve one case; return its JSON record."""
    t0 = time.perf_counter()
    mesh = build_cell_mesh(CellGeometry.default(), h_hinge=h_hinge, h_max=h_max, h_corner=h_corner)
    t_mesh = time.perf_counter() - t0
    rec = {
        "case": f"P{order}-hh{h_hinge}-hm{h_max}" + (f"-hc{h_corner}" if h_corner else ""),
        "series": series,
        "order": order,
        "h_hinge": h_hinge,
        "h_max": h_max,
        "h_corner": h_corner,
        "material": material.to_dict(),
        "geometry": CellGeometry.default().to_dict(),
        "eps_min_backward": eps_min_backward,
        "n_elems": int(mesh.t.shape[1]),
        "t_mesh_s": t_mesh,
        "commit": git_describe(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    try:
        curve = solve_cell(
            mesh,
            material,
            eps_max,
            options=SolverOptions(order=order),
            backward=True,
            eps_min_backward=eps_min_backward,
        )
        rec["failure"] = None
    except CellSolveError as exc:
        curve = exc.curve
        rec["failure"] = str(exc)
    if curve_dir is not None:
        curve.save(curve_dir / rec["case"].replace(".", "p"))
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


FEATURES = ("eps_b", "W_b", "eps_s", "W_s", "barrier", "eps_fold", "W_fold")
#: the features the 1 % rule applies to (eps_b, eps_s, W(eps_b), W(eps_s))
RULE = ("eps_b", "W_b", "eps_s", "W_s")


def _richardson(h: NDArray, f: NDArray) -> tuple[float, float]:
    """Limit and order of ``f = f_inf + C h^p`` through the three finest points.

    Returns ``(f_inf, p)``. ``f_inf`` is the finest value when the differences do not
    shrink monotonically (``p`` NaN) or shrink slower than ``p = 0.5`` (not asymptotic).
    """
    i = np.argsort(h)[:3]
    (h1, h2, h3), (f1, f2, f3) = h[i], f[i]
    d12, d23 = f1 - f2, f2 - f3
    if d12 == 0.0 or d23 == 0.0 or np.sign(d12) != np.sign(d23) or abs(d12) >= abs(d23):
        return float(f1), float("nan")

    def g(p: float) -> float:
        return (h1**p - h2**p) / (h2**p - h3**p) - d12 / d23

    try:
        p = brentq(g, 0.05, 12.0)
    except ValueError:
        return float(f1), float("nan")
    if p < 0.5:  # the last two differences barely shrink: extrapolation runs off
        return float(f1), float(p)
    C = d12 / (h1**p - h2**p)
    return float(f1 - C * h1**p), float(p)


#: energy singularity exponent 2 lambda of a 270-degree re-entrant corner in plane
#: elasticity (lambda = 0.5445, Williams 1952): with the corners refined in proportion to
#: the rest of the mesh, the energy error of any element order ends up ~ h^1.09
P_CORNER = 1.09


def _singular_fit(h: NDArray, f: NDArray) -> tuple[float, float]:
    """Limit of ``f = f_inf + C1 h^1.09 + C2 h^2`` by least squares over all levels.

    The corner singularity's term and the smooth (P2) term together; Richardson with one
    free order through three levels fitted orders from 1.0 to 2.6 depending on which
    three, because the levels are pre-asymptotic for the corner term. Returns
    ``(f_inf, largest residual)``; NaN with fewer than four levels.
    """
    if h.size < 4:
        return float("nan"), float("nan")
    A = np.c_[np.ones_like(h), h**P_CORNER, h**2]
    c, *_ = np.linalg.lstsq(A, f, rcond=None)
    return float(c[0]), float(np.max(np.abs(f - A @ c)))


def analyse(records: list[dict], png: Path | None = None) -> str:
    """Convergence orders, Richardson references, errors and the time split (markdown)."""
    lines = []
    ref: dict[str, float] = {}
    lines.append(
        "| feature | order | h_hinge levels | Richardson (three finest): limit, order p | "
        f"reference: fit f_inf + C1 h^{P_CORNER} + C2 h^2, largest residual | "
        "two finest differ % |"
    )
    lines.append("|---|---|---|---|---|---|")
    ladder = [r for r in records if r.get("series", "ladder") == "ladder"]
    for k in FEATURES:
        for o in (2, 1):
            rs = [r for r in ladder if r["order"] == o and k in r]
            if len(rs) < 3:
                continue
            h = np.array([r["h_hinge"] for r in rs])
            f = np.array([r[k] for r in rs])
            f_r, p = _richardson(h, f)
            f_inf, res = _singular_fit(h, f)
            if not np.isfinite(f_inf):
                f_inf = f_r
            if o == 2 or k not in ref:
                ref[k] = f_inf  # P2's extrapolation is the reference when it exists
            lev = ", ".join(f"{x:g}" for x in sorted(h, reverse=True))
            d_fine = 100.0 * abs(f[np.argsort(h)[0]] - f[np.argsort(h)[1]]) / abs(f_inf)
            lines.append(
                f"| {k} | P{o} | {lev} | {f_r:.5g}, {p:.2f} | {f_inf:.5g}, {res:.2g} | "
                f"{d_fine:.2f} |"
            )
    lines.append("")
    lines.append(
        "| case | series | n_dofs | wall [s] | mesh | assembly | contact | linear | other | "
        + " | ".join(f"{k} (err %)" for k in FEATURES)
        + " | max err % (eps_b, W_b, eps_s, W_s) |"
    )
    lines.append("|---" * (10 + len(FEATURES)) + "|")
    pts = []
    for r in records:
        t_other = r["wall_s"] - r["t_mesh_s"] - r["t_assembly_s"] - r["t_contact_s"]
        t_other -= r["t_linear_s"]
        cells, errs = [], []
        for k in FEATURES:
            if k in r and k in ref:
                e = 100.0 * abs(r[k] - ref[k]) / abs(ref[k])
                if k in RULE:
                    errs.append(e)
                cells.append(f"{r[k]:.5g} ({e:.2f})")
            else:
                cells.append("-")
        emax = max(errs) if len(errs) == len(RULE) else float("nan")
        pts.append((r["order"], r["wall_s"], emax, r["case"], r.get("series", "ladder")))
        lines.append(
            f"| {r['case']} | {r.get('series', 'ladder')} | {r['n_dofs']} | {r['wall_s']:.1f} | "
            f"{r['t_mesh_s']:.1f} | "
            f"{r['t_assembly_s']:.1f} | {r['t_contact_s']:.1f} | {r['t_linear_s']:.1f} | "
            f"{t_other:.1f} | " + " | ".join(cells) + f" | {emax:.2f} |"
        )
    # the median wall time of each case over its runs (repeats, ladder and candidates)
    walls: dict[str, list[float]] = {}
    worst: dict[str, float] = {}
    for _, wall, emax, case, _ in pts:
        walls.setdefault(case, []).append(wall)
        worst[case] = max(worst.get(case, 0.0), emax)
    good = [(float(np.median(w)), c) for c, w in walls.items() if worst[c] < 1.0]
    lines.append("")
    if good:
        t_best, best = min(good)
        lines.append(
            f"Fastest case under 1 % on eps_b, W_b, eps_s, W_s: {best} (median "
            f"{t_best:.1f} s over {len(walls[best])} run(s))."
        )
    else:
        lines.append("No case reaches 1 % on eps_b, W_b, eps_s, W_s.")
    if png is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.ticker import NullFormatter, ScalarFormatter

        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        for o in (1, 2):
            q = sorted((w, e) for oo, w, e, _, sr in pts if oo == o and sr == "ladder" and e > 0)
            if q:
                ax.loglog(*zip(*q, strict=True), "o-", label=f"P{o} ladder (loaded)")
            q = [(w, e, c) for oo, w, e, c, sr in pts if oo == o and sr != "ladder" and e > 0]
            if q:
                ax.loglog(
                    [x[0] for x in q],
                    [x[1] for x in q],
                    "s",
                    mfc="none",
                    label=f"P{o} candidates (alone)",
                )
        if good:
            ax.annotate(
                best.replace(f"P{2}-", ""),
                (t_best, worst[best]),
                xytext=(8, 12),
                textcoords="offset points",
                fontsize=7,
                arrowprops={"arrowstyle": "->", "lw": 0.6},
            )
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(ScalarFormatter())
            axis.set_minor_formatter(NullFormatter())
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel("wall time per curve [s] (2 cores)")
        ax.set_ylabel("largest error of eps_b, W_b, eps_s, W_s [%]")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        fig.tight_layout()
        fig.savefig(png, dpi=120)
        plt.close(fig)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the ladder and write the records."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_cell.json"))
    ap.add_argument("--quick", action="store_true", help="two coarse P1/P2 cases only")
    ap.add_argument("--eps-max", type=float, default=0.35)
    ap.add_argument("--material", choices=["latex", "acetal-elastic", "acetal"], default="latex")
    ap.add_argument(
        "--eps-min-backward",
        type=float,
        default=0.15,
        help="end of the backward sweep (the features need the open branch near its well)",
    )
    ap.add_argument(
        "--levels",
        type=str,
        default=None,
        help="mesh levels 'hh:hm[:hc],...' (h_hinge / c, h_max / L, h_corner / c; "
        "default: the built-in ladder)",
    )
    ap.add_argument("--orders", type=str, default="1,2", help="element orders, e.g. '2'")
    ap.add_argument(
        "--analyse",
        type=Path,
        nargs="+",
        default=None,
        help="analyse these JSONs (no runs; the references come from the 'ladder' series); "
        "print markdown, write the PNG next to the first",
    )
    ap.add_argument(
        "--refeature",
        action="store_true",
        help="with --analyse: recompute each record's features from its saved curve (and "
        "rewrite the JSON)",
    )
    ap.add_argument(
        "--series",
        default="ladder",
        help="label of these runs: 'ladder' (refined together, the reference) or e.g. "
        "'candidate' (other meshes, timed against it)",
    )
    ap.add_argument(
        "--repeat", type=int, default=1, help="run the case list this many times, interleaved"
    )
    args = ap.parse_args(argv)
    if args.analyse is not None:
        recs = []
        for path in args.analyse:
            file_recs = json.loads(path.read_text())
            if args.refeature:
                # the features again from the saved curves, with the current fitting code
                from cellfea.curve import EnergyCurve

                for r in file_recs:
                    stem = path.parent / r["case"].replace(".", "p")
                    if stem.with_suffix(".npz").exists():
                        r.update(_features(EnergyCurve.load(stem)))
                path.write_text(json.dumps(file_recs, indent=2))
            recs.extend(file_recs)
        print(analyse(recs, args.analyse[0].with_suffix(".png")))
        return 0
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    material = Material.preset(args.material)
    if args.quick:
        cases = [(1, 1.0, 0.2, None), (2, 1.0, 0.2, None)]
    else:
        # h_hinge and h_max refined together (ratio sqrt(2) per level), coarse first, so
        # that a run cut short still has the lower levels of both orders
        # h_hinge, h_max refined together by about sqrt(2) per level, the ligament
        # corners (singular strain) at h_corner = h_hinge / 5
        levels = [(1.0, 0.12, 0.2), (0.7, 0.1, 0.14), (0.5, 0.08, 0.1), (0.35, 0.06, 0.07)]
        if args.levels:
            levels = []
            for lv in args.levels.split(","):
                v = [float(x) for x in lv.split(":")]
                levels.append((v[0], v[1], v[2] if len(v) > 2 else None))
        orders = [int(o) for o in args.orders.split(",")]
        cases = [(o, hh, hm, hc) for hh, hm, hc in levels for o in orders]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    records = []
    for rep in range(args.repeat):
        for o, hh, hm, hc in cases:
            rec = run_case(
                o,
                hh,
                hm,
                hc,
                args.eps_max,
                material,
                args.out.parent,
                args.eps_min_backward,
                args.series,
            )
            rec["repeat"] = rep
            records.append(rec)
            args.out.write_text(json.dumps(records, indent=2))  # as it goes
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
