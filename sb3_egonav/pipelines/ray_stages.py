"""Stages of a pipeline as Ray tasks, each started as soon as the stages it needs are done.

A :class:`Stage` is a named call (a module-level function and its arguments) with the names
of the stages it needs and the CPUs it reserves. :func:`run_stages` submits every stage whose
needs are met as a Ray task (on the Ray instance of this process, a new local one on 127.0.0.1,
or the cluster at ``address``: :func:`sb3_egonav.envs.ray_vec_env.connect`), hands each result
to ``on_done`` in this process as it arrives and submits the stages it unblocks. A stage that
raises does not stop the others: those that do not need it run to the end, and the run then
raises a :class:`StageError` naming the stage (and the stages left out because they needed it).

The stages write their artifacts themselves (atomically, where every node sees them); the
results handed back are small (paths, metrics). Ray runs a task whose worker process died again
(its own ``max_retries``); a stage that raised is not run again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Stage", "StageError", "run_stages"]


@dataclass(frozen=True)
class Stage:
    """One stage: ``fn(*args)`` run as a Ray task reserving ``num_cpus``, after ``needs``.

    ``fn`` must be importable by name on every node (a module-level function of the package).
    """

    name: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    needs: tuple[str, ...] = ()
    num_cpus: float = 1.0


class StageError(RuntimeError):
    """Stages failed: ``failed`` maps each to its error, ``left_out`` each stage that needed one."""

    def __init__(self, failed: dict[str, str], left_out: dict[str, str]) -> None:
        self.failed, self.left_out = dict(failed), dict(left_out)
        lines = [f"stage {name!r} failed: {err}" for name, err in self.failed.items()]
        lines += [f"stage {name!r} not run: it needs {need!r}" for name, need in self.left_out.items()]
        super().__init__("\n".join(lines))


def _run_stage(fn: Callable[..., Any], args: tuple[Any, ...], torch_threads: int | None) -> tuple[Any, float]:
    """The body of every stage's task: ``fn(*args)`` and its time in seconds."""
    if torch_threads is not None:
        import torch

        torch.set_num_threads(int(torch_threads))
    start = time.time()
    return fn(*args), time.time() - start


def _check(stages: Sequence[Stage]) -> dict[str, Stage]:
    by_name: dict[str, Stage] = {}
    for stage in stages:
        if stage.name in by_name:
            raise ValueError(f"two stages are named {stage.name!r}")
        if stage.num_cpus < 0:
            raise ValueError(f"stage {stage.name!r}: num_cpus must be >= 0, got {stage.num_cpus}")
        by_name[stage.name] = stage
    for stage in stages:
        unknown = [n for n in stage.needs if n not in by_name]
        if unknown:
            raise ValueError(f"stage {stage.name!r} needs unknown stage(s) {unknown}")
    ordered: set[str] = set()
    while len(ordered) < len(by_name):  # every stage's needs come first: no cycle
        free = {n for n, s in by_name.items() if n not in ordered and set(s.needs) <= ordered}
        if not free:
            raise ValueError(f"stages {sorted(set(by_name) - ordered)} need each other (a cycle)")
        ordered |= free
    return by_name


def _check_fits(ray: Any, stages: Any) -> None:
    """A stage that reserves more CPUs than any node has would wait for ever: refuse it."""
    largest = max((float(n.get("Resources", {}).get("CPU", 0.0)) for n in ray.nodes() if n.get("Alive")), default=0.0)
    for stage in stages:
        if stage.num_cpus > largest:
            raise ValueError(f"stage {stage.name!r} reserves {stage.num_cpus:g} CPUs, more than any node of the "
                             f"Ray cluster has (at most {largest:g}); give it fewer (e.g. fewer workers)")


def _error_text(exc: Exception) -> str:
    """A task's error in one line: the stage's exception (type and message), else Ray's."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    lines = [line for line in str(exc).splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__


def run_stages(
    stages: Sequence[Stage],
    on_done: Callable[[str, Any, float], None] | None = None,
    address: str | None = None,
    torch_threads: int | None = None,
) -> dict[str, Any]:
    """Run ``stages`` as Ray tasks, each once the stages it needs are done; their results by name.

    Args:
        stages: the stages (``needs`` name stages of this list).
        on_done: called in this process with each stage's name, result and seconds as it ends.
        address: the Ray cluster (see :func:`~sb3_egonav.envs.ray_vec_env.connect`).
        torch_threads: torch's thread count in every task (``None``: Ray's default, the CPUs
            the task reserves).

    Raises:
        ValueError: duplicate names, an unknown need, a negative ``num_cpus``, a cycle, or a
            stage reserving more CPUs than any node has (before anything runs).
        StageError: stages raised (the others ran to the end; see the module docstring).
    """
    by_name = _check(stages)
    if not by_name:  # nothing to run: no Ray either
        return {}
    from sb3_egonav.envs.ray_vec_env import connect

    ray = connect(address)
    _check_fits(ray, by_name.values())
    task = ray.remote(_run_stage)
    waiting = dict(by_name)
    done: dict[str, Any] = {}
    failed: dict[str, str] = {}
    left_out: dict[str, str] = {}
    pending: dict[Any, str] = {}

    def submit_ready() -> None:
        changed = True
        while changed:  # until no stage is left out or started (left-out stages chain)
            changed = False
            for name, stage in list(waiting.items()):
                blocker = next((n for n in stage.needs if n in failed or n in left_out), None)
                if blocker is not None:
                    left_out[name] = blocker
                elif all(n in done for n in stage.needs):
                    opts = {"num_cpus": stage.num_cpus, "name": name}
                    pending[task.options(**opts).remote(stage.fn, stage.args, torch_threads)] = name
                else:
                    continue
                del waiting[name]
                changed = True

    try:
        submit_ready()
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            name = pending.pop(ref)
            try:
                result, seconds = ray.get(ref)
            except ray.exceptions.RayError as exc:  # it raised, or its worker died past Ray's retries
                failed[name] = _error_text(exc)
            else:
                done[name] = result
                if on_done is not None:
                    on_done(name, result, seconds)
            submit_ready()
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    if failed:
        raise StageError(failed, left_out)
    return done
