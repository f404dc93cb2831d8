"""The one rollout engine: agents, the episode loop, the worker pool and the seeding rule.

Evaluation, behaviour cloning (and DAgger), egomotion collection and odometry drift all play
their episodes through this package:

* :mod:`~sb3_egonav.rollout.agents`: the agent protocol (:class:`AgentRunner`: ``reset(seed)``,
  ``act(obs)``) and :func:`make_runner`, which binds every agent form (names, ``.zip`` paths,
  SB3 models, predict- and act-objects, classes, factories) to an env;
  :mod:`~sb3_egonav.rollout.models` loads SB3 models to act and sends in-memory ones to workers.
* :mod:`~sb3_egonav.rollout.loop`: :func:`play_episode`, the step loop with its step limit and a
  per-step hook from which each client takes what it needs.
* :mod:`~sb3_egonav.rollout.pool`: tasks, workers and the :class:`Backend` seam
  (``run(tasks, make_worker, on_result)``): :class:`InProcessBackend` and
  :class:`LocalProcessBackend` (spawned processes, a task queue, a stop event for Ctrl-C);
  ``sb3_egonav.rollout.ray_backend.RayBackend`` (Ray actors, on one machine or a
  cluster) plugs in at the same seam.

Seeding rule. The result of a task never depends on the worker that runs it, on the number of
workers or on the order of the tasks: a task's seed is derived from the run's seed and the
task's key by one function, :func:`derive_seed` (``SeedSequence([seed, *key])``, its first 32-bit
word), and a worker carries nothing from one task to the next that the task's result depends on.

* Evaluation: episode ``i`` is reset with ``derive_seed(seed, (i,))`` (:func:`episode_seed`) and
  its agent reseeded with ``derive_seed(seed, (i, 1))`` (:func:`agent_seed`).
* Egomotion collection: a shard's stream is ``derive_seed(seed, (split code, house index,
  part))``, the seed it always had.
* Behaviour cloning keeps its older seeds, which this rule cannot express without changing its
  results: the client gives each task its seed explicitly. A task is a contiguous chunk of
  episode indices (one chunk in-process, one per worker otherwise), episode ``i`` is reset with
  ``seed + i``, and DAgger's mixing draws come from one stream per chunk
  (``default_rng([seed, first index])``). Episodes without a learner are therefore the same for
  any number of workers; DAgger's mixed episodes depend on the chunking (the worker count), as
  before. Each chunk runs in a fresh process (``max_tasks_per_worker=1``), as it always did.
* Odometry drift keeps its single stream too: the first episode is reset with ``seed``, the
  next ones continue the env's stream, so its episodes are one sequential task.
"""

from __future__ import annotations

from sb3_egonav.rollout.agents import (
    AGENT_HELP,
    AGENT_SPEC,
    AgentRunner,
    default_agent_name,
    make_runner,
    reset_agent,
    resolve_agent,
)
from sb3_egonav.rollout.loop import EpisodeEnd, Step, play_episode, run_steps, step_limit
from sb3_egonav.rollout.models import SavedModel, load_pretrained, load_sb3_model, portable_agent
from sb3_egonav.rollout.pool import (
    Backend,
    InProcessBackend,
    LocalProcessBackend,
    Task,
    TaskError,
    backend_for,
    run_tasks,
)
from sb3_egonav.rollout.seeding import agent_seed, derive_seed, episode_seed

__all__ = [
    "AGENT_HELP",
    "AGENT_SPEC",
    "AgentRunner",
    "Backend",
    "EpisodeEnd",
    "InProcessBackend",
    "LocalProcessBackend",
    "SavedModel",
    "Step",
    "Task",
    "TaskError",
    "agent_seed",
    "backend_for",
    "default_agent_name",
    "derive_seed",
    "episode_seed",
    "load_pretrained",
    "load_sb3_model",
    "make_runner",
    "play_episode",
    "portable_agent",
    "reset_agent",
    "resolve_agent",
    "run_steps",
    "run_tasks",
    "step_limit",
]
