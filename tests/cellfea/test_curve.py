from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from testmeshes import block_cell

from cellfea.curve import EnergyCurve
from cellfea.materials.material import Material
from cellfea.solver.solve import solve_cell
from core.provenance import Provenance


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
    # forward samples 0, 0.05, .., 0.3 on 100 e^2; backward 0.3, 0.25, .., 0.1 on the line
    # 9 - 20 (e - 0.3), which touches the parabola only at 0.3 and lies above it below:
    # the envelope is the forward samples
    e_ref = np.linspace(0.0, 0.3, 7)
    assert np.allclose(eps, e_ref, rtol=0, atol=1e-15)
    assert np.allclose(W, 100 * e_ref**2, rtol=1e-12)


def test_lower_envelope_is_made_of_samples_only():
    """Offset samples of two branches near a well: no chord point shifts the minimum.

    The old envelope inserted each branch's linear interpolant at the other branch's
    strains; next to the well those chord points lie up to h^2 W''/8 above the curve.
    """
    e0 = np.arange(0.0, 0.30, 0.00875)  # forward: closed branch, then open after 0.2882
    e_c = e0[e0 <= 0.2882]
    e_open_fwd = e0[e0 > 0.2882]
    e1 = np.arange(0.35, 0.2, -0.005)  # backward: open branch
    closed = lambda e: 250.0 * e**2  # noqa: E731
    opened = lambda e: 9.0 + 1.0e4 * (e - 0.2685) ** 2  # noqa: E731
    eps = np.concatenate([e_c, e_open_fwd, e1])
    W = np.concatenate([closed(e_c), opened(e_open_fwd), opened(e1)])
    n = eps.size
    c = EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((n, 2, 2)),
        branch=np.repeat([0, 1], [e_c.size + e_open_fwd.size, e1.size]),
        material=Material.latex(),
    )
    e, w = c.lower_envelope()
    assert np.all(np.diff(e) > 0)
    samples = set(zip(np.round(eps, 12).tolist(), W.tolist(), strict=True))
    assert all((round(float(x), 12), y) in samples for x, y in zip(e, w, strict=True))
    ref = np.where(e <= 0.2882, np.minimum(closed(e), opened(e)), opened(e))
    assert np.allclose(w, ref, rtol=1e-12)
    # the well's samples all survive, the forward (closed) ones past the crossing (0.2442)
    # do not
    well = np.sort(np.concatenate([e1, e_open_fwd]))
    well = well[(well > 0.25) & (well < 0.29)]
    assert np.array_equal(e[(e > 0.25) & (e < 0.29)], well)
