"""Freed memory kept for reuse: the page faults of a repeated large allocation, in fresh
processes, against glibc's default in the same run."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sb3_egonav.pipelines.memory import keep_freed_memory

_LOOP = """
import resource, sys
import torch
from sb3_egonav.pipelines.memory import keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "keep" else None
torch.set_num_threads(1)
torch.ones(16_000_000).sum()  # 64 MB, above glibc's largest mmap threshold
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    torch.ones(16_000_000).sum()
print(applied, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", _LOOP, mode], capture_output=True, text=True, check=True)
    applied, faults = out.stdout.split()
    return applied, int(faults)


def test_a_repeated_large_allocation_no_longer_faults_its_pages_in() -> None:
    pytest.importorskip("torch")
    if not sys.platform.startswith("linux"):
        pytest.skip("glibc's allocator only")
    applied, kept = _faults("keep")
    if applied != "True":
        pytest.skip("the C library is not glibc")
    _, default = _faults("default")
    # 5 x 64 MB of 4 kB pages is about 78,000 faults when every block is a fresh mapping
    assert default > 50_000, default
    assert kept < default / 3, (kept, default)


def test_the_odometer_training_keeps_freed_memory_by_default() -> None:
    from sb3_egonav.pipelines.train_odometer import TrainOdometerConfig

    assert TrainOdometerConfig("d", "o.pt").keep_freed_memory is True
    assert isinstance(keep_freed_memory(), bool)
