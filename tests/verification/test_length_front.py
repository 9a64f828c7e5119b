"""The regularised continuum under uniaxial strain against the exact Nagumo front.

``docs/continuum_length.md`` reduces Eq. 5 + the micromorphic length term, with ``u_y``
held and ``rho = 0``, to ``beta' v_t = lambda' v_xx - sigma(v)`` (beta' = 3 beta / 2,
lambda' = 2 c2 ell^2, sigma = chi' + mu v / 2); its front has the exact speed and tanh
width of :func:`continuum.uniaxial.nagumo_front`. mu = 5e4 Pa keeps sigma bistable
(uniaxial strain adds mu v / 2 to chi'; at mu = 1 MPa it has a single root).
"""

from __future__ import annotations

import numpy as np
import pytest

from continuum.uniaxial import nagumo_front, run_uniaxial

PAPER = (585000.0, -3677630.0, 6041910.0)
MU, BETA, ELL = 5.0e4, 200.0, 0.027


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
