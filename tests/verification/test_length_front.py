r"""The regularised continuum under uniaxial strain against the exact Nagumo front.

With the lateral displacement held (``u_y = 0``) and ``rho = 0``, ``v = eps_vol = u_x' / 2``
and the gradient limit of the micromorphic model (:mod:`continuum.gradient`) obey

.. math:: \beta' v_t = \lambda' v_{xx} - \sigma(v),\qquad
          \beta' = \tfrac32\beta,\quad \lambda' = \lambda/3 = 2 c_2 \ell^2,\quad
          \sigma(v) = \chi'(v) + \tfrac{\mu}{2} v

(``docs/continuum_length.md`` derives it). For the quartic, ``sigma`` is the cubic
``A (v - e1)(v - e2)(v - e3)`` with ``A = 4 c4`` and its travelling front has the exact
speed ``V = sqrt(A lambda'/2)(e1 + e3 - 2 e2)/beta'`` (for the paper's well ``V < 0``: the
closed phase ``e1`` invades the open one; :attr:`NagumoFront.speed` is ``-V``, the speed
at which the closed phase advances) and the profile ``v = e1 + (e3 - e1)/(1 + exp(-z/w))``,
``w = sqrt(2 lambda'/A)/(e3 - e1)``, 10-90 % width ``2 ln 9 w``. :func:`run_uniaxial` runs
a strip one crossed cell high with every ``u_y`` held from that exact front. mu = 5e4 Pa
keeps sigma bistable (uniaxial strain adds mu v / 2 to chi'; at mu = 1 MPa it has a
single root).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from continuum.clock import ControlledClock, FixedClock
from continuum.mesh import build_mesh, element_properties
from continuum.scene import scene_from_dict
from continuum.solve import NewtonOptions, Stepper
from continuum.timestep import time_controller

PAPER = (585000.0, -3677630.0, 6041910.0)
MU, BETA, ELL = 5.0e4, 200.0, 0.027


@dataclass(frozen=True)
class NagumoFront:
    """The exact travelling front of the 1D reduction."""

    e1: float
    e2: float
    e3: float
    speed: float  # [m/s], -V: the closed phase's advance (< 0: it retreats)
    w: float  # logistic scale [m]

    @property
    def width(self) -> float:
        """10-90 % width [m]."""
        return 2.0 * math.log(9.0) * self.w


def nagumo_front(quartic: tuple[float, float, float], mu: float, beta: float,
                 length: float) -> NagumoFront:
    """Roots of ``sigma``, the exact speed and the width for the quartic ``(c2, c3, c4)``."""
    c2, c3, c4 = quartic
    a, b, c = 4.0 * c4, 3.0 * c3, 2.0 * c2 + 0.5 * mu
    disc = b * b - 4.0 * a * c
    if disc <= 0.0:
        raise ValueError(f"uniaxial strain: sigma has one root at mu = {mu:g} Pa (not bistable)")
    e2, e3 = sorted(((-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)))
    e1 = 0.0
    lam_p = 2.0 * c2 * length**2
    beta_p = 1.5 * beta
    speed = math.sqrt(a * lam_p / 2.0) * (2.0 * e2 - e1 - e3) / beta_p
    w = math.sqrt(2.0 * lam_p / a) / (e3 - e1)
    return NagumoFront(e1=e1, e2=e2, e3=e3, speed=speed, w=w)


@dataclass(frozen=True)
class UniaxialRun:
    """Front positions (mid-level crossing of phi on the lower edge) and widths."""

    times: NDArray
    positions: NDArray
    widths: NDArray
    newton_iterations: int

    def speed(self, skip: float = 0.3) -> float:
        """Least-squares slope of x(t) after the first ``skip`` fraction of the run."""
        n0 = int(skip * self.times.size)
        t, x = self.times[n0:], self.positions[n0:]
        ok = np.isfinite(x)
        return float(np.polyfit(t[ok], x[ok], 1)[0])

    def width(self, skip: float = 0.3) -> float:
        """Median 10-90 % width after the first ``skip`` fraction of the run."""
        n0 = int(skip * self.times.size)
        return float(np.nanmedian(self.widths[n0:]))


def _crossing(x: NDArray, f: NDArray, level: float) -> float:
    """Rightmost position where the (sorted) profile crosses ``level`` going up."""
    s = np.flatnonzero((f[:-1] < level) & (f[1:] >= level))
    if s.size == 0:
        return float("nan")
    i = int(s[-1])
    return float(x[i] + (level - f[i]) * (x[i + 1] - x[i]) / (f[i + 1] - f[i]))


def run_uniaxial(quartic: tuple[float, float, float], *, mu: float, beta: float,
                 length: float, h: float, dt: float, t_end: float, domain: float = 0.6,
                 x0: float = 0.45, penalty: float = 100.0,
                 accuracy: float | None = None) -> UniaxialRun:
    """A strip one crossed cell high, ``u_y`` held everywhere, the exact front put at ``x0``.

    ``length = 0`` runs Eq. 5 itself (then no phi exists and the probe is ``eps_vol``).
    ``accuracy`` runs the error-controlled step (:mod:`continuum.timestep`) with ``dt`` as
    the largest step.
    """
    table = {
        "schema": 1, "name": "uniaxial",
        "geometry": {"kind": "rectangle", "length": domain, "width": h, "mesh_size": h,
                     "mesher": "crossed"},
        "designs": {"d": {"quartic": list(quartic)}},
        "material": {"design": "d", "mu": mu, "beta": beta},
        "time": {"dt": dt, "t_end": t_end},
        "model": {"length": length, "penalty": penalty},
    }
    scene = scene_from_dict(table)
    mesh = build_mesh(scene.geometry)
    props = element_properties(scene, mesh)
    ref = nagumo_front(quartic, mu, beta, length if length > 0 else h)
    e1, e3 = ref.e1, ref.e3
    x = mesh.p[0]
    s = (x - x0) / (2.0 * ref.w)
    # u_x = int 2 v dx for v = e1 + (e3 - e1) (1 + tanh(s)) / 2
    ux = 2.0 * (e1 * x + 0.5 * (e3 - e1) * (x + 2.0 * ref.w * np.logaddexp(s, -s)))
    u0 = np.zeros(2 * mesh.n_nodes)
    u0[0::2] = ux
    held = 2 * np.arange(mesh.n_nodes) + 1
    st = Stepper(mesh, props, 0.0, u0, NewtonOptions(), held=held)
    bottom = np.flatnonzero(np.abs(mesh.p[1]) < 1e-12)
    bottom = bottom[np.argsort(x[bottom])]
    xb = x[bottom]
    level = [e1 + q * (e3 - e1) for q in (0.1, 0.5, 0.9)]

    def probe() -> NDArray:
        if st.phi is not None:
            return st.phi[bottom]
        g = st.g
        ev = 0.5 * (g[0] + g[1])
        return np.interp(xb, mesh.centroids[0], ev)  # coarse: only for the no-front check

    n_max = 10**6
    control = time_controller(st, dt, accuracy)  # no uncontrolled first step
    clock = (FixedClock(st, dt, t_end, n_max) if control is None
             else ControlledClock(control, t_end, n_max))
    times, pos, wid, its = [], [], [], 0
    for n in range(1, clock.n_steps + 1):
        if clock.done():
            break
        tick = clock.step(n)
        its += tick.record.iterations
        xs = [_crossing(xb, probe(), lv) for lv in level]
        times.append(tick.t)
        pos.append(xs[1])
        wid.append(xs[2] - xs[0])
    return UniaxialRun(times=np.asarray(times), positions=np.asarray(pos),
                       widths=np.asarray(wid), newton_iterations=its)


def test_front_speed_and_width_match_the_closed_form():
    """h = ell / 2; dt = 2e-4 and 1e-4 s extrapolated (backward Euler: first order in dt).

    Measured: +0.6 % (speed), +0.8 % (width) at dt -> 0 on this mesh (+0.3 % / +0.3 % at
    h = ell / 4, second order); kappa = 100 against 1e4 changes the speed by < 0.2 %.
    2 % is twice the largest of these; a wrong beta', lambda' or A is off by >= 15 %.
    """
    ref = nagumo_front(PAPER, MU, BETA, ELL)
    assert ref.speed == pytest.approx(24.93, rel=1e-3)  # the formula itself, by hand
    runs = [run_uniaxial(PAPER, mu=MU, beta=BETA, length=ELL, h=ELL / 2, dt=dt,
                         t_end=0.008, x0=0.1, domain=0.4) for dt in (2e-4, 1e-4)]
    speed = 2.0 * runs[1].speed() - runs[0].speed()
    width = 2.0 * runs[1].width() - runs[0].width()
    assert speed == pytest.approx(ref.speed, rel=0.02)
    assert width == pytest.approx(ref.width, rel=0.02)


def test_without_a_length_nothing_propagates():
    """length = 0: beta' v_t = -sigma(v) is local; the step relaxes in place (pinned)."""
    h = ELL / 2
    run = run_uniaxial(PAPER, mu=MU, beta=BETA, length=0.0, h=h, dt=2e-4, t_end=0.008,
                       x0=0.1, domain=0.4)
    x = run.positions[np.isfinite(run.positions)]
    assert x.size == run.times.size
    assert np.ptp(x) < h, f"the front moved {np.ptp(x):.3g} m (h = {h:.3g} m)"
    assert abs(run.speed()) < 0.02 * nagumo_front(PAPER, MU, BETA, ELL).speed


def test_controlled_step_front_speed_within_the_tolerance():
    """Error-controlled steps (accuracy 0.03, largest step 1e-3 s) at h = ell / 2.

    The space error of this mesh is +0.61 % (``docs/continuum_length.md``). Measured:
    accuracy 0.03 -> +1.48 % in all (0.9 % from time, 68 steps); fixed dt 1e-4 s (80
    steps) +1.31 %; 3 % is the accuracy asked for.
    """
    ref = nagumo_front(PAPER, MU, BETA, ELL)
    run = run_uniaxial(PAPER, mu=MU, beta=BETA, length=ELL, h=ELL / 2, dt=1e-3, t_end=0.008,
                       x0=0.1, domain=0.4, accuracy=0.03)
    assert run.speed() == pytest.approx(ref.speed * 1.0061, rel=0.03), run.speed()


@pytest.mark.slow
def test_speed_converges_at_second_order():
    """Speeds at h = ell, ell/2, ell/4 (dt = 5e-5 s, the same on each mesh): order ~ 2."""
    v = []
    for n in (1, 2, 4):
        run = run_uniaxial(PAPER, mu=MU, beta=BETA, length=ELL, h=ELL / n, dt=5e-5,
                           t_end=0.008, x0=0.1, domain=0.4)
        v.append(run.speed())
    order = np.log(abs(v[0] - v[1]) / abs(v[1] - v[2])) / np.log(2.0)
    assert 1.5 < order < 3.0, f"observed order {order:.2f} from {v}"
