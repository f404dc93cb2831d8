"""Egomotion dataset: on-disk format (shards + manifest) and a torch ``Dataset`` reading it.

Layout of a dataset directory (one sub-directory per split)::

    <root>/
      train/        manifest.json  shard-00000.npz  shard-00001.npz ...
      val-seen/     manifest.json  ...
      val-unseen/   manifest.json  ...

Each shard is an uncompressed ``.npz`` (so its arrays can be memory-mapped) holding one scene's
pairs:

* ``depth_src``, ``depth_tgt``: ``(N, 1, H, W)`` uint16 millimetres (``"uint16_mm"``, default)
  or float16 normalized depth in ``[0, 1]`` (``"float16"``);
* ``rgb_src``, ``rgb_tgt``: ``(N, 3, H, W)`` uint8 (only when RGB was collected);
* ``action``: ``(N,)`` int8 (``NO_ACTION``, 4, for a multi-step pair ``(t, t+k)``, ``k > 1``:
  see ``collect_egomotion(gaps=...)``); ``egomotion``: ``(N, 4)`` float32 ``(dx, dy, dz, dyaw)`` of the
  target state in the source agent frame; ``collided``: ``(N,)`` bool; ``scene_id``: ``(N,)`` str;
  ``episode_id``: ``(N,)`` str; ``step``: ``(N,)`` int32 (index of the source state in its episode); ``meta``: a 0-d JSON
string describing the collection task that wrote the shard.

``manifest.json`` (written atomically, temp file + ``os.replace``) records the format version,
the preset and sensor contract of the env, the nominal motion (forward step, turn angle), the
depth encoding, counts, the action distribution and every shard with its size and sha256.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.actions import ACTION_NAMES
from sb3_egonav.fileio import atomic_write_bytes

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SPLITS",
    "PAIR_KINDS",
    "DEPTH_ENCODINGS",
    "encode_depth",
    "decode_depth",
    "sha256_file",
    "atomic_write_bytes",
    "write_shard",
    "read_manifest",
    "write_manifest",
    "new_manifest",
    "add_shard",
    "recount",
    "ShardPlan",
    "ResumableSplit",
    "EgomotionDataset",
]

FORMAT = "sb3_egonav.egomotion"
FORMAT_VERSION = 1
#: Dataset splits: train houses, train houses with disjoint pairs, val houses.
SPLITS = ("train", "val-seen", "val-unseen")
DEPTH_ENCODINGS = ("uint16_mm", "float16")
#: Names of the pair kinds by action code: the four actions, then ``MULTI_STEP`` for code
#: ``NO_ACTION`` (a pair spanning several steps), as counted in manifests.
PAIR_KINDS = (*ACTION_NAMES, "MULTI_STEP")
MANIFEST = "manifest.json"
_IMAGE_KEYS = ("depth_src", "depth_tgt", "rgb_src", "rgb_tgt")
_REQUIRED_KEYS = ("depth_src", "depth_tgt", "action", "egomotion", "collided", "scene_id")


def encode_depth(
    depth: np.ndarray, min_depth: float, max_depth: float, encoding: str = "uint16_mm"
) -> np.ndarray:
    """Encode normalized depth observations (values in ``[0, 1]``) for storage.

    Args:
        depth: Normalized depth, any shape.
        min_depth: The env's ``min_depth`` in metres.
        max_depth: The env's ``max_depth`` in metres.
        encoding: ``"uint16_mm"`` (metric millimetres) or ``"float16"`` (normalized).

    Returns:
        The encoded array.
    """
    depth = np.asarray(depth, dtype=np.float32)
    if encoding == "uint16_mm":
        metres = min_depth + np.clip(depth, 0.0, 1.0) * (max_depth - min_depth)
        return np.round(metres * 1000.0).astype(np.uint16)
    if encoding == "float16":
        return depth.astype(np.float16)
    raise ValueError(f"unknown depth encoding {encoding!r}; choose one of {DEPTH_ENCODINGS}")


def decode_depth(
    stored: np.ndarray, min_depth: float, max_depth: float, encoding: str = "uint16_mm"
) -> np.ndarray:
    """Inverse of :func:`encode_depth`: float32 normalized depth in ``[0, 1]``."""
    if encoding == "uint16_mm":
        metres = np.asarray(stored, dtype=np.float32) * np.float32(0.001)
        span = np.float32(max_depth - min_depth)
        return np.clip((metres - np.float32(min_depth)) / span, 0.0, 1.0)
    if encoding == "float16":
        return np.asarray(stored, dtype=np.float32)
    raise ValueError(f"unknown depth encoding {encoding!r}; choose one of {DEPTH_ENCODINGS}")


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            block = f.read(chunk)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


def write_shard(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """Write one shard atomically.

    Args:
        path: Destination ``.npz`` file.
        arrays: The shard's arrays (see the module docstring); must contain
            ``depth_src, depth_tgt, action, egomotion, collided, scene_id``.

    Returns:
        Shard record for the manifest: ``{"file", "n", "bytes", "sha256"}``.
    """
    missing = [k for k in _REQUIRED_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"shard is missing arrays {missing}")
    n = len(arrays["action"])
    for key, arr in arrays.items():
        if np.ndim(arr) and len(arr) != n:
            raise ValueError(f"shard array {key!r} has {len(arr)} rows, expected {n}")
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    return {
        "file": Path(path).name,
        "n": int(n),
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
    }


def read_manifest(split_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a split's ``manifest.json``.

    Raises:
        FileNotFoundError: No manifest in ``split_dir``.
        ValueError: The manifest is not valid JSON or not an egomotion manifest.
    """
    path = Path(split_dir) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no egomotion dataset manifest at {path}")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"corrupted egomotion manifest {path}: {exc}") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{path} is not an egomotion dataset manifest (format != {FORMAT!r})")
    if int(manifest.get("version", -1)) > FORMAT_VERSION:
        raise ValueError(
            f"{path} has format version {manifest.get('version')}, newer than supported "
            f"{FORMAT_VERSION}"
        )
    return manifest


def write_manifest(split_dir: str | os.PathLike[str], manifest: dict[str, Any]) -> None:
    """Write a split's manifest atomically."""
    data = json.dumps(manifest, indent=1, sort_keys=True).encode()
    atomic_write_bytes(Path(split_dir) / MANIFEST, data)


def new_manifest(
    split: str,
    preset: str | None,
    sensor_contract: dict[str, Any],
    motion: dict[str, float],
    depth_encoding: str = "uint16_mm",
    rgb: bool = False,
    collection: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """An empty (incomplete) manifest for a split.

    Args:
        split: Dataset split name.
        preset: Env preset the data comes from.
        sensor_contract: ``env.unwrapped.sensor_contract()``.
        motion: Nominal ``{"forward_step": m, "turn_angle": deg}`` of the env.
        depth_encoding: ``"uint16_mm"`` or ``"float16"``.
        rgb: Whether shards hold RGB pairs.
        collection: Collection parameters (agent, exploration, seed, ...), kept for resuming.
    """
    if depth_encoding not in DEPTH_ENCODINGS:
        raise ValueError(
            f"unknown depth encoding {depth_encoding!r}; choose one of {DEPTH_ENCODINGS}"
        )
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "split": split,
        "preset": preset,
        "sensor_contract": dict(sensor_contract),
        "motion": {k: float(v) for k, v in motion.items()},
        "depth_encoding": depth_encoding,
        "rgb": bool(rgb),
        "collection": dict(collection or {}),
        "n_pairs": 0,
        "n_collisions": 0,
        "action_counts": {name: 0 for name in PAIR_KINDS},
        "shards": [],
        "complete": False,
    }


def add_shard(manifest: dict[str, Any], record: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Add a written shard's record (from :func:`write_shard`) and its counts to a manifest."""
    rec = dict(record)
    scenes = np.unique(np.asarray(arrays["scene_id"]).astype(str)).tolist()
    rec["scene_ids"] = scenes
    manifest["shards"] = [s for s in manifest["shards"] if s["file"] != rec["file"]] + [rec]
    manifest["shards"].sort(key=lambda s: s["file"])
    counts = np.bincount(np.asarray(arrays["action"], dtype=np.int64), minlength=len(PAIR_KINDS))
    rec["action_counts"] = {name: int(counts[i]) for i, name in enumerate(PAIR_KINDS)}
    rec["n_collisions"] = int(np.count_nonzero(arrays["collided"]))
    recount(manifest)


def recount(manifest: dict[str, Any]) -> None:
    """Recompute a manifest's totals (pairs, collisions, actions) from its shards."""
    manifest["n_pairs"] = int(sum(s["n"] for s in manifest["shards"]))
    manifest["n_collisions"] = int(sum(s.get("n_collisions", 0) for s in manifest["shards"]))
    manifest["action_counts"] = {
        name: int(sum(s.get("action_counts", {}).get(name, 0) for s in manifest["shards"]))
        for name in PAIR_KINDS
    }


def _npz_members(path: Path, mmap: bool) -> dict[str, np.ndarray]:
    """Arrays of an ``.npz``; uncompressed members are memory-mapped when ``mmap``."""
    out: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if mmap and info.compress_type == zipfile.ZIP_STORED and key in _IMAGE_KEYS:
                out[key] = _memmap_member(path, info)
            else:
                with zf.open(info) as f:
                    out[key] = np.lib.format.read_array(f, allow_pickle=False)
    return out


def _memmap_member(path: Path, info: zipfile.ZipInfo) -> np.ndarray:
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        local = f.read(30)
        if local[:4] != b"PK\x03\x04":
            raise ValueError("bad zip local header")
        name_len = int.from_bytes(local[26:28], "little")
        extra_len = int.from_bytes(local[28:30], "little")
        start = info.header_offset + 30 + name_len + extra_len
        f.seek(start)
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        offset = f.tell()
    if dtype.hasobject:
        raise ValueError("object arrays cannot be memory-mapped")
    return np.memmap(
        path, dtype=dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C"
    )


class EgomotionDataset:
    """A split of an egomotion dataset as a torch-style map ``Dataset``.

    Image arrays are memory-mapped from the shards (nothing is decoded until asked for); the
    small per-pair arrays (actions, egomotion, collision flags, scene ids) are loaded.

    ``dataset[i]`` returns ``(x, action, egomotion)``: ``x`` a float32 torch tensor
    ``(C, H, W)`` (``C = 2`` depth pair or ``8`` RGB-D pair, as :mod:`models` expects), the
    action an int64 scalar tensor, the egomotion a float32 ``(4,)`` tensor. For training,
    :meth:`get_batch` gathers many pairs at once as numpy arrays, much faster.

    Args:
        path: The dataset root (holding split directories) or a split directory itself.
        split: One of ``"train"``, ``"val-seen"``, ``"val-unseen"`` (ignored when ``path`` is
            a split directory).
        channels: ``"depth"`` or ``"rgbd"`` (needs RGB in the shards).
        mmap: Memory-map image arrays instead of loading them.
        verify: Check every shard's sha256 against the manifest (reads every byte).

    Raises:
        FileNotFoundError: Missing manifest or shard (the message names it).
        ValueError: Corrupted shard (size, checksum, unreadable), unknown split or channels, or
            an incomplete collection.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        split: str = "train",
        channels: str = "depth",
        mmap: bool = True,
        verify: bool = False,
    ) -> None:
        root = Path(path)
        if (root / MANIFEST).is_file():
            split_dir = root
        else:
            if split not in SPLITS:
                raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
            split_dir = root / split
        if channels not in ("depth", "rgbd"):
            raise ValueError(f"unknown channels {channels!r}; choose 'depth' or 'rgbd'")
        self.split_dir = split_dir
        self.manifest = read_manifest(split_dir)
        if not self.manifest.get("complete", False):
            raise ValueError(
                f"egomotion dataset {split_dir} is incomplete "
                f"({self.manifest.get('n_pairs', 0)} pairs so far); resume the collection first"
            )
        self.channels = channels
        if channels == "rgbd" and not self.manifest.get("rgb", False):
            raise ValueError(f"channels='rgbd' needs RGB pairs, but {split_dir} has no RGB")
        self.encoding = self.manifest["depth_encoding"]
        contract = self.manifest["sensor_contract"]
        self.min_depth = float(contract["min_depth"])
        self.max_depth = float(contract["max_depth"])
        self._shards: list[dict[str, np.ndarray]] = []
        offsets = [0]
        for rec in self.manifest["shards"]:
            arrays = self._open_shard(split_dir / rec["file"], rec, mmap, verify)
            self._shards.append(arrays)
            offsets.append(offsets[-1] + int(rec["n"]))
        self._offsets = np.asarray(offsets, dtype=np.int64)
        if not self._shards:
            raise ValueError(f"egomotion dataset {split_dir} has no shards")
        self.actions = np.concatenate([s["action"] for s in self._shards]).astype(np.int64)
        self.egomotion = np.concatenate([s["egomotion"] for s in self._shards]).astype(np.float32)
        self.collided = np.concatenate([s["collided"] for s in self._shards]).astype(bool)
        self.scene_ids = np.concatenate([s["scene_id"] for s in self._shards]).astype(str)
        self.height, self.width = self._shards[0]["depth_src"].shape[-2:]

    @staticmethod
    def _open_shard(
        path: Path, rec: dict[str, Any], mmap: bool, verify: bool
    ) -> dict[str, np.ndarray]:
        if not path.is_file():
            raise FileNotFoundError(f"egomotion shard {path} listed in the manifest is missing")
        size = path.stat().st_size
        if size != int(rec["bytes"]):
            raise ValueError(
                f"corrupted egomotion shard {path}: {size} bytes, manifest says {rec['bytes']}"
            )
        if verify and sha256_file(path) != rec["sha256"]:
            raise ValueError(f"corrupted egomotion shard {path}: sha256 does not match manifest")
        try:
            arrays = _npz_members(path, mmap)
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
            raise ValueError(f"corrupted egomotion shard {path}: {exc}") from exc
        missing = [k for k in _REQUIRED_KEYS if k not in arrays]
        if missing:
            raise ValueError(f"corrupted egomotion shard {path}: missing arrays {missing}")
        n = int(rec["n"])
        bad = [k for k, a in arrays.items() if a.ndim and len(a) != n]
        if bad:
            raise ValueError(f"corrupted egomotion shard {path}: arrays {bad} do not have {n} rows")
        return arrays

    def __len__(self) -> int:
        """Number of pairs."""
        return int(self._offsets[-1])

    @property
    def nominal_motion(self) -> tuple[float, float]:
        """``(forward_step [m], turn_angle [deg])`` of the env the data came from."""
        m = self.manifest["motion"]
        return float(m["forward_step"]), float(m["turn_angle"])

    def get_batch(self, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        """Gather pairs as numpy arrays.

        Args:
            indices: Pair indices (any order; repeats allowed).

        Returns:
            ``{"x": (B, C, H, W) float32, "action": (B,) int64, "egomotion": (B, 4) float32,
            "collided": (B,) bool}``.
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"pair index out of range [0, {len(self)})")
        c = 2 if self.channels == "depth" else 8
        x = np.empty((idx.size, c, self.height, self.width), dtype=np.float32)
        shard_of = np.searchsorted(self._offsets, idx, side="right") - 1
        for s in np.unique(shard_of):
            sel = np.nonzero(shard_of == s)[0]
            local = idx[sel] - self._offsets[s]
            order = np.argsort(local, kind="stable")
            rows = local[order]
            dst = sel[order]
            sh = self._shards[int(s)]
            ds = decode_depth(sh["depth_src"][rows], self.min_depth, self.max_depth, self.encoding)
            dt = decode_depth(sh["depth_tgt"][rows], self.min_depth, self.max_depth, self.encoding)
            if self.channels == "depth":
                x[dst, 0] = ds[:, 0]
                x[dst, 1] = dt[:, 0]
            else:
                x[dst, 0:3] = sh["rgb_src"][rows].astype(np.float32) / 255.0
                x[dst, 3] = ds[:, 0]
                x[dst, 4:7] = sh["rgb_tgt"][rows].astype(np.float32) / 255.0
                x[dst, 7] = dt[:, 0]
        return {
            "x": x,
            "action": self.actions[idx],
            "egomotion": self.egomotion[idx],
            "collided": self.collided[idx],
        }

    def __getitem__(self, index: int) -> tuple[Any, Any, Any]:
        """One pair as torch tensors ``(x (C,H,W), action, egomotion (4,))``."""
        import torch

        if not -len(self) <= index < len(self):
            raise IndexError(f"pair index {index} out of range [0, {len(self)})")
        b = self.get_batch([index % len(self)])
        return (
            torch.from_numpy(b["x"][0]),
            torch.tensor(int(b["action"][0]), dtype=torch.int64),
            torch.from_numpy(b["egomotion"][0]),
        )

    def action_distribution(self) -> dict[str, float]:
        """Share of each action name among the pairs."""
        counts = np.bincount(self.actions, minlength=len(PAIR_KINDS))
        total = max(1, int(counts.sum()))
        return {name: float(counts[i]) / total for i, name in enumerate(PAIR_KINDS)}

    def __repr__(self) -> str:
        """Short description."""
        return (
            f"EgomotionDataset({str(self.split_dir)!r}, n={len(self)}, "
            f"{self.height}x{self.width}, channels={self.channels!r})"
        )


def _shard_ok(path: Path, rec: dict[str, Any] | None, key: dict[str, Any]) -> dict[str, Any] | None:
    """The manifest record of an existing valid shard for ``key``, else ``None``."""
    if not path.is_file():
        return None
    if rec is not None and path.stat().st_size == rec["bytes"] and sha256_file(path) == rec["sha256"]:
        return rec
    try:  # written by a worker, but the manifest was not updated before the interruption
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("action", "collided", "scene_id")}
        if meta != json.loads(json.dumps(key, sort_keys=True)):
            return None
    except Exception:
        return None
    return {
        "file": path.name,
        "n": int(len(arrays["action"])),
        "bytes": path.stat().st_size,
        "sha256": sha256_file(path),
        "_arrays": arrays,
    }


@dataclass(frozen=True)
class ShardPlan:
    """A shard a writer means to write: its file, the settings key stored in it, its pair count."""

    path: Path
    key: dict[str, Any]
    n_pairs: int


class ResumableSplit:
    """A split written shard by shard, resumable: the valid shards already there (from an
    interrupted run) are kept, :attr:`missing` says which planned shards are still to write, and
    the manifest is rewritten (atomically) as each new shard arrives.

    Args:
        split_dir: the split's folder.
        split: its name.
        preset: the env preset it is collected in.
        motion: the nominal ``forward_step`` and ``turn_angle``.
        settings: the collection settings; an existing manifest with other settings is refused.
        shards: the planned shards, in order.
        rgb: whether the shards hold RGB frames.

    Raises:
        ValueError: the folder holds a split collected with other settings.
    """

    def __init__(self, split_dir: Path, split: str, preset: str, motion: dict[str, float],
                 settings: dict[str, Any], shards: Sequence[ShardPlan], rgb: bool) -> None:
        self.split_dir, self.split, self.preset, self.motion, self.rgb = split_dir, split, preset, motion, rgb
        self.settings, self.shards = settings, list(shards)
        old: dict[str, Any] | None = None
        if (split_dir / "manifest.json").is_file():
            old = read_manifest(split_dir)
            if old.get("collection") != settings:
                raise ValueError(
                    f"{split_dir} was collected with other settings; use another out_dir or delete it "
                    f"(existing: {old.get('collection')}, requested: {settings})"
                )
        self.known = {s["file"]: s for s in (old or {}).get("shards", [])}
        self.done: list[tuple[dict[str, Any], dict[str, np.ndarray] | None]] = []
        self.missing: list[int] = []
        for i, plan in enumerate(self.shards):
            rec = _shard_ok(plan.path, self.known.get(plan.path.name), plan.key)
            if rec is None:
                self.missing.append(i)
            else:
                self.done.append((rec, rec.pop("_arrays", None)))
        self.n_steps = 0
        self.manifest: dict[str, Any] | None = None
        if old is not None:
            self.manifest = self._fresh(old["sensor_contract"])
            write_manifest(split_dir, self.manifest)

    def _fresh(self, contract: dict[str, Any]) -> dict[str, Any]:
        man = new_manifest(self.split, self.preset, contract, dict(self.motion),
                           depth_encoding=self.settings["depth_encoding"], rgb=bool(self.rgb),
                           collection=self.settings)
        for rec, arrays in self.done:
            if arrays is None:  # already in the old manifest with its counts
                man["shards"].append(self.known[rec["file"]])
            else:
                add_shard(man, rec, arrays)
        man["shards"].sort(key=lambda s: s["file"])
        recount(man)
        return man

    def add(self, record: dict[str, Any], arrays: dict[str, np.ndarray], contract: dict[str, Any],
            n_steps: int = 0) -> None:
        """Enter a shard just written (``record`` from :func:`write_shard`), and rewrite the
        manifest; ``n_steps``: env steps it took (for the timing note)."""
        if self.manifest is None:
            self.manifest = self._fresh(contract)
        add_shard(self.manifest, record, arrays)
        write_manifest(self.split_dir, self.manifest)
        self.n_steps += int(n_steps)

    def finish(self, elapsed: float) -> dict[str, Any]:
        """Mark the manifest complete (or not), note this run's timing, write it; return it."""
        manifest = self.manifest
        if manifest is None:  # nothing to do and no manifest: cannot happen with >= 1 task
            raise RuntimeError(f"no shards collected in {self.split_dir}")
        manifest["complete"] = len(manifest["shards"]) == len(self.shards)
        if self.missing:
            manifest["timing"] = {
                "seconds_last_run": elapsed,
                "env_steps_last_run": self.n_steps,
                "pairs_last_run": sum(self.shards[i].n_pairs for i in self.missing),
            }
        write_manifest(self.split_dir, manifest)
        return manifest
