"""`samm run`'s report.md: tables of cells, fits, hand-over chain and simulation, with units."""

from __future__ import annotations

import logging
import math
from typing import Any

logger = logging.getLogger(__name__)


def format_value(v: Any) -> str:
    """How report.md writes a number (the test reads it back against report.json)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


#: units of the report's columns and rows ("" for dimensionless or text)
UNITS: dict[str, str] = {
    "fea_wall_s": "s", "chi_b": "Pa", "chi_s": "Pa", "barrier": "Pa", "curve_chi_b": "Pa",
    "curve_chi_s": "Pa", "fit_residual_rms": "Pa", "fit_residual_max": "Pa", "velocity": "m/s",
    "width": "m", "wall_s": "s", "t_final": "s",
}


def heading(key: str) -> str:
    """A column heading with its unit: ``chi_b [Pa]``."""
    return f"{key} [{UNITS[key]}]" if key in UNITS else key


CELL_COLUMNS = ("source", "cached", "fea_wall_s", "n_points", "bistable", "eps_b", "chi_b",
                "eps_s", "chi_s", "barrier")
FIT_COLUMNS = ("fit", "curve_eps_b", "eps_b", "curve_barrier", "barrier", "barrier_error",
               "curve_eps_s", "eps_s", "eps_s_error", "curve_chi_s", "chi_s", "fit_rms_window")
SIM_KEYS = ("status", "stop_reason", "velocity", "width", "steps", "newton_iterations",
            "wall_s", "t_final")


def fit_text(spec: dict[str, Any], chosen: str | None = None) -> str:
    """``auto: exact_deg14, eps <= 0.302, relative`` style text of a fit (spec and choice)."""
    em = spec.get("eps_max")
    head = spec["method"] + ("" if not chosen or chosen == spec["method"] else f": {chosen}")
    return head + ("" if em is None else f", eps <= {em:.4g}") + f", {spec['weight']}"


def _fea_line(rep: dict[str, Any]) -> str:
    n_fea = sum(c["source"] == "fea" for c in rep["cells"])
    n_cached = sum(bool(c.get("cached")) for c in rep["cells"] if c["source"] == "fea")
    par = rep.get("fea_parallel")
    if par is None:  # interrupted before every cell was computed
        return (f"Cell FEA: {n_fea} cells finished ({n_cached} from the cache) before the "
                "interrupt.")
    where = (f" in {par['jobs']} processes ({format_value(par['wall_s'])} s wall)"
             if par["in_parallel"] else "")
    return (f"Cell FEA: {n_fea} cells, {n_cached} from the cache, {par['computed']} "
            f"computed{where}.")


def markdown_report(rep: dict[str, Any]) -> str:
    """``report.md`` of a run's report (``report.json``'s content, as written)."""
    lines = [f"# samm run: {rep['name']}", "",
             f"samm {rep['version']}, {rep['created']}; total wall time "
             f"{format_value(rep['wall_s'])} s.", "",
             *(["**Smoke run** (`--smoke`): tiny P1 cell meshes and a coarse scene; the "
                "numbers check the plumbing and are not converged.", ""]
               if rep.get("smoke") else [])]
    lines += _interrupted_markdown(rep)
    lines += _cells_markdown(rep)
    lines += _link(rep, "chi.png", "fitted wells") + _link(rep, "cells.png", "cell curves")
    lines += [""]
    lines += _handover_markdown(rep)
    lines += _simulation_markdown(rep)
    lines += ["", "## Files", ""]
    lines += [f"- `{f}`" for f in rep["files"]]
    return "\n".join(lines) + "\n"


def _interrupted_markdown(rep: dict[str, Any]) -> list[str]:
    """An interrupted run's account: where it stopped, which cells are missing."""
    if rep.get("complete", True):
        return []
    lines = [f"**Interrupted** in the {rep.get('interrupted_in', 'run')} (complete: false): "
             "this report holds what was finished.", ""]
    missing = rep.get("cells_missing") or []
    if missing:
        lines += [f"Cells missing ({len(missing)}; a rerun takes every finished cell FEA "
                  "from the cache):", ""]
        for m in missing:
            more = []
            if "fea_in_cache" in m:
                more.append("its FEA is in the cache" if m["fea_in_cache"]
                            else "its FEA is not in the cache")
            part = m.get("fea_interrupted")
            if part:
                more.append(f"its FEA was interrupted after {part['points']} points, eps "
                            f"{format_value(part['eps_reached'])} of "
                            f"{format_value(part['eps_max'])}"
                            + (f" (`{part['curve_so_far']}`)" if part["points"] else ""))
            lines.append(f"- {m['name']} ({m['source']}" + "".join(f"; {x}" for x in more)
                         + ")")
        lines.append("")
    return lines


def _link(rep: dict[str, Any], path: str, what: str) -> list[str]:
    """An image line for ``path`` when the run wrote it (``rep["files"]``), else none."""
    return ["", f"![{what}]({path})"] if path in rep["files"] else []


def _row(name: str, values: list[Any]) -> str:
    return f"| {name} | " + " | ".join(format_value(v) for v in values) + " |"


def _cells_markdown(rep: dict[str, Any]) -> list[str]:
    """The cells' table, their fits against their curves, and the coefficients."""
    lines = ["## Cells", "", _fea_line(rep), "",
             "chi = W / 3; features of the fitted chi (eps_b, eps_s dimensionless; chi_b, "
             "chi_s, barrier = chi_b - chi_s in Pa).", "",
             "| cell | " + " | ".join(heading(k) for k in CELL_COLUMNS) + " |",
             "|---|" + "---|" * len(CELL_COLUMNS)]
    lines += [_row(c["name"], [c.get(k) for k in CELL_COLUMNS]) for c in rep["cells"]]
    fitted = [c for c in rep["cells"] if c.get("fit")]
    if fitted:
        lines += ["", "Fits: the curve's features (chi = W / 3 of the FEA or curve samples) "
                  "against the fitted chi's own; barrier = chi_b - chi_s, seen from the open "
                  "well; *_error = fit / curve - 1; fit_rms_window = rms of chi_fit - chi [Pa] "
                  "over the samples up to eps_max. Every candidate's error is in "
                  "report.json (fit_candidates).", "",
                  "| cell | " + " | ".join(heading(k) for k in FIT_COLUMNS) + " |",
                  "|---|" + "---|" * len(FIT_COLUMNS)]
        lines += [_row(c["name"], [fit_text(c["fit"], c.get("fit_chosen")) if k == "fit"
                                   else c.get(k) for k in FIT_COLUMNS]) for c in fitted]
    lines += ["", "Coefficients (c2, c3, c4, ...) [Pa], to 4 digits (exact: report.json and "
              "cells/NAME/double_well.json):", ""]
    for c in rep["cells"]:
        co = c.get("coeffs")
        lines.append(f"- {c['name']}: "
                     + (", ".join(format_value(x) for x in co) if co else "none")
                     + (f" (fit failed: {c['fit_failure']})" if c.get("fit_failure") else "")
                     + (f" (FEA stopped early: {c['failure']})" if c.get("failure") else ""))
    return lines


def _simulation_markdown(rep: dict[str, Any]) -> list[str]:
    """The simulation's numbers, energy balance, notes, accuracy and plots."""
    sim = rep["simulation"]
    if "velocity_profile" not in sim:  # interrupted before the simulation had a result
        return ["## Simulation", "", f"Status: {sim['status']}."]
    lines = ["## Simulation", "", f"Scene `{rep['scene']}` (scene.toml); designs from cells: "
             + ", ".join(f"{k} <- {v}" for k, v in rep["design_cells"].items()) + ".", "",
             "| quantity | value | unit |", "|---|---|---|"]
    lines += [f"| {k} | {format_value(sim.get(k))} | {UNITS.get(k, '')} |" for k in SIM_KEYS]
    bal = sim.get("energy_balance") or {}
    if bal:
        lines += ["", "Energy balance (J per unit thickness): released "
                  f"{format_value(bal['released'])}, dissipated "
                  f"{format_value(bal['dissipated'])}, relative gap "
                  f"{format_value(bal['relative_gap'])}; the time discretisation makes it "
                  f"first order in dt, of order {format_value(bal['expected_gap_scale'])} "
                  "here at the largest step (dt velocity / width)"
                  + _mean_step_text(sim.get("energy_check") or {}) + "."]
    notes = sim.get("notes", [])  # the energy-balance check's among them when exceeded
    lines += ["", *(f"Note: {n}" for n in notes)] if notes else []
    lines += ["", accuracy_text(sim), "",
              "Front velocity along the probe line:", "", "| x [m] | v [m/s] |", "|---|---|"]
    lines += [f"| {format_value(x)} | {format_value(v)} |" for x, v in sim["velocity_profile"]]
    for name, what in (("xt", "x-t diagram"), ("velocity", "front velocity"),
                       ("snapshots", "snapshots")):
        lines += _link(rep, f"simulation/{name}.png", what)
    return lines


def _mean_step_text(check: dict[str, Any]) -> str:
    """The gap against its expected size at the run's mean step (report's energy check)."""
    if check.get("expected_gap") is None:
        return ""
    return (f", {format_value(check['expected_gap'])} at the run's mean step "
            f"{format_value(check['dt_mean'])} s (the gap is {format_value(check['ratio'])} "
            "of that)")


# -- the chain per cell in report.md --
CHAIN_COLUMNS = ("c", "L", "curve_eps_b", "eps_b", "curve_barrier", "barrier",
                 "barrier_error", "curve_eps_s", "eps_s", "eps_s_error", "mu_closed", "mu_open",
                 "limit_used")


def chain_row(c: dict[str, Any]) -> list[Any]:
    """The values of :data:`CHAIN_COLUMNS` for one cell's report entry."""
    h = c.get("handover") or {}
    geo = (c.get("geometry") or {})
    vals = {"c": geo.get("c"), "L": h.get("L", geo.get("L")), "mu_closed": h.get("mu_closed"),
            "mu_open": h.get("mu_open"),
            "limit_used": h.get("elastic_limit_used")}
    return [vals[k] if k in vals else c.get(k) for k in CHAIN_COLUMNS]


def accuracy_text(sim: dict[str, Any]) -> str:
    """What the front's numbers are accurate to, for the model and solver that ran.

    ``sim``: the run's record (:func:`pipelines.run_handover.simulation_record`): its
    ``model`` (``summary.json``'s), ``time_stepping`` and ``velocity_error_estimate``.
    """
    model = sim.get("model") or {}
    ts = sim.get("time_stepping") or {}
    est = sim.get("velocity_error_estimate") or {}
    integrator = ts.get("integrator", "backward_euler")
    if ts.get("accuracy") is None:
        timing = (f"dt was fixed at {format_value(ts.get('dt'))} s ({integrator}): its error "
                  "is not estimated (set [solver] accuracy)")
    elif est.get("time") is None:
        timing = (f"dt was error-controlled ([solver] accuracy {format_value(ts['accuracy'])}, "
                  f"{integrator}) but the run's time error could not be estimated (see the "
                  "notes)")
    else:
        timing = (f"the run's time-step error estimate is {format_value(est['time'])} "
                  f"(relative, front velocity; [solver] accuracy "
                  f"{format_value(ts['accuracy'])}, {integrator})")
    what = model.get("description", "the scene's model")
    if model.get("kind") == "lattice":
        return (f"Accuracy: the structure is the {what}: there is no mesh error; {timing}. "
                "The model's own error against a resolved sheet is not part of it "
                "(docs/structure_models.md).")
    mesh, basis = est.get("mesh"), est.get("mesh_basis")
    mesh_text = ("" if mesh is None and basis is None else
                 f" (the estimate's mesh part: {format_value(mesh)}, relative; {basis})")
    return (f"Accuracy: the structure is the {what}: the front velocity and width belong "
            f"to the scene's mesh{mesh_text}; {timing}. Eq. 5 on a mesh and the length model "
            "are not the sheet's numbers (docs/structure_models.md).")


def _model_text(sh: dict[str, Any]) -> str:
    """Which structure model ran, with the length it got from the cells."""
    L, src = format_value(sh["length"]), sh["length_source"]
    if sh.get("model", "continuum") == "lattice":
        return (f"the structure is the **lattice of the cells** (Eq. 5 on one triangle per "
                f"cell, [model] cell_size = L = {L} m, {src}; docs/structure_models.md)")
    if sh["length"]:
        return (f"the structure is the **length model** ([model] length = {L} m, {src}: an "
                "assumed gradient modulus 6 c2 ell^2, docs/structure_models.md)")
    return "the structure is **Eq. 5 on a mesh** (its numbers belong to the mesh)"


def _handover_markdown(rep: dict[str, Any]) -> list[str]:
    """The chain per cell (geometry -> W features -> chi fit -> mu, L) and the scene."""
    sh = rep.get("scene_handover")
    cells = [c for c in rep["cells"] if c.get("handover")]
    if not sh or not cells:
        return []
    lines = ["## Hand-over: cell -> chi, mu, L -> scene", "",
             "Per cell: hinge thickness c and cell size L [m] (geometry); the curve's barrier "
             "strain eps_b, barrier seen from the open well (chi units, W/3) and open-well "
             "strain eps_s beside the fitted chi's (curve_* = FEA curve, *_error = fit / "
             "curve - 1, held within 5 %); Eq. 5's mu [Pa] at the closed state and at the "
             "open well, from the cell FEA's isochoric shear (docs/homogenisation.md); "
             "limit_used = the fraction of the material's elastic limit used: largest "
             "strain (or stress) along the path / the limit (< 1: elastic).", "",
             "| cell | " + " | ".join(CHAIN_COLUMNS) + " |",
             "|---|" + "---|" * len(CHAIN_COLUMNS)]
    lines += [f"| {c['name']} | " + " | ".join(format_value(v) for v in chain_row(c)) + " |"
              for c in cells]
    lines += ["", f"Scene: mu of the **{sh['mu_state']}** state, per region (a graded region "
              "takes the mean of its two end cells' mu; Eq. 5 has one mu per element); "
              f"{_model_text(sh)}; beta is the "
              "scene's explicit input.", "", "| region | design | mu [Pa] | mu from |",
              "|---|---|---|---|"]
    for r in sh["regions"]:
        d = r["design"] or ("" if not r["grading"] else " -> ".join(r["grading"]))
        lines.append(f"| {r['region']} | {d} | {format_value(r['mu'])} | {r['mu_source']} |")
    cmp_ = sh.get("compare")
    if cmp_:
        a, b = rep["simulation"], cmp_["simulation"]
        lines += ["", f"The front with the {sh['mu_state']}-state mu against the "
                  f"{cmp_['mu_state']}-state mu (same scene otherwise; "
                  f"`simulation_{cmp_['mu_state']}/`):", "",
                  f"| front | mu {sh['mu_state']} | mu {cmp_['mu_state']} |", "|---|---|---|"]
        lines += [f"| {k} | {format_value(a.get(k))} | {format_value(b.get(k))} |"
                  for k in ("status", "velocity", "width", "steps", "t_final")]
        lines += [f"| mu ({r['region']}) | {format_value(r['mu'])} | {format_value(q['mu'])} |"
                  for r, q in zip(sh["regions"], cmp_["regions"], strict=True)]
    return [*lines, ""]
