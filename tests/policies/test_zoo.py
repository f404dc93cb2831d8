"""rl-baselines3-zoo: the yaml configs train with ``--algo ppo_lstm`` and ``rl_zoo3.enjoy`` replays."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "zoo_configs").glob("*.yml"))
ENV_ID = "sb3_egonav/PointNav-v0"


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=400)


def test_every_config_is_complete() -> None:
    names = {p.stem for p in CONFIGS}
    assert {"ppo_lstm_gt", "ppo_lstm_none", "ppo_lstm_dead_reckoning", "ppo_lstm_ego",
            "ppo_lstm_aux_goal", "ppo_lstm_aux_ego"} <= names
    for path in CONFIGS:
        conf = yaml.safe_load(path.read_text())[ENV_ID]
        assert conf["policy"] == "sb3_egonav.policies.EgoNavLstmPolicy"
        assert conf["learning_rate"] == "lin_2.5e-4" and conf["clip_range"] == "lin_0.2"
        assert conf["gamma"] == 0.99 and conf["gae_lambda"] == 0.95 and conf["max_grad_norm"] == 0.5
        assert "localization" in conf["env_kwargs"]
        if "aux" in path.stem:
            assert conf["env_kwargs"]["privileged"] in ("goal", "ego") and "aux_coef" in conf["policy_kwargs"]


@pytest.mark.parametrize("name, env_kwargs", [
    ("ppo_lstm_gt", ["localization:'gt'"]),
    pytest.param("ppo_lstm_aux_goal", ["localization:'none'", "privileged:'goal'"],
                 marks=pytest.mark.slow),
])
def test_zoo_train_and_enjoy(tmp_path, name: str, env_kwargs: list[str]) -> None:
    tiny = ["split:'tiny'", "width:16", "height:16", *env_kwargs]
    common = ["--algo", "ppo_lstm", "--env", ENV_ID, "--gym-packages", "sb3_egonav", "-f", str(tmp_path),
              "--env-kwargs", *tiny]
    res = _run(["rl_zoo3.train", *common, "--conf-file", str(ROOT / "zoo_configs" / f"{name}.yml"),
                "-n", "256", "--eval-freq", "-1", "--num-threads", "1", "--seed", "0",
                "--hyperparams", "n_steps:64", "batch_size:64", "n_epochs:1",
                "policy_kwargs:dict(lstm_hidden_size=32)" if "aux" not in name
                else "policy_kwargs:dict(lstm_hidden_size=32,aux_coef=0.5)"], tmp_path)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    saved = list(tmp_path.rglob("sb3_egonav-PointNav-v0.zip"))
    assert saved, res.stdout[-2000:]
    res = _run(["rl_zoo3.enjoy", *common, "-n", "20", "--no-render", "--num-threads", "1"], tmp_path)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    # sampled actions, as sb3-egonav evaluates (README): episodes end and enjoy reports them
    res = _run(["rl_zoo3.enjoy", *common, "-n", "300", "--no-render", "--num-threads", "1", "--stochastic"],
               tmp_path)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "Success rate:" in res.stdout and "Episodes" in res.stdout, res.stdout[-2000:]
