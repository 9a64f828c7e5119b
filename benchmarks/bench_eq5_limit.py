"""Eq. 5's continuum limit on the Fig. 3A strip, and the lattice of cells against it.

The strip of Fig. 3A shortened to ``--length`` (1.2 m by default; h = 0.3 m, the paper's
quartic, mu = 1 MPa, beta = 200 Pa s, impact x <= 0.3 m, ``[model] length = 0``: Eq. 5 as
published). Parts:

``adaptive``
    gmsh front-following meshes (``adapt_mesh``) at the front sizes ``--fronts``, dt under
    error control (``--accuracy``); one more run at half the accuracy at ``--time-check``
    (the time part of the speed error).
``crossed``
    Uniform crossed meshes at ``--crossed`` (the second mesh family), same error control.
``lattice``
    The lattice of cells (``kind = "lattice"``) at cell sizes ``--cells`` on the same
    strip, error-controlled dt (``--lattice-accuracy``): the discreteness effect against
    L / h.

Each run records its CPU seconds (this process, one thread), steps, largest element
count, speed, width and the front's velocity profile; the fit ``v = v0 + a h^p`` and the
pure power ``v = a h^p`` of the adaptive family are added at the end. Eq. 5 has no length:
at fixed chi/mu its speed is ``(h_strip mu / beta) f(h_front / h_strip)``, so one strip
width measures the whole ``h_front / h_strip`` dependence (``docs/eq5_limit.md``). Usage::

    OMP_NUM_THREADS=1 python benchmarks/bench_eq5_limit.py --out benchmarks/results/eq5_limit.json
    OMP_NUM_THREADS=1 python benchmarks/bench_eq5_limit.py --smoke --out /tmp/eq5_smoke.json

``--smoke`` runs one coarse adaptive, one crossed and one lattice run of a 0.6 m strip
(under a minute; too short for a steady front: it checks the script, not the numbers).
The full set takes about 40 CPU minutes (the finest adaptive run 15, the finest lattice
12); ``--part`` and the size lists run a subset. Never part of the tests.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import curve_fit

from continuum.scene import scene_from_dict
from continuum.simulate import simulate
from core.provenance import git_describe

logger = logging.getLogger("bench_eq5_limit")

PAPER = [585000.0, -3677630.0, 6041910.0]  # chi = c2 e^2 + c3 e^3 + c4 e^4 [Pa]
WIDTH = 0.3  # h_strip [m]
H_FAR = 0.025  # [m] mesh size away from the front (12 elements across)
CELL = 0.027  # L [m], the paper's cell


def strip(length: float, model: dict[str, Any], solver: dict[str, Any],
          geometry: dict[str, Any], width: float = WIDTH) -> dict[str, Any]:
    """The strip's scene table (Eq. 5 or the lattice, as ``model`` says).

    ``width`` other than :data:`WIDTH` scales the whole strip (length and impact region
    with it): the same strip in units of its width.
    """
    s = width / WIDTH
    return {"schema": 1, "name": "strip-eq5-limit",
            "geometry": {"kind": "rectangle", "length": length * s, "width": width,
                         **geometry},
            "designs": {"paper": {"quartic": PAPER}},
            "material": {"design": "paper", "mu": 1.0e6, "beta": 200.0},
            "impact": {"x_max": 0.3 * s}, "time": {"dt": 1.0e-3, "t_end": 2.0},
            "stop": {"front_reached": "end", "front_stalled": 100},
            "output": {"xt": False}, "model": model, "solver": solver}


def adaptive(length: float, h_front: float, accuracy: float, h_far: float = H_FAR
             ) -> dict[str, Any]:
    """Eq. 5 on a gmsh mesh that follows the front (``h_far`` away from it)."""
    return strip(length, {"length": 0.0},
                 {"accuracy": accuracy, "adapt_mesh": True, "front_size": h_front},
                 {"mesh_size": h_far, "mesher": "gmsh"})


def crossed(length: float, h: float, accuracy: float) -> dict[str, Any]:
    """Eq. 5 on a uniform crossed mesh."""
    return strip(length, {"length": 0.0}, {"accuracy": accuracy},
                 {"mesh_size": h, "mesher": "crossed"})


def lattice(length: float, cell: float, accuracy: float, width: float = WIDTH
            ) -> dict[str, Any]:
    """The lattice of cells of side ``cell``, R1 along the strip."""
    return strip(length, {"kind": "lattice", "cell_size": cell}, {"accuracy": accuracy}, {},
                 width)


def run(case: str, family: str, h: float, table: dict[str, Any]) -> dict[str, Any]:
    """One run's record (CPU seconds of this process)."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(scene_from_dict(table), progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ad = res.solver_stats.get("adapt", {})
    vp = np.asarray(res.velocity_profile)
    g = table["geometry"]
    rec = {"case": case, "family": family, "h": h, "length": g["length"],
           "width_strip": g["width"],
           "accuracy": table["solver"]["accuracy"], "status": res.status,
           "velocity": res.velocity, "width": res.width, "steps": res.steps,
           "newton_iters": res.newton_iterations, "n_dofs": res.info["n_dofs"],
           "n_elems_max": ad.get("n_elems_max", res.info["n_elems"]),
           "remeshes": ad.get("remeshes", 0), "cpu_s": cpu, "wall_s": wall,
           "velocity_profile": vp.tolist(),
           "profile_spread": _spread(vp),
           "velocity_error_estimate": res.velocity_error_estimate,
           "time_control": res.solver_stats.get("time_control"), "notes": list(res.notes)}
    logger.info("%s: v = %.4g m/s, width %.4g m, %d steps, %d elements, %.0f CPU s, "
                "profile %s", case, res.velocity, res.width, res.steps, rec["n_elems_max"],
                cpu, np.round(vp[:, 1], 2).tolist() if vp.size else [])
    return rec


def _spread(vp: NDArray) -> float | None:
    """Relative spread (max - min) / mean of the velocity profile, end bins left out.

    The two bins at each end (the front's formation, the free end) are left out: a
    steady front has a small spread.
    """
    if len(vp) < 6:
        return None
    v = np.asarray(vp)[2:-2, 1]
    return float(np.ptp(v) / np.mean(v))


def fit(h: list[float], v: list[float]) -> dict[str, Any]:
    """``v = v0 + a h^p`` (three parameters) and ``v = a h^p`` (two) in the least squares."""
    h_a, v_a = np.asarray(h, float), np.asarray(v, float)
    out: dict[str, Any] = {"h": h, "v": v}
    a, p = np.polyfit(np.log(h_a), np.log(v_a), 1)[::-1]
    res = v_a - np.exp(a) * h_a**p
    out["power"] = {"a": float(np.exp(a)), "p": float(p),
                    "rms_rel": float(np.sqrt(np.mean((res / v_a) ** 2)))}
    if len(h) >= 4:
        try:
            (v0, c, q), cov = curve_fit(lambda x, v0, c, q: v0 + c * x**q, h_a, v_a,
                                        p0=(0.5 * v_a.min(), v_a.max() / h_a.max(), 1.0),
                                        maxfev=20000)
            res3 = v_a - (v0 + c * h_a**q)
            out["offset"] = {"v0": float(v0), "a": float(c), "p": float(q),
                             "v0_std": float(math.sqrt(cov[0, 0])),
                             "p_std": float(math.sqrt(cov[2, 2])),
                             "rms_rel": float(np.sqrt(np.mean((res3 / v_a) ** 2)))}
        except (RuntimeError, ValueError) as exc:
            out["offset"] = {"error": str(exc)}
    # local orders between successive halvings
    out["local_power"] = [float(math.log(v_a[i] / v_a[i + 1]) / math.log(h_a[i] / h_a[i + 1]))
                          for i in range(len(h) - 1)]
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the parts; write the records and fits to ``--out``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--part", choices=("adaptive", "crossed", "lattice"), action="append")
    ap.add_argument("--length", type=float, default=1.2, help="strip length [m]")
    ap.add_argument("--accuracy", type=float, default=0.02)
    ap.add_argument("--fronts", type=float, nargs="+",
                    default=[0.025, 0.0125, 0.00625, 0.003125])
    ap.add_argument("--far", type=float, default=H_FAR,
                    help="adaptive runs' mesh size away from the front [m]")
    ap.add_argument("--time-check", type=float, default=0.0125,
                    help="front size of the run at half the accuracy (0: none)")
    ap.add_argument("--crossed", type=float, nargs="+", default=[0.025, 0.0125])
    ap.add_argument("--cells", type=float, nargs="+",
                    default=[0.054, 0.027, 0.0135, 0.00675])
    ap.add_argument("--lattice-accuracy", type=float, default=0.02)
    ap.add_argument("--widths", type=float, nargs="*", default=[0.15, 0.6],
                    help="strip widths [m] of lattice runs at L = 0.027 m (the scaling check)")
    ap.add_argument("--smoke", action="store_true", help="three coarse runs, about a minute")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("continuum").setLevel(logging.WARNING)
    if args.smoke:
        args.length, args.fronts, args.crossed, args.cells = 0.6, [0.025], [0.05], [0.054]
        args.time_check, args.widths = 0.0, []
    meta = {"commit": git_describe(), "python": platform.python_version(),
            "numpy": np.__version__}
    parts = args.part or ["adaptive", "crossed", "lattice"]
    records: list[dict[str, Any]] = []
    out: dict[str, Any] = {"meta": {**meta, "argv": sys.argv[1:] if argv is None else argv,
                                    "length": args.length,
                                    "width": WIDTH, "h_far": H_FAR}, "runs": records}

    def save() -> None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1, default=float) + "\n")

    if "adaptive" in parts:
        for h in args.fronts:
            family = "gmsh_adaptive" if args.far == H_FAR else f"gmsh_adaptive_far_{args.far:g}"
            records.append(run(f"gmsh adaptive front {h:g} far {args.far:g}", family, h,
                               adaptive(args.length, h, args.accuracy, args.far)))
            save()
            if h == args.time_check:  # the time part of the speed error at this front
                records.append(run(f"gmsh adaptive front {h:g} accuracy {args.accuracy / 2:g}",
                                   "gmsh_adaptive_half_accuracy", h,
                                   adaptive(args.length, h, args.accuracy / 2)))
                save()
    if "crossed" in parts:
        for h in args.crossed:
            records.append(run(f"crossed uniform {h:g}", "crossed_uniform", h,
                               crossed(args.length, h, args.accuracy)))
            save()
    if "lattice" in parts:
        for cell in args.cells:
            records.append(run(f"lattice L {cell:g}", "lattice", cell,
                               lattice(args.length, cell, args.lattice_accuracy)))
            save()
        for w in args.widths:
            records.append(run(f"lattice L {CELL:g} width {w:g}", "lattice_width", CELL,
                               lattice(args.length, CELL, args.lattice_accuracy, w)))
            save()
    for family in ("gmsh_adaptive", "crossed_uniform", "lattice"):
        ok = [r for r in records if r["family"] == family and math.isfinite(r["velocity"])]
        if len(ok) >= 2:
            out[f"fit_{family}"] = fit([r["h"] for r in ok], [r["velocity"] for r in ok])
    save()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
