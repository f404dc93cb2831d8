"""Train a PointNav navigation policy with recurrent PPO (the paper's agent variants).

:func:`train_policy` builds ``n_envs`` envs in subprocesses (:func:`sb3_egonav.make_vec_env`),
a :class:`~sb3_egonav.policies.fast_recurrent.FastRecurrentPPO` (or
:class:`~sb3_egonav.policies.aux_ppo.AuxLossRecurrentPPO` with ``aux``) with the paper's PPO
hyper-parameters, optionally warm-starts it by behaviour cloning, and trains with a progress bar,
periodic evaluation on ``val`` episodes (success, SPL, SoftSPL, distance to goal in TensorBoard),
checkpoints, and resume from the last checkpoint. The command line is
``sb3-egonav train-policy --help``.

Files under ``out_dir``: ``config.json``, ``checkpoints/model_<steps>_steps.zip``,
``best_model.zip`` (best evaluation SPL), ``final_model.zip``, ``tb/`` (TensorBoard),
``evaluations.jsonl``.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import KW_ONLY, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback

from sb3_egonav.evaluation import evaluate
from sb3_egonav.make import make_env, make_vec_env
from sb3_egonav.networks import resolve_device
from sb3_egonav.pipelines.bc import behaviour_cloning
from sb3_egonav.policies.aux_ppo import AUX_KINDS, AuxLossRecurrentPPO
from sb3_egonav.policies.fast_recurrent import FastRecurrentPPO
from sb3_egonav.policies.hyperparams import paper_ppo_kwargs
from sb3_egonav.policies.policies import EgoNavLstmPolicy
from sb3_egonav.pretrained import resolve_spec
from sb3_egonav.wrappers.localization import LOCALIZATION_KINDS

__all__ = [
    "train_policy",
    "TrainPolicyConfig",
    "build_model",
    "warm_start",
    "callbacks",
    "NavEvalCallback",
    "CriticWarmupCallback",
    "latest_checkpoint",
    "LOCALIZATIONS",
]

#: Valid ``localization`` values.
LOCALIZATIONS = LOCALIZATION_KINDS
_CKPT_RE = re.compile(r"model_(\d+)_steps\.zip$")


def latest_checkpoint(checkpoint_dir: str | Path) -> Path | None:
    """The ``model_<steps>_steps.zip`` with the most steps in ``checkpoint_dir`` (or None)."""
    d = Path(checkpoint_dir)
    if not d.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in d.iterdir() if (m := _CKPT_RE.search(p.name))]
    return max(found)[1] if found else None


def actor_modules(policy: Any) -> list[th.nn.Module]:
    """The modules that decide the actions of a (recurrent) actor-critic policy.

    The features extractor, the actor's LSTM (if any), the policy branch of the MLP extractor
    and the action head; the critic's own LSTM, value branch and value head are left out.
    """
    # SB3 keeps the actor's extractor as ``pi_features_extractor`` (the shared one when shared)
    mods = [getattr(policy, "pi_features_extractor", policy.features_extractor)]
    if getattr(policy, "lstm_actor", None) is not None:
        mods.append(policy.lstm_actor)
    return mods + [policy.mlp_extractor.policy_net, policy.action_net]


class CriticWarmupCallback(BaseCallback):
    """Freeze the actor for the first ``warmup_steps`` env steps of PPO; only the critic learns.

    A policy warm-started by behaviour cloning (or taken from another run) comes with a critic
    fitted to someone else's returns; PPO's first updates then follow advantages that are mostly
    the critic's error and can undo the cloned behaviour. With the actor's parameters frozen
    (``requires_grad`` off, so they get no gradient and Adam leaves them alone) the critic first
    learns the returns of the policy as it is, then both train as usual. The learning-rate and
    clip schedules run over the whole training unchanged; a resumed run past the warm-up does
    not freeze.

    Args:
        warmup_steps: Env steps (all envs together, ``model.num_timesteps``) with the actor frozen.
        verbose: 1 prints when the actor is released.
    """

    def __init__(self, warmup_steps: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        if int(warmup_steps) < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {warmup_steps}")
        self.warmup_steps = int(warmup_steps)
        self.frozen = False

    def _set_frozen(self, frozen: bool) -> None:
        for module in actor_modules(self.model.policy):
            for param in module.parameters():
                param.requires_grad_(not frozen)
        self.frozen = frozen

    def _on_training_start(self) -> None:
        if self.model.num_timesteps < self.warmup_steps:
            self._set_frozen(True)

    def _on_step(self) -> bool:
        if self.frozen and self.model.num_timesteps >= self.warmup_steps:
            self._set_frozen(False)
            if self.verbose:
                print(f"critic warm-up done at {self.model.num_timesteps} steps: the actor trains too")
        return True

    def _on_training_end(self) -> None:
        if self.frozen:
            self._set_frozen(False)


class NavEvalCallback(BaseCallback):
    """Every ``eval_freq`` steps, evaluate on ``val`` episodes and log navigation metrics.

    Logs ``eval/success``, ``eval/spl``, ``eval/softspl``, ``eval/distance_to_goal`` (TensorBoard
    through the model's logger), appends a line to ``evaluations.jsonl`` and saves
    ``best_model.zip`` when SPL improves.

    Args:
        eval_fn: ``eval_fn(model) -> {metric: mean}``.
        eval_freq: Period in environment steps (all envs together).
        out_dir: Where ``best_model.zip`` and ``evaluations.jsonl`` go (None: nowhere).
    """

    METRICS = ("success", "spl", "softspl", "distance_to_goal")

    def __init__(
        self,
        eval_fn: Callable[[Any], Mapping[str, float]],
        eval_freq: int,
        out_dir: str | Path | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if eval_freq < 1:
            raise ValueError(f"eval_freq must be >= 1, got {eval_freq}")
        self.eval_fn = eval_fn
        self.eval_freq = int(eval_freq)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.best_spl = -np.inf
        self.last_result: dict[str, float] = {}
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.eval_freq
            self.run_eval()
        return True

    def run_eval(self) -> dict[str, float]:
        """Evaluate now, log, and save the best model; returns the metric means."""
        result = {k: float(v) for k, v in self.eval_fn(self.model).items()}
        self.last_result = result
        for k in self.METRICS:
            if k in result:
                self.logger.record(f"eval/{k}", result[k])
        self.logger.dump(self.num_timesteps)
        if self.verbose:
            print(f"eval @ {self.num_timesteps}: " + ", ".join(f"{k} {v:.3f}" for k, v in result.items()))
        if self.out_dir is not None:
            with open(self.out_dir / "evaluations.jsonl", "a") as f:
                f.write(json.dumps({"timesteps": int(self.num_timesteps), **result}) + "\n")
            if result.get("spl", -np.inf) > self.best_spl:
                self.best_spl = result["spl"]
                self.model.save(self.out_dir / "best_model.zip")
        return result


def _make_eval_fn(
    preset: str,
    localization: str,
    odometer: Any,
    n_episodes: int,
    env_kwargs: Mapping[str, Any],
    split: str,
    seed: int,
) -> Callable[[Any], dict[str, float]]:
    def eval_fn(model: Any) -> dict[str, float]:
        res = evaluate(
            model,
            preset=preset,
            split=split,
            localization=localization,
            odometer=odometer,
            n_episodes=n_episodes,
            seed=seed,
            progress=False,
            env_kwargs=dict(env_kwargs),
            record_shortest_path=False,
            n_boot=1,
        )
        return {k: res.mean(k) for k in NavEvalCallback.METRICS if k in res.aggregate}

    return eval_fn


@dataclass
class TrainPolicyConfig:
    """What :func:`train_policy` trains: the env, the agent variant, PPO and the run's files.

    Attributes:
        localization: ``"gt"``, ``"none"``, ``"dead_reckoning"`` or ``"ego"`` (frozen odometer in
            the env wrapper, as the paper).
        preset: Env preset (``habitat2019``, ``noisy``, ``challenge2020``, ``challenge2021``).
        total_timesteps: Environment steps in total (a resumed run trains only the remainder).
        n_envs: Envs in subprocesses.
        odometer: For ``"ego"``: a checkpoint path or ``"pretrained:<name>"`` (picklable).
        aux: ``None``, or ``"goal"``/``"ego"`` for the aux-loss baselines (use with
            ``localization="none"``).
        warm_start_bc_episodes: Expert episodes of behaviour cloning before PPO (0: none).
        seed: Seed of envs, network and BC.
        out_dir: Output folder (default ``runs/<variant>_<preset>_s<seed>``).
        eval_freq: Evaluation period in env steps (<= 0: no periodic evaluation).
        eval_episodes: ``eval_split`` episodes per evaluation.
        resume: Continue from the latest checkpoint in ``out_dir/checkpoints`` if any.
        progress: Show a progress bar.
        device: Torch device (``"auto"``: GPU when available).
        env_kwargs: Extra :func:`sb3_egonav.make_env` overrides (``width``, ``height``, ...).
        split: Training episode split.
        eval_split: Evaluation episode split.
        checkpoint_freq: Checkpoint period in env steps (<= 0: none).
        policy: Policy class or registered name.
        policy_kwargs: Policy keyword arguments.
        aux_coef: Auxiliary loss weight (with ``aux``).
        bc_kwargs: Extra :func:`~sb3_egonav.pipelines.bc.behaviour_cloning` arguments.
        fast: Use the fast recurrent training path (False: sb3-contrib's ``RecurrentPPO``).
        vec_env_cls: ``"subproc"``, ``"dummy"`` or ``"batched"`` (several envs per worker
            process, see :class:`~sb3_egonav.envs.batched.BatchedVecEnv`).
        workers: With ``"batched"``: worker processes, dividing ``n_envs`` (default: the cores).
        verbose: SB3 verbosity.
        init_from: A saved model (``.zip``) or ``"pretrained:<name>"`` whose policy weights
            initialise the new policy (same observation and action spaces and architecture),
            e.g. a GT-localization policy to adapt to ego-localization with a few DAgger rounds.
        critic_warmup_steps: PPO env steps during which only the critic learns (the actor is
            frozen, see :class:`CriticWarmupCallback`); for fine-tuning a cloned or
            ``init_from`` policy.
        ray_address: With ``vec_env_cls="ray"``: the Ray cluster to join (``"HOST:PORT"`` or
            ``"auto"``; default: a local Ray instance).
        vec_localization: Localize all envs at once in the training process (one batched odometer
            call per vector step, :class:`~sb3_egonav.wrappers.vec_localization.VecLocalization`)
            instead of one odometer per env in the env workers; the call runs on the model's
            ``update_threads`` (it too runs while the workers wait).
        ppo_kwargs: Overrides of :func:`~sb3_egonav.policies.paper_ppo_kwargs` / other
            ``RecurrentPPO`` arguments.
        extra_callbacks: SB3 callbacks run after the run's own (:func:`callbacks`), e.g. to log
            or time the training.

    Raises:
        ValueError: On an unknown localization/aux, bad counts, or ``"ego"`` without odometer.
    """

    localization: str = "gt"
    preset: str = "habitat2019"
    total_timesteps: int = 1_000_000
    n_envs: int = 2
    odometer: str | Path | None = None
    aux: str | None = None
    warm_start_bc_episodes: int = 0
    seed: int = 0
    out_dir: str | Path | None = None
    eval_freq: int = 50_000
    eval_episodes: int = 20
    resume: bool = True
    progress: bool = True
    device: str = "auto"
    env_kwargs: Mapping[str, Any] | None = None
    _: KW_ONLY
    split: str = "train"
    eval_split: str = "val"
    checkpoint_freq: int = 100_000
    policy: str | type = EgoNavLstmPolicy
    policy_kwargs: Mapping[str, Any] | None = None
    aux_coef: float = 0.5
    bc_kwargs: Mapping[str, Any] | None = None
    fast: bool = True
    vec_env_cls: str = "subproc"
    workers: int | None = None
    verbose: int = 0
    init_from: str | Path | None = None
    critic_warmup_steps: int = 0
    ray_address: str | None = None
    vec_localization: bool = False
    ppo_kwargs: Mapping[str, Any] = field(default_factory=dict)
    extra_callbacks: Sequence[BaseCallback] = ()

    def __post_init__(self) -> None:
        if self.localization not in LOCALIZATIONS:
            raise ValueError(
                f"unknown localization {self.localization!r}; valid choices: {', '.join(LOCALIZATIONS)}"
            )
        if self.aux is not None and self.aux not in AUX_KINDS:
            raise ValueError(f"unknown aux {self.aux!r}; valid choices: None, {', '.join(AUX_KINDS)}")
        if self.localization == "ego" and self.odometer is None:
            raise ValueError("localization='ego' needs an odometer (checkpoint path or 'pretrained:<name>')")
        if (
            self.total_timesteps < 0
            or (self.total_timesteps == 0 and self.warm_start_bc_episodes == 0)
            or self.n_envs < 1
            or self.warm_start_bc_episodes < 0
            or self.eval_episodes < 1
            or self.critic_warmup_steps < 0
        ):
            raise ValueError(
                "n_envs and eval_episodes must be >= 1, warm_start_bc_episodes and critic_warmup_steps >= 0, "
                "and total_timesteps >= 1 (or 0 for a behaviour-cloning-only policy)"
            )
        if (self.policy_kwargs or {}).get("stop_within") is not None and self.warm_start_bc_episodes > 0:
            raise ValueError("a policy with a stopping rule (policy_kwargs stop_within) cannot be cloned from the "
                             "expert, whose STOPs the rule may forbid: clone without it, then fine-tune with "
                             "init_from")
        self.env_kwargs = dict(self.env_kwargs or {})

    @property
    def variant(self) -> str:
        """The agent variant: the localization, or ``aux-<kind>``."""
        return self.localization if self.aux is None else f"aux-{self.aux}"

    @property
    def run_dir(self) -> Path:
        """The run's folder."""
        if self.out_dir is not None:
            return Path(self.out_dir)
        return Path("runs") / f"{self.variant}_{self.preset}_s{self.seed}"

    @property
    def env_args(self) -> dict[str, Any]:
        """:func:`~sb3_egonav.make_env` arguments besides preset, split and seed."""
        return dict(localization=self.localization, odometer=self.odometer, privileged=self.aux, **self.env_kwargs)

    def summary(self) -> dict[str, Any]:
        """The settings written to ``config.json`` (JSON values)."""
        return dict(
            localization=self.localization, preset=self.preset, total_timesteps=int(self.total_timesteps),
            n_envs=self.n_envs, odometer=None if self.odometer is None else str(self.odometer), aux=self.aux,
            warm_start_bc_episodes=self.warm_start_bc_episodes, seed=self.seed, env_kwargs=self.env_kwargs,
            split=self.split, eval_split=self.eval_split, fast=self.fast,
            init_from=None if self.init_from is None else str(self.init_from),
            critic_warmup_steps=int(self.critic_warmup_steps), vec_env_cls=self.vec_env_cls,
            workers=self.workers, vec_localization=self.vec_localization,
            ppo_kwargs={k: repr(v) for k, v in self.ppo_kwargs.items()},
            policy_kwargs={k: repr(v) for k, v in (self.policy_kwargs or {}).items()},
        )


def train_policy(*args: Any, **kwargs: Any) -> Path:
    """Train a recurrent PPO navigation policy; returns the path of ``final_model.zip``.

    Takes the fields of :class:`TrainPolicyConfig` (any further keyword is a ``RecurrentPPO``
    argument, collected into ``ppo_kwargs``), or one :class:`TrainPolicyConfig`. Steps: write
    ``config.json``, build the vector env, build or resume the model (:func:`build_model`),
    warm-start it (:func:`warm_start`), then train with the run's callbacks (:func:`callbacks`)
    and save ``final_model.zip``.

    Raises:
        ValueError: On an unknown localization/aux, bad counts, or ``"ego"`` without odometer.
    """
    if len(args) == 1 and not kwargs and isinstance(args[0], TrainPolicyConfig):
        cfg = args[0]
    else:
        names = {f.name for f in fields(TrainPolicyConfig)}
        ppo = {**kwargs.pop("ppo_kwargs", {}), **{k: kwargs.pop(k) for k in list(kwargs) if k not in names}}
        cfg = TrainPolicyConfig(*args, **kwargs, ppo_kwargs=ppo)
    resolve_device(cfg.device)  # a GPU that is not there: an error before any worker starts
    out = cfg.run_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.summary(), indent=2))
    ray = {"ray_address": cfg.ray_address} if cfg.ray_address is not None else {}
    vec_env = make_vec_env(cfg.n_envs, cfg.preset, cfg.split, seed=cfg.seed, vec_env_cls=cfg.vec_env_cls,
                           workers=cfg.workers, vec_localization=cfg.vec_localization, **ray, **cfg.env_args)
    try:
        model, resumed = build_model(cfg, vec_env)
        if cfg.vec_localization:  # the batched odometer also runs while the env workers wait
            vec_env.threads = getattr(model, "update_threads", None)
        if not resumed:
            warm_start(cfg, model)
        remaining = int(cfg.total_timesteps) - int(model.num_timesteps)
        if remaining > 0:
            model.learn(remaining, callback=CallbackList(callbacks(cfg)), reset_num_timesteps=not resumed,
                        progress_bar=cfg.progress, tb_log_name=cfg.variant)
        final = out / "final_model.zip"
        model.save(final)
    finally:
        vec_env.close()
    return final


def build_model(cfg: TrainPolicyConfig, vec_env: Any) -> tuple[RecurrentPPO, bool]:
    """The model: resumed from the latest checkpoint (``True``), or new with the paper's PPO
    hyper-parameters and ``cfg.ppo_kwargs`` (``False``)."""
    algo: type[RecurrentPPO] = FastRecurrentPPO if cfg.fast else RecurrentPPO
    extra: dict[str, Any] = {}
    if cfg.aux is not None:
        algo, extra = AuxLossRecurrentPPO, {"aux": cfg.aux, "aux_coef": cfg.aux_coef}
    tb = str(cfg.run_dir / "tb")
    last = latest_checkpoint(cfg.run_dir / "checkpoints") if cfg.resume else None
    if last is not None:
        model = algo.load(last, env=vec_env, device=cfg.device, tensorboard_log=tb)
        if cfg.verbose:
            print(f"resuming from {last} at {model.num_timesteps} steps")
        return model, True
    kwargs = {**paper_ppo_kwargs(cfg.n_envs, cfg.ppo_kwargs.get("n_steps", 128)), **cfg.ppo_kwargs}
    model = algo(cfg.policy, vec_env, seed=cfg.seed, device=cfg.device, tensorboard_log=tb,
                 policy_kwargs=dict(cfg.policy_kwargs or {}), verbose=cfg.verbose, **extra, **kwargs)
    if cfg.init_from is not None:
        _init_policy(model, cfg.init_from)
        if cfg.verbose:
            print(f"policy initialised from {cfg.init_from}")
    return model, False


def warm_start(cfg: TrainPolicyConfig, model: RecurrentPPO) -> None:
    """Behaviour cloning of ``cfg.warm_start_bc_episodes`` expert episodes (if any); the cloned
    model is kept as ``bc_model.zip`` and its figures in ``bc.json``."""
    if cfg.warm_start_bc_episodes <= 0:
        return
    out = cfg.run_dir
    # a partial of a module-level function: picklable for parallel collection
    env_fn = functools.partial(make_env, cfg.preset, cfg.split, seed=cfg.seed + 10_000, **cfg.env_args)
    bc_args = {"checkpoint_path": out / "bc_model.zip", **dict(cfg.bc_kwargs or {})}
    result = behaviour_cloning(model, env_fn, cfg.warm_start_bc_episodes, seed=cfg.seed, verbose=cfg.verbose,
                               **bc_args)
    (out / "bc.json").write_text(json.dumps(result.__dict__, indent=2))
    model.save(out / "bc_model.zip")  # the warm start alone, kept for comparison


def callbacks(cfg: TrainPolicyConfig) -> list[BaseCallback]:
    """The run's callbacks: critic warm-up, checkpoints, periodic evaluation (as configured),
    then ``cfg.extra_callbacks``."""
    out: list[BaseCallback] = []
    if cfg.critic_warmup_steps > 0:
        out.append(CriticWarmupCallback(cfg.critic_warmup_steps, verbose=cfg.verbose))
    if cfg.checkpoint_freq > 0:
        out.append(CheckpointCallback(max(cfg.checkpoint_freq // cfg.n_envs, 1), str(cfg.run_dir / "checkpoints"),
                                      name_prefix="model"))
    if cfg.eval_freq > 0:
        eval_fn = _make_eval_fn(cfg.preset, cfg.localization, cfg.odometer, cfg.eval_episodes, cfg.env_kwargs,
                                cfg.eval_split, cfg.seed)
        out.append(NavEvalCallback(eval_fn, cfg.eval_freq, cfg.run_dir, verbose=cfg.verbose))
    return out + list(cfg.extra_callbacks)


def _init_policy(model: RecurrentPPO, source: str | Path) -> None:
    """Copy the policy weights of a saved model into ``model`` (clear errors on a mismatch)."""

    path = resolve_spec(source, kind="policy")
    if not path.is_file():
        raise FileNotFoundError(f"init_from: no saved model at {path}")
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        data, params, _ = load_from_zip_file(path, device=model.device)
    except Exception as exc:  # a corrupted or foreign file
        raise ValueError(f"init_from: {path} is not a readable SB3 model ({exc})") from exc
    if data is not None:
        for key in ("observation_space", "action_space"):
            theirs, ours = data.get(key), getattr(model, key)
            if theirs is not None and theirs != ours:
                raise ValueError(f"init_from: {path} has {key} {theirs}, the new model {ours}")
    state = (params or {}).get("policy")
    if state is None:
        raise ValueError(f"init_from: {path} holds no policy weights")
    try:
        model.policy.load_state_dict(state)
    except RuntimeError as exc:
        raise ValueError(f"init_from: {path} has another policy architecture ({exc})") from exc
