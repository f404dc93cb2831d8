"""Egomotion collection in the real env: content, resume, worker processes."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_egonav.odometry.dataset import EgomotionDataset
from sb3_egonav.pipelines.collect import _RenderSwitch, collect_egomotion, collect_splits

KW = dict(env_split="tiny", pairs_per_scene=6, pairs_per_episode=3, width=16, height=16,
          progress=False)


def test_render_switch_renders_the_same_observations() -> None:
    env = sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16)
    obs, info = env.reset(seed=0, options={"episode_index": 1})
    base = env.unwrapped
    switch = _RenderSwitch.for_env(base)
    assert switch is not None
    actions = [MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD, TURN_RIGHT, MOVE_FORWARD]
    ref = [(info["pose"], obs["depth"].copy())]
    for a in actions:
        obs, _r, _t, _tr, info = env.step(a)
        ref.append((info["pose"], obs["depth"].copy()))
    env.reset(seed=0, options={"episode_index": 1})
    switch.off()
    poses = [base.pose]
    for a in actions:
        _o, _r, _t, _tr, info = env.step(a)
        poses.append(tuple(info["pose"]))
    switch.on()
    for (pose, depth), p in zip(ref, poses):
        np.testing.assert_allclose(p, pose, atol=1e-12)
        np.testing.assert_array_equal(switch.observation_at(np.asarray(p))["depth"], depth)
    env.close()


def test_collect_content_and_resume(tmp_path: Path) -> None:
    split_dir = collect_egomotion(tmp_path, split="train", n_workers=0, seed=3, **KW)
    ds = EgomotionDataset(tmp_path, "train", verify=True)
    assert len(ds) == 18 and len(set(ds.scene_ids)) == 3
    assert set(np.unique(ds.actions)) <= {MOVE_FORWARD, TURN_LEFT, TURN_RIGHT}
    ok = ~ds.collided
    turn = math.radians(10.0)
    for a, e in zip(ds.actions[ok], ds.egomotion[ok]):  # noiseless: exact nominal motion
        want = {MOVE_FORWARD: [0.25, 0, 0, 0], TURN_LEFT: [0, 0, 0, turn],
                TURN_RIGHT: [0, 0, 0, -turn]}[int(a)]
        np.testing.assert_allclose(e, want, atol=1e-5)
    b = ds.get_batch(np.arange(len(ds)))
    assert b["x"].shape == (18, 2, 16, 16) and 0.0 <= b["x"].min() and b["x"].max() <= 1.0
    # the depth frames differ from source to target unless the agent was blocked
    moved = np.abs(b["x"][:, 0] - b["x"][:, 1]).max(axis=(1, 2)) > 0
    assert moved[ok].all()
    man = json.loads((split_dir / "manifest.json").read_text())
    assert man["complete"] and man["sensor_contract"]["width"] == 16
    assert man["motion"] == {"forward_step": 0.25, "turn_angle": 10.0}

    # interruption: one shard lost, another written but never entered in the manifest
    shards = sorted(split_dir.glob("shard-*.npz"))
    mtimes = {p.name: os.stat(p).st_mtime_ns for p in shards}
    shards[0].unlink()
    man["shards"] = [s for s in man["shards"] if s["file"] != shards[1].name]
    man["complete"] = False
    (split_dir / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="incomplete"):
        EgomotionDataset(tmp_path, "train")
    collect_egomotion(tmp_path, split="train", n_workers=0, seed=3, **KW)
    again = EgomotionDataset(tmp_path, "train", verify=True)
    assert len(again) == 18
    assert os.stat(shards[1]).st_mtime_ns == mtimes[shards[1].name]  # adopted, not redone
    assert os.stat(shards[2]).st_mtime_ns == mtimes[shards[2].name]  # kept
    np.testing.assert_array_equal(again.egomotion, ds.egomotion)  # same seeds, same pairs
    with pytest.raises(ValueError, match="other settings"):
        collect_egomotion(tmp_path, split="train", n_workers=0, seed=4, **KW)


def test_collect_splits_with_worker_processes(tmp_path: Path) -> None:
    collect_splits(tmp_path, preset="noisy", pairs_per_scene=4, val_pairs_per_scene=2,
                   splits=("train", "val-seen"), n_workers=2, env_split="tiny",
                   pairs_per_episode=2, width=16, height=16, progress=False)
    train = EgomotionDataset(tmp_path, "train")
    val = EgomotionDataset(tmp_path, "val-seen")
    assert len(train) == 12 and len(val) == 6
    # train and val-seen use disjoint episodes of the same houses
    assert set(train.manifest["collection"]["scenes"]) == set(val.manifest["collection"]["scenes"])
    with np.load(train.split_dir / train.manifest["shards"][0]["file"]) as z:
        train_eps = set(z["episode_id"].tolist())
    with np.load(val.split_dir / val.manifest["shards"][0]["file"]) as z:
        val_eps = set(z["episode_id"].tolist())
    assert not train_eps & val_eps
    # noisy actuation: turns are never exactly nominal
    turns = train.actions == TURN_LEFT
    if turns.any():
        assert np.all(np.abs(train.egomotion[turns, 3] - math.radians(10)) > 1e-6)


def test_collect_argument_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown split"):
        collect_egomotion(tmp_path, split="val")
    with pytest.raises(ValueError, match="exploration"):
        collect_egomotion(tmp_path, exploration=1.5)
    with pytest.raises(ValueError, match="not an env override"):
        collect_egomotion(tmp_path, localization="ego")


def test_multi_step_pairs(tmp_path: Path) -> None:
    from sb3_egonav.actions import NO_ACTION

    kw = {**KW, "pairs_per_scene": 12, "pairs_per_episode": 4}
    collect_egomotion(tmp_path, split="train", n_workers=0, seed=1, gaps=[2, 3], **kw)
    ds = EgomotionDataset(tmp_path, "train")
    multi = ds.actions == NO_ACTION
    assert multi.sum() >= 0.8 * len(ds)  # only pairs cut at a trajectory's end are single steps
    assert ds.manifest["collection"]["gaps"] == [2, 3]
    assert ds.manifest["action_counts"]["MULTI_STEP"] == int(multi.sum())
    assert ds.action_distribution()["MULTI_STEP"] == pytest.approx(multi.mean())
    turn = math.radians(10.0)
    ok = multi & ~ds.collided
    assert ok.sum() > 5
    for e in ds.egomotion[ok]:  # noiseless: k nominal steps compose to multiples of 10 deg ...
        k_turns = e[3] / turn
        assert abs(k_turns - round(k_turns)) < 1e-3 and abs(round(k_turns)) <= 3
        assert math.hypot(e[0], e[1]) <= 3 * 0.25 + 1e-4  # ... and at most 3 forward steps
    assert np.abs(ds.egomotion[ok, 3]).max() > 0 and np.hypot(*ds.egomotion[ok, :2].T).max() > 0.3
    # consecutive-pair datasets keep their settings (and resume) as before: no "gaps" entry
    collect_egomotion(tmp_path / "plain", split="train", n_workers=0, seed=1, **kw)
    assert "gaps" not in EgomotionDataset(tmp_path / "plain", "train").manifest["collection"]


def test_multi_step_pair_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="gaps"):
        collect_egomotion(tmp_path, gaps=[0], **KW)
    with pytest.raises(ValueError, match="gaps"):
        collect_egomotion(tmp_path, gaps=[], **KW)
    with pytest.raises(ValueError, match="blind agent"):
        collect_egomotion(tmp_path, gaps=[1, 2], agent=lambda obs: 1, **KW)


@pytest.mark.parametrize(("flags", "backend", "address"), [
    ([], "local", None), (["--ray"], "ray", None), (["--ray", "10.0.0.1:6379"], "ray", "10.0.0.1:6379"),
])
def test_the_command_line_s_ray_flag(tmp_path: Path, monkeypatch, flags, backend, address) -> None:
    from sb3_egonav import cli

    seen: list[dict] = []
    monkeypatch.setattr(cli, "collect_splits", lambda *a, **kw: seen.append(kw))
    assert cli.main(["collect-egomotion", str(tmp_path), "--workers", "3", *flags]) == 0
    assert seen[0]["backend"] == backend and seen[0]["ray_address"] == address and seen[0]["n_workers"] == 3


def test_the_collection_s_backend_is_checked(tmp_path: Path) -> None:
    from sb3_egonav.pipelines.collect import CollectionConfig

    with pytest.raises(ValueError, match="unknown backend 'mpi'"):
        CollectionConfig(tmp_path, backend="mpi")
    with pytest.raises(ValueError, match="only used with backend='ray'"):
        collect_egomotion(tmp_path, ray_address="auto", **KW)
    assert not (tmp_path / "train").exists()


def test_collision_walks_make_collision_rich_pairs(tmp_path: Path) -> None:
    """With walk_share 0.5 about half the trajectories are the blind walk: far more pairs
    collide than with the expert's trajectories alone, the manifest records the share, and a
    dataset without walks keeps the settings it had (no "walk_share" entry)."""
    kw = {**KW, "pairs_per_scene": 30, "pairs_per_episode": 5}
    collect_egomotion(tmp_path / "plain", split="train", n_workers=0, seed=2, **kw)
    collect_egomotion(tmp_path / "walks", split="train", n_workers=0, seed=2, walk_share=0.5, **kw)
    plain = EgomotionDataset(tmp_path / "plain", "train")
    walks = EgomotionDataset(tmp_path / "walks", "train", verify=True)
    assert "walk_share" not in plain.manifest["collection"]
    assert walks.manifest["collection"]["walk_share"] == 0.5
    assert walks.collided.mean() > plain.collided.mean() + 0.1, (walks.collided.mean(), plain.collided.mean())
    # noiseless: collided forward moves mostly made less than the nominal step (blocked, or
    # sliding along the wall)
    blocked = (walks.actions == MOVE_FORWARD) & walks.collided
    moved = np.hypot(walks.egomotion[blocked, 0], walks.egomotion[blocked, 1])
    assert blocked.sum() >= 10 and (moved < 0.25 - 1e-4).mean() > 0.8 and moved.mean() < 0.15, moved
    with pytest.raises(ValueError, match="walk_share"):
        collect_egomotion(tmp_path / "bad", split="train", walk_share=1.5, **KW)


class _CountingPolicy:
    """An SB3-style ``predict`` whose recurrent state counts the steps since the episode start,
    recording the state and episode start it is given (the protocol of SB3's recurrent models)."""

    def __init__(self) -> None:
        self.calls: list[tuple[int | None, bool]] = []

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        start = bool(np.asarray(episode_start).reshape(-1)[0])
        self.calls.append((None if state is None else int(state), start))
        count = 0 if (state is None or start) else int(state) + 1
        return np.array([MOVE_FORWARD if count % 4 else TURN_LEFT]), count


def test_a_policy_keeps_its_memory_through_a_trajectory(tmp_path: Path) -> None:
    """A model agent is driven as in evaluation: its state is passed back at every step and the
    episode start is flagged only at each trajectory's first step, exploration steps included."""
    policy = _CountingPolicy()
    collect_egomotion(tmp_path, split="train", n_workers=0, seed=1, agent=policy, exploration=0.3,
                      **{**KW, "scenes": 1})
    starts = [i for i, (_state, start) in enumerate(policy.calls) if start]
    assert len(starts) >= 2 and starts[0] == 0  # one start per trajectory
    for i, (state, start) in enumerate(policy.calls):
        if not start:  # the step before's state, counted from the trajectory's start
            assert state == i - 1 - max(s for s in starts if s < i)
    assert len(EgomotionDataset(tmp_path, "train")) == KW["pairs_per_scene"]


def test_a_policy_file_is_an_agent(tmp_path: Path) -> None:
    """A saved recurrent policy collects in worker processes as in this process; an unknown agent
    name is refused before anything is written."""
    torch = pytest.importorskip("torch")
    from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO

    torch.set_num_threads(1)
    env = sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16)
    model = FastRecurrentPPO(EgoNavLstmPolicy, env, n_steps=8, batch_size=8, seed=0, device="cpu",
                             policy_kwargs={"lstm_hidden_size": 16})
    model.save(tmp_path / "policy.zip")
    env.close()
    kw = {**KW, "scenes": 2, "max_episode_steps": 40}
    for workers, out in ((0, "here"), (2, "workers")):
        collect_egomotion(tmp_path / out, split="train", n_workers=workers, seed=2,
                          agent=str(tmp_path / "policy.zip"), **kw)
    here, there = (EgomotionDataset(tmp_path / o, "train") for o in ("here", "workers"))
    np.testing.assert_array_equal(here.actions, there.actions)
    np.testing.assert_allclose(here.egomotion, there.egomotion)
    assert here.manifest["collection"]["agent"] == str(tmp_path / "policy.zip")
    with pytest.raises(ValueError, match="unknown agent 'no-such-policy'"):
        collect_egomotion(tmp_path / "bad", split="train", agent="no-such-policy", **KW)
    assert not (tmp_path / "bad").exists()


def test_a_policy_for_another_camera_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO

    torch.set_num_threads(1)
    env = sb3_egonav.make_env("habitat2019", "tiny", width=24, height=24)
    FastRecurrentPPO(EgoNavLstmPolicy, env, n_steps=8, batch_size=8, seed=0, device="cpu",
                     policy_kwargs={"lstm_hidden_size": 16}).save(tmp_path / "policy24.zip")
    env.close()
    with pytest.raises(ValueError, match=r"'depth': the model reads \(1, 24, 24\).*the env gives \(1, 16, 16\)"):
        collect_egomotion(tmp_path / "out", split="train", n_workers=2, agent=str(tmp_path / "policy24.zip"), **KW)
    assert not (tmp_path / "out").exists()


def test_pairs_through_an_odometer_camera_along_a_policy_path(tmp_path: Path) -> None:
    """With ``odometer_width`` / ``odometer_height`` the policy reads its own 16x16 camera and the
    pairs are the 24x24 camera's frames: the same paths as without it, and each pair's frames
    are what a 24x24 env renders after replaying the policy's actions in that episode."""
    actions_of = lambda t: MOVE_FORWARD if t % 4 else TURN_LEFT  # noqa: E731
    kw = {**KW, "scenes": 1, "exploration": 0.0, "n_workers": 0, "seed": 3}
    collect_egomotion(tmp_path / "plain", split="train", agent=_CountingPolicy(), **kw)
    collect_egomotion(tmp_path / "odo", split="train", agent=_CountingPolicy(), odometer_width=24,
                      odometer_height=24, **kw)
    plain, odo = (EgomotionDataset(tmp_path / o, "train") for o in ("plain", "odo"))
    np.testing.assert_array_equal(plain.actions, odo.actions)
    np.testing.assert_allclose(plain.egomotion, odo.egomotion)
    assert (odo.height, odo.width) == (24, 24)
    assert odo.manifest["sensor_contract"]["width"] == 24
    shard = np.load(tmp_path / "odo" / "train" / odo.manifest["shards"][0]["file"])
    env = sb3_egonav.make_env("habitat2019", "tiny", width=24, height=24)
    episodes = {str(ep.episode_id): ep for ep in env.unwrapped.episodes}
    x = odo.get_batch(np.arange(len(odo)))["x"]
    for i, (ep_id, step) in enumerate(zip(shard["episode_id"], shard["step"])):
        obs, _info = env.reset(options={"episode": episodes[str(ep_id)]})
        frames = [obs["depth"][0]]
        for t in range(int(step) + 1):
            obs, *_ = env.step(actions_of(t))
            frames.append(obs["depth"][0])
        np.testing.assert_allclose(x[i, 0], frames[-2], atol=2e-3)
        np.testing.assert_allclose(x[i, 1], frames[-1], atol=2e-3)
    env.close()
    with pytest.raises(ValueError, match="a blind agent .* reads no camera"):
        collect_egomotion(tmp_path / "blind", split="train", odometer_width=24, odometer_height=24, **kw)
    assert not (tmp_path / "blind").exists()
