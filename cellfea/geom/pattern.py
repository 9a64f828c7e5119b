r"""Cut patterns: rigid pieces, slits and pin hinges of a periodic kirigami cell.

A :class:`CutPattern` is the one description of a cell that both the rigid-unit
kinematics (:mod:`cellfea.geom.kinematics`) and the gmsh geometry
(:mod:`cellfea.geom.geometry`) read, so the cell that is meshed is the cell that was
checked.

Conventions
-----------
- Points are complex numbers ``x + i y`` inside the kinematics and ``(x, y)`` tuples
  here. The lattice vectors are ``A1, A2`` (columns of :attr:`CutPattern.lattice`).
- A piece ``k`` moves rigidly, ``X -> z_k X + w_k`` with ``|z_k| = 1``.
- A hinge joins piece ``a`` at the reference point ``X`` to the image of piece ``b``
  shifted by ``S = n1 A1 + n2 A2`` (the hinge's ``shift``), i.e. to the material point
  ``X - S`` of piece ``b``. Under ``Fbar = lam I`` the image moves with the lattice,
  which gives the pin condition, linear in ``(lam, z, w)``:

  .. math:: z_a X + w_a = z_b (X - S) + w_b + \lambda S

- A slit is the straight segment ``start -> end`` that separated two pieces before
  cutting (a shared edge of the block tiling); hinges sit on slits at a ``fraction``
  of their length measured from ``start``.

The default bistable design (:func:`bistable_supercell`) is a ``2L x L`` supercell of
the triangle tiling with four triangles ``U0, D0, U1, D1`` and one pin on each of the
six shared edges, derived by the constructive recipe of ``docs/cell_design.md``:
prescribe the open state (each piece's rotation at ``lam_s``), then put each pin at the pole of the
closed-to-open relative motion of the two pieces it joins
(:func:`place_hinges_at_poles`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_FRACTIONS",
    "DEFAULT_LAM_OPEN",
    "DEFAULT_THETA_OPEN_DEG",
    "TUNING_HINGE",
    "CutPattern",
    "Hinge",
    "Piece",
    "Slit",
    "bistable_supercell",
    "hinge_rotations",
    "inset_polygon",
    "lattice_images",
    "place_hinges_at_poles",
    "slit_frame",
    "triangle_supercell",
    "with_fractions",
]

SQRT3 = float(np.sqrt(3.0))

#: Open-state lattice stretch of the default design, ``lam_s = 1 + eps_s``.
DEFAULT_LAM_OPEN = 1.25
#: Open-state rotations of ``U0, D0, U1, D1`` in degrees (``docs/cell_design.md``,
#: "The design").
DEFAULT_THETA_OPEN_DEG = (58.1, -65.0, 32.6, -18.7)
#: Index of the hinge whose position along its slit is the parameter ``a`` (see
#: ``docs/cell_design.md``: moving it tunes eps_s the most).
TUNING_HINGE = 4

Point = tuple[float, float]


@dataclass(frozen=True)
class Piece:
    """A rigid piece: a polygon in the reference (closed, as-cut) configuration.

    Attributes
    ----------
    name
        Label, e.g. ``"U0"``.
    vertices
        Corners, counter-clockwise, ``((x0, y0), (x1, y1), ...)`` [m].
    """

    name: str
    vertices: tuple[Point, ...]

    @property
    def xy(self) -> NDArray:
        """Corners as an array of shape ``(2, n)`` [m]."""
        return np.asarray(self.vertices, dtype=float).T


@dataclass(frozen=True)
class Slit:
    """A straight cut between pieces ``a`` and ``b`` (their shared edge before cutting).

    Attributes
    ----------
    name
        Label, e.g. ``"U0|D0"``.
    piece_a, piece_b
        Indices into :attr:`CutPattern.pieces`; ``a`` lies to the left of
        ``start -> end``, the image of ``b`` to the right.
    start, end
        End points of the cut [m] in the cell's coordinates (on piece ``a``).
    shift
        Lattice offset ``(n1, n2)`` of the image of ``b`` across this slit.
    """

    name: str
    piece_a: int
    piece_b: int
    start: Point
    end: Point
    shift: tuple[int, int] = (0, 0)

    def point_at(self, fraction: float) -> Point:
        """Point at ``fraction`` of the way from ``start`` to ``end``."""
        (x0, y0), (x1, y1) = self.start, self.end
        return (x0 + fraction * (x1 - x0), y0 + fraction * (y1 - y0))

    @property
    def length(self) -> float:
        """Length of the cut [m]."""
        (x0, y0), (x1, y1) = self.start, self.end
        return float(np.hypot(x1 - x0, y1 - y0))


@dataclass(frozen=True)
class Hinge:
    """A pin joining piece ``a`` at ``point`` to the image of piece ``b``.

    Attributes
    ----------
    name
        Label.
    piece_a, piece_b
        Piece indices.
    point
        Reference position ``X`` [m] (a material point of piece ``a``).
    shift
        Lattice offset ``(n1, n2)`` of the image of ``b``; ``X - S`` is on piece ``b``.
    slit, fraction
        The slit the hinge interrupts and its position along it (``None`` for
        patterns without slits, e.g. pin-jointed test lattices).
    """

    name: str
    piece_a: int
    piece_b: int
    point: Point
    shift: tuple[int, int] = (0, 0)
    slit: int | None = None
    fraction: float | None = None


@dataclass(frozen=True)
class CutPattern:
    """A periodic cell of rigid pieces joined by pins and separated by slits.

    Attributes
    ----------
    lattice
        Lattice vectors ``((A1x, A2x), (A1y, A2y))``: columns ``A1, A2`` [m].
    pieces, hinges, slits
        The pieces, the pins, and the straight cuts.
    name
        Label of the design.
    lam_open, theta_open
        The prescribed open state of a constructed design (lattice stretch and piece
        rotations [rad]), or ``None``.
    """

    lattice: tuple[Point, Point]
    pieces: tuple[Piece, ...]
    hinges: tuple[Hinge, ...]
    slits: tuple[Slit, ...] = ()
    name: str = ""
    lam_open: float | None = None
    theta_open: tuple[float, ...] | None = None

    @property
    def A(self) -> NDArray:
        """Lattice vectors as columns, shape ``(2, 2)`` [m]."""
        return np.asarray(self.lattice, dtype=float)

    @property
    def n_pieces(self) -> int:
        """Number of rigid pieces per cell."""
        return len(self.pieces)

    @property
    def cell_area(self) -> float:
        """Area of the periodic cell ``|det A|`` [m^2]."""
        return float(abs(np.linalg.det(self.A)))

    def shift_vector(self, shift: tuple[int, int]) -> complex:
        """Lattice vector ``n1 A1 + n2 A2`` of an offset, as a complex number [m]."""
        s = self.A @ np.asarray(shift, dtype=float)
        return complex(s[0], s[1])


def _triangle(p: NDArray) -> tuple[Point, ...]:
    return tuple((float(x), float(y)) for x, y in p)


def triangle_supercell(L: float = 1.0) -> CutPattern:
    """The ``2L x L`` supercell of the equilateral triangle tiling, without hinges.

    Lattice ``A1' = 2 L e_x``, ``A2' = L (1/2, sqrt(3)/2)``; pieces ``U0, D0, U1, D1``
    (up, down, up, down); six slits, one on each shared edge (three inside the cell,
    three on its boundary).

    Parameters
    ----------
    L
        Block side [m].

    Returns
    -------
    CutPattern
        Pieces and slits; ``hinges`` is empty.
    """
    a1 = np.array([L, 0.0])
    a2 = np.array([0.5 * L, 0.5 * SQRT3 * L])
    o = np.zeros(2)
    tri = {
        "U0": np.array([o, a1, a2]),
        "D0": np.array([a1, a1 + a2, a2]),
        "U1": np.array([a1, 2 * a1, a1 + a2]),
        "D1": np.array([2 * a1, 2 * a1 + a2, a1 + a2]),
    }
    pieces = tuple(Piece(k, _triangle(v)) for k, v in tri.items())
    U0, D0, U1, D1 = 0, 1, 2, 3

    def pt(v: NDArray) -> Point:
        return (float(v[0]), float(v[1]))

    # each slit: a on the left of start->end, b's image on the right
    slits = (
        Slit("U0|D0'", U0, D0, pt(o), pt(a1), (0, -1)),
        Slit("U0|D0", U0, D0, pt(a1), pt(a2)),
        Slit("U0|D1'", U0, D1, pt(a2), pt(o), (-1, 0)),
        Slit("D1|U1", D1, U1, pt(a1 + a2), pt(2 * a1)),
        Slit("U1|D1'", U1, D1, pt(a1), pt(2 * a1), (0, -1)),
        Slit("U1|D0", U1, D0, pt(a1 + a2), pt(a1)),
    )
    lattice = ((2 * L, 0.5 * L), (0.0, 0.5 * SQRT3 * L))
    return CutPattern(lattice, pieces, (), slits, name="triangle-supercell")


def with_fractions(pattern: CutPattern, fractions: tuple[float, ...]) -> CutPattern:
    """Put one pin on each slit at the given fractions of its length.

    Parameters
    ----------
    pattern
        A pattern with slits.
    fractions
        One value in ``(0, 1)`` per slit, measured from the slit's ``start``.

    Returns
    -------
    CutPattern
        The pattern with ``hinges`` replaced.
    """
    if len(fractions) != len(pattern.slits):
        raise ValueError(f"need {len(pattern.slits)} fractions, got {len(fractions)}")
    hinges = tuple(
        Hinge(f"h{i}:{s.name}", s.piece_a, s.piece_b, s.point_at(f), s.shift, i, float(f))
        for i, (s, f) in enumerate(zip(pattern.slits, fractions, strict=True))
    )
    return replace(pattern, hinges=hinges)


def place_hinges_at_poles(
    pattern: CutPattern, lam_open: float, theta_open: NDArray
) -> tuple[CutPattern, NDArray]:
    r"""Constructive recipe: one pin per slit, at the pole of the relative motion.

    Given an open state (lattice stretch ``lam_open`` and rotations ``theta_open``),
    each pin on slit ``i`` at ``X_i = start_i + f_i (end_i - start_i)`` must satisfy

    .. math:: (z_a - z_b) X_i + w_a - w_b + (z_b - \lambda) S_i = 0,

    real-linear in the fractions ``f_i`` and the translations ``w`` (``w_0 = 0``). With
    one pin per slit and ``n_slits = 2 (n_pieces - 1)`` this is a square system.

    Parameters
    ----------
    pattern
        Pieces and slits (hinges are ignored).
    lam_open
        Open-state stretch ``1 + eps_s``.
    theta_open
        Open-state rotation of each piece [rad], shape ``(n_pieces,)``.

    Returns
    -------
    pattern
        The pattern with the pins placed (``lam_open``, ``theta_open`` recorded).
    w_open
        Open-state translations, complex, shape ``(n_pieces,)`` [m].

    Raises
    ------
    ValueError
        If the system is not square or singular (e.g. no relative rotation).
    """
    theta = np.asarray(theta_open, dtype=float)
    n_p, n_s = pattern.n_pieces, len(pattern.slits)
    if theta.shape != (n_p,):
        raise ValueError(f"theta_open must have shape ({n_p},), got {theta.shape}")
    if n_s != 2 * (n_p - 1):
        raise ValueError(f"pole placement needs 2 (n_pieces - 1) = {2 * (n_p - 1)} slits")
    z = np.exp(1j * theta)
    # unknowns: f_0..f_{n_s-1} (real), Re w_1.., Im w_1..
    M = np.zeros((2 * n_s, n_s + 2 * (n_p - 1)))
    rhs = np.zeros(2 * n_s)
    for i, s in enumerate(pattern.slits):
        p0 = complex(*s.start)
        e = complex(*s.end) - p0
        S = pattern.shift_vector(s.shift)
        dz = z[s.piece_a] - z[s.piece_b]
        c_f = dz * e
        const = dz * p0 + (z[s.piece_b] - lam_open) * S
        M[2 * i, i], M[2 * i + 1, i] = c_f.real, c_f.imag
        for k, sign in ((s.piece_a, 1.0), (s.piece_b, -1.0)):
            if k == 0:
                continue
            jr, ji = n_s + (k - 1), n_s + (n_p - 1) + (k - 1)
            M[2 * i, jr] += sign
            M[2 * i + 1, ji] += sign
        rhs[2 * i], rhs[2 * i + 1] = -const.real, -const.imag
    cond = np.linalg.cond(M)
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(f"pole placement is singular (condition number {cond:.3g})")
    sol = np.linalg.solve(M, rhs)
    fractions = tuple(float(f) for f in sol[:n_s])
    w = np.zeros(n_p, dtype=complex)
    w[1:] = sol[n_s : n_s + n_p - 1] + 1j * sol[n_s + n_p - 1 :]
    out = with_fractions(pattern, fractions)
    out = replace(out, lam_open=float(lam_open), theta_open=tuple(float(t) for t in theta))
    return out, w


def hinge_rotations(pattern: CutPattern, theta: NDArray) -> NDArray:
    """Relative rotation ``theta_a - theta_b`` at each hinge [rad].

    Parameters
    ----------
    pattern
        The pattern.
    theta
        Piece rotations [rad], shape ``(n_pieces,)``.

    Returns
    -------
    NDArray
        Shape ``(n_hinges,)``, wrapped to ``(-pi, pi]``.
    """
    th = np.asarray(theta, dtype=float)
    d = np.array([th[h.piece_a] - th[h.piece_b] for h in pattern.hinges])
    return np.angle(np.exp(1j * d))


def bistable_supercell(
    L: float = 1.0,
    lam_open: float = DEFAULT_LAM_OPEN,
    theta_open_deg: tuple[float, ...] = DEFAULT_THETA_OPEN_DEG,
) -> CutPattern:
    """The default bistable design: triangle supercell with pins at the open-state poles.

    Parameters
    ----------
    L
        Block side [m].
    lam_open
        Prescribed open-state stretch ``1 + eps_s``.
    theta_open_deg
        Prescribed rotations of ``U0, D0, U1, D1`` [deg].

    Returns
    -------
    CutPattern
        Four pieces, six slits, six pins.

    Examples
    --------
    >>> p = bistable_supercell()
    >>> [round(h.fraction, 2) for h in p.hinges]
    [0.2, 0.29, 0.42, 0.9, 0.45, 0.1]
    """
    base = triangle_supercell(L)
    pat, _ = place_hinges_at_poles(base, lam_open, np.deg2rad(np.asarray(theta_open_deg)))
    return replace(pat, name="bistable-supercell")


#: Pin fractions of the default design, in slit order (``docs/cell_design.md`` quotes them
#: rounded: 0.204, 0.289, 0.414, 0.900, 0.447, 0.100).
DEFAULT_FRACTIONS: tuple[float, ...] = tuple(
    float(h.fraction) for h in bistable_supercell().hinges if h.fraction is not None
)


# ---------------------------------------------------------------- polygon helpers


def slit_frame(pattern: CutPattern, i: int) -> tuple[complex, complex, complex]:
    """Origin (pin), unit tangent and left normal of hinge ``i``'s slit."""
    s = pattern.slits[i]
    t = complex(*s.end) - complex(*s.start)
    t /= abs(t)
    h = pattern.hinges[i]
    return complex(*h.point), t, 1j * t


def inset_polygon(verts: NDArray, delta: float) -> NDArray:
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


def lattice_images(A: NDArray) -> list[tuple[tuple[int, int], complex]]:
    """The nine lattice offsets ``(n1, n2)``, ``n1, n2`` in -1..1, with their shifts ``A n``."""
    return [
        ((n1, n2), complex(*(A @ np.array([n1, n2], dtype=float))))
        for n1 in (-1, 0, 1)
        for n2 in (-1, 0, 1)
    ]
