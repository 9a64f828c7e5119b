from __future__ import annotations

import numpy as np
import pytest
from testmeshes import layer_cell, slit_cell

from cellfea.fe.contact import contact_forces, prepare_contact
from cellfea.materials.material import Material
from cellfea.solver.solve import CellProblem, SolverOptions, solve_cell


def _setup(mesh):
    prob = CellProblem(mesh, Material.latex(), SolverOptions(order=2))
    return prob, prob.X


def _full(cf, n):
    g = np.zeros((2, n))
    for a in range(3):
        np.add.at(g.T, cf.nodes[a], cf.grad[:, a].T)
    return g


def _pushed(X, dy, y_cut, rng, noise=2e-3):
    x = X.copy()
    x[1, X[1] > y_cut] -= dy
    return x + noise * rng.standard_normal(X.shape)


@pytest.mark.parametrize("builder", ["slit", "layer"])
def test_gradient_and_hessian_by_finite_differences(builder, nine_images):
    rng = np.random.default_rng(0)
    if builder == "slit":
        mesh = slit_cell(8)
        prob, X = _setup(mesh)
        x = _pushed(X, 0.14, 0.55, rng)  # gap 0.125: penetration about 0.015
        Fbar = np.eye(2)
    else:
        mesh = layer_cell(8)
        prob, X = _setup(mesh)
        Fbar = 0.9 * np.eye(2)
        x = Fbar @ X
        x[1] += 0.15 * (X[1] - 0.125)  # the layer grows into its image: penetration 0.019
        x += 2e-3 * rng.standard_normal(X.shape)
    surfaces = nine_images(prob.surfaces, mesh.lattice)
    cf = contact_forces(surfaces, X, x, Fbar, prob.kappa, prob.gap_max)
    assert cf.n_active > 4
    assert cf.max_penetration > 1e-3
    n = X.shape[1]
    g = _full(cf, n)
    nodes = np.unique(cf.nodes)
    h = 1e-7
    for node in nodes[:: max(1, nodes.size // 12)]:
        for i in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, node] += h
            xm[i, node] -= h
            cfp = contact_forces(surfaces, X, xp, Fbar, prob.kappa, prob.gap_max)
            cfm = contact_forces(surfaces, X, xm, Fbar, prob.kappa, prob.gap_max)
            fd = (cfp.energy - cfm.energy) / (2 * h)
            # central differences of a C1, piecewise smooth energy: rtol 1e-6 of the force scale
            scale = np.max(np.abs(g))
            assert abs(fd - g[i, node]) < 1e-6 * scale, (node, i, fd, g[i, node])
            # Hessian column by differences of the gradient
            Hfd = (_full(cfp, n) - _full(cfm, n)) / (2 * h)
            Hcol = np.zeros((2, n))
            for a in range(3):
                for b in range(3):
                    m = cf.nodes[b] == node
                    np.add.at(Hcol.T, cf.nodes[a][m], cf.hess[:, a, i, b][:, m].T)
            hs = np.max(np.abs(cf.hess))
            assert np.max(np.abs(Hfd - Hcol)) < 1e-5 * hs, np.max(np.abs(Hfd - Hcol)) / hs


def test_homogenised_contact_stress_is_dPi_dFbar(nine_images):
    mesh = layer_cell(8)
    prob, X = _setup(mesh)
    surfaces = nine_images(prob.surfaces, mesh.lattice)
    rng = np.random.default_rng(1)
    w = 0.15 * (X[1] - 0.125) * np.array([[0.0], [1.0]]) + 1e-3 * rng.standard_normal(X.shape)
    Fb = 0.9 * np.eye(2) + np.array([[0.0, 0.01], [0.0, 0.0]])

    def energy(F):
        return contact_forces(surfaces, X, F @ X + w, F, prob.kappa, prob.gap_max).energy

    D = contact_forces(surfaces, X, Fb @ X + w, Fb, prob.kappa, prob.gap_max).dPi_dFbar()
    h = 1e-7
    for i in range(2):
        for J in range(2):
            dF = np.zeros((2, 2))
            dF[i, J] = h
            fd = (energy(Fb + dF) - energy(Fb - dF)) / (2 * h)
            assert abs(fd - D[i, J]) < 1e-6 * np.max(np.abs(D)), (i, J, fd, D[i, J])


def test_no_contact_in_reference_state(nine_images):
    for mesh in (slit_cell(8), layer_cell(8)):
        prob, X = _setup(mesh)
        surfaces = nine_images(prob.surfaces, mesh.lattice)
        cf = contact_forces(surfaces, X, X, np.eye(2), prob.kappa, prob.gap_max)
        assert cf.n_active == 0
        assert cf.energy == 0.0
        assert cf.max_penetration == 0.0


def test_faces_are_oriented_and_weighted():
    mesh = slit_cell(8)
    prob, X = _setup(mesh)
    (surf,) = prepare_contact(mesh, prob.sk_mesh, 2)
    for side in surf.sides:
        # Simpson weights sum to the face length (0.5)
        assert np.isclose(side.weights.sum(), 0.5, rtol=1e-12)
        # every master segment has the solid on its left: its outward normal points into the slit
        a, b = X[:, side.segments[0]], X[:, side.segments[1]]
        t = b - a
        n = np.stack([t[1], -t[0]])
        mid_y = 0.5 * (a[1] + b[1])
        into_slit = np.sign(0.5625 - mid_y)  # slit centre at y = 9/16
        assert np.all(np.sign(n[1]) == into_slit)


def test_layer_compression_stays_closed():
    # a layer cut across the cell: under compression it meets its own image below across
    # the seam; penalty contact keeps the penetration a small fraction of the gap
    mesh = layer_cell(4)
    gap = mesh.meta["gap"]
    curve = solve_cell(
        mesh,
        Material.latex(),
        0.02,
        backward=True,
        eps_min_backward=-0.35,
        options=SolverOptions(penalty=100.0),
    )
    closed = curve.eps_vol < -0.3
    assert np.any(closed)
    assert np.all(curve.penetration[closed] > 0), "contact never became active"
    assert np.max(curve.penetration) < 0.01 * gap, np.max(curve.penetration)
    # the layer carries compression through the contact: P_yy < 0
    assert np.all(curve.P[closed, 1, 1] < 0)


def _two_segment_side():
    """A master face 0 -> 1 -> 2 (two segments) with slave node 3, unit weight."""
    from cellfea.fe.contact_search import ContactSide

    return ContactSide(
        slaves=np.array([3]),
        weights=np.array([1.0]),
        segments=np.array([[0, 1], [1, 2]]),
        shift=np.zeros(2),
    )


def test_no_contact_past_a_free_end_even_near_another_vertex():
    # master face 0 -> 1 -> 2 along +x, solid on its left (y > 0), node 0 a free end. A
    # slave past the free end (x < 0) is not in contact beyond END_FADE segments; closer,
    # the face line's contact fades out (C1). Masking the end segment and measuring to the next
    # one gave g = -|x_s - X_1| (here about -1.5, inside gap_max = 2): an energy that jumped
    # on and off as |x_s - X_1| crossed gap_max.
    from cellfea.fe.contact_search import ContactSurface

    side = _two_segment_side()
    surf = (ContactSurface("t", (side,)),)
    X = np.array([[0.0, 1.0, 2.0, -0.5], [0.0, 0.0, 0.0, 0.3]])

    def energy(xs: float) -> float:
        x = X.copy()
        x[0, 3] = xs
        return contact_forces(surf, X, x, np.eye(2), 1.0, 2.0).energy

    from cellfea.fe.contact_kernels import END_FADE

    for xs in np.linspace(-0.9, -END_FADE, 5):
        assert energy(xs) == 0.0, f"slave at x = {xs:.3f} in contact: energy {energy(xs):.3g}"
    # on the face (0 < xi < 1) the node is in contact, with g = -0.3
    assert energy(0.5) == pytest.approx(0.5 * 0.3**2, rel=1e-12)
    # past the end the energy falls smoothly from the face's value to 0 at -END_FADE
    xs = np.linspace(-END_FADE, 0.0, 51)
    e = np.array([energy(v) for v in xs])
    assert np.all(np.diff(e) >= 0.0), "not monotone past the free end"
    assert e[-1] == pytest.approx(0.5 * 0.3**2, rel=1e-9)
    assert np.max(np.abs(np.diff(e))) < 0.1 * 0.5 * 0.3**2, "jump past the free end"


def test_contact_past_a_free_end_by_finite_differences():
    from cellfea.fe.contact_search import ContactSurface

    side = _two_segment_side()
    surf = (ContactSurface("t", (side,)),)
    X = np.array([[0.0, 1.0, 2.0, -0.07], [0.0, 0.0, 0.0, 0.05]])
    x = X + 1e-3 * np.random.default_rng(0).standard_normal(X.shape)
    cf = contact_forces(surf, X, x, np.eye(2), 1.0, 2.0)
    assert cf.n_active == 1

    def grad(x):
        return _full(contact_forces(surf, X, x, np.eye(2), 1.0, 2.0), 4)

    g = grad(x)
    H = cf.hess[..., 0]  # (2, 3, 2, 3): slave 3, segment 0 -> 1
    h = 1e-6
    for n in range(4):
        for i in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, n] += h
            xm[i, n] -= h
            e_p = contact_forces(surf, X, xp, np.eye(2), 1.0, 2.0).energy
            e_m = contact_forces(surf, X, xm, np.eye(2), 1.0, 2.0).energy
            assert (e_p - e_m) / (2 * h) == pytest.approx(g[i, n], abs=1e-9)
            col = (grad(xp) - grad(xm)) / (2 * h)
            if n not in cf.nodes[:, 0]:
                assert np.max(np.abs(col)) < 1e-8
                continue
            a = list(cf.nodes[:, 0]).index(n)
            np.testing.assert_allclose(col[:, cf.nodes[:, 0]], H[:, :, i, a], atol=1e-8)


def test_penalty_is_continuous_at_the_contact_window():
    # a node behind a face by more than gap_max is not in contact; the energy fades to 0
    # (C1) on the way there instead of jumping by kappa/2 w gap_max^2
    from cellfea.fe.contact_kernels import penalty

    kappa, gap_max = 7.0, 0.2
    p = np.linspace(1e-3, 1.2 * gap_max, 2001)
    phi, phi_p, phi_pp = penalty(p, kappa, gap_max)
    assert np.all(phi >= 0.0)
    assert phi[-1] == 0.0
    assert np.max(np.abs(np.diff(phi))) < 2 * kappa * gap_max * (p[1] - p[0]), "jump in phi"
    h = 1e-7
    for f, df in ((0, phi_p), (1, phi_pp)):
        fd = (penalty(p + h, kappa, gap_max)[f] - penalty(p - h, kappa, gap_max)[f]) / (2 * h)
        far = (np.abs(p - gap_max / 2) > 1e-5) & (np.abs(p - gap_max) > 1e-5)
        np.testing.assert_allclose(fd[far], df[far], rtol=1e-6, atol=1e-6 * kappa)
    # the real-contact range is the plain quadratic penalty
    small = p < gap_max / 2
    np.testing.assert_allclose(phi[small], 0.5 * kappa * p[small] ** 2, rtol=1e-14)


def test_side_at_a_sharp_vertex_does_not_depend_on_the_segment():
    # face (-1, 0) -> (0, 0) -> (-1, 0.2), solid on the left: a thin wedge pointing to -x.
    # A node at x > 0 is closest to the vertex (0, 0) for both segments, and outside. The
    # first segment's own normal calls it inside, the second's outside; the tie between the
    # two (equal distances) switched a contact of g = -|d| on and off (P1, eps 0.295 stall)
    from cellfea.fe.contact_search import ContactSurface

    side = _two_segment_side()
    surf = (ContactSurface("t", (side, side)),)
    X = np.array([[-1.0, 0.0, -1.0, 0.5], [0.0, 0.0, 0.2, 0.04]])
    for dy in np.linspace(-0.03, 0.03, 7):
        x = X.copy()
        x[1, 3] += dy
        cf = contact_forces(surf, X, x, np.eye(2), 1.0, 2.0)
        assert cf.n_active == 0, f"node at y = {x[1, 3]:.3f} in contact: g = {-cf.max_penetration}"
    # inside the wedge, near its tip, it is in contact
    x = X.copy()
    x[:, 3] = (-0.2, 0.02)
    assert contact_forces(surf, X, x, np.eye(2), 1.0, 2.0).n_active == 2


@pytest.mark.parametrize("builder", ["slit", "layer"])
def test_stacked_search_equals_one_pass_at_a_time(builder, contact_one_pass, nine_images):
    rng = np.random.default_rng(2)
    mesh = slit_cell(8) if builder == "slit" else layer_cell(8)
    prob, X = _setup(mesh)
    for trial in range(6):
        if builder == "slit":
            x, Fbar = _pushed(X, 0.1 + 0.01 * trial, 0.55, rng), np.eye(2)
        else:
            Fbar = 0.9 * np.eye(2)
            x = Fbar @ X
            x[1] += 0.03 * trial * (X[1] - 0.125)
            x += 2e-3 * rng.standard_normal(X.shape)
        for surfaces in (prob.surfaces, nine_images(prob.surfaces, mesh.lattice)):
            args = (X, x, Fbar, prob.kappa, prob.gap_max)
            ref = [o for s in surfaces for side in s.sides if (o := contact_one_pass(side, *args))]
            cf = contact_forces(surfaces, X, x, Fbar, prob.kappa, prob.gap_max)
            e_only = contact_forces(
                surfaces, X, x, Fbar, prob.kappa, prob.gap_max, derivatives=False
            )
            assert cf.energy == e_only.energy == sum(o[0] for o in ref)
            assert cf.max_penetration == e_only.max_penetration
            assert cf.n_active == sum(o[2].shape[1] for o in ref)
            if ref:
                assert np.array_equal(cf.nodes, np.concatenate([o[2] for o in ref], axis=1))
                assert np.array_equal(cf.grad, np.concatenate([o[4] for o in ref], axis=2))
                assert np.array_equal(cf.hess, np.concatenate([o[5] for o in ref], axis=4))


@pytest.mark.parametrize("builder", ["slit", "layer", "pushed"])
def test_reference_exclusion_equals_the_one_pass_search(builder, contact_one_pass):
    """The slaves dropped at rest are those the per-pass search finds in contact there.

    ``pushed``: the slit cell with its upper part moved into the lower one (penetration
    about 0.015 against gap_max 0.07), as a reference state with nodes behind a face.
    """
    from cellfea.fe.contact import exclude_reference_contacts, prepare_contact

    mesh = layer_cell(8) if builder == "layer" else slit_cell(8)
    prob, X = _setup(mesh)
    if builder == "pushed":
        X = _pushed(X, 0.14, 0.55, np.random.default_rng(0))
    raw = prepare_contact(mesh, prob.sk_mesh, 2)
    kept, n_dropped = exclude_reference_contacts(raw, X, prob.gap_max)
    n_bad = 0
    for s_raw, s_kept in zip(raw, kept, strict=True):
        for side, side_k in zip(s_raw.sides, s_kept.sides, strict=True):
            hit = contact_one_pass(side, X, X, np.eye(2), 1.0, prob.gap_max)
            bad = np.isin(side.slaves, hit[2][0] if hit is not None else [])
            n_bad += int(np.count_nonzero(bad))
            assert np.array_equal(side_k.slaves, side.slaves[~bad])
            assert np.array_equal(side_k.weights, side.weights[~bad])
    assert n_dropped == n_bad
    assert (n_dropped > 0) == (builder == "pushed"), n_dropped


def test_penetration_is_measured_against_the_pairs_own_face():
    from cellfea.fe.contact_kernels import face_penetration, penalty_derivatives, penalty_energy

    # segment (0, 0) -> (1, 0), the gap g = (d_x t_y - d_y t_x) / |t| = -y: slave 0 over
    # the face, 1e-6 inside; slave 1 just past the free end at x = 1, 1e-3 across the
    # face's line: penalised along the line (faded), but beside the face, not inside it
    xs = np.array([[0.5, 1.05], [1e-6, 1e-3]])
    v1 = np.zeros((2, 2))
    v2 = np.array([[1.0, 1.0], [0.0, 0.0]])
    fd = np.array([False, True])
    w = np.ones(2)
    e, pen, _, _ = penalty_derivatives(xs, v1, v2, fd, w, 1e6, 1e-2)
    e2, pen2 = penalty_energy(xs, v1, v2, fd, w, 1e6, 1e-2)
    assert pen == pytest.approx(1e-6, rel=1e-9)
    assert pen2 == pen
    assert e == pytest.approx(e2, rel=1e-12)
    assert e > 0.5 * 1e6 * 1e-12  # the faded pair still carries its energy
    # only faded pairs: nothing penetrates its own face
    assert face_penetration(np.array([-1e-3]), np.array([True])) == 0.0


def test_the_kept_search_follows_the_configuration():
    """CellProblem reuses the last contact search only for the same (q, Fbar).

    A layer cell compressed into contact across its seam (the sweep's last state) and a
    state of the same sweep without contact: evaluations in any order, energy first or
    not, equal those of a fresh problem bitwise, and the contact set of one state never
    carries into the other.
    """
    mesh = layer_cell(4)
    opts = SolverOptions(penalty=100.0)
    pts = []
    solve_cell(
        mesh,
        Material.latex(),
        0.02,
        backward=True,
        eps_min_backward=-0.34,
        options=opts,
        on_point=pts.append,
    )
    touching, free = pts[-1], next(p for p in pts if p.ev.n_contacts == 0)
    assert touching.ev.n_contacts > 0
    prob = CellProblem(mesh, Material.latex(), opts)
    dq = 1e-9 * np.ones(prob.n_dofs)
    states = [
        (touching.q, touching.eps),
        (free.q, free.eps),
        (touching.q + dq, touching.eps),
        (touching.q, touching.eps),
        (touching.q, free.eps),
    ]
    fresh = [CellProblem(mesh, Material.latex(), opts).evaluate(q, e) for q, e in states]
    assert [ev.n_contacts > 0 for ev in fresh] == [True, False, True, True, False]
    for (q, e), ref in zip(states, fresh, strict=True):
        Pi, _ = prob.energy(q, e)
        ev = prob.evaluate(q, e)
        assert Pi == ref.Pi == ev.Pi
        assert ev.n_contacts == ref.n_contacts
        assert np.array_equal(ev.r, ref.r)
        assert np.array_equal(ev.parts[3], ref.parts[3])
