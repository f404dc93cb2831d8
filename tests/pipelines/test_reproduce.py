"""The reproduction pipeline: sizes, argument errors, and an end-to-end smoke run (slow)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from sb3_egonav.odometry.odometer import Odometer
from sb3_egonav.pipelines.reproduce import (
    _POLICIES,
    _ROWS,
    SIZES,
    _odometer_spec,
    _ray_stages,
    _rows,
    reproduce,
)


def test_sizes_and_rows_are_consistent():
    assert {"smoke", "quick", "full"} <= set(SIZES)
    import inspect

    from sb3_contrib import RecurrentPPO

    ppo_args = set(inspect.signature(RecurrentPPO.__init__).parameters)
    for size in SIZES.values():
        assert size.critic_warmup_steps == 0 or size.critic_warmup_steps < size.ppo_timesteps
        assert {k for k, _ in size.ppo_overrides} <= ppo_args
        assert size.vec_env in ("subproc", "dummy", "batched") and (size.ppo_envs or size.n_envs) >= 1
    policies = {p[0] for p in _POLICIES}
    from dataclasses import fields, replace

    names = {f.name for f in fields(SIZES["quick"])}
    for size in SIZES.values():
        assert {name for pair in size.warm_starts for name in pair} <= policies
        for name, overrides in size.policy_overrides:
            assert name in policies and {k for k, _ in overrides} <= names - {"policy_overrides", "warm_starts"}
            assert size.for_policy(name).critic_warmup_steps < size.for_policy(name).ppo_timesteps
    quick = SIZES["quick"]
    assert quick.for_policy("gt").ppo_timesteps == 400_000 and quick.for_policy("gt").eval_episodes == 400
    # the rows beyond the paper (+gicp) only at sizes with beyond_paper, the rest in their order
    for table, rows in _ROWS.items():
        beyond = [row for row in rows if "+gicp" in (row[3] or "")]
        assert len(beyond) == 1 and _rows(table, SIZES["smoke"]) == rows
        assert _rows(table, quick) == [row for row in rows if row not in beyond]
    assert quick.for_policy("aux_goal") == quick
    with pytest.raises(ValueError, match="'ego' starts from 'gt'.*needs ppo_timesteps > 0"):
        replace(quick, policy_overrides=(("ego", (("ppo_timesteps", 0),)),))
    for rows in _ROWS.values():
        for _, agent, loc, odo, _ in rows:
            assert agent == "classic" or agent in policies
            assert loc in ("gt", "none", "dead_reckoning", "ego")
            assert (odo is None) == (loc != "ego")
            assert odo is None or odo.partition("+")[0] in ("noiseless", "noisy")
    # the paper's rows, plus the ones marked as going beyond it
    paper = {t: [r for r in rows if "beyond the paper" not in r[0]] for t, rows in _ROWS.items()}
    assert len(paper["noiseless"]) == 7 and len(paper["noisy"]) == 9
    assert all(r[3].endswith("+gicp") for rows in _ROWS.values() for r in rows if "beyond" in r[0])


def test_odometer_spec_of_a_row(tmp_path):
    odos = {"noisy": tmp_path / "noisy.pt"}
    assert _odometer_spec(odos, None) is None
    assert _odometer_spec(odos, "noisy") == str(tmp_path / "noisy.pt")
    assert _odometer_spec(odos, "noisy+gicp") == str(tmp_path / "noisy.pt") + "+gicp"


def test_warm_started_policies_need_their_parents():
    from sb3_egonav.pipelines.reproduce import _needed_policies

    quick = SIZES["quick"]
    assert quick.parent("ego_noisy") == "ego" and quick.parent("gt") is None
    # the noisy table evaluates ego_noisy, which starts from ego, which starts from gt
    assert _needed_policies(["noisy"], quick) == {"none", "none_noisy", "ego", "ego_noisy", "gt", "gt_noisy"}
    assert _needed_policies(["noisy"], SIZES["full"]) == _needed_policies(["noisy"], quick)
    names = [p[0] for p in _POLICIES]  # the local backend trains them in this order
    for child, parent in quick.warm_starts:
        assert names.index(parent) < names.index(child)


def test_a_warm_started_policy_is_trained_by_ppo_from_its_parent(tmp_path, monkeypatch):
    from sb3_egonav.pipelines import train_policy as module
    from sb3_egonav.pipelines.reproduce import _train_policy

    calls: dict = {}
    monkeypatch.setattr(module, "train_policy", lambda **kw: calls.setdefault(kw["out_dir"].name, kw))
    odometers = {"noiseless": tmp_path / "odometers" / "noiseless.pt"}
    specs = {p[0]: p for p in _POLICIES}
    for name in ("gt", "ego"):
        _train_policy(tmp_path, tmp_path / "policies" / name, specs[name], SIZES["quick"], odometers, False)
    gt, ego = calls["gt"], calls["ego"]
    assert gt["init_from"] is None and gt["warm_start_bc_episodes"] == 1000 and gt["bc_kwargs"]["dagger_iters"] == 3
    assert ego["init_from"] == tmp_path / "policies" / "gt" / "final_model.zip"
    assert ego["warm_start_bc_episodes"] == 0 and ego["odometer"] == str(odometers["noiseless"])
    assert ego["vec_localization"] and not gt["vec_localization"]
    assert (gt["total_timesteps"], ego["total_timesteps"]) == (400_000, 200_000)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown size"):
        reproduce(tmp_path, size="huge")
    with pytest.raises(ValueError, match="unknown table"):
        reproduce(tmp_path, size="smoke", tables=["nope"])
    with pytest.raises(ValueError, match="unknown backend 'mpi'"):
        reproduce(tmp_path, size="smoke", backend="mpi")
    with pytest.raises(ValueError, match="only used with backend='ray'"):
        reproduce(tmp_path, size="smoke", ray_address="auto")


class _Stages:
    """Stand-ins for the reproduction's stages: what each was asked, and fixed metrics."""

    def __init__(self) -> None:
        self.collections: list[dict] = []
        self.evaluations: list[dict] = []
        self.ray: list[dict] = []
        self.exports: list[dict] = []

    def collect_splits(self, data, **kw) -> None:
        self.collections.append(kw)

    def train_odometer(self, data, ckpt, **kw) -> None:
        ckpt.write_text("trained odometer")

    def export_odometer(self, src, dst, **kw) -> None:
        assert src == dst and src.read_text() == "trained odometer"  # in place, once trained
        dst.write_text("odometer")
        self.exports.append(kw)

    def policy(self, out, spec, *args):
        return out / "policies" / spec[0] / "final_model.zip"

    def train_policy(self, out, run_dir, spec, size, *args):
        parent = size.parent(spec[0])  # a warm-started policy only after its parent is done
        assert parent is None or (out / "policies" / parent / "final_model.zip").read_text() == "policy"
        run_dir.mkdir(parents=True)
        (run_dir / "final_model.zip").write_text("policy")
        return run_dir / "final_model.zip"

    def evaluate(self, agent, **kw):
        self.evaluations.append(kw)
        metric = {"mean": 0.5, "low": 0.4, "high": 0.6, "n": kw["n_episodes"]}
        return SimpleNamespace(aggregate={m: metric for m in ("softspl", "spl", "success", "distance_to_goal")})

    def run_stages(self, stages, on_done=None, address=None, torch_threads=None):
        """The Ray runner, in this process: the stages in their (dependency) order."""
        self.ray.append({"stages": list(stages), "address": address, "torch_threads": torch_threads})
        done = {}
        for stage in stages:
            assert set(stage.needs) <= set(done)
            done[stage.name] = stage.fn(*stage.args)
            if on_done is not None:
                on_done(stage.name, done[stage.name], 0.0)
        return done


@pytest.fixture
def stages(monkeypatch):
    from sb3_egonav.pipelines import reproduce as module
    from sb3_egonav.pipelines import train_odometer

    fake = _Stages()
    monkeypatch.setattr(module, "collect_splits", fake.collect_splits)
    monkeypatch.setattr(train_odometer, "train_odometer", fake.train_odometer)
    monkeypatch.setattr(module, "export_odometer", fake.export_odometer)
    monkeypatch.setattr(module, "_policy", fake.policy)
    monkeypatch.setattr(module, "_train_policy", fake.train_policy)
    monkeypatch.setattr(module, "evaluate", fake.evaluate)
    monkeypatch.setattr(module, "run_stages", fake.run_stages)
    monkeypatch.setattr(module, "_figures", lambda *args: None)
    return fake


def test_the_ray_plan_of_an_empty_folder_and_of_a_partly_done_one(tmp_path):
    from sb3_egonav.pipelines.reproduce import _odometer_stage, _ray_stages

    plan = {s.name: s for s in _ray_stages(tmp_path, SIZES["smoke"], ["noiseless", "noisy"], 2, 3)}
    policies = {p[0] for p in _POLICIES}
    assert list(plan)[:2] == ["odometer noiseless", "odometer noisy"]
    assert {n for n in plan if n.startswith("policy ")} == {f"policy {p}" for p in policies}
    assert len([n for n in plan if n.startswith("eval ")]) == len(_ROWS["noiseless"]) + len(_ROWS["noisy"])
    assert plan["odometer noisy"].fn is _odometer_stage and plan["odometer noisy"].needs == ()
    assert plan["policy ego"].needs == ("odometer noiseless", "policy gt")
    assert plan["policy ego_noisy"].needs == ("odometer noisy", "policy ego")
    assert plan["policy gt_noisy"].needs == ("policy gt",) and plan["policy none_noisy"].needs == ("policy none",)
    assert plan["policy gt"].needs == () and plan["policy gt"].num_cpus == SIZES["smoke"].n_envs
    assert plan["eval noiseless: classic (mapping + planning, VO)"].needs == ("odometer noiseless",)
    assert plan["eval noisy: estimated, re-trained odometer + policy"].needs == ("policy ego_noisy", "odometer noisy")
    assert plan["eval noiseless: GT-localization"].needs == ("policy gt",)
    assert {plan[n].num_cpus for n in plan if not n.startswith("policy ")} == {3}
    # the noiseless odometer and the GT policy done: their stages go, and so do the needs of them
    (tmp_path / "odometers").mkdir()
    (tmp_path / "odometers" / "noiseless.pt").write_text("odometer")
    (tmp_path / "policies" / "gt").mkdir(parents=True)
    (tmp_path / "policies" / "gt" / "final_model.zip").write_text("policy")
    plan = {s.name: s for s in _ray_stages(tmp_path, SIZES["smoke"], ["noiseless"], 2, 1)}
    assert "odometer noiseless" not in plan and "policy gt" not in plan and "policy ego_noisy" not in plan
    assert plan["policy ego"].needs == () and plan["eval noiseless: GT-localization"].needs == ()
    assert plan["eval noiseless: classic (mapping + planning, VO)"].needs == ()
    # an odometer still training (its training state next to it) is not done
    (tmp_path / "odometers" / "noiseless.pt.train_state").write_text("state")
    assert "odometer noiseless" in {s.name for s in _ray_stages(tmp_path, SIZES["smoke"], ["noiseless"], 2, 1)}


def test_the_ray_backend_runs_every_stage_as_a_task(tmp_path, stages):
    tables = reproduce(tmp_path, size="smoke", n_workers=3, tables=["noiseless"], progress=False,
                       backend="ray", ray_address="10.0.0.1:6379")
    assert "GT-localization" in tables["noiseless"]
    (run,) = stages.ray
    assert run["address"] == "10.0.0.1:6379" and run["torch_threads"] >= 1
    assert len(stages.collections) == 2 and len(stages.evaluations) == len(_ROWS["noiseless"])
    # in the tasks: the collections and the rows in 3 local processes each
    for kw in stages.collections + stages.evaluations:
        assert kw["n_workers"] == 3 and kw.get("backend", "local") == "local" and not kw["progress"]
    assert (tmp_path / "odometers" / "noisy.pt").read_text() == "odometer"
    assert not list(tmp_path.glob("*/.*partial*"))
    assert "policy ego" in json.loads((tmp_path / "timings.json").read_text())
    # a second run, local this time, resumes from the folder: nothing is collected or evaluated
    assert reproduce(tmp_path, size="smoke", tables=["noiseless"], progress=False) == tables
    assert len(stages.collections) == 2 and len(stages.evaluations) == len(_ROWS["noiseless"])
    # and so does a Ray run: no stage is left to run
    assert reproduce(tmp_path, size="smoke", tables=["noiseless"], progress=False, backend="ray") == tables
    assert stages.ray[-1]["stages"] == []


def test_a_row_made_over_another_episode_count_is_evaluated_again(tmp_path, stages):
    reproduce(tmp_path, size="smoke", tables=["noiseless"], progress=False)
    assert {kw["n_episodes"] for kw in stages.evaluations} == {SIZES["smoke"].eval_episodes}
    first = len(stages.evaluations)
    # more episodes a row: every row again (its records resume), locally and in the Ray plan
    plan = {s.name for s in _ray_stages(tmp_path, SIZES["smoke"], ["noiseless"], 5, 1)}
    assert {n for n in plan if n.startswith("eval ")} == {f"eval noiseless: {r[0]}" for r in _ROWS["noiseless"]}
    reproduce(tmp_path, size="smoke", eval_episodes=5, tables=["noiseless"], progress=False)
    assert [kw["n_episodes"] for kw in stages.evaluations[first:]] == [5] * len(_ROWS["noiseless"])
    # and then not again
    reproduce(tmp_path, size="smoke", eval_episodes=5, tables=["noiseless"], progress=False)
    assert len(stages.evaluations) == first + len(_ROWS["noiseless"])
    assert not {s.name for s in _ray_stages(tmp_path, SIZES["smoke"], ["noiseless"], 5, 1) if s.name.startswith("eval ")}


def test_the_ray_stages_replace_what_an_interrupted_local_run_left(tmp_path, stages):
    # a local run stopped while training the noisy odometer and the GT policy
    (tmp_path / "odometers").mkdir()
    (tmp_path / "odometers" / "noisy.pt").write_text("epoch 1 of 8")
    (tmp_path / "odometers" / "noisy.pt.train_state").write_text("state")
    (tmp_path / "policies" / "gt" / "checkpoints").mkdir(parents=True)
    reproduce(tmp_path, size="smoke", tables=["noiseless"], progress=False, backend="ray")
    assert (tmp_path / "odometers" / "noisy.pt").read_text() == "odometer"
    assert not list((tmp_path / "odometers").glob("*train_state"))
    assert sorted(p.name for p in (tmp_path / "policies" / "gt").iterdir()) == ["final_model.zip"]
    assert not list(tmp_path.glob("*/.*partial*"))


def test_the_local_backend_collects_in_two_processes(tmp_path, stages):
    reproduce(tmp_path, size="smoke", n_workers=1, tables=["noiseless"], progress=False)
    assert [kw.get("backend", "local") for kw in stages.collections] == ["local", "local"]
    assert [kw["n_workers"] for kw in stages.collections] == [2, 2]
    assert {(kw["backend"], kw["ray_address"], kw["n_workers"]) for kw in stages.evaluations} == {("local", None, 1)}
    # each odometer exported with the size's inference defaults once trained
    assert stages.exports == [{"flip_average": True, "refine_iterations": 4}] * 2


def test_the_command_line_s_ray_flag(tmp_path, monkeypatch):
    from sb3_egonav import cli
    from sb3_egonav.pipelines import reproduce as module

    seen: list = []
    monkeypatch.setattr(module, "reproduce", lambda *args, **kw: seen.append((args, kw)))
    assert cli.main(["reproduce", str(tmp_path), "--ray", "auto", "--workers", "4"]) == 0
    assert seen[-1][1] == {"backend": "ray", "ray_address": "auto"} and seen[-1][0][3] == 4
    assert cli.main(["reproduce", str(tmp_path), "--ray"]) == 0
    assert seen[-1][1] == {"backend": "ray", "ray_address": None}
    assert cli.main(["reproduce", str(tmp_path)]) == 0
    assert seen[-1][1] == {"backend": "local", "ray_address": None}


@pytest.mark.slow
def test_smoke_run_writes_both_tables_and_resumes(tmp_path):
    out = tmp_path / "repro"
    tables = reproduce(out, size="smoke", n_workers=1, progress=False)
    assert set(tables) == {"noiseless", "noisy"}
    for name in ("noiseless", "noisy"):
        md = (out / f"table_{name}.md").read_text()
        assert "GT-localization" in md and "SoftSPL" in md
        assert (out / f"table_{name}.csv").exists()
    # the odometers as the policies and rows used them: exported with the size's inference defaults
    for setting in ("noiseless", "noisy"):
        odo = Odometer.load(out / "odometers" / f"{setting}.pt")
        assert odo.flip_average and odo.refine_iterations == 4 and not (out / "odometers" / f"{setting}.pt.train_state").exists()
    # a second call reuses every artifact and gives the same tables
    again = reproduce(out, size="smoke", n_workers=1, progress=False)
    assert again == tables


def test_stage_timings_survive_a_kill_and_a_corrupted_file_is_named(tmp_path) -> None:
    """The timings are written atomically (a run killed while writing leaves the last complete
    file, never an empty one, for its resume); a file corrupted otherwise is a clear error."""
    from sb3_egonav.pipelines.reproduce import _Timings

    path = tmp_path / "timings.json"
    t = _Timings(path)
    t.record("odometer noisy", 12.34)
    assert _Timings(path).seconds == {"odometer noisy": 12.3}
    assert not list(tmp_path.glob(".timings.json.*"))  # no temp file left behind
    path.write_text("")  # what a kill mid-write left before
    with pytest.raises(ValueError, match=r"corrupted stage timings .*timings.json.*delete it"):
        _Timings(path)
