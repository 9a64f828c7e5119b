"""Values that start with a minus sign reach the option's own check, which names it."""

from __future__ import annotations

import pytest

from pipelines.cli import SammParser, main


@pytest.mark.parametrize("value", ["-0.01L", "-1e-4", "-.5l", "-2"])
def test_a_negative_length_is_read_and_refused_by_name(tmp_path, capsys, value):
    assert main(["cell", "--c", value, "--out", str(tmp_path / "cell")]) == 2
    err = capsys.readouterr().err
    assert "--c: must be > 0" in err
    assert "expected one argument" not in err
    assert not (tmp_path / "cell" / "curve.json").exists()


def test_an_option_is_still_an_option():
    p = SammParser(prog="t")
    p.add_argument("--x")
    p.add_argument("-v", action="store_true")
    assert p.parse_args(["--x", "-1.5e3L"]).x == "-1.5e3L"
    assert p.parse_args(["-v"]).v
    with pytest.raises(SystemExit):
        p.parse_args(["--x", "-v"])  # a flag, not a value
