"""The cell path's progress line: strain reached of its target, share of the path, ETA."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest

from cellfea.job import SweepSpec
from cellfea.solver.path import _log_step
from pipelines.cell import main as cell_main
from pipelines.cell_progress import path_progress


def _step(step: int, branch: int, eps: float) -> None:
    """One converged step as the path logs it (its own logging function)."""
    ev = SimpleNamespace(Pi=1.0, penetration=0.0)
    _log_step(step, branch, SimpleNamespace(eps=eps, ev=ev),
              SimpleNamespace(iters=3, residual=1e-12, n_neg=0), False, 1.0)


def test_progress_lines_from_the_paths_step_records(monkeypatch, caplog):
    clock = iter([0.0, 10.0, 40.0, 50.0, 80.0])
    sweep = SweepSpec(eps_max=0.35, backward=True, eps_min_backward=0.15)
    with caplog.at_level(logging.INFO), path_progress(sweep, "cell FEA c010", 30.0) as prog:
        prog.clock = lambda: next(clock)
        _step(1, 0, 0.01)  # t = 0: the solve's start
        _step(2, 0, 0.1)  # t = 10: not due
        _step(3, 0, 0.2)  # t = 40: the path is 0.35 + 0.20 long; 0.2 of it done
        _step(4, 0, 0.3)  # t = 50: 10 s after the last line, not due
        _step(5, 1, 0.25)  # t = 80: backward, 0.35 + 0.10 done
    assert prog.total == pytest.approx(0.55, rel=1e-12)
    first, second = prog.lines
    # 0.2 / 0.55 = 36 %; 40 s for 0.2, so 0.35 more at that rate: 70 s
    assert first == ("cell FEA c010: eps 0.2 of 0.35 (forward sweep), 36 % of the path, 40 s "
                     "so far, about 70 s left at the mean rate so far (at most: the backward "
                     "sweep may stop early)")
    # 0.45 / 0.55 = 82 %; 80 s x 0.10 / 0.45 = 17.8 s
    assert second.startswith("cell FEA c010: eps 0.25 of 0.15 (backward sweep), 82 % of the "
                             "path, 80 s so far, about 18 s left")
    assert [r.getMessage() for r in caplog.records
            if r.name == "pipelines.cell_progress"] == prog.lines
    _step(6, 1, 0.2)  # outside: the handler is gone
    assert len(prog.lines) == 2


def test_progress_path_lengths_of_the_sweeps():
    from pipelines.cell_progress import PathProgress

    fwd = PathProgress(SweepSpec(eps_max=0.3, backward=False))
    assert fwd.total == pytest.approx(0.3, rel=1e-12)
    assert fwd.may_stop_early is False
    reload = PathProgress(SweepSpec(eps_max=0.3, backward=True, eps_min_backward=0.1,
                                    stop_past_crossing=False, reload=True))
    assert reload.total == pytest.approx(0.7, rel=1e-12)  # 0.3 + 0.2 + 0.2
    assert reload.travelled(1, 0.2) == pytest.approx(0.4, rel=1e-12)
    assert reload.travelled(2, 0.2) == pytest.approx(0.6, rel=1e-12)
    with pytest.raises(ValueError, match="every_s"):
        PathProgress(SweepSpec(), every_s=0.0)


@pytest.mark.parametrize("value", ["0", "-5", "nan"])
def test_samm_cell_refuses_a_bad_progress_interval(tmp_path, capsys, value):
    assert cell_main(["--out", str(tmp_path / "c"), f"--progress-every={value}"]) == 2
    assert "--progress-every: need seconds > 0" in capsys.readouterr().err
