from __future__ import annotations

import json

import pytest

from pipelines.cli import main


@pytest.fixture
def tiny_scene(tmp_path, strip):
    import tomli_w

    t = strip(output={"snapshots": [0.0, 0.02], "every": 10, "vtu": True, "xt": True},
                    time__t_end=0.04, stop={})
    p = tmp_path / "tiny.toml"
    p.write_text(tomli_w.dumps(t))
    return p


def test_simulate_writes_every_output(tiny_scene, tmp_path):
    out = tmp_path / "out"
    assert main(["simulate", str(tiny_scene), "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("velocity", "width", "positions"):
        assert key in summary["front"]
    for key in ("steps", "newton_iterations", "wall_s", "status", "scene", "version"):
        assert key in summary
    assert summary["status"] == "completed"
    assert summary["steps"] == 40
    assert len(summary["front"]["positions"]) == 41
    for name in ("xt.png", "front.png", "snapshots.png", "history.npz", "run.json",
                 "scene.toml", "fields.pvd"):
        assert (out / name).is_file(), name
    import meshio

    frames = sorted((out / "fields").glob("*.vtu"))
    assert len(frames) == 5
    m = meshio.read(frames[-1])
    assert "eps_vol" in m.cell_data
    assert "displacement" in m.point_data


def test_bad_scene_exits_2_with_message(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('schema = 1\nname = "x"\n[geometry]\nkind = "rectangle"\nlenght = 1.0\n')
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "geometry: unknown key(s) ['lenght']" in capsys.readouterr().err


def test_help_lists_simulate(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "simulate" in capsys.readouterr().out
