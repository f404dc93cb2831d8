"""The reproduction pipeline: sizes, argument errors, and an end-to-end smoke run (slow)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from sb3_egonav.pipelines.reproduce import _POLICIES, _ROWS, SIZES, _odometer_spec, reproduce


def test_sizes_and_rows_are_consistent():
    assert {"smoke", "quick", "full"} <= set(SIZES)
    import inspect

    from sb3_contrib import RecurrentPPO

    ppo_args = set(inspect.signature(RecurrentPPO.__init__).parameters)
    for size in SIZES.values():
        assert size.critic_warmup_steps == 0 or size.critic_warmup_steps < size.ppo_timesteps
        assert {k for k, _ in size.ppo_overrides} <= ppo_args
    policies = {p[0] for p in _POLICIES}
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

    def collect_splits(self, data, **kw) -> None:
        self.collections.append(kw)

    def train_odometer(self, data, ckpt, **kw) -> None:
        ckpt.write_text("odometer")

    def policy(self, out, spec, *args):
        return out / "policies" / spec[0] / "final_model.zip"

    def evaluate(self, agent, **kw):
        self.evaluations.append(kw)
        metric = {"mean": 0.5, "low": 0.4, "high": 0.6, "n": 1}
        return SimpleNamespace(aggregate={m: metric for m in ("softspl", "spl", "success", "distance_to_goal")})


@pytest.fixture
def stages(monkeypatch):
    from sb3_egonav.pipelines import reproduce as module
    from sb3_egonav.pipelines import train_odometer

    fake = _Stages()
    monkeypatch.setattr(module, "collect_splits", fake.collect_splits)
    monkeypatch.setattr(train_odometer, "train_odometer", fake.train_odometer)
    monkeypatch.setattr(module, "_policy", fake.policy)
    monkeypatch.setattr(module, "evaluate", fake.evaluate)
    monkeypatch.setattr(module, "_figures", lambda *args: None)
    return fake


def test_the_ray_backend_reaches_the_rows_and_the_collection(tmp_path, stages):
    tables = reproduce(tmp_path, size="smoke", n_workers=3, tables=["noiseless"], progress=False,
                       backend="ray", ray_address="10.0.0.1:6379")
    assert "GT-localization" in tables["noiseless"]
    assert len(stages.collections) == 2 and len(stages.evaluations) == len(_ROWS["noiseless"])
    for kw in stages.collections:
        assert (kw["backend"], kw["ray_address"], kw["n_workers"]) == ("ray", "10.0.0.1:6379", 3)
    for kw in stages.evaluations:
        assert (kw["backend"], kw["ray_address"], kw["n_workers"]) == ("ray", "10.0.0.1:6379", 3)
    # a second run, local this time, resumes from the folder: nothing is collected or evaluated
    assert reproduce(tmp_path, size="smoke", tables=["noiseless"], progress=False) == tables
    assert len(stages.collections) == 2 and len(stages.evaluations) == len(_ROWS["noiseless"])


def test_the_local_backend_collects_in_two_processes(tmp_path, stages):
    reproduce(tmp_path, size="smoke", n_workers=1, tables=["noiseless"], progress=False)
    assert [kw.get("backend", "local") for kw in stages.collections] == ["local", "local"]
    assert [kw["n_workers"] for kw in stages.collections] == [2, 2]
    assert {(kw["backend"], kw["ray_address"], kw["n_workers"]) for kw in stages.evaluations} == {("local", None, 1)}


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
    # a second call reuses every artifact and gives the same tables
    again = reproduce(out, size="smoke", n_workers=1, progress=False)
    assert again == tables
