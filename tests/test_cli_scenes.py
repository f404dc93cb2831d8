"""The command line in your own scenes: --scenes, --episodes-file, --habitat-episodes, --scene-dir."""

from __future__ import annotations

import gzip
import json

import pytest

from sb3_egonav.cli import main
from sb3_egonav.tasks import load_episodes
from tests.scenes.meshes import write_flat_glb


@pytest.fixture
def flat(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path / "cache"))
    (tmp_path / "scenes").mkdir()
    write_flat_glb(tmp_path / "scenes" / "flat.glb")
    return tmp_path / "scenes"


def _usage_error(capsys, argv: list[str], message: str) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and f"usage: sb3-egonav {argv[0]}" in err, err


def test_generate_evaluate_render_demo_in_a_mesh(flat, tmp_path, capsys):
    out = tmp_path / "eps.json.gz"
    assert main(["generate-episodes", str(out), "--scenes", str(flat), "--episodes", "3", "--seed", "2"]) == 0
    assert "wrote 3 episodes of 1 scenes" in capsys.readouterr().out
    eps, meta = load_episodes(out)
    assert [e.episode_id for e in eps] == ["flat_00000", "flat_00001", "flat_00002"]
    assert {e.scene_id for e in eps} == {"flat.glb"} and meta["scenes"] == ["flat.glb"]

    assert main(["evaluate", "expert", "--episodes-file", str(out), "--scenes", str(flat), "--workers", "1",
                 "--quiet", "--size", "16"]) == 0
    text = capsys.readouterr().out
    assert f"scenes={flat}" in text and f"episodes_file={out}" in text and "| expert" in text

    png = tmp_path / "frame.png"
    assert main(["render", "--scenes", str(flat), "--episode", "1", "--steps", "3", "--size", "32",
                 "--out", str(png)]) == 0
    assert png.stat().st_size > 0 and "of flat.glb" in capsys.readouterr().out

    demo = tmp_path / "demo"
    assert main(["demo", "--agent", "expert", "--scenes", str(flat), "--episodes-per-scene", "2", "--episodes",
                 "2", "--workers", "1", "--no-video", "--quiet", "--out", str(demo)]) == 0
    assert (demo / "trajectory.png").exists() and "scenes=" in capsys.readouterr().out


def test_generate_a_habitat_file(flat, tmp_path, capsys):
    out = tmp_path / "hab.json.gz"
    assert main(["generate-episodes", str(out), "--scenes", str(flat), "--episodes", "2", "--habitat"]) == 0
    assert "(Habitat format)" in capsys.readouterr().out
    doc = json.loads(gzip.decompress(out.read_bytes()))
    assert {"episode_id", "scene_id", "start_position", "start_rotation", "goals", "info"} <= set(doc["episodes"][0])
    assert main(["evaluate", "expert", "--habitat-episodes", str(out), "--scene-dir", str(flat), "--workers", "1",
                 "--quiet", "--size", "16"]) == 0


def test_scene_flag_errors(flat, tmp_path, capsys):
    mine = tmp_path / "mine.json.gz"
    assert main(["generate-episodes", str(mine), "--scenes", str(flat), "--episodes", "1"]) == 0
    capsys.readouterr()
    _usage_error(capsys, ["evaluate", "expert", "--habitat-episodes", str(mine), "--scene-dir", str(flat)],
                 "is not a Habitat PointNav file")
    _usage_error(capsys, ["evaluate", "expert", "--scene-dir", str(flat)], "--scene-dir resolves the scene ids")
    _usage_error(capsys, ["evaluate", "expert", "--scene-scale", "2"], "--scene-scale and --scene-up go with")
    _usage_error(capsys, ["generate-episodes", "val", str(mine), "--scenes", str(flat)], "not both")
    _usage_error(capsys, ["generate-episodes", str(mine)], "give a SPLIT, or --scenes")
    assert main(["evaluate", "expert", "--episodes-file", str(mine), "--quiet"]) == 1  # scene next to no file
    assert "resolves to no file" in capsys.readouterr().err
