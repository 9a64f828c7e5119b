"""Drawings of the bistable cell: closed and open states, and the dimensioned cell.

Both drawings are made from the mesh that the solver gets (:func:`build_cell_mesh`),
so what is drawn is what is computed. The open state moves each piece rigidly by the
kinematic open state of its pin pattern (:meth:`CellGeometry.open_state`); ligament
elements follow the piece on their side of the slit, so the ligaments are drawn
broken at the pin (they bend in the real sheet).

Matplotlib's object API is used (no pyplot state); the functions return figures.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from numpy.typing import NDArray

from cellfea.geom.cellmesh import CellMesh
from cellfea.geom.geometry import CellGeometry
from cellfea.geom.meshing import build_cell_mesh
from cellfea.geom.pattern import TUNING_HINGE, slit_frame

logger = logging.getLogger(__name__)

__all__ = ["draw_cell", "draw_states", "save_drawings"]

PIECE_COLOURS = ("#9ecae1", "#fdae6b", "#a1d99b", "#bcbddc")
HINGE_COLOUR = "#d62728"


def _owners(geometry: CellGeometry, mesh: CellMesh) -> tuple[NDArray, NDArray]:
    """Piece index and lattice image (complex) of each element, by centroid."""
    pat = geometry.pattern()
    cen = mesh.p[:, mesh.t].mean(axis=1)
    cz = cen[0] + 1j * cen[1]
    owner = -np.ones(mesh.t.shape[1], dtype=int)
    image = np.zeros(mesh.t.shape[1], dtype=complex)
    for k, pc in enumerate(pat.pieces):
        V = np.array([complex(*v) for v in pc.vertices])
        for n1 in (-1, 0, 1):
            for n2 in (-1, 0, 1):
                S = complex(*(mesh.lattice @ np.array([n1, n2], dtype=float)))
                W = V + S
                inside = np.ones(len(cz), dtype=bool)
                for j in range(len(W)):
                    inside &= ((cz - W[j]) * np.conj(W[(j + 1) % len(W)] - W[j])).imag >= -1e-15
                owner[inside], image[inside] = k, S
    return owner, image


def _tile(ax, polys: NDArray, colours: list, lam: float, lattice: NDArray, n: int) -> None:
    for n1 in range(-n, n + 1):
        for n2 in range(-n, n + 1):
            S = lam * complex(*(lattice @ np.array([n1, n2], dtype=float)))
            z = polys + S
            verts = np.stack((z.real, z.imag), axis=-1)
            alpha = 1.0 if (n1, n2) == (0, 0) else 0.35
            ax.add_collection(
                PolyCollection(verts, facecolors=colours, edgecolors="none", alpha=alpha)
            )


def _cell_outline(ax, lattice: NDArray, lam: float) -> None:
    A = lam * lattice
    c = np.array([[0, 0], A[:, 0], A[:, 0] + A[:, 1], A[:, 1], [0, 0]])
    ax.plot(c[:, 0], c[:, 1], "k--", lw=0.8)


def draw_states(
    geometry: CellGeometry | None = None, mesh: CellMesh | None = None, n_images: int = 1
) -> Figure:
    """Closed (as-cut) and open states side by side, pieces and hinges labelled.

    Parameters
    ----------
    geometry
        The cell; the default design if ``None``.
    mesh
        Its mesh (built coarse if ``None``).
    n_images
        Lattice images drawn around the cell (faded).

    Returns
    -------
    Figure
        Two axes: closed at ``eps = 0`` and open at the kinematic ``eps_s``.
    """
    g = geometry if geometry is not None else CellGeometry.default()
    m = mesh if mesh is not None else build_cell_mesh(g, h_hinge=0.6, h_max=0.05)
    st = g.open_state()
    owner, image = _element_owners(g, m)
    hinge = np.zeros(m.t.shape[1], dtype=bool)
    hinge[m.subdomains.get("hinge", np.zeros(0, dtype=int))] = True
    P = m.p[0] + 1j * m.p[1]
    tri = P[m.t].T  # (n_elems, 3)
    colours = [
        HINGE_COLOUR if h else PIECE_COLOURS[k % 4] for k, h in zip(owner, hinge, strict=True)
    ]
    fig = Figure(figsize=(12, 5.2), layout="constrained")
    axes = fig.subplots(1, 2)
    ok = owner >= 0
    ref = tri - image[:, None]
    moved = (
        np.where(ok[:, None], st.z[owner][:, None] * ref + st.w[owner][:, None], tri)
        + st.lam * image[:, None]
    )
    for ax, polys, lam, title in (
        (axes[0], tri, 1.0, "closed (as cut), eps = 0"),
        (axes[1], moved, st.lam, f"open (rigid pieces), eps_s = {st.eps:.3f}"),
    ):
        _tile(
            ax,
            polys[ok],
            [c for c, o in zip(colours, ok, strict=True) if o],
            lam,
            m.lattice,
            n_images,
        )
        _cell_outline(ax, m.lattice, lam)
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_axis_off()
    centres = _label_pieces(axes, g.pattern(), st, m.lattice)
    _label_hinges(axes, g, st, centres)
    for ax, lam in ((axes[0], 1.0), (axes[1], st.lam)):
        A = lam * m.lattice
        span = A[:, 0] + A[:, 1]
        pad = 0.6 * g.L * lam
        ax.set_xlim(-pad, span[0] + pad)
        ax.set_ylim(-pad, span[1] + pad)
    return fig


def _element_owners(g: CellGeometry, m: CellMesh) -> tuple[NDArray, NDArray]:
    """:func:`_owners`, with each ligament element given to the piece on its side of the slit."""
    pat = g.pattern()
    owner, image = _owners(g, m)
    cen = m.p[:, m.t].mean(axis=1)
    cz = cen[0] + 1j * cen[1]
    for i, s in enumerate(pat.slits):
        key = f"hinge{i}"
        if key not in m.subdomains:
            continue
        e = m.subdomains[key]
        X, t, _ = slit_frame(pat, i)
        for off in range(-1, 2):
            for off2 in range(-1, 2):
                S = complex(*(m.lattice @ np.array([off, off2], dtype=float)))
                loc = (cz[e] - X - S) / t
                near = (np.abs(loc.real) <= g.c) & (np.abs(loc.imag) <= g.b)
                a_side = near & (loc.imag > 0)
                b_side = near & (loc.imag <= 0)
                owner[e[a_side]], image[e[a_side]] = s.piece_a, S
                owner[e[b_side]] = s.piece_b
                image[e[b_side]] = S + pat.shift_vector(s.shift)
    return owner, image


def _label_pieces(axes, pat, st, lattice: NDArray) -> tuple[list[complex], list[complex]]:
    """Name each piece at its centroid in both states; the centroids and their images."""
    centres: tuple[list[complex], list[complex]] = ([], [])
    for k, pc in enumerate(pat.pieces):
        c0 = np.mean([complex(*v) for v in pc.vertices])
        axes[0].annotate(pc.name, (c0.real, c0.imag), ha="center", va="center", fontsize=11,
                         weight="bold")
        c1 = st.z[k] * c0 + st.w[k]
        axes[1].annotate(pc.name, (c1.real, c1.imag), ha="center", va="center", fontsize=11,
                         weight="bold")
        for lam, c, out in ((1.0, c0, centres[0]), (st.lam, c1, centres[1])):
            for n1 in (-1, 0, 1):
                for n2 in (-1, 0, 1):
                    out.append(c + lam * complex(*(lattice @ np.array([n1, n2], float))))
    return centres


def _label_hinges(axes, g: CellGeometry, st, centres: tuple[list[complex], list[complex]]
                  ) -> None:
    """Mark each pin and name it (with its rotation in the open state), off the piece labels."""
    psi = np.rad2deg(g.hinge_rotations())
    box = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8}
    for i, h in enumerate(g.pattern().hinges):
        X = complex(*h.point)
        Xo = st.z[h.piece_a] * X + st.w[h.piece_a]
        for ax, P, text, cen in (
            (axes[0], X, f"h{i}", centres[0]),
            (axes[1], Xo, f"h{i} {psi[i]:+.0f}°", centres[1]),
        ):
            ax.plot(P.real, P.imag, "k.", ms=4)
            d = _away(P, cen, g.L)  # off the pin, away from the nearest piece labels
            ax.annotate(text, (P.real, P.imag), xytext=(14 * d.real, 14 * d.imag),
                        textcoords="offset points", fontsize=8, bbox=box,
                        ha="left" if d.real >= 0 else "right",
                        va="bottom" if d.imag >= 0 else "top")


def _away(P: complex, centres: list[complex], L: float) -> complex:
    """Unit direction from the piece labels near ``P`` (within 0.6 L) to ``P``."""
    near = [c for c in centres if abs(c - P) < 0.6 * L] or centres
    w = sum((P - c) / max(abs(P - c), 1e-12) ** 2 for c in near)
    return w / abs(w) if abs(w) > 0 else complex(1, 1) / abs(complex(1, 1))


def _dim_small(ax, p: complex, q: complex, text: str, offset: complex, reach: float,
               colour: str = "k") -> None:
    """A dimension too short for ``<->``: arrows from outside pointing at p and q.

    The extension lines run from p and q by ``offset``; the arrows come in from ``reach``
    beyond each end, and the label sits past the second arrow's tail.
    """
    p2, q2 = p + offset, q + offset
    u = (q - p) / abs(q - p)
    for a, b in ((p, p2), (q, q2)):
        ax.plot([a.real, b.real], [a.imag, b.imag], color=colour, lw=0.5)
    for tip, tail in ((p2, p2 - reach * u), (q2, q2 + reach * u)):
        ax.annotate("", xy=(tip.real, tip.imag), xytext=(tail.real, tail.imag),
                    arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.0})
    lab = q2 + 1.5 * reach * u
    ax.annotate(text, (lab.real, lab.imag), ha="center", va="center", color=colour, fontsize=10)


def _dim(ax, p: complex, q: complex, text: str, offset: complex, colour: str = "k") -> None:
    """A dimension arrow from p to q, shifted by offset, with a label."""
    p2, q2 = p + offset, q + offset
    ax.annotate(
        "",
        xy=(q2.real, q2.imag),
        xytext=(p2.real, p2.imag),
        arrowprops={"arrowstyle": "<->", "color": colour, "lw": 1.0},
    )
    for a, b in ((p, p2), (q, q2)):
        ax.plot([a.real, b.real], [a.imag, b.imag], color=colour, lw=0.5)
    mid = 0.5 * (p2 + q2) + 0.35 * offset
    ax.annotate(text, (mid.real, mid.imag), ha="center", va="center", color=colour, fontsize=10)


def draw_cell(geometry: CellGeometry | None = None, mesh: CellMesh | None = None) -> Figure:
    """The periodic cell with ``L``, ``a``, ``b``, ``c`` and the kerf marked.

    Parameters
    ----------
    geometry
        The cell; the default design if ``None``.
    mesh
        Its mesh (built coarse if ``None``).

    Returns
    -------
    Figure
        The whole cell (left) and a close-up of the tuning hinge (right).
    """
    g = geometry if geometry is not None else CellGeometry.default()
    m = mesh if mesh is not None else build_cell_mesh(g, h_hinge=0.6, h_max=0.05)
    pat = g.pattern()
    fig = Figure(figsize=(13, 5), layout="constrained")
    ax, axz = fig.subplots(1, 2, width_ratios=[2.2, 1])
    # boundary edges of the mesh (material outline) and hinge elements
    edges = np.concatenate([m.t[[0, 1]], m.t[[1, 2]], m.t[[2, 0]]], axis=1)
    key = np.sort(edges, axis=0)
    _, inv, cnt = np.unique(key, axis=1, return_inverse=True, return_counts=True)
    bnd = edges[:, cnt[inv.ravel()] == 1]
    segs = np.stack((m.p[:, bnd[0]].T, m.p[:, bnd[1]].T), axis=1)
    hinge = m.subdomains.get("hinge", np.zeros(0, dtype=int))
    P = m.p[0] + 1j * m.p[1]
    for a in (ax, axz):
        a.add_collection(
            PolyCollection(
                np.stack((P[m.t].T.real, P[m.t].T.imag), axis=-1),
                facecolors="#dddddd",
                edgecolors="none",
            )
        )
        if len(hinge):
            z = P[m.t[:, hinge]].T
            a.add_collection(
                PolyCollection(
                    np.stack((z.real, z.imag), axis=-1), facecolors=HINGE_COLOUR, edgecolors="none"
                )
            )
        a.add_collection(LineCollection(segs, colors="k", linewidths=0.6))
        a.set_aspect("equal")
        a.set_axis_off()
    _cell_outline(ax, m.lattice, 1.0)
    L = g.L
    # L along the bottom edge of U0, a along the tuning slit
    _dim(ax, 0j, complex(L, 0), "L", -0.12j * L)
    s = pat.slits[TUNING_HINGE]
    p1, X = complex(*s.end), complex(*pat.hinges[TUNING_HINGE].point)
    _dim(ax, X, p1, "a", -0.22j * L, colour="tab:blue")
    for pc in pat.pieces:
        c0 = np.mean([complex(*v) for v in pc.vertices])
        ax.annotate(pc.name, (c0.real, c0.imag), ha="center", fontsize=11, weight="bold")
    for i, h in enumerate(pat.hinges):
        X = complex(*h.point)
        ax.annotate(
            f"h{i}", (X.real, X.imag), xytext=(4, 4), textcoords="offset points", fontsize=8
        )
    A = m.lattice
    ax.set_xlim(-0.15 * L, (A[0, 0] + A[0, 1]) + 0.15 * L)
    ax.set_ylim(-0.35 * L, A[1, 1] + 0.1 * L)
    ax.set_title(f"periodic cell 2L x L (L = {L * 1e3:.1f} mm): pieces U0 D0 U1 D1, hinges h0..h5")
    # close-up of an interior hinge: b across the slit, c along it, kerf
    zoom = next(i for i, sl in enumerate(pat.slits) if sl.shift == (0, 0))
    X, t, n = slit_frame(pat, zoom)
    if g.hinge_rotations()[zoom] > 0:  # keep the kerf mark on the opening side
        t, n = -t, n
    hb, hc = 0.5 * g.b, 0.5 * g.c
    _dim(axz, X - hb * n - hc * t, X + hb * n - hc * t, "b", -(hc + 0.03 * L) * t)
    _dim_small(axz, X + hb * n - hc * t, X + hb * n + hc * t, "c", 0.03 * L * n, 0.025 * L)
    far = X - (hc + 0.12 * L) * t  # on the open slit beyond the b dimension
    _dim_small(axz, far - 0.5 * g.kerf * n, far + 0.5 * g.kerf * n, "kerf", 0.0j, 0.025 * L)
    w = 0.3 * L
    axz.set_xlim(X.real - 0.5 * w, X.real + 0.5 * w)
    axz.set_ylim(X.imag - 0.5 * w, X.imag + 0.5 * w)
    axz.set_title(
        f"hinge h{zoom}: b = {g.b / L:.3g} L (hinge length),\nc = {g.c / L:.3g} L (hinge "
        f"thickness), kerf = {g.kerf / L:.3g} L (slit)"
    )
    return fig


def save_drawings(
    outdir: Path | str, geometry: CellGeometry | None = None, dpi: int = 100
) -> list[Path]:
    """Write ``cell_states.png`` and ``cell_dimensions.png`` into ``outdir``.

    Parameters
    ----------
    outdir
        Folder (created if missing).
    geometry
        The cell; the default design if ``None``.
    dpi
        Resolution.

    Returns
    -------
    list of Path
        The files written.
    """
    g = geometry if geometry is not None else CellGeometry.default()
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    m = build_cell_mesh(g, h_hinge=0.6, h_max=0.05)
    paths = []
    for name, fig in (
        ("cell_states.png", draw_states(g, m)),
        ("cell_dimensions.png", draw_cell(g, m)),
    ):
        path = out / name
        fig.savefig(path, dpi=dpi)
        paths.append(path)
        logger.info("wrote %s", path)
    return paths
