"""train_policy: trains, evaluates, checkpoints and resumes (tiny split, tiny images)."""

from __future__ import annotations

import json

import pytest
import torch as th

from sb3_egonav.pipelines.train_policy import latest_checkpoint, train_policy
from sb3_egonav.policies import paper_ppo_kwargs
from sb3_egonav.policies.aux_ppo import AuxLossRecurrentPPO
from sb3_egonav.policies.fast_recurrent import FastRecurrentPPO

th.set_num_threads(1)
TINY = dict(env_kwargs=dict(width=16, height=16), split="tiny", eval_split="tiny", n_envs=2,
            progress=False, vec_env_cls="dummy", n_steps=32, eval_episodes=1,
            policy_kwargs=dict(lstm_hidden_size=32))


def test_train_checkpoint_resume(tmp_path) -> None:
    out = tmp_path / "run"
    path = train_policy("gt", total_timesteps=128, out_dir=out, eval_freq=128, checkpoint_freq=64,
                        warm_start_bc_episodes=2, bc_kwargs=dict(epochs=1), **TINY)
    assert path == out / "final_model.zip" and path.exists()
    assert latest_checkpoint(out / "checkpoints").name == "model_128_steps.zip"
    evals = [json.loads(x) for x in (out / "evaluations.jsonl").read_text().splitlines()]
    assert evals and {"success", "spl", "softspl", "distance_to_goal"} <= set(evals[0])
    assert (out / "best_model.zip").exists() and (out / "bc.json").exists()
    assert any((out / "tb").rglob("events.out.tfevents*"))
    model = FastRecurrentPPO.load(path)
    assert model.num_timesteps == 128 and model.gamma == 0.99 and model.n_epochs == 4
    assert model.learning_rate(1.0) == pytest.approx(2.5e-4) and model.learning_rate(0.5) == pytest.approx(1.25e-4)
    # resume continues from the last checkpoint up to the new total
    train_policy("gt", total_timesteps=192, out_dir=out, eval_freq=0, checkpoint_freq=64, **TINY)
    assert FastRecurrentPPO.load(path).num_timesteps == 192


def test_train_aux_variant(tmp_path) -> None:
    path = train_policy("none", aux="ego", total_timesteps=64, out_dir=tmp_path, eval_freq=0,
                        checkpoint_freq=0, **TINY)
    model = AuxLossRecurrentPPO.load(path)
    assert model.aux == "ego" and model.policy.aux_dim == 4


def test_defaults_and_errors(tmp_path) -> None:
    kw = paper_ppo_kwargs(n_envs=4)
    assert kw["batch_size"] == 256 and kw["max_grad_norm"] == 0.5 and kw["gae_lambda"] == 0.95
    assert kw["clip_range"](0.0) == 0.0 and kw["clip_range"](1.0) == pytest.approx(0.2)
    with pytest.raises(ValueError, match="gt, none, dead_reckoning, ego"):
        train_policy("gps", out_dir=tmp_path)
    with pytest.raises(ValueError, match="odometer"):
        train_policy("ego", out_dir=tmp_path)
    with pytest.raises(ValueError, match="goal, ego"):
        train_policy("none", aux="map", out_dir=tmp_path)
    with pytest.raises(ValueError, match="cannot be cloned from the expert"):
        train_policy("gt", warm_start_bc_episodes=2, policy_kwargs={"stop_within": 0.1}, out_dir=tmp_path)


def test_behaviour_cloning_only(tmp_path) -> None:
    """total_timesteps=0 with a BC warm start: the cloned policy is saved, no PPO update."""
    path = train_policy("gt", total_timesteps=0, out_dir=tmp_path, eval_freq=0, checkpoint_freq=0,
                        warm_start_bc_episodes=2, bc_kwargs=dict(epochs=1), **TINY)
    assert path.exists() and (tmp_path / "bc_model.zip").exists()
    assert FastRecurrentPPO.load(path).num_timesteps == 0
    with pytest.raises(ValueError, match="behaviour-cloning-only"):
        train_policy("gt", total_timesteps=0, out_dir=tmp_path / "x", **TINY)


def test_init_from_copies_weights_and_rejects_bad_sources(tmp_path) -> None:
    """init_from starts a new run from a saved policy; a missing, corrupted or mismatched file
    is a clear error."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_egonav.make import make_env
    from sb3_egonav.pipelines.train_policy import _init_policy

    src = train_policy("gt", total_timesteps=0, out_dir=tmp_path / "a", warm_start_bc_episodes=1,
                       bc_kwargs=dict(epochs=1), **TINY)

    def fresh(size: int) -> FastRecurrentPPO:
        env = DummyVecEnv([lambda: make_env(split="tiny", width=size, height=size)])
        return FastRecurrentPPO("EgoNavLstmPolicy", env, seed=1, n_steps=32,
                                policy_kwargs=dict(lstm_hidden_size=32))

    model = fresh(16)
    _init_policy(model, src)
    ref = FastRecurrentPPO.load(src).policy.state_dict()
    for k, v in model.policy.state_dict().items():
        assert th.equal(v.cpu(), ref[k].cpu()), k
    with pytest.raises(FileNotFoundError, match="no saved model"):
        _init_policy(model, tmp_path / "missing.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable SB3 model"):
        _init_policy(model, bad)
    with pytest.raises(ValueError, match="observation_space"):
        _init_policy(fresh(24), src)
    # through train_policy: the run records where it started from
    out = tmp_path / "b"
    train_policy("gt", total_timesteps=0, out_dir=out, warm_start_bc_episodes=1, init_from=src,
                 bc_kwargs=dict(epochs=1), **TINY)
    assert json.loads((out / "config.json").read_text())["init_from"] == str(src)


def test_critic_warmup_freezes_the_actor_only(tmp_path) -> None:
    """During the warm-up PPO updates change the critic's weights but not one actor weight;
    afterwards the actor trains again."""
    from sb3_egonav.pipelines.train_policy import actor_modules

    src = train_policy("gt", total_timesteps=0, out_dir=tmp_path / "a", warm_start_bc_episodes=1,
                       bc_kwargs=dict(epochs=1), **TINY)
    ref = FastRecurrentPPO.load(src).policy
    ref_sd = {k: v.clone() for k, v in ref.state_dict().items()}
    actor_ids = {id(q) for m in actor_modules(ref) for q in m.parameters()}
    actor_keys = {n for n, q in ref.named_parameters() if id(q) in actor_ids}
    assert any(k.startswith("action_net") for k in actor_keys)
    assert not any(k.startswith(("value_net", "lstm_critic")) for k in actor_keys)

    def changed(path) -> set[str]:
        sd = FastRecurrentPPO.load(path).policy.state_dict()
        return {k for k, v in sd.items() if k in ref_sd and not th.equal(v, ref_sd[k])}

    warm = train_policy("gt", total_timesteps=128, out_dir=tmp_path / "w", init_from=src, eval_freq=0,
                        checkpoint_freq=0, critic_warmup_steps=128, **TINY)
    moved = changed(warm)
    assert moved and not (moved & actor_keys), sorted(moved & actor_keys)
    assert any(k.startswith("value_net") for k in moved)
    after = train_policy("gt", total_timesteps=128, out_dir=tmp_path / "x", init_from=src, eval_freq=0,
                         checkpoint_freq=0, critic_warmup_steps=64, **TINY)
    assert changed(after) & actor_keys
    with pytest.raises(ValueError, match="critic_warmup_steps"):
        train_policy("gt", total_timesteps=64, out_dir=tmp_path / "y", critic_warmup_steps=-1, **TINY)


def test_batched_vec_env_trains_the_same_policy(tmp_path) -> None:
    """With the same seed, the batched vec env gives the same trajectories, so the same weights."""
    kw = dict(total_timesteps=64, eval_freq=0, checkpoint_freq=0, **TINY)
    dummy = train_policy("gt", out_dir=tmp_path / "d", **kw)
    batched = train_policy("gt", out_dir=tmp_path / "b", **{**kw, "vec_env_cls": "batched"}, workers=2)
    a, b = FastRecurrentPPO.load(dummy), FastRecurrentPPO.load(batched)
    assert a.num_timesteps == b.num_timesteps == 64
    ref = a.policy.state_dict()
    for k, v in b.policy.state_dict().items():
        assert th.equal(v, ref[k]), k
    with pytest.raises(ValueError, match="not divisible by workers"):
        train_policy("gt", out_dir=tmp_path / "x", **{**kw, "vec_env_cls": "batched", "n_envs": 3}, workers=2)


def test_vector_level_localization_trains_the_same_policy(tmp_path) -> None:
    """Ego localization (the oracle) at the vector level, in batched workers, with the updates
    on 2 threads, trains the policy the per-env layer trains in one process: the estimates are
    the same, so are the trajectories; the update's thread count moves only float rounding."""
    kw = dict(total_timesteps=64, eval_freq=0, checkpoint_freq=0, odometer="oracle", **TINY)
    per_env = train_policy("ego", out_dir=tmp_path / "p", **kw)
    vec = train_policy("ego", out_dir=tmp_path / "v", **{**kw, "vec_env_cls": "batched"}, workers=2,
                       vec_localization=True, update_threads=2)
    a, b = FastRecurrentPPO.load(per_env), FastRecurrentPPO.load(vec)
    assert b.update_threads == 2 and a.update_threads is None
    ref = a.policy.state_dict()
    for k, v in b.policy.state_dict().items():
        th.testing.assert_close(v, ref[k], atol=1e-5, rtol=1e-4, msg=k)
    assert th.get_num_threads() == 1  # restored after the updates
    with pytest.raises(ValueError, match="update_threads"):
        train_policy("gt", out_dir=tmp_path / "x", **{**kw, "odometer": None}, update_threads=0)


def test_a_gpu_that_is_not_there_is_refused_before_any_worker_starts(tmp_path, monkeypatch) -> None:
    from sb3_egonav.pipelines import train_policy as train_mod

    monkeypatch.setattr(th.cuda, "is_available", lambda: False)
    monkeypatch.setattr(train_mod, "make_vec_env", lambda *a, **k: pytest.fail("envs were built"))
    with pytest.raises(ValueError, match="no CUDA GPU"):
        train_policy("gt", total_timesteps=64, out_dir=tmp_path, device="cuda", **TINY)


def test_train_policy_command_passes_the_vec_env_flags(monkeypatch) -> None:
    from sb3_egonav import cli
    from sb3_egonav.pipelines import train_policy as train_mod

    seen: dict = {}
    monkeypatch.setattr(train_mod, "train_policy", lambda **kw: seen.update(kw) or "final_model.zip")
    cli.main(["train-policy", "--n-envs", "8", "--vec-env", "batched", "--workers", "2", "--no-progress"])
    assert (seen["vec_env_cls"], seen["workers"], seen["n_envs"]) == ("batched", 2, 8)
    cli.main(["train-policy", "--n-envs", "4", "--ray", "10.0.0.1:6379", "--workers", "2", "--no-progress"])
    assert (seen["vec_env_cls"], seen["ray_address"], seen["workers"]) == ("ray", "10.0.0.1:6379", 2)
    cli.main(["train-policy", "--ray", "--no-progress"])
    assert (seen["vec_env_cls"], seen["ray_address"]) == ("ray", None)
    cli.main(["train-policy", "--vec-localization", "--update-threads", "2", "--no-progress"])
    assert seen["vec_localization"] is True and seen["update_threads"] == 2
    # behaviour cloning only, the bundled gt_policy's first command (the config checks the BC episodes)
    cli.main(["train-policy", "--total-timesteps", "0", "--bc-episodes", "5", "--no-progress"])
    assert (seen["total_timesteps"], seen["warm_start_bc_episodes"]) == (0, 5)


def test_config_validates_and_collects_ppo_arguments(tmp_path) -> None:
    from sb3_egonav.pipelines.train_policy import TrainPolicyConfig

    with pytest.raises(ValueError, match="unknown localization 'bogus'"):
        TrainPolicyConfig(localization="bogus")
    with pytest.raises(ValueError, match="needs an odometer"):
        TrainPolicyConfig(localization="ego")
    with pytest.raises(ValueError, match="n_envs and eval_episodes must be >= 1"):
        TrainPolicyConfig(n_envs=0)
    cfg = TrainPolicyConfig("none", aux="goal", seed=3, out_dir=tmp_path, ppo_kwargs={"n_steps": 16})
    assert cfg.variant == "aux-goal" and cfg.run_dir == tmp_path
    assert cfg.env_args == {"localization": "none", "odometer": None, "privileged": "goal"}
    assert cfg.summary()["ppo_kwargs"] == {"n_steps": "16"}
    assert TrainPolicyConfig(preset="noisy").run_dir.as_posix() == "runs/gt_noisy_s0"
