from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_ex01_bend_map_trends(tmp_path):
    mod = _load("ex01_bend_map")
    bm = mod.MAP  # coarse 2 x 2 map: m = 2, 4; delta_chi = 250, 1000 Pa
    assert np.all(np.diff(bm.max_deg, axis=1) > 0), bm.max_deg
    assert np.all(np.diff(bm.steady_deg, axis=0) < 0), bm.steady_deg
    mod.plot(bm, tmp_path / "map.png")
    assert (tmp_path / "map.png").stat().st_size > 0
