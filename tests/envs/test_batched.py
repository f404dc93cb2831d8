"""BatchedVecEnv: several PointNav envs per worker process, the same trajectories as DummyVecEnv."""

from __future__ import annotations

import gc
import multiprocessing as mp
import threading
from multiprocessing import shared_memory

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT
from sb3_egonav.envs.batched import BatchedVecEnv, check_workers, default_workers, install_zoo_hook
from sb3_egonav.geometry import cartesian_to_polar, world_to_agent

KW = dict(width=16, height=16)


def _actions(rng: np.random.Generator, n_envs: int) -> np.ndarray:
    # STOP often enough that every env ends (and auto-resets) several episodes
    return rng.choice(4, size=n_envs, p=[0.15, 0.45, 0.2, 0.2])


def _assert_same_obs(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _assert_same_info(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key in a:
        if key == "terminal_observation":
            _assert_same_obs(a[key], b[key])
        elif key == "episode":  # Monitor's: wall-clock time "t" differs, returns and lengths do not
            assert (a[key]["r"], a[key]["l"]) == (b[key]["r"], b[key]["l"])
        elif isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        else:
            assert a[key] == b[key], key


@pytest.mark.parametrize("preset, env_kwargs", [
    ("habitat2019", dict(localization="gt")),
    ("noisy", dict(localization="ego", odometer="dead_reckoning")),
])
def test_trajectories_match_dummy_vec_env(preset: str, env_kwargs: dict) -> None:
    n_envs, steps = 4, 300
    dummy = sb3_egonav.make_vec_env(n_envs, preset, "tiny", seed=5, vec_env_cls="dummy", **env_kwargs, **KW)
    batched = sb3_egonav.make_vec_env(n_envs, preset, "tiny", seed=5, vec_env_cls="batched", workers=2,
                                      **env_kwargs, **KW)
    try:
        assert isinstance(batched, BatchedVecEnv) and batched.envs_per_worker == 2
        assert batched.observation_space == dummy.observation_space
        assert batched.action_space == dummy.action_space
        _assert_same_obs(batched.reset(), dummy.reset())
        for a, b in zip(batched.reset_infos, dummy.reset_infos):
            _assert_same_info(a, b)
        rng = np.random.default_rng(0)
        ends = np.zeros(n_envs, dtype=int)
        for t in range(steps):
            if t == steps // 2:  # seeds given through VecEnv.seed apply at the next reset, env i: seed + i
                assert batched.seed(11) == dummy.seed(11) == [11, 12, 13, 14]
                _assert_same_obs(batched.reset(), dummy.reset())
            actions = _actions(rng, n_envs)
            obs_b, rew_b, done_b, infos_b = batched.step(actions)
            obs_d, rew_d, done_d, infos_d = dummy.step(actions)
            _assert_same_obs(obs_b, obs_d)
            np.testing.assert_array_equal(rew_b, rew_d)
            np.testing.assert_array_equal(done_b, done_d)
            assert rew_b.dtype == rew_d.dtype and done_b.dtype == done_d.dtype
            for a, b in zip(infos_b, infos_d, strict=True):
                _assert_same_info(a, b)
            for a, b in zip(batched.reset_infos, dummy.reset_infos):
                _assert_same_info(a, b)
            ends += done_d
        # every env went through several auto-resets, each with its terminal observation checked
        assert (ends >= 3).all(), ends
    finally:
        batched.close()
        dummy.close()


def test_env_method_get_attr_set_attr_reach_the_right_env() -> None:
    from stable_baselines3.common.monitor import Monitor

    venv = sb3_egonav.make_vec_env(6, "habitat2019", "tiny", seed=0, vec_env_cls="batched", workers=3, **KW)
    try:
        venv.reset()
        venv.step(np.full(6, TURN_LEFT))
        assert venv.has_attr("set_odometer") is False and venv.has_attr("pointgoal") is True
        # answers come back in the order asked, across workers
        seeds = venv.env_method("get_wrapper_attr", "np_random", indices=[5, 0, 3])
        assert len(seeds) == 3 and all(isinstance(g, np.random.Generator) for g in seeds)
        goals = venv.env_method("pointgoal")
        assert [g.shape for g in goals] == [(2,)] * 6
        np.testing.assert_array_equal(venv.env_method("pointgoal", indices=[4, 1]), [goals[4], goals[1]])
        venv.set_attr("marker", "x", indices=[1, 4])
        assert venv.get_attr("marker", indices=[4, 1]) == ["x", "x"]
        assert venv.has_attr("marker") is False  # only two envs have it
        assert venv.env_is_wrapped(Monitor) == [True] * 6
        with pytest.raises(AttributeError, match="no_such_method"):
            venv.env_method("no_such_method", indices=2)
        with pytest.raises(IndexError, match="out of range"):
            venv.get_attr("marker", indices=[6])
        # an error inside a worker leaves the vector env usable
        obs, *_ = venv.step(np.full(6, MOVE_FORWARD))
        assert obs["depth"].shape == (6, 1, 16, 16)
    finally:
        venv.close()


def _oracle_tracks_the_goal(venv, n_steps: int = 6) -> bool:
    venv.reset()
    for i in range(n_steps):
        obs, _r, _d, infos = venv.step(np.full(venv.num_envs, MOVE_FORWARD if i % 2 else TURN_LEFT))
        for k, info in enumerate(infos):
            gt = cartesian_to_polar(*world_to_agent(info["pose"], info["goal"]))
            if abs(obs["pointgoal"][k][0] - gt[0]) > 1e-5:
                return False
    return True


def test_swap_odometer_reaches_every_env() -> None:
    from sb3_egonav.wrappers import swap_odometer

    venv = sb3_egonav.make_vec_env(4, "noisy", "tiny", seed=0, vec_env_cls="batched", workers=2,
                                   localization="ego", odometer="dead_reckoning", **KW)
    try:
        venv.reset()
        for _ in range(15):  # noisy actuation: dead reckoning drifts from the truth
            venv.step(np.full(4, MOVE_FORWARD))
        assert not _oracle_tracks_the_goal(venv, 15)
        assert swap_odometer(venv, "oracle", indices=[1]) == 1
        names = [type(o).__name__ for o in venv.get_attr("odometer")]
        assert names == ["DeadReckoningOdometer", "OracleOdometer", "DeadReckoningOdometer",
                         "DeadReckoningOdometer"]
        assert swap_odometer(venv, "oracle") == 4
        assert _oracle_tracks_the_goal(venv)
    finally:
        venv.close()


class _LockedOdometer:
    """An odometer holding a lock: it cannot be pickled."""

    def __init__(self) -> None:
        self.lock = threading.Lock()


def test_bad_input_is_refused_before_any_worker_starts() -> None:
    before = set(mp.active_children())
    with pytest.raises(ValueError, match=r"n_envs \(6\) is not divisible by workers \(4\).*\[1, 2, 3, 6\]"):
        sb3_egonav.make_vec_env(6, "habitat2019", "tiny", vec_env_cls="batched", workers=4, **KW)
    with pytest.raises(ValueError, match=r"more workers \(3\) than envs \(2\)"):
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="batched", workers=3, **KW)
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        BatchedVecEnv([lambda: None], workers=0)
    with pytest.raises(ValueError, match="only used with vec_env_cls='batched'"):
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="subproc", workers=2, **KW)
    with pytest.raises(ValueError, match="at least one env factory"):
        BatchedVecEnv([])
    with pytest.raises(ValueError, match="odometer _LockedOdometer cannot be pickled"):
        sb3_egonav.make_vec_env(2, "noisy", "tiny", vec_env_cls="batched", localization="ego",
                                odometer=_LockedOdometer(), **KW)
    lock = threading.Lock()
    fns = [lambda: sb3_egonav.make_env("habitat2019", "tiny", **KW)] * 3
    fns.append(lambda: (lock, sb3_egonav.make_env("habitat2019", "tiny", **KW))[1])
    with pytest.raises(ValueError, match="env factory 3 cannot be pickled"):
        BatchedVecEnv(fns, workers=2)
    assert set(mp.active_children()) == before


def test_default_worker_counts() -> None:
    assert default_workers(4, cores=2) == 2
    assert default_workers(3, cores=2) == 1  # 3 envs cannot be split over 2 workers evenly
    assert default_workers(12, cores=8) == 6
    assert default_workers(1, cores=16) == 1
    assert check_workers(8, None) == default_workers(8)
    assert check_workers(8, 4) == 4


def _shm_exists(name: str) -> bool:
    try:
        shm = shared_memory.SharedMemory(name=name)
    except FileNotFoundError:
        return False
    shm.close()
    return True


def test_workers_stop_on_close_and_on_garbage_collection() -> None:
    venv = sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="batched", workers=2, **KW)
    procs, names = venv.processes, [s.name for s in venv._shms]
    assert len(procs) == 2 and all(p.is_alive() for p in procs) and all(map(_shm_exists, names))
    venv.reset()
    venv.step_async(np.full(2, MOVE_FORWARD))  # close with a step in flight
    venv.close()
    venv.close()  # idempotent
    assert not any(p.is_alive() for p in procs) and all(p.exitcode == 0 for p in procs)
    assert not any(map(_shm_exists, names))

    venv = sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="batched", workers=1, **KW)
    procs, names = venv.processes, [s.name for s in venv._shms]
    venv.reset()
    venv.step(np.full(2, STOP))
    del venv
    gc.collect()
    assert not any(p.is_alive() for p in procs) and all(p.exitcode == 0 for p in procs)
    assert not any(map(_shm_exists, names))
    assert not [p for p in mp.active_children() if p.name.startswith("BatchedVecEnv")]


def test_a_failing_env_factory_is_reported_and_cleaned_up() -> None:
    def broken():
        raise KeyError("no such house")

    before = set(mp.active_children())
    with pytest.raises(KeyError, match="no such house"):
        BatchedVecEnv([broken, broken], workers=2)
    assert set(mp.active_children()) == before


def test_sb3_make_vec_env_and_the_zoo_hook() -> None:
    """The ``vec_env_cls`` SB3's ``make_vec_env`` (and so the zoo) calls with its env factories."""
    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(sb3_egonav.make_env, n_envs=2, seed=0, vec_env_cls=BatchedVecEnv,
                        env_kwargs=dict(preset="habitat2019", split="tiny", **KW))
    try:
        assert venv.workers == default_workers(2)
        obs = venv.reset()
        assert obs["depth"].shape == (2, 1, 16, 16)
    finally:
        venv.close()
    saved = ExperimentManager.default_vec_env_cls
    try:
        install_zoo_hook(workers=2)
        cls = ExperimentManager.default_vec_env_cls
        assert issubclass(cls, BatchedVecEnv)
        fns = [lambda: sb3_egonav.make_env("habitat2019", "tiny", **KW)] * 4
        venv = cls(fns)
        try:
            assert (venv.num_envs, venv.workers) == (4, 2)
        finally:
            venv.close()
    finally:
        ExperimentManager.default_vec_env_cls = saved


def test_zoo_trains_with_batched_vec_envs(tmp_path, monkeypatch) -> None:
    """``sb3-egonav zoo-train --workers 2 <rl_zoo3.train args>`` (run here in-process)."""
    import sys
    from pathlib import Path

    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_egonav.envs import batched

    monkeypatch.setattr(ExperimentManager, "default_vec_env_cls", None)
    monkeypatch.setattr(sys, "argv", list(sys.argv))
    built: list[tuple[int, int]] = []
    init = batched.BatchedVecEnv.__init__

    def spy(self, env_fns, **kwargs):
        init(self, env_fns, **kwargs)
        built.append((self.num_envs, self.workers))

    monkeypatch.setattr(batched.BatchedVecEnv, "__init__", spy)
    conf = Path(__file__).resolve().parents[2] / "zoo_configs" / "ppo_lstm_gt.yml"
    from sb3_egonav.cli import main

    main(["zoo-train", "--workers", "2", "--algo", "ppo_lstm", "--env", "sb3_egonav/PointNav-v0",
                  "--gym-packages", "sb3_egonav", "-f", str(tmp_path), "--conf-file", str(conf),
                  "--env-kwargs", "split:'tiny'", "width:16", "height:16", "localization:'gt'",
                  "-n", "128", "--eval-freq", "-1", "--num-threads", "1", "--seed", "0",
                  "--hyperparams", "n_steps:64", "batch_size:64", "n_epochs:1",
                  "policy_kwargs:dict(lstm_hidden_size=32)"])
    assert (2, 2) in built  # the training env: the config's 2 envs in 2 workers
    assert list(tmp_path.rglob("sb3_egonav-PointNav-v0.zip"))


def test_workers_exit_when_the_main_process_is_killed(tmp_path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "main.py"
    script.write_text(
        "import sys, time\n"
        "import sb3_egonav\n"
        "if __name__ == '__main__':\n"
        "    v = sb3_egonav.make_vec_env(2, 'habitat2019', 'tiny', vec_env_cls='batched', workers=2,\n"
        "                                width=16, height=16)\n"
        "    print(' '.join(str(p.pid) for p in v.processes), flush=True)\n"
        "    print(' '.join(s.name for s in v._shms), flush=True)\n"
        "    time.sleep(600)\n"
    )
    # stderr: the resource tracker reports the shared memory it frees for the killed process
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    try:
        pids = [int(x) for x in proc.stdout.readline().split()]
        names = proc.stdout.readline().split()
        assert len(pids) == 2 and len(names) == 3
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)

        def alive(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            try:  # a zombie waiting for its new parent to reap it has exited too
                with open(f"/proc/{pid}/stat") as f:
                    return f.read().split(")")[-1].split()[0] != "Z"
            except FileNotFoundError:
                return False
            return True

        deadline = time.monotonic() + 20
        while any(map(alive, pids)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(map(alive, pids))
        while any(map(_shm_exists, names)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(map(_shm_exists, names))
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("env_id", ["fake", "CartPole-v1"])
def test_time_limits_and_unstructured_spaces_match_dummy_vec_env(env_id: str) -> None:
    """Truncations (``TimeLimit.truncated``) and a ``Box`` observation space, against DummyVecEnv."""
    import sys
    from pathlib import Path

    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    make, actions_from = env_id, [0, 1]
    if env_id == "fake":  # never STOP: every episode ends at its step limit
        sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
        from tests.policies.fakes import FakePointNavEnv

        make, actions_from = (lambda: FakePointNavEnv(8, 8, max_steps=9)), [MOVE_FORWARD, TURN_LEFT]
    batched = make_vec_env(make, n_envs=6, seed=3, vec_env_cls=BatchedVecEnv, vec_env_kwargs=dict(workers=3))
    dummy = make_vec_env(make, n_envs=6, seed=3, vec_env_cls=DummyVecEnv)
    try:
        obs_b, obs_d = batched.reset(), dummy.reset()
        rng = np.random.default_rng(1)
        ends, truncations = 0, 0
        for _ in range(60):
            if isinstance(obs_d, dict):
                _assert_same_obs(obs_b, obs_d)
            else:
                assert obs_b.shape == (6, *batched.observation_space.shape)
                np.testing.assert_array_equal(obs_b, obs_d)
            actions = rng.choice(actions_from, 6)
            obs_b, rew_b, done_b, infos_b = batched.step(actions)
            obs_d, rew_d, done_d, infos_d = dummy.step(actions)
            np.testing.assert_array_equal(rew_b, rew_d)
            np.testing.assert_array_equal(done_b, done_d)
            for a, b in zip(infos_b, infos_d, strict=True):
                if isinstance(a.get("terminal_observation"), np.ndarray):
                    np.testing.assert_array_equal(a.pop("terminal_observation"), b.pop("terminal_observation"))
                _assert_same_info(a, b)
                truncations += a["TimeLimit.truncated"]
            ends += int(done_d.sum())
        assert ends >= 6
        if env_id == "fake":
            assert truncations == ends
    finally:
        batched.close()
        dummy.close()


def test_group_steps_match_full_steps_and_survive_other_commands() -> None:
    """Stepping one worker's envs at a time gives the full step's trajectories, auto-resets and
    ``reset_infos`` included; a command sent while group steps are in flight (``get_attr``,
    ``env_method``) is answered and the steps' answers still arrive."""
    n_envs, rng = 4, np.random.default_rng(3)
    full = sb3_egonav.make_vec_env(n_envs, "noisy", "tiny", seed=2, vec_env_cls="batched", workers=2, **KW)
    grouped = sb3_egonav.make_vec_env(n_envs, "noisy", "tiny", seed=2, vec_env_cls="batched", workers=2, **KW)
    try:
        assert grouped.step_groups == [slice(0, 2), slice(2, 4)]
        _assert_same_obs(full.reset(), grouped.reset())
        for t in range(30):
            actions = _actions(rng, n_envs)
            obs, rews, dones, infos = full.step(actions)
            grouped.step_group_async(1, actions[2:])
            grouped.step_group_async(0, actions[:2])
            if t % 7 == 3:  # commands while both groups step
                assert grouped.get_attr("config")[0] == full.get_attr("config")[0]
                assert grouped.get_attr("distance_to_goal")[3] == full.get_attr("distance_to_goal")[3]
                assert grouped.env_method("pointgoal")[1].tolist() == full.env_method("pointgoal")[1].tolist()
            parts = [grouped.step_group_wait(g) for g in (0, 1)]
            _assert_same_obs(obs, {k: np.concatenate([p[0][k] for p in parts]) for k in obs})
            np.testing.assert_array_equal(rews, np.concatenate([p[1] for p in parts]))
            np.testing.assert_array_equal(dones, np.concatenate([p[2] for p in parts]))
            for a, b in zip(infos, parts[0][3] + parts[1][3]):
                _assert_same_info(a, b)
            assert [sorted(i) for i in grouped.reset_infos] == [sorted(i) for i in full.reset_infos]
    finally:
        full.close()
        grouped.close()


def test_group_step_misuse_is_refused() -> None:
    venv = sb3_egonav.make_vec_env(4, "habitat2019", "tiny", seed=0, vec_env_cls="batched", workers=2, **KW)
    try:
        venv.reset()
        with pytest.raises(RuntimeError, match="no step in flight"):
            venv.step_group_wait(0)
        with pytest.raises(IndexError, match="out of range"):
            venv.step_group_async(2, np.zeros(2, dtype=np.int64))
        with pytest.raises(ValueError, match="needs 2 actions"):
            venv.step_group_async(0, np.zeros(3, dtype=np.int64))
        venv.step_group_async(0, np.ones(2, dtype=np.int64))
        with pytest.raises(RuntimeError, match="already has a step in flight"):
            venv.step_group_async(0, np.ones(2, dtype=np.int64))
        with pytest.raises(RuntimeError, match="group steps are in flight"):
            venv.step(np.ones(4, dtype=np.int64))
        venv.step_group_wait(0)
        venv.step_group_async(1, np.ones(2, dtype=np.int64))
        venv.reset()  # finishes and drops the step in flight
        with pytest.raises(RuntimeError, match="no step in flight"):
            venv.step_group_wait(1)
        venv.step(np.ones(4, dtype=np.int64))
    finally:
        venv.close()
