"""``samm fit CURVE --out DIR``: fit the double well chi(eps) to a cell's energy curve.

CURVE is an :class:`cellfea.curve.EnergyCurve` (``stem``, ``stem.npz`` or ``stem.json``
of a saved curve, or the output folder of ``samm cell`` holding ``curve.npz/.json``; its
branches' lower envelope is fitted, with their crossings as known kinks), or a plain table of
``eps_vol, W [Pa]`` (``.csv``/``.txt``, two columns, ``#`` comments; or an ``.npz`` with
arrays ``eps_vol`` (or ``eps``) and ``W``). Writes

- ``double_well.json``: the :class:`fitting.DoubleWell` for the continuum, the fit that
  :class:`fitting.spec.FitSpec` chooses (``--use auto``, the default: the candidate that
  holds the barrier height from the open well and the open-well strain within
  ``--tolerance`` and the curvature bound of :func:`fitting.candidates.limit_curvature`,
  with the smallest rms), with the features, fit conditions and residuals
  in its ``fit`` record; not written when no fit is admissible (exit status 1, the
  message says why) or the curve is monostable (unless ``--allow-monostable``);
- ``fit.json``: features, every candidate's error on the curve (barrier strain and
  height from the open well, open-well strain and level, rms over the window, curvature;
  admissible, within the tolerance, and why not), the choice, every fit's coefficients;
- ``fit.png``: data, fits and features, and the residuals;
- ``run.json``: provenance.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from core.provenance import Provenance, hash_inputs
from fitting.fit import CurveFit, FitError, FitSpec, fit
from fitting.samples import EnvelopeSamples
from fitting.spec import check_fit_strains
from pipelines.errors import command

__all__ = ["add_parser", "load_curve_samples", "main", "run"]

logger = logging.getLogger(__name__)


class CurveInputError(ValueError):
    """A CURVE argument that cannot be read."""


def load_curve_samples(path: Path) -> tuple[EnvelopeSamples, dict[str, Any]]:
    """``(samples, info)`` from an EnergyCurve or a plain table; see the module docstring.

    Parameters
    ----------
    path
        Curve stem or file.

    Returns
    -------
    tuple
        The :class:`~fitting.samples.EnvelopeSamples` (for an EnergyCurve its lower
        envelope, kinks and noise floor; a table sorted by strain, without kinks) and a
        description of the source.
    """
    path = Path(path)
    if path.is_dir() and (path / "curve.json").exists():  # a `samm cell --out DIR` folder
        path = path / "curve"
    stem = path.with_suffix("") if path.suffix in (".npz", ".json") else path
    js = stem.parent / (stem.name + ".json")  # as EnergyCurve.save names it
    if js.is_file() and _json_kind(js) == "EnergyCurve":
        from cellfea.curve import EnergyCurve

        try:
            curve = EnergyCurve.load(stem)
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
            raise CurveInputError(f"{stem}: not a readable EnergyCurve (stem.npz + stem.json): "
                                  f"{type(exc).__name__}: {exc}") from exc
        samples = EnvelopeSamples.from_curve(curve)
        info = {
            **samples.to_dict(),  # kinks, and min_depth: the FEA envelope's noise floor
            "kind": "EnergyCurve",
            "path": str(stem),
            "n_points": curve.n,
            "branches": sorted(int(b) for b in np.unique(curve.branch)),
            "geometry": curve.geometry,
            "handover": curve_handover(curve.homogenised, curve.geometry),
        }
        return samples, info
    if path.suffix == ".npz" and path.is_file():
        try:
            with path.open("rb") as fh, np.load(fh, allow_pickle=False) as z:
                key = "eps_vol" if "eps_vol" in z.files else "eps"
                if key not in z.files or "W" not in z.files:
                    raise CurveInputError(f"{path}: need arrays 'eps_vol' (or 'eps') and 'W'")
                eps, W = z[key].astype(float), z["W"].astype(float)
        except CurveInputError:
            raise
        except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
            raise CurveInputError(f"{path}: not a readable .npz file: {exc}") from exc
        return _table(eps, W, path), {"kind": "npz", "path": str(path)}
    if path.suffix in (".csv", ".txt", ".dat") and path.is_file():
        delim = "," if path.suffix == ".csv" else None
        try:
            data = np.loadtxt(path, delimiter=delim, comments="#", ndmin=2)
        except (ValueError, UnicodeDecodeError) as exc:
            raise CurveInputError(f"{path}: not a table of numbers eps_vol, W [Pa]: "
                                  f"{exc}") from exc
        if data.shape[1] < 2:
            raise CurveInputError(f"{path}: need two columns eps_vol, W [Pa]")
        return _table(data[:, 0], data[:, 1], path), {"kind": "table", "path": str(path)}
    raise CurveInputError(
        f"{path}: not an EnergyCurve (stem.npz + stem.json) nor a .csv/.txt/.npz table"
    )


def _json_kind(path: Path) -> str | None:
    """The ``kind`` of a curve's JSON (``EnergyCurve`` when absent); ``CurveInputError``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise CurveInputError(f"{path}: not a readable JSON file: {exc}") from exc
    if not isinstance(data, dict):
        raise CurveInputError(f"{path}: expected a JSON object (an EnergyCurve), got "
                              f"{type(data).__name__}")
    return data.get("kind", "EnergyCurve")


def _table(eps: Any, W: Any, path: Path) -> EnvelopeSamples:
    """Samples of a user's table, checked finite and plausible (``CurveInputError``)."""
    e, w = np.asarray(eps, dtype=float).ravel(), np.asarray(W, dtype=float).ravel()
    bad = ~(np.isfinite(e) & np.isfinite(w)) if e.shape == w.shape else None
    if bad is not None and np.any(bad):
        raise CurveInputError(f"{path}: {int(bad.sum())} row(s) with a non-finite value (NaN "
                              f"or inf), the first at row {int(np.flatnonzero(bad)[0])}; "
                              "remove them")
    try:
        samples = EnvelopeSamples.from_table(e, w).check_plausible(str(path))
        check_fit_strains(samples.eps, f"{path}: eps_vol")
        return samples
    except ValueError as exc:
        raise CurveInputError(str(exc)) from exc


def curve_handover(homogenised: dict[str, Any], geometry: dict[str, Any]
                   ) -> dict[str, Any] | None:
    """``{mu_closed, mu_open [Pa], L [m]}`` of a cell curve's hand-over, ``None`` if absent.

    ``homogenised``: :attr:`cellfea.curve.EnergyCurve.homogenised` (filled by the cell
    FEA's hand-over, :func:`cellfea.handover.cell_handover`); ``geometry``: the curve's
    cell geometry (``L``, the cell size, is the continuum's ``[model] length``).
    """
    if not homogenised or homogenised.get("mu_closed") is None:
        return None
    L = geometry.get("L") if isinstance(geometry, dict) else None
    lim = homogenised.get("elastic_limit") or {}
    return {"mu_closed": float(homogenised["mu_closed"]),
            "mu_open": None if homogenised.get("mu_open") is None
            else float(homogenised["mu_open"]),
            "L": None if L is None else float(L),
            "units": {"mu_closed": "Pa", "mu_open": "Pa", "L": "m"},
            # the fraction of the limit used (curves written before the name: "margin")
            "elastic_limit_used": lim.get("used", lim.get("margin")),
            "elastic_limit_exceeded": lim.get("exceeded")}


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``samm fit``."""
    p = sub.add_parser(
        "fit",
        help="fit the double well chi(eps) to a cell energy curve",
        description=(
            "Fit chi(eps) = sum c_k eps^k (chi = W / 3) to a cell's W(eps_vol): the paper's "
            "quartic through the features, least squares, and the shape-constrained "
            "polynomials with the open well and the barrier height exact; each measured on "
            "the curve, the one handed on chosen by that error (--use auto). The same "
            "options as samm run's fit table. Writes double_well.json (for scenes), fit.json "
            "(every candidate's error), fit.png and run.json."
        ),
    )
    p.add_argument("curve", type=Path, help="EnergyCurve stem/.npz/.json, or a .csv/.txt table")
    p.add_argument(
        "--out", type=Path, default=Path("out/fit"), help="output directory (default: out/fit)"
    )
    p.add_argument(
        "--use",
        choices=["auto", "features", "lsq", "exact"],
        default="auto",
        help="which fit goes to double_well.json: auto (default: the candidate within "
        "--tolerance of the curve's barrier height from the open well and open-well strain, "
        "at most 1.5 times as sharp (-min chi'') as the smoothest such candidate, with the "
        "smallest rms), the paper's quartic (features), least squares (lsq), or the "
        "shape-constrained polynomial with the open well and barrier height exact (exact)",
    )
    p.add_argument("--degree", "--lsq-degree", dest="degree", type=int, default=8,
                   help="even degree of the least-squares fit (default 8)")
    p.add_argument("--window", action=argparse.BooleanOptionalAction, default=True,
                   help="least squares on [0, --eps-max] resampled uniformly (default) or "
                   "over the samples as they are (--no-window)")
    p.add_argument("--eps-max", type=float, default=None,
                   help="end of the fitted window (default eps_s + (eps_s - eps_b))")
    p.add_argument("--weight", choices=["relative", "uniform"], default="relative",
                   help="window weights (default relative)")
    p.add_argument(
        "--extra-degree",
        type=int,
        action="append",
        default=[],
        help="degrees of the exact fit to try (repeatable; default 6, 8, 10, 12, 14; "
        "--use exact hands on the one with the smallest rms)",
    )
    p.add_argument("--barrier-at", choices=["free", "curve"], default="free",
                   help="the exact fit's barrier strain: by least squares (free, default) "
                   "or the curve's")
    p.add_argument("--tolerance", type=float, default=0.05,
                   help="relative tolerance on the barrier height from the open well and "
                   "the open-well strain (default 0.05)")
    p.add_argument("--fallback", action="store_true",
                   help="if the --use fit is rejected, hand on the auto choice (a warning "
                   "names both) instead of failing")
    p.add_argument("--allow-monostable", action="store_true",
                   help="for a monostable curve, write the monostable least-squares fit "
                   "(default: exit status 1)")
    p.add_argument("--name", default="", help="label of the double well")
    p.add_argument(
        "--min-depth",
        type=float,
        default=None,
        help="wells shallower than this [Pa] count as noise (default: for a cell FEA curve "
        "1e-3 of its W range, fitting.features.envelope_min_depth, else 0)",
    )
    p.set_defaults(run=run)
    return p


def _report(fit: CurveFit) -> dict[str, Any]:
    fits = {"quartic_features": fit.quartic, "lsq": fit.lsq}
    fits.update({c.name: c.result for c in fit.candidates
                 if c.name.startswith("exact_deg") and c.result is not None})
    return {
        "features_W": fit.features.to_dict(),
        "convention": "chi = W / 3",
        "spec": fit.spec.to_dict(),
        "chosen": fit.chosen or None,
        "choice": fit.choice,
        "candidates": [c.to_dict() for c in fit.candidates],
        "fits": {
            k: None
            if r is None
            else {
                **r.summary(),
                "coeffs": list(r.well.coeffs),
                "features_chi": r.well.features.to_dict(),
            }
            for k, r in fits.items()
        },
        "failures": dict(fit.failures),
    }


@command
def run(args: argparse.Namespace) -> int:
    """Run the command; 0 on success, 1 when no fit is handed on, 2 on bad input.

    An internal error is 3 (:func:`pipelines.errors.command`).
    """
    from core.jsonio import write_json
    from pipelines.plots import fit_figure

    try:
        if args.min_depth is not None and not (math.isfinite(args.min_depth)
                                               and args.min_depth >= 0):
            raise CurveInputError(f"--min-depth: a finite energy density >= 0 [Pa], got "
                                  f"{args.min_depth!r}")
        samples, info = load_curve_samples(args.curve)
        if args.min_depth is not None:
            samples = dataclasses.replace(samples, min_depth=args.min_depth)
        spec = FitSpec(method=args.use, degree=args.degree, window=args.window,
                       eps_max=args.eps_max, weight=args.weight,
                       extra_degrees=tuple(args.extra_degree), fallback=args.fallback,
                       tolerance=args.tolerance, allow_monostable=args.allow_monostable,
                       barrier_at=args.barrier_at)
        cf = fit(samples, spec, name=args.name)
    except (CurveInputError, ValueError, OSError) as exc:
        logger.error("%s", exc)
        return 2
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "double_well.json").unlink(missing_ok=True)  # never leave a stale well behind
    report = _report(cf) | {"source": info}
    write_json(out / "fit.json", report)
    verdict = "bistable" if cf.features.bistable else "monostable"
    label = f" {args.name}" if args.name else ""
    fig = fit_figure(cf, title=f"double well chi = W / 3 fitted to the cell curve{label} "
                     f"({verdict}): samples, fits, features and residuals")
    fig.savefig(out / "fit.png", dpi=130)
    for c in cf.candidates:
        logger.info("candidate %s", _candidate_line(c))
    try:
        well = cf.well(source=info["path"])
    except FitError as exc:
        logger.error("no double_well.json written: %s (see %s)", exc, out / "fit.json")
        return 1
    if info.get("handover") is not None:  # the cell's mu (closed, open) and L beside chi
        well = dataclasses.replace(well, handover=info["handover"])
        h = info["handover"]
        logger.info("hand-over: mu closed %.6g Pa, open %s, L = %s m", h["mu_closed"],
                    "-" if h["mu_open"] is None else f"{h['mu_open']:.6g} Pa", h["L"])
    well.save(out / "double_well.json")
    prov = Provenance(
        settings={
            "command": "fit",
            "curve": info["path"],
            "input_hash": hash_inputs([samples.eps.tolist(), samples.W.tolist()]),
            "spec": cf.spec.to_dict(),
        }
    )
    write_json(out / "run.json", {"provenance": prov.to_dict(), "argv": sys.argv[1:]})
    logger.info("%s (%s)", well.describe(), cf.choice)
    logger.info("wrote %s", out)
    return 0


def _candidate_line(c: Any) -> str:
    """``NAME: rms X Pa`` (as fit.png labels it), its errors on the curve (chi units)."""
    from pipelines.plots import candidate_label

    if c.result is None:
        return f"{c.name}: rejected: {c.reason}"
    if not c.admissible:
        return f"{candidate_label(c)}; rejected: {c.reason}"
    e, v = c.rel_error, c.fitted
    return (f"{candidate_label(c)}; barrier from the open well {v['barrier']:.4g} Pa "
            f"({100 * e['barrier']:+.1f} %), eps_s {v['eps_s']:.4f} ({100 * e['eps_s']:+.2f} "
            f"%), eps_b {v['eps_b']:.4f} ({100 * e['eps_b']:+.2f} %), chi''(0) "
            f"{v['closed']:.4g} Pa ({100 * e['closed']:+.1f} %)"
            + ("" if c.meets else f"; {c.reason}"))


def main(argv: list[str] | None = None) -> int:
    """``python -m pipelines.fit``: same as ``samm fit``."""
    from pipelines.cli import main as cli_main

    return cli_main(["fit", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
