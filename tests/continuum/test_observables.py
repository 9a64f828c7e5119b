from __future__ import annotations

import numpy as np
import pytest

from continuum.observables import fit_velocity, front_state, remove_rigid_motion


def test_front_of_a_tanh_profile():
    s = np.linspace(0.0, 3.0, 3001)
    eo = np.full_like(s, 0.289)
    x0, w = 1.2, 0.05
    prof = 0.289 * 0.5 * (1.0 + np.tanh((s - x0) / w))
    fs = front_state(s, prof, eo)
    assert fs.position == pytest.approx(x0, abs=1e-4)
    # 10 %-90 % width of a tanh: 2 w artanh(0.8)
    assert fs.width == pytest.approx(2 * w * np.arctanh(0.8), rel=1e-3)


def test_no_front_when_nothing_switched():
    s = np.linspace(0.0, 1.0, 11)
    fs = front_state(s, np.full_like(s, 0.3), np.full_like(s, 0.3))
    assert np.isnan(fs.position)


def test_velocity_fit_ignores_formation_and_end():
    t = np.linspace(0.0, 1.0, 101)
    x = 2.0 * t + 0.3
    x[:5] = 0.3  # formation
    assert fit_velocity(t, x)[0] == pytest.approx(2.0, rel=1e-9)


def test_remove_rigid_motion_leaves_deformation():
    from continuum.mesh import _crossed_mesh
    from continuum.model import CSTMesh

    mesh = CSTMesh.from_arrays(*_crossed_mesh(2.0, 1.0, 0.25))
    rng = np.random.default_rng(0)
    u = 1e-2 * rng.standard_normal(2 * mesh.n_nodes)
    x, y = mesh.p
    rigid = np.empty_like(u)
    rigid[0::2] = 0.3 - 1e-3 * y
    rigid[1::2] = -0.1 + 1e-3 * x
    a = remove_rigid_motion(mesh, u)
    b = remove_rigid_motion(mesh, u + rigid)
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(mesh.strain(a), mesh.strain(u), atol=1e-12)
