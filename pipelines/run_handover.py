"""The cells' hand-over (mu, L) into `samm run`'s scene, and the simulation record."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from cellfea.job import CellJob
from fitting import DoubleWell
from pipelines.run_config import PipelineError

logger = logging.getLogger(__name__)

def _cell_handover(job: CellJob | None, curve: Any, rec: dict[str, Any],
                   well: DoubleWell | None) -> dict[str, Any] | None:
    """``{mu_closed, mu_open, L, ...}`` of a cell, ``None`` when it has none (a quartic).

    From its FEA curve, its curve file or its double_well.json.
    """
    from pipelines.fit import curve_handover

    if curve is not None:
        return curve_handover(curve.homogenised, curve.geometry)
    if isinstance(rec.get("curve"), dict) and rec["curve"].get("handover"):
        return rec["curve"]["handover"]
    return None if well is None else well.handover


def _mu_of(cell: dict[str, Any], state: str, where: str) -> float:
    h = cell.get("handover") or {}
    mu = h.get(f"mu_{state}")
    if mu is None:
        raise PipelineError(f"{where}: cell {cell['name']!r} hands over no {state}-state mu "
                            f"(give mu [Pa] explicitly)")
    return float(mu)


def _region_mu(region: dict[str, Any], design_cell: dict[str, str],
               cells: dict[str, dict[str, Any]], state: str, where: str) -> float | None:
    """The derived mu of a region table; ``None`` when it names no design (base's mu).

    Its design's cell mu, or for a grading the mean of its two end cells' mu (one mu per
    region: Eq. 5 has one mu per element and the scene one per region). A region whose
    designs hand over no mu (no cell FEA) keeps the base's; the base table then needs one.
    """
    names = ([region["design"]] if "design" in region else
             [region["grading"]["start"], region["grading"]["end"]] if "grading" in region
             else [])
    if not names:
        return None
    derived = [dn in design_cell and (cells[design_cell[dn]].get("handover") or {}).get(
        f"mu_{state}") is not None for dn in names]
    if not all(derived):
        if where.endswith("material"):  # the base table must have a mu
            dn = names[derived.index(False)]
            raise PipelineError(f"{where}: design {dn!r} hands over no {state}-state mu (a "
                                f"cell without cell FEA); give mu [Pa] explicitly")
        return None  # a region whose designs hand over no mu keeps the base's mu
    return float(np.mean([_mu_of(cells[design_cell[dn]], state, where) for dn in names]))


def _apply_handover(t: dict[str, Any], data: dict[str, Any], cells: dict[str, dict[str, Any]],
                    state: str, smoke: bool) -> dict[str, Any]:
    """Fill the scene table's mu (per region) and its model's length from the cells.

    The model is the scene's ``[model] kind``, else the continuum when the scene gives a
    ``geometry.mesh_size``, else ``[handover] model``: the lattice gets
    ``cell_size = L`` (samm's 2L x L supercell, R1 along x), the continuum ``length = L``
    (the length model). A ``mu`` or length the scene gives is kept (``given``). Returns
    the record of what was set: ``regions`` (name, designs, mu, source), ``model``,
    ``length`` (the lattice's ``L`` or the continuum's ``ell``).
    """
    design_cell = {dn: d["cell"] for dn, d in data["scene"].get("designs", {}).items()
                   if isinstance(d, dict) and "cell" in d}
    rec: dict[str, Any] = {"mu_state": state, "regions": []}
    tables = [("material", t.get("material", {}))] + [
        (f"regions[{i}]", r) for i, r in enumerate(t.get("regions", []))]
    for where, r in tables:
        given = "mu" in r
        if not given:
            mu = _region_mu(r, design_cell, cells, state, f"scene.{where}")
            if mu is not None:
                r["mu"] = mu
        rec["regions"].append({"region": where, "design": r.get("design"),
                               "grading": None if "grading" not in r else
                               [r["grading"]["start"], r["grading"]["end"]],
                               "mu": r.get("mu"), "mu_source": "given" if given else
                               ("cell" if "mu" in r else "base")})
    Ls = sorted({cells[c]["handover"]["L"] for c in design_cell.values()
                 if (cells[c].get("handover") or {}).get("L") is not None})
    model = t.setdefault("model", {})
    meshed = "mesh_size" in t.get("geometry", {})  # a scene that gives a mesh is meshed
    kind = model.setdefault("kind", "continuum" if meshed else data["handover"]["model"])
    key = "cell_size" if kind == "lattice" else "length"
    rec["model"] = kind
    if key in model:
        rec["length"], rec["length_source"] = model[key], "given"
    elif data["handover"]["length"] and Ls:
        if Ls[-1] > Ls[0] * (1 + 1e-9):
            raise PipelineError(f"scene.model.{key}: the cells have different sizes L {Ls} "
                                f"m; give [scene.model] {key} explicitly")
        model[key] = Ls[0]
        rec["length"], rec["length_source"] = Ls[0], "cell L"
        if kind == "lattice":  # samm's cell: a 2L x L supercell, its rows along x
            model.setdefault("unit", "supercell")
            model.setdefault("orientation", 0.0)
    elif kind == "lattice":
        raise PipelineError("scene.model.cell_size: the lattice needs the cells' size L and no "
                            "cell hands one over; give [scene.model] cell_size [m]")
    else:
        rec["length"], rec["length_source"] = model.get("length", 0.0), "default"
    if kind == "continuum":
        model.pop("kind")  # the default kind
    if not model:
        t.pop("model")
    if smoke and kind == "continuum" and rec["length"]:  # a coarse mesh resolves ell
        g = t["geometry"]
        g["mesh_size"] = min(float(g["mesh_size"]), float(rec["length"]))
    return rec


def _sim_record(out: Path) -> dict[str, Any]:
    """The report's simulation numbers from ``out/summary.json``."""
    summary = json.loads((out / "summary.json").read_text())
    sim = {k: summary[k] for k in ("status", "stop_reason", "steps", "newton_iterations",
                                   "wall_s", "t_final")}
    sim.update(velocity=summary["front"]["velocity"], width=summary["front"]["width"],
               velocity_profile=summary["front"]["velocity_profile"],
               monitors=summary["monitors"], notes=summary.get("notes", []),
               velocity_error_estimate=summary["front"].get("velocity_error_estimate"),
               energy_balance=summary["energy"].get("balance"))
    return sim
