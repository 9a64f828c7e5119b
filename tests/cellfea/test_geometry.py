"""CellGeometry validation and the periodic gmsh mesh of the bistable cell."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cellfea.geom.geometry import CellGeometry
from cellfea.geom.kinematics import classify
from cellfea.geom.meshing import build_cell_mesh

L = 0.027


def test_default_is_the_bistable_design():
    g = CellGeometry.default()
    assert g.L == L
    # short, thin ligaments: the paper's b = 0.1 L, c = 0.025 L hide the open well under
    # the closed branch in this cell (docs/cell_design.md)
    assert g.b == pytest.approx(0.06 * L)
    assert g.c == pytest.approx(0.01 * L)
    c = classify(g.pattern())
    assert c.kind == "bistable"
    # exact by construction: only round-off of the 12x12 pole placement
    assert c.eps_states[0] == pytest.approx(0.25, abs=1e-10), c.eps_states


def test_default_scales_with_L():
    g = CellGeometry.default(L=1.0)
    assert g.b == pytest.approx(0.06)
    assert g.a / g.L == pytest.approx(CellGeometry().a / L)


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"L": -1.0}, "L ="),
        ({"a": L}, "a ="),
        ({"a": 0.0}, "a ="),
        ({"c": 0.0}, "c ="),
        ({"c": 0.3 * L}, "c ="),
        ({"d": 0.0}, "d ="),
        ({"kerf": 0.2 * L}, "kerf ="),
        ({"b": 0.6 * L}, "b ="),
        ({"pocket": -1e-4}, "pocket ="),
        ({"notch": 45.0}, "notch ="),
        ({"fractions": (0.5,) * 5}, "fractions ="),
        ({"fractions": (0.5, 0.5, 0.5, 1.2, 0.5, 0.5)}, "fractions ="),
    ],
)
def test_bad_parameters_name_themselves(change, name):
    with pytest.raises(ValueError, match=name):
        replace(CellGeometry.default(), **change)


def test_too_long_hinge_reports_allowed_range():
    with pytest.raises(ValueError, match=r"b allowed in \(kerf, ") as err:
        replace(CellGeometry.default(), b=0.3 * L)
    bmax = float(str(err.value).rsplit(", ", 1)[1].removesuffix("))"))
    ok = replace(CellGeometry.default(), b=0.98 * bmax)  # just inside: valid
    assert ok.b < bmax


def _expected_area(g: CellGeometry) -> float:
    inset = np.sqrt(3) / 4 * (g.L - np.sqrt(3) * g.kerf) ** 2
    per_hinge = g.c * g.b - (g.c + 2 * g.pocket) * (g.b - g.kerf)
    return 4 * inset + 6 * per_hinge


def _tri_area(m):
    x0, x1, x2 = (m.p[:, m.t[k]] for k in range(3))
    return 0.5 * ((x1[0] - x0[0]) * (x2[1] - x0[1]) - (x1[1] - x0[1]) * (x2[0] - x0[0]))


@pytest.fixture(scope="module")
def coarse():
    g = CellGeometry.default()
    return g, build_cell_mesh(g, h_hinge=0.5, h_max=0.1)


@pytest.mark.gmsh
def test_mesh_is_ccw_and_has_the_right_area():
    g = replace(CellGeometry.default(), notch=None)
    m = build_cell_mesh(g, h_hinge=0.5, h_max=0.1)
    area = _tri_area(m)
    assert area.min() > 0, f"inverted triangle, min area {area.min():.3e}"
    # straight-sided geometry: the mesh area is exact up to round-off
    assert area.sum() == pytest.approx(_expected_area(g), rel=1e-9)
    assert m.cell_area == pytest.approx(2 * np.sqrt(3) / 2 * L**2, rel=1e-12)
    assert not np.any(np.isnan(m.p))
    # Frontal-Delaunay triangles: no slivers
    assert m.meta["min_angle_deg"] > 15.0, m.meta["min_angle_deg"]


@pytest.mark.gmsh
def test_mesh_is_periodic(coarse):
    _, m = coarse
    A = m.lattice
    xi = np.linalg.solve(A, m.p)
    tol = 1e-9
    for k in (0, 1):
        lo = np.flatnonzero(np.abs(xi[k]) < tol)
        hi = np.flatnonzero(np.abs(xi[k] - 1) < tol)
        assert len(lo) > 0, f"side {k}: no vertices"
        assert len(lo) == len(hi), f"side {k}: {len(lo)} vs {len(hi)} vertices"
        moved = m.p[:, lo] + A[:, [k]]
        d = np.linalg.norm(moved[:, :, None] - m.p[:, None, hi], axis=0).min(axis=1)
        assert d.max() < 1e-9 * L, f"side {k}: unmatched vertex, distance {d.max():.3e} m"


@pytest.mark.gmsh
def test_contact_pairs_are_the_two_faces_of_each_slit(coarse):
    g, m = coarse
    # the slit pairs first; then the ligament sides' pairs (tests/cellfea/test_cell_checks.py)
    slits = [c for c in m.contact if c.name.startswith("slit")]
    assert [c.name for c in slits] == [f"slit{i}" for i in range(6)]
    assert [c.name for c in m.contact[:6]] == [c.name for c in slits]
    assert all(c.name.startswith("hinge") for c in m.contact[6:])
    shifts = [c.shift_b for c in slits]
    assert shifts == [(0, -1), (0, 0), (-1, 0), (0, 0), (0, -1), (0, 0)]
    pat = g.pattern()
    for i, (c, s) in enumerate(zip(slits, pat.slits, strict=True)):
        p0 = complex(*s.start)
        t = (complex(*s.end) - p0) / s.length
        S = complex(*(m.lattice @ np.asarray(c.shift_b, float)))
        for f, sign, off in ((c.facets_a, 1, 0), (c.facets_b, -1, S)):
            assert f.shape[0] == 2
            assert f.shape[1] > 5
            mid = 0.5 * (m.p[:, f[0]] + m.p[:, f[1]])
            loc = (mid[0] + 1j * mid[1] + off - p0) / t
            r = sign * loc.imag
            assert r.min() > 0.5 * g.kerf * (1 - 1e-6), f"{c.name}: face inside the slit"
            # faces off the slit line (|r| > b/2) are notch faces: on the notch's ray
            far = r > 0.5 * g.b * (1 + 1e-6)
            rays = [ray for sd, _, ray in g.notch_polygons(pat, i) if sd == "ab"[sign < 0]]
            X = complex(*pat.hinges[i].point)
            for z in mid[0, far] + 1j * mid[1, far] + off:
                d = min(abs(((z - X) / ray).imag) for ray in rays)
                assert d < 1e-9 * L, f"{c.name}: face {z} neither on the slit nor on a notch"
            assert loc.real.min() > -1e-9
            assert loc.real.max() < s.length + 1e-9


@pytest.mark.gmsh
def test_hinges_are_refined():
    g = CellGeometry.default()
    m = build_cell_mesh(g, h_hinge=0.25, h_max=0.1)
    hinge = m.subdomains["hinge"]
    assert len(hinge) > 6 * 50
    t = m.t[:, hinge]
    edges = np.concatenate([m.p[:, t[k]] - m.p[:, t[(k + 1) % 3]] for k in range(3)], axis=1)
    h = np.linalg.norm(edges, axis=0)
    # gmsh meets the target size to within its usual ~1.5x
    assert h.max() < 1.6 * 0.25 * g.c, f"hinge edge {h.max() / g.c:.3f} c"
    area = _tri_area(m)[hinge].sum()
    # the six ligament strips are b x c each (half-strips on the seam add up to one);
    # elements are picked by centroid and the strip ends are not mesh lines: 5 %
    assert area == pytest.approx(6 * g.b * g.c, rel=0.05)
    assert m.meta["n_elems"] == m.t.shape[1]
    assert m.meta["gmsh_version"]


@pytest.mark.gmsh
def test_gmsh_is_quiet_and_finalized(capfd):
    import gmsh

    build_cell_mesh(CellGeometry.default(), h_hinge=0.6, h_max=0.12)
    out, err = capfd.readouterr()
    assert out == "", f"gmsh printed: {out[:200]!r}"
    assert err == "", f"gmsh printed: {err[:200]!r}"
    assert not gmsh.isInitialized()
    with pytest.raises(ValueError, match="h_hinge"):
        build_cell_mesh(CellGeometry.default(), h_hinge=-1.0)
    assert not gmsh.isInitialized()


def test_tuning_hinge_off_its_slit_names_a():
    # a near 0 or near L: the tuning hinge's window runs past its block's corner; the
    # message names a and the range, not an infinite clearance
    for a_rel in (0.02, 0.98):
        with pytest.raises(ValueError, match=r"a = .*runs past the corner.*0\.30 \.\.\. 0\.70"):
            replace(CellGeometry.default(), a=a_rel * L)


@pytest.mark.gmsh
def test_corner_refinement_grades_the_mesh_into_the_ligament_corners():
    # h_corner: elements at the ligaments' re-entrant corners shrink to h_corner c; the
    # rest of the mesh is unchanged in size (only the corners gain elements)
    g = CellGeometry.default()
    plain = build_cell_mesh(g, h_hinge=1.0, h_max=0.12)
    graded = build_cell_mesh(g, h_hinge=1.0, h_max=0.12, h_corner=0.2)
    assert graded.t.shape[1] > plain.t.shape[1]

    def edge_near_corners(m):
        pat = g.pattern()
        corners = np.concatenate([g.ligament_polygon(pat, i) for i in range(6)])
        xy = m.p[0] + 1j * m.p[1]
        near = np.min(np.abs(xy[:, None] - corners[None, :]), axis=1) < 0.3 * g.c
        e = np.concatenate([m.t[[0, 1]], m.t[[1, 2]], m.t[[2, 0]]], axis=1)
        both = near[e[0]] & near[e[1]]
        return np.median(np.abs(xy[e[0, both]] - xy[e[1, both]]))

    assert edge_near_corners(graded) < 0.5 * edge_near_corners(plain)
    assert edge_near_corners(graded) < 0.4 * g.c
    with pytest.raises(ValueError, match="h_corner"):
        build_cell_mesh(g, h_hinge=0.5, h_corner=0.8)


def _piece_of_elements(g, m):
    """Piece index and lattice image of each non-hinge element (by centroid)."""
    pat = g.pattern()
    cen = m.p[:, m.t].mean(axis=1)
    cz = cen[0] + 1j * cen[1]
    owner = -np.ones(m.t.shape[1], dtype=int)
    image = np.zeros(m.t.shape[1], dtype=complex)
    for k, pc in enumerate(pat.pieces):
        V = np.array([complex(*v) for v in pc.vertices])
        for n1 in (-1, 0, 1):
            for n2 in (-1, 0, 1):
                S = complex(*(m.lattice @ np.array([n1, n2], dtype=float)))
                W = V + S
                inside = np.ones(len(cz), dtype=bool)
                for j in range(3):
                    inside &= ((cz - W[j]) * np.conj(W[(j + 1) % 3] - W[j])).imag >= 0
                owner[inside], image[inside] = k, S
    owner[m.subdomains["hinge"]] = -1
    return owner, image


def _open_overlap(g, m) -> float:
    """Area of rigid pieces (the mesh, moved to the kinematic open state) that overlap."""
    st = g.open_state()
    owner, image = _piece_of_elements(g, m)
    P = m.p[0] + 1j * m.p[1]
    moved = {}
    for k in range(4):
        e = np.flatnonzero(owner == k)
        moved[k] = st.z[k] * (P[m.t[:, e]] - image[e]) + st.w[k]

    def cross(u, v):
        return (np.conj(u) * v).imag

    total = 0.0
    for k in range(4):
        zk = moved[k]
        for n in range(4):
            for n1 in (-1, 0, 1):
                for n2 in (-1, 0, 1):
                    if (n, n1, n2) <= (k, 0, 0):
                        continue
                    zl = moved[n] + st.lam * complex(*(m.lattice @ np.array([n1, n2], float)))
                    c = zl.mean(axis=0)[:, None]
                    z0, z1, z2 = (zk[j][None, :] for j in range(3))
                    inside = (
                        (cross(z1 - z0, c - z0) >= 0)
                        & (cross(z2 - z1, c - z1) >= 0)
                        & (cross(z0 - z2, c - z2) >= 0)
                    ).any(axis=1)
                    a = 0.5 * np.abs(cross(zl[1] - zl[0], zl[2] - zl[0]))
                    total += a[inside].sum()
    return total


@pytest.mark.gmsh
def test_notches_remove_the_open_state_overlap():
    g = CellGeometry.default()
    assert g.notch is not None
    m = build_cell_mesh(g, h_hinge=0.6, h_max=0.08)
    bare = replace(g, notch=None)
    mb = build_cell_mesh(bare, h_hinge=0.6, h_max=0.08)
    solid = _tri_area(m).sum() / m.cell_area
    # the notches cost about the rigid overlap (0.29 L^2 of 1.73 L^2): 16 %
    assert 0.75 < solid < 0.85, f"solid fraction with notches {solid:.3f}"
    assert _tri_area(m).min() > 0
    # without notches, the rigid open state overlaps by about 0.25 L^2 (centroid test)
    ov_bare = _open_overlap(bare, mb) / L**2
    assert ov_bare > 0.2, f"overlap without notches {ov_bare:.3f} L^2"
    # with notches none is left, apart from elements whose centroids sit on a shared
    # notch face (the faces meet along the bisector in the open state): < 1e-3 L^2
    ov = _open_overlap(g, m) / L**2
    assert ov < 1e-3, f"overlap with notches {ov:.2e} L^2"


@pytest.mark.gmsh
def test_drawings_are_written(tmp_path):
    from cellfea.geom.drawing import save_drawings

    paths = save_drawings(tmp_path, dpi=40)
    assert [p.name for p in paths] == ["cell_states.png", "cell_dimensions.png"]
    for p in paths:
        assert p.stat().st_size > 5_000, f"{p.name}: {p.stat().st_size} bytes"


@pytest.mark.gmsh
def test_rigid_open_positions_are_periodic_and_not_inverted(coarse):
    from cellfea.geom.geometry import rigid_positions

    g, m = coarse
    st = g.open_state()
    x = rigid_positions(g, m)
    ratio = _tri_area(replace(m, p=x)) / _tri_area(m)
    # ligaments bend by psi: element area ratio about 1 +- psi c / (2 b) = 1 +- 0.27
    assert ratio.min() > 0.5, f"element inverted or crushed: J min {ratio.min():.3f}"
    assert ratio.max() < 1.6, f"J max {ratio.max():.3f}"
    A = m.lattice
    xi = np.linalg.solve(A, m.p)
    for k in (0, 1):
        lo = np.flatnonzero(np.abs(xi[k]) < 1e-9)
        hi = np.flatnonzero(np.abs(xi[k] - 1) < 1e-9)
        d = np.linalg.norm((m.p[:, lo] + A[:, [k]])[:, :, None] - m.p[:, None, hi], axis=0)
        j = hi[d.argmin(axis=1)]
        jump = np.abs(x[:, j] - x[:, lo] - st.lam * A[:, [k]]).max()
        assert jump < 1e-12 * L, f"fluctuation not periodic across side {k}: {jump:.3e} m"


def test_eps_s_grows_with_a():
    """The tuning hinge: kinematic (near-)open strain rises with a, like the paper's."""
    eps = []
    for a_rel in (0.43, 0.49, CellGeometry().a / L, 0.61):
        g = replace(CellGeometry.default(), a=a_rel * L)
        st = g.open_state()
        eps.append(st.eps)
        # detuned pins leave a residual frustration, below 10 % of the barrier proxy
        # (2.1e-4) over this range (8.5 % at a = 0.43 L)
        assert st.mismatch < 0.1 * 2.1e-4, f"a = {a_rel} L: g* = {st.mismatch:.2e}"
    assert np.all(np.diff(eps) > 0.01), f"eps_s(a) = {eps}"
    assert eps[2] == pytest.approx(0.25, abs=1e-9)
    assert eps[0] == pytest.approx(0.168, abs=0.005)
    assert eps[3] == pytest.approx(0.289, abs=0.005)


def test_geometry_round_trips_through_json():
    import json

    g = replace(CellGeometry.default(), c=0.02 * L, notch=None)
    back = CellGeometry.from_dict(json.loads(json.dumps(g.to_dict())))
    assert back == g
    with pytest.raises(ValueError, match="unknown parameters"):
        CellGeometry.from_dict({**g.to_dict(), "tilt": 12.0})


@pytest.mark.gmsh
def test_hinge_zone_refines_long_thin_ligaments_at_a_fraction_of_the_disc():
    # b / c = 50 (hinge bending strain c psi / 2b near acetal's yield strain): the zone of
    # 2 c around each ligament's axis gives the ligaments the same size (edges <= 1.6
    # h_hinge c, the six b x c strips covered) at under half the disc's elements (the disc
    # of radius b/2 + c holds ~(b / c)^2 elements at size c), and no slivers
    g = replace(CellGeometry.default(), b=0.1 * L, c=0.002 * L)
    disc = build_cell_mesh(g, h_hinge=1.0, h_max=0.1, grading=0.2)
    zone = build_cell_mesh(g, h_hinge=1.0, h_max=0.1, grading=0.2, hinge_zone=2.0)
    assert zone.t.shape[1] < 0.5 * disc.t.shape[1]
    assert zone.meta["min_angle_deg"] > 20.0
    assert zone.meta["hinge_zone_rel_c"] == 2.0
    hinge = zone.subdomains["hinge"]
    t = zone.t[:, hinge]
    edges = np.concatenate([zone.p[:, t[k]] - zone.p[:, t[(k + 1) % 3]] for k in range(3)], axis=1)
    assert np.linalg.norm(edges, axis=0).max() < 1.6 * g.c
    assert _tri_area(zone)[hinge].sum() == pytest.approx(6 * g.b * g.c, rel=0.05)
    with pytest.raises(ValueError, match="hinge_zone"):
        build_cell_mesh(g, h_hinge=1.0, h_max=0.1, hinge_zone=0.5)
