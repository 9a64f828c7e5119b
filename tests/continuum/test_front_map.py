"""The Fig. 3B front map: cases, slopes, the JSON rows, and a tiny run."""

from __future__ import annotations

import dataclasses as dc
import json
import math
from pathlib import Path

import numpy as np
import pytest

from continuum.front_map import FrontMap, FrontMapRow, front_map, plot_front_map, strip_case
from continuum.scene import load_scene

ROOT = Path(__file__).resolve().parents[2]


def _row(h: float, v: float, mu: float = 1.0e6, model: str = "lattice") -> FrontMapRow:
    return FrontMapRow(model=model, h=h, mu=mu, velocity=v, width=0.5 * h, error=None,
                       cells=1, steps=1, status="completed", wall_s=0.0)


def test_slope_is_the_log_log_slope():
    # v = 3 h^0.5 exactly: slope 0.5; width = h / 2: slope 1
    fm = FrontMap(tuple(_row(h, 3.0 * math.sqrt(h)) for h in (0.1, 0.2, 0.4)))
    assert fm.slope("lattice", 1.0e6) == pytest.approx(0.5, abs=1e-12)
    assert fm.slope("lattice", 1.0e6, "width") == pytest.approx(1.0, abs=1e-12)
    assert math.isnan(fm.slope("eq5", 1.0e6))  # no rows: no slope
    d = fm.to_dict()
    assert [set(r) for r in d["rows"]] == [{"model", "h", "mu", "velocity", "width", "error",
                                            "cells", "steps", "status", "wall_s"}] * 3
    assert d["slopes"][0]["velocity_vs_h"] == pytest.approx(0.5, abs=1e-12)


def test_nan_speed_is_null_in_json(tmp_path):
    fm = FrontMap((_row(0.1, float("nan")),))
    fm.save(tmp_path / "front_map.json")
    row = json.loads((tmp_path / "front_map.json").read_text())["rows"][0]
    assert row["velocity"] is None


def test_strip_case_changes_width_and_mu_only():
    base = load_scene(ROOT / "scenes" / "strip.toml")
    sc = strip_case(base, 0.15, 2.0e6)
    assert sc.geometry.width == 0.15
    assert sc.material.mu == 2.0e6
    assert sc.model == base.model
    assert sc.geometry.mesher == base.geometry.mesher == "lattice"
    assert sc.geometry.mesh_size == base.geometry.mesh_size
    assert sc.designs == base.designs


def test_tiny_front_map_runs_and_plots(tmp_path):
    base = load_scene(ROOT / "scenes" / "strip.toml")
    base = dc.replace(base, geometry=dc.replace(base.geometry, length=0.6),
                      solver=dc.replace(base.solver, accuracy=None),
                      time=dc.replace(base.time, t_end=0.06))
    fm = front_map({"lattice": base}, [0.08, 0.16], [1.0e6], progress=False)
    assert [r.h for r in fm.rows] == [0.08, 0.16]
    assert all(r.status == "completed" for r in fm.rows)
    assert fm.rows[1].cells > fm.rows[0].cells > 0
    assert np.isfinite(fm.rows[1].velocity)
    plot_front_map(fm, tmp_path / "front_map.png")
    assert (tmp_path / "front_map.png").stat().st_size > 0
    with pytest.raises(ValueError, match="rectangle"):
        front_map({"x": load_scene(ROOT / "scenes" / "or_gate.toml")}, [0.1], [1e6])
