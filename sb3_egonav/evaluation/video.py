"""Videos and still frames of episodes, with labelled panels.

A frame (:func:`labelled_frame`) shows the egocentric view(s) — RGB when the env renders it, and
depth coloured with a perceptual colormap (viridis) over the range the frame actually holds —
beside the env's top-down map (shortest path, true path, goal, agent) with the agent's
*estimated* path drawn over it, each panel titled, and below them a step counter and a legend.

:func:`record_episode_video` plays an agent with the seeds :func:`~sb3_egonav.evaluation.evaluate`
gives the same episode, so its video is the episode of the evaluation's record (sampled actions
by default, as the evaluation). :func:`replay_record_video` replays a record's own actions, so the
video is the measured episode whatever the agent. MP4 is written with imageio's ffmpeg plugin;
where ffmpeg is not available the video falls back to an animated GIF.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.actions import ACTION_NAMES
from sb3_egonav.envs.topdown import topdown_map
from sb3_egonav.evaluation.records import EpisodeRecord
from sb3_egonav.rollout.agents import make_runner
from sb3_egonav.rollout.loop import play_episode
from sb3_egonav.rollout.seeding import agent_seed, episode_seed

__all__ = ["record_episode_video", "replay_record_video", "labelled_frame", "ffmpeg_available"]

#: Colours of the top-down map's marks (those of :func:`sb3_egonav.envs.topdown.topdown_map`) and
#: of the estimated path drawn over it.
LEGEND = (
    ("shortest path", (40, 170, 60)),
    ("true path", (40, 90, 220)),
    ("estimated path", (200, 40, 200)),
    ("goal", (220, 40, 40)),
    ("agent", (250, 150, 20)),
)
_ESTIMATED = dict(LEGEND)["estimated path"]
_HEADER = 14  # pixels of a panel title
_FOOTER = 34  # pixels of the step counter and legend


def ffmpeg_available() -> bool:
    """Whether imageio can write MP4 (the ``imageio-ffmpeg`` binary is present)."""
    try:
        import imageio_ffmpeg

        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return False


def _even(arr: np.ndarray) -> np.ndarray:
    """``arr`` padded to even height and width (H.264 needs them)."""
    h, w = arr.shape[:2]
    if h % 2 or w % 2:
        arr = np.pad(arr, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return arr


def _frame(env: Any) -> np.ndarray:
    """The env's current RGB frame as uint8 ``(H, W, 3)`` with even sides (for H.264)."""
    frame = env.render()
    if frame is None:
        raise ValueError("env.render() returned None: create the env with render_mode='rgb_array'")
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise ValueError(f"env.render() must return an (H, W, 3) image, got shape {arr.shape}")
    arr = arr[:, :, :3]
    if arr.dtype != np.uint8:
        arr = np.clip(arr, 0, 255).astype(np.uint8)
    return _even(arr)


def _depth_metres(env: Any, obs: Any) -> np.ndarray:
    """The depth observation in metres ``(H, W)`` (it is scaled to [0, 1] between the config's
    ``min_depth`` and ``max_depth``)."""
    cfg = env.unwrapped.config
    d01 = np.asarray(obs["depth"], dtype=np.float64).reshape(np.shape(obs["depth"])[-2:])
    return cfg.min_depth + d01 * (cfg.max_depth - cfg.min_depth)


def _colour_depth(depth_m: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Viridis over the range the depth image holds (at least 0.1 m wide): ``(rgb, lo, hi)``."""
    from matplotlib import colormaps

    lo, hi = float(np.nanmin(depth_m)), float(np.nanmax(depth_m))
    hi = max(hi, lo + 0.1)
    x = np.clip((depth_m - lo) / (hi - lo), 0.0, 1.0)
    rgb = (colormaps["viridis"](x)[..., :3] * 255).astype(np.uint8)
    return rgb, lo, hi


def _resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """Nearest-neighbour resize (keeps the pixels of small observations visible)."""
    rows = np.minimum((np.arange(h) * img.shape[0] / h).astype(int), img.shape[0] - 1)
    cols = np.minimum((np.arange(w) * img.shape[1] / w).astype(int), img.shape[1] - 1)
    return img[rows][:, cols]


def _titled(img: np.ndarray, title: str) -> np.ndarray:
    """``img`` under a dark title bar."""
    from PIL import Image, ImageDraw

    bar = Image.new("RGB", (img.shape[1], _HEADER), (30, 30, 34))
    ImageDraw.Draw(bar).text((3, 1), title, fill=(240, 240, 240))
    return np.concatenate([np.asarray(bar), img], axis=0)


def _map_pixels(env: Any, xy: np.ndarray, size: int) -> np.ndarray:
    """World ``(x, y)`` points as pixels of :func:`~sb3_egonav.envs.topdown.topdown_map`'s image
    (the same mapping: grid cells scaled to ``size`` on the longer side, north up)."""
    grid = env.unwrapped.navgrid
    ny, nx = grid.shape
    scale = size / max(nx, ny)
    hs = max(int(ny * scale), 1)
    xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
    px = (xy[:, 0] - grid.origin[0]) / grid.resolution * scale
    py = hs - (xy[:, 1] - grid.origin[1]) / grid.resolution * scale
    return np.stack([px, py], axis=1)


def labelled_frame(
    env: Any,
    obs: Any,
    *,
    step: int | None = None,
    n_steps: int | None = None,
    action: int | None = None,
    distance: float | None = None,
    estimated_path: Sequence[Sequence[float]] | None = None,
    size: int = 256,
) -> np.ndarray:
    """One labelled frame of the current state: views, top-down map, step counter and legend.

    Args:
        env: an sb3_egonav env (any wrapper stack) after ``reset``/``step``.
        obs: its last observation (the depth, and RGB when present, are drawn from it).
        step, n_steps: the step counter (``step k / n``).
        action: the action just taken (its name is shown).
        distance: geodesic distance to the goal, metres.
        estimated_path: the agent's estimated poses ``[[x, y, ...], ...]`` so far (world frame).
        size: side of the top-down map in pixels; the views share that height.

    Returns:
        ``uint8 (H, W, 3)`` with even sides.
    """
    from PIL import Image, ImageDraw

    base = env.unwrapped
    depth_rgb, lo, hi = _colour_depth(_depth_metres(env, obs))
    views = [(depth_rgb, f"depth {lo:.2f}-{hi:.2f} m")]
    if isinstance(obs, dict) and "rgb" in obs:
        views.insert(0, (np.asarray(obs["rgb"]).transpose(1, 2, 0), "RGB"))
    tile_h = (size + _HEADER) // len(views) - _HEADER
    tile_w = max(int(round(tile_h * depth_rgb.shape[1] / depth_rgb.shape[0])), 1)
    left = np.concatenate([_titled(_resize(v, tile_h, tile_w), t) for v, t in views], axis=0)

    top = topdown_map(base, size)
    if estimated_path is not None and len(estimated_path) >= 2:
        pts = _map_pixels(env, np.asarray(estimated_path, dtype=np.float64)[:, :2], size)
        img = Image.fromarray(top)
        ImageDraw.Draw(img).line([tuple(p) for p in pts], fill=_ESTIMATED, width=2)
        top = np.asarray(img)
    right = _titled(top, "top-down map")
    height = max(left.shape[0], right.shape[0])
    left = np.pad(left, ((0, height - left.shape[0]), (0, 0), (0, 0)), constant_values=255)
    right = np.pad(right, ((0, height - right.shape[0]), (0, 0), (0, 0)), constant_values=255)
    body = np.concatenate([left, right], axis=1)

    footer = Image.new("RGB", (body.shape[1], _FOOTER), (255, 255, 255))
    draw = ImageDraw.Draw(footer)
    parts = []
    if step is not None:
        parts.append(f"step {step}" + (f" / {n_steps}" if n_steps is not None else ""))
    if action is not None:
        parts.append(f"action {ACTION_NAMES[int(action)] if 0 <= int(action) < 4 else action}")
    if distance is not None:
        parts.append(f"distance to goal {distance:.2f} m")
    draw.text((4, 2), "   ".join(parts), fill=(0, 0, 0))
    x = 4
    for name, colour in LEGEND:
        draw.rectangle([x, 21, x + 9, 29], fill=colour)
        draw.text((x + 12, 19), name, fill=(0, 0, 0))
        x += 16 + int(draw.textlength(name))
    return _even(np.concatenate([body, np.asarray(footer)], axis=0))


class _Writer:
    """Frames to an MP4 (ffmpeg) or, without ffmpeg or for a ``.gif`` path, an animated GIF."""

    def __init__(self, path: str | os.PathLike[str], fps: int) -> None:
        if int(fps) < 1:
            raise ValueError(f"fps must be >= 1, got {fps}")
        import imageio.v2 as imageio

        self._imageio = imageio
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.gif = self.path.suffix.lower() == ".gif" or not ffmpeg_available()
        if self.gif:
            self.path = self.path.with_suffix(".gif")
        self.fps = int(fps)
        self.frames: list[np.ndarray] = []
        self._writer: Any = None
        self._shape: tuple[int, ...] | None = None

    def add(self, frame: np.ndarray) -> None:
        if self._shape is None:
            self._shape = frame.shape
            if not self.gif:
                self._writer = self._imageio.get_writer(
                    self.path, format="FFMPEG", fps=self.fps, macro_block_size=1
                )
        elif frame.shape != self._shape:
            raise ValueError(f"frame size changed from {self._shape} to {frame.shape}")
        if self._writer is not None:
            self._writer.append_data(frame)
        else:
            self.frames.append(frame)

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        elif self.gif and self.frames:
            self._imageio.mimsave(self.path, self.frames, duration=1000.0 / self.fps, loop=0)
        return self.path


def record_episode_video(
    env: Any,
    agent: Any,
    path: str | os.PathLike[str],
    fps: int = 10,
    max_steps: int = 500,
    *,
    seed: int = 0,
    episode_index: int = 0,
    deterministic: bool = False,
    labelled: bool = True,
) -> Path:
    """Play episode ``episode_index`` with ``agent`` as :func:`~sb3_egonav.evaluation.evaluate`
    plays it under evaluation seed ``seed``, and write the frames as a video.

    The env is reset with :func:`~sb3_egonav.evaluation.episode_seed` of ``(seed,
    episode_index)`` and the agent reseeded as in the evaluation, so (for an env made with the
    evaluation's settings) the video shows the episode of the evaluation's record.

    Args:
        env: an env created with ``render_mode="rgb_array"``.
        agent: any agent :func:`~sb3_egonav.evaluation.evaluate` accepts.
        path: output file; ``.mp4`` (or any ffmpeg container). Without ffmpeg, or with a
            ``.gif`` suffix, an animated GIF is written instead (suffix ``.gif``).
        fps: frames per second.
        max_steps: at most this many actions (the episode may end earlier).
        seed: evaluation seed.
        episode_index: episode of the split.
        deterministic: argmax actions for predict-style agents; the default samples them, as
            the evaluation does.
        labelled: :func:`labelled_frame` frames (views, map with the estimated path, step counter,
            legend); ``False``: the env's own ``render()``.

    Returns:
        The path of the written file (its suffix is ``.gif`` after a fallback).

    Raises:
        ValueError: bad ``fps``/``max_steps``, or the env does not render RGB frames.
    """
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    writer = _Writer(path, fps)
    runner = make_runner(agent, env, deterministic)
    index = int(episode_index)
    estimated: list[list[float]] = []

    def frame(obs: Any, info: dict[str, Any], k: int, action: int | None) -> None:
        estimated.append(_estimate(info))
        writer.add(_labelled(env, obs, info, k, None, action, estimated) if labelled else _frame(env))

    try:
        play_episode(
            env, runner, seed=episode_seed(seed, index), options={"episode_index": index},
            agent_seed=agent_seed(seed, index), max_steps=int(max_steps),
            on_reset=lambda obs, info: frame(obs, info, 0, None),
            on_step=lambda step: frame(step.next_obs, step.info, step.t + 1, step.action),
        )
    finally:
        out = writer.close()
    return out


def _estimate(info: dict[str, Any]) -> list[float]:
    """The estimated pose of a step's info (the true pose under GT localization)."""
    return np.asarray(info.get("pose_estimate", info["pose"]), dtype=np.float64).ravel().tolist()


def _labelled(
    env: Any,
    obs: Any,
    info: dict[str, Any],
    step: int,
    n_steps: int | None,
    action: int | None,
    estimated: Sequence[Sequence[float]],
) -> np.ndarray:
    distance = info.get("distance_to_goal")
    return labelled_frame(
        env,
        obs,
        step=step,
        n_steps=n_steps,
        action=action,
        distance=None if distance is None else float(distance),
        estimated_path=estimated,
    )


def replay_record_video(
    env: Any, record: EpisodeRecord, path: str | os.PathLike[str], fps: int = 10
) -> Path:
    """Replay the actions of an evaluation record and write the labelled frames as a video.

    The env (made with the record's preset, split, localization and camera, and
    ``render_mode="rgb_array"``) is reset with the record's seed and episode, and stepped with
    the record's actions, so the video is the measured episode, step for step; the estimated
    path drawn is the record's.

    Returns:
        The path of the written file (``.gif`` without ffmpeg).

    Raises:
        ValueError: the env does not replay the record (its true path leaves the record's: the
            env was made with other settings), or the record has no actions.
    """
    if not record.actions:
        raise ValueError(f"episode {record.episode_id!r}: the record has no actions to replay")
    writer = _Writer(path, fps)
    obs, info = env.reset(seed=record.seed, options={"episode_index": record.episode_index})
    estimated = record.estimated_trajectory or record.trajectory
    n = len(record.actions)
    try:
        writer.add(_labelled(env, obs, info, 0, n, None, estimated[:1]))
        for k, action in enumerate(record.actions, start=1):
            obs, _reward, _terminated, _truncated, info = env.step(action)
            if record.trajectory and not np.allclose(
                np.asarray(info["pose"])[:2], record.trajectory[k][:2], atol=1e-4
            ):
                raise ValueError(
                    f"episode {record.episode_id!r} does not replay: at step {k} the agent is at "
                    f"{np.round(info['pose'][:2], 3).tolist()}, the record says "
                    f"{np.round(record.trajectory[k][:2], 3).tolist()} (make the env with the "
                    "record's preset, split, localization and camera size)"
                )
            writer.add(_labelled(env, obs, info, k, n, action, estimated[: k + 1]))
    finally:
        out = writer.close()
    return out
