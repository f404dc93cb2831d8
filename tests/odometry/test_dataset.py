"""Tests of the egomotion dataset format: round trip, memory mapping, corruption."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sb3_egonav.odometry.dataset import (
    EgomotionDataset,
    add_shard,
    decode_depth,
    encode_depth,
    new_manifest,
    write_manifest,
    write_shard,
)
from tests.odometry.synthetic import make_synthetic_dataset


def test_depth_encodings_round_trip() -> None:
    d = np.random.default_rng(0).random((3, 1, 8, 8)).astype(np.float32)
    mm = encode_depth(d, 0.0, 10.0, "uint16_mm")
    assert mm.dtype == np.uint16
    assert np.abs(decode_depth(mm, 0.0, 10.0, "uint16_mm") - d).max() <= 0.5e-3 / 10.0 + 1e-7
    f16 = encode_depth(d, 0.1, 10.0, "float16")
    assert np.abs(decode_depth(f16, 0.1, 10.0, "float16") - d).max() < 1e-3
    with pytest.raises(ValueError, match="unknown depth encoding"):
        encode_depth(d, 0.0, 10.0, "png")


def _write_split(root: Path, n: int = 10) -> tuple[Path, dict]:
    rng = np.random.default_rng(1)
    contract = {"width": 8, "height": 6, "hfov": 90.0, "camera_height": 1.25, "camera_tilt": 0.0,
                "min_depth": 0.0, "max_depth": 10.0, "rgb": True}
    man = new_manifest("train", "habitat2019", contract, {"forward_step": 0.25, "turn_angle": 10.0},
                       rgb=True)
    arrays = {
        "depth_src": encode_depth(rng.random((n, 1, 6, 8)), 0.0, 10.0),
        "depth_tgt": encode_depth(rng.random((n, 1, 6, 8)), 0.0, 10.0),
        "rgb_src": rng.integers(0, 256, (n, 3, 6, 8), dtype=np.uint8),
        "rgb_tgt": rng.integers(0, 256, (n, 3, 6, 8), dtype=np.uint8),
        "action": rng.integers(1, 4, n).astype(np.int8),
        "egomotion": rng.normal(size=(n, 4)).astype(np.float32),
        "collided": rng.random(n) < 0.3,
        "scene_id": np.array(["s0"] * n),
    }
    split_dir = root / "train"
    rec = write_shard(split_dir / "shard-0000-00.npz", arrays)
    add_shard(man, rec, arrays)
    man["complete"] = True
    write_manifest(split_dir, man)
    return split_dir, arrays


def test_round_trip_with_memory_map(tmp_path: Path) -> None:
    split_dir, arrays = _write_split(tmp_path)
    ds = EgomotionDataset(tmp_path, "train", channels="rgbd")
    assert isinstance(ds._shards[0]["depth_src"], np.memmap)
    assert len(ds) == 10 and (ds.height, ds.width) == (6, 8)
    np.testing.assert_array_equal(ds.egomotion, arrays["egomotion"])
    np.testing.assert_array_equal(ds.collided, arrays["collided"])
    b = ds.get_batch([7, 2, 7])
    assert b["x"].shape == (3, 8, 6, 8)
    np.testing.assert_allclose(b["x"][1, 0:3], arrays["rgb_src"][2] / 255.0, atol=1e-6)
    np.testing.assert_allclose(b["x"][0, 3], decode_depth(arrays["depth_src"][7, 0], 0, 10), atol=1e-6)
    np.testing.assert_allclose(b["x"][2, 7], decode_depth(arrays["depth_tgt"][7, 0], 0, 10), atol=1e-6)
    x, a, y = ds[7]
    np.testing.assert_allclose(x.numpy(), b["x"][0])
    assert int(a) == int(arrays["action"][7])
    man = json.loads((split_dir / "manifest.json").read_text())
    assert man["n_pairs"] == 10
    assert sum(man["action_counts"].values()) == 10
    # depth-only view of the same data
    assert EgomotionDataset(split_dir, channels="depth").get_batch([0])["x"].shape == (1, 2, 6, 8)


def test_corruption_and_missing_files(tmp_path: Path) -> None:
    split_dir, _ = _write_split(tmp_path)
    shard = split_dir / "shard-0000-00.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, different bytes
    shard.write_bytes(bytes(data))
    EgomotionDataset(tmp_path, "train")  # size check passes...
    with pytest.raises(ValueError, match="sha256"):
        EgomotionDataset(tmp_path, "train", verify=True)  # ...the checksum does not
    shard.write_bytes(bytes(data[:100]))
    with pytest.raises(ValueError, match="corrupted egomotion shard .*shard-0000-00.npz"):
        EgomotionDataset(tmp_path, "train")
    shard.unlink()
    with pytest.raises(FileNotFoundError, match="shard-0000-00.npz"):
        EgomotionDataset(tmp_path, "train")
    (split_dir / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupted egomotion manifest"):
        EgomotionDataset(tmp_path, "train")
    with pytest.raises(FileNotFoundError, match="manifest"):
        EgomotionDataset(tmp_path, "val-seen")
    with pytest.raises(ValueError, match="unknown split"):
        EgomotionDataset(tmp_path, "validation")


def test_incomplete_split_is_an_error(tmp_path: Path) -> None:
    split_dir, _ = _write_split(tmp_path)
    man = json.loads((split_dir / "manifest.json").read_text())
    man["complete"] = False
    write_manifest(split_dir, man)
    with pytest.raises(ValueError, match="incomplete"):
        EgomotionDataset(tmp_path, "train")


def test_synthetic_dataset(tmp_path: Path) -> None:
    make_synthetic_dataset(tmp_path, {"train": 50, "val-unseen": 20}, pairs_per_shard=16)
    ds = EgomotionDataset(tmp_path, "train")
    assert len(ds) == 50 and len(ds.manifest["shards"]) == 4
    assert len(EgomotionDataset(tmp_path, "val-unseen")) == 20
