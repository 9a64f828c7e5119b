"""The shared minimiser loop on small energies with hand-written plug-ins."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from core.minimise import Direction, MinimiseFailure, Outcome, minimise


@dataclass
class _State:
    E: float
    r: np.ndarray
    K: np.ndarray


class _Rosenbrock:
    """E = (1 - x)^2 + 100 (y - x^2)^2, minimum 0 at (1, 1); Newton with PD shift."""

    def __init__(self) -> None:
        self.factorisations = 0

    def evaluate(self, x: np.ndarray) -> _State:
        a, b = x
        E = (1 - a) ** 2 + 100 * (b - a * a) ** 2
        r = np.array([-2 * (1 - a) - 400 * a * (b - a * a), 200 * (b - a * a)])
        K = np.array([[2 - 400 * (b - 3 * a * a), -400 * a], [-400 * a, 200.0]])
        return _State(E, r, K)

    def factorise(self, s: _State, k: int) -> Direction:
        self.factorisations += 1
        lam = np.linalg.eigvalsh(s.K)[0]
        K = s.K + max(0.0, 1e-3 - lam) * np.eye(2)
        d = -np.linalg.solve(K, s.r)
        return Direction(d, float(s.r @ d))

    def converged(self, s: _State, direction, k: int) -> bool:
        return float(np.linalg.norm(s.r)) <= 1e-10

    def line_search(self, x, s: _State, d: Direction, k: int):
        alpha = 1.0
        for _ in range(60):
            t = x + alpha * d.step
            st = self.evaluate(t)
            if st.E <= s.E + 1e-4 * alpha * d.slope:
                return t, st
            alpha *= 0.5
        raise MinimiseFailure("line search failed")


def test_newton_with_backtracking_finds_the_rosenbrock_minimum():
    p = _Rosenbrock()
    res = minimise(
        p,
        np.array([-1.2, 1.0]),
        factorise=p.factorise,
        line_search=p.line_search,
        converged=p.converged,
        max_iter=100,
    )
    assert res.converged
    assert res.outcome is Outcome.CONVERGED
    # the minimum is (1, 1); |r| <= 1e-10 with K of order 1e3 puts x within about 1e-12
    assert np.allclose(res.x, [1.0, 1.0], atol=1e-9)
    # the classic start takes about 20 damped Newton steps; one factorisation per step
    assert 5 <= res.iterations <= 40
    assert p.factorisations == res.iterations


def test_too_few_iterations_are_reported_as_exhausted():
    p = _Rosenbrock()
    res = minimise(
        p,
        np.array([-1.2, 1.0]),
        factorise=p.factorise,
        line_search=p.line_search,
        converged=p.converged,
        max_iter=3,
    )
    assert res.outcome is Outcome.EXHAUSTED
    assert not res.converged
    assert res.iterations == 3
    assert "no convergence in 3 iterations" in res.message
    assert p.factorisations == 3  # the last iterate is tested, not factored


def test_a_plug_in_failure_ends_the_loop_with_its_message_and_trial_state():
    p = _Rosenbrock()
    trial = np.array([5.0, 5.0])

    def reject(x, s, d, k):
        if k == 2:
            raise MinimiseFailure("rejected", x=trial, state=p.evaluate(trial))
        return p.line_search(x, s, d, k)

    res = minimise(
        p,
        np.array([-1.2, 1.0]),
        factorise=p.factorise,
        line_search=reject,
        converged=p.converged,
        max_iter=50,
    )
    assert res.outcome is Outcome.FAILED
    assert res.message == "rejected"
    assert res.iterations == 3  # the failing iteration, counted from 1
    assert res.x is trial
    assert res.state.E == pytest.approx(16.0 + 100.0 * 20.0**2)


def test_a_direction_asked_for_by_the_test_is_computed_once():
    p = _Rosenbrock()
    seen = []

    def decrement_test(s, direction, k):
        d = direction()
        assert direction() is d
        seen.append(-d.slope)
        return -d.slope <= 1e-20

    res = minimise(
        p,
        np.array([0.5, 0.5]),
        factorise=p.factorise,
        line_search=p.line_search,
        converged=decrement_test,
        max_iter=100,
    )
    assert res.converged
    assert p.factorisations == res.iterations + 1  # the converged iterate was factored too
    assert seen[-1] <= 1e-20 < seen[0]


def test_escape_replaces_the_line_search_and_none_from_the_line_search_converges():
    p = _Rosenbrock()
    calls = []

    def escape(x, s, d, k):
        calls.append(k)
        return (np.array([1.0, 1.0]), p.evaluate(np.array([1.0, 1.0]))) if k == 0 else None

    res = minimise(
        p,
        np.array([0.0, 0.0]),
        factorise=p.factorise,
        line_search=p.line_search,
        converged=p.converged,
        escape=escape,
        max_iter=10,
    )
    assert res.converged
    assert res.iterations == 1
    assert calls == [0]
    assert np.array_equal(res.x, [1.0, 1.0])

    res = minimise(
        p,
        np.array([0.0, 0.0]),
        factorise=p.factorise,
        line_search=lambda x, s, d, k: None,
        converged=p.converged,
        max_iter=10,
    )
    assert res.converged
    assert res.iterations == 1
    assert np.array_equal(res.x, [0.0, 0.0])


def test_negative_max_iter_is_rejected():
    p = _Rosenbrock()
    with pytest.raises(ValueError, match="max_iter must be >= 0"):
        minimise(
            p,
            np.zeros(2),
            factorise=p.factorise,
            line_search=p.line_search,
            converged=p.converged,
            max_iter=-1,
        )
