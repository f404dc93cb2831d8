"""Tests of sb3_egonav.evaluation.evaluate on the tiny split with small images."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_egonav.agents import RandomAgent, ShortestPathExpert
from sb3_egonav.evaluation import EvaluationResult, evaluate, read_records
from sb3_egonav.evaluation.evaluate import episode_seed, make_runner

SMALL = {"width": 32, "height": 32}


def _eval(agent, env_kwargs: dict | None = None, **kwargs) -> EvaluationResult:
    kwargs.setdefault("n_episodes", 3)
    env_kwargs = {**SMALL, **(env_kwargs or {})}
    return evaluate(agent, split="tiny", progress=False, env_kwargs=env_kwargs, **kwargs)


@pytest.fixture(scope="module")
def expert_result() -> EvaluationResult:
    return _eval("expert")


def test_expert_succeeds(expert_result: EvaluationResult) -> None:
    res = expert_result
    assert [r.episode_index for r in res.records] == [0, 1, 2]
    assert res.aggregate["success"]["mean"] == 1.0
    assert res.aggregate["spl"]["mean"] > 0.8
    assert res.aggregate["softspl"]["n"] == 3
    for rec in res.records:
        assert rec.agent == "expert" and rec.split == "tiny" and rec.preset == "habitat2019"
        assert rec.seed == episode_seed(0, rec.episode_index)
        assert rec.metrics["steps"] == len(rec.actions) == len(rec.trajectory) - 1
        assert rec.actions[-1] == 0  # STOP
        assert rec.trajectory[0] == rec.start_pose
        # GT localization: the estimate is the true pose
        np.testing.assert_allclose(rec.estimated_trajectory, rec.trajectory, atol=1e-9)
        assert rec.shortest_path is not None and len(rec.shortest_path) >= 2
        np.testing.assert_allclose(rec.shortest_path[-1], rec.goal, atol=0.1)
        # path length is that of the recorded trajectory
        xy = np.asarray(rec.trajectory)[:, :2]
        length = np.hypot(*np.diff(xy, axis=0).T).sum()
        assert rec.metrics["path_length"] == pytest.approx(length, rel=1e-9)
    table = res.table()
    assert table.splitlines()[2].startswith("| expert")


def test_random_agent_is_worse_and_reproducible(expert_result: EvaluationResult) -> None:
    short = {"max_episode_steps": 60}
    a = _eval("random", n_episodes=2, env_kwargs=short)
    b = _eval(RandomAgent, n_episodes=2, agent_name="random", env_kwargs=short)
    assert a.records == b.records  # same episodes, same seeds: same random actions
    assert a.aggregate["success"]["mean"] == 0.0  # never calls STOP
    assert all(r.metrics["steps"] == 60 for r in a.records)  # runs to the step limit
    assert len({tuple(r.actions) for r in a.records}) == 2  # but not the same actions each time
    # same episodes as the expert
    assert [r.episode_id for r in a.records] == [r.episode_id for r in expert_result.records[:2]]


def test_workers_give_same_records(tmp_path, expert_result: EvaluationResult) -> None:
    path = tmp_path / "expert.jsonl"
    res = _eval(ShortestPathExpert, n_workers=2, records_path=path, agent_name="expert")
    assert res.records == expert_result.records
    assert res.aggregate == expert_result.aggregate
    assert read_records(path) == res.records


def test_factory_and_predict_object() -> None:
    calls = []

    class Forward:
        """Predict-style agent: forward five times, then STOP."""

        def predict(self, obs, state, episode_start, deterministic):
            state = 0 if episode_start[0] else state + 1
            calls.append((int(obs["prev_action"]), bool(episode_start[0])))
            return np.array(1 if state < 5 else 0), state

    res = _eval(lambda env: Forward(), n_episodes=2, agent_name="forward")
    assert all(r.metrics["steps"] == 6 and r.actions == [1] * 5 + [0] for r in res.records)
    assert calls[0] == (4, True) and calls[6] == (4, True)  # episode starts are flagged
    assert not any(start for _, start in calls[1:6])


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown agent 'nobody'"):
        _eval("nobody", n_episodes=1)
    with pytest.raises(TypeError, match="neither predict"):
        _eval(lambda env: object(), n_episodes=1)
    with pytest.raises(ValueError, match="n_workers"):
        _eval("expert", n_workers=0)
    with pytest.raises(ValueError, match="only .* episodes"):
        _eval("expert", n_episodes=10_000)


def test_sb3_model_path(tmp_path) -> None:
    torch = pytest.importorskip("torch")
    from sb3_contrib import RecurrentPPO

    import sb3_egonav

    torch.set_num_threads(1)
    env = sb3_egonav.make_env(split="tiny", **SMALL)
    model = RecurrentPPO(
        "MultiInputLstmPolicy",
        env,
        n_steps=8,
        batch_size=8,
        policy_kwargs={"lstm_hidden_size": 8, "net_arch": [8]},
        device="cpu",
    )
    path = tmp_path / "policy.zip"
    model.save(path)
    env.close()
    short = {"max_episode_steps": 50}
    res = _eval(str(path), n_episodes=2, device="cpu", env_kwargs=short)
    assert res.agent_name == "policy"
    assert len(res.records) == 2
    assert all(1 <= r.metrics["steps"] <= 50 for r in res.records)
    # the in-memory model and its file act the same
    res_model = _eval(model, n_episodes=2, agent_name="policy", env_kwargs=short)
    assert [r.actions for r in res_model.records] == [r.actions for r in res.records]
    runner = make_runner(path, sb3_egonav.make_env(split="tiny", **SMALL), device="cpu")
    assert type(runner.model).__name__ == "RecurrentPPO"
    # sampled actions (the default) are seeded per episode: the same with 2 workers; argmax
    # actions are another, equally reproducible, run
    res_workers = _eval(str(path), n_episodes=2, device="cpu", env_kwargs=short, n_workers=2)
    assert [r.actions for r in res_workers.records] == [r.actions for r in res.records]
    greedy = [_eval(str(path), n_episodes=2, device="cpu", env_kwargs=short, deterministic=True)
              for _ in range(2)]
    assert [r.actions for r in greedy[0].records] == [r.actions for r in greedy[1].records]
    assert [r.actions for r in greedy[0].records] != [r.actions for r in res.records]


def test_recurrent_runner_acts_as_predict() -> None:
    """The lean runner of recurrent policies gives ``model.predict``'s actions, sampled and argmax,
    with episode starts handled (two episodes in a row)."""
    torch = pytest.importorskip("torch")
    import sb3_egonav
    from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO
    from sb3_egonav.rollout.agents import _PredictRunner, _RecurrentRunner

    torch.set_num_threads(1)
    env = sb3_egonav.make_env(split="tiny", **SMALL)
    model = FastRecurrentPPO(EgoNavLstmPolicy, env, n_steps=8, batch_size=8, seed=0, device="cpu",
                             policy_kwargs={"lstm_hidden_size": 16})
    assert _RecurrentRunner.applies_to(model)
    for deterministic in (False, True):
        runs = []
        for cls in (_PredictRunner, _RecurrentRunner):
            runner, actions = cls(model, deterministic), []
            for episode in range(2):
                obs, _ = env.reset(seed=episode)
                runner.reset(seed=10 + episode)
                for _ in range(25):
                    actions.append(runner.act(obs))
                    obs, *_ = env.step(actions[-1] if actions[-1] != 0 else 1)
            runs.append(actions)
        assert runs[0] == runs[1]
        assert len(set(runs[0])) > 1
    env.close()
    assert not _RecurrentRunner.applies_to(object())


def test_package_import_is_light() -> None:
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    code = (
        "import sys, sb3_egonav.evaluation as e; "
        "assert callable(e.evaluate); "
        "heavy = [m for m in ('torch', 'matplotlib', 'pybullet') if m in sys.modules]; "
        "print(heavy)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------- resuming
def _interrupting_expert(at: int):
    """A factory of shortest-path experts that press Ctrl-C (raise KeyboardInterrupt) when
    episode number ``at`` (0-based, counted over the factory's agents) starts."""
    started = [0]

    class Agent:
        def __init__(self, env) -> None:
            self.expert = ShortestPathExpert(env)

        def reset(self, seed=None) -> None:
            if started[0] == at:
                raise KeyboardInterrupt
            started[0] += 1
            _reset = getattr(self.expert, "reset", None)
            if callable(_reset):
                _reset()

        def act(self):
            return self.expert.act()

    return Agent


def test_interrupted_evaluation_keeps_its_episodes_and_resumes(tmp_path, expert_result) -> None:
    from sb3_egonav.evaluation import EvaluationInterrupted

    path = tmp_path / "expert.jsonl"
    with pytest.raises(EvaluationInterrupted) as info:
        _eval(_interrupting_expert(at=2), agent_name="expert", records_path=path)
    assert isinstance(info.value, KeyboardInterrupt)
    assert (info.value.kept, info.value.total) == (2, 3)
    assert f"2 of 3 episodes kept in {path}" in info.value.summary
    kept = read_records(path)
    assert [r.episode_index for r in kept] == [0, 1]  # written as each episode ended
    resumed = _eval("expert", records_path=path)
    assert resumed.extra["resumed"] == 2
    assert resumed.records == expert_result.records
    assert resumed.table() == expert_result.table()
    assert read_records(path) == resumed.records
    # all there: nothing is played again
    again = _eval(_interrupting_expert(at=0), agent_name="expert", records_path=path)
    assert again.extra["resumed"] == 3 and again.table() == expert_result.table()


def test_ctrl_c_while_a_record_is_written_waits_until_it_is_kept(tmp_path, expert_result, monkeypatch) -> None:
    """A SIGINT that lands while a finished episode is being kept is delivered once the record is
    both in the file and counted: the interrupted run then names as many episodes as the file
    holds (a Ctrl-C between the two once counted an episode the file did not have)."""
    import importlib
    import os
    import signal

    module = importlib.import_module("sb3_egonav.evaluation.evaluate")  # the package's evaluate is the function

    real = module.write_records

    def interrupted_write(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C just before the line reaches the file
        return real(*args, **kwargs)

    monkeypatch.setattr(module, "write_records", interrupted_write)
    path = tmp_path / "r.jsonl"
    store = module._RecordsFile(path, {"agent_name": "expert"}, 0, {}, resume=False)
    record = expert_result.records[0]
    with pytest.raises(KeyboardInterrupt):
        store.keep(module.EpisodeRecord.from_dict(record.to_dict()))
    assert list(store.kept) == [record.episode_index]
    assert [r.episode_index for r in read_records(path)] == [record.episode_index]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is put back


def test_resuming_drops_a_cut_line_and_refuses_another_evaluation(tmp_path, expert_result) -> None:
    from sb3_egonav.evaluation import write_records

    path = tmp_path / "expert.jsonl"
    write_records(path, expert_result.records[:1])
    with open(path, "a") as f:
        f.write('{"episode_index": 1, "episo')  # killed in the middle of a write
    resumed = _eval("expert", records_path=path)
    assert resumed.extra["resumed"] == 1 and resumed.records == expert_result.records
    with pytest.raises(ValueError, match="another evaluation .*localization"):
        _eval("expert", records_path=path, localization="dead_reckoning")
    with pytest.raises(ValueError, match="another evaluation .*evaluation seed"):
        _eval("expert", records_path=path, seed=1)
    with pytest.raises(ValueError, match="another evaluation .*settings"):
        _eval("expert", records_path=path, env_kwargs={"width": 40, "height": 40})
    fresh = _eval("expert", records_path=path, n_episodes=1, resume=False)
    assert fresh.extra["resumed"] == 0 and len(read_records(path)) == 1
    # a longer run before: the first episodes are taken from it, and the file keeps all
    write_records(path, expert_result.records)
    short = _eval("expert", records_path=path, n_episodes=2)
    assert short.records == expert_result.records[:2] and len(read_records(path)) == 3


def test_agent_names_are_those_of_the_command_line() -> None:
    from sb3_egonav.evaluation import resolve_agent
    from sb3_egonav.pretrained import available

    with pytest.raises(ValueError, match="'pretrained:noisy' is a bundled odometer, not a policy"):
        resolve_agent("pretrained:noisy")
    with pytest.raises(ValueError, match="neither expert, random, classic, pretrained:<policy>"):
        resolve_agent("missing.zip")
    short = {"max_episode_steps": 20}
    classic = _eval("classic", n_episodes=1, env_kwargs=short)
    assert classic.agent_name == "classic" and classic.records[0].metrics["steps"] <= 20
    if "gt_policy" not in available():
        pytest.skip("gt_policy is not bundled")
    res = _eval("pretrained:gt_policy", n_episodes=1, env_kwargs={"width": 64, "height": 64, **short})
    assert res.agent_name == "gt_policy" and 1 <= res.records[0].metrics["steps"] <= 20


def test_models_are_loaded_to_act_only() -> None:
    """Evaluation loads a model without building its optimizer (which imports torch._dynamo, the
    largest part of a worker's start): same weights; training it is a clear error."""
    import subprocess
    import sys

    torch = pytest.importorskip("torch")
    from sb3_egonav.evaluation import load_sb3_model
    from sb3_egonav.pretrained import available, pretrained_path

    if "gt_policy" not in available():
        pytest.skip("gt_policy is not bundled")
    path = pretrained_path("gt_policy")
    code = (
        "import sys; from sb3_egonav.evaluation import load_sb3_model; "
        f"load_sb3_model({str(path)!r}, device='cpu', acting_only=True); "
        "print('torch._dynamo' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"
    full = load_sb3_model(path, device="cpu")
    lean = load_sb3_model(path, device="cpu", acting_only=True)
    assert type(lean) is type(full)
    for (name, a), (_, b) in zip(full.policy.state_dict().items(), lean.policy.state_dict().items()):
        assert torch.equal(a, b), name
    with pytest.raises(RuntimeError, match="loaded to act only"):
        lean.policy.optimizer.zero_grad()


def _stop_distances(result: EvaluationResult) -> list[float]:
    """Straight-line distance to the goal where each episode that the agent stopped ended."""
    return [float(np.hypot(*np.subtract(r.trajectory[-1][:2], r.goal[:2])))
            for r in result.records if r.actions[-1] == 0]


def test_the_stopping_rule_lets_a_policy_stop_only_within_its_radius(tmp_path) -> None:
    pytest.importorskip("torch")
    kw = {"split": "val", "n_episodes": 12, "progress": False}
    free = evaluate("pretrained:gt_policy", **kw)
    records = tmp_path / "rule.jsonl"
    ruled = evaluate("pretrained:gt_policy", stop_within=0.1, records_path=records, **kw)
    assert max(_stop_distances(free)) > 0.1  # on its own, the policy stops farther out
    assert len(_stop_distances(ruled)) >= 6 and max(_stop_distances(ruled)) <= 0.1 + 1e-6
    assert read_records(records)[0].extra["evaluation"]["stop_within"] == 0.1
    with pytest.raises(ValueError, match="another evaluation"):  # not resumed without the rule
        evaluate("pretrained:gt_policy", records_path=records, **kw)


def test_the_stopping_rule_is_refused_where_it_cannot_apply() -> None:
    with pytest.raises(ValueError, match="stop_within must be in"):
        _eval("expert", stop_within=0.0)
    with pytest.raises(ValueError, match="not to the expert agent"):
        _eval("expert", stop_within=0.2)
    with pytest.raises(ValueError, match="not to an agent of type ShortestPathExpert"):
        _eval(ShortestPathExpert, stop_within=0.2, n_episodes=1)
    with pytest.raises(ValueError, match="localization='none'"):
        _eval("pretrained:gt_policy", localization="none", stop_within=0.2)
