"""The reproduction's time estimate: the work counted per stage (against the sizes' arithmetic
done by hand), its pricing, the rates measured on this machine, and the command line."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from sb3_egonav.pipelines import reproduce_estimate as est
from sb3_egonav.pipelines.reproduce import _ROWS, SIZES

# 2 houses per split; 10 train and 2 val pairs per house; cloning 5 episodes for 4 epochs, then
# 2 DAgger rounds of 3 episodes, 2 epochs each over the aggregated data
SIZE = replace(SIZES["smoke"], pairs_per_scene=10, val_pairs_per_scene=2, vo_scenes=2, vo_epochs=3, bc_episodes=5,
               bc_epochs=4, dagger_iters=2, dagger_episodes=3, dagger_epochs=2, ppo_timesteps=1000, eval_episodes=7)


def test_the_work_of_every_stage():
    work = {w.stage: w.units for w in est.stage_work(SIZE)}
    # 2 houses x 10 train pairs, (2 val-seen + 2 val-unseen houses) x 2 val pairs; 3 epochs of all
    assert work["odometer noisy"] == {"collect_pairs": 28, "vo_pair_epochs": 84}
    # expert episodes: 4 epochs of 5, then 2 epochs in each of the 2 rounds; DAgger episodes:
    # 2 epochs of 3 in round 1 and of 6 in round 2
    clone = {"clone_expert_episode_epochs": 4 * 5 + 2 * 5 + 2 * 5, "clone_dagger_episode_epochs": 2 * 3 + 2 * 6}
    assert work["policy gt"] == {"expert_episodes": 5, "dagger_episodes": 6, **clone, "ppo_steps": 1000}
    # warm-started from another policy (the smoke size's warm starts): PPO only, no cloning
    assert work["policy ego_noisy"] == {"ppo_steps_odometer": 1000} and work["policy gt_noisy"] == {"ppo_steps": 1000}
    assert work["policy none"]["clone_dagger_episode_epochs"] == clone["clone_dagger_episode_epochs"]
    full = {w.stage: w.units for w in est.stage_work(replace(SIZE, warm_starts=()))}
    assert full["policy ego_noisy"] == {"expert_episodes": 5, "dagger_episodes": 6, **clone, "ppo_steps_odometer": 1000}
    # each stage in the preset it runs in, policies with their DAgger cap
    presets = {w.stage: (w.preset, w.dagger_max_steps) for w in est.stage_work(SIZE)}
    assert presets["odometer noiseless"][0] == presets["policy gt"][0] == "habitat2019"
    assert presets["policy gt_noisy"] == ("noisy", SIZE.dagger_max_steps)
    assert presets["eval noisy: GT-localization, old policy"] == ("noisy", None)
    assert presets["eval noiseless: GT-localization"][0] == "habitat2019"
    assert work["eval noisy: estimated, classic (re-trained odometer)"] == {"eval_episodes:classic": 7}
    assert work["eval noiseless: GT-localization"] == {"eval_episodes:policy": 7}
    assert work["eval noisy: estimated, re-trained odometer + policy"] == {"eval_episodes:odometer": 7}
    rows = [w for w in work if w.startswith("eval")]
    assert len(rows) == sum(len(r) for r in _ROWS.values())
    assert sum("eval_episodes:gicp" in work[r] for r in rows) == 2
    # one table: its policies only; the row count follows eval_episodes
    noisy = {w.stage: w.units for w in est.stage_work(SIZE, ["noisy"], eval_episodes=3)}
    assert "policy aux_goal" not in noisy and "policy gt_noisy" in noisy
    assert noisy["eval noisy: GT-localization, old policy"] == {"eval_episodes:policy": 3}
    with pytest.raises(ValueError, match="unknown size 'huge'"):
        est.stage_work("huge")
    with pytest.raises(ValueError, match="unknown table"):
        est.stage_work(SIZE, ["challenge"])


def test_the_work_is_priced_by_the_rates():
    """Each unit at its preset's rate; episodes by the step, at the expert's length or between it
    and the DAgger cap (or the env's step limit)."""
    rates = est.Rates({"collect_pairs@a": 0.5, "vo_pair_epochs@a": 0.01, "ppo_steps@b": 0.002,
                       "eval_step:policy@b": 0.004, "expert_step@b": 0.001, "dagger_step@b": 0.003,
                       "clone_step_epoch@b": 0.0002, "collect_pairs@b": 9.0, "eval_episode:policy@b": 0.05,
                       "expert_episode@b": 0.02, "dagger_episode@b": 0.03, "eval_step:classic@b": 0.004},
                      expert_steps={"a": 40.0, "b": 50.0}, max_steps={"a": 400, "b": 500})
    work = [est.StageWork("odometer x", {"collect_pairs": 28, "vo_pair_epochs": 84}, "a"),
            est.StageWork("policy x", {"ppo_steps": 1000, "expert_episodes": 0}, "b"),
            est.StageWork("eval t: row", {"eval_episodes:policy": 7}, "b"),
            est.StageWork("policy y", {"expert_episodes": 10, "dagger_episodes": 4, "clone_expert_episode_epochs": 30,
                                       "clone_dagger_episode_epochs": 8}, "b", dagger_max_steps=200)]
    rows = est.estimate(work, rates)
    assert rows[0] == ("odometer x", pytest.approx(14.84), pytest.approx(14.84))  # preset a's rates, not b's
    assert rows[1] == ("policy x", pytest.approx(2.0), pytest.approx(2.0))  # no price needed for no work
    # a played episode costs its steps and its own reset besides; the cloning's epochs replay none
    assert rows[2] == ("eval t: row", pytest.approx(7 * (50 * 0.004 + 0.05)), pytest.approx(7 * (500 * 0.004 + 0.05)))
    fixed = 10 * (50 * 0.001 + 0.02) + 30 * 50 * 0.0002
    assert rows[3] == ("policy y", pytest.approx(fixed + 4 * (50 * 0.003 + 0.03) + 8 * 50 * 0.0002),
                       pytest.approx(fixed + 4 * (200 * 0.003 + 0.03) + 8 * 200 * 0.0002))
    table = est.format_estimate(work, rates, "smoke")
    assert "| eval t |" in table and "**total**" in table
    assert f"{(14.84 + 2 + rows[2][1] + rows[3][1]) / 3600:.2f}-{(14.84 + 2 + rows[2][2] + rows[3][2]) / 3600:.2f}" in table
    assert "| PPO | b | 1,000 steps | 2.00 ms/step |" in table
    assert "| egomotion collection | a | 28 pairs | 500.00 ms/pair |" in table
    assert "| DAgger episodes | b | 4 episodes | 3.00 ms/step + 30.00 ms/episode |" in table and "50 in b" in table
    assert "| evaluation (policy) | b | 7 episodes | 4.00 ms/step + 50.00 ms/episode |" in table
    with pytest.raises(KeyError, match="no rates were measured in preset 'c'"):
        est.estimate([est.StageWork("odometer z", {"collect_pairs": 1}, "c")], rates)
    with pytest.raises(KeyError, match="eval_step:odometer@b"):
        est.estimate([est.StageWork("eval t: c", {"eval_episodes:odometer": 1}, "b")], rates)
    with pytest.raises(KeyError, match="eval_episode:classic@b"):  # rates measured before the episodes' own cost
        est.estimate([est.StageWork("eval t: c", {"eval_episodes:classic": 1}, "b")], rates)
    assert est.Rates.from_json(rates.to_json()) == rates
    # the evaluation rows' shortest episodes are the expert's in the evaluation houses, the
    # cloning's stay those in the training houses
    both = replace(rates, eval_expert_steps={"a": 30.0, "b": 35.0})
    rows = est.estimate(work, both)
    assert rows[2] == ("eval t: row", pytest.approx(7 * (35 * 0.004 + 0.05)), pytest.approx(7 * (500 * 0.004 + 0.05)))
    assert rows[3][1] == pytest.approx(fixed + 4 * (50 * 0.003 + 0.03) + 8 * 50 * 0.0002)
    assert "in the evaluation's (30 in a, 35 in b)" in est.format_estimate(work, both, "smoke")
    assert est.Rates.from_json(both.to_json()) == both
    with pytest.raises(ValueError, match="eval_expert_steps must map"):
        replace(rates, eval_expert_steps={"a": 30.0})
    with pytest.raises(ValueError, match="measure them again"):  # one length for every preset: the old format
        est.Rates.from_json('{"seconds_per": {}, "expert_steps": 80.0, "max_steps": 500}')


def test_rates_measured_on_this_machine_price_every_stage(tmp_path):
    """Every kind of work the stages do is timed (a tiny probe), at a positive, finite rate."""
    size = replace(SIZES["smoke"], resolution=40, n_envs=1, dagger_max_steps=20)
    work = est.stage_work(size, ["noisy"])  # its old-policy rows need the noiseless stages too
    presets = list(dict.fromkeys(w.preset for w in work))
    assert presets == ["habitat2019", "noisy"]
    rates = est.measure_rates(size, presets, n_workers=1, device="cpu", work_dir=tmp_path, scale=0.01)
    needed = {f"{est._rate_name(u)}@{w.preset}" for w in work for u in w.units}
    assert needed <= set(rates.seconds_per), sorted(needed - set(rates.seconds_per))
    # an episode's own cost may be too small to tell from the machine's noise in so tiny a probe (then 0)
    episode = {k for k in rates.seconds_per if k.split("@")[0] in ("expert_episode", "dagger_episode")
               or k.startswith("eval_episode:")}
    assert all(0 < v < 60 and math.isfinite(v) for k, v in rates.seconds_per.items() if k not in episode), rates.seconds_per
    assert all(0 <= rates.seconds_per[k] < 60 for k in episode), {k: rates.seconds_per[k] for k in episode}
    assert 5 < rates.expert_steps["noisy"] < rates.max_steps["noisy"] == 500
    rows = est.estimate(work, rates)
    assert all(0 < low <= high for _, low, high in rows)
    with pytest.raises(ValueError, match="scale"):
        est.measure_rates(size, scale=0)
    with pytest.raises(ValueError, match="unknown preset 'nosy'"):
        est.measure_rates(size, "nosy")


def _fake_env(geodesic):
    """An env whose episode list has these geodesic distances (what the length probe reads)."""
    from types import SimpleNamespace

    episodes = [SimpleNamespace(geodesic_distance=g) for g in geodesic]
    return SimpleNamespace(unwrapped=SimpleNamespace(episodes=episodes), close=lambda: None)


def test_the_rows_expert_length_is_scaled_to_their_episodes(tmp_path, monkeypatch):
    """The rows' shortest episodes are the expert's over the rows' own episodes: an episode file
    lists one house after another, so the probe's first few (one small house here, 2 m each)
    are scaled by the rows' mean geodesic distance (the first 400: 100 of 2 m, 300 of 6 m).
    The evaluation kinds are timed in the eval split."""
    from types import SimpleNamespace

    calls = []

    def fake_evaluate(agent, preset, split, localization="gt", odometer=None, n_episodes=1, **kw):
        calls.append((agent, split, localization, odometer))
        length = min(20, kw["env_kwargs"].get("max_episode_steps", 500))  # 10 steps a metre over 2 m
        return SimpleNamespace(records=[SimpleNamespace(actions=[1] * length) for _ in range(n_episodes)])

    monkeypatch.setattr(est, "evaluate", fake_evaluate)
    monkeypatch.setattr(est, "make_env", lambda preset, split, **kw: _fake_env([2.0] * 100 + [6.0] * 900))
    size = replace(SIZES["quick"], train_split="train", eval_split="val", eval_episodes=400)
    probe = est._Probe(size, tmp_path, "noisy", 2, "cpu", odometer=tmp_path / "vo.pt", policy=tmp_path / "p.zip")
    est._probe_evaluation(probe, 2)
    assert {split for _, split, _, _ in calls} == {"val"}
    assert probe.seconds["_eval_expert_steps"] == pytest.approx(10 * (100 * 2.0 + 300 * 6.0) / 400)
    kinds = ("policy", "odometer", "gicp", "classic")
    assert set(probe.seconds) == {"_eval_expert_steps", *(f"eval_{x}:{k}" for x in ("step", "episode") for k in kinds)}


def test_the_evaluation_probe_tells_the_steps_from_the_episodes(tmp_path, monkeypatch):
    """Against a clock charging each kind of agent known prices per call, episode and step,
    the probe recovers the step's and the episode's, although its barely trained policy would
    stop after 3 steps if it were let (the episodes then too short to tell the two apart)."""
    from types import SimpleNamespace

    clock = SimpleNamespace(now=0.0)
    step = {"policy": 1e-3, "odometer": 3e-3, "gicp": 9e-3, "classic": 4e-3}
    episode = {"policy": 0.04, "odometer": 0.05, "gicp": 0.06, "classic": 0.07}
    stops = []

    def kind(agent, odometer):
        if agent == "classic":
            return agent
        if odometer is not None:
            return "gicp" if odometer.endswith("+gicp") else "odometer"
        return "policy"

    def fake_evaluate(agent, preset, split, localization="gt", odometer=None, n_episodes=1, stop_within=None, **kw):
        if agent == "expert":  # the mean-length probe, not timed
            return SimpleNamespace(records=[SimpleNamespace(actions=[1] * 70)] * n_episodes)
        k, cap = kind(agent, odometer), kw["env_kwargs"].get("max_episode_steps", 500)
        stops.append((k, stop_within))
        natural = [60 + 7 * i if k == "classic" else (500 if stop_within else 3) for i in range(n_episodes)]
        lengths = [min(cap, n) for n in natural]
        clock.now += 0.8 + n_episodes * episode[k] + sum(lengths) * step[k]
        return SimpleNamespace(records=[SimpleNamespace(actions=[1] * n) for n in lengths])

    monkeypatch.setattr(est, "evaluate", fake_evaluate)
    monkeypatch.setattr(est, "make_env", lambda preset, split, **kw: _fake_env([5.0] * 994))
    monkeypatch.setattr(est, "time", SimpleNamespace(perf_counter=lambda: clock.now))
    probe = est._Probe(SIZES["quick"], tmp_path, "noisy", 1, "cpu", odometer=tmp_path / "vo.pt", policy=tmp_path / "p.zip")
    est._probe_evaluation(probe, 3)
    for k in step:
        assert probe.seconds[f"eval_step:{k}"] == pytest.approx(step[k])
        assert probe.seconds[f"eval_episode:{k}"] == pytest.approx(episode[k])
    # the policies are kept from stopping; the classic agent cannot be
    assert {s for k, s in stops if k == "classic"} == {None}
    assert all(0 < s < 0.01 for k, s in stops if k != "classic")


def test_the_cloning_rollouts_are_timed_in_the_cloning_collection(tmp_path, monkeypatch):
    """The expert's and DAgger's steps are timed in the collection the cloning runs (its worker
    count, the size's DAgger mixing, the train split): against a clock charging known prices per
    collection (the workers' start), per episode and per step, the probe recovers the DAgger
    step and episode, its learner kept from stopping (let stop, it would after 3 steps), and the
    expert's step with its episode's own cost spread over the expert's length."""
    from types import SimpleNamespace

    clock = SimpleNamespace(now=0.0)
    start, step, episode = 3.0, {"expert": 6e-4, "dagger": 2.4e-3}, {"expert": 0.05, "dagger": 0.08}
    calls, expert_lengths = [], []

    def fake_round(env_fn, n, n_workers, policy=None, beta=0.0, seed=0, max_steps=None, **kw):
        kind = "expert" if policy is None else "dagger"
        calls.append((env_fn.args, env_fn.keywords["localization"], n_workers, kind, beta,
                      None if policy is None else policy.stop_within))
        if kind == "expert":
            lengths = [60 + 7 * (i % 5) for i in range(n)]
            expert_lengths.append(lengths)
        else:
            lengths = [3 if policy.stop_within is None else 500] * n
        lengths = [min(x, max_steps or 500) for x in lengths]
        clock.now += start + n * episode[kind] + sum(lengths) * step[kind]
        return [SimpleNamespace(labels=[1] * x) for x in lengths], []

    learner = SimpleNamespace(stop_within=None)
    monkeypatch.setattr(est, "_collect_round", fake_round)
    monkeypatch.setattr(est, "load_sb3_model", lambda path, device: SimpleNamespace(policy=learner))
    monkeypatch.setattr(est, "time", SimpleNamespace(perf_counter=lambda: clock.now))
    size = replace(SIZES["quick"], n_envs=3, dagger_beta=0.7, train_split="train")
    probe = est._Probe(size, tmp_path, "noisy", 2, "cpu", policy=tmp_path / "p.zip")
    est._probe_cloning_rollouts(probe, 3)
    assert {c[:3] for c in calls} == {(("noisy", "train"), "gt", 3)}
    assert {(kind, beta) for _, _, _, kind, beta, _ in calls} == {("expert", 0.0), ("dagger", 0.7)}
    assert all(0 < stop < 0.01 for *_, kind, _, stop in calls if kind == "dagger")
    assert probe.seconds["dagger_step"] == pytest.approx(step["dagger"])
    assert probe.seconds["dagger_episode"] == pytest.approx(episode["dagger"])
    few, many = expert_lengths[-2:]  # after the warm-up
    spread = episode["expert"] * (len(many) - len(few)) / (sum(many) - sum(few))
    assert probe.seconds["expert_step"] == pytest.approx(step["expert"] + spread)
    assert probe.seconds["expert_episode"] == 0
    assert probe.seconds["_expert_steps"] == pytest.approx(sum(many) / len(many))  # the cloning's own episodes


def test_the_command_line_prints_the_estimate_without_running_a_stage(tmp_path, monkeypatch, capsys):
    from sb3_egonav import cli

    seen = {}

    def fake_rates(size, presets, n_workers, device):
        seen.update(size=size, presets=presets, n_workers=n_workers, device=device)
        names = ("collect_pairs", "vo_pair_epochs", "expert_step", "dagger_step", "clone_step_epoch", "ppo_steps",
                 "ppo_steps_odometer", "expert_episode", "dagger_episode",
                 *(f"eval_{x}:{k}" for x in ("step", "episode") for k in est.EVAL_KINDS))
        return est.Rates({f"{k}@{p}": 1e-3 for k in names for p in presets}, dict.fromkeys(presets, 60.0),
                         dict.fromkeys(presets, 500), "a test machine", 1.0)

    monkeypatch.setattr(est, "measure_rates", fake_rates)
    assert cli.main(["reproduce", str(tmp_path / "out"), "--size", "full", "--estimate", "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "reproduce --size full" in out and "a test machine" in out and "| policy gt |" in out
    assert seen == {"size": "full", "presets": ["habitat2019", "noisy"], "n_workers": 2, "device": "cpu"}
    assert not (tmp_path / "out").exists()
