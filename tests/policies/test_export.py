"""export_policy: a third of the size, the same actions, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_egonav.cli import main as cli_main
from sb3_egonav.make import make_env
from sb3_egonav.pipelines.train_policy import train_policy
from sb3_egonav.policies.export import export_policy
from sb3_egonav.policies.fast_recurrent import FastRecurrentPPO

th.set_num_threads(1)


def test_export_keeps_the_policy_and_drops_the_optimizer_state(tmp_path, capsys) -> None:
    src = train_policy("gt", total_timesteps=64, out_dir=tmp_path / "run", eval_freq=0, checkpoint_freq=0,
                       env_kwargs=dict(width=16, height=16), split="tiny", n_envs=1, n_steps=32,
                       progress=False, vec_env_cls="dummy", policy_kwargs=dict(lstm_hidden_size=32))
    dst = export_policy(src, tmp_path / "out" / "small.zip")
    assert dst.stat().st_size < 0.6 * src.stat().st_size
    a, b = FastRecurrentPPO.load(src), FastRecurrentPPO.load(dst)
    for k, v in a.policy.state_dict().items():
        assert th.equal(v, b.policy.state_dict()[k]), k
    assert not b.policy.optimizer.state_dict()["state"]
    env = make_env(split="tiny", width=16, height=16)
    obs, _ = env.reset(seed=0)
    start = np.ones((1,), dtype=bool)
    assert np.array_equal(a.predict(obs, None, start, deterministic=True)[0],
                          b.predict(obs, None, start, deterministic=True)[0])
    env.close()
    with pytest.raises(FileNotFoundError, match="no saved model"):
        export_policy(tmp_path / "missing.zip", tmp_path / "x.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    assert cli_main(["export-policy", str(bad), str(tmp_path / "y.zip")]) == 1
    assert "not a readable model" in capsys.readouterr().err
