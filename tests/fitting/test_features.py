"""Features of sampled energy curves: closed forms, kinks, monostable curves, noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from fitting import DoubleWell
from fitting.features import CurveFeatures, energy_features

PAPER = DoubleWell((585000.0, -3677630.0, 6041910.0))  # Fig. 3 quartic [Pa]


@pytest.mark.parametrize("n", [145, 146])  # a sample at the extremum or not
def test_features_of_sampled_quartic_match_closed_form(n):
    e = np.linspace(0.0, 0.36, n)
    f = energy_features(e, 3.0 * PAPER.chi(e))
    g = PAPER.features
    assert f.bistable
    # local cubic through 5 samples of a quartic, h = 2.5e-3: error O(h^2) * c4/c2 ~ 1e-6
    assert abs(f.eps_b - g.eps_b) < 1e-5, f"eps_b {f.eps_b} vs {g.eps_b}"
    assert abs(f.eps_s - g.eps_s) < 1e-5, f"eps_s {f.eps_s} vs {g.eps_s}"
    assert f.W_b / 3 == pytest.approx(g.chi_b, rel=1e-5)
    assert f.W_s / 3 == pytest.approx(g.chi_s, rel=1e-5)
    assert f.barrier / 3 == pytest.approx(g.barrier, rel=1e-5)
    assert f.barrier_closed == pytest.approx(f.W_b)
    # W'' from a local cubic: O(h) error, h = 2.5e-3 against W'' ~ 7.6e6
    assert f.stiffness_open / 3 == pytest.approx(float(PAPER.d2chi(g.eps_s)), rel=2e-3)
    assert not f.barrier_kink
    assert f.n_wells == 1


def test_extrema_are_interpolated_not_nearest_sample():
    e = np.linspace(0.0, 0.36, 37)  # h = 0.01: nearest sample is up to 5e-3 away
    f = energy_features(e, 3.0 * PAPER.chi(e))
    g = PAPER.features
    nearest_b = np.min(np.abs(e - g.eps_b))
    assert abs(f.eps_b - g.eps_b) < 0.1 * nearest_b, f"eps_b error {f.eps_b - g.eps_b}"
    assert abs(f.eps_s - g.eps_s) < 1e-4, f"eps_s error {f.eps_s - g.eps_s}"


@pytest.mark.parametrize("n", [37, 50, 91])
def test_kinked_lower_envelope_of_two_branches(n):
    e = np.linspace(0.0, 0.36, n)
    closed = 1.0e5 * e**2  # closed branch [Pa]
    opened = 40.0 + 3.0e4 * (e - 0.28) ** 2  # open branch with its well at 0.28
    f = energy_features(e, np.minimum(closed, opened))
    x = brentq(lambda t: 1.0e5 * t**2 - 40.0 - 3.0e4 * (t - 0.28) ** 2, 0.01, 0.28)
    assert f.bistable
    assert f.barrier_kink
    # both branches are quadratics: the one-sided quadratics are exact
    assert abs(f.eps_b - x) < 1e-10, f"kink at {f.eps_b}, crossing at {x}"
    assert f.W_b == pytest.approx(1.0e5 * x**2, rel=1e-10)
    assert f.eps_s == pytest.approx(0.28, abs=1e-10)
    assert f.W_s == pytest.approx(40.0, rel=1e-10)
    assert f.stiffness_past == pytest.approx(6.0e4, rel=1e-8)


def test_monostable_curve_is_reported_as_monostable():
    e = np.linspace(0.0, 0.5, 51)
    f = energy_features(e, 1.4e5 * e**2)  # a mechanism: hinge bending only
    assert not f.bistable
    assert np.isnan(f.eps_s)
    assert np.isnan(f.barrier)
    assert "no maximum" in f.reason


def test_curve_ending_before_the_open_well_is_not_a_fake_well():
    e = np.linspace(0.0, 0.25, 51)  # stops between eps_b = 0.168 and eps_s = 0.289
    f = energy_features(e, 3.0 * PAPER.chi(e))
    assert not f.bistable, f
    assert "not resolved" in f.reason


def test_shoulder_without_second_minimum_is_monostable():
    dw = DoubleWell((585000.0, -3677630.0, 6041910.0 * 1.2), allow_monostable=True)
    assert not dw.bistable
    e = np.linspace(0.0, 0.4, 81)
    assert not energy_features(e, 3.0 * dw.chi(e)).bistable


def test_small_noise_does_not_create_wells():
    rng = np.random.default_rng(0)
    e = np.linspace(0.0, 0.5, 101)
    W = 1.4e5 * e**2 + rng.normal(0.0, 1e-3, e.size)  # noise 1e-3 Pa on 3.5e4 Pa
    f = energy_features(e, W, min_depth=1e-2)
    assert not f.bistable, f


def test_unsorted_input_and_round_trip():
    e = np.linspace(0.0, 0.36, 73)
    perm = np.random.default_rng(1).permutation(e.size)
    f = energy_features(e[perm], 3.0 * PAPER.chi(e[perm]))
    g = energy_features(e, 3.0 * PAPER.chi(e))
    assert f == g
    assert CurveFeatures.from_dict(f.to_dict()) == f
    mono = energy_features(e, e**2)
    back = CurveFeatures.from_dict(mono.to_dict())
    assert back.reason == mono.reason
    assert not back.bistable


def test_bad_input_raises():
    with pytest.raises(ValueError, match="same length"):
        energy_features([0.0, 0.1], [0.0])
    with pytest.raises(ValueError, match="at least 4"):
        energy_features([0.0, 0.1, 0.2], [0.0, 1.0, 2.0])


def test_noisy_samples_give_close_features_and_no_false_kink():
    g = PAPER.features
    e = np.linspace(0.0, 0.36, 73)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        W = 3.0 * PAPER.chi(e) + rng.normal(0.0, 1.0, e.size)  # 1 Pa on W_b = 1.2e4 Pa
        f = energy_features(e, W)
        assert f.bistable
        assert not f.barrier_kink, f"seed {seed}: smooth barrier taken for a kink"
        # observed scatter ~3e-4 in strain, ~0.5 Pa in chi (50 seeds); 3x margin
        assert abs(f.eps_b - g.eps_b) < 1e-3, f"seed {seed}: eps_b {f.eps_b}"
        assert abs(f.eps_s - g.eps_s) < 1e-3, f"seed {seed}: eps_s {f.eps_s}"
        assert abs(f.W_s / 3 - g.chi_s) < 1.5, f"seed {seed}: chi_s {f.W_s / 3}"


def test_curve_features_of_an_energy_curve():
    curve_mod = pytest.importorskip("cellfea.curve")
    material_mod = pytest.importorskip("cellfea.materials.material")
    from fitting.features import curve_features

    e_f = np.linspace(0.0, 0.30, 61)  # closed branch up to its fold
    e_b = np.linspace(0.34, 0.0, 69)  # open branch swept back, other strains
    eps = np.concatenate([e_f, e_b])
    W = np.concatenate([1.0e5 * e_f**2, 40.0 + 3.0e4 * (e_b - 0.28) ** 2])
    n = eps.size
    curve = curve_mod.EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((n, 2, 2)),
        branch=np.repeat([0, 1], [e_f.size, e_b.size]),
        material=material_mod.Material.latex(),
    )
    f = curve_features(curve)
    x = brentq(lambda t: 1.0e5 * t**2 - 40.0 - 3.0e4 * (t - 0.28) ** 2, 0.01, 0.28)
    assert f.bistable
    assert f.barrier_kink
    # lower_envelope interpolates each branch linearly: kink located to O(h^2) = 2.5e-5
    assert abs(f.eps_b - x) < 1e-4, f"kink at {f.eps_b}, crossing at {x}"
    assert f.eps_s == pytest.approx(0.28, abs=1e-3)
    assert f.W_s == pytest.approx(40.0, abs=0.1)


@pytest.mark.parametrize("n", [35, 69, 137])
def test_shallow_kinked_well_like_the_fea_cell(n):
    """Branches crossing 1.2 Pa above an open well of 51.2 Pa at 0.28.

    The curve is that of the unnotched cell (docs/cell_design.md, "The first FEA").
    """
    e = np.linspace(0.0, 0.34, n)
    k_closed = 52.4 / 0.268**2  # closed branch through (0.268, 52.4 Pa)
    k_open = 2.0 * 1.2 / 0.012**2  # open branch: 51.2 Pa at 0.28, 52.4 Pa at 0.268
    W = np.minimum(k_closed * e**2, 51.2 + 0.5 * k_open * (e - 0.28) ** 2)
    f = energy_features(e, W)
    assert f.barrier_kink
    # both branches are quadratics: the one-sided fits are exact wherever they are pure
    assert f.eps_b == pytest.approx(0.268, abs=1e-9)
    assert f.W_b == pytest.approx(52.4, rel=1e-9)
    # coarsest sampling (h = 0.01): the cubic around the open well straddles the kink
    assert f.barrier == pytest.approx(1.2, abs=0.35 if n == 35 else 1e-6)


def test_branch_crossings_locate_the_kink():
    from fitting.features import branch_crossings

    k_closed, k_open = 52.4 / 0.268**2, 2.0 * 1.2 / 0.012**2
    ef = np.linspace(0.0, 0.30, 61)
    eb = np.linspace(0.34, 0.0, 57)  # other strains than the forward sweep
    x = branch_crossings([(ef, k_closed * ef**2), (eb, 51.2 + 0.5 * k_open * (eb - 0.28) ** 2)])
    assert len(x) == 1
    assert x[0][0] == pytest.approx(0.268, abs=1e-12)
    assert x[0][1] == pytest.approx(52.4, rel=1e-12)


# The notched default cell's first FEA (docs/cell_design.md): closed branch to its fold,
# open branch relaxed from the rigid open state (latex, coarse P2 mesh) [eps, W in Pa]
CLOSED = ([0.0, 0.05, 0.155, 0.252, 0.295, 0.3157], [0.0, 1.32, 14.75, 48.47, 75.0, 88.3])
OPENED = (
    [0.0, 0.10, 0.20, 0.25, 0.27, 0.28, 0.29, 0.30, 0.31, 0.32, 0.34],
    [311.0, 217.1, 124.1, 92.5, 84.9, 82.5, 81.2, 81.4, 83.4, 88.0, 114.6],
)


def test_open_well_hidden_under_the_envelope_is_reported():
    from fitting.features import branch_features

    bf = branch_features({0: CLOSED, 1: OPENED})
    assert set(bf.branch_minima) == {1}
    e_s, W_s = bf.branch_minima[1]
    # local cubic through 0.27 ... 0.31 (h = 0.01): between the tabulated 0.29 and 0.30
    assert 0.285 < e_s < 0.30, e_s
    assert 80.5 < W_s < 81.2, W_s
    assert len(bf.crossings) == 1
    assert 0.30 < bf.crossings[0][0] < 0.31  # crosses right of the open minimum
    assert bf.hidden_open_well
    assert bf.branch_ends[0] == (0.0, 0.3157)


def test_curve_features_says_why_the_envelope_is_monostable():
    curve_mod = pytest.importorskip("cellfea.curve")
    material_mod = pytest.importorskip("cellfea.materials.material")
    from fitting.features import curve_features

    eps = np.concatenate([CLOSED[0], OPENED[0][::-1]])
    W = np.concatenate([CLOSED[1], OPENED[1][::-1]])
    n = eps.size
    curve = curve_mod.EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((n, 2, 2)),
        branch=np.repeat([0, 1], [len(CLOSED[0]), len(OPENED[0])]),
        material=material_mod.Material.latex(),
    )
    f = curve_features(curve)
    assert not f.bistable
    assert "hidden under the lower envelope" in f.reason


def test_branch_features_cut_each_sweep_at_its_first_switch():
    # forward: closed branch W = 100 e^2 up to its fold at 0.29, then (after the switch)
    # the open branch W = 5 + 400 (e - 0.27)^2 to 0.34; backward: the open branch down
    # to 0.19, where it snaps back onto the closed branch (low W down to 0.15). The open
    # well is the backward sweep's minimum before that snap (0.27, 5 Pa), not the
    # closed-branch tail (W(0.15) = 2.25 Pa), and the fold is the last point before the
    # forward switch.
    pytest.importorskip("cellfea.curve")
    from cellfea.curve import EnergyCurve
    from cellfea.materials.material import Material
    from fitting.features import curve_branch_features

    closed = lambda e: 100.0 * e**2  # noqa: E731
    opened = lambda e: 5.0 + 400.0 * (e - 0.27) ** 2  # noqa: E731
    e_f1 = np.linspace(0.0, 0.29, 30)
    e_f2 = np.linspace(0.295, 0.34, 6)
    e_b1 = np.linspace(0.335, 0.19, 30)
    e_b2 = np.linspace(0.185, 0.15, 5)
    eps = np.concatenate([e_f1, e_f2, e_b1, e_b2])
    W = np.concatenate([closed(e_f1), opened(e_f2), opened(e_b1), closed(e_b2)])
    branch = np.r_[np.zeros(36, int), np.ones(35, int)]
    switch = np.zeros(eps.size, bool)
    switch[30] = True  # the fold's snap
    switch[66] = True  # the snap back
    curve = EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((eps.size, 2, 2)),
        branch=branch,
        branch_switch=switch,
        material=Material.latex(),
    )
    bf = curve_branch_features(curve)
    e_open, W_open = bf.branch_minima[1]
    assert e_open == pytest.approx(0.27, abs=0.01)
    assert W_open == pytest.approx(5.0, abs=0.05)


def test_a_backward_sweep_cut_off_below_the_closed_branch_is_not_a_well():
    # a monotone closed branch W = 400 e^2 and an open branch (swept back from 0.34,
    # stopped at eps_min_backward = 0.15) lying below it there: the envelope steps down
    # at 0.15, which curve_features must not report as an open well
    pytest.importorskip("cellfea.curve")
    from cellfea.curve import EnergyCurve
    from cellfea.materials.material import Material
    from fitting.features import curve_features

    e0 = np.linspace(0.0, 0.34, 40)
    e1 = np.linspace(0.34, 0.15, 25)
    eps = np.concatenate([e0, e1])
    W = np.concatenate([400.0 * e0**2, 2.0 + 300.0 * (e1 - 0.1) ** 2])
    branch = np.r_[np.zeros(e0.size, int), np.ones(e1.size, int)]
    curve = EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((eps.size, 2, 2)),
        branch=branch,
        branch_switch=np.zeros(eps.size, bool),
        material=Material.latex(),
    )
    f = curve_features(curve)
    assert not f.bistable
    assert "cut off" in f.reason
    # the shared test (design-map points use it too): only a "well" at the cut is one
    from fitting.features import cut_off_well

    assert "branch 1 was cut off" in cut_off_well(curve, 0.15)
    assert cut_off_well(curve, 0.25) == ""


def test_a_contact_dip_beside_the_open_well_is_noise():
    """A contact event 0.005 left of the open well leaves a dip, not a second well.

    As in the FEA of the default cell (P2, h_hinge 0.6 c): on the way down the open branch
    drops by about 0.02 Pa at 0.2642 and then rises faster; the sample there is a local
    minimum 0.006 Pa below its neighbour.
    """
    pytest.importorskip("cellfea.curve")
    from cellfea.curve import EnergyCurve
    from cellfea.materials.material import Material
    from fitting.features import curve_features, envelope_min_depth

    e0 = np.linspace(0.0, 0.29, 34)
    e1 = np.union1d(np.linspace(0.22, 0.35, 53), [0.2639, 0.2642, 0.2646])[::-1]
    W0 = 250.0 * e0**2
    W1 = 8.9 + 3.0e3 * (e1 - 0.269) ** 2
    W1 = np.where(e1 < 0.2643, W1 - 0.02 + 30.0 * (0.2643 - e1), W1)
    eps = np.concatenate([e0, e1])
    W = np.concatenate([W0, W1])
    curve = EnergyCurve(
        eps_vol=eps,
        W=W,
        P=np.zeros((eps.size, 2, 2)),
        branch=np.r_[np.zeros(e0.size, int), np.ones(e1.size, int)],
        material=Material.latex(),
    )
    # without the floor the dip at 0.264 is the first minimum past the barrier
    _, Wenv = curve.lower_envelope()
    assert curve_features(curve, min_depth=0.0).eps_s < 0.266
    f = curve_features(curve)
    assert f.bistable
    assert f.eps_s == pytest.approx(0.269, abs=2e-4)
    assert 0.013 < envelope_min_depth(Wenv) < 0.2 * (f.W_b - f.W_s)
