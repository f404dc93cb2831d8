"""Tests of sb3_egonav.evaluation.plots (and video.py): files are written and non-empty."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_egonav.evaluation import plots
from sb3_egonav.evaluation.records import EpisodeRecord
from sb3_egonav.metrics import aggregate
from sb3_egonav.scenes.spec import Box, SceneSpec

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class _Grid:
    """A stand-in navigation grid: a 4 x 3 m room with a pillar."""

    def __init__(self) -> None:
        self.resolution = 0.05
        self.origin = (0.0, 0.0)
        self.floor = np.ones((60, 80), dtype=bool)
        self.free = self.floor.copy()
        self.free[:3, :] = self.free[-3:, :] = self.free[:, :3] = self.free[:, -3:] = False
        self.free[20:40, 35:45] = False


def _record() -> EpisodeRecord:
    t = np.linspace(0, 1, 30)
    true = np.stack([0.5 + 3 * t, 0.5 + 2 * t**2, np.zeros_like(t)], axis=1)
    est = true + np.stack([0.2 * t, -0.1 * t, 0 * t], axis=1)
    return EpisodeRecord(
        episode_index=0,
        episode_id="ep0",
        scene_id="room",
        agent="ego-localization",
        localization="ego",
        preset="habitat2019",
        split="val",
        seed=1,
        metrics={"success": 0.0, "spl": 0.0, "softspl": 0.8, "distance_to_goal": 0.4},
        trajectory=true,
        estimated_trajectory=est,
        goal=[3.5, 2.5],
        start_pose=true[0],
        shortest_path=np.stack([0.5 + 3 * t, 0.5 + 2 * t], axis=1),
    )


def _is_png(path) -> bool:
    return path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


def test_plot_trajectory_on_grid_scene_and_none(tmp_path) -> None:
    rec = _record()
    out = plots.plot_trajectory(rec, _Grid(), tmp_path / "a" / "traj.png")
    assert out == tmp_path / "a" / "traj.png" and _is_png(out)
    scene = SceneSpec(
        scene_id="room",
        bounds=(0.0, 0.0, 4.0, 3.0),
        boxes=(Box(center=(2.0, 1.5, 1.0), half_extents=(0.25, 0.5, 1.0)),),
        floor_regions=((0.0, 0.0, 4.0, 3.0),),
    )
    assert _is_png(plots.plot_trajectory(rec.to_dict(), scene, tmp_path / "scene.png"))
    assert _is_png(plots.plot_trajectory(rec, None, tmp_path / "none.png", title="t"))


def test_plot_trajectory_errors(tmp_path) -> None:
    with pytest.raises(TypeError, match="NavGrid, a SceneSpec or None"):
        plots.plot_trajectory(_record(), object(), tmp_path / "x.png")
    empty = _record().to_dict()
    empty.update(trajectory=[], estimated_trajectory=[])
    with pytest.raises(ValueError, match="no trajectory"):
        plots.plot_trajectory(empty, None, tmp_path / "x.png")


def test_plot_error_histograms(tmp_path) -> None:
    rng = np.random.default_rng(0)
    errors = {k: rng.normal(scale=0.01, size=500) for k in ("x", "y", "z", "yaw")}
    assert _is_png(plots.plot_error_histograms(errors, tmp_path / "hist.png", title="VO"))
    with pytest.raises(ValueError, match="empty"):
        plots.plot_error_histograms({}, tmp_path / "h.png")
    with pytest.raises(ValueError, match="NaN"):
        plots.plot_error_histograms({"x": np.array([np.nan])}, tmp_path / "h.png")


def test_plot_metric_bars(tmp_path) -> None:
    rng = np.random.default_rng(1)
    recs = [{"softspl": v, "spl": v / 2, "success": float(v > 0.5)} for v in rng.random(20)]
    rows = {"gt": aggregate(recs), "ego": aggregate(recs[:10])}
    assert _is_png(plots.plot_metric_bars(rows, tmp_path / "bars.png", title="val"))
    with pytest.raises(KeyError, match="no metric 'distance_to_goal'"):
        plots.plot_metric_bars(rows, tmp_path / "b.png", metrics=["distance_to_goal"])
    with pytest.raises(ValueError, match="at least one row"):
        plots.plot_metric_bars({}, tmp_path / "b.png")


# --------------------------------------------------------------------------- video.py
@pytest.fixture()
def render_env():
    import sb3_egonav

    env = sb3_egonav.make_env(split="tiny", width=32, height=32, render_mode="rgb_array")
    yield env
    env.close()


def test_record_episode_video_mp4(tmp_path, render_env) -> None:
    from sb3_egonav.evaluation import video

    if not video.ffmpeg_available():
        pytest.skip("imageio-ffmpeg is not installed")
    out = video.record_episode_video(
        render_env, "expert", tmp_path / "ep.mp4", max_steps=15, episode_index=0, seed=0
    )
    assert out.suffix == ".mp4" and out.stat().st_size > 1000
    assert out.read_bytes()[4:8] == b"ftyp"  # an MP4 container
    import imageio.v2 as imageio

    reader = imageio.get_reader(out, format="FFMPEG")
    try:
        assert reader.count_frames() == 16  # the reset frame plus 15 steps
        frame = reader.get_data(0)
    finally:
        reader.close()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.mean() > 0


def test_record_episode_video_gif_fallback(tmp_path, render_env, monkeypatch) -> None:
    import imageio.v3 as iio

    from sb3_egonav.evaluation import video

    monkeypatch.setattr(video, "ffmpeg_available", lambda: False)
    out = video.record_episode_video(render_env, "random", tmp_path / "ep.mp4", max_steps=5, seed=0)
    assert out == tmp_path / "ep.gif"
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 6  # the reset frame plus one per step
    assert frames.shape[-1] in (3, 4) and frames.shape[1] % 2 == 0
    with pytest.raises(ValueError, match="fps"):
        video.record_episode_video(render_env, "random", tmp_path / "x.mp4", fps=0)


def test_video_is_the_evaluated_episode(tmp_path) -> None:
    """record_episode_video plays an episode with the evaluation's seeds (sampled actions by
    default), and replay_record_video the record's own actions: both are the measured episode."""
    import gymnasium as gym
    import imageio.v3 as iio

    import sb3_egonav
    from sb3_egonav.evaluation import evaluate, video

    kwargs = {"width": 32, "height": 32, "max_episode_steps": 12}
    rec = evaluate("random", split="tiny", n_episodes=2, seed=5, progress=False, env_kwargs=kwargs).records[1]

    class Logged(gym.Wrapper):
        actions: list[int] = []

        def step(self, action):
            self.actions.append(int(action))
            return self.env.step(action)

    env = Logged(sb3_egonav.make_env(split="tiny", render_mode="rgb_array", **kwargs))
    out = video.record_episode_video(env, "random", tmp_path / "agent.gif", seed=5, episode_index=1)
    assert env.actions == rec.actions
    assert iio.imread(out, index=None).shape[0] == len(rec.actions) + 1
    env.actions.clear()
    out = video.replay_record_video(env, rec, tmp_path / "replay.gif")
    assert env.actions == rec.actions
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == len(rec.actions) + 1
    assert frames.shape[1] % 2 == 0 and frames.shape[2] % 2 == 0
    env.close()
    other = sb3_egonav.make_env(split="tiny", render_mode="rgb_array", **{**kwargs, "width": 40, "height": 40})
    moved = type(rec).from_dict({**rec.to_dict(), "trajectory": [[p[0] + 1.0, *p[1:]] for p in rec.trajectory]})
    with pytest.raises(ValueError, match="does not replay"):
        video.replay_record_video(other, moved, tmp_path / "x.gif")
    other.close()
