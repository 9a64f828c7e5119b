"""The bistable kirigami cell: parameters, validation and its periodic gmsh mesh.

The cell is the default design of :mod:`cellfea.pattern`: a ``2L x L`` supercell of
the equilateral triangle tiling (blocks of side ``L``), four triangular pieces
``U0, D0, U1, D1`` separated by straight slits of width ``kerf`` along the six shared
edges, each slit interrupted by one hinge. A hinge is a straight ligament strip of
length ``b`` (across the slit) and width ``c`` (along it) centred on the pin of the
rigid-unit design; the pieces are cut back to ``|r| = b/2`` over a window of
``c/2 + pocket`` either side of the ligament so that the strip is free over its whole
length, and an optional V-notch (a wedge with its apex at the pin) opens the closing
side of the hinge.

Parameter meaning, as in the paper where it has one: ``L`` block side, ``a`` the
position of the tuning hinge along its slit (it plays the role of the paper's rotating
unit length: it moves eps_s; see ``docs/cell_design.md``), ``b`` hinge length, ``c``
hinge thickness, ``d`` sheet thickness, ``kerf`` slit width.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellfea.cellmesh import CellMesh, ContactPair
from cellfea.kinematics import RigidState, _area, _clip, classify, near_states
from cellfea.pattern import (
    DEFAULT_FRACTIONS,
    DEFAULT_LAM_OPEN,
    TUNING_HINGE,
    CutPattern,
    hinge_rotations,
    triangle_supercell,
    with_fractions,
)

logger = logging.getLogger(__name__)

__all__ = ["CellGeometry", "build_cell_mesh", "rigid_positions"]

L_DEFAULT = 0.027  # block side [m] (the paper's L)


def _frame(pattern: CutPattern, i: int) -> tuple[complex, complex, complex]:
    """Origin (pin), unit tangent and left normal of hinge ``i``'s slit."""
    s = pattern.slits[i]
    t = complex(*s.end) - complex(*s.start)
    t /= abs(t)
    h = pattern.hinges[i]
    return complex(*h.point), t, 1j * t


def _other_edges(
    pattern: CutPattern, piece: int, slit: int, image: complex
) -> list[tuple[complex, complex]]:
    """Edges ``(p, q)`` of a piece's polygon (shifted by ``image``) off the slit's line."""
    s = pattern.slits[slit]
    p0 = complex(*s.start) + image
    t = complex(*s.end) - complex(*s.start)
    t /= abs(t)
    verts = [complex(*v) + image for v in pattern.pieces[piece].vertices]
    out = []
    for k in range(len(verts)):
        p, q = verts[k], verts[(k + 1) % len(verts)]
        if abs(((p - p0) / t).imag) < 1e-12 * s.length and abs(((q - p0) / t).imag) < (
            1e-12 * s.length
        ):
            continue
        out.append((p, q))
    return out


@functools.lru_cache(maxsize=128)
def _open_state(L: float, fractions: tuple[float, ...]) -> RigidState:
    pat = with_fractions(triangle_supercell(L), fractions)
    comp = classify(pat)
    if comp.kind == "bistable":
        return comp.states[0]
    near = near_states(pat, eps_max=0.6, n_eps=61)
    if not near:
        raise ValueError(
            f"fractions = {fractions!r}: the pin pattern has no open state "
            f"(kinematics: {comp.kind}, no local minimum of the frustration)"
        )
    return min(near, key=lambda st: abs(st.lam - DEFAULT_LAM_OPEN))


def _dist_to_line(x: complex, p: complex, q: complex) -> float:
    t = (q - p) / abs(q - p)
    return abs(((x - p) / t).imag)


@dataclass(frozen=True)
class CellGeometry:
    """Dimensions of the bistable kirigami cell [m]; validates itself.

    Attributes
    ----------
    L
        Block side (the triangle tiling's edge length).
    a
        Position of the tuning hinge (hinge ``TUNING_HINGE``, slit ``U1|D1'``) along its
        slit, measured from the slit's end (vertex ``2 A1``) back to the pin, so that
        ``a / L = 1 - fraction``; ``0 < a < L``. The default design puts it at
        ``0.552 L``; eps_s grows about linearly with ``a`` (0.15 at 0.40 L, 0.30 at
        0.70 L), as the paper's open strain does with its rotating-unit length.
    b
        Hinge length: the ligament strip bridges the slit over ``b``.
    c
        Hinge thickness: the strip's width along the slit.
    d
        Sheet thickness (plane stress; W per reference volume does not depend on it).
    kerf
        Slit width.
    pocket
        Free slot either side of the ligament, along the slit, cut back to ``|r| = b/2``.
    notch
        V-notches on the closing side of the hinges: ``None`` for none, else the margin
        [deg] over each hinge's open-state rotation ``psi``. The notch of a hinge is the
        wedge with apex at the pin between the slit and the rays at ``+-(|psi| +
        notch) / 2``, clipped to the two pieces: it removes exactly the material that
        the rigid pieces would overlap in the open state, and its two faces meet along
        the bisector there.
    fractions
        Positions of the six pins along their slits (fractions from each slit's start);
        the entry ``TUNING_HINGE`` is replaced by ``1 - a / L``.
    """

    L: float = L_DEFAULT
    a: float = (1.0 - DEFAULT_FRACTIONS[TUNING_HINGE]) * L_DEFAULT
    b: float = 0.06 * L_DEFAULT
    c: float = 0.01 * L_DEFAULT
    d: float = 1.0e-3
    kerf: float = 0.01 * L_DEFAULT
    pocket: float = 0.025 * L_DEFAULT
    notch: float | None = 2.0
    fractions: tuple[float, ...] = field(default=DEFAULT_FRACTIONS)

    @classmethod
    def default(cls, L: float = L_DEFAULT) -> CellGeometry:
        """The default bistable design scaled to block side ``L`` [m].

        ``b = 0.06 L``, ``c = 0.01 L``, ``kerf = 0.01 L``, ``pocket = 0.025 L``,
        pins at the open-state poles of :func:`cellfea.pattern.bistable_supercell`
        (kinematic eps_s = 0.25). The paper's ``b = 0.1 L``, ``c = 0.025 L`` are not
        bistable in this cell (the open well hides under the closed branch); shorter,
        thinner ligaments make the barrier large against the hinges' bending energy
        (``docs/cell_design.md``).
        """
        k = L / L_DEFAULT
        base = cls()
        return replace(
            base,
            L=L,
            a=base.a * k,
            b=base.b * k,
            c=base.c * k,
            kerf=base.kerf * k,
            pocket=base.pocket * k,
            d=base.d * k,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready parameters (``fractions`` as a list)."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["fractions"] = list(self.fractions)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CellGeometry:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"CellGeometry: unknown parameters {sorted(unknown)}")
        kw = dict(d)
        if "fractions" in kw:
            kw["fractions"] = tuple(float(f) for f in kw["fractions"])
        return cls(**kw)

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(msg)

        L = self.L
        need(np.isfinite(L) and L > 0, f"L = {L!r} m: the block side must be > 0")
        for name in ("b", "c", "d", "kerf"):
            v = getattr(self, name)
            need(np.isfinite(v) and v > 0, f"{name} = {v!r} m: must be > 0")
        need(
            0 < self.a < L, f"a = {self.a!r} m: the tuning hinge position must lie in (0, L = {L})"
        )
        need(self.pocket >= 0, f"pocket = {self.pocket!r} m: must be >= 0")
        need(
            self.kerf < self.b,
            f"kerf = {self.kerf:.4g} m: the slit must be narrower than the hinge length, "
            f"allowed (0, b = {self.b:.4g})",
        )
        need(
            self.c < 0.2 * L,
            f"c = {self.c:.4g} m: hinge thickness allowed in (0, 0.2 L = {0.2 * L:.4g})",
        )
        need(
            self.notch is None or 0 <= self.notch < 30,
            f"notch = {self.notch!r} deg: the notch margin must be None or in [0, 30)",
        )
        need(
            len(self.fractions) == 6 and all(0 < f < 1 for f in self.fractions),
            f"fractions = {self.fractions!r}: need six pin positions in (0, 1)",
        )
        pat = self.pattern()
        for i in range(len(pat.hinges)):
            clear = self._clearance(pat, i)
            if clear == -np.inf and (
                self.b <= self._max_b(pat, i) or self._max_b(pat, i) <= 1.001 * self.kerf
            ):
                what = (
                    f"a = {self.a:.4g} m (a / L = {self.a / L:.3f})"
                    if i == TUNING_HINGE
                    else f"fractions[{i}] = {pat.hinges[i].fraction:.3f}"
                )
                raise ValueError(
                    f"{what}: the hinge window of hinge {i} ({pat.slits[i].name}, at fraction "
                    f"{pat.hinges[i].fraction:.3f}) runs past the corner of its block; move "
                    f"the pin inward (the tuning hinge validates for a / L in about 0.30 ... "
                    f"0.70 at the default b and c)"
                )
            if clear < self._min_material:
                bmax = self._max_b(pat, i)
                hint = (
                    f"at these c and pocket: b allowed in (kerf, {bmax:.4g})"
                    if self.b > bmax
                    else "the hinge is too thick for its window here: reduce c or pocket"
                )
                raise ValueError(
                    f"b = {self.b:.4g} m, c = {self.c:.4g} m, pocket = {self.pocket:.4g} m: "
                    f"the hinge window of hinge {i} ({pat.slits[i].name}, at fraction "
                    f"{pat.hinges[i].fraction:.3f}) "
                    + (
                        "runs past the corner of its block"
                        if clear == -np.inf
                        else f"leaves {clear:.4g} m of material to the next slit, need >= "
                        f"{self._min_material:.4g} m"
                    )
                    + f" ({hint})"
                )

        if self.notch is not None:
            self._check_notches(pat)

    def _check_notches(self, pat: CutPattern) -> None:
        psi = self.hinge_rotations()
        for i, ps in enumerate(psi):
            beta = 0.5 * (abs(ps) + np.deg2rad(self.notch))
            if 0.5 * self.c * np.tan(beta) >= 0.5 * self.b - 0.5 * self.kerf:
                raise ValueError(
                    f"notch = {self.notch} deg: hinge {i} turns {np.rad2deg(abs(ps)):.1f} deg "
                    f"in the open state and its notch would cut the ligament's root; need "
                    f"c tan(beta) < b - kerf (beta = {np.rad2deg(beta):.1f} deg): lengthen b, "
                    f"thin c, or use notch=None"
                )
        by_piece: dict[int, list[tuple[int, NDArray]]] = {}
        for i, s in enumerate(pat.slits):
            for side, poly, _ in self.notch_polygons(pat, i):
                k, back = (s.piece_a, 0j) if side == "a" else (s.piece_b, pat.shift_vector(s.shift))
                q = poly - back
                if _area(list(q)) < 0:
                    q = q[::-1]
                by_piece.setdefault(k, []).append((i, q))
        for k, polys in by_piece.items():
            for m in range(len(polys)):
                for n in range(m + 1, len(polys)):
                    (i, p), (j, q) = polys[m], polys[n]
                    ov = abs(_area(_clip(list(p), q)))
                    if ov > 1e-9 * self.L**2:
                        raise ValueError(
                            f"notch = {self.notch} deg: the notches of hinges {i} and {j} "
                            f"overlap on piece {pat.pieces[k].name} ({ov:.3g} m^2), which "
                            f"would cut it apart; use notch=None or move the pins (fractions, a)"
                        )

    # ------------------------------------------------------------------ derived
    @property
    def pin_fractions(self) -> tuple[float, ...]:
        """The six pin fractions with the tuning hinge at ``1 - a / L``."""
        fr = list(self.fractions)
        fr[TUNING_HINGE] = 1.0 - self.a / self.L
        return tuple(float(f) for f in fr)

    def pattern(self) -> CutPattern:
        """The cut pattern (pieces, slits, pins) of this cell, for the kinematics."""
        return with_fractions(triangle_supercell(self.L), self.pin_fractions)

    @property
    def lattice(self) -> NDArray:
        """Lattice vectors as columns ``[A1 A2]`` [m] (``2L e_x`` and ``L e_60``)."""
        return self.pattern().A

    @property
    def _min_material(self) -> float:
        return 0.5 * self.c

    def open_state(self) -> RigidState:
        """Kinematic open state of this cell's pin pattern (exact or nearest).

        The exact second state when the pattern is a bistable candidate, else the
        near-compatible state (local minimum of the frustration) closest to the
        default eps_s = 0.25.
        """
        return _open_state(self.L, self.pin_fractions)

    def hinge_rotations(self) -> NDArray:
        """Open-state relative rotation ``psi = theta_a - theta_b`` of each hinge [rad]."""
        return hinge_rotations(self.pattern(), self.open_state().theta)

    def cut_polygons(self, pattern: CutPattern, i: int) -> list[NDArray]:
        """Pocket window of hinge ``i`` (``c/2 + pocket`` along, ``b/2`` across), complex [m]."""
        X, t, _ = _frame(pattern, i)
        w = 0.5 * self.c + self.pocket
        hb = 0.5 * self.b
        return [X + np.array([-w - hb * 1j, w - hb * 1j, w + hb * 1j, -w + hb * 1j]) * t]

    def notch_polygons(self, pattern: CutPattern, i: int) -> list[tuple[str, NDArray, complex]]:
        """V-notch of hinge ``i``: ``(side, polygon, ray)`` for pieces a and b, complex [m].

        ``ray`` is the unit direction of the notch face from the pin (the face lies on
        ``X + u ray``, ``u > 0``).
        """
        if self.notch is None:
            return []
        psi = float(self.hinge_rotations()[i])
        X, t, _ = _frame(pattern, i)
        sg = -1.0 if psi > 0 else 1.0  # closing side along the slit
        beta = 0.5 * (abs(psi) + np.deg2rad(self.notch))
        R = 3.0 * self.L
        s = pattern.slits[i]
        out = []
        for side, piece, image, turn in (
            ("a", s.piece_a, 0j, sg),
            ("b", s.piece_b, pattern.shift_vector(s.shift), -sg),
        ):
            ray = sg * t * np.exp(1j * turn * beta)
            wedge = [X, X + R * sg * t, X + R * ray]
            verts = np.array([complex(*v) for v in pattern.pieces[piece].vertices]) + image
            poly = _clip(wedge, _inset_polygon(verts, 0.5 * self.kerf))
            if len(poly) >= 3 and abs(_area(poly)) > 1e-12 * self.L**2:
                out.append((side, np.asarray(poly), complex(ray)))
        return out

    def ligament_polygon(self, pattern: CutPattern, i: int, overlap: float = 0.0) -> NDArray:
        """The ligament strip of hinge ``i`` (``b`` across, ``c`` along), complex [m]."""
        X, t, _ = _frame(pattern, i)
        hc, hb = 0.5 * self.c, 0.5 * self.b + overlap
        return X + np.array([-hc - hb * 1j, hc - hb * 1j, hc + hb * 1j, -hc + hb * 1j]) * t

    def _clearance(self, pat: CutPattern, i: int) -> float:
        """Least material left between hinge ``i``'s cut-outs and the other slits [m]."""
        s = pat.slits[i]
        clear = np.inf
        for poly in self.cut_polygons(pat, i):
            X, t, _n = _frame(pat, i)
            for v in poly:
                r = ((v - X) / t).imag
                piece, image = (s.piece_a, 0j) if r > 0 else (s.piece_b, pat.shift_vector(s.shift))
                if abs(r) < 1e-15:
                    continue
                for p, q in _other_edges(pat, piece, i, image):
                    clear = min(clear, _dist_to_line(v, p, q) - 0.5 * self.kerf)
                # vertices must also stay inside the piece (not past the other edges)
                verts = np.array([complex(*x) for x in pat.pieces[piece].vertices]) + image
                inside = all(
                    ((v - verts[k]) / (verts[(k + 1) % 3] - verts[k])).imag >= -1e-15
                    for k in range(len(verts))
                )
                if not inside:
                    clear = -np.inf
        return float(clear)

    def _max_b(self, pat: CutPattern, i: int) -> float:
        lo, hi = self.kerf, self.L
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            trial = object.__new__(CellGeometry)
            for f in self.__dataclass_fields__:
                object.__setattr__(trial, f, getattr(self, f))
            object.__setattr__(trial, "b", mid)
            if trial._clearance(pat, i) >= self._min_material:
                lo = mid
            else:
                hi = mid
        return lo


# ---------------------------------------------------------------------- meshing
def _occ_polygon(occ, pts: NDArray) -> int:
    tags = [occ.addPoint(float(z.real), float(z.imag), 0.0) for z in pts]
    lines = [occ.addLine(tags[k], tags[(k + 1) % len(tags)]) for k in range(len(tags))]
    return occ.addPlaneSurface([occ.addCurveLoop(lines)])


def _inset_polygon(verts: NDArray, delta: float) -> NDArray:
    """Inset a convex CCW polygon (complex vertices) by ``delta``."""
    n = len(verts)
    lines = []
    for k in range(n):
        p, q = verts[k], verts[(k + 1) % n]
        t = (q - p) / abs(q - p)
        lines.append((p + 1j * t * delta, t))
    out = []
    for k in range(n):
        (p1, t1), (p2, t2) = lines[k - 1], lines[k]
        # p1 + s t1 = p2 + u t2
        A = np.array([[t1.real, -t2.real], [t1.imag, -t2.imag]])
        s = np.linalg.solve(A, [(p2 - p1).real, (p2 - p1).imag])[0]
        out.append(p1 + s * t1)
    return np.array(out)


def _images(A: NDArray) -> list[tuple[tuple[int, int], complex]]:
    return [
        ((n1, n2), complex(*(A @ np.array([n1, n2], dtype=float))))
        for n1 in (-1, 0, 1)
        for n2 in (-1, 0, 1)
    ]


def _frac(Ainv: NDArray, z: complex) -> NDArray:
    return Ainv @ np.array([z.real, z.imag])


def build_cell_mesh(
    geometry: CellGeometry,
    h_hinge: float = 0.25,
    h_max: float = 0.06,
    grading: float = 0.15,
    algorithm: int = 6,
    h_corner: float | None = None,
) -> CellMesh:
    """Mesh the periodic ``2L x L`` cell with gmsh: linear triangles, refined hinges.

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

    Returns
    -------
    CellMesh
        Vertices, CCW triangles, lattice ``[2L e_x, L e_60]``, one :class:`ContactPair`
        per slit (``shift_b`` nonzero for the three slits on the cell boundary),
        subdomains ``"hinge"`` and ``"hinge<i>"`` (ligament elements), and ``meta``.

    Notes
    -----
    The cell boundary runs along three slits, so it crosses material only inside the
    ligaments of those slits; their halves on opposite sides are meshed periodically
    (``gmsh.model.mesh.setPeriodic``), and boundary vertices match under the lattice
    translations. gmsh runs with ``General.Terminal = 0`` and is finalized on return,
    also on error (if gmsh was already initialised by the caller, only the model made
    here is removed).
    """
    import gmsh

    g = geometry
    pat = g.pattern()
    A = pat.A
    Ainv = np.linalg.inv(A)
    L = g.L
    size_h = h_hinge * g.c
    size_max = h_max * L
    if not (0 < size_h <= size_max):
        raise ValueError(
            f"h_hinge = {h_hinge!r} (x c) and h_max = {h_max!r} (x L): need "
            f"0 < h_hinge c <= h_max L"
        )
    if h_corner is not None and not (0 < h_corner <= h_hinge):
        raise ValueError(f"h_corner = {h_corner!r} (x c): need 0 < h_corner <= h_hinge = {h_hinge}")
    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize(readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    model_name = f"samm-cell-{id(g)}"
    gmsh.model.add(model_name)
    try:
        occ = gmsh.model.occ
        images = _images(A)
        corners = np.array(
            [0, A[0, 0] + 1j * A[1, 0], complex(*(A @ [1, 1])), A[0, 1] + 1j * A[1, 1]]
        )
        cell = _occ_polygon(occ, corners)
        pieces = [
            _occ_polygon(
                occ, _inset_polygon(np.array([complex(*v) for v in pc.vertices]), 0.5 * g.kerf)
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

        # ------------------------------------------------ classify boundary curves
        bnd = gmsh.model.getBoundary([(2, s) for s in surfaces], combined=True, oriented=False)
        curves = sorted({abs(tag) for _, tag in bnd})
        tol = 1e-7 * L
        side_of: dict[int, str] = {}
        groups: dict[tuple[int, str, tuple[int, int]], list[int]] = {}
        hinge_curves: list[int] = []
        centre: dict[int, complex] = {}
        for cv in curves:
            pts = gmsh.model.getBoundary([(1, cv)], combined=False, oriented=False)
            ends = [complex(*gmsh.model.getValue(0, abs(p), [])[:2]) for _, p in pts]
            m = complex(*occ.getCenterOfMass(1, cv)[:2])
            centre[cv] = m
            fr = [_frac(Ainv, e) for e in ends]
            on = None
            for k, val, name in (
                (1, 0.0, "bottom"),
                (1, 1.0, "top"),
                (0, 0.0, "left"),
                (0, 1.0, "right"),
            ):
                if all(abs(f[k] - val) < 1e-9 for f in fr):
                    on = name
            if on is not None:
                side_of[cv] = on
                continue
            on_notch = [
                (i, sd, off)
                for i, sd, off, X0, ray in notch_rays
                if abs(((m - X0) / ray).imag) < tol and ((m - X0) / ray).real > 0
            ]
            if on_notch:
                groups.setdefault(on_notch[0], []).append(cv)
                continue
            best = (np.inf, -1, (0, 0), 0.0, 0.0)
            for i, s in enumerate(pat.slits):
                p0, p1 = complex(*s.start), complex(*s.end)
                t = (p1 - p0) / abs(p1 - p0)
                for off, S in images:
                    loc = (m - p0 - S) / t
                    sc = min(max(loc.real, 0.0), abs(p1 - p0))
                    dist = abs(loc - sc)
                    if dist < best[0]:
                        best = (dist, i, off, loc.real, loc.imag)
            _, i, off, s_along, r = best
            Xs = complex(*pat.hinges[i].point) - complex(*pat.slits[i].start)
            s_pin = (
                Xs
                / (
                    (complex(*pat.slits[i].end) - complex(*pat.slits[i].start))
                    / pat.slits[i].length
                )
            ).real
            if abs(s_along - s_pin) <= 0.5 * g.c + tol and abs(r) <= 0.5 * g.b + tol:
                hinge_curves.append(cv)
                continue
            groups.setdefault((i, "a" if r > 0 else "b", off), []).append(cv)

        # ------------------------------------------------------- periodicity
        def pair(side_s: str, side_m: str, T: complex) -> int:
            n = 0
            masters = [c for c, s in side_of.items() if s == side_m]
            for cs in [c for c, s in side_of.items() if s == side_s]:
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

        gmsh.model.addPhysicalGroup(2, surfaces, name="cell")
        for (i, sd, off), cvs in sorted(groups.items()):
            gmsh.model.addPhysicalGroup(1, cvs, name=f"slit{i}_{sd}_{off[0]}_{off[1]}")
        if hinge_curves:
            gmsh.model.addPhysicalGroup(1, hinge_curves, name="hinge_faces")

        # ------------------------------------------------------- mesh size field
        balls = []
        for _, poly in lig_polys:
            ctr = complex(np.mean(poly))
            if not near_cell(np.array([ctr])):
                continue
            f = gmsh.model.mesh.field.add("Ball")
            gmsh.model.mesh.field.setNumber(f, "XCenter", ctr.real)
            gmsh.model.mesh.field.setNumber(f, "YCenter", ctr.imag)
            gmsh.model.mesh.field.setNumber(f, "ZCenter", 0.0)
            gmsh.model.mesh.field.setNumber(f, "Radius", 0.5 * g.b + g.c)
            gmsh.model.mesh.field.setNumber(f, "Thickness", grading * L)
            gmsh.model.mesh.field.setNumber(f, "VIn", size_h)
            gmsh.model.mesh.field.setNumber(f, "VOut", size_max)
            balls.append(f)
            if h_corner is not None:
                for z in poly:
                    fc = gmsh.model.mesh.field.add("Ball")
                    gmsh.model.mesh.field.setNumber(fc, "XCenter", z.real)
                    gmsh.model.mesh.field.setNumber(fc, "YCenter", z.imag)
                    gmsh.model.mesh.field.setNumber(fc, "ZCenter", 0.0)
                    gmsh.model.mesh.field.setNumber(fc, "Radius", 0.25 * g.c)
                    gmsh.model.mesh.field.setNumber(fc, "Thickness", g.c)
                    gmsh.model.mesh.field.setNumber(fc, "VIn", h_corner * g.c)
                    gmsh.model.mesh.field.setNumber(fc, "VOut", size_max)
                    balls.append(fc)
        fmin = gmsh.model.mesh.field.add("Min")
        gmsh.model.mesh.field.setNumbers(fmin, "FieldsList", balls)
        gmsh.model.mesh.field.setAsBackgroundMesh(fmin)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.Algorithm", algorithm)
        gmsh.option.setNumber("Mesh.ElementOrder", 1)
        gmsh.model.mesh.generate(2)

        # ------------------------------------------------------- extract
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

        # subdomains: ligament elements (centroid inside a ligament strip)
        cen = (x0 + x1 + x2) / 3.0
        cz = cen[0] + 1j * cen[1]
        subdomains: dict[str, NDArray] = {}
        hinge_any = np.zeros(t.shape[1], dtype=bool)
        for i, poly in lig_polys:
            X = complex(np.mean(poly))
            _, tt, _ = _frame(pat, i)
            loc = (cz - X) / tt
            inside = (np.abs(loc.real) <= 0.5 * g.c * (1 + 1e-9)) & (
                np.abs(loc.imag) <= 0.5 * g.b * (1 + 1e-9)
            )
            key = f"hinge{i}"
            prev = subdomains.get(key, np.zeros(0, dtype=np.int64))
            subdomains[key] = np.union1d(prev, np.flatnonzero(inside))
            hinge_any |= inside
        subdomains["hinge"] = np.flatnonzero(hinge_any)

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
        meta = {
            "min_angle_deg": float(np.rad2deg(ang.min())),
            "mesher": "gmsh",
            "gmsh_version": gmsh.__version__,
            "h_hinge_rel_c": h_hinge,
            "h_max_rel_L": h_max,
            "grading_rel_L": grading,
            "size_hinge": size_h,
            "size_max": size_max,
            "algorithm": algorithm,
            "n_nodes": int(p.shape[1]),
            "n_elems": int(t.shape[1]),
            "n_periodic_curves": int(n_top + n_right),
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
            size_h,
            size_max,
        )
        return CellMesh(
            p=p, t=t, lattice=A.copy(), contact=tuple(contact), subdomains=subdomains, meta=meta
        )
    finally:
        if own:
            gmsh.finalize()
        else:
            gmsh.model.setCurrent(model_name)
            gmsh.model.remove()


def rigid_positions(
    geometry: CellGeometry, mesh: CellMesh, state: RigidState | None = None
) -> NDArray:
    r"""Node positions of the mesh in a rigid-unit state (e.g. the open state).

    Each node moves with its piece, ``x = z_k (X - S) + w_k + lam S`` for a node of
    the image ``S`` of piece ``k``; ligament nodes are bent between the two pieces,
    ``x = x_pin + exp(i theta(r)) (X - X_pin)`` with ``theta`` linear in the distance
    ``r`` across the slit, which is continuous with both pieces and keeps every
    element positive (``1 +- psi c / (2 b) > 0``). A start for Newton on the open
    branch: the fluctuation ``x - lam X`` is periodic.

    Parameters
    ----------
    geometry
        The cell.
    mesh
        Its mesh.
    state
        Rigid-unit state; the kinematic open state by default.

    Returns
    -------
    NDArray
        Positions, shape ``(2, n_nodes)`` [m].
    """
    st = state if state is not None else geometry.open_state()
    pat = geometry.pattern()
    A = np.asarray(mesh.lattice, dtype=float)
    P = mesh.p[0] + 1j * mesh.p[1]
    x = np.full(P.shape, np.nan, dtype=complex)
    tol = 1e-9 * geometry.L
    for k, pc in enumerate(pat.pieces):
        V = np.array([complex(*v) for v in pc.vertices])
        for _, S in _images(A):
            W = V + S
            inside = np.isnan(x.real)
            for j in range(len(W)):
                e = W[(j + 1) % len(W)] - W[j]
                inside &= ((P - W[j]) * np.conj(e)).imag / abs(e) >= -tol
            x[inside] = st.z[k] * (P[inside] - S) + st.w[k] + st.lam * S
    for i, h in enumerate(pat.hinges):
        X0, t, _ = _frame(pat, i)
        psi = st.theta[h.piece_a] - st.theta[h.piece_b]
        psi = float(np.angle(np.exp(1j * psi)))
        for _, S in _images(A):
            loc = (P - X0 - S) / t
            lig = (np.abs(loc.real) <= 0.5 * geometry.c + tol) & (
                np.abs(loc.imag) <= 0.5 * geometry.b + tol
            )
            if not lig.any():
                continue
            X_open = st.z[h.piece_a] * X0 + st.w[h.piece_a] + st.lam * S
            th = st.theta[h.piece_b] + psi * (loc.imag[lig] / geometry.b + 0.5)
            x[lig] = X_open + np.exp(1j * th) * (P[lig] - X0 - S)
    if np.isnan(x.real).any():
        raise RuntimeError(f"{int(np.isnan(x.real).sum())} mesh nodes lie in no piece")
    return np.vstack((x.real, x.imag))
