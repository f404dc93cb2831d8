"""Stages as Ray tasks (a local Ray instance of 2 CPUs on 127.0.0.1, started and shut down here):
each runs once its needs are done, independent ones at the same time, a failure names its stage
and the others run to the end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sb3_egonav.envs.ray_vec_env import ray_available
from sb3_egonav.pipelines.ray_stages import Stage, StageError, run_stages
from tests.pipelines.stage_fns import fail, meet, write_span

pytestmark = pytest.mark.skipif(not ray_available(), reason='the Ray backend is an optional extra: pip install -e ".[ray]"')


def _span(folder: Path, name: str) -> tuple[float, float]:
    span = json.loads((folder / f"{name}.json").read_text())
    return span["start"], span["end"]


def test_stages_run_after_their_needs_and_independent_ones_together(tmp_path, local_ray) -> None:
    d = str(tmp_path)
    stages = [
        Stage("a", meet, (d, "a", "b")),  # each waits until the other runs: they run together
        Stage("b", meet, (d, "b", "a")),
        Stage("c", write_span, (d, "c", 0.1), needs=("a",)),
        Stage("d", write_span, (d, "d", 0.1), needs=("c", "b")),
    ]
    seen: list[str] = []
    results = run_stages(stages, on_done=lambda name, result, seconds: seen.append(name))
    assert results == {n: n for n in "abcd"} and sorted(seen) == list("abcd") and seen[-1] == "d"
    a, b, c, d_ = (_span(tmp_path, n) for n in "abcd")
    assert a[0] < b[1] and b[0] < a[1]  # the two independent stages overlapped (2 CPUs)
    assert c[0] >= a[1] and d_[0] >= max(b[1], c[1])


def test_a_failing_stage_is_named_and_the_independent_ones_finish(tmp_path, local_ray) -> None:
    d = str(tmp_path)
    stages = [
        Stage("train", fail, ("no data",)),
        Stage("evaluate", write_span, (d, "evaluate", 0.0), needs=("train",)),
        Stage("report", write_span, (d, "report", 0.0), needs=("evaluate",)),
        Stage("other", write_span, (d, "other", 0.5)),
    ]
    with pytest.raises(StageError) as info:
        run_stages(stages)
    assert info.value.failed == {"train": "ValueError: no data"}
    assert info.value.left_out == {"evaluate": "train", "report": "evaluate"}
    assert str(info.value).splitlines() == ["stage 'train' failed: ValueError: no data",
                                            "stage 'evaluate' not run: it needs 'train'",
                                            "stage 'report' not run: it needs 'evaluate'"]
    assert (tmp_path / "other.json").exists() and not (tmp_path / "evaluate.json").exists()


def test_a_task_s_torch_threads(local_ray) -> None:
    import torch

    assert run_stages([Stage("n", torch.get_num_threads, num_cpus=0.5)], torch_threads=2) == {"n": 2}


@pytest.mark.parametrize(
    ("stages", "match"),
    [
        ([Stage("a", print), Stage("a", print)], "two stages are named 'a'"),
        ([Stage("a", print, needs=("z",))], r"stage 'a' needs unknown stage\(s\) \['z'\]"),
        ([Stage("a", print, needs=("b",)), Stage("b", print, needs=("a",))], r"\['a', 'b'\] need each other"),
        ([Stage("a", print, num_cpus=-1)], "num_cpus must be >= 0"),
    ],
)
def test_bad_stages_are_refused_before_anything_runs(stages, match) -> None:
    with pytest.raises(ValueError, match=match):
        run_stages(stages, address="127.0.0.1:1")  # never reached: the plan is checked first


def test_a_stage_larger_than_every_node_is_refused(local_ray) -> None:
    with pytest.raises(ValueError, match=r"stage 'big' reserves 3 CPUs, more than any node .* \(at most 2\)"):
        run_stages([Stage("small", print), Stage("big", print, num_cpus=3)])
