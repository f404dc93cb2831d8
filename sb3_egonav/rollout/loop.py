"""The one episode loop: reset, then act and step until the episode ends or the step limit.

:func:`play_episode` resets the env (and the agent), then asks the agent for an action and steps
the env until the env ends the episode (``terminated`` / ``truncated``), the agent chooses the
``stop_action`` (which is then not stepped: collection and drift end their trajectories there)
or ``max_steps`` steps were taken (the episode is then *cut*: :attr:`EpisodeEnd.cut`). Every step
is handed to ``on_step`` as a :class:`Step`; each client keeps what it needs from it (evaluation
the poses and actions, behaviour cloning the observations, labels and rewards, collection the
sampled pairs, drift the integrated estimates). :func:`run_steps` is the same loop from an
observation the caller already has (after its own ``env.reset``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from sb3_egonav.rollout.agents import AgentRunner

__all__ = ["EpisodeEnd", "Step", "play_episode", "run_steps", "step_limit"]

#: Hard bound on the steps of one episode when the env reports no step limit.
FALLBACK_STEP_LIMIT = 10_000


@dataclass(frozen=True)
class Step:
    """One step of an episode, as the per-step hook sees it.

    Attributes:
        t: its index in the episode (0 for the first action).
        obs: the observation the action was chosen on (as the env returned it: copy what you
            keep if the env reuses its observation arrays).
        action: the action stepped.
        next_obs, reward, terminated, truncated, info: what ``env.step(action)`` returned.
    """

    t: int
    obs: Any
    action: int
    next_obs: Any
    reward: Any
    terminated: bool
    truncated: bool
    info: dict[str, Any]


@dataclass(frozen=True)
class EpisodeEnd:
    """How an episode ended.

    Attributes:
        steps: env steps taken.
        obs: the last observation.
        info: the last ``info`` (the reset's when no step was taken).
        terminated, truncated: as the env reported them on the last step.
        stopped: the agent chose the loop's ``stop_action`` (not stepped).
    """

    steps: int
    obs: Any
    info: dict[str, Any]
    terminated: bool = False
    truncated: bool = False
    stopped: bool = False

    @property
    def done(self) -> bool:
        """The env ended the episode."""
        return self.terminated or self.truncated

    @property
    def cut(self) -> bool:
        """The step limit ended the episode (neither the env nor the agent did)."""
        return not (self.done or self.stopped)


StepHook = Callable[[Step], None]
ResetHook = Callable[[Any, dict[str, Any]], None]


def step_limit(env: Any) -> int:
    """Max steps of one episode: the largest step limit the env declares, else a hard bound."""
    limits = [
        getattr(getattr(env, "spec", None), "max_episode_steps", None),
        getattr(getattr(env.unwrapped, "config", None), "max_episode_steps", None),
    ]
    known = [int(v) for v in limits if v]
    return max(known) if known else FALLBACK_STEP_LIMIT


def run_steps(
    env: Any,
    agent: AgentRunner,
    obs: Any,
    info: dict[str, Any] | None = None,
    *,
    max_steps: int | None = None,
    on_step: StepHook | None = None,
    stop_action: int | None = None,
) -> EpisodeEnd:
    """Act and step from observation ``obs`` until the episode ends (see the module docstring).

    Args:
        env: the env, already reset.
        agent: the agent (already reset).
        obs, info: what the reset returned.
        max_steps: at most this many steps (default :func:`step_limit` of the env).
        on_step: called after every step with its :class:`Step`.
        stop_action: an action that ends the episode without being stepped (``None``: every
            action is stepped).
    """
    limit = step_limit(env) if max_steps is None else int(max_steps)
    last: dict[str, Any] = {} if info is None else info
    for t in range(limit):
        action = agent.act(obs)
        if stop_action is not None and action == stop_action:
            return EpisodeEnd(t, obs, last, stopped=True)
        next_obs, reward, terminated, truncated, last = env.step(action)
        if on_step is not None:
            on_step(Step(t, obs, action, next_obs, reward, bool(terminated), bool(truncated), last))
        obs = next_obs
        if terminated or truncated:
            return EpisodeEnd(t + 1, obs, last, bool(terminated), bool(truncated))
    return EpisodeEnd(limit, obs, last)


def play_episode(
    env: Any,
    agent: AgentRunner,
    *,
    seed: int | None = None,
    options: Mapping[str, Any] | None = None,
    agent_seed: int | None = None,
    max_steps: int | None = None,
    on_reset: ResetHook | None = None,
    on_step: StepHook | None = None,
    stop_action: int | None = None,
) -> EpisodeEnd:
    """Play one episode: ``env.reset(seed=seed, options=options)``, ``agent.reset(agent_seed)``,
    ``on_reset(obs, info)``, then :func:`run_steps`.

    Args:
        env: the env (any wrapper stack).
        agent: an :class:`~sb3_egonav.rollout.agents.AgentRunner` (see
            :func:`~sb3_egonav.rollout.agents.make_runner`).
        seed: the reset seed (``None``: the env's stream goes on).
        options: the reset options (e.g. ``{"episode_index": i}``).
        agent_seed: passed to ``agent.reset``.
        max_steps, on_step, stop_action: see :func:`run_steps`.
        on_reset: called with the reset's observation and info, before the first action.

    Returns:
        How the episode ended (an :class:`EpisodeEnd`).
    """
    obs, info = env.reset(seed=seed, options=None if options is None else dict(options))
    agent.reset(agent_seed)
    if on_reset is not None:
        on_reset(obs, info)
    return run_steps(env, agent, obs, info, max_steps=max_steps, on_step=on_step,
                     stop_action=stop_action)
