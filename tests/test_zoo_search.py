"""rl-baselines3-zoo's Optuna search on a PointNav env with a shared storage: two processes, one
after the other (as two machines would, at once), join one study, which then holds the trials of
both (docs/scaling.md, "Hyper-parameter search across machines")."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3", reason="rl-baselines3-zoo is an optional extra: pip install -e '.[zoo]'")
optuna = pytest.importorskip("optuna")
pytest.importorskip("pandas", reason="the zoo writes the search's report with pandas")

ROOT = Path(__file__).resolve().parent.parent

# seeds whose first random sample is a cheap trial (n_steps 32, batch 32, 1 epoch)
SEEDS = (2, 40)


def _search(workdir: Path, storage: str, seed: int) -> str:
    """One ``rl_zoo3.train -optimize`` process: one trial of 256 steps in the tiny split."""
    cmd = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo_lstm", "--env", "sb3_egonav/PointNav-v0",
        "--gym-packages", "sb3_egonav", "--conf-file", str(ROOT / "zoo_configs" / "ppo_lstm_gt.yml"),
        "-f", "logs", "-n", "256", "-optimize", "--n-trials", "1", "--n-jobs", "1",
        "--sampler", "random", "--pruner", "none", "--seed", str(seed), "--eval-episodes", "1",
        "--storage", storage, "--study-name", "egonav-search", "--device", "cpu", "--num-threads", "1",
        "--env-kwargs", "localization:'gt'", "split:'tiny'", "width:16", "height:16", "max_episode_steps:50",
    ]
    path = os.environ.get("PYTHONPATH")
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg",
               PYTHONPATH=str(ROOT) if not path else str(ROOT) + os.pathsep + path)
    proc = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"rl_zoo3.train failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


@pytest.mark.parametrize("kind", ["journal", "sqlite"])
def test_two_processes_join_one_study(tmp_path: Path, kind: str) -> None:
    if kind == "journal":  # the zoo opens a path ending in .log as an Optuna journal file
        storage = str(tmp_path / "shared" / "study.log")
    else:
        storage = f"sqlite:///{tmp_path / 'study.db'}"
    outputs = []
    for i, seed in enumerate(SEEDS):
        workdir = tmp_path / f"machine{i}"
        workdir.mkdir()
        outputs.append(_search(workdir, storage, seed))
    assert "Number of finished trials:  1" in outputs[0]
    assert "Number of finished trials:  2" in outputs[1]  # the second process saw the first's trial
    if kind == "journal":
        storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    study = optuna.load_study(study_name="egonav-search", storage=storage)
    trials = study.get_trials(states=[optuna.trial.TrialState.COMPLETE])
    assert len(trials) == 2 and trials[0].params != trials[1].params
    assert all(t.value is not None for t in trials)
