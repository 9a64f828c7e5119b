"""The periodic gmsh mesh of the bistable cell, phase by phase.

:func:`build_cell_mesh` builds the material of a
:class:`cellfea.geom.geometry.CellGeometry` with OpenCASCADE booleans, classifies the boundary
curves (cell sides, slit faces, notch faces, ligament ends), makes the cell sides
periodic, refines the hinges with one size-field helper, meshes, and extracts the
:class:`cellfea.geom.cellmesh.CellMesh` with its contact pairs, subdomains and checks.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellfea.geom.cellmesh import CellMesh, ContactPair
from cellfea.geom.meshspec import MESH_PRESETS
from cellfea.geom.pattern import CutPattern, inset_polygon, lattice_images, slit_frame
from core.gmsh_session import gmsh_session

if TYPE_CHECKING:
    from cellfea.geom.geometry import CellGeometry

__all__ = ["build_cell_mesh"]

logger = logging.getLogger(__name__)

# (hinge, side "a"/"b", image offset): the boundary curves of one slit face
_FaceKey = tuple[int, str, tuple[int, int]]


def _occ_polygon(occ, pts: NDArray) -> int:
    tags = [occ.addPoint(float(z.real), float(z.imag), 0.0) for z in pts]
    lines = [occ.addLine(tags[k], tags[(k + 1) % len(tags)]) for k in range(len(tags))]
    return occ.addPlaneSurface([occ.addCurveLoop(lines)])


def _frac(Ainv: NDArray, z: complex) -> NDArray:
    return Ainv @ np.array([z.real, z.imag])


_UNGRADED = MESH_PRESETS["ungraded"]  # the defaults of build_cell_mesh


def build_cell_mesh(
    geometry: CellGeometry,
    h_hinge: float = _UNGRADED.h_hinge,
    h_max: float = _UNGRADED.h_max,
    grading: float = _UNGRADED.grading,
    algorithm: int = _UNGRADED.algorithm,
    h_corner: float | None = _UNGRADED.h_corner,
    ligament_contact: bool = True,
    hinge_zone: float | None = _UNGRADED.hinge_zone,
) -> CellMesh:
    """Mesh the periodic ``2L x L`` cell with gmsh: linear triangles, refined hinges.

    The mesh settings are those of a :class:`cellfea.geom.meshspec.MeshSpec`; the defaults
    are its ``"ungraded"`` preset (hinges ``0.25 c``, far field ``0.06 L``, no corner
    refinement).

    Parameters
    ----------
    geometry
        The cell (validated on construction).
    h_hinge
        Mesh size in and around the ligaments, relative to ``c``.
    h_max
        Mesh size far from the hinges, relative to ``L``.
    grading
        Distance over which the size grows from ``h_hinge c`` to ``h_max L``,
        relative to ``L``.
    algorithm
        gmsh 2D algorithm (6: Frontal-Delaunay).
    h_corner
        Mesh size at the four re-entrant corners of each ligament (where the strip meets
        the blocks), relative to ``c``, growing to ``h_hinge c`` over ``c``; ``None``: no
        corner refinement. The strain is singular there, so the energy converges slowly
        under uniform refinement.
    ligament_contact
        Also pair each ligament's side faces (``hinge_faces``) with both faces of its
        slit (``hinge<i>_...`` pairs); ``False``: slit faces only (no ligament contact,
        for comparison).
    hinge_zone
        Radius of the ``h_hinge c`` zone around each ligament's axis, relative to ``c``
        (``>= 1``): a chain of balls along the strip, from ``radius`` before one root to
        ``radius`` past the other, grading to ``h_max L`` over ``grading L``. ``None``
        (the default): one ball of radius ``b/2 + c`` around the ligament's centre. The
        ball refines a disc of about ``(b / c)^2`` elements, most of it piece material
        far from the strip; for long thin ligaments (``b / c`` of 30 and more, the
        elastoplastic designs of ``docs/plasticity.md``) the zone costs about ``b / c``.

    Returns
    -------
    CellMesh
        Vertices, CCW triangles, lattice ``[2L e_x, L e_60]``, one :class:`ContactPair`
        per slit (``shift_b`` nonzero for the three slits on the cell boundary) and,
        with ``ligament_contact``, one per ligament side-face image and slit face;
        subdomains ``"hinge"`` and ``"hinge<i>"`` (ligament elements), and ``meta``.

    Notes
    -----
    The cell boundary runs along three slits, so it crosses material only inside the
    ligaments of those slits; their halves on opposite sides are meshed periodically
    (``gmsh.model.mesh.setPeriodic``), and boundary vertices match under the lattice
    translations. gmsh runs with ``General.Terminal = 0`` in a
    :func:`core.gmsh_session.gmsh_session` (finalised on return, also on error, with the
    signal handlers restored); if gmsh was already initialised by the caller, only the
    model made here is removed.
    """
    g = geometry
    size_h, size_max = h_hinge * g.c, h_max * g.L
    if not (0 < size_h <= size_max):
        raise ValueError(
            f"h_hinge = {h_hinge!r} (x c) and h_max = {h_max!r} (x L): need "
            f"0 < h_hinge c <= h_max L"
        )
    if h_corner is not None and not (0 < h_corner <= h_hinge):
        raise ValueError(f"h_corner = {h_corner!r} (x c): need 0 < h_corner <= h_hinge = {h_hinge}")
    if hinge_zone is not None and not (np.isfinite(hinge_zone) and hinge_zone >= 1.0):
        raise ValueError(
            f"hinge_zone = {hinge_zone!r} (x c): need >= 1 (the zone must cover the "
            f"ligament's width), or None for the ball of radius b/2 + c"
        )
    with gmsh_session(readConfigFiles=False) as gmsh:
        return _mesh_cell(gmsh, g, (size_h, size_max, grading), h_corner, ligament_contact,
                          hinge_zone, algorithm, dict(h_hinge=h_hinge, h_max=h_max))


def _mesh_cell(gmsh: Any, g: CellGeometry, size: tuple[float, float, float],
               h_corner: float | None, ligament_contact: bool, hinge_zone: float | None,
               algorithm: int, rel: dict[str, float]) -> CellMesh:
    """:func:`build_cell_mesh` in an open gmsh session: its own model, removed on return."""
    size_h, size_max, grading = size
    gmsh.option.setNumber("General.Terminal", 0)
    model_name = f"samm-cell-{id(g)}"
    gmsh.model.add(model_name)
    try:
        cut = _occ_cell(gmsh, g)
        faces = _classify_curves(gmsh, g, cut)
        n_periodic = _set_periodic(gmsh, faces, cut.A, g.L)
        gmsh.model.addPhysicalGroup(2, cut.surfaces, name="cell")
        for (i, sd, off), cvs in sorted(faces.groups.items()):
            gmsh.model.addPhysicalGroup(1, cvs, name=f"slit{i}_{sd}_{off[0]}_{off[1]}")
        if faces.hinge_curves:
            gmsh.model.addPhysicalGroup(1, faces.hinge_curves, name="hinge_faces")
        _size_field(gmsh, g, cut, (size_h, size_max, grading), h_corner, hinge_zone)
        gmsh.option.setNumber("Mesh.Algorithm", algorithm)
        gmsh.option.setNumber("Mesh.ElementOrder", 1)
        gmsh.model.mesh.generate(2)
        p, t, index = _extract(gmsh)
        hinge_groups = _hinge_groups(cut.pattern, faces) if ligament_contact else None
        contact = _contact_pairs(gmsh, cut.pattern, faces.groups, index, hinge_groups)
        subdomains = _subdomains(g, cut, p, t)
        sizes = dict(**rel, grading=grading, size_h=size_h, hinge_zone=hinge_zone)
        meta = _meta(gmsh, g, p, t, sizes, size_max, algorithm, n_periodic)
        return CellMesh(
            p=p, t=t, lattice=cut.A.copy(), contact=contact, subdomains=subdomains, meta=meta
        )
    finally:
        gmsh.model.setCurrent(model_name)
        gmsh.model.remove()


@dataclass(frozen=True)
class _Cut:
    """The cell's material in the gmsh model, and what the later phases need of its making."""

    pattern: CutPattern
    A: NDArray  # lattice [A1 A2]
    surfaces: list[int]  # gmsh surface tags of the material
    # (hinge, side, image offset, pin X0, face ray) of each notch face
    notch_rays: list[tuple[int, str, tuple[int, int], complex, complex]]
    lig_polys: list[tuple[int, NDArray]]  # (hinge, ligament strip) including images
    near_cell: Callable[[NDArray], bool]  # a polygon comes near the cell


def _occ_cell(gmsh: Any, g: CellGeometry) -> _Cut:
    """OCC construction: pieces minus windows and notches, plus ligaments, within the cell."""
    pat = g.pattern()
    A = pat.A
    L = g.L
    occ = gmsh.model.occ
    images = lattice_images(A)
    corners = np.array([0, A[0, 0] + 1j * A[1, 0], complex(*(A @ [1, 1])), A[0, 1] + 1j * A[1, 1]])
    cell = _occ_polygon(occ, corners)
    pieces = [
        _occ_polygon(
            occ, inset_polygon(np.array([complex(*v) for v in pc.vertices]), 0.5 * g.kerf)
        )
        for pc in pat.pieces
    ]
    lo, hi = -0.3 * L, complex(*(A @ [1, 1])).real + 0.3 * L
    ylo, yhi = -0.3 * L, A[1, 1] + 0.3 * L

    def near_cell(poly: NDArray) -> bool:
        return bool(
            poly.real.max() > lo
            and poly.real.min() < hi
            and poly.imag.max() > ylo
            and poly.imag.min() < yhi
        )

    cuts, ligs = [], []
    notch_rays: list[tuple[int, str, tuple[int, int], complex, complex]] = []
    lig_polys = []  # (hinge, complex polygon) including images, for subdomains
    for i in range(len(pat.hinges)):
        for off, S in images:
            for poly in g.cut_polygons(pat, i):
                if near_cell(poly + S):
                    cuts.append(_occ_polygon(occ, poly + S))
            for side, poly, ray in g.notch_polygons(pat, i):
                if near_cell(poly + S):
                    cuts.append(_occ_polygon(occ, poly + S))
                    notch_rays.append((i, side, off, complex(*pat.hinges[i].point) + S, ray))
            lp = g.ligament_polygon(pat, i, overlap=0.25 * g.c) + S
            if near_cell(lp):
                ligs.append(_occ_polygon(occ, lp))
                lig_polys.append((i, g.ligament_polygon(pat, i) + S))
    solid, _ = occ.cut([(2, p) for p in pieces], [(2, c) for c in cuts])
    solid, _ = occ.fuse(solid, [(2, t) for t in ligs])
    solid, _ = occ.intersect(solid, [(2, cell)])
    occ.removeAllDuplicates()
    occ.synchronize()
    surfaces = [tag for dim, tag in gmsh.model.getEntities(2)]
    if not surfaces:
        raise RuntimeError("gmsh boolean operations left no material in the cell")
    return _Cut(pat, A, surfaces, notch_rays, lig_polys, near_cell)


@dataclass(frozen=True)
class _Faces:
    """The boundary curves by kind: cell sides, slit (and notch) faces, ligament ends."""

    side_of: dict[int, str]  # curve -> "bottom"/"top"/"left"/"right"
    groups: dict[_FaceKey, list[int]]  # slit face -> curves
    hinge_curves: list[int]  # ligament ends (free faces of the strips)
    centre: dict[int, complex]  # curve -> centre of mass


def _classify_curves(gmsh: Any, g: CellGeometry, cut: _Cut) -> _Faces:
    """Classification of the boundary curves.

    Each is a cell side, a notch face, a ligament end or the face of a slit (side ``a``
    or ``b`` of the nearest slit image).
    """
    occ = gmsh.model.occ
    Ainv = np.linalg.inv(cut.A)
    bnd = gmsh.model.getBoundary([(2, s) for s in cut.surfaces], combined=True, oriented=False)
    curves = sorted({abs(tag) for _, tag in bnd})
    tol = 1e-7 * g.L
    side_of: dict[int, str] = {}
    groups: dict[_FaceKey, list[int]] = {}
    hinge_curves: list[int] = []
    centre: dict[int, complex] = {}
    for cv in curves:
        pts = gmsh.model.getBoundary([(1, cv)], combined=False, oriented=False)
        ends = [complex(*gmsh.model.getValue(0, abs(p), [])[:2]) for _, p in pts]
        m = complex(*occ.getCenterOfMass(1, cv)[:2])
        centre[cv] = m
        on = _cell_side([_frac(Ainv, e) for e in ends])
        if on is not None:
            side_of[cv] = on
            continue
        on_notch = [
            (i, sd, off)
            for i, sd, off, X0, ray in cut.notch_rays
            if abs(((m - X0) / ray).imag) < tol and ((m - X0) / ray).real > 0
        ]
        if on_notch:
            groups.setdefault(on_notch[0], []).append(cv)
            continue
        key = _slit_face(g, cut.pattern, m, tol)
        if key is None:
            hinge_curves.append(cv)
        else:
            groups.setdefault(key, []).append(cv)
    return _Faces(side_of, groups, hinge_curves, centre)


def _cell_side(fr: list[NDArray]) -> str | None:
    """The cell side all end points (lattice fractions ``fr``) lie on, or None."""
    on = None
    for k, val, name in ((1, 0.0, "bottom"), (1, 1.0, "top"), (0, 0.0, "left"), (0, 1.0, "right")):
        if all(abs(f[k] - val) < 1e-9 for f in fr):
            on = name
    return on


def _slit_face(g: CellGeometry, pat: CutPattern, m: complex, tol: float) -> _FaceKey | None:
    """The slit face of a curve with centre ``m``: the nearest slit image and its side.

    None for a ligament end (inside the strip's ``c x b`` rectangle).
    """
    best = (np.inf, -1, (0, 0), 0.0, 0.0)
    for i, s in enumerate(pat.slits):
        p0, p1 = complex(*s.start), complex(*s.end)
        t = (p1 - p0) / abs(p1 - p0)
        for off, S in lattice_images(pat.A):
            loc = (m - p0 - S) / t
            sc = min(max(loc.real, 0.0), abs(p1 - p0))
            dist = abs(loc - sc)
            if dist < best[0]:
                best = (dist, i, off, loc.real, loc.imag)
    _, i, off, s_along, r = best
    Xs = complex(*pat.hinges[i].point) - complex(*pat.slits[i].start)
    s_pin = (
        Xs / ((complex(*pat.slits[i].end) - complex(*pat.slits[i].start)) / pat.slits[i].length)
    ).real
    if abs(s_along - s_pin) <= 0.5 * g.c + tol and abs(r) <= 0.5 * g.b + tol:
        return None
    return (i, "a" if r > 0 else "b", off)


def _set_periodic(gmsh: Any, faces: _Faces, A: NDArray, L: float) -> int:
    """Periodicity: top onto bottom (``A2``), right onto left (``A1``); the curves paired."""

    def pair(side_s: str, side_m: str, T: complex) -> int:
        n = 0
        centre = faces.centre
        masters = [c for c, s in faces.side_of.items() if s == side_m]
        for cs in [c for c, s in faces.side_of.items() if s == side_s]:
            match = [cm for cm in masters if abs(centre[cm] + T - centre[cs]) < 1e-6 * L]
            if len(match) != 1:
                raise RuntimeError(f"no periodic partner for boundary curve {cs} ({side_s})")
            aff = [1, 0, 0, T.real, 0, 1, 0, T.imag, 0, 0, 1, 0, 0, 0, 0, 1]
            gmsh.model.mesh.setPeriodic(1, [cs], [match[0]], aff)
            n += 1
        if n != len(masters):
            raise RuntimeError(f"{len(masters)} curves on {side_m} but {n} on {side_s}")
        return n

    n_top = pair("top", "bottom", complex(A[0, 1], A[1, 1]))
    n_right = pair("right", "left", complex(A[0, 0], A[1, 0]))
    return n_top + n_right


def _ball(gmsh: Any, z: complex, radius: float, thickness: float, v_in: float, v_out: float):
    """A gmsh ``Ball`` size field centred at ``z``; returns its tag.

    ``v_in`` within ``radius``, ``v_out`` beyond ``radius + thickness``.
    """
    field = gmsh.model.mesh.field
    f = field.add("Ball")
    field.setNumber(f, "XCenter", z.real)
    field.setNumber(f, "YCenter", z.imag)
    field.setNumber(f, "ZCenter", 0.0)
    field.setNumber(f, "Radius", radius)
    field.setNumber(f, "Thickness", thickness)
    field.setNumber(f, "VIn", v_in)
    field.setNumber(f, "VOut", v_out)
    return f


def _zone_centres(poly: NDArray, radius: float) -> NDArray:
    """Ball centres along a ligament strip's axis, ``radius`` apart, ``radius`` past its ends.

    The union of the balls covers the strip's axis and a band of half-width
    ``sqrt(3) / 2 radius`` around it (centres ``radius`` apart).
    """
    p0, p1 = 0.5 * (poly[0] + poly[1]), 0.5 * (poly[2] + poly[3])  # the two roots
    u = (p1 - p0) / abs(p1 - p0)
    n = int(np.ceil(abs(p1 - p0) / radius)) + 2
    return p0 - radius * u + np.linspace(0.0, abs(p1 - p0) + 2 * radius, n + 1) * u


def _size_field(gmsh: Any, g, cut: _Cut, sizes, h_corner, hinge_zone) -> None:
    """Size field: a ball (or a zone of balls) per ligament, optionally one per strip corner."""
    size_h, size_max, grading = sizes
    balls = []
    for _, poly in cut.lig_polys:
        ctr = complex(np.mean(poly))
        if not cut.near_cell(np.array([ctr])):
            continue
        if hinge_zone is None:
            balls.append(_ball(gmsh, ctr, 0.5 * g.b + g.c, grading * g.L, size_h, size_max))
        else:
            r = hinge_zone * g.c
            for z in _zone_centres(poly, r):
                balls.append(_ball(gmsh, complex(z), r, grading * g.L, size_h, size_max))
        if h_corner is not None:
            for z in poly:
                balls.append(_ball(gmsh, z, 0.25 * g.c, g.c, h_corner * g.c, size_max))
    fmin = gmsh.model.mesh.field.add("Min")
    gmsh.model.mesh.field.setNumbers(fmin, "FieldsList", balls)
    gmsh.model.mesh.field.setAsBackgroundMesh(fmin)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)


def _extract(gmsh: Any) -> tuple[NDArray, NDArray, NDArray]:
    """Extraction: vertices ``p (2, n)``, CCW triangles ``t (3, n_elems)``, tag -> index."""
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    xyz = coords.reshape(-1, 3)
    etypes, _, enodes = gmsh.model.mesh.getElements(2)
    tri = np.concatenate([en for et, en in zip(etypes, enodes, strict=True) if et == 2])
    tri = tri.reshape(-1, 3)
    used = np.unique(tri)
    index = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
    order = np.argsort(node_tags)
    tag_sorted = node_tags[order]
    pos = np.searchsorted(tag_sorted, used)
    index[used] = np.arange(len(used))
    p = xyz[order[pos], :2].T.copy()
    t = index[tri].T.copy()
    x0, x1, x2 = p[:, t[0]], p[:, t[1]], p[:, t[2]]
    det = (x1[0] - x0[0]) * (x2[1] - x0[1]) - (x1[1] - x0[1]) * (x2[0] - x0[0])
    flip = det < 0
    t[1, flip], t[2, flip] = t[2, flip].copy(), t[1, flip].copy()
    return p, t, index


def _hinge_groups(pat: CutPattern, faces: _Faces) -> dict[tuple[int, tuple[int, int]], list[int]]:
    """The ligament side faces (``hinge_faces``) by (hinge, image offset) of the nearest slit."""
    out: dict[tuple[int, tuple[int, int]], list[int]] = {}
    for cv in faces.hinge_curves:
        m = faces.centre[cv]
        best = (np.inf, -1, (0, 0))
        for i, s in enumerate(pat.slits):
            p0, p1 = complex(*s.start), complex(*s.end)
            t = (p1 - p0) / abs(p1 - p0)
            for off, S in lattice_images(pat.A):
                loc = (m - p0 - S) / t
                dist = abs(loc - min(max(loc.real, 0.0), abs(p1 - p0)))
                if dist < best[0]:
                    best = (dist, i, off)
        out.setdefault((best[1], best[2]), []).append(cv)
    return out


def _contact_pairs(
    gmsh: Any,
    pat: CutPattern,
    groups: dict[_FaceKey, list[int]],
    index: NDArray,
    hinge_groups: dict[tuple[int, tuple[int, int]], list[int]] | None = None,
) -> tuple[ContactPair, ...]:
    """Contact pairs: per slit, each image of face a against each image of face b.

    With ``hinge_groups`` also each ligament's side faces against both faces of its slit
    (every image): the ligament sides press into the opposite block's pocket end as the
    cell closes (``hinge<i>_<off>_<a|b>_<off>``).
    """

    def facets(cvs: list[int]) -> NDArray:
        segs = []
        for cv in cvs:
            ets, _, ens = gmsh.model.mesh.getElements(1, cv)
            for et, en in zip(ets, ens, strict=True):
                if et == 1:
                    segs.append(index[en.reshape(-1, 2)])
        return np.concatenate(segs).T if segs else np.zeros((2, 0), dtype=np.int64)

    contact = []
    for i in range(len(pat.slits)):
        sides_a = sorted({off for (j, sd, off) in groups if j == i and sd == "a"})
        sides_b = sorted({off for (j, sd, off) in groups if j == i and sd == "b"})
        for oa in sides_a:
            for ob in sides_b:
                fa = facets(groups[(i, "a", oa)])
                fb = facets(groups[(i, "b", ob)])
                name = f"slit{i}" if len(sides_a) * len(sides_b) == 1 else f"slit{i}_{oa}_{ob}"
                shift = (oa[0] - ob[0], oa[1] - ob[1])
                contact.append(ContactPair(name, fa, fb, shift))
    for (i, oh), cvs in sorted((hinge_groups or {}).items()):
        fh = facets(cvs)
        for j, sd, oa in sorted(groups):
            if j != i:
                continue
            shift = (oh[0] - oa[0], oh[1] - oa[1])
            name = f"hinge{i}_{oh[0]}_{oh[1]}_{sd}_{oa[0]}_{oa[1]}"
            contact.append(ContactPair(name, fh, facets(groups[(j, sd, oa)]), shift))
    return tuple(contact)


def _subdomains(g: CellGeometry, cut: _Cut, p: NDArray, t: NDArray) -> dict[str, NDArray]:
    """Ligament elements (centroid inside a ligament strip): ``hinge<i>`` and ``hinge``."""
    x0, x1, x2 = p[:, t[0]], p[:, t[1]], p[:, t[2]]
    cen = (x0 + x1 + x2) / 3.0
    cz = cen[0] + 1j * cen[1]
    subdomains: dict[str, NDArray] = {}
    hinge_any = np.zeros(t.shape[1], dtype=bool)
    for i, poly in cut.lig_polys:
        X = complex(np.mean(poly))
        _, tt, _ = slit_frame(cut.pattern, i)
        loc = (cz - X) / tt
        inside = (np.abs(loc.real) <= 0.5 * g.c * (1 + 1e-9)) & (
            np.abs(loc.imag) <= 0.5 * g.b * (1 + 1e-9)
        )
        key = f"hinge{i}"
        prev = subdomains.get(key, np.zeros(0, dtype=np.int64))
        subdomains[key] = np.union1d(prev, np.flatnonzero(inside))
        hinge_any |= inside
    subdomains["hinge"] = np.flatnonzero(hinge_any)
    return subdomains


def _min_angle_deg(p: NDArray, t: NDArray) -> float:
    """Smallest triangle angle of the mesh [deg]."""
    x0, x1, x2 = p[:, t[0]], p[:, t[1]], p[:, t[2]]
    e0, e1, e2 = x1 - x0, x2 - x1, x0 - x2
    lens = np.stack([np.hypot(*e) for e in (e0, e1, e2)])
    ang = np.arccos(
        np.clip(
            [
                -(e2 * e0).sum(0) / (lens[2] * lens[0]),
                -(e0 * e1).sum(0) / (lens[0] * lens[1]),
                -(e1 * e2).sum(0) / (lens[1] * lens[2]),
            ],
            -1.0,
            1.0,
        )
    )
    return float(np.rad2deg(ang.min()))


def _meta(gmsh: Any, g, p, t, sizes: dict[str, float], size_max, algorithm, n_periodic) -> dict:
    """Checks and record: the smallest angle (a warning below 10 deg) and the settings."""
    meta = {
        "min_angle_deg": _min_angle_deg(p, t),
        "mesher": "gmsh",
        "gmsh_version": gmsh.__version__,
        "h_hinge_rel_c": sizes["h_hinge"],
        "h_max_rel_L": sizes["h_max"],
        "grading_rel_L": sizes["grading"],
        "size_hinge": sizes["size_h"],
        "hinge_zone_rel_c": sizes.get("hinge_zone"),
        "size_max": size_max,
        "algorithm": algorithm,
        "n_nodes": int(p.shape[1]),
        "n_elems": int(t.shape[1]),
        "n_periodic_curves": int(n_periodic),
        "pin_fractions": list(g.pin_fractions),
        "geometry": g.to_dict(),
    }
    if meta["min_angle_deg"] < 10.0:
        logger.warning(
            "cell mesh has a sliver: smallest angle %.1f deg (a notch or pocket corner "
            "nearly meets another edge); refine h_hinge or move the hinge",
            meta["min_angle_deg"],
        )
    logger.info(
        "cell mesh: %d nodes, %d triangles, hinge size %.3g m, max size %.3g m",
        p.shape[1],
        t.shape[1],
        sizes["size_h"],
        size_max,
    )
    return meta
