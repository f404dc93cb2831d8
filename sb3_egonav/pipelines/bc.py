"""Behaviour-cloning warm start of a recurrent PPO policy from the shortest-path expert.

:func:`behaviour_cloning` rolls out episodes, labels every step with the expert's action
(:class:`sb3_egonav.agents.ShortestPathExpert` ``.act()``), and trains the policy's action logits
with cross-entropy over whole episodes through the LSTM (and, with ``value_coef > 0``, the critic
on the episodes' discounted returns, so PPO fine-tuning starts from a matching critic instead of
wrecking the cloned policy with random advantages). With ``dagger_iters > 0`` it then runs
DAgger-style rounds: the learner acts with probability ``beta`` (the expert otherwise), every
visited state is labelled by the expert, the data is aggregated and the policy retrained.
A policy with an auxiliary head (the aux-loss baselines) also trains that head on the
``privileged`` targets during cloning. The episodes are played by the rollout engine
(:mod:`sb3_egonav.rollout`); ``n_workers > 1`` collects them in that many spawned processes. Afterwards train the model as usual (``model.learn``) to fine-tune with PPO.
"""

from __future__ import annotations

import functools
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.preprocessing import preprocess_obs

from sb3_egonav._deprecated import moved_name
from sb3_egonav.policies.fast_recurrent import fast_process_sequence
from sb3_egonav.rollout.agents import reset_agent
from sb3_egonav.rollout.loop import play_episode, step_limit
from sb3_egonav.rollout.pool import LocalProcessBackend, Task, run_tasks
from sb3_egonav.rollout.seeding import agent_seed as episode_agent_seed

__all__ = ["behaviour_cloning", "BCConfig", "BCResult", "collect_expert_episodes"]


@dataclass
class _Episode:
    obs: dict[str, np.ndarray]
    labels: np.ndarray
    returns: np.ndarray


@dataclass
class BCResult:
    """Outcome of :func:`behaviour_cloning`.

    Attributes:
        n_episodes: Episodes in the aggregated dataset.
        n_steps: Labelled steps in the aggregated dataset.
        losses: Mean cross-entropy of every epoch (all rounds, in order).
        accuracy: Share of dataset steps where the policy's most likely action is the expert's,
            after training.
        expert_success: Success rate of the episodes of round 0 (pure expert).
        mixed_success: Success rate of every DAgger round's episodes (learner acting with
            probability ``beta``), in order: how the cloned policy improves.
        seconds: Wall time of the expert episodes (``"expert"``), the DAgger rounds' episodes
            (``"dagger"``) and the training epochs (``"train"``): where the time went.
        steps: The work behind each of ``seconds``: steps of the expert episodes and of the
            DAgger episodes, and step-epochs trained (steps in the dataset times its passes).
    """

    n_episodes: int
    n_steps: int
    losses: list[float] = field(default_factory=list)
    accuracy: float = 0.0
    expert_success: float = 0.0
    mixed_success: list[float] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    steps: dict[str, int] = field(default_factory=dict)


def _default_expert(env: gym.Env) -> Any:
    from sb3_egonav.agents import ShortestPathExpert

    return ShortestPathExpert(env)


class _LabellingAgent:
    """The agent of a collected episode (an :class:`~sb3_egonav.rollout.agents.AgentRunner`):
    the expert labels every step; with probability ``beta`` the learner's action is executed
    instead (DAgger). It keeps the observations it saw (copied before the step) and the labels.

    All its randomness comes from the episode's agent seed (``reset(seed)``): the expert is
    reseeded from it, and the learner's sampled actions and the mixing draws come from one
    numpy stream of it (not torch's global generator), so an episode does not depend on the
    process, the worker count or the episodes played before it."""

    def __init__(self, expert: Any, policy: Any, beta: float, learner_deterministic: bool) -> None:
        self.expert, self.policy, self.beta = expert, policy, float(beta)
        self.learner_deterministic = learner_deterministic

    def reset(self, seed: int | None) -> None:
        expert_seq, learner_seq = np.random.SeedSequence(seed).spawn(2)
        reset_agent(self.expert, int(expert_seq.generate_state(1)[0]))
        self.rng = np.random.default_rng(learner_seq)
        self.state: tuple[th.Tensor, th.Tensor] | None = None
        self.start = np.ones((1,), dtype=np.float32)
        self.seen: list[dict[str, np.ndarray]] = []
        self.labels: list[int] = []
        if self.policy is not None:
            self.policy.set_training_mode(False)

    def act(self, obs: Any) -> int:
        label = int(np.asarray(self.expert.act()).reshape(-1)[0])
        action = label
        if self.policy is not None and self.beta > 0:
            learner = self._learner_action(obs)
            if self.rng.random() < self.beta:
                action = learner
        self.start = np.zeros((1,), dtype=np.float32)
        self.seen.append({k: np.array(v, copy=True) for k, v in obs.items()})
        self.labels.append(label)
        return action

    def _learner_action(self, obs: Any) -> int:
        """The learner's action on ``obs`` (its most likely one, or one drawn from its action
        probabilities with the episode's stream); advances its recurrent state."""
        policy = self.policy
        obs_t, _ = policy.obs_to_tensor(obs)
        if self.state is None:
            zeros = th.zeros(policy.lstm_hidden_state_shape, dtype=th.float32, device=policy.device)
            self.state = (zeros, zeros.clone())
        with th.no_grad():
            starts = th.as_tensor(self.start, device=policy.device)
            dist, self.state = policy.get_distribution(obs_t, self.state, starts)
            probs = dist.distribution.probs.reshape(-1).cpu().numpy().astype(np.float64)
        if self.learner_deterministic:
            return int(np.argmax(probs))
        cdf = np.cumsum(probs)
        return min(int(np.searchsorted(cdf, self.rng.random() * cdf[-1], side="right")), len(probs) - 1)


@dataclass
class _ChunkCollector:
    """A rollout worker of behaviour cloning: a task is a chunk of consecutive episodes (key
    ``(first index,)``, payload the episode count, seed the collection's base seed: episode
    ``i`` is reset with ``seed + i`` and its agent (expert, learner sampling, DAgger mixing) is
    seeded with :func:`~sb3_egonav.rollout.seeding.agent_seed` ``(seed, i)``)."""

    env: gym.Env
    expert: Any
    policy: Any = None
    beta: float = 0.0
    gamma: float = 0.99
    max_steps: int | None = None
    learner_deterministic: bool = False
    owns_env: bool = False

    def __call__(self, task: Task) -> tuple[list[_Episode], list[float]]:
        (first,), count, seed = task.key, int(task.payload), int(task.seed)
        agent = _LabellingAgent(self.expert, self.policy, self.beta, self.learner_deterministic)
        limit = step_limit(self.env) if self.max_steps is None else min(step_limit(self.env), int(self.max_steps))
        episodes: list[_Episode] = []
        successes: list[float] = []
        for i in range(first, first + count):
            episode, success = self._episode(agent, seed + i, episode_agent_seed(seed, i), limit)
            episodes.append(episode)
            if success is not None:
                successes.append(success)
        return episodes, successes

    def _episode(self, agent: _LabellingAgent, seed: int, agent_seed: int,
                 limit: int) -> tuple[_Episode, float | None]:
        """One episode reset with ``seed`` (its agent with ``agent_seed``), and its ``is_success``
        flag (``None``: not reported)."""
        rewards: list[float] = []
        end = play_episode(self.env, agent, seed=seed, agent_seed=agent_seed, max_steps=limit,
                           on_step=lambda step: rewards.append(float(step.reward)))
        success = float(end.info["is_success"]) if end.done and "is_success" in end.info else None
        stacked = {k: _compact(np.stack([s[k] for s in agent.seen])) for k in agent.seen[0]}
        labels = np.asarray(agent.labels, dtype=np.int64)
        return _Episode(stacked, labels, _discounted(rewards, self.gamma)), success

    def close(self) -> None:
        if self.owns_env:
            self.env.close()


def _discounted(rewards: list[float], gamma: float) -> np.ndarray:
    """The discounted return from every step."""
    returns = np.zeros(len(rewards), dtype=np.float32)
    acc = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc
        returns[t] = acc
    return returns


def _check_collection(n_episodes: int, beta: float, policy: Any, max_steps: int | None) -> None:
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta}")
    if beta > 0 and policy is None:
        raise ValueError("beta > 0 needs the learner policy")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")


def collect_expert_episodes(
    env: gym.Env,
    expert: Any,
    n_episodes: int,
    policy: RecurrentActorCriticPolicy | None = None,
    beta: float = 0.0,
    gamma: float = 0.99,
    seed: int = 0,
    first_index: int = 0,
    max_steps: int | None = None,
    learner_deterministic: bool = False,
) -> tuple[list[_Episode], list[float]]:
    """Roll out ``n_episodes`` episodes labelled by ``expert.act()`` (in this process, through
    the rollout engine: one task, the chunk of episodes ``first_index`` onwards).

    Image observations (float arrays of rank 3 per step, such as ``depth``) are stored as
    float16 to halve the dataset's memory; :func:`behaviour_cloning` casts them back.

    Args:
        env: A single (not vectorized) env the expert is bound to.
        expert: Object with ``act() -> int`` reading the env's privileged state.
        n_episodes: Number of episodes.
        policy: The learner, acting with probability ``beta`` (needed when ``beta > 0``).
        beta: Probability of executing the learner's (sampled) action instead of the expert's.
        gamma: Discount of the stored returns.
        seed: Base seed: episode ``i`` is reset with ``seed + i`` (these seeds predate the rollout
            engine's rule and are kept, so the episodes stay the same); its agent's randomness
            (the expert's, the learner's sampled actions, the DAgger mixing draws) is seeded
            with :func:`~sb3_egonav.rollout.seeding.agent_seed` ``(seed, i)``, so episode ``i``
            is the same whichever process collects it and whatever it collected before.
        first_index: Index ``i`` of the first episode (workers of a parallel collection take
            disjoint index ranges, so the episodes do not depend on the number of workers).
        max_steps: Cut every episode after this many steps (default: the env's step limit). A
            cut episode keeps its labels; it only reports no success.
        learner_deterministic: The learner acts by its most likely action instead of a sampled
            one, so the states where a greedy policy gets stuck (e.g. turning left and right
            in place) are visited and relabelled.

    Returns:
        The episodes and the ``is_success`` flag of every episode that reported one.

    Raises:
        ValueError: On ``n_episodes < 1``, ``beta`` outside [0, 1] or ``beta > 0`` with no policy.
    """
    _check_collection(n_episodes, beta, policy, max_steps)
    worker = _ChunkCollector(env, expert, policy, beta, gamma, max_steps, learner_deterministic)
    task = Task((int(first_index),), int(seed), int(n_episodes))
    return run_tasks([task], lambda: worker)[0]


def _compact(arr: np.ndarray) -> np.ndarray:
    """Float images ``(T, C, H, W)`` as float16; everything else unchanged."""
    if arr.ndim == 4 and arr.dtype == np.float32:
        return arr.astype(np.float16)
    return arr


def _start_chunk_collector(
    env_fn: Callable[[], gym.Env],
    expert_fn: Callable[[gym.Env], Any] | None,
    policy_path: str | None,
    policy_cls: type | None,
    beta: float,
    gamma: float,
    max_steps: int | None,
    learner_deterministic: bool = False,
) -> _ChunkCollector:
    """The worker of one process of :func:`collect_parallel` (one env, one thread)."""
    th.set_num_threads(1)
    policy = None
    if policy_path is not None and policy_cls is not None:
        policy = policy_cls.load(policy_path, device="cpu")
        policy.set_training_mode(False)
    env = env_fn()
    try:
        expert = (expert_fn or _default_expert)(env)
    except BaseException:
        env.close()
        raise
    return _ChunkCollector(env, expert, policy, beta, gamma, max_steps, learner_deterministic, owns_env=True)


def _collect_parallel(
    env_fn: Callable[[], gym.Env],
    n_episodes: int,
    n_workers: int,
    expert_fn: Callable[[gym.Env], Any] | None = None,
    policy: RecurrentActorCriticPolicy | None = None,
    beta: float = 0.0,
    gamma: float = 0.99,
    seed: int = 0,
    first_index: int = 0,
    max_steps: int | None = None,
    learner_deterministic: bool = False,
) -> tuple[list[_Episode], list[float]]:
    """:func:`collect_expert_episodes` split over ``n_workers`` processes (spawned).

    The episodes are split into ``n_workers`` chunks of consecutive indices, each a task of the
    rollout engine run in a fresh process
    (:class:`~sb3_egonav.rollout.pool.LocalProcessBackend` with ``max_tasks_per_worker=1``).
    ``env_fn`` and ``expert_fn`` must be picklable (module-level functions or
    ``functools.partial`` of them); the learner ``policy`` travels as a saved file. The
    randomness of each episode is seeded by its index (see :func:`collect_expert_episodes`), so
    the episodes are those one process collects with the same ``seed`` and indices, DAgger's
    mixed ones included, whatever the number of workers.

    Raises:
        ValueError: On ``n_workers < 1`` or the arguments :func:`collect_expert_episodes` rejects.
    """
    if n_workers < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    n_workers = min(n_workers, n_episodes)
    bounds = np.linspace(0, n_episodes, n_workers + 1).round().astype(int)
    tasks = [Task((first_index + int(lo),), int(seed), int(hi - lo))
             for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
    with tempfile.TemporaryDirectory(prefix="sb3_egonav_bc_") as tmp:
        policy_path = None
        if policy is not None and beta > 0:
            policy_path = os.path.join(tmp, "policy.pt")
            policy.save(policy_path)
        factory = functools.partial(
            _start_chunk_collector, env_fn, expert_fn, policy_path,
            type(policy) if policy_path else None, beta, gamma, max_steps, learner_deterministic,
        )
        results = run_tasks(tasks, factory, LocalProcessBackend(n_workers, max_tasks_per_worker=1))
    episodes = [ep for eps, _ in results for ep in eps]
    successes = [s for _, succ in results for s in succ]
    return episodes, successes


def _collect_round(env_fn: Callable[[], gym.Env], n_episodes: int, n_workers: int, env: gym.Env | None = None,
                   expert_fn: Callable[[gym.Env], Any] | None = None, **kwargs: Any) -> tuple[list[_Episode], list[float]]:
    """One collection round of :func:`behaviour_cloning`: :func:`_collect_parallel` with more than
    one worker, else :func:`collect_expert_episodes` in this process, on ``env`` (``None``: one
    made by ``env_fn`` and closed after). ``kwargs``: those functions' ``policy``, ``beta``,
    ``gamma``, ``seed``, ``max_steps`` and ``learner_deterministic``."""
    if n_workers > 1:
        return _collect_parallel(env_fn, n_episodes, n_workers, expert_fn=expert_fn, **kwargs)
    own = env is None
    env = env_fn() if env is None else env
    try:
        return collect_expert_episodes(env, (expert_fn or _default_expert)(env), n_episodes, **kwargs)
    finally:
        if own:
            env.close()


def _sequence_outputs(
    policy: RecurrentActorCriticPolicy, batch: list[_Episode]
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor | None]:
    """Logits, values, labels, returns and auxiliary loss of a batch of whole episodes.

    All over valid steps only; the auxiliary loss (``None`` without an auxiliary head) is the
    policy's own ``compute_aux_loss`` on the actor LSTM outputs, so the aux-loss baselines'
    heads learn during cloning too.
    """
    device = policy.device
    lengths = [len(ep.labels) for ep in batch]
    n_seq, max_len = len(batch), max(lengths)
    valid = th.zeros((n_seq, max_len), dtype=th.bool)
    for j, n in enumerate(lengths):
        valid[j, :n] = True
    valid = valid.reshape(-1).to(device)
    idx = th.nonzero(valid).flatten()
    obs = {}
    for k in batch[0].obs:
        arr = np.concatenate([ep.obs[k] for ep in batch])
        obs[k] = th.as_tensor(arr.astype(np.float32) if arr.dtype == np.float16 else arr, device=device)
    obs = preprocess_obs(obs, policy.observation_space, normalize_images=policy.normalize_images)
    feats = policy.features_extractor(obs) if policy.share_features_extractor else None
    if feats is None:
        pi_f = policy.pi_features_extractor(obs)
        vf_f = policy.vf_features_extractor(obs)
    else:
        pi_f = vf_f = feats

    def padded(f: th.Tensor) -> th.Tensor:
        return f.new_zeros((n_seq * max_len, f.shape[1])).index_copy(0, idx, f)

    starts = th.zeros((n_seq, max_len), device=device)
    starts[:, 0] = 1.0
    starts = starts.reshape(-1)
    lstm = policy.lstm_actor
    zeros = th.zeros((lstm.num_layers, n_seq, lstm.hidden_size), device=device)
    latent_pi, _ = fast_process_sequence(padded(pi_f), (zeros, zeros), starts, lstm)
    if policy.lstm_critic is not None:
        latent_vf, _ = fast_process_sequence(padded(vf_f), (zeros, zeros), starts, policy.lstm_critic)
    elif policy.shared_lstm:
        latent_vf = latent_pi.detach()
    else:
        latent_vf = policy.critic(padded(vf_f))
    lstm_pi = latent_pi[idx]
    aux = None
    if getattr(policy, "aux_dim", 0) and isinstance(obs, dict):
        aux = policy.compute_aux_loss(obs, lstm_pi)
    latent_pi = policy.mlp_extractor.forward_actor(lstm_pi)
    latent_vf = policy.mlp_extractor.forward_critic(latent_vf[idx])
    logits = policy.action_net(latent_pi)
    values = policy.value_net(latent_vf).flatten()
    labels = th.as_tensor(np.concatenate([ep.labels for ep in batch]), device=device)
    returns = th.as_tensor(np.concatenate([ep.returns for ep in batch]), device=device)
    return logits, values, labels, returns, aux


class _Clock:
    """Calls a function and adds its wall time to ``seconds[key]``; ``steps[key]`` counts the
    work behind that time (added by the caller)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {"expert": 0.0, "dagger": 0.0, "train": 0.0}
        self.steps: dict[str, int] = {"expert": 0, "dagger": 0, "train": 0}

    def __call__(self, key: str, fn: Callable[..., Any], *args: Any) -> Any:
        start = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.seconds[key] += time.perf_counter() - start


def _n_steps(episodes: list[_Episode]) -> int:
    return sum(len(ep.labels) for ep in episodes)


def _train(
    policy: RecurrentActorCriticPolicy,
    data: list[_Episode],
    epochs: int,
    batch_episodes: int,
    optimizer: th.optim.Optimizer,
    value_coef: float,
    max_grad_norm: float,
    rng: np.random.Generator,
) -> list[float]:
    losses = []
    policy.set_training_mode(True)
    for _ in range(epochs):
        order = rng.permutation(len(data))
        epoch_losses = []
        for b in range(0, len(order), batch_episodes):
            batch = [data[k] for k in order[b : b + batch_episodes]]
            logits, values, labels, returns, aux = _sequence_outputs(policy, batch)
            ce = th.nn.functional.cross_entropy(logits, labels)
            loss = ce
            if aux is not None:
                loss = loss + policy.aux_coef * aux
            if value_coef > 0:
                loss = loss + value_coef * th.nn.functional.mse_loss(values, returns)
            optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), max_grad_norm)
            optimizer.step()
            epoch_losses.append(float(ce.detach()))
        losses.append(float(np.mean(epoch_losses)))
    policy.set_training_mode(False)
    return losses


def _accuracy(policy: RecurrentActorCriticPolicy, data: list[_Episode], batch_episodes: int) -> float:
    correct = total = 0
    with th.no_grad():
        for b in range(0, len(data), batch_episodes):
            logits, _, labels, _, _ = _sequence_outputs(policy, data[b : b + batch_episodes])
            correct += int((logits.argmax(dim=1) == labels).sum())
            total += int(labels.numel())
    return correct / max(total, 1)


@dataclass
class BCConfig:
    """The settings of :func:`behaviour_cloning` (everything but the model and the env factory).

    Attributes:
        n_episodes: Expert episodes of round 0.
        epochs: Passes over the dataset in round 0.
        dagger_iters: DAgger rounds after round 0.
        beta: Probability that the learner acts in a DAgger round.
        dagger_episodes: Episodes per DAgger round (default ``n_episodes``).
        batch_episodes: Episodes per gradient step.
        learning_rate: Adam learning rate of the cloning steps.
        value_coef: Weight of the critic's regression on discounted returns (0: actor only).
        max_grad_norm: Gradient-norm clip.
        expert_fn: ``expert_fn(env) -> expert`` (default :class:`sb3_egonav.agents.ShortestPathExpert`).
        seed: Seed of episodes, shuffling and mixing.
        verbose: 1 prints one line per round.
        n_workers: Processes that collect episodes (``> 1`` needs a picklable ``env_fn`` and
            ``expert_fn``, e.g. ``functools.partial`` of module-level functions). Every
            episode is seeded by its index, so the result does not depend on the count (up
            to the learner's arithmetic, in this process and in one-thread workers).
        dagger_epochs: Passes over the aggregated dataset per DAgger round (default ``epochs``).
        dagger_max_steps: Cut DAgger episodes after this many steps (default: the env's limit):
            a lost learner's long wandering adds many similar states for little gain.
        checkpoint_path: Save the model there (``model.save``) after every round, so a long
            cloning run that is interrupted keeps its last finished round.
        dagger_deterministic: In DAgger rounds the learner acts by its most likely action
            (default: sampled). A greedy policy's own failure modes (e.g. turning left and
            right in place), which sampling hides, then get expert labels.

    Raises:
        ValueError: On a bad count.
    """

    n_episodes: int
    epochs: int = 20
    dagger_iters: int = 0
    beta: float = 0.5
    dagger_episodes: int | None = None
    batch_episodes: int = 4
    learning_rate: float = 1e-3
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    expert_fn: Callable[[gym.Env], Any] | None = None
    seed: int = 0
    verbose: int = 0
    n_workers: int = 1
    dagger_epochs: int | None = None
    dagger_max_steps: int | None = None
    checkpoint_path: str | os.PathLike | None = None
    dagger_deterministic: bool = False

    def __post_init__(self) -> None:
        if (self.n_episodes < 1 or self.epochs < 1 or self.batch_episodes < 1 or self.dagger_iters < 0
                or self.n_workers < 1):
            raise ValueError(
                "n_episodes, epochs, batch_episodes and n_workers must be >= 1 and dagger_iters >= 0, "
                f"got {self.n_episodes}, {self.epochs}, {self.batch_episodes}, {self.n_workers}, "
                f"{self.dagger_iters}"
            )
        if self.dagger_epochs is not None and self.dagger_epochs < 1:
            raise ValueError(f"dagger_epochs must be >= 1, got {self.dagger_epochs}")
        if self.dagger_max_steps is not None and self.dagger_max_steps < 1:
            raise ValueError(f"dagger_max_steps must be >= 1, got {self.dagger_max_steps}")


def behaviour_cloning(model: RecurrentPPO, env_fn: Callable[[], gym.Env], *args: Any, **kwargs: Any) -> BCResult:
    """Warm-start ``model.policy`` by behaviour cloning (plus optional DAgger rounds).

    Args:
        model: A ``RecurrentPPO`` (or subclass) model; its policy is trained in place.
        env_fn: Builds one single env (same observation space as the model's), e.g.
            ``functools.partial(sb3_egonav.make_env, split="train", seed=0)``.
        *args: the fields of :class:`BCConfig` in order, or one :class:`BCConfig`.
        **kwargs: fields of :class:`BCConfig` (``n_episodes``, ``epochs``,
            ``dagger_iters``, ``beta``, ``seed``, ``n_workers``, ...).

    Returns:
        A :class:`BCResult`.

    Raises:
        ValueError: On a bad count, an env whose observation space differs from the model's,
            or a model that is not recurrent.
    """
    c = args[0] if len(args) == 1 and not kwargs and isinstance(args[0], BCConfig) else BCConfig(*args, **kwargs)
    n_episodes, epochs, dagger_iters, beta, seed = c.n_episodes, c.epochs, c.dagger_iters, c.beta, c.seed
    batch_episodes, value_coef, max_grad_norm, expert_fn = c.batch_episodes, c.value_coef, c.max_grad_norm, c.expert_fn
    n_workers, dagger_epochs, dagger_max_steps = c.n_workers, c.dagger_epochs, c.dagger_max_steps
    checkpoint_path, dagger_deterministic, verbose = c.checkpoint_path, c.dagger_deterministic, c.verbose
    policy = model.policy
    if not isinstance(policy, RecurrentActorCriticPolicy):
        raise ValueError("behaviour_cloning needs a recurrent (RecurrentPPO) policy")
    env = env_fn()
    try:
        if env.observation_space != policy.observation_space:
            raise ValueError(
                "env_fn's observation space differs from the model's: "
                f"{env.observation_space} vs {policy.observation_space}"
            )

        def collect(count: int, round_seed: int, learner: Any, mix: float) -> tuple[list[_Episode], list[float]]:
            return _collect_round(env_fn, count, n_workers, env=env, expert_fn=expert_fn, policy=learner, beta=mix,
                                  gamma=model.gamma, seed=round_seed,
                                  max_steps=dagger_max_steps if learner is not None else None,
                                  learner_deterministic=dagger_deterministic)

        rng = np.random.default_rng(seed)
        optimizer = th.optim.Adam(policy.parameters(), lr=c.learning_rate)
        clock = _Clock()
        data, succ = clock("expert", collect, n_episodes, seed, None, 0.0)
        expert_success = float(np.mean(succ)) if succ else float("nan")
        losses = clock("train", _train, policy, data, epochs, batch_episodes, optimizer, value_coef,
                       max_grad_norm, rng)
        clock.steps["expert"], clock.steps["train"] = _n_steps(data), epochs * _n_steps(data)
        if checkpoint_path is not None:
            model.save(checkpoint_path)
        if verbose:
            print(f"BC round 0: {len(data)} episodes, expert success {expert_success:.3f}, "
                  f"loss {losses[-1]:.3f}", flush=True)
        per_round = c.dagger_episodes or n_episodes
        mixed_success: list[float] = []
        for it in range(1, dagger_iters + 1):
            new, succ = clock("dagger", collect, per_round, seed + 100_003 * it, policy, beta)
            mixed_success.append(float(np.mean(succ)) if succ else float("nan"))
            data += new
            losses += clock("train", _train, policy, data, dagger_epochs or epochs, batch_episodes, optimizer,
                            value_coef, max_grad_norm, rng)
            clock.steps["dagger"] += _n_steps(new)
            clock.steps["train"] += (dagger_epochs or epochs) * _n_steps(data)
            if checkpoint_path is not None:
                model.save(checkpoint_path)
            if verbose:
                print(f"DAgger round {it}: {len(data)} episodes, success while mixing "
                      f"{mixed_success[-1]:.3f}, loss {losses[-1]:.3f}", flush=True)
        accuracy = _accuracy(policy, data, batch_episodes)
    finally:
        env.close()
    return BCResult(
        n_episodes=len(data),
        n_steps=_n_steps(data),
        losses=losses,
        accuracy=accuracy,
        expert_success=expert_success,
        mixed_success=mixed_success,
        seconds=clock.seconds,
        steps=clock.steps,
    )


def __getattr__(name: str) -> Any:
    if name == "collect_parallel":  # an implementation detail of behaviour_cloning(n_workers=...)
        return moved_name(__name__, name, __name__, "_collect_parallel")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
