r"""Continuum baseline: the strip scene through a straightforward scikit-fem implementation.

The same Eq. 5 as :mod:`continuum.model`, written the way a scikit-fem user would write it:
``MeshTri`` + ``ElementVectorH1(ElementTriP1())``, the incremental energy as a
``Functional``, its gradient (the residual) as a ``LinearForm`` and its Hessian (the
tangent) as a ``BilinearForm``, all re-assembled by scikit-fem at every Newton iteration,
and the linear systems solved by ``skfem.solve(*condense(K, r, I=free))`` (SciPy
``spsolve``). Per unit area,

.. math::
    W(\varepsilon) = 3\chi(\varepsilon_{vol}) + \tfrac38\mu\,\varepsilon_{dev}:\varepsilon_{dev},
    \qquad
    \Delta t\,\Phi = \tfrac{3}{16}\frac{\beta}{\Delta t}\,[(\mathrm{tr}\,\Delta\varepsilon)^2
        + 2\,\Delta\varepsilon:\Delta\varepsilon],

so that :math:`\sigma = \tfrac32\chi'(\varepsilon_{vol}) I + \tfrac34\mu\,\varepsilon_{dev}
+ v_d(\mathrm{tr}\,\Delta\varepsilon\, I + 2\Delta\varepsilon)` with
:math:`v_d = \tfrac38\beta/\Delta t`, and the tangent is
:math:`C[\delta\varepsilon] = a\,\mathrm{tr}(\delta\varepsilon) I + b\,\delta\varepsilon`,
:math:`a = \tfrac34\chi'' - \tfrac38\mu + v_d`, :math:`b = \tfrac34\mu + 2v_d`.
Only the volumetric eigenvalue :math:`2a + b = \tfrac32\chi'' + 4v_d` can be negative; the
positive-definite modification replaces it by ``max(|2a + b|, floor)`` exactly as
:func:`continuum.model.make_psd` does.

Everything that is not the solver is shared with samm so that the two compute the same
thing: the mesh (:func:`continuum.mesh.build_mesh`, its ``p`` and ``t`` handed to
``MeshTri``), the initial state (:func:`continuum.simulate.initial_displacement`), the rigid
supports (:func:`continuum.solve.rigid_supports`), the convergence test
(``|r| <= rtol |sum_e |f_e||``), the Newton algorithm (full tangent when it gives descent,
otherwise the modified one; Armijo backtracking on the incremental energy; the better of
``u_n`` and its extrapolation as the first guess), the probe line and the front
observables. The integrand is constant on a P1 triangle, so the forms use a one-point
quadrature (exact; the default three-point rule would cost the baseline about 3x more
kernel work). A step that fails is cut in halves, as in samm.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from skfem import (
    Basis,
    BilinearForm,
    ElementTriP1,
    ElementVectorH1,
    Functional,
    LinearForm,
    MeshTri,
    condense,
    solve,
)
from skfem.helpers import ddot, eye, sym_grad, trace
from threadpoolctl import threadpool_limits

from continuum.mesh import build_mesh, element_properties, select
from continuum.observables import Probe, fit_velocity, front_state
from continuum.scene import Scene
from continuum.simulate import initial_displacement
from continuum.solve import rigid_supports

__all__ = ["simulate_skfem"]

_ARMIJO = 1e-4  # as continuum.solve
_PSD_FLOOR = 1e-6  # as continuum.solve, relative to mu + |c2|
_ONE_POINT = (np.array([[1.0 / 3.0], [1.0 / 3.0]]), np.array([0.5]))  # centroid rule


class _Failure(RuntimeError):
    def __init__(self, message: str, residual: float) -> None:
        super().__init__(message)
        self.residual = residual


def _chi(coeffs: NDArray, ev: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """``chi, chi', chi''`` of ``sum_k c_k ev^k`` (k = 2..n)."""
    chi = np.zeros_like(ev)
    d1 = np.zeros_like(ev)
    d2 = np.zeros_like(ev)
    for i, ck in enumerate(coeffs):
        k = i + 2
        chi = chi + ck * ev**k
        d1 = d1 + k * ck * ev ** (k - 1)
        d2 = d2 + k * (k - 1) * ck * ev ** (k - 2)
    return chi, d1, d2


def _forms(coeffs: NDArray, mu: float, beta: float, dt: float, floor: float
           ) -> tuple[Functional, LinearForm, BilinearForm, BilinearForm]:
    vd = 0.375 * beta / dt

    def kin(w: Any) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        e = sym_grad(w["u"])
        de = e - sym_grad(w["un"])
        ev = 0.5 * trace(e)
        dev = e - eye(ev, 2)
        return e, de, ev, dev

    @Functional
    def energy(w: Any) -> NDArray:
        _, de, ev, dev = kin(w)
        chi = _chi(coeffs, ev)[0]
        diss = (3.0 / 16.0) * beta / dt * (trace(de) ** 2 + 2.0 * ddot(de, de))
        return 3.0 * chi + 0.375 * mu * ddot(dev, dev) + diss

    @LinearForm
    def residual(v: Any, w: Any) -> NDArray:
        _, de, ev, dev = kin(w)
        d1 = _chi(coeffs, ev)[1]
        sig = eye(1.5 * d1 + vd * trace(de), 2) + 0.75 * mu * dev + 2.0 * vd * de
        return ddot(sig, sym_grad(v))

    def make_tangent(modified: bool) -> BilinearForm:
        @BilinearForm
        def tangent(u: Any, v: Any, w: Any) -> NDArray:
            ev = 0.5 * trace(sym_grad(w["u"]))
            d2 = _chi(coeffs, ev)[2]
            a = 0.75 * d2 - 0.375 * mu + vd
            b = 0.75 * mu + 2.0 * vd
            if modified:
                lam = 2.0 * a + b
                lam = np.where(lam < floor, np.maximum(np.abs(lam), floor), lam)
                a = 0.5 * (lam - b)
            du = sym_grad(u)
            return ddot(eye(a * trace(du), 2) + b * du, sym_grad(v))

        return tangent

    return energy, residual, make_tangent(False), make_tangent(True)


def _uniform(scene: Scene, props: Any) -> tuple[NDArray, float, float]:
    """The strip's single material (the baseline does not do regions)."""
    for name, arr in (("coeffs", props.coeffs), ("mu", props.mu), ("beta", props.beta)):
        a = np.asarray(arr)
        ref = a[..., :1]
        if not np.allclose(a, ref):
            raise ValueError(f"baseline: {name} varies over the mesh; only uniform scenes")
    coeffs = np.trim_zeros(np.asarray(props.coeffs)[:, 0], "b")
    return coeffs, float(props.mu[0]), float(props.beta[0])


def simulate_skfem(scene: Scene) -> dict[str, Any]:
    """Run ``scene`` (a uniform strip, rho = 0) with the scikit-fem baseline.

    Returns
    -------
    dict
        ``status``, ``stop_reason``, ``steps``, ``newton_iters``, ``wall_s``, ``velocity``
        [m/s], ``width`` [m], ``n_dofs`` (free), ``timings`` (``assemble``: energy,
        residual and tangent forms; ``solve``: condense + ``spsolve``), ``times`` and
        ``positions`` of the front.
    """
    t_start = time.perf_counter()
    if scene.rho_max > 0.0:
        raise ValueError("baseline: only the overdamped case rho = 0")
    cst = build_mesh(scene.geometry)
    props = element_properties(scene, cst)
    coeffs, mu, beta = _uniform(scene, props)
    dt = scene.time.dt
    h = scene.geometry.mesh_size
    opt = scene.solver
    mesh = MeshTri(cst.p, cst.t, sort_t=False)
    basis = Basis(mesh, ElementVectorH1(ElementTriP1()), quadrature=_ONE_POINT)
    nd = basis.nodal_dofs  # (2, n_nodes): skfem dof of (component, node)

    def to_skfem(u_samm: NDArray) -> NDArray:
        u = np.zeros(basis.N)
        u[nd[0]] = u_samm[0::2]
        u[nd[1]] = u_samm[1::2]
        return u

    closed = np.zeros(cst.n_elems, dtype=bool)
    for box in scene.impact:
        closed |= select(box, cst.centroids)
    u = to_skfem(initial_displacement(cst, np.where(closed, 0.0, props.eps_open)))
    fixed_samm = rigid_supports(cst.p)
    fixed = nd[fixed_samm % 2, fixed_samm // 2]
    free = np.setdiff1d(np.arange(basis.N), fixed)
    stress_unit = mu + abs(float(coeffs[0]))
    f_floor = 1e-12 * stress_unit * math.sqrt(float(cst.area.sum()))
    e_unit = stress_unit * float(cst.area.sum()) * 1e-12
    forms: dict[float, tuple[Functional, LinearForm, BilinearForm, BilinearForm]] = {}
    timing = {"assemble": 0.0, "solve": 0.0}

    def forms_for(dt_: float) -> tuple[Functional, LinearForm, BilinearForm, BilinearForm]:
        if dt_ not in forms:
            forms[dt_] = _forms(coeffs, mu, beta, dt_, _PSD_FLOOR * stress_unit)
        return forms[dt_]

    def energy(u_: NDArray, un_: Any, dt_: float) -> float:
        t0 = time.perf_counter()
        e = float(forms_for(dt_)[0].assemble(basis, u=basis.interpolate(u_), un=un_))
        timing["assemble"] += time.perf_counter() - t0
        return e

    def newton(u_n: NDArray, guess: NDArray, dt_: float) -> tuple[NDArray, int]:
        _, residual_f, tangent_f, tangent_mod_f = forms_for(dt_)
        un = basis.interpolate(u_n)
        u_ = guess.copy()
        e_cur = energy(u_, un, dt_)
        for it in range(opt.max_iter + 1):
            t0 = time.perf_counter()
            uw = basis.interpolate(u_)
            coo = residual_f.coo_data(basis, u=uw, un=un)
            rows = coo.indices[0]
            r_full = np.bincount(rows, coo.data, minlength=basis.N)
            scale = float(np.linalg.norm(np.bincount(rows, np.abs(coo.data),
                                                     minlength=basis.N)[free]))
            timing["assemble"] += time.perf_counter() - t0
            r = r_full[free]
            rn = float(np.linalg.norm(r))
            if not (math.isfinite(rn) and math.isfinite(e_cur)):
                raise _Failure("non-finite residual or energy", rn)
            if rn <= max(opt.rtol * scale, f_floor):
                stats["iters"] += it
                return u_, it
            if it == opt.max_iter:
                stats["iters"] += it
                break
            du, slope = None, 0.0
            for form in (tangent_f, tangent_mod_f):
                t0 = time.perf_counter()
                K = form.assemble(basis, u=uw)
                t1 = time.perf_counter()
                step = solve(*condense(K, -r_full, I=free))[free]
                timing["assemble"] += t1 - t0
                timing["solve"] += time.perf_counter() - t1
                if np.all(np.isfinite(step)):
                    slope = float(np.dot(r, step))
                    if slope < 0.0:
                        du = step
                        break
            if du is None:
                raise _Failure(f"no descent direction at Newton iteration {it}", rn)
            alpha = 1.0
            e_tol = 1e-13 * (abs(e_cur) + e_unit)
            for _ in range(30):
                trial = u_.copy()
                trial[free] += alpha * du
                e_trial = energy(trial, un, dt_)
                if math.isfinite(e_trial) and e_trial <= e_cur + _ARMIJO * alpha * slope + e_tol:
                    break
                alpha *= 0.5
            else:
                raise _Failure(f"line search failed at Newton iteration {it}", rn)
            u_, e_cur = trial, e_trial
        raise _Failure(f"no convergence in {opt.max_iter} Newton iterations", rn)

    def eps_vol(u_: NDArray) -> NDArray:
        g = basis.interpolate(u_).grad  # (2, 2, n_elems, n_qp)
        return 0.5 * (g[0, 0] + g[1, 1]).mean(axis=-1)

    x0, y0, x1, y1 = scene.geometry.bounds
    probe = Probe(cst, (x0, 0.5 * (y0 + y1)), (x1, 0.5 * (y0 + y1)), spacing=0.5 * h)
    eo = probe.sample(props.eps_open)
    reach = float(probe.s[-1]) - 2.0 * h if scene.stop.front_reached == "end" else (
        float(scene.stop.front_reached) if scene.stop.front_reached is not None else math.inf)
    stall_n = scene.stop.front_stalled
    stall_d = scene.stop.stall_distance or 0.25 * h
    fs = front_state(probe.s, probe.sample(eps_vol(u)), eo)
    times, pos, widths = [0.0], [fs.position], [fs.width]
    n_steps = min(scene.time.max_steps, math.ceil(scene.time.t_end / dt - 1e-9))
    status, reason, step = "completed", "reached t_end", 0
    stats = {"iters": 0, "cutbacks": 0}
    state: dict[str, Any] = {"u": u, "u_prev": None, "dt_prev": 0.0}

    def advance(dt_: float, depth: int) -> None:
        """One step as samm's ``Stepper._advance``: extrapolated guess, halving on failure."""
        u_n = state["u"]
        un = basis.interpolate(u_n)
        guess = u_n
        if state["u_prev"] is not None:
            extra = u_n + (dt_ / state["dt_prev"]) * (u_n - state["u_prev"])
            if energy(extra, un, dt_) < energy(u_n, un, dt_):
                guess = extra
        try:
            u_new, _ = newton(u_n, guess, dt_)
        except _Failure:
            if depth >= opt.max_cutbacks:
                raise
            stats["cutbacks"] += 1
            saved = dict(state)
            try:
                advance(0.5 * dt_, depth + 1)
                advance(0.5 * dt_, depth + 1)
            except _Failure:
                state.update(saved)
                raise
            return
        state.update(u=u_new, u_prev=u_n, dt_prev=dt_)

    with threadpool_limits(limits=1):
        for step in range(1, n_steps + 1):
            try:
                advance(dt, 0)
            except _Failure as exc:
                status = (f"failed: step {step} (t = {step * dt:.6g} s): {exc} "
                          f"(residual {exc.residual:.3e})")
                reason = "solver failure"
                step -= 1
                break
            fs = front_state(probe.s, probe.sample(eps_vol(state["u"])), eo)
            times.append(step * dt)
            pos.append(fs.position)
            widths.append(fs.width)
            if math.isfinite(fs.position) and fs.position >= reach:
                reason = f"front reached {reach:.4g} m"
                break
            if stall_n is not None and len(pos) > stall_n:
                win = np.asarray(pos[-(stall_n + 1):])
                if np.all(np.isfinite(win)) and float(win.max() - win.min()) < stall_d:
                    status, reason = "stalled", f"front moved < {stall_d:.3g} m"
                    break
    T, X, Wd = np.asarray(times), np.asarray(pos), np.asarray(widths)
    velocity, _ = fit_velocity(T, X)
    ok = np.isfinite(X)
    width = float("nan")
    if ok.sum() >= 3:
        lo = X[ok][0] + 0.25 * (np.max(X[ok]) - X[ok][0])
        hi = X[ok][0] + 0.85 * (np.max(X[ok]) - X[ok][0])
        sel = ok & (X >= lo) & (X <= hi) & np.isfinite(Wd)
        if np.any(sel):
            width = float(np.median(Wd[sel]))
    return {
        "status": status, "stop_reason": reason, "steps": step,
        "newton_iters": stats["iters"], "cutbacks": stats["cutbacks"],
        "wall_s": time.perf_counter() - t_start, "velocity": velocity, "width": width,
        "n_dofs": int(free.size), "timings": timing,
        "times": T.tolist(), "positions": X.tolist(),
    }
