"""The verdict of an elastoplastic cell (fitting.plastic): the rest state after the snap."""

from __future__ import annotations

import numpy as np
import pytest

from cellfea.curve import EnergyCurve
from cellfea.materials.material import Material
from cellfea.materials.plasticity import J2Material
from fitting.features import curve_features
from fitting.plastic import PlasticReason, plastic_verdict
from pipelines.cell import verdict_line


def _curve(closing_dissipates: bool = False, snap: bool = True, unload: bool = True,
           material=None) -> EnergyCurve:
    """Loading 0 -> 0.3 (a smooth maximum at 0.25, a snap at 0.27), unloading 0.3 -> 0.2.

    The unloading work ``W = D0 + k (e - 0.28)^2`` rests at 0.28; below it closing
    dissipates (``D`` grows) or stores (``D`` constant).
    """
    e0 = np.linspace(0.0, 0.3, 31)
    W0 = 1e3 * (e0**2 - 1.6 * np.maximum(e0 - 0.2, 0.0) ** 2)  # loading work, rising
    sw0 = np.zeros(e0.size, dtype=bool)
    if snap:
        k = int(np.searchsorted(e0, 0.27))
        W0[k:] -= 10.0
        sw0[k] = True
    D0 = 0.9 * W0
    e1 = np.linspace(0.3, 0.2, 21)
    W1 = W0[-1] - 20.0 + 4e4 * (e1 - 0.28) ** 2
    tr1 = 8e4 * (e1 - 0.28)
    D1 = np.full(e1.size, D0[-1])
    if closing_dissipates:
        D1 = D1 + np.where(e1 < 0.28, 0.9 * (W1 - W1.min()), 0.0)
    e = np.concatenate([e0, e1] if unload else [e0])
    W = np.concatenate([W0, W1] if unload else [W0])
    D = np.concatenate([D0, D1] if unload else [D0])
    tr = np.concatenate([np.gradient(W0, e0), tr1] if unload else [np.gradient(W0, e0)])
    branch = np.concatenate([np.zeros(e0.size), np.ones(e1.size)] if unload
                            else [np.zeros(e0.size)]).astype(np.int64)
    P = np.zeros((e.size, 2, 2))
    P[:, 0, 0] = P[:, 1, 1] = tr / 2
    n = e.size
    return EnergyCurve(
        eps_vol=e, W=W, P=P, branch=branch,
        material=material if material is not None else J2Material.acetal(),
        branch_switch=np.concatenate([sw0, np.zeros(n - e0.size, dtype=bool)]),
        neg_pivots=np.zeros(n, dtype=np.int64),
        stored=W - D, dissipated=D,
    )  # fmt: skip


def test_an_elastic_open_well_after_the_snap_is_bistable():
    c = _curve()
    v = plastic_verdict(c, curve_features(c))
    assert v.bistable, v.reason
    assert v.reason_code is PlasticReason.NONE
    assert v.eps_snap == pytest.approx(0.27)
    assert v.eps_unload == pytest.approx(0.3)
    # the rest state: tr P = 0 between the samples at 0.285 and 0.28 (exact at 0.28)
    assert v.eps_rest == pytest.approx(0.28, abs=1e-12)
    assert v.closing_dissipation == 0.0
    assert v.W_rest == pytest.approx(v.stored_rest + v.dissipated_rest, rel=1e-12)
    line = verdict_line(None, "acetal", v)
    assert line.startswith("samm cell (acetal): BISTABLE (elastoplastic): ")
    assert v.to_dict()["reason_code"] == ""


def test_a_plastically_set_open_state_is_not_a_well():
    c = _curve(closing_dissipates=True)
    v = plastic_verdict(c)
    assert not v.bistable
    assert v.reason_code is PlasticReason.SET_OPEN
    assert v.eps_rest == pytest.approx(0.28, abs=1e-12)
    assert v.closing_dissipation > 0.5
    assert "plastically set" in v.reason
    assert "NOT BISTABLE (elastoplastic)" in verdict_line(None, "acetal", v)


def test_a_work_dip_without_a_snap_is_reported_as_a_dip():
    # the loading work has a maximum and a minimum, but no snap: not bistable, whatever
    # the dip (the default cell's P2 acetal curve: a 1 % dip at 0.27-0.28, no snap)
    c = _curve(snap=False)
    e0 = c.eps_vol[c.branch == 0]
    W = c.W.copy()
    W[c.branch == 0] += np.where((e0 > 0.24) & (e0 < 0.29), -40.0 * np.sin(
        np.pi * (e0 - 0.24) / 0.05) * (e0 > 0.26), 0.0)
    c = EnergyCurve(**{**{k: getattr(c, k) for k in (
        "eps_vol", "P", "branch", "material", "branch_switch", "neg_pivots", "stored",
        "dissipated")}, "W": W})  # fmt: skip
    f = curve_features(c)
    assert f.bistable  # the loading work alone reads as a double well
    v = plastic_verdict(c, f)
    assert not v.bistable
    assert v.work_dip
    assert v.reason_code is PlasticReason.NO_SNAP
    assert v.reason.startswith("the loading work has a dip")


@pytest.mark.parametrize(("kwargs", "code"), [
    ({"unload": False}, PlasticReason.NO_UNLOADING),
])  # fmt: skip
def test_without_an_unloading_sweep_there_is_no_verdict_of_bistability(kwargs, code):
    v = plastic_verdict(_curve(**kwargs))
    assert not v.bistable
    assert v.reason_code is code


def test_an_elastic_curve_is_refused():
    with pytest.raises(ValueError, match="elastic"):
        plastic_verdict(_curve(material=Material.latex()))


def test_samm_cell_stores_the_plastic_verdict(tmp_path):
    import json

    from pipelines.cell import _plastic_verdict, _store_verdict

    c = _curve(closing_dissipates=True)
    c.save(tmp_path / "curve")
    f = curve_features(c)
    v = _plastic_verdict(c, f)
    assert _store_verdict(tmp_path / "curve.json", f, v) == "not_bistable"
    meta = json.loads((tmp_path / "curve.json").read_text())
    assert meta["plastic_verdict"]["reason_code"] == "set_open"
    assert EnergyCurve.load(tmp_path / "curve").n == c.n
    assert _plastic_verdict(_curve(material=Material.latex()), f) is None
