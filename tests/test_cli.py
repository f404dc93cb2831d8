"""The ``sb3-egonav`` command line: the README's demo and argument errors."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sb3_egonav.cli import main
from sb3_egonav.evaluation import read_records


def _usage_error(capsys, argv: list[str], message: str) -> str:
    """``main(argv)`` is a usage error: exit status 2, the command's usage and ``message`` on
    standard error. Returns standard error."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert f"usage: sb3-egonav {argv[0]}" in err, err
    return err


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

    _usage_error(capsys, ["demo", "--agent", "expert", "--walls", "--episodes", "1", "--out", str(tmp_path / "e")],
                 "--walls corrects the agent's odometer")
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
    _usage_error(capsys, ["demo", "--agent", "nobody"], "invalid choice: 'nobody'")
    from sb3_egonav.pretrained import available

    if "ego_policy" in available():
        _usage_error(capsys, ["demo", "--size", "32", "--episodes", "1", "--out", str(tmp_path / "x")], "64x64")
    _usage_error(capsys, ["evaluate", str(tmp_path / "missing.zip"), "--episodes", "1"], "neither")


def test_evaluate_takes_a_bundled_policy_by_name(tmp_path, capsys) -> None:
    from sb3_egonav.pretrained import available

    _usage_error(capsys, ["evaluate", "pretrained:noisy", "--episodes", "1"],
                 "'pretrained:noisy' is a bundled odometer, not a policy; bundled policies: ")
    if "gt_policy" not in available():
        pytest.skip("gt_policy is not bundled")
    rec = tmp_path / "gt.jsonl"
    assert main(["evaluate", "pretrained:gt_policy", "--episodes", "1", "--workers", "1",
                 "--records", str(rec)]) == 0
    assert "SPL" in capsys.readouterr().out and rec.stat().st_size > 0


def test_every_long_running_command_takes_no_progress_and_quiet() -> None:
    """One spelling for scripts and logs: ``--no-progress`` and its alias ``--quiet`` set the same
    flag on every command that shows progress bars."""
    from sb3_egonav.cli import _build_parser, _pipeline_parser

    _, parsers = _build_parser()
    commands = {"demo": parsers["demo"], "evaluate": parsers["evaluate"]}
    commands.update({name: _pipeline_parser(name) for name in
                     ("collect-egomotion", "train-odometer", "train-policy", "reproduce")})
    positional = {"demo": [], "evaluate": ["expert"], "collect-egomotion": ["out"],
                  "train-odometer": ["data", "out.pt"], "train-policy": [], "reproduce": ["out"]}
    for name, parser in commands.items():
        assert not parser.parse_args(positional[name]).no_progress, name
        for flag in ("--no-progress", "--quiet"):
            assert parser.parse_args([*positional[name], flag]).no_progress, (name, flag)


def test_collect_and_train_odometer_pass_no_progress_on(tmp_path, monkeypatch) -> None:
    from sb3_egonav import cli
    from sb3_egonav.pipelines import train_odometer

    seen: dict[str, bool] = {}
    monkeypatch.setattr(cli, "collect_splits", lambda *a, **kw: seen.setdefault("collect", kw["progress"]))
    monkeypatch.setattr(train_odometer, "train_odometer",
                        lambda *a, **kw: seen.setdefault("train", kw["progress"]) and None)
    assert cli.main(["collect-egomotion", str(tmp_path / "ds"), "--no-progress"]) == 0
    assert cli.main(["train-odometer", str(tmp_path / "ds"), str(tmp_path / "vo.pt"), "--quiet"]) == 0
    assert seen == {"collect": False, "train": False}


def test_every_flag_has_help_and_no_flag_is_abbreviated(capsys) -> None:
    import argparse

    from sb3_egonav.cli import _build_parser

    parser, parsers = _build_parser()
    assert not parser.allow_abbrev
    for name, sub in parsers.items():
        assert not sub.allow_abbrev and "exit status: 0 done; 1" in sub.epilog, name
        for action in sub._actions:
            if not isinstance(action, argparse._HelpAction):
                assert action.help, (name, action.dest)
        text = sub.format_help()
        if any(a.dest == "preset" for a in sub._actions):
            assert "{habitat2019,noisy,challenge2020,challenge2021}" in text, name
    assert "(default: 2)" in parsers["evaluate"].format_help()  # --workers as in demo
    assert "(default: 2)" in parsers["demo"].format_help()
    assert "exit status: 0 done; 1" in " ".join(parser.format_help().split())
    # --episode is not taken for --episodes: the command's usage and a suggestion instead
    err = _usage_error(capsys, ["evaluate", "expert", "--episode", "3"], "unrecognized arguments: --episode 3")
    assert "did you mean --episodes?" in err
    _usage_error(capsys, ["evaluate", "expert", "--episodes", "0"], "must be >= 1")
    _usage_error(capsys, ["evaluate", "expert", "--localization", "ego"],
                 "--localization ego needs --odometer: a checkpoint path, pretrained:<name>")
    _usage_error(capsys, ["evaluate", "expert", "--odometer", "oracle"], "only used with --localization ego")
    _usage_error(capsys, ["render", "--steps", "x"], "not an integer")


def test_runtime_errors_exit_1(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    assert main(["evaluate", "expert", "--split", "tiny", "--size", "32", "--episodes", "1",
                 "--workers", "1", "--quiet", "--records", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "corrupted episode record" in err and "Traceback" not in err


def test_evaluate_prints_its_configuration(tmp_path, capsys) -> None:
    assert main(["evaluate", "expert", "--split", "tiny", "--size", "32", "--episodes", "2",
                 "--workers", "1", "--quiet", "--seed", "3"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    for field in ("agent=expert", "split=tiny", "preset=habitat2019", "localization=gt", "odometer=-",
                  "episodes=2", "seed=3", "actions=sampled"):
        assert field in first, first


def test_evaluate_goal_margin_is_recorded_and_checked(tmp_path, capsys) -> None:
    records = tmp_path / "m.jsonl"
    assert main(["evaluate", "expert", "--split", "tiny", "--size", "16", "--episodes", "1", "--workers", "1",
                 "--quiet", "--goal-margin", "0.1", "--records", str(records)]) == 0
    assert "goal_margin=0.1" in capsys.readouterr().out.splitlines()[0]
    (record,) = read_records(records)
    assert record.extra["evaluation"]["env"]["goal_margin"] == 0.1  # so that another margin is not resumed
    assert main(["evaluate", "expert", "--split", "tiny", "--size", "16", "--episodes", "1", "--workers", "1",
                 "--quiet", "--records", str(records)]) == 1
    assert "another evaluation" in capsys.readouterr().err
    _usage_error(capsys, ["evaluate", "expert", "--goal-margin", "-0.2"], "goal_margin must be a distance in [0, 2]")


def test_evaluate_stop_within_is_recorded_and_checked(tmp_path, capsys) -> None:
    records = tmp_path / "s.jsonl"
    assert main(["evaluate", "pretrained:gt_policy", "--episodes", "2", "--workers", "1", "--quiet",
                 "--stop-within", "0.15", "--records", str(records)]) == 0
    assert "stop_within=0.15" in capsys.readouterr().out.splitlines()[0]
    assert all(r.extra["evaluation"]["stop_within"] == 0.15 for r in read_records(records))
    assert main(["evaluate", "expert", "--split", "tiny", "--size", "16", "--episodes", "1",
                 "--stop-within", "0.2"]) == 1
    assert "not to the expert agent" in capsys.readouterr().err
    _usage_error(capsys, ["evaluate", "pretrained:gt_policy", "--stop-within", "-1"], "stop_within must be in")


def test_render_labels_its_panels(tmp_path, capsys) -> None:
    from PIL import Image

    out = tmp_path / "frame.png"
    assert main(["render", "--split", "tiny", "--size", "32", "--steps", "3", "--out", str(out)]) == 0
    frame = np.asarray(Image.open(out))
    assert frame.ndim == 3 and frame.shape[0] % 2 == 0 and frame.shape[1] % 2 == 0
    assert frame[:14].mean() < 80  # the dark title bars over the panels
    assert "after 3 expert steps" in capsys.readouterr().out


def _run_cli(args: list[str], **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sb3_egonav.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


@pytest.mark.parametrize("command", ["evaluate", "demo"])
def test_ctrl_c_keeps_the_episodes_and_the_rerun_resumes(tmp_path, command) -> None:
    """A real run interrupted with SIGINT once its first episode is kept: one line saying what was
    kept, no traceback, exit status 130; the same command again gives the uninterrupted table.
    All 30 tiny episodes are asked for so that the run cannot end between the first record and the
    signal (an expert episode at size 32 takes a few hundredths of a second)."""
    n = 30
    common = ["--split", "tiny", "--size", "32", "--episodes", str(n), "--workers", "2", "--quiet"]
    if command == "evaluate":
        records = tmp_path / "run" / "records.jsonl"
        argv = ["evaluate", "expert", *common, "--records", str(records)]
        full_argv = ["evaluate", "expert", *common, "--records", str(tmp_path / "full.jsonl")]
    else:
        records = tmp_path / "run" / "records.jsonl"
        argv = ["demo", "--agent", "expert", "--no-video", *common, "--out", str(tmp_path / "run")]
        full_argv = ["demo", "--agent", "expert", "--no-video", *common, "--out", str(tmp_path / "full")]
    proc = _run_cli(argv)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if records.exists() and records.read_text().count("\n") >= 1:
            break
        time.sleep(0.005)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "pybullet build time" not in err + out
    kept = len(read_records(records))
    assert 1 <= kept <= n // 3, err  # the workers stop at once: no episode started after the signal
    line = [ln for ln in err.splitlines() if ln.startswith("interrupted")]
    assert line == [f"interrupted: {kept} of {n} episodes kept in {records}; run the same command again to resume"]

    resumed = _run_cli(argv)
    out_resumed, err_resumed = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err_resumed
    full = _run_cli(full_argv)
    out_full, err_full = full.communicate(timeout=600)
    assert full.returncode == 0, err_full

    def table(text: str) -> list[str]:
        return [ln for ln in text.splitlines() if ln.startswith("|")]

    assert table(out_resumed) and table(out_resumed) == table(out_full)
    assert [r.to_dict() for r in read_records(records)] == [
        r.to_dict() for r in read_records(tmp_path / ("full.jsonl" if command == "evaluate" else "full/records.jsonl"))
    ]


def test_demo_video_is_the_first_record(tmp_path, capsys) -> None:
    import imageio.v3 as iio

    out = tmp_path / "demo"
    assert main(["demo", "--agent", "expert", "--split", "tiny", "--episodes", "1", "--workers", "1",
                 "--quiet", "--size", "32", "--out", str(out)]) == 0
    rec = read_records(out / "records.jsonl")[0]
    text = capsys.readouterr().out
    assert f"the same episode, {len(rec.actions)} steps" in text
    video = next(out.glob("episode.*"))
    if video.suffix == ".gif":
        n_frames = iio.imread(video, index=None).shape[0]
    else:
        import imageio.v2 as imageio

        reader = imageio.get_reader(video, format="FFMPEG")
        n_frames = reader.count_frames()
        reader.close()
    assert n_frames == len(rec.actions) + 1


def test_collect_egomotion_takes_the_odometer_camera_size_together(tmp_path, capsys) -> None:
    _usage_error(capsys, ["collect-egomotion", str(tmp_path / "d"), "--agent", "random", "--odometer-width", "32"],
                 "give --odometer-width and --odometer-height together")
    assert not (tmp_path / "d").exists()


def test_compare_pairs_two_evaluations_of_the_same_episodes(tmp_path, capsys) -> None:
    expert, rand = tmp_path / "expert.jsonl", tmp_path / "random.jsonl"
    common = ["--split", "tiny", "--size", "16", "--workers", "1", "--quiet"]
    assert main(["evaluate", "expert", "--episodes", "3", "--records", str(expert), *common]) == 0
    assert main(["evaluate", "random", "--episodes", "2", "--records", str(rand), *common]) == 0
    capsys.readouterr()
    assert main(["compare", str(expert), str(rand), "--names", "expert", "random", "--metrics", "success", "steps"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("2 episodes in both (1 only in A, 0 only in B); A: expert; B: random")
    row = next(line for line in out.splitlines() if line.startswith("| success |"))
    assert row.split("|")[2].strip() == "1.000" and row.split("|")[6].strip() == "2 / 0"  # the expert wins both
    assert main(["compare", str(expert), str(tmp_path / "missing.jsonl")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: records file not found: ") and "missing.jsonl" in err
    _usage_error(capsys, ["compare", str(expert), str(rand), "--metrics", "luck"], "invalid choice")
