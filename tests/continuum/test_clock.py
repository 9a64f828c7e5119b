"""The run's clocks: an error control that cannot be skipped unnoticed.

A controlled run's first step is uncontrolled (``time.dt / 16``). A ``time.dt`` far too
large made it, and after every remesh another uncontrolled step, the whole run: the
adaptive strip at 100 x its dt ended ``completed`` at 40.8 m/s instead of 27.2 with no
step estimated. Each clock outcome below is either within the accuracy or carries a
coded note.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from continuum.clock import COARSE_FIRST_STEP, CoarseTimeStep, ControlledClock
from continuum.history import NoteCode
from continuum.mesh import _crossed_mesh
from continuum.model import CSTMesh, ElementProperties
from continuum.scene import scene_from_dict
from continuum.simulate import simulate
from continuum.solve import NewtonRecord, Stepper
from continuum.timestep import TIME_SHARE, StepOutcome, TimeControl, TimeController
from fitting import DoubleWell

PAPER = [585000.0, -3677630.0, 6041910.0]
ACCURACY = 0.1
TIME_NOTES = {NoteCode.TIME_ERROR_UNESTIMATED, NoteCode.TIME_STEPS_FORCED}


def _coarse_strip(dt: float) -> dict:
    """A 0.6 m adaptive strip; the front (~24 m/s) reaches the end at about 0.02 s."""
    return {"schema": 1, "name": "coarse",
            "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.1, "mesh_size": 0.05},
            "designs": {"p": {"quartic": PAPER}},
            "material": {"design": "p", "mu": 1e6, "beta": 200.0},
            "impact": {"x_max": 0.1}, "time": {"dt": dt, "t_end": 1.0},
            "stop": {"front_reached": "end"}, "model": {"length": 0.027},
            "output": {"xt": False},
            "solver": {"accuracy": ACCURACY, "adapt_mesh": True, "front_size": 0.02}}


@pytest.mark.gmsh
def test_a_coarse_dt_is_never_a_quiet_answer():
    """dt x 0.1 ... x 1000 of 1 ms: within the time share of the accuracy, or noted.

    The reference is the x 0.1 run (its own time error: 0.8 %). Measured: x 1 and x 10
    within 1.6 %; x 100 (its first step took the front to the end) and x 1000 are reduced
    (time.dt 6.25 ms and 3.7 ms) and land within 1.6 % too. The bound is the time share
    of the accuracy (3.3 %), twice the largest difference; before the check, x 100 and
    x 1000 ended ``completed`` after one uncontrolled step without a speed.
    """
    runs = {f: simulate(scene_from_dict(_coarse_strip(1e-3 * f)), progress=False)
            for f in (0.1, 1.0, 10.0, 100.0, 1000.0)}
    v_ref = runs[0.1].velocity
    assert math.isfinite(v_ref)
    for f, res in runs.items():
        codes = {n.code for n in res.notes_coded}
        assert res.status == "completed", (f, res.status)
        if codes & TIME_NOTES:
            continue  # flagged: the time error is not controlled, and the summary says so
        err = abs(res.velocity / v_ref - 1.0)
        assert err <= TIME_SHARE * ACCURACY, f"x{f:g}: v = {res.velocity:.4g} ({err:.1%})"
        reduced = NoteCode.TIME_DT_REDUCED in codes
        assert reduced == (f >= 100.0), (f, res.notes)
        dt_used = res.solver_stats["time_control"]["dt_max"]
        assert (dt_used < 1e-3 * f) == reduced, (f, dt_used)


def _homogeneous() -> Stepper:
    """A 0.1 m square of the paper's well dilated to eps_vol = 0.2 (it relaxes in place)."""
    well = DoubleWell.quartic(*PAPER)
    p, t = _crossed_mesh(0.1, 0.1, 0.05)
    mesh = CSTMesh.from_arrays(p, t)
    n = mesh.n_elems
    props = ElementProperties(np.repeat(np.asarray(well.coeffs)[:, None], n, axis=1),
                              np.full(n, 1e6), np.full(n, 200.0), np.full(n, well.eps_open))
    u0 = np.zeros(2 * mesh.n_nodes)
    u0[0::2], u0[1::2] = 0.2 * mesh.p[0], 0.2 * mesh.p[1]
    return Stepper(mesh, props, 0.0, u0)


def test_a_remesh_after_an_uncontrolled_step_restarts_by_doubling():
    """Never two uncontrolled steps in a row, so a run remeshed every step is estimated."""
    st = _homogeneous()
    tc = TimeController(st, TimeControl(0.1, 1e-3, 1e-7, relax_first=1.0 / 16.0))
    first = tc.step(1.0)
    assert math.isnan(first.error)  # the uncontrolled first step
    tc.rebind(st, None, relax=True)  # a remesh right after it
    second = tc.step(1.0)
    assert math.isfinite(second.error), "the step after a remesh must be estimated"
    tc.rebind(st, None, relax=True)  # a remesh after a controlled step relaxes once
    assert math.isnan(tc.step(1.0).error)


class _Scripted:
    """A stand-in controller that returns the given outcomes (dt, error, cut)."""

    def __init__(self, steps: list[tuple[float, float, bool]]) -> None:
        self.control = TimeControl(0.1, 1e-3, 1e-7, relax_first=1.0 / 16.0)
        self.steps, self.dt_next, self.x_old = list(steps), 1e-4, None

    def step(self, t_left: float) -> StepOutcome:
        dt, err, cut = self.steps.pop(0)
        rec = NewtonRecord(iterations=2, min_dt=0.5 * dt if cut else dt)
        return StepOutcome(dt=dt, record=rec, dissipated=0.0, error=err, rejected=0, failed=0,
                           met=not err > 0.1)


def _clock(steps: list[tuple[float, float, bool]], check: bool = True) -> ControlledClock:
    return ControlledClock(_Scripted(steps), 1.0, 100, check)  # type: ignore[arg-type]


def test_a_first_step_far_longer_than_the_controlled_ones_reduces_dt():
    """First step 6.25e-5 s; the first step the estimate chose is 8+ times shorter."""
    relax = 6.25e-5
    ok = _clock([(relax, math.nan, False), (relax / 4.0, 0.05, False)])
    ok.step(1)
    ok.step(2)  # 4 times (the shipped scenes: up to 3.8): no reduction
    dt_chosen = relax / (2.0 * COARSE_FIRST_STEP)
    clock = _clock([(relax, math.nan, False), (dt_chosen, 0.05, True), (dt_chosen, 0.05, False)])
    clock.step(1)
    clock.step(2)  # cut into sub-steps by Newton: not chosen by the estimate
    with pytest.raises(CoarseTimeStep, match=r"time\.dt = 0\.001 s is too coarse") as exc:
        clock.step(3)
    assert exc.value.dt == pytest.approx(dt_chosen * 16.0, rel=1e-12)
    note = exc.value.note()
    assert note.code is NoteCode.TIME_DT_REDUCED
    assert note.to_dict()["dt_used"] == pytest.approx(exc.value.dt)


def test_runs_none_of_whose_steps_the_estimate_chose_are_noted():
    only_first = _clock([(6.25e-5, math.nan, False)], check=False)
    only_first.step(1)
    assert [n.code for n in only_first.notes()] == [NoteCode.TIME_ERROR_UNESTIMATED]
    assert only_first.retry() is None  # not checked: the note is the answer
    checked = _clock([(6.25e-5, math.nan, False)])
    checked.step(1)
    retry = checked.retry()
    assert retry is not None
    assert retry.dt == pytest.approx(1e-3 / 16.0, rel=1e-12)
    forced = _clock([(6.25e-5, math.nan, False), (1e-5, 0.05, True), (1e-5, 0.3, False)])
    for n in (1, 2, 3):
        forced.step(n)
    assert [n.code for n in forced.notes()] == [NoteCode.TIME_STEPS_FORCED]
    assert "1 at dt_min" in forced.notes()[0].message
    chosen = _clock([(6.25e-5, math.nan, False), (5e-5, 0.05, False)])
    chosen.step(1)
    chosen.step(2)
    assert chosen.notes() == []
    assert chosen.retry() is None
