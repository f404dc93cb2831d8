"""The agent protocol of the rollout engine, and the binding of every agent form to an env.

What the episode loop drives is an :class:`AgentRunner`: ``reset(seed)`` at the start of an
episode, ``act(obs) -> int`` at every step. :func:`make_runner` binds any agent form to an env:

* ``"expert"`` / ``"random"``, or the classes :class:`sb3_egonav.agents.ShortestPathExpert` /
  :class:`sb3_egonav.agents.RandomAgent`: built per env as ``cls(env)`` and driven by ``.act()``;
* ``"classic"``: mapping + planning on the estimated pose
  (:meth:`sb3_egonav.agents.classic.ClassicAgent.from_env`; the env then exposes the pose);
* ``"pretrained:<name>"``: a bundled policy (e.g. ``"pretrained:gt_policy"``);
* a path to an SB3 ``.zip`` (loaded with :class:`sb3_contrib.RecurrentPPO`, falling back to
  :class:`stable_baselines3.PPO`);
* an SB3 model, or any object with ``predict(obs, state, episode_start, deterministic)``
  (recurrent state and episode starts are handled as in SB3's ``evaluate_policy``);
* an object with ``act()`` (privileged agents) or ``act(obs)``;
* a factory ``agent_factory(env) -> agent`` returning any of the kinds above.

The strings are those of the ``sb3-egonav evaluate`` command (:data:`AGENT_HELP`), resolved by
:func:`resolve_agent`.
"""

from __future__ import annotations

import inspect
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sb3_egonav.actions import check_stop_within
from sb3_egonav.pretrained import resolve_spec
from sb3_egonav.rollout.models import SavedModel, is_sb3_model, load_sb3_model

__all__ = [
    "AGENT_HELP",
    "AGENT_SPEC",
    "AgentRunner",
    "check_observation_space",
    "default_agent_name",
    "make_runner",
    "reset_agent",
    "resolve_agent",
]

BUILTIN_AGENTS = ("expert", "random")
#: The agent names :func:`~sb3_egonav.evaluation.evaluate` and the command line take, in one line.
AGENT_SPEC = "expert | random | classic | pretrained:<policy> | path/to/model.zip"
#: What each agent name means (the command line's help text).
AGENT_HELP = (
    "expert: the shortest-path expert (reads the true shortest path); random: uniform random "
    "actions; classic: mapping + planning on the estimated pose; pretrained:<name>: a bundled "
    "policy (e.g. pretrained:gt_policy); or the path of a Stable-Baselines3 .zip "
    "(RecurrentPPO or PPO)"
)


class AgentRunner(Protocol):
    """What the episode loop drives: one agent bound to one env."""

    def reset(self, seed: int | None) -> None:
        """Prepare for a new episode (clear recurrent state, reseed)."""

    def act(self, obs: Any) -> int:
        """The action for observation ``obs``."""


def _accepts_positional(fn: Callable[..., Any]) -> bool:
    """Whether ``fn`` (a bound method) takes at least one positional argument."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True
    return any(
        p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL) for p in params
    )


def _accepts_kwarg(fn: Callable[..., Any], name: str) -> bool:
    """Whether ``fn`` accepts keyword ``name``."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind == p.VAR_KEYWORD for p in params.values())


def reset_agent(agent: Any, seed: int | None, *, reseed: bool = True) -> None:
    """Start a new episode for a non-SB3 agent and reseed its randomness.

    Calls ``agent.reset(seed=seed)`` when ``reset`` takes a seed, else ``agent.reset()``; then,
    when ``seed`` is given, ``reset`` did not take it and ``reseed`` is true, ``agent.seed(seed)``
    if the agent has such a method, else replaces a :class:`numpy.random.Generator` attribute
    ``rng``. So agents with their own randomness (random agent, exploring expert, classic agent's
    escape actions) act the same whatever the worker count. ``reseed=False`` leaves an agent
    whose ``reset`` takes no seed with its own random stream (behaviour cloning's experts).
    """
    seeded = False
    if callable(getattr(agent, "reset", None)):
        if _accepts_kwarg(agent.reset, "seed"):
            agent.reset(seed=seed)
            seeded = True
        else:
            agent.reset()
    if seed is None or seeded or not reseed:
        return
    if callable(getattr(agent, "seed", None)):
        agent.seed(seed)
    elif isinstance(getattr(agent, "rng", None), np.random.Generator):
        agent.rng = np.random.default_rng(seed)


class _PredictRunner:
    """Drives an object with ``predict(obs, state, episode_start, deterministic)``."""

    def __init__(self, model: Any, deterministic: bool) -> None:
        self.model = model
        self.deterministic = bool(deterministic)
        self.state: Any = None
        self.episode_start = np.ones((1,), dtype=bool)

    def reset(self, seed: int | None) -> None:
        self.state = None
        self.episode_start = np.ones((1,), dtype=bool)
        if is_sb3_model(self.model):
            if seed is not None and not self.deterministic:
                import torch

                torch.manual_seed(seed)
        else:
            reset_agent(self.model, seed)

    def act(self, obs: Any) -> int:
        action, self.state = self.model.predict(
            obs, self.state, self.episode_start, self.deterministic
        )
        self.episode_start = np.zeros((1,), dtype=bool)
        return int(np.asarray(action).reshape(-1)[0])


class _RecurrentRunner(_PredictRunner):
    """:class:`_PredictRunner` for sb3-contrib recurrent policies with discrete actions, without
    ``predict``'s per-step conversions: the LSTM states stay torch tensors between steps and the
    observation goes straight to the network, on the CPU through a frozen TorchScript trace of
    the acting step (:class:`~sb3_egonav.policies.traced.TracedPolicyStep`). The same network
    calls in the same order, so actions (and, when sampling, the draws from torch's generator)
    equal ``predict``'s."""

    def __init__(
        self, model: Any, deterministic: bool, trace: bool = True, stop_within: float | None = None
    ) -> None:
        super().__init__(model, deterministic)
        from sb3_egonav.policies.traced import TracedPolicyStep

        self.step = TracedPolicyStep(model.policy, trace=trace, stop_within=stop_within)

    @staticmethod
    def applies_to(model: Any) -> bool:
        """Whether ``model`` is an SB3 model with an sb3-contrib recurrent policy, dict
        observations and discrete actions (what this package's policies are)."""
        if not is_sb3_model(model) or "sb3_contrib" not in sys.modules:
            return False
        from gymnasium import spaces
        from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

        policy = getattr(model, "policy", None)
        return (
            isinstance(policy, RecurrentActorCriticPolicy)
            and isinstance(policy.observation_space, spaces.Dict)
            and isinstance(policy.action_space, spaces.Discrete)
        )

    def reset(self, seed: int | None) -> None:
        super().reset(seed)
        self.step.reset()

    def act(self, obs: Any) -> int:
        return self.step.act(obs, deterministic=self.deterministic)


class _ActRunner:
    """Drives an object with ``act()`` (privileged agents) or ``act(obs)``."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self._takes_obs = _accepts_positional(agent.act)

    def reset(self, seed: int | None) -> None:
        reset_agent(self.agent, seed)

    def act(self, obs: Any) -> int:
        action = self.agent.act(obs) if self._takes_obs else self.agent.act()
        return int(np.asarray(action).reshape(-1)[0])


def _builtin_agent_class(name: str) -> type:
    """The class of a built-in agent name."""
    from sb3_egonav import agents

    return {"expert": agents.ShortestPathExpert, "random": agents.RandomAgent}[name]


def is_model_path(agent: Any) -> bool:
    """Whether ``agent`` names a model file (a path, or a string that is not a built-in name)."""
    if isinstance(agent, os.PathLike):
        return True
    return isinstance(agent, str) and agent not in BUILTIN_AGENTS


def loads_torch(agent: Any) -> bool:
    """Whether binding ``agent`` loads a torch model from a file (a worker then sets torch's
    thread count first)."""
    return is_model_path(agent) or isinstance(agent, SavedModel)


def resolve_agent(agent: Any) -> Any:
    """What an agent name stands for (other agents are returned unchanged).

    ``"expert"`` and ``"random"`` stay names, ``"classic"`` becomes
    :meth:`ClassicAgent.from_env <sb3_egonav.agents.classic.ClassicAgent.from_env>`,
    ``"pretrained:<name>"`` the path of the bundled policy and a path an existing ``.zip`` (the
    suffix may be left out).

    Raises:
        ValueError: an unknown name, a bundled model that is not a policy, or no such file (the
            message lists what is accepted).
    """
    if isinstance(agent, os.PathLike):
        agent = os.fspath(agent)
    if not isinstance(agent, str):
        return agent
    if agent in BUILTIN_AGENTS:
        return agent
    if agent == "classic":
        from sb3_egonav.agents.classic import ClassicAgent  # scipy and skfmm

        return ClassicAgent.from_env
    if agent.startswith("pretrained:"):
        try:
            return str(resolve_spec(agent, kind="policy"))
        except FileNotFoundError as exc:
            raise ValueError(str(exc)) from None
    p = Path(agent)
    if p.is_file():
        return agent
    if p.suffix != ".zip" and p.with_suffix(".zip").is_file():
        return str(p.with_suffix(".zip"))
    raise ValueError(
        f"unknown agent {agent!r}: neither expert, random, classic, pretrained:<policy> nor an "
        "existing .zip file"
    )


def _instantiate(agent: Any, env: Any, device: str) -> Any:
    """The agent object a resolved agent form stands for, bound to ``env``."""
    if isinstance(agent, str) and agent in BUILTIN_AGENTS:
        cls = _builtin_agent_class(agent)
        return cls(env.action_space) if agent == "random" else cls(env)
    if isinstance(agent, SavedModel):
        return agent.load(device)
    if is_model_path(agent):
        return load_sb3_model(Path(agent), device=device, acting_only=True)
    if isinstance(agent, type) and issubclass(agent, _builtin_agent_class("random")):
        return agent(env.action_space)
    if isinstance(agent, type) or (
        callable(agent) and not hasattr(agent, "predict") and not hasattr(agent, "act")
    ):
        return agent(env)
    return agent


def check_observation_space(model: Any, env: Any) -> None:
    """Refuse a model whose observations differ from the env's (another camera, RGB or not),
    naming the keys and shapes, before its network fails on a reshape deep inside.

    Raises:
        ValueError: A key the model reads is missing from the env, or has another shape or dtype.
    """
    want, have = getattr(model, "observation_space", None), getattr(env, "observation_space", None)
    if want is None or have is None or want == have:
        return
    want_sp = getattr(want, "spaces", {"obs": want})
    have_sp = getattr(have, "spaces", {"obs": have})
    problems = []
    for key, sp in want_sp.items():
        got = have_sp.get(key)
        if got is None:
            problems.append(f"{key!r} is missing from the env")
        elif getattr(sp, "shape", None) != getattr(got, "shape", None) or getattr(sp, "dtype", None) != getattr(got, "dtype", None):
            problems.append(f"{key!r}: the model reads {sp.shape} {sp.dtype}, the env gives {got.shape} {got.dtype}")
    if problems:
        raise ValueError(
            "the model was trained for other observations than this env's: " + "; ".join(problems)
            + " (use the preset, camera size and RGB setting it was trained with)"
        )


def make_runner(
    agent: Any, env: Any, deterministic: bool = True, device: str = "auto",
    stop_within: float | None = None,
) -> AgentRunner:
    """Bind ``agent`` (any form of the module docstring) to ``env``.

    Args:
        agent: model, predict-object, an agent name (see :func:`resolve_agent`), agent class,
            factory or ``.zip`` path.
        env: the env the agent acts in (privileged agents and factories receive it).
        deterministic: passed to ``predict``.
        device: torch device for a model loaded from a path.
        stop_within: the stopping rule of a recurrent policy
            (:func:`~sb3_egonav.actions.check_stop_within`): it may STOP only while its observed
            goal distance is at most this many metres. ``None``: no rule.

    Returns:
        An :class:`AgentRunner`.

    Raises:
        ValueError: unknown agent name or unloadable file; ``stop_within`` out of range or for an
            agent that is not a recurrent policy (the rule masks a policy's STOP probability).
        TypeError: an object that has neither ``predict`` nor ``act``.
    """
    stop_within = check_stop_within(stop_within)
    agent = _instantiate(resolve_agent(agent), env, device)
    if is_sb3_model(agent):
        check_observation_space(agent, env)
    if _RecurrentRunner.applies_to(agent):
        return _RecurrentRunner(agent, deterministic, stop_within=stop_within)
    if stop_within is not None:
        raise ValueError(
            f"stop_within applies to recurrent SB3 policies (it masks their STOP probability), "
            f"not to an agent of type {type(agent).__name__}"
        )
    if hasattr(agent, "predict"):
        return _PredictRunner(agent, deterministic)
    if hasattr(agent, "act"):
        return _ActRunner(agent)
    raise TypeError(
        f"agent of type {type(agent).__name__} has neither predict(obs, state, episode_start, "
        "deterministic) nor act(); pass an SB3 model, 'expert', 'random', an agent class, a "
        "factory agent_factory(env) -> agent, or a path to an SB3 .zip"
    )


def default_agent_name(agent: Any) -> str:
    """A readable row name for ``agent``."""
    if isinstance(agent, str) and (agent in BUILTIN_AGENTS or agent == "classic"):
        return agent
    if isinstance(agent, str) and agent.startswith("pretrained:"):
        return agent.partition(":")[2]
    if is_model_path(agent):
        return Path(agent).stem
    if isinstance(agent, type):
        return agent.__name__
    name = getattr(agent, "__name__", None)
    return str(name) if name else type(agent).__name__
