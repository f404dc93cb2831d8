"""evaluate(backend="ray"): the same records and metrics as the local backend (a local Ray instance
on 127.0.0.1, started and shut down here)."""

from __future__ import annotations

import pytest

from sb3_egonav.envs.ray_vec_env import ray_available
from sb3_egonav.evaluation import EvaluationConfig, evaluate, read_records

pytestmark = pytest.mark.skipif(not ray_available(), reason='the Ray backend is an optional extra: pip install -e ".[ray]"')


@pytest.fixture(scope="module", autouse=True)
def _with_ray(local_ray):
    """Every test of this module runs with the local Ray instance."""
    return local_ray


@pytest.mark.parametrize("agent", ["expert", "pretrained:gt_policy"])
def test_ray_records_equal_the_local_ones(tmp_path, agent: str) -> None:
    kw = dict(split="val", n_episodes=4, n_workers=2, progress=False, n_boot=1, env_kwargs=dict(width=64, height=64))
    local = evaluate(agent, records_path=tmp_path / "local.jsonl", **kw)
    remote = evaluate(agent, EvaluationConfig(records_path=tmp_path / "ray.jsonl", backend="ray", **kw))
    assert [r.to_dict() for r in remote.records] == [r.to_dict() for r in local.records]
    assert remote.aggregate == local.aggregate
    assert len(read_records(tmp_path / "ray.jsonl")) == 4


def test_backend_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="unknown backend 'mpi'"):
        EvaluationConfig(backend="mpi")
    with pytest.raises(ValueError, match="only used with backend='ray'"):
        EvaluationConfig(ray_address="auto")
