"""The ``sb3-egonav`` command line: the README's demo and argument errors."""

from __future__ import annotations

import pytest

from sb3_egonav.cli import main


def test_demo_runs_the_bundled_agent(tmp_path, capsys) -> None:
    """The README's main job, on one episode: metrics table, records and trajectory figure."""
    from sb3_egonav.pretrained import available

    out = tmp_path / "demo"
    assert main(["demo", "--episodes", "1", "--workers", "1", "--no-video", "--quiet",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    expected = "ego-localization policy" if "ego_policy" in available() else "classic"
    assert expected in text and "SPL" in text and "localization=ego" in text
    assert (out / "records.jsonl").stat().st_size > 0 and (out / "trajectory.png").exists()


def test_demo_walls_wraps_the_odometer(tmp_path, capsys) -> None:
    import json

    from sb3_egonav.pretrained import available

    with pytest.raises(SystemExit, match="--walls corrects the agent's odometer"):
        main(["demo", "--agent", "expert", "--walls", "--episodes", "1", "--out", str(tmp_path / "e")])
    if "noisy" not in available():
        pytest.skip("bundled models not installed")
    out = tmp_path / "walls"
    assert main(["demo", "--preset", "noisy", "--walls", "--episodes", "1", "--workers", "1", "--no-video",
                 "--quiet", "--out", str(out)]) == 0
    assert "corrected by the walls" in capsys.readouterr().out
    rec = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert rec["localization"] == "ego" and "corrected by the walls" in rec["agent"]


def test_demo_pairs_the_noisy_preset_with_its_retrained_models() -> None:
    import argparse

    from sb3_egonav.cli import _demo_agent
    from sb3_egonav.pretrained import available

    if not {"ego_policy", "ego_policy_noisy", "noiseless", "noisy"} <= set(available()):
        pytest.skip("bundled models not installed")
    for preset, policy, odometer in (("habitat2019", "ego_policy.zip", "pretrained:noiseless"),
                                     ("noisy", "ego_policy_noisy.zip", "pretrained:noisy")):
        agent, loc, odo, name = _demo_agent(argparse.Namespace(agent="auto", preset=preset))
        assert agent.endswith(policy) and loc == "ego" and odo == odometer, (agent, odo)
    _agent, _loc, odo, _name = _demo_agent(argparse.Namespace(agent="classic", preset="noisy"))
    assert odo == "pretrained:noisy"


def test_demo_expert_and_bad_arguments(tmp_path, capsys) -> None:
    out = tmp_path / "expert"
    assert main(["demo", "--agent", "expert", "--episodes", "1", "--workers", "1", "--no-video",
                 "--quiet", "--size", "32", "--out", str(out)]) == 0
    assert "shortest-path expert" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["demo", "--agent", "nobody"])
    from sb3_egonav.pretrained import available

    if "ego_policy" in available():
        with pytest.raises(SystemExit, match="64x64"):
            main(["demo", "--size", "32", "--episodes", "1", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="neither"):
        main(["evaluate", str(tmp_path / "missing.zip"), "--episodes", "1"])


def test_evaluate_takes_a_bundled_policy_by_name(tmp_path, capsys) -> None:
    from sb3_egonav.pretrained import available

    with pytest.raises(SystemExit, match="'pretrained:noisy' is a bundled odometer, not a policy; bundled policies: "):
        main(["evaluate", "pretrained:noisy", "--episodes", "1"])
    if "gt_policy" not in available():
        pytest.skip("gt_policy is not bundled")
    rec = tmp_path / "gt.jsonl"
    assert main(["evaluate", "pretrained:gt_policy", "--episodes", "1", "--workers", "1",
                 "--records", str(rec)]) == 0
    assert "SPL" in capsys.readouterr().out and rec.stat().st_size > 0
