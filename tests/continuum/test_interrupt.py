"""Ctrl-C during a run: the history so far is written, then KeyboardInterrupt goes on."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from continuum.scene import scene_from_dict
from continuum.simulate import RunStatus, SimulationStatus, simulate
from continuum.solve import Stepper

SCENE = {
    "schema": 1, "name": "interrupted",
    "geometry": {"kind": "rectangle", "length": 0.6, "width": 0.1},
    "designs": {"paper": {"quartic": [585000.0, -3677630.0, 6041910.0]}},
    "material": {"design": "paper", "mu": 1.0e6, "beta": 200.0},
    "impact": {"x_max": 0.1},
    "time": {"dt": 1.0e-3, "t_end": 0.05},
    "model": {"kind": "lattice", "cell_size": 0.027},
}


def test_interrupt_writes_the_history_so_far(tmp_path, monkeypatch):
    calls = {"n": 0}
    step = Stepper.step

    def interrupted_step(self, dt, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 6:
            raise KeyboardInterrupt
        return step(self, dt, *args, **kwargs)

    monkeypatch.setattr(Stepper, "step", interrupted_step)
    with pytest.raises(KeyboardInterrupt, match="interrupted at step 6"):
        simulate(scene_from_dict(copy.deepcopy(SCENE)), tmp_path, progress=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    status = RunStatus.parse(summary["status"])
    assert status.code is SimulationStatus.INTERRUPTED
    assert summary["steps"] == 5  # the five steps finished before the interrupt
    assert len(summary["front"]["positions"]) == 6  # t = 0 and five steps
    assert (tmp_path / "history.npz").is_file()


def test_a_signal_while_a_step_is_recorded_keeps_its_records_whole(tmp_path, monkeypatch):
    # SIGINT arrives between the step's history record and its monitors' (a cheap step
    # spends most of its time there): it is held until the step's records are whole, then
    # ends the run after that step
    import os
    import signal

    from continuum.monitors import MonitorSet

    calls = {"n": 0}
    record = MonitorSet.record

    def record_then_signal(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 7:  # t = 0 and six steps: inside the sixth step's records
            os.kill(os.getpid(), signal.SIGINT)
        return record(self, *args, **kwargs)

    monkeypatch.setattr(MonitorSet, "record", record_then_signal)
    with pytest.raises(KeyboardInterrupt, match="interrupted after step 6"):
        simulate(scene_from_dict(copy.deepcopy(SCENE)), tmp_path, progress=False)
    assert calls["n"] == 7  # no step after it
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"].startswith("interrupted: after step 6 (t = ")
    assert summary["steps"] == 6
    assert len(summary["front"]["positions"]) == 7
    with np.load(tmp_path / "history.npz") as h:
        assert {k: len(h[k]) for k in ("t", "front", "width", "stored", "dissipated",
                                       "kinetic", "profiles")} == dict.fromkeys(
            ("t", "front", "width", "stored", "dissipated", "kinetic", "profiles"), 7)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
