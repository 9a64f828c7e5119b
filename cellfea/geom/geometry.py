"""The bistable kirigami cell: parameters and validation (its mesh: :mod:`cellfea.geom.meshing`).

The cell is the default design of :mod:`cellfea.geom.pattern`: a ``2L x L`` supercell of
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

from cellfea.geom.cellmesh import CellMesh
from cellfea.geom.kinematics import RigidState, classify, clip_polygon, near_states, polygon_area
from cellfea.geom.pattern import (
    DEFAULT_FRACTIONS,
    DEFAULT_LAM_OPEN,
    TUNING_HINGE,
    CutPattern,
    hinge_rotations,
    inset_polygon,
    lattice_images,
    slit_frame,
    triangle_supercell,
    with_fractions,
)

logger = logging.getLogger(__name__)

__all__ = ["CellGeometry", "rigid_positions"]

L_DEFAULT = 0.027  # block side [m] (the paper's L)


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
        pins at the open-state poles of :func:`cellfea.geom.pattern.bistable_supercell`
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
                if polygon_area(list(q)) < 0:
                    q = q[::-1]
                by_piece.setdefault(k, []).append((i, q))
        for k, polys in by_piece.items():
            for m in range(len(polys)):
                for n in range(m + 1, len(polys)):
                    (i, p), (j, q) = polys[m], polys[n]
                    ov = abs(polygon_area(clip_polygon(list(p), q)))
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
        return [_window(pattern, i, self.b, self.c, self.pocket)]

    def notch_polygons(self, pattern: CutPattern, i: int) -> list[tuple[str, NDArray, complex]]:
        """V-notch of hinge ``i``: ``(side, polygon, ray)`` for pieces a and b, complex [m].

        ``ray`` is the unit direction of the notch face from the pin (the face lies on
        ``X + u ray``, ``u > 0``).
        """
        if self.notch is None:
            return []
        psi = float(self.hinge_rotations()[i])
        X, t, _ = slit_frame(pattern, i)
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
            poly = clip_polygon(wedge, inset_polygon(verts, 0.5 * self.kerf))
            if len(poly) >= 3 and abs(polygon_area(poly)) > 1e-12 * self.L**2:
                out.append((side, np.asarray(poly), complex(ray)))
        return out

    def ligament_polygon(self, pattern: CutPattern, i: int, overlap: float = 0.0) -> NDArray:
        """The ligament strip of hinge ``i`` (``b`` across, ``c`` along), complex [m]."""
        X, t, _ = slit_frame(pattern, i)
        hc, hb = 0.5 * self.c, 0.5 * self.b + overlap
        return X + np.array([-hc - hb * 1j, hc - hb * 1j, hc + hb * 1j, -hc + hb * 1j]) * t

    def _clearance(self, pat: CutPattern, i: int) -> float:
        """Least material left between hinge ``i``'s cut-outs and the other slits [m]."""
        return _clearance(pat, i, self.b, self.c, self.pocket, self.kerf)

    def _max_b(self, pat: CutPattern, i: int) -> float:
        """The longest hinge ``b`` (bisection) whose window leaves ``_min_material``."""
        lo, hi = self.kerf, self.L
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if _clearance(pat, i, mid, self.c, self.pocket, self.kerf) >= self._min_material:
                lo = mid
            else:
                hi = mid
        return lo


def _window(pattern: CutPattern, i: int, b: float, c: float, pocket: float) -> NDArray:
    """The pocket window of hinge ``i``: ``c/2 + pocket`` along the slit, ``b/2`` across."""
    X, t, _ = slit_frame(pattern, i)
    w = 0.5 * c + pocket
    hb = 0.5 * b
    return X + np.array([-w - hb * 1j, w - hb * 1j, w + hb * 1j, -w + hb * 1j]) * t


def _clearance(pat: CutPattern, i: int, b: float, c: float, pocket: float, kerf: float) -> float:
    """Least material [m] between hinge ``i``'s window (of a hinge ``b`` long) and the other slits.

    ``-inf`` when a window vertex lies outside its piece. A function of the dimensions, not
    of a :class:`CellGeometry`: the validation bisects it over ``b`` (:meth:`_max_b`) at
    lengths that need not make a valid cell.
    """
    s = pat.slits[i]
    clear = np.inf
    X, t, _n = slit_frame(pat, i)
    for v in _window(pat, i, b, c, pocket):
        r = ((v - X) / t).imag
        piece, image = (s.piece_a, 0j) if r > 0 else (s.piece_b, pat.shift_vector(s.shift))
        if abs(r) < 1e-15:
            continue
        for p, q in _other_edges(pat, piece, i, image):
            clear = min(clear, _dist_to_line(v, p, q) - 0.5 * kerf)
        # vertices must also stay inside the piece (not past the other edges)
        verts = np.array([complex(*x) for x in pat.pieces[piece].vertices]) + image
        inside = all(
            ((v - verts[k]) / (verts[(k + 1) % 3] - verts[k])).imag >= -1e-15
            for k in range(len(verts))
        )
        if not inside:
            clear = -np.inf
    return float(clear)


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
        for _, S in lattice_images(A):
            W = V + S
            inside = np.isnan(x.real)
            for j in range(len(W)):
                e = W[(j + 1) % len(W)] - W[j]
                inside &= ((P - W[j]) * np.conj(e)).imag / abs(e) >= -tol
            x[inside] = st.z[k] * (P[inside] - S) + st.w[k] + st.lam * S
    for i, h in enumerate(pat.hinges):
        X0, t, _ = slit_frame(pat, i)
        psi = st.theta[h.piece_a] - st.theta[h.piece_b]
        psi = float(np.angle(np.exp(1j * psi)))
        for _, S in lattice_images(A):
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
