"""The resolved sheet against the structure models: FEA cells tiled into a strip.

    python benchmarks/bench_sheet.py --out DIR [--smoke] [--n N] [--eps-mean E]
        [--cell-c C] [--front N M] [--no-static]

1. The cell on the per-cell mesh of the patch (coarse: ``h_hinge = 1.0 c``, ``h_max = 0.2
   L``) and on ``samm cell``'s default mesh: their features side by side are the patch
   mesh's error.
2. The resolved strip: ``n x 1`` cells, periodic along the row (period ``n A1``), free
   transverse edges, at a mean strain ``eps_mean`` between the wells, relaxed from a
   two-phase seed (:func:`cellfea.sheet.sheet_row.solve_patch`); again with ``2 n`` cells for the
   wall energy (:func:`cellfea.sheet.sheet_row.wall_energy`).
3. The same strip in the structure models with the cell's own chi (the shape-constrained
   degree-8 fit: closed curvature, barrier and open well exact), mu (open well) and L
   (:mod:`continuum.row`): the lattice of cells, Eq. 5 on finer triangles (refine 4, 8),
   the length model (ell = L, refine 4).
4. ``DIR/sheet.json``: ``cell`` (both meshes, the mesh error), ``resolved`` (per-cell
   strain, wall width, wall energy, plateaus, elements, wall time), one entry per model
   with the same fields and its error against the resolved strip; ``DIR/strip.pvd`` (the
   resolved strip's deformed state with per-cell eps_vol, for ParaView);
   ``DIR/strip.png`` (the strain profiles).

``--front N M``: also the moving front on a free ``N x M`` strip (``DIR/front.pvd``: the
deformed strip with per-cell eps_vol every ``--pvd-every`` steps; ``sheet.json``'s
``front``: speed, width, cells, elements, wall time of the resolved strip and of each
model on the same strip, with their errors). ``--cell-c C``: the cell with hinge ``c = C
L`` (the default cell's free strips close by themselves, see docs/resolved_sheet.md; ``C
= 0.007`` keeps the open state).

``--smoke``: the pipeline end to end in a few minutes: the cell on the patch mesh only, the
front on a free 6 x 2 strip for 0.01 s (``--t-end`` caps it), the models on the same
strip, no static strip. The default static strip (``n = 12`` and 24) and a front of a few
tenths of a second are benchmark runs (tens of minutes to hours on two cores), not tests.
"""

from __future__ import annotations

import argparse
import logging
import time
import warnings
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cellfea import CellGeometry, CellJob, MeshSpec, SolverOptions, run_cell
from cellfea.fe.options import CellSolveError
from cellfea.fe.problem import CellProblem
from cellfea.post.viscous import DEFAULT_ETA, cell_beta
from cellfea.sheet.sheet import tile_cell
from cellfea.sheet.sheet_front import closed_end_displacement, front_measures, run_front
from cellfea.sheet.sheet_row import solve_patch, two_phase_displacement, wall_energy, wall_profile
from continuum.model import CSTMesh
from continuum.output import VtuSeries
from continuum.row import row_mesh, run_front_model, solve_row_model
from core.jsonio import write_json
from fitting import fit_curve

logger = logging.getLogger("bench_sheet")

PATCH_MESH = MeshSpec(h_hinge=1.0, h_max=0.2, h_corner=None)
# the strip's solves stop at |r| <= 1e-5 mu sqrt(A_strip) (with the decrement test): the free
# outline's nearly floppy pieces hold the residual near 1e-6 for tens of iterations
FRONT_OPTIONS = SolverOptions(rtol=1e-5)
MODELS = (("lattice", 1, False), ("eq5", 4, False), ("eq5", 8, False), ("length", 4, True))


def cell_record(run) -> dict:
    """Features, mu and the open well of one cell run."""
    f = fit_curve(run.curve).features
    mu = run.handover.mu
    return {"elements": int(run.mesh.t.shape[1]), "wall_s": run.wall_s,
            "eps_b": f.eps_b, "W_b": f.W_b, "eps_s": mu.well.eps_s, "W_s": mu.well.W_s,
            "barrier": f.barrier, "mu_closed": mu.mu_closed, "mu_open": mu.mu_open}


def mesh_error(coarse: dict, fine: dict) -> dict:
    keys = ("eps_b", "W_b", "eps_s", "W_s", "barrier", "mu_closed", "mu_open")
    return {k: coarse[k] / fine[k] - 1.0 for k in keys}


def chi_of(run) -> tuple[np.ndarray, str]:
    """The cell's chi for the models: the degree-8 shape-constrained fit (else the primary)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = fit_curve(run.curve, extra_degrees=(8,))
    for c in f.candidates:
        if c.name == "exact_deg8" and c.result is not None:
            return np.asarray(c.result.well.coeffs, dtype=float), c.name
    return np.asarray(f.primary.well.coeffs, dtype=float), f.chosen


def resolved(run, n: int, eps_mean: float, width: float) -> tuple:
    mat, opt = run.job.material, SolverOptions()
    cp = CellProblem(run.mesh, mat, opt)
    well = run.handover.mu.well
    st = solve_patch(run.mesh, mat, opt, (n, 1), (True, False), eps_mean, cp, well.q,
                     well.eps_s, width=width)
    return st, cp


def model_states(coeffs, mu, L, n, eps_mean, eps_s, width) -> list[dict]:
    out = []
    for name, k, grad in MODELS:
        rows = []
        for nn in (n, 2 * n):
            rm = row_mesh(nn, 1, L, k, periodic=(True, False))
            u, _ = two_phase_displacement(rm.mesh.p, nn * 2 * L, eps_s, eps_mean, width * 2 * L,
                                          free_transverse=True,
                                          y_centre=0.25 * np.sqrt(3.0) * L)
            rows.append(solve_row_model(rm, name, coeffs, mu, eps_mean, u,
                                        length=L if grad else None, domain=(0.0, 0.35)))
        wdt, pl = wall_profile(rows[0].strain)
        out.append({"model": name, "refine": k, "length": L if grad else None,
                    "strain": rows[0].strain.tolist(), "width_cells": wdt,
                    "plateaus": list(pl), "W": rows[0].W,
                    "wall_energy": (2 * rows[0].Pi - rows[1].Pi) / (np.sqrt(3.0) * L),
                    "elements": rows[0].elements,
                    "wall_s": rows[0].wall_s + rows[1].wall_s})
        logger.info("%s (refine %d): walls %.3g cells, plateaus %.4g / %.4g", name, k, wdt, *pl)
    return out


def front_resolved(run, shape, t_end: float, dt: float, out: Path | None = None,
                   pvd_every: int = 5) -> dict:
    """The resolved strip's front (:func:`cellfea.sheet.sheet_front.run_front`) and its measures.

    With ``out``, ``out/front.pvd`` gets the start and every ``pvd_every``-th step (and the
    last); a bar shows the time reached.
    """
    mat, opt = run.job.material, SolverOptions()
    cp = CellProblem(run.mesh, mat, opt)
    well = run.handover.mu.well
    series = VtuSeries(out, "front") if out is not None else None
    bar = tqdm(total=t_end, desc=f"resolved front {shape[0]} x {shape[1]}", unit="s",
               bar_format="{l_bar}{bar}| {n:.4f}/{total:.4f} s [{elapsed}<{remaining}]")
    def on_step(rec) -> None:
        bar.update(rec.times[-1] - bar.n)
        bar.set_postfix(newton=rec.newton[-1], rejected=rec.rejected)
        k = len(rec.times) - 1
        if series is not None and (k == 1 or k % pvd_every == 0):
            write_patch_frame(series, rec.patch, rec.problem, rec.q, 0.0, rec.times[-1])

    try:
        rec = run_front(run.mesh, mat, FRONT_OPTIONS, shape, cp, well.q, well.eps_s, DEFAULT_ETA,
                        t_end, dt / 4, dt, on_step=on_step)
    finally:
        bar.close()
    k = len(rec.times) - 1
    if series is not None and k > 1 and k % pvd_every:
        write_patch_frame(series, rec.patch, rec.problem, rec.q, 0.0, rec.times[-1])
    a1 = float(np.linalg.norm(run.mesh.lattice[:, 0]))
    meas = front_measures(np.asarray(rec.times), np.asarray(rec.strains), well.eps_s, a1)
    return {"record": rec, **meas, "travel_cells": travel(meas["position_cells"]),
            "cells": shape[0] * shape[1], "elements": rec.elements,
            "dofs": rec.dofs, "wall_s": rec.wall_s, "complete": rec.complete,
            "message": rec.message, "times": rec.times,
            "strains": [e.tolist() for e in rec.strains]}


def travel(positions: list[float]) -> float:
    """How far the front moved [cells]: its last position found minus its first (or nan)."""
    pos = np.asarray(positions, dtype=float)
    ok = np.flatnonzero(np.isfinite(pos))
    if ok.size == 0:
        return float("nan")
    return float(pos[ok[-1]] - pos[ok[0]])


def front_models(coeffs, mu, beta, L, shape, eps_s, t_end, dt) -> list[dict]:
    """The same strip's front in each structure model (fixed dt, backward Euler)."""
    out = []
    n, m = shape
    for name, k, grad in MODELS:
        rm = row_mesh(n, m, L, k, periodic=(False, False))
        u, _ = closed_end_displacement(rm.mesh.p, rm.lattice, eps_s, 1.0, m)
        r = run_front_model(rm, name, coeffs, mu, beta, u, t_end, dt,
                            length=L if grad else None, domain=(0.0, 0.35))
        meas = front_measures(r["times"], r["strains"], eps_s, 2 * L)
        out.append({"model": name, "refine": k, "length": L if grad else None, **meas,
                    "travel_cells": travel(meas["position_cells"]),
                    "elements": rm.mesh.n_elems, "wall_s": r["wall_s"],
                    "strains": r["strains"].tolist(), "times": r["times"].tolist()})
        logger.info("front %s (refine %d): %.4g m/s, width %.3g cells", name, k,
                    meas["speed"], meas["width_cells"])
    return out


MU_FACTORS = (1.0, 0.5, 0.45, 0.4, 0.35, 0.3, 0.25)


def volume_free_mu(tangent) -> dict:
    """The cell's shear stiffnesses with its volumetric strain left free, at one state.

    From the relaxed tangent ``D`` (volumetric, two shears): ``G_a = D_aa - D_0a^2 / D_00``
    and Eq. 5's ``mu = (2/3) (G_1 + G_2) / 2`` from them (as ``mu`` from ``D_11, D_22``).
    """
    D = np.asarray(tangent.D, dtype=float)
    G = [float(D[a, a] - D[0, a] ** 2 / D[0, 0]) for a in (1, 2)]
    return {"G1": G[0], "G2": G[1], "mu": (2.0 / 3.0) * 0.5 * (G[0] + G[1])}


def mu_scan(coeffs, mu, mu_vf, beta, L, shape, eps_s, t_end, dt) -> list[dict]:
    """The lattice model's front on the same strip with mu scaled (and the volume-free mu)."""
    out = []
    n, m = shape
    rm = row_mesh(n, m, L, 1, periodic=(False, False))
    u, _ = closed_end_displacement(rm.mesh.p, rm.lattice, eps_s, 1.0, m)
    cases = [(f, f * mu, "mu_open x factor") for f in MU_FACTORS]
    cases.append((mu_vf / mu, mu_vf, "volume-free mu at the open well"))
    for f, mm, what in cases:
        r = run_front_model(rm, "lattice", coeffs, mm, beta, u, t_end, dt, domain=(0.0, 0.35))
        meas = front_measures(r["times"], r["strains"], eps_s, 2 * L)
        out.append({"mu": mm, "factor": f, "what": what, "speed": meas["speed"],
                    "travel_cells": travel(meas["position_cells"]),
                    "end_strain": r["strains"][-1].tolist()})
        logger.info("lattice front with mu = %.4g Pa (%.3g mu_open, %s): %.4g m/s, travel %.3g "
                    "cells", mm, f, what, meas["speed"], out[-1]["travel_cells"])
    return out


def write_patch_frame(series: VtuSeries, patch, prob, q, eps: float, t: float) -> None:
    """One frame of a patch: the deformed mesh and per-cell eps_vol."""
    x = prob.positions(q, eps)
    nv = patch.mesh.p.shape[1]
    u = (x[:, :nv] - patch.mesh.p).T.reshape(-1)
    cells = patch.cell_strain(x)
    series.write(t, CSTMesh.from_arrays(patch.mesh.p, patch.mesh.t), u,
                 {"eps_vol_cell": cells[patch.cell_of_element],
                  "cell": patch.cell_of_element.astype(float)})


def write_patch_pvd(out: Path, stem: str, patch, prob, q, eps: float, t: float) -> None:
    """A patch's state as ``out/stem.pvd`` (one frame)."""
    write_patch_frame(VtuSeries(out, stem), patch, prob, q, eps, t)


def write_pvd(out: Path, run, st, n: int) -> None:
    """The resolved static strip (``strip.pvd``)."""
    patch = tile_cell(run.mesh, n, 1, (True, False))
    prob = CellProblem(patch.mesh, run.job.material, SolverOptions())
    write_patch_pvd(out, "strip", patch, prob, st.q, st.eps_mean, 0.0)


def plot(out: Path, rec: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6), constrained_layout=True)
    e = rec["resolved"]["strain"]
    ax.plot(np.arange(len(e)) + 0.5, e, "ko-", lw=2, label="resolved sheet (FEA cells)")
    for m in rec["models"]:
        lab = f"{m['model']} (refine {m['refine']})"
        ax.plot(np.arange(len(m["strain"])) + 0.5, m["strain"], ".-", label=lab)
    ax.set_xlabel("cell along the strip")
    ax.set_ylabel("eps_vol of the cell")
    ax.legend(fontsize=7)
    fig.savefig(out / "strip.png", dpi=130)
    plt.close(fig)


def print_front(front: dict | None) -> None:
    """The front table: speed, width and travel of the resolved strip and of each model."""
    if not front:
        return
    rows = ([("resolved sheet", front["resolved"])] if front["resolved"] else []) + [
        (f"{m['model']} (refine {m['refine']})", m) for m in front["models"]]
    for name, r in rows:
        print(f"front {name:20s}: {r['speed']:.4g} m/s, width {r['width_cells']:.3g} cells, "
              f"travel {r['travel_cells']:.3g} cells")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--smoke", action="store_true",
                    help="6 x 2 front for 0.01 s, no static strip or fine cell: a few minutes")
    ap.add_argument("--n", type=int, default=None, help="cells along the strip (default 12)")
    ap.add_argument("--eps-mean", type=float, default=0.2, help="the strip's mean strain")
    ap.add_argument("--width", type=float, default=2.0, help="seed walls' width [cells]")
    ap.add_argument("--no-fine", action="store_true", help="skip the default-mesh cell")
    ap.add_argument("--no-static", action="store_true", help="skip the static strip")
    ap.add_argument("--models-only", action="store_true",
                    help="the cell and the structure models only (no resolved patch)")
    ap.add_argument("--front", type=int, nargs=2, default=None, metavar=("N", "M"),
                    help="also run the moving front on an N x M free strip (smoke: 6 x 2)")
    ap.add_argument("--t-end", type=float, default=0.12, help="front run's end [s]")
    ap.add_argument("--dt", type=float, default=2e-3, help="front run's largest step [s]")
    ap.add_argument("--pvd-every", type=int, default=5, help="front.pvd: a frame every k steps")
    ap.add_argument("--mu-scan", action="store_true",
                    help="with --front: the lattice model's front with mu scaled and with the "
                         "cell's volume-free mu (what coupling the resolved front needs)")
    ap.add_argument("--cell-c", type=float, default=None,
                    help="the cell's hinge c as a fraction of L (default: the default cell)")
    a = ap.parse_args()
    n = a.n or 12
    if a.smoke:
        a.no_fine, a.no_static, a.t_end = True, True, min(a.t_end, 0.01)
    if not (2 <= n <= 40):
        ap.error(f"--n must lie in [2, 40], got {n}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for name in (
        "cellfea.solver.path",
        "cellfea.solver.solve",
        "cellfea.solver.newton",
        "cellfea.geom.meshing",
        "cellfea.handover",
        "cellfea.post.homogenise",
        "cellfea.post.well",
        "cellfea.post.limits",
        "skfem",
    ):
        logging.getLogger(name).setLevel(logging.WARNING)
    geometry = CellGeometry.default()
    if a.cell_c is not None:
        if not (0.003 <= a.cell_c <= 0.03):
            ap.error(f"--cell-c must lie in [0.003, 0.03] (a fraction of L), got {a.cell_c}")
        geometry = CellGeometry.from_dict({**geometry.to_dict(), "c": a.cell_c * geometry.L})
    if a.pvd_every < 1:
        ap.error(f"--pvd-every must be >= 1, got {a.pvd_every}")
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    coarse = run_cell(CellJob(geometry=geometry, mesh=PATCH_MESH))
    cell = {"patch_mesh": cell_record(coarse), "mesh": PATCH_MESH.__dict__,
            "geometry": geometry.to_dict()}
    if not a.no_fine:
        fine = run_cell(CellJob(geometry=geometry))
        cell["default_mesh"] = cell_record(fine)
        cell["mesh_error"] = mesh_error(cell["patch_mesh"], cell["default_mesh"])
    eps_s = coarse.handover.mu.well.eps_s
    if not (0 < a.eps_mean < eps_s):
        ap.error(f"--eps-mean must lie between the wells (0, {eps_s:.4f}), got {a.eps_mean}")
    coeffs, fit_name = chi_of(coarse)
    mu, L = coarse.handover.mu.mu_open, coarse.job.geometry.L
    logger.info("cell: eps_s %.4f, mu_open %.5g Pa, L %.4g m, chi %s", eps_s, mu, L, fit_name)
    cp = CellProblem(coarse.mesh, coarse.job.material, SolverOptions())
    beta = cell_beta(cp, coarse.curve, coarse.states, eps_s, DEFAULT_ETA)
    cell["beta"] = beta.to_dict()
    front = None
    front_shape = tuple(a.front) if a.front else ((6, 2) if a.smoke else None)
    if front_shape is not None and a.models_only:
        fm = front_models(coeffs, mu, beta.mean, L, front_shape, eps_s, a.t_end, a.dt)
        front = {"shape": list(front_shape), "eta": DEFAULT_ETA, "beta": beta.mean,
                 "dt": a.dt, "t_end": a.t_end, "resolved": None, "models": fm}
    elif front_shape is not None:
        fr = front_resolved(coarse, front_shape, a.t_end, a.dt, a.out, a.pvd_every)
        fr.pop("record")
        fm = front_models(coeffs, mu, beta.mean, L, front_shape, eps_s, a.t_end, a.dt)
        for m in fm:
            # nan where the resolved front has no speed (compare the travels then)
            m["speed_error"] = m["speed"] / fr["speed"] - 1.0
            m["width_error"] = m["width_cells"] / fr["width_cells"] - 1.0
        front = {"shape": list(front_shape), "eta": DEFAULT_ETA, "beta": beta.mean,
                 "dt": a.dt, "t_end": a.t_end, "resolved": fr, "models": fm}
    if front is not None and a.mu_scan:
        vf = volume_free_mu(coarse.handover.mu.open.tangent)
        front["volume_free_mu_open"] = vf
        front["mu_scan"] = mu_scan(coeffs, mu, vf["mu"], beta.mean, L, front_shape, eps_s,
                                   a.t_end, a.dt)
        for r in front["mu_scan"]:
            print(f"lattice, mu = {r['mu']:.4g} Pa ({r['factor']:.3g} mu_open, {r['what']}): "
                  f"{r['speed']:.4g} m/s, travel {r['travel_cells']:.3g} cells")
    print_front(front)
    if a.no_static:
        write_json(a.out / "sheet.json", {"cell": cell, "front": front,
                                          "wall_s": time.perf_counter() - t0})
        print(f"wrote {a.out / 'sheet.json'}" + (f", {a.out / 'front.pvd'}" if front and
                                                 front["resolved"] else ""))
        return
    models = model_states(coeffs, mu, L, n, a.eps_mean, eps_s, a.width)
    if a.models_only:
        rec = {"setup": {"strip": f"{n} x 1 cells, periodic along A1, free transverse edges",
                         "eps_mean": a.eps_mean, "chi": fit_name, "mu": mu, "L": L},
               "cell": cell, "resolved": None, "models": models, "front": front,
               "wall_s": time.perf_counter() - t0}
        write_json(a.out / "sheet.json", rec)
        for m in models:
            print(f"{m['model']:8s} refine {m['refine']}: walls {m['width_cells']:.3g} cells, "
                  f"wall energy {m['wall_energy']:.4g} J/m^2")
        print(f"wrote {a.out / 'sheet.json'}")
        return
    try:
        short, _ = resolved(coarse, n, a.eps_mean, a.width)
        long, _ = resolved(coarse, 2 * n, a.eps_mean, a.width)
    except CellSolveError as exc:  # kept: the models' numbers and why the reference failed
        logger.warning("resolved strip: %s", exc)
        write_json(a.out / "sheet.json", {
            "setup": {"strip": f"{n} x 1 cells, periodic along A1, free transverse edges",
                      "eps_mean": a.eps_mean, "chi": fit_name, "mu": mu, "L": L},
            "cell": cell, "resolved": {"failure": str(exc)}, "models": models,
            "front": front, "wall_s": time.perf_counter() - t0})
        print(f"resolved strip failed: {exc}; wrote {a.out / 'sheet.json'}")
        return
    a2 = float(coarse.mesh.lattice[1, 1])  # a wall's length: the strip's height (one row)
    res = {"n": n, "m": 1, "eps_mean": a.eps_mean, "strain": short.strain.tolist(),
           "width_cells": short.width, "plateaus": list(short.plateaus), "W": short.W,
           "wall_energy": wall_energy(short, long, a2), "elements": short.elements,
           "dofs": short.dofs, "wall_s": short.wall_s + long.wall_s,
           "residual": max(short.residual, long.residual)}
    for m in models:
        m["width_error"] = m["width_cells"] / res["width_cells"] - 1.0
        m["wall_energy_error"] = m["wall_energy"] / res["wall_energy"] - 1.0
        m["closed_plateau_error"] = m["plateaus"][0] - res["plateaus"][0]
    rec = {"setup": {"strip": f"{n} x 1 cells, periodic along A1, free transverse edges",
                     "eps_mean": a.eps_mean, "chi": fit_name, "mu": mu, "L": L},
           "cell": cell, "resolved": res, "models": models,
           "front": front, "wall_s": time.perf_counter() - t0}
    write_json(a.out / "sheet.json", rec)
    write_pvd(a.out, coarse, short, n)
    plot(a.out, rec)
    print(f"resolved: walls {res['width_cells']:.3g} cells, wall energy "
          f"{res['wall_energy']:.4g} J/m^2, plateaus {res['plateaus'][0]:.4f} / "
          f"{res['plateaus'][1]:.4f}")
    for m in models:
        print(f"{m['model']:8s} refine {m['refine']}: walls {m['width_cells']:.3g} cells "
              f"({100 * m['width_error']:+.0f} %), wall energy {m['wall_energy']:.4g} "
              f"({100 * m['wall_energy_error']:+.0f} %), closed plateau "
              f"{m['plateaus'][0]:.4f}")
    print(f"wrote {a.out / 'sheet.json'}, {a.out / 'strip.pvd'}, {a.out / 'strip.png'}")


if __name__ == "__main__":
    main()
