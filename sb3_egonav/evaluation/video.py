"""Record a video of one episode from the env's ``rgb_array`` render.

The env's render already shows the egocentric view beside the top-down map. MP4 is written with
imageio's ffmpeg plugin; where ffmpeg is not available the video falls back to an animated GIF.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.evaluation.evaluate import make_runner

__all__ = ["record_episode_video", "ffmpeg_available"]


def ffmpeg_available() -> bool:
    """Whether imageio can write MP4 (the ``imageio-ffmpeg`` binary is present)."""
    try:
        import imageio_ffmpeg

        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return False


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
    h, w = arr.shape[:2]
    if h % 2 or w % 2:
        arr = np.pad(arr, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return arr


def record_episode_video(
    env: Any,
    agent: Any,
    path: str | os.PathLike[str],
    fps: int = 10,
    max_steps: int = 500,
    *,
    seed: int | None = None,
    episode_index: int | None = None,
    deterministic: bool = True,
) -> Path:
    """Play one episode with ``agent`` and write the rendered frames as a video.

    Args:
        env: an env created with ``render_mode="rgb_array"``.
        agent: any agent :func:`sb3_egonav.evaluation.evaluate` accepts (model, ``"expert"``,
            ``"random"``, class, factory, ``.zip`` path).
        path: output file; ``.mp4`` (or any ffmpeg container). Without ffmpeg, or with a
            ``.gif`` suffix, an animated GIF is written instead (suffix ``.gif``).
        fps: frames per second.
        max_steps: at most this many actions (the episode may end earlier).
        seed: reset seed.
        episode_index: episode of the split to play (``options={"episode_index": ...}``).
        deterministic: deterministic actions for predict-style agents.

    Returns:
        The path of the written file (its suffix is ``.gif`` after a fallback).

    Raises:
        ValueError: bad ``fps``/``max_steps``, or the env does not render RGB frames.
    """
    if int(fps) < 1:
        raise ValueError(f"fps must be >= 1, got {fps}")
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    import imageio.v2 as imageio

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    use_gif = out.suffix.lower() == ".gif" or not ffmpeg_available()
    if use_gif:
        out = out.with_suffix(".gif")
    runner = make_runner(agent, env, deterministic)
    options = None if episode_index is None else {"episode_index": int(episode_index)}
    obs, _info = env.reset(seed=seed, options=options)
    runner.reset(seed)
    first = _frame(env)
    frames = [first]
    writer = None
    if not use_gif:
        writer = imageio.get_writer(out, format="FFMPEG", fps=int(fps), macro_block_size=1)
        writer.append_data(first)
        frames = []
    try:
        for _ in range(int(max_steps)):
            obs, _reward, terminated, truncated, _info = env.step(runner.act(obs))
            frame = _frame(env)
            if frame.shape != first.shape:
                raise ValueError(f"frame size changed from {first.shape} to {frame.shape}")
            if writer is not None:
                writer.append_data(frame)
            else:
                frames.append(frame)
            if terminated or truncated:
                break
    finally:
        if writer is not None:
            writer.close()
    if use_gif:
        imageio.mimsave(out, frames, duration=1000.0 / int(fps), loop=0)
    return out
