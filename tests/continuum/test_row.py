"""Static rows of cells in the structure models (continuum.row).

Closed forms: a homogeneous row at ``eps`` stores ``W = 3 chi(eps)`` per area in every
model (no shear, no gradient); the derivatives are checked by central differences
(step 1e-7 of the fluctuation scale: truncation ~1e-8 relative); a row periodic both
ways cannot keep two phases (they would share the transverse stretch, at a shear cost
``(3/4) mu eps_m^2`` far above the wells' depth when ``mu >> chi``) and relaxes to the
homogeneous state.
"""

from __future__ import annotations

import numpy as np
import pytest

from continuum.row import _RowEnergy, row_mesh, solve_row_model

L = 0.027
COEFFS = np.array([55.0, -2260.0, 25500.0, 52700.0, -983000.0, 2038000.0])  # a cell's chi [Pa]
MU = 6700.0


def chi(e: float) -> float:
    return float(sum(c * e ** (k + 2) for k, c in enumerate(COEFFS)))


@pytest.mark.parametrize(("refine", "length"), [(1, None), (3, None), (2, L)])
def test_homogeneous_row_stores_three_chi(refine, length):
    rm = row_mesh(4, 1, L, refine, periodic=(True, True))
    eps = 0.12
    st = solve_row_model(rm, "lattice" if length is None else "length", COEFFS, MU, eps,
                         eps * rm.mesh.p, length=length, domain=(0.0, 0.35))
    assert st.W == pytest.approx(3 * chi(eps), rel=1e-9)
    assert np.allclose(st.strain, eps, rtol=0, atol=1e-10)


@pytest.mark.parametrize("length", [None, L])
def test_row_energy_gradient_and_hessian_by_differences(length):
    rm = row_mesh(3, 2, L, 2)
    en = _RowEnergy(rm, COEFFS, MU, 0.1, length, (0.0, 0.35))
    rng = np.random.default_rng(3)
    z = 1e-3 * rng.standard_normal(en.T.shape[1])
    _, g, K = en.derivatives(z, exact=True)
    d = rng.standard_normal(z.size)
    h = 1e-7
    fd = (en.energy(z + h * d) - en.energy(z - h * d)) / (2 * h)
    assert g @ d == pytest.approx(fd, rel=1e-6)
    _, g1, _ = en.derivatives(z + h * d, exact=True)
    _, g0, _ = en.derivatives(z - h * d, exact=True)
    assert np.allclose(K @ d, (g1 - g0) / (2 * h), rtol=1e-5, atol=1e-6 * np.abs(K @ d).max())


def test_periodic_row_has_no_walls():
    n, eps_s, eps_m = 8, 0.268, 0.2
    rm = row_mesh(n, 1, L, 1, periodic=(True, True))
    x = rm.mesh.p[0]
    s = (np.mod(x, 2 * n * L) < eps_m / eps_s * 2 * n * L).astype(float)
    seed = eps_m * rm.mesh.p + np.stack([0.05 * L * np.sin(np.pi * x / (n * L)) * s, 0 * x])
    st = solve_row_model(rm, "lattice", COEFFS, MU, eps_m, seed, domain=(0.0, 0.35))
    assert np.ptp(st.strain) < 1e-8
    assert st.W == pytest.approx(3 * chi(eps_m), rel=1e-9)


def test_bad_row_input():
    with pytest.raises(ValueError, match="refine"):
        row_mesh(2, 1, L, 0)
    with pytest.raises(ValueError, match="model"):
        solve_row_model(row_mesh(2, 1, L), "foo", COEFFS, MU, 0.1, np.zeros((2, 1)))
