r"""Variable-step BDF2 for the overdamped structures, as a backward-Euler variational update.

The overdamped update is the gradient flow ``B x' = f(x) = -grad W`` (``B`` the viscous
form of ``Phi``). With the step ratio ``omega = dt / dt_p`` (``dt_p`` the last accepted
step), variable-step BDF2 is

.. math:: x_{n+1} - \hat x = \Delta t_{ref}\, f(x_{n+1}), \qquad
          \hat x = \frac{(1+\omega)^2 x_n - \omega^2 x_{n-1}}{1 + 2\omega}, \qquad
          \Delta t_{ref} = \Delta t\,\frac{1+\omega}{1+2\omega},

which is the stationarity condition of the backward-Euler minimisation with step
``dt_ref`` from the "previous state" ``x_hat``: a step of
:meth:`continuum.solve.Stepper.step` with a :class:`continuum.solve.Reference`. The
minimisation, the line search and the positive-definite modification are those of every
step; the energy dissipated over a step is ``2 dt Phi`` of its own increment, the
midpoint rule of the dissipated power, second order like the states.

**Local error.** Inserting the exact solution, the residual of the formula is
``-(1+omega)^2 / (6 omega (1+2 omega)) dt^3 x'''``, so the local error is

.. math:: \mathrm{le} = \frac{(1+\omega)^2}{6\omega(1+2\omega)}\,\Delta t^3\,x''' + O(\Delta t^4)

(``2/9 dt^3 x'''`` at ``omega = 1``). The predictor is the quadratic through ``x_{n-1}``
and ``x_n`` with the slope ``v_n`` at ``x_n``,

.. math:: x^p = x_n + \Delta t\, v_n + \Delta t^2 q, \qquad
          q = \frac{x_{n-1} - x_n + \Delta t_p v_n}{\Delta t_p^2},

whose error is ``-(1+omega)/(6 omega) dt^3 x'''``. The slope is the one the last update
solved for, ``v_n = (x_n - x_ref)/dt_ref = B^{-1} f(x_n)`` (backward Euler's too), so it
is exact at ``x_n`` and costs nothing. Subtracting (Milne's device),

.. math:: \mathrm{le} = \frac{1+\omega}{2+3\omega}\,(x_{n+1} - x^p)

(``2/5`` at ``omega = 1``). The predictor is also Newton's start. The controlled quantity
is that of backward Euler (:mod:`continuum.timestep`): ``le`` on the element strains,
area-weighted, relative to the step's increment. It is ``O(dt^2)``, so the step changes
by ``clip(0.8 (tol/e)^(1/2), 0.2, 2)``; the growth cap 2 keeps ``omega`` below BDF2's
zero-stability bound ``1 + sqrt(2)``. Steps without a history (the first, after a
remesh) are backward Euler.
"""

from __future__ import annotations

from numpy.typing import NDArray

from continuum.solve import Reference, Stepper

__all__ = [
    "INTEGRATORS",
    "ORDER",
    "coefficients",
    "error_factor",
    "predictor",
    "reference",
    "slope",
]

# the time integrators of the overdamped update ([solver] integrator)
INTEGRATORS = ("backward_euler", "bdf2")
ORDER = {"backward_euler": 1, "bdf2": 2}  # order of each integrator's states


def coefficients(omega: float) -> tuple[float, float, float]:
    """``(a, b, c)`` of ``x_hat = a x_n - b x_{n-1}`` and ``dt_ref = c dt``.

    Examples
    --------
    >>> coefficients(1.0)  # constant steps: (4 x_n - x_{n-1}) / 3, dt_ref = 2 dt / 3
    (1.3333333333333333, 0.3333333333333333, 0.6666666666666666)
    """
    if not omega > 0.0:
        raise ValueError(f"bdf2: the step ratio must be > 0, got {omega}")
    d = 1.0 + 2.0 * omega
    return (1.0 + omega) ** 2 / d, omega**2 / d, (1.0 + omega) / d


def error_factor(omega: float) -> float:
    """Milne's factor: the local error is ``error_factor(omega) (x_{n+1} - x^p)``."""
    return (1.0 + omega) / (2.0 + 3.0 * omega)


def predictor(x_old: NDArray, x_now: NDArray, v_now: NDArray, dt_old: float,
              dt: float) -> NDArray:
    """The quadratic through ``x_{n-1}``, ``x_n`` with slope ``v_n`` at ``x_n``, at ``t_n + dt``."""
    q = (x_old - x_now + dt_old * v_now) / (dt_old * dt_old)
    return x_now + dt * v_now + (dt * dt) * q


def reference(stepper: Stepper, x_old: NDArray, x_now: NDArray, v_now: NDArray,
              dt_old: float, dt: float) -> tuple[Reference, NDArray]:
    """The BDF2 step of ``dt`` as a :class:`~continuum.solve.Reference`, and ``x_hat``.

    Newton starts from :func:`predictor` (or ``x_n``, the better by the energy).
    """
    a, b, c = coefficients(dt / dt_old)
    x_hat = a * x_now - b * x_old
    g = stepper.mesh.strain(x_hat[: 2 * stepper.mesh.n_nodes])
    guess = predictor(x_old, x_now, v_now, dt_old, dt)
    return Reference(g=g, dt=c * dt, guess=guess), x_hat


def slope(x_new: NDArray, x_ref: NDArray, dt_ref: float) -> NDArray:
    """The slope ``v = (x_new - x_ref) / dt_ref`` an update solved for (``B^{-1} f(x_new)``)."""
    return (x_new - x_ref) / dt_ref
