"""A small synthetic egomotion dataset (no simulator) for the tests of odometry training."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_egonav.odometry.dataset import (
    add_shard,
    encode_depth,
    new_manifest,
    write_manifest,
    write_shard,
)


def make_synthetic_dataset(
    root: str | os.PathLike[str],
    n_pairs: dict[str, int] | None = None,
    height: int = 40,
    width: int = 40,
    hfov: float = 90.0,
    pairs_per_shard: int = 100,
    seed: int = 0,
) -> Path:
    """Write a small synthetic egomotion dataset (no simulator needed) for the tests.

    Each "depth" frame is a random smooth wall-distance profile over the image columns. A turn
    shifts the columns by the turn's angle in pixels (and its sign), a forward move of ``u``
    metres brings every wall ``u`` closer, so the egomotion is recoverable from the pair.

    Args:
        root: Dataset root to create (holding ``train``, ``val-seen``, ``val-unseen``).
        n_pairs: Pairs per split (default ``{"train": 600, "val-seen": 100, "val-unseen": 100}``).
        height: Image height.
        width: Image width.
        hfov: Horizontal field of view in degrees (sets the pixel shift of a turn).
        pairs_per_shard: Pairs per shard file.
        seed: Random seed.

    Returns:
        ``root`` as a :class:`~pathlib.Path`.
    """

    n_pairs = n_pairs or {"train": 600, "val-seen": 100, "val-unseen": 100}
    root = Path(root)
    contract = {
        "width": width, "height": height, "hfov": hfov, "camera_height": 1.25,
        "camera_tilt": 0.0, "min_depth": 0.0, "max_depth": 10.0, "rgb": False,
        "preset": "synthetic", "depth_noise": 0.0, "actuation_noise": "none",
        "noise_multiplier": 1.0,
    }
    motion = {"forward_step": 0.25, "turn_angle": 10.0}
    px_per_rad = width / np.radians(hfov)
    rows = np.linspace(0.6, 1.0, height, dtype=np.float32)[:, None]
    for k, (split, n) in enumerate(n_pairs.items()):
        rng = np.random.default_rng(seed + 1000 * k)
        man = new_manifest(split, "synthetic", contract, motion, collection={"synthetic": True})
        split_dir = root / split
        for s0 in range(0, n, pairs_per_shard):
            m = min(pairs_per_shard, n - s0)
            pad = width // 2
            act = rng.choice([MOVE_FORWARD, TURN_LEFT, TURN_RIGHT], size=m, p=[0.58, 0.21, 0.21])
            ego = np.zeros((m, 4), dtype=np.float32)
            src = np.empty((m, 1, height, width), dtype=np.float32)
            tgt = np.empty_like(src)
            for i in range(m):
                knots = rng.uniform(1.0, 8.0, size=12)
                prof = np.interp(np.linspace(0, 11, width + 2 * pad), np.arange(12), knots)
                if act[i] == MOVE_FORWARD:
                    u = rng.uniform(0.05, 0.25)
                    ego[i, 0] = u
                    shift, closer = 0, u
                else:
                    yaw = np.radians(10.0) * rng.uniform(0.5, 1.5)
                    yaw = yaw if act[i] == TURN_LEFT else -yaw
                    ego[i, 3] = yaw
                    shift, closer = int(round(yaw * px_per_rad)), 0.0
                a = prof[pad : pad + width]
                b = prof[pad - shift : pad - shift + width] - closer
                src[i, 0] = np.clip(a[None, :] * rows / 10.0, 0, 1)
                tgt[i, 0] = np.clip(b[None, :] * rows / 10.0, 0, 1)
            arrays = {
                "depth_src": encode_depth(src, 0.0, 10.0),
                "depth_tgt": encode_depth(tgt, 0.0, 10.0),
                "action": act.astype(np.int8),
                "egomotion": ego,
                "collided": np.zeros(m, dtype=bool),
                "scene_id": np.array([f"synthetic-{split}-{s0 // pairs_per_shard}"] * m),
                "episode_id": np.array([f"{s0 + i}" for i in range(m)]),
                "step": np.zeros(m, dtype=np.int32),
            }
            rec = write_shard(split_dir / f"shard-{s0 // pairs_per_shard:05d}.npz", arrays)
            add_shard(man, rec, arrays)
        man["complete"] = True
        write_manifest(split_dir, man)
    return root
