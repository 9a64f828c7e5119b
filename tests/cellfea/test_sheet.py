"""The resolved sheet: a tiled patch of FEA cells (cellfea.sheet.sheet, cellfea.sheet.sheet_row).

A tiled copy of a periodic state is an exact state of the patch: the patch's energy is
``n1 n2`` times the cell's and its residual ``sqrt(n1 n2)`` times the cell's (the same
nodal forces, repeated; round-off, rel 1e-12), and every cell's measured strain is the
cell's ``eps`` (the pairs' fluctuations cancel: 1e-13). Up the closed branch a
ligament touches its slit, so the patch's contact pairs are checked there too.
"""

from __future__ import annotations

import numpy as np
import pytest

from cellfea import CellGeometry, Material, SolverOptions, build_cell_mesh
from cellfea.fe.problem import CellProblem
from cellfea.sheet.sheet import tile_cell
from cellfea.sheet.sheet_row import tiled_state, two_phase_displacement, wall_profile
from cellfea.solver.newton import relax


@pytest.fixture(scope="module")
def cell():
    mesh = build_cell_mesh(CellGeometry.default(), h_hinge=1.0, h_max=0.2, h_corner=None)
    return mesh, CellProblem(mesh, Material.latex(), SolverOptions())


@pytest.mark.parametrize("shape", [(3, 1), (2, 2)])
def test_tiled_state_is_a_state_of_the_patch(cell, shape):
    mesh, cp = cell
    eps = 0.08
    q, ev = relax(cp, np.zeros(cp.n_dofs), eps)
    patch = tile_cell(mesh, *shape)
    pp = CellProblem(patch.mesh, cp.material, cp.options)
    qp = tiled_state(patch, pp, cp, q)
    evp = pp.evaluate(qp, eps)
    n = patch.n_cells
    assert evp.Pi == pytest.approx(n * ev.Pi, rel=1e-12)
    assert np.linalg.norm(evp.r) == pytest.approx(np.sqrt(n) * np.linalg.norm(ev.r), rel=1e-6)
    assert np.allclose(patch.cell_strain(pp.positions(qp, eps)), eps, rtol=0, atol=1e-13)
    assert pp.cell_area == pytest.approx(n * cp.cell_area, rel=1e-12)


def test_contact_pairs_of_the_patch_at_a_touching_state(cell):
    """A state with active contact: the patch sees every copy's contacts, no more, no fewer."""
    mesh, cp = cell
    q = np.zeros(cp.n_dofs)
    for eps in np.arange(0.04, 0.265, 0.04):  # up the closed branch: a ligament touches
        q, ev = relax(cp, q, eps)
    assert ev.n_contacts > 0
    patch = tile_cell(mesh, 2, 2)
    pp = CellProblem(patch.mesh, cp.material, cp.options)
    evp = pp.evaluate(tiled_state(patch, pp, cp, q), eps)
    assert evp.n_contacts == 4 * ev.n_contacts
    assert evp.Pi == pytest.approx(4 * ev.Pi, rel=1e-12)


def test_free_patch_keeps_only_inner_pairs(cell):
    mesh, _ = cell
    per = tile_cell(mesh, 3, 2)
    free = tile_cell(mesh, 3, 2, periodic=(True, False))
    n_pairs = len(mesh.contact)
    assert len(per.mesh.contact) == 6 * n_pairs
    crossing_a2 = sum(1 for p in mesh.contact if p.shift_b[1] != 0)
    assert len(free.mesh.contact) == 6 * n_pairs - 3 * crossing_a2  # the top row's pairs
    # the free direction's lattice vector is out of reach: no periodic pairs along it
    assert np.allclose(free.mesh.lattice[:, 1], 4 * mesh.lattice[:, 1])
    assert free.mesh.p.shape == per.mesh.p.shape
    assert np.array_equal(free.cell_of_element, np.repeat(np.arange(6), mesh.t.shape[1]))
    for name, idx in mesh.subdomains.items():
        assert free.mesh.subdomains[name].size == 6 * np.asarray(idx).size


def test_patch_counts_and_bad_input(cell):
    mesh, _ = cell
    patch = tile_cell(mesh, 4, 1)
    d = patch.to_dict()
    assert d["cells"] == 4
    assert d["elements"] == 4 * mesh.t.shape[1]
    # four copies in a ring share one seam each: 4 x (cell's seam vertices along A1)
    assert d["vertices"] < 4 * mesh.p.shape[1]
    for bad in [dict(n1=0, n2=1), dict(n1=2.5, n2=1), dict(n1=100, n2=100)]:
        with pytest.raises(ValueError, match="tile_cell"):
            tile_cell(mesh, **bad)
    with pytest.raises(ValueError, match="periodic"):
        tile_cell(mesh, 2, 2, periodic=(True,))


def test_wall_profile_of_a_tanh_pair():
    """A periodic tanh pair: 10-90 % width 2 w atanh(0.8) = 2.197 w (sampling error < 1 %)."""
    n, w = 40, 3.0
    x = np.arange(n) + 0.5
    e = 0.1 + 0.1 * (np.tanh((x - 10) / w) - np.tanh((x - 30) / w))
    width, (lo, hi) = wall_profile(e)
    assert lo == pytest.approx(0.1, abs=1e-3)
    assert hi == pytest.approx(0.3, abs=1e-3)
    assert width == pytest.approx(2 * w * np.arctanh(0.8), rel=0.01)
    assert np.isnan(wall_profile(np.full(10, 0.2))[0])


@pytest.mark.parametrize("free", [True, False])
def test_two_phase_seed_holds_the_mean_strain(free):
    P, eps_s, eps_m = 1.0, 0.27, 0.2
    X = np.stack([np.linspace(0.0, 3 * P, 3001), np.full(3001, 0.3)])
    u, s = two_phase_displacement(X, P, eps_s, eps_m, 0.05, free_transverse=free)
    x = X[0] + u[0]
    # one period later the row has stretched by eps_m exactly (trapezoid error ~1e-7)
    i1, i2 = 0, 1000
    assert (x[i2] - x[i1]) / P - 1.0 == pytest.approx(eps_m, abs=1e-6)
    assert s.min() == pytest.approx(0.0, abs=1e-3)
    assert s.max() == pytest.approx(1.0, abs=1e-3)
    with pytest.raises(ValueError, match="eps_mean"):
        two_phase_displacement(X, P, eps_s, 0.3, 0.05, free_transverse=free)


def test_front_measures_of_a_travelling_tanh():
    """A tanh front moving at 7 cells/s: speed within 0.5 %, width 2 w atanh(0.8) within 3 %."""
    from cellfea.sheet.sheet_front import front_measures

    n, w, v, eps_s = 40, 3.0, 7.0, 0.27
    t = np.linspace(0.0, 3.5, 71)
    x = np.arange(n) + 0.5
    S = np.array([0.5 * eps_s * (1 + np.tanh((x - 8 - v * tt) / w)) for tt in t])
    m = front_measures(t, S, eps_s, 0.054)
    assert m["speed_cells"] == pytest.approx(v, rel=5e-3)
    assert m["speed"] == pytest.approx(v * 0.054, rel=5e-3)
    assert m["width_cells"] == pytest.approx(2 * w * np.arctanh(0.8), rel=0.03)


def test_closed_end_start_in_lattice_coordinates():
    """The front's macroscopic start, in lattice coordinates.

    ``u = 0`` at ``xi = (0, m / 2)``; grad u = 0 behind the closed end and eps_s I ahead of
    it (central differences, 1e-7 of a cell: truncation ~1e-12); continuous across the step;
    the step ``s`` equal along every row at the same ``xi_1``.
    """
    from cellfea.sheet.sheet_front import closed_end_displacement

    A = np.array([[0.054, 0.0135], [0.0, 0.0233827]])
    eps_s, h = 0.27, 1e-7

    def grad(xi):
        X = A @ np.array([[xi[0], xi[0] + h, xi[0] - h, xi[0], xi[0]],
                          [xi[1], xi[1], xi[1], xi[1] + h, xi[1] - h]])
        u, _ = closed_end_displacement(X, A, eps_s, 1.0, 3)
        G_xi = np.column_stack([(u[:, 1] - u[:, 2]) / (2 * h), (u[:, 3] - u[:, 4]) / (2 * h)])
        return G_xi @ np.linalg.inv(A)

    assert np.allclose(grad((5.5, 2.0)), eps_s * np.eye(2), atol=1e-6)
    assert np.allclose(grad((-6.0, 0.5)), 0.0, atol=1e-6)
    u0, _ = closed_end_displacement(A @ np.array([[0.0], [1.5]]), A, eps_s, 1.0, 3)
    assert np.allclose(u0, 0.0, atol=1e-15)
    xi1 = np.linspace(0.0, 3.0, 3001)
    X = A @ np.stack([xi1, np.full_like(xi1, 2.5)])
    u, s = closed_end_displacement(X, A, eps_s, 1.0, 3)
    assert np.max(np.abs(np.diff(u, axis=1))) < 1e-3 * 0.054  # no jump along the strip
    _, s_low = closed_end_displacement(A @ np.stack([xi1, np.zeros_like(xi1)]), A, eps_s, 1.0, 3)
    assert np.allclose(s, s_low, atol=1e-15)
    assert s[1000] == pytest.approx(0.5, abs=1e-12)  # xi_1 = closed


@pytest.mark.slow
def test_resolved_row_periodic_both_ways_keeps_no_domains():
    """The resolved row seeded with a closed and an open domain relaxes to one phase.

    Both phases would share the row's transverse stretch, at a shear cost far above the
    wells (docs/resolved_sheet.md): every cell ends within 0.05 of eps_m, no cell near the
    closed (0) or open (0.27) well, at a residual below 1e-6 f_ref.
    """
    from cellfea import CellJob, MeshSpec, run_cell
    from cellfea.sheet.sheet_row import solve_patch

    run = run_cell(CellJob(mesh=MeshSpec(h_hinge=1.0, h_max=0.2, h_corner=None)))
    well = run.handover.mu.well
    cp = CellProblem(run.mesh, run.job.material, SolverOptions())
    st = solve_patch(run.mesh, cp.material, cp.options, (4, 1), (True, True), 0.2, cp,
                     well.q, well.eps_s, width=1.0)
    assert st.residual < 1e-6
    assert np.all(np.abs(st.strain - 0.2) < 0.05), st.strain


@pytest.mark.slow
def test_resolved_front_run_of_a_small_strip_descends():
    """run_front end to end on a free 3 x 2 strip of the c = 0.007 L cell, closed at one end.

    The seed's mismatch is relaxed before the clock starts (its energy falls by orders
    of magnitude, docs/resolved_sheet.md); every Kelvin-Voigt step then lowers the elastic
    energy (backward Euler: Pi_{n+1} + dissipation <= Pi_n, so Pi is non-increasing up to
    the solves' tolerance, 1e-6 relative), the closed column stays closed (below the
    middle strain) and the open cells open (within 0.03 of eps_s).
    """
    from cellfea import CellJob, MeshSpec, run_cell
    from cellfea.sheet.sheet_front import run_front

    g0 = CellGeometry.default()
    g = CellGeometry.from_dict({**g0.to_dict(), "c": 0.007 * g0.L})
    run = run_cell(CellJob(geometry=g, mesh=MeshSpec(h_hinge=1.0, h_max=0.2, h_corner=None)))
    well = run.handover.mu.well
    cp = CellProblem(run.mesh, run.job.material, SolverOptions())
    rec = run_front(run.mesh, run.job.material, SolverOptions(rtol=1e-5), (3, 2), cp, well.q,
                    well.eps_s, 1e3, 4e-3, 1e-3, 2e-3)
    assert rec.complete, rec.message
    E = np.asarray(rec.energies)
    assert np.all(np.diff(E) <= 1e-6 * E[0]), E
    last = rec.strains[-1]
    assert last[0] < 0.5 * well.eps_s
    assert np.all(np.abs(last[1:] - well.eps_s) < 0.03), last
