from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from cellfea.curve import EnergyCurve
from cellfea.material import Material
from cellfea.provenance import Provenance
from cellfea.solve import solve_cell
from cellfea.testmeshes import block_cell


def _two_branch_curve() -> EnergyCurve:
    e0 = np.linspace(0.0, 0.3, 7)
    e1 = np.linspace(0.3, 0.1, 5)
    eps = np.concatenate([e0, e1])
    W = np.concatenate([100 * e0**2, 9.0 - 20 * (e1 - 0.3)])
    n = eps.size
    return EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((n, 2, 2)),
        branch=np.array([0] * 7 + [1] * 5),
        material=Material.latex(),
        newton_iters=np.arange(n),
        residual=np.full(n, 1e-12),
        cutbacks=np.zeros(n, dtype=np.int64),
        line_search_evals=np.ones(n, dtype=np.int64),
        penetration=np.zeros(n),
        neg_pivots=np.zeros(n, dtype=np.int64),
        branch_switch=np.zeros(n, dtype=bool),
        geometry={"L": 0.027, "c": 0.000675},
        provenance=Provenance(settings={"order": 2}),
    )


def test_round_trip_exact(tmp_path):
    c = _two_branch_curve()
    c.save(tmp_path / "curve")
    assert (tmp_path / "curve.npz").exists()
    assert (tmp_path / "curve.json").exists()
    back = EnergyCurve.load(tmp_path / "curve")
    assert back == c
    assert back.W.dtype == c.W.dtype
    assert back.branch.dtype == c.branch.dtype


def test_stem_with_dots_keeps_its_name(tmp_path):
    # "b0.06_c0.01" must not lose ".01" as a suffix (two such curves once overwrote
    # each other); a trailing .npz / .json names the same pair
    a, b = _two_branch_curve(), replace(_two_branch_curve(), W=2.0 * _two_branch_curve().W)
    a.save(tmp_path / "b0.06_c0.01_latex")
    b.save(tmp_path / "b0.06_c0.01_acetal")
    assert EnergyCurve.load(tmp_path / "b0.06_c0.01_latex") == a
    assert EnergyCurve.load(tmp_path / "b0.06_c0.01_acetal.json") == b
    assert sorted(p.name for p in tmp_path.iterdir())[0] == "b0.06_c0.01_acetal.json"


def test_round_trip_of_a_solved_curve(tmp_path):
    c = solve_cell(block_cell(2), Material.acetal(), 0.05)
    c.save(tmp_path / "solved")
    assert EnergyCurve.load(tmp_path / "solved") == c


def test_unknown_schema_refused(tmp_path):
    c = _two_branch_curve()
    c.save(tmp_path / "c")
    meta = json.loads((tmp_path / "c.json").read_text())
    meta["schema"] = 99
    (tmp_path / "c.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="unknown schema 99"):
        EnergyCurve.load(tmp_path / "c")


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="W must have shape"):
        EnergyCurve(
            eps_vol=np.zeros(3),
            W=np.zeros(2),
            P=np.zeros((3, 2, 2)),
            branch=np.zeros(3),
            material=Material.latex(),
        )


def test_lower_envelope_takes_the_lower_branch():
    c = _two_branch_curve()
    eps, W = c.lower_envelope()
    assert np.all(np.diff(eps) > 0)
    # below the crossing the forward branch is lower, above it the backward branch
    w0 = 100 * eps**2
    w1 = 9.0 - 20 * (eps - 0.3)
    ref = np.where(eps >= 0.1, np.minimum(w0, w1), w0)
    # the forward branch is piecewise linear between its samples (spacing 0.05)
    e0, W0 = c.branch_curve(0)
    ref = np.where(eps >= 0.1, np.minimum(np.interp(eps, e0, W0), w1), np.interp(eps, e0, W0))
    assert np.allclose(W, ref, rtol=1e-12), (W, ref)
    assert W[-1] == pytest.approx(9.0)
