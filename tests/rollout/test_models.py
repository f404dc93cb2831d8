"""Models sent to worker processes: saved once, loaded with their own class."""

from __future__ import annotations

from pathlib import Path

import pytest

from sb3_egonav.rollout.models import SavedModel, is_sb3_model, portable_agent


def test_portable_agent(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO

    from tests.policies.fakes import FakePointNavEnv

    torch.set_num_threads(1)
    model = PPO("MultiInputPolicy", FakePointNavEnv(8, 8), n_steps=8, batch_size=8, device="cpu",
                policy_kwargs={"net_arch": [8]})
    saved = portable_agent(model, tmp_path)
    assert isinstance(saved, SavedModel) and Path(saved.path).is_file()
    assert saved.cls == "stable_baselines3.ppo.ppo:PPO"
    loaded = saved.load("cpu")
    assert is_sb3_model(loaded) and type(loaded) is PPO
    for a, b in zip(model.policy.parameters(), loaded.policy.parameters()):
        assert torch.equal(a, b)
    assert portable_agent(tmp_path / "m.zip", tmp_path) == str(tmp_path / "m.zip")
    assert portable_agent("expert", tmp_path) == "expert"
    assert not is_sb3_model(object())
