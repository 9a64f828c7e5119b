"""Rigid-unit kinematics: known answers (mechanism, frame, two pieces, constructed cells)."""

from __future__ import annotations

import numpy as np
import pytest

from cellfea.geom.kinematics import classify, frustration, frustration_curve, pin_residual
from cellfea.geom.pattern import (
    CutPattern,
    Hinge,
    Piece,
    bistable_supercell,
    hinge_rotations,
    place_hinges_at_poles,
    triangle_supercell,
)

SQ3 = np.sqrt(3.0)


def _rot(p, ang, c):
    z = np.exp(1j * ang)
    q = (complex(*p) - c) * z + c
    return (q.real, q.imag)


def twisted_kagome(alpha0: float, ell: float = 1.0) -> CutPattern:
    """Rotating triangles (kagome) with triangles counter-rotated by +-alpha0.

    Untwisted: U = (0, b, c), D = (b, b + (l, 0), b + (l/2, -l sqrt3/2)), lattice
    A1 = 2 l e_x, A2 = l (1, sqrt3). Twisted: U by +alpha0 and D by -alpha0 about their
    centroids, lattice scaled by cos(alpha0).
    """
    b, c = (ell, 0.0), (0.5 * ell, 0.5 * SQ3 * ell)
    U = [(0.0, 0.0), b, c]
    D = [b, (1.5 * ell, -0.5 * SQ3 * ell), (2 * ell, 0.0)]
    k = np.cos(alpha0)
    # scale the lattice and the centroids by cos(alpha0), rotate about the centroids
    cu, cd = np.mean([complex(*p) for p in U]), np.mean([complex(*p) for p in D])
    Ut = [
        _rot(((p[0] - cu.real) + k * cu.real, (p[1] - cu.imag) + k * cu.imag), alpha0, k * cu)
        for p in U
    ]
    Dt = [
        _rot(((p[0] - cd.real) + k * cd.real, (p[1] - cd.imag) + k * cd.imag), -alpha0, k * cd)
        for p in D
    ]
    lattice = ((2 * ell * k, ell * k), (0.0, SQ3 * ell * k))
    hinges = (
        Hinge("b", 0, 1, Ut[1], (0, 0)),
        Hinge("a", 0, 1, Ut[0], (-1, 0)),
        Hinge("c", 0, 1, Ut[2], (-1, 1)),
    )
    pat = CutPattern(lattice, (Piece("U", tuple(Ut)), Piece("D", tuple(Dt))), hinges)
    # the images must coincide in the reference state
    r = pin_residual(pat, 1.0, np.zeros(2), np.zeros(2))
    assert np.abs(r).max() < 1e-12, f"twisted kagome built wrong: {r}"
    return pat


def test_rotating_triangles_follow_closed_form():
    alpha0 = np.deg2rad(20.0)
    pat = twisted_kagome(alpha0)
    assert classify(pat).kind == "mechanism"
    eps = np.linspace(0.0, -0.15, 16)
    g, states = frustration_curve(pat, eps)
    # a mechanism: compatible along the whole path (1e-20 ~ (1e-10 L)^2, solver tolerance)
    assert g.max() < 1e-20, f"mechanism frustrated: max g = {g.max():.3e}"
    for e, st in zip(eps, states, strict=True):
        # closed form: lattice constant 2 l cos(alpha), alpha = alpha0 + relative half-twist
        half = 0.5 * (st.theta[0] - st.theta[1])
        lhs = np.cos(alpha0 + half)
        assert lhs == pytest.approx((1 + e) * np.cos(alpha0), abs=1e-9), (
            f"eps={e}: cos(alpha0 + dtheta/2) = {lhs}"
        )


def triangulated_frame(L: float = 1.0) -> CutPattern:
    """Triangles of the tiling pinned to all neighbours at their shared corners."""
    a1, a2 = (L, 0.0), (0.5 * L, 0.5 * SQ3 * L)
    U = Piece("U", ((0.0, 0.0), a1, a2))
    D = Piece("D", (a1, (1.5 * L, 0.5 * SQ3 * L), a2))
    hinges = (
        Hinge("U-D@A1", 0, 1, a1),
        Hinge("U-D@A2", 0, 1, a2),
        Hinge("U-D'@0a", 0, 1, (0.0, 0.0), (-1, 0)),
        Hinge("U-D'@0b", 0, 1, (0.0, 0.0), (0, -1)),
        Hinge("U-D'@0c", 0, 1, (0.0, 0.0), (-1, -1)),
        Hinge("U-U'@A1", 0, 0, a1, (1, 0)),
    )
    return CutPattern(((L, 0.5 * L), (0.0, 0.5 * SQ3 * L)), (U, D), hinges)


def test_triangulated_frame_is_rigid():
    pat = triangulated_frame()
    c = classify(pat)
    assert c.kind == "frame", c
    eps = np.array([0.0, 0.02, 0.1, 0.3])
    g, _ = frustration_curve(pat, eps)
    assert g[0] < 1e-24, f"closed state frustrated: {g[0]:.3e}"
    # rigid: mismatch grows like eps^2 (stretching the bars), never returns to zero
    assert np.all(g[1:] > 1e-5 * eps[1:] ** 2), f"g = {g}"
    ratio = g[2] / g[1]
    assert ratio == pytest.approx(25.0, rel=0.05), f"g(0.1)/g(0.02) = {ratio:.3f}, not ~25"


@pytest.mark.parametrize("seed", range(6))
def test_two_piece_cells_are_never_bistable(seed):
    rng = np.random.default_rng(seed)
    # primitive cell of the tiling: U, D and their three shared edges
    a1, a2 = np.array([1.0, 0.0]), np.array([0.5, 0.5 * SQ3])
    U = Piece("U", ((0.0, 0.0), tuple(a1), tuple(a2)))
    D = Piece("D", (tuple(a1), tuple(a1 + a2), tuple(a2)))
    edges = [  # (start, end, shift of D)
        (a1, a2, (0, 0)),
        (np.zeros(2), a1, (0, -1)),
        (a2, np.zeros(2), (-1, 0)),
    ]
    n_h = int(rng.integers(2, 5))
    hinges = []
    for i in range(n_h):
        p0, p1, sh = edges[i % 3]
        f = rng.uniform(0.05, 0.95)
        off = rng.normal(scale=0.05, size=2)  # offset hinges (not on the edge line)
        hinges.append(Hinge(f"h{i}", 0, 1, tuple(p0 + f * (p1 - p0) + off), sh))
    pat = CutPattern(((1.0, 0.5), (0.0, 0.5 * SQ3)), (U, D), tuple(hinges))
    c = classify(pat)
    assert c.kind in ("frame", "mechanism"), f"two-piece cell classified {c.kind}"
    # independent numerical check: no isolated compatible state for eps in (0.03, 0.5]
    eps = np.linspace(0.03, 0.5, 12)
    g, _ = frustration_curve(pat, eps, n_starts=6)
    if c.kind == "frame":
        assert g.min() > 1e-12, f"frame with a compatible state: g = {g}"
    else:
        zero = g < 1e-20
        assert zero.sum() != 1, f"isolated zero of g in a 'mechanism': {g}"


@pytest.mark.parametrize("seed", range(4))
def test_constructed_second_state_is_found_again(seed):
    rng = np.random.default_rng(100 + seed)
    lam_s = rng.uniform(1.15, 1.4)
    theta = rng.uniform(-1.2, 1.2, 4)
    pat, w = place_hinges_at_poles(triangle_supercell(1.0), lam_s, theta)
    r = pin_residual(pat, lam_s, theta, w)
    assert np.abs(r).max() < 1e-12, f"prescribed open state not compatible: {r}"
    c = classify(pat)
    assert c.kind == "bistable", c
    (st,) = c.states
    assert st.eps == pytest.approx(lam_s - 1, abs=1e-10), f"eps_s {st.eps} vs {lam_s - 1}"
    dth = np.angle(np.exp(1j * (st.theta - theta)))
    assert np.abs(dth).max() < 1e-8, f"rotations differ by {dth}"
    g = frustration(pat, lam_s - 1, theta0=theta).mismatch
    assert g < 1e-20, f"g(eps_s) = {g:.3e}"


def test_default_design_reproduces_design_md():
    pat = bistable_supercell()
    fr = np.array([h.fraction for h in pat.hinges])
    # docs/cell_design.md quotes 3 digits from rotations rounded to 0.1 deg: 2e-3 covers both
    ref = np.array([0.204, 0.289, 0.414, 0.900, 0.447, 0.100])
    assert np.abs(fr - ref).max() < 2e-3, f"pin fractions {fr}"
    rot = np.abs(np.rad2deg(hinge_rotations(pat, np.array(pat.theta_open))))
    assert rot.min() == pytest.approx(51.3, abs=0.1), rot
    assert rot.max() == pytest.approx(123.1, abs=0.1), rot
    c = classify(pat)
    assert c.kind == "bistable"
    assert c.eps_states[0] == pytest.approx(0.25, abs=1e-12)
    eps = np.linspace(0.0, 0.4, 41)
    g, _ = frustration_curve(pat, eps)
    nz = (np.abs(eps) > 1e-9) & (np.abs(eps - 0.25) > 1e-9)
    assert g[~nz].max() < 1e-24, f"g at 0, 0.25: {g[~nz]}"
    assert g[nz].min() > 1e-7, f"spurious zero of g: {g[nz].min():.3e}"
    peak = eps[np.argmax(np.where(eps < 0.25, g, 0))]
    assert 0.17 <= peak <= 0.21, f"frustration peaks at eps = {peak}"


def test_search_returns_an_exact_admissible_design():
    from cellfea.geom.design_search import search_open_state

    th0 = np.deg2rad([-58.1, 47.3, -34.3, 47.3])  # near the eps_s = 0.25, g_min = 5e-5 optimum
    best = search_open_state(
        triangle_supercell(1.0),
        1.25,
        4e-5,
        f_bounds=(0.1, 0.9),
        n_samples=50,
        theta0=th0,
        maxfev=40,
    )
    assert best is not None
    fr = np.array([h.fraction for h in best.pattern.hinges])
    assert fr.min() >= 0.1 - 1e-9, fr
    assert fr.max() <= 0.9 + 1e-9, fr
    assert best.g_peak >= 4e-5
    c = classify(best.pattern)
    assert c.kind == "bistable"
    assert c.eps_states[0] == pytest.approx(0.25, abs=1e-9)
    # smaller than the default design's 123.1 deg (the price: a lower barrier)
    assert np.rad2deg(best.max_rotation) < 110.0, np.rad2deg(best.max_rotation)


def test_default_supercell_with_centred_pins_is_not_bistable():
    # the control for the default design (the "tilt 0" of the paper's motif): the same
    # four blocks with every pin at its edge's midpoint are a mechanism that only
    # contracts; under tension the frustration grows as eps^2 with no second zero, so
    # there is no open state. Only the pole positions make the cell bistable.
    from cellfea.geom.pattern import bistable_supercell, with_fractions

    base = bistable_supercell()
    centred = with_fractions(base, (0.5,) * 6)
    assert classify(centred).kind == "mechanism"
    eps = np.linspace(0.05, 0.4, 8)
    g, _ = frustration_curve(centred, eps)
    assert g.min() > 1e-4, g  # far from compatible anywhere in tension (g(0.25) ~ 1e-20)
    assert np.all(np.diff(g) > 0), g  # monotone: no near-compatible open state either
    assert classify(base).kind == "bistable"
