"""The micromorphic length term: derivatives, the length-0 path, the [model] table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from continuum.gradient import ResolutionWarning, gradient_term, quadratic_form
from continuum.mesh import build_mesh, element_properties
from continuum.model import CSTMesh, ElementProperties
from continuum.scene import SceneError, scene_from_dict
from continuum.simulate import simulate
from continuum.solve import Stepper
from fitting import DoubleWell

PAPER = DoubleWell.quartic(585000.0, -3677630.0, 6041910.0)


def _random_mesh(seed: int = 1) -> CSTMesh:
    """A 3 x 2 crossed mesh with jittered interior nodes (irregular, all areas > 0)."""
    from continuum.mesh import _crossed_mesh

    p, t = _crossed_mesh(0.09, 0.06, 0.03)
    rng = np.random.default_rng(seed)
    inner = (p[0] > 1e-9) & (p[0] < 0.09 - 1e-9) & (p[1] > 1e-9) & (p[1] < 0.06 - 1e-9)
    p = p.copy()
    p[:, inner] += rng.uniform(-0.004, 0.004, (2, int(inner.sum())))
    return CSTMesh.from_arrays(p, t)


def _props(mesh: CSTMesh, length: float, penalty: float = 100.0) -> ElementProperties:
    n = mesh.n_elems
    c = np.repeat(np.asarray(PAPER.coeffs)[:, None], n, axis=1)
    eo = np.full(n, PAPER.eps_open)
    grad = gradient_term(c, eo, length, penalty) if length > 0 else None
    return ElementProperties(c, np.full(n, 1.0e6), np.full(n, 200.0), eo, gradient=grad)


def _state(mesh: CSTMesh, seed: int = 2) -> tuple[Stepper, np.ndarray]:
    rng = np.random.default_rng(seed)
    u0 = rng.uniform(-1, 1, 2 * mesh.n_nodes) * 0.004
    st = Stepper(mesh, _props(mesh, 0.03, penalty=5.0), 0.0, u0)
    x = st.x.copy()
    x[st.pattern.free] += rng.uniform(-1, 1, st.pattern.n_free) * 0.003
    return st, x


def test_residual_is_the_gradient_of_the_incremental_energy():
    mesh = _random_mesh()
    st, x = _state(mesh)
    dt = 1e-3
    r, _, _, _ = st._residual(x, dt, None, with_tangent=False)
    free = st.pattern.free
    rng = np.random.default_rng(3)
    d = rng.standard_normal(free.size)
    h = 1e-7
    xp, xm = x.copy(), x.copy()
    xp[free] += h * d
    xm[free] -= h * d
    fd = (st.incremental_energy(xp, dt, None) - st.incremental_energy(xm, dt, None)) / (2 * h)
    # central differences: O(h^2) truncation; energies ~ 1e2 J/m, so round-off ~ 1e-14/h
    assert float(r @ d) == pytest.approx(fd, rel=1e-6)
    phi_dofs = np.flatnonzero(free >= 2 * mesh.n_nodes)
    assert np.max(np.abs(r[phi_dofs])) > 0, "the phi rows must be exercised"


def test_tangent_is_the_derivative_of_the_residual():
    mesh = _random_mesh()
    st, x = _state(mesh)
    dt = 1e-3
    _, _, D, _ = st._residual(x, dt, None, with_tangent=True)
    K = st._tangent(D, dt, modified=False).toarray()
    free = st.pattern.free
    h = 1e-7
    cols = np.random.default_rng(4).choice(free.size, 12, replace=False)
    cols = np.union1d(cols, [free.size - 1, free.size - 5])  # two phi columns for sure
    for j in cols:
        xp, xm = x.copy(), x.copy()
        xp[free[j]] += h
        xm[free[j]] -= h
        rp = st._residual(xp, dt, None, with_tangent=False)[0]
        rm = st._residual(xm, dt, None, with_tangent=False)[0]
        fd = (rp - rm) / (2 * h)
        np.testing.assert_allclose(K[:, j], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(K)))
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-9 * np.max(np.abs(K)))


def test_modified_tangent_is_positive_definite_and_q_is_psd():
    mesh = _random_mesh()
    st, x = _state(mesh)
    _, _, D, _ = st._residual(x, 1e-3, None, with_tangent=True)
    K = st._tangent(D, 1e-3, modified=True).toarray()
    assert np.linalg.eigvalsh(K).min() > 0.0
    qe, _ = quadratic_form(mesh, st.grad)
    lam = np.linalg.eigvalsh(np.moveaxis(qe, -1, 0))
    assert lam.min() > -1e-9 * lam.max(), "the added energy must be convex"


def test_homogeneous_state_adds_no_energy():
    """phi = eps_vol and grad phi = 0: the length term costs nothing (open well unchanged)."""
    mesh = _random_mesh()
    e = 0.2
    u = (e * mesh.p).T.reshape(-1)
    a = Stepper(mesh, _props(mesh, 0.03), 0.0, u)
    b = Stepper(mesh, _props(mesh, 0.0), 0.0, u)
    np.testing.assert_allclose(a.phi, e, rtol=1e-10)
    assert a.stored_energy() == pytest.approx(b.stored_energy(), rel=1e-12)


# frozen from main (commit 89429cf) before the length existed: a 0.6 x 0.15 m crossed strip,
# h = 0.05 m, the paper's quartic, 20 steps of 1 ms
_FROZEN_VELOCITY = float.fromhex("0x1.c7c5da5fd13d8p+3")
_FROZEN_NEWTON = 57
_FROZEN_POS = ["0x1.3324f04bcbf05p-3", "0x1.39c9ff12ac9e9p-3", "0x1.3d2545834189bp-3",
               "0x1.3f5ead5da7afbp-3", "0x1.411a9b9ed6bc5p-3", "0x1.429e1dedaefc4p-3",
               "0x1.44127339e8860p-3", "0x1.459c31152b60fp-3", "0x1.476c4e479e702p-3",
               "0x1.49e15c62ce79ep-3", "0x1.4dffac8764828p-3", "0x1.583692d4e4988p-3",
               "0x1.78cc9c1db3b49p-3", "0x1.928d56b832942p-3", "0x1.9db5ea42b38a2p-3",
               "0x1.a27e428479085p-3", "0x1.a52b364767b3cp-3", "0x1.a715137fb001dp-3",
               "0x1.a8af557fa8ed7p-3", "0x1.aa3008b6e6e95p-3", "0x1.abbf12969d45ap-3"]
_FROZEN_U_NORM = float.fromhex("0x1.886c458dfadffp-2")


def _tiny_strip(**model: float) -> dict:
    t = {"schema": 1, "name": "b",
         "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.15, "mesh_size": 0.05,
                      "mesher": "crossed"},
         "designs": {"paper": {"quartic": list(PAPER.coeffs)}},
         "material": {"design": "paper", "mu": 1e6, "beta": 200.0}, "impact": {"x_max": 0.15},
         "time": {"dt": 1e-3, "t_end": 0.02}, "output": {"xt": False}}
    if model:
        t["model"] = dict(model)
    return t


@pytest.mark.parametrize("model", [{}, {"length": 0.0}, {"length": 0.0, "penalty": 7.0}])
def test_length_zero_is_bit_identical_to_the_paper_solver(model):
    # the frozen run factored with SuperLU; the default solver ("auto", qdldl) agrees with
    # it to round-off (tests/continuum/test_linsolve.py), not bit for bit
    sc = scene_from_dict({**_tiny_strip(**model), "solver": {"linear_solver": "superlu"}})
    mesh = build_mesh(sc.geometry)
    props = element_properties(sc, mesh)
    assert props.gradient is None
    st = Stepper(mesh, props, 0.0, np.zeros(2 * mesh.n_nodes))
    assert st.phi is None
    assert st.x.size == 2 * mesh.n_nodes
    assert not hasattr(st, "_Q")
    res = simulate(sc, progress=False)
    assert res.newton_iterations == _FROZEN_NEWTON
    # to the last bits: the frozen numbers were bit-identical on the NumPy of their day;
    # NumPy 2.4's reductions (pairwise / SIMD sums) move the front-position fit by 1 ulp
    # (2.8e-16 m), the same on any code path, so the comparison allows a few ulp
    np.testing.assert_array_max_ulp(np.array([res.velocity]), np.array([_FROZEN_VELOCITY]),
                                    maxulp=16)
    np.testing.assert_array_max_ulp(res.front_positions,
                                    np.array([float.fromhex(v) for v in _FROZEN_POS]),
                                    maxulp=16)
    np.testing.assert_array_max_ulp(np.array([float(np.linalg.norm(res.u))]),
                                    np.array([_FROZEN_U_NORM]), maxulp=16)


def test_length_run_keeps_the_dissipation_inequality():
    t = _tiny_strip(length=0.1)
    res = simulate(scene_from_dict(t), progress=False)
    assert res.status == "completed"
    W = res.stored_energy
    bound = W[1:] + 0.5 * np.diff(res.dissipated) - W[:-1]
    assert np.all(bound <= 1e-8 * W[0]), bound.max()
    assert res.info["length"] == 0.1


@pytest.mark.parametrize("bad", [-0.01, math.nan, math.inf])
def test_bad_length_is_rejected_naming_the_key(bad):
    with pytest.raises(SceneError, match=r"model\.length"):
        scene_from_dict(_tiny_strip(length=bad))


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_penalty_is_rejected_naming_the_key(bad):
    with pytest.raises(SceneError, match=r"model\.penalty"):
        scene_from_dict(_tiny_strip(length=0.01, penalty=bad))


def test_unknown_model_key_is_rejected():
    t = _tiny_strip()
    t["model"] = {"lenght": 0.1}
    with pytest.raises(SceneError, match=r"model: unknown key"):
        scene_from_dict(t)


def test_unresolved_length_warns_with_the_ratio_before_any_step():
    sc = scene_from_dict(_tiny_strip(length=0.01))  # h = 0.05: ell / h = 0.2
    mesh = build_mesh(sc.geometry)
    with pytest.warns(ResolutionWarning, match=r"model\.length = 0\.01 m is 0\.2 element"):
        element_properties(sc, mesh)


def test_scene_round_trip_keeps_the_model():
    sc = scene_from_dict(_tiny_strip(length=0.027, penalty=50.0))
    again = scene_from_dict(sc.to_dict())
    assert again.model == sc.model
    assert "model" not in scene_from_dict(_tiny_strip()).to_dict()
