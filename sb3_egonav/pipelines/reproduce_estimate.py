"""How long ``sb3-egonav reproduce`` takes at a size, from rates measured on the machine.

:func:`stage_work` counts what each stage of :func:`~sb3_egonav.pipelines.reproduce.reproduce`
does at a size, in the preset it runs in: egomotion pairs collected, odometer pairs x epochs,
expert and DAgger episodes, cloning episodes x epochs, PPO steps, evaluation episodes.
:func:`measure_rates` times a little of each kind of work here in each of those presets (their
noise models cost differently), through the functions the stages call, with the size's camera,
env count and vector env (a few minutes on 2 cores); :func:`estimate` prices the one with the
other. ``sb3-egonav reproduce OUT --size full --estimate`` prints it without running a stage;
on a GPU machine, ``--device cuda`` measures that machine's rates.

The figures are linear extrapolations of the rates, and the rates leave out start-up costs
(each is the difference of two runs of different sizes, after a warm-up run that pays what the
process pays once). Episodes are priced by the step, plus a played episode's own cost (its
reset, its goal): an expert episode at the expert's mean length, while a DAgger episode (and its
share of the cloning epochs) and an evaluation episode are bounds, from the expert's length to
the DAgger step cap or the env's step limit. The steps and the episodes of the agents are told
apart by playing the same episodes cut at two step caps, a probe's policy kept from stopping:
a barely trained one stops within a few steps, and its resets would otherwise be priced as
steps. The expert's and DAgger's episodes are timed in the cloning's own collection (its worker
processes copying every observation and sending it back, dearer a step than an evaluation's),
with the probe's cloned policy as the DAgger learner, in the houses the cloning runs in (the
size's ``train_split``); the rows in those they are evaluated in, in one process, divided among
the evaluation's workers (which share nothing but the cores). The train houses are larger, so
there the expert's episodes are longer and its steps dearer. PPO is timed from a cloned policy, as the
stages train it: a policy that stops at random resets its env every few steps, and resets cost
more than steps.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_egonav.envs.config import resolve_config
from sb3_egonav.evaluation.evaluate import evaluate
from sb3_egonav.make import make_env
from sb3_egonav.odometry.dataset import SPLITS as DATA_SPLITS
from sb3_egonav.pipelines.bc import _collect_round
from sb3_egonav.pipelines.collect import ENV_SPLIT_OF, collect_egomotion
from sb3_egonav.pipelines.reproduce import (
    _ODOMETER_PRESET,
    _POLICIES,
    _SETTINGS,
    _TABLE_PRESET,
    TABLES,
    ReproduceSize,
    _check_tables,
    _finish_odometer,
    _needed_policies,
    _resolve_size,
    _rows,
)
from sb3_egonav.pipelines.train_odometer import train_odometer
from sb3_egonav.pipelines.train_policy import train_policy
from sb3_egonav.rollout.models import load_sb3_model
from sb3_egonav.scenes import scene_ids

__all__ = ["EVAL_KINDS", "PRESETS", "Rates", "StageWork", "estimate", "format_estimate", "measure_rates", "stage_work"]

#: How an evaluation row's steps are priced: a policy alone, with a learned odometer, with the
#: odometer refined by registration (``+gicp``), or the classic agent with an odometer.
EVAL_KINDS = ("policy", "odometer", "gicp", "classic")
#: The presets the reproduction's stages run in (the noiseless table's and the noisy one's).
PRESETS = tuple(dict.fromkeys((*_TABLE_PRESET.values(), *_ODOMETER_PRESET.values())))


@dataclass(frozen=True)
class StageWork:
    """One stage of the reproduction (named as in ``timings.json``), the env preset it runs in,
    and its work, in units (``collect_pairs``, ``vo_pair_epochs``, ``expert_episodes``,
    ``dagger_episodes``, ``clone_expert_episode_epochs``, ``clone_dagger_episode_epochs``,
    ``ppo_steps``, ``ppo_steps_odometer``, ``eval_episodes:<kind>``); ``dagger_max_steps`` is
    the DAgger episodes' step cap (``None``: the env's step limit)."""

    stage: str
    units: dict[str, float]
    preset: str = "noisy"
    dagger_max_steps: int | None = None


@dataclass(frozen=True)
class Rates:
    """Seconds per unit of work on one machine, keyed ``<rate>@<preset>`` (the rates:
    ``collect_pairs``, ``vo_pair_epochs``, ``expert_step``, ``dagger_step``,
    ``clone_step_epoch``, ``ppo_steps``, ``ppo_steps_odometer``, and ``eval_step:<kind>``, the
    eval workers together; per played episode besides its steps: ``expert_episode``,
    ``dagger_episode`` and ``eval_episode:<kind>``), and per preset the expert's mean episode length in the houses the
    cloning runs in (``expert_steps``) and in those the rows are evaluated in
    (``eval_expert_steps``; ``None``: the same), and the env's step limit."""

    seconds_per: dict[str, float]
    expert_steps: dict[str, float]
    max_steps: dict[str, int]
    machine: str = ""
    probe_seconds: float = 0.0
    eval_expert_steps: dict[str, float] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.expert_steps, dict) and isinstance(self.max_steps, dict)
                and set(self.expert_steps) == set(self.max_steps)):
            raise ValueError("expert_steps and max_steps must map the same presets to numbers (rates from before "
                             f"the per-preset rates: measure them again), got {self.expert_steps!r} and "
                             f"{self.max_steps!r}")
        if self.eval_expert_steps is not None and set(self.eval_expert_steps) != set(self.expert_steps):
            raise ValueError(f"eval_expert_steps must map the presets of expert_steps, got {self.eval_expert_steps!r}")

    @property
    def eval_lengths(self) -> dict[str, float]:
        """The expert's mean episode length per preset in the evaluation houses."""
        return self.eval_expert_steps or self.expert_steps

    def rate(self, name: str, preset: str) -> float:
        """Seconds per unit of ``name`` in ``preset``.

        Raises:
            KeyError: no such rate was measured (naming it).
        """
        key = f"{name}@{preset}"
        if key not in self.seconds_per:
            raise KeyError(f"no rate {key!r} was measured (have: {', '.join(sorted(self.seconds_per))})")
        return self.seconds_per[key]

    def to_json(self) -> str:
        """The rates as JSON (for :meth:`from_json`: measure on one machine, estimate anywhere)."""
        return json.dumps(self.__dict__, indent=2)

    @classmethod
    def from_json(cls, text: str) -> Rates:
        """Rates written by :meth:`to_json`."""
        return cls(**json.loads(text))


def _pairs(size: ReproduceSize) -> tuple[int, int]:
    """Train and val egomotion pairs of one setting's dataset."""
    houses = {s: len(scene_ids(ENV_SPLIT_OF[s], size.vo_scenes)) for s in DATA_SPLITS}
    val = size.val_pairs_per_scene * (houses["val-seen"] + houses["val-unseen"])
    return size.pairs_per_scene * houses["train"], val


def _eval_kind(agent: str, odometer: str | None) -> str:
    if agent == "classic":
        return "classic"
    if odometer is None:
        return "policy"
    return "gicp" if odometer.endswith("+gicp") else "odometer"


def _clone_work(sz: ReproduceSize) -> dict[str, float]:
    """The cloning's work at ``sz``: expert and DAgger episodes, and the episode-epochs of
    training on each (every round trains on all the episodes so far)."""
    n, per_round, rounds = sz.bc_episodes, sz.dagger_episodes or sz.bc_episodes, range(1, sz.dagger_iters + 1)
    return {"expert_episodes": n, "dagger_episodes": sz.dagger_iters * per_round,
            "clone_expert_episode_epochs": sz.bc_epochs * n + sz.dagger_epochs * n * sz.dagger_iters,
            "clone_dagger_episode_epochs": sum(sz.dagger_epochs * i * per_round for i in rounds)}


def stage_work(size: str | ReproduceSize, tables: Sequence[str] = TABLES, eval_episodes: int | None = None
               ) -> list[StageWork]:
    """The work of every stage of :func:`~sb3_egonav.pipelines.reproduce.reproduce` at ``size``.

    Raises:
        ValueError: an unknown size or table.
    """
    sz = _resolve_size(size)
    _check_tables(tables)
    train, val = _pairs(sz)
    work = [StageWork(f"odometer {s}", {"collect_pairs": train + val, "vo_pair_epochs": (train + val) * sz.vo_epochs},
                      _ODOMETER_PRESET[s]) for s in _SETTINGS]
    needed = _needed_policies(tables, sz)
    for name, preset, localization, _aux, _odo in _POLICIES:
        if name in needed:  # a policy warm-started from another one is not cloned
            ppo = "ppo_steps_odometer" if localization == "ego" else "ppo_steps"
            own = sz.for_policy(name)
            clone = _clone_work(own) if sz.parent(name) is None else {}
            work.append(StageWork(f"policy {name}", {**clone, ppo: own.ppo_timesteps}, preset, own.dagger_max_steps))
    episodes = sz.eval_episodes if eval_episodes is None else int(eval_episodes)
    for table in tables:
        for label, agent, _loc, odo, _extra in _rows(table, sz):
            work.append(StageWork(f"eval {table}: {label}", {f"eval_episodes:{_eval_kind(agent, odo)}": episodes},
                                  _TABLE_PRESET[table]))
    return work


def estimate(work: Sequence[StageWork], rates: Rates) -> list[tuple[str, float, float]]:
    """``(stage, low seconds, high seconds)`` of every stage: its units priced by ``rates``
    (equal bounds, but for evaluation rows: episodes of the expert's length to the step limit).

    Raises:
        KeyError: ``rates`` has no price for a unit the work needs.
    """
    out = []
    for stage in work:
        low = high = 0.0
        for unit, amount in stage.units.items():
            if amount:
                lo, hi = _price(unit, amount, stage, rates)
                low, high = low + lo, high + hi
        out.append((stage.stage, low, high))
    return out


#: The per-step rate that prices each unit counted in episodes (evaluation: ``eval_step:<kind>``).
_STEP_RATES = {"expert_episodes": "expert_step", "dagger_episodes": "dagger_step",
               "clone_expert_episode_epochs": "clone_step_epoch", "clone_dagger_episode_epochs": "clone_step_epoch"}


def _rate_name(unit: str) -> str:
    """The rate that prices ``unit``: a per-step rate for a unit counted in episodes, else its own."""
    if unit.startswith("eval_episodes:"):
        return f"eval_step:{unit.partition(':')[2]}"
    return _STEP_RATES.get(unit, unit)


def _episode_lengths(unit: str, stage: StageWork, rates: Rates) -> tuple[float, float]:
    """The shortest and longest episode ``unit`` stands for in ``stage`` (1 and 1 for a unit
    that is not an episode)."""
    if stage.preset not in rates.expert_steps:
        raise KeyError(f"no rates were measured in preset {stage.preset!r} (have: {', '.join(rates.expert_steps)})")
    expert, limit = rates.expert_steps[stage.preset], rates.max_steps[stage.preset]
    cap = limit if stage.dagger_max_steps is None else min(stage.dagger_max_steps, limit)
    if unit.startswith("eval_episodes:"):
        return rates.eval_lengths[stage.preset], limit
    if unit in ("dagger_episodes", "clone_dagger_episode_epochs"):
        return min(expert, cap), cap  # a DAgger episode is cut at the cap
    return (expert, expert) if unit in _STEP_RATES else (1.0, 1.0)


#: The per-episode rate of each unit of played episodes (the cloning's epochs replay no env).
_EPISODE_COSTS = {"expert_episodes": "expert_episode", "dagger_episodes": "dagger_episode"}


def _episode_rate_name(unit: str) -> str | None:
    """The rate of one episode's own cost (reset, goal) for a unit of played episodes, else ``None``."""
    if unit.startswith("eval_episodes:"):
        return f"eval_episode:{unit.partition(':')[2]}"
    return _EPISODE_COSTS.get(unit)


def _price(unit: str, amount: float, stage: StageWork, rates: Rates) -> tuple[float, float]:
    """``(low, high)`` seconds of ``amount`` units of ``stage``: episodes by the step, from the
    shortest to the longest they stand for, plus each played episode's own cost; any other
    unit at its one rate."""
    shortest, longest = _episode_lengths(unit, stage, rates)
    per = rates.rate(_rate_name(unit), stage.preset)
    episode = _episode_rate_name(unit)
    fixed = 0.0 if episode is None else rates.rate(episode, stage.preset)
    return amount * (shortest * per + fixed), amount * (longest * per + fixed)


_UNIT_NAMES = {  # unit: (name, what one unit is, whether its rate is per step)
    "collect_pairs": ("egomotion collection", "pairs", False),
    "vo_pair_epochs": ("odometer training", "pair-epochs", False),
    "expert_episodes": ("expert episodes", "episodes", True),
    "dagger_episodes": ("DAgger episodes", "episodes", True),
    "clone_expert_episode_epochs": ("cloning, expert episodes", "episode-epochs", True),
    "clone_dagger_episode_epochs": ("cloning, DAgger episodes", "episode-epochs", True),
    "ppo_steps": ("PPO", "steps", False),
    "ppo_steps_odometer": ("PPO, odometer in the loop", "steps", False),
}


def _hours(low: float, high: float) -> str:
    same = abs(high - low) <= 1e-9 * max(high, 1.0)
    return f"{low / 3600:.2f}" if same else f"{low / 3600:.2f}-{high / 3600:.2f}"


def _per(seconds: float, what: str) -> str:
    return f"{seconds * 1e3:.2f} ms/{what}" if seconds < 1 else f"{seconds:.2f} s/{what}"


def _kind_rows(work: Sequence[StageWork], rates: Rates) -> list[str]:
    """One Markdown row per kind of work and preset: the amount, the measured rate, the hours."""
    kinds: dict[tuple[str, str], list[float]] = {}
    for stage in work:
        for unit, amount in stage.units.items():
            if amount:
                acc = kinds.setdefault((unit, stage.preset), [0.0, 0.0, 0.0])
                lo, hi = _price(unit, amount, stage, rates)
                acc[0], acc[1], acc[2] = acc[0] + amount, acc[1] + lo, acc[2] + hi
    lines = []
    for (unit, preset), (amount, low, high) in kinds.items():
        if unit.startswith("eval_episodes:"):
            name, what, per_step = f"evaluation ({unit.partition(':')[2]})", "episodes", True
        else:
            name, what, per_step = _UNIT_NAMES[unit]
        one = "step" if per_step else what[:-1]
        rate = _per(rates.rate(_rate_name(unit), preset), one)
        episode = _episode_rate_name(unit)
        if episode is not None:
            rate += f" + {_per(rates.rate(episode, preset), 'episode')}"
        lines.append(f"| {name} | {preset} | {amount:,.0f} {what} | {rate} | {_hours(low, high)} |")
    return lines


def format_estimate(work: Sequence[StageWork], rates: Rates, size: str) -> str:
    """The estimate as Markdown: hours per stage (the rows of a table together), then per kind
    of work and preset with its amount and measured rate, and the total."""
    rows = estimate(work, rates)
    stages: dict[str, list[float]] = {}
    for stage, low, high in rows:
        acc = stages.setdefault(stage.split(":")[0] if stage.startswith("eval") else stage, [0.0, 0.0])
        acc[0], acc[1] = acc[0] + low, acc[1] + high
    lines = [f"Expected time of `reproduce --size {size}` (rates measured in {rates.probe_seconds:.0f} s on "
             f"{rates.machine}):", "", "| stage | hours |", "|---|---|"]
    lines += [f"| {k} | {_hours(*v)} |" for k, v in stages.items()]
    total_low, total_high = sum(r[1] for r in rows), sum(r[2] for r in rows)
    lines += [f"| **total** | **{_hours(total_low, total_high)}** |", "",
              "| work | preset | amount | measured rate | hours |", "|---|---|---|---|---|"]
    lines += _kind_rows(work, rates)
    lengths = ", ".join(f"{rates.expert_steps[p]:.0f} in {p}" for p in sorted(rates.expert_steps))
    eval_lengths = ", ".join(f"{rates.eval_lengths[p]:.0f} in {p}" for p in sorted(rates.eval_lengths))
    lines.append(f"\nEpisodes by the step: the expert's mean length in the cloning's houses ({lengths}) and "
                 f"in the evaluation's ({eval_lengths}); DAgger episodes up to their step cap and evaluation "
                 "episodes up to the env's step limit, each played episode with its own cost besides.")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- measuring
def _marginal(run: Callable[[int, str], tuple[float, float]], short: int, long: int) -> float:
    """Seconds per unit of work from ``run(short, "short")`` and ``run(long, "long")``, which
    return ``(seconds, units done)``: the difference of their times over that of their units,
    which leaves out what both pay once. A first ``run(short, "warm")``, not counted, pays what
    the process pays once (imports, the first pass of a network), which would otherwise fall on
    the shorter run only. Where the machine's noise makes the difference meaningless, the
    longer run's mean."""
    run(short, "warm")
    (t1, u1), (t2, u2) = run(short, "short"), run(long, "long")
    return (t2 - t1) / (u2 - u1) if t2 > t1 and u2 > u1 else t2 / max(u2, 1.0)


class _RolloutClock(BaseCallback):
    """Times PPO from its second rollout (the first one pays the start-up) to its end."""

    def __init__(self) -> None:
        super().__init__()
        self.rollouts, self.start, self.seconds, self.steps = 0, 0.0, 0.0, 0

    def _on_rollout_start(self) -> None:
        self.rollouts += 1
        if self.rollouts == 2:
            self.start, self.steps = time.perf_counter(), -int(self.model.num_timesteps)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.seconds, self.steps = time.perf_counter() - self.start, self.steps + int(self.model.num_timesteps)


@dataclass
class _Probe:
    """What the probes share: the size, where they write, and the machine's settings."""

    size: ReproduceSize
    root: Path
    preset: str
    n_workers: int
    device: str
    odometer: Path | None = None
    policy: Path | None = None
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return {"width": self.size.resolution, "height": self.size.resolution}


_VAL_PAIRS = 8  # per val split of the probes' datasets: the odometer probe validates on them


def _probe_collection(p: _Probe, pairs: int) -> None:
    """Seconds per egomotion pair (2 houses, ``pairs`` and 3x as many per house), each dataset
    with the same small val splits, which the odometer probe validates on."""

    def run(n: int, name: str) -> tuple[float, float]:
        start = time.perf_counter()
        collect_egomotion(p.root / f"ego_{name}", p.preset, "train", pairs_per_scene=n, scenes=2,
                          n_workers=p.n_workers, progress=False, **p.env_kwargs)
        return time.perf_counter() - start, 2.0 * n

    p.seconds["collect_pairs"] = _marginal(run, pairs, 3 * pairs)
    for name in ("short", "long"):
        for split in ("val-seen", "val-unseen"):
            collect_egomotion(p.root / f"ego_{name}", p.preset, split, pairs_per_scene=_VAL_PAIRS, scenes=1,
                              n_workers=1, progress=False, **p.env_kwargs)


def _probe_odometer(p: _Probe, pairs: int, epochs: int) -> None:
    """Seconds per pair and epoch of the odometer's training (its val pairs counted as pairs):
    ``epochs`` epochs on each of the collection probe's two datasets, whose difference leaves
    out what every epoch pays once (its validation, its checkpoint), which a small dataset's
    epoch would otherwise mostly be."""

    def run(n: int, name: str) -> tuple[float, float]:
        data = p.root / ("ego_long" if name == "long" else "ego_short")
        start = time.perf_counter()
        train_odometer(data, p.root / f"vo_{name}.pt", model="paper", epochs=epochs, seed=0, progress=False,
                       device=p.device, **dict(p.size.vo_kwargs))
        return time.perf_counter() - start, float(epochs * (2 * n + 2 * _VAL_PAIRS))

    p.seconds["vo_pair_epochs"] = _marginal(run, pairs, 3 * pairs)
    p.odometer = p.root / "vo_long.pt"
    _finish_odometer(p.odometer, p.size)  # priced in the loop as the reproduction uses it


def _policy_kwargs(p: _Probe) -> dict[str, Any]:
    sz = p.size
    return dict(preset=p.preset, n_envs=sz.ppo_envs or sz.n_envs, vec_env_cls=sz.vec_env, workers=sz.ppo_workers,
                eval_freq=0, checkpoint_freq=0, progress=False, device=p.device, env_kwargs=p.env_kwargs, seed=0)


def _probe_cloning(p: _Probe, episodes: int, epochs: int) -> None:
    """Seconds per cloning step-epoch: cloning ``episodes`` and 3x as many expert episodes for
    ``epochs`` epochs, the difference of their training times over that of their step-epochs
    (``bc.json``). The expert's and DAgger's episodes are priced by :func:`_probe_cloning_rollouts`
    (a short probe's DAgger learner, let stop, stops within a few steps, unlike a cloned one)."""
    bc = {"epochs": epochs, "dagger_iters": 0, "batch_episodes": 16, "n_workers": p.size.n_envs}

    def run(n: int, name: str) -> tuple[float, float]:
        out = p.root / f"bc_{name}"
        train_policy(localization="gt", total_timesteps=0, warm_start_bc_episodes=n, out_dir=out, bc_kwargs=bc,
                     **_policy_kwargs(p))
        result = json.loads((out / "bc.json").read_text())
        return result["seconds"]["train"], float(result["steps"]["train"])

    p.seconds["clone_step_epoch"] = _marginal(run, episodes, 3 * episodes)
    p.policy = p.root / "bc_long" / "final_model.zip"


def _probe_ppo(p: _Probe, rollouts: int) -> None:
    """PPO seconds per env step, with GT and with the probe's odometer in the loop, from the
    second of ``rollouts`` rollouts on, started from the cloning probe's policy."""
    sz = p.size
    steps = rollouts * 128 * (sz.ppo_envs or sz.n_envs)
    for unit, extra in (("ppo_steps", {"localization": "gt"}),
                        ("ppo_steps_odometer", {"localization": "ego", "odometer": str(p.odometer),
                                                "vec_localization": sz.vec_localization})):
        clock = _RolloutClock()
        train_policy(total_timesteps=steps, out_dir=p.root / unit, extra_callbacks=[clock], init_from=p.policy,
                     **extra, **_policy_kwargs(p))
        p.seconds[unit] = clock.seconds / max(clock.steps, 1)


#: The step caps of the evaluation probe's runs: the same episodes cut at each, so that the
#: difference of their times is steps alone.
_SHORT_CAP, _LONG_CAP = 25, 100
#: A stopping radius no probe policy reaches: its episodes run to the cap, as a trained policy's
#: would, instead of ending at a barely trained one's early STOP (the cost of an episode
#: divided over a few steps would price every step as dear as a reset).
_NO_STOP = 1e-3


def _episode_and_step(run: Callable[[int, int], tuple[float, float, float]], few: int, many: int,
                      warm: bool = True) -> tuple[float, float]:
    """Seconds per episode and per step from ``run(n_episodes, cap) -> (seconds, episodes,
    steps)``: after a warm-up (unless ``warm`` is false), ``few`` and ``many`` episodes cut at
    the short cap, then the latter at the long cap. The last two differ in steps only (the
    step's price), the first two also in episodes (what is left is the episode's: the reset,
    the goal's distance field). What every run pays once is left out. Where the machine's noise
    makes a difference meaningless, the longest run's mean step and no episode cost."""
    if warm:
        run(few, _SHORT_CAP)
    (t1, e1, s1), (t2, e2, s2) = run(few, _SHORT_CAP), run(many, _SHORT_CAP)
    t3, _e3, s3 = run(many, _LONG_CAP)
    if not (t3 > t2 and s3 > s2):
        return 0.0, t3 / max(s3, 1.0)
    step = (t3 - t2) / (s3 - s2)
    return max(0.0, (t2 - t1 - step * (s2 - s1)) / max(e2 - e1, 1.0)), step


def _probe_cloning_rollouts(p: _Probe, episodes: int) -> None:
    """Seconds per expert step, and per DAgger step and episode, in the cloning's own collection:
    its ``n_envs`` fresh worker processes (what they pay once left out by differences of runs),
    every observation copied and sent back (with one, this process), in the size's train split. The expert plays whole
    episodes (``4x`` and ``12x episodes`` of them): its episode's own cost is in the step's
    price, at the expert's own mean length. The DAgger learner is the cloning probe's policy
    kept from stopping, its actions taken at the size's ``dagger_beta``, its episodes cut at two
    step caps (:func:`_episode_and_step`). The expert's mean episode length is that of its
    longest run: the episodes the cloning starts with (the cloning's houses are sampled per
    episode, while an episode file lists its houses one after another)."""
    sz = p.size
    env_fn = functools.partial(make_env, p.preset, sz.train_split, seed=10_000, localization="gt", **p.env_kwargs)
    learner = load_sb3_model(p.policy, device="cpu").policy
    learner.stop_within = _NO_STOP

    def run(n: int, cap: int | None, policy: Any = None) -> tuple[float, float, float]:
        start = time.perf_counter()
        played, _ = _collect_round(env_fn, n, sz.n_envs, policy=policy, beta=sz.dagger_beta if policy else 0.0,
                                   seed=0, max_steps=cap)
        return time.perf_counter() - start, float(len(played)), float(sum(len(e.labels) for e in played))

    def expert(n: int, _name: str) -> tuple[float, float]:
        seconds, played, steps = run(n, None)
        p.seconds["_expert_steps"] = steps / played  # the cloning's first episodes, as its run plays them
        return seconds, steps

    p.seconds["expert_step"] = _marginal(expert, 4 * episodes, 12 * episodes)
    p.seconds["expert_episode"] = 0.0
    p.seconds["dagger_episode"], p.seconds["dagger_step"] = _episode_and_step(
        lambda n, cap: run(n, cap, learner), 2 * episodes, 8 * episodes, warm=False)


def _eval_expert_length(p: _Probe, episodes: int) -> float:
    """The expert's mean episode length over the rows' episodes (the size's first
    ``eval_episodes`` of its evaluation split): its steps per geodesic metre in the first
    ``episodes`` of them, times the rows' mean geodesic distance. An episode file lists its houses
    one after another, so the first few episodes are one house's, not the rows' mean."""
    split = p.size.eval_split
    expert = evaluate("expert", preset=p.preset, split=split, n_episodes=episodes, n_workers=1, progress=False,
                      env_kwargs=p.env_kwargs)
    env = make_env(p.preset, split, **p.env_kwargs)
    try:
        listed = env.unwrapped.episodes
    finally:
        env.close()
    played = listed[:len(expert.records)]
    rows = listed[:p.size.eval_episodes] if p.size.eval_episodes else listed
    per_metre = sum(len(r.actions) for r in expert.records) / sum(e.geodesic_distance for e in played)
    return per_metre * sum(e.geodesic_distance for e in rows) / len(rows)


def _probe_evaluation(p: _Probe, episodes: int) -> None:
    """Seconds per evaluation step and per episode of each kind (in-process runs,
    :func:`_episode_and_step`, a policy kept from stopping), divided among ``n_workers``
    processes, in the size's evaluation split, and the expert's mean episode length in the
    rows' episodes (:func:`_eval_expert_length`)."""
    evaluation = p.size.eval_split
    p.seconds["_eval_expert_steps"] = _eval_expert_length(p, 10 * episodes)
    policy, odometer_path = str(p.policy), str(p.odometer)
    cases = {"policy": (policy, "gt", None), "odometer": (policy, "ego", odometer_path),
             "gicp": (policy, "ego", f"{odometer_path}+gicp"), "classic": ("classic", "ego", odometer_path)}
    workers = max(1, min(p.n_workers, os.cpu_count() or 1))
    for kind, (agent, localization, odometer) in cases.items():

        def run(n: int, cap: int, agent: str = agent, localization: str = localization,
                odometer: str | None = odometer) -> tuple[float, float, float]:
            start = time.perf_counter()
            res = evaluate(agent, preset=p.preset, split=evaluation, localization=localization, odometer=odometer,
                           n_episodes=n, n_workers=1, progress=False, device=p.device,
                           stop_within=None if agent == "classic" else _NO_STOP,
                           env_kwargs={**p.env_kwargs, "max_episode_steps": cap})
            return time.perf_counter() - start, float(len(res.records)), float(sum(len(r.actions) for r in res.records))

        per_episode, per_step = _episode_and_step(run, 1, 1 + episodes)
        p.seconds[f"eval_step:{kind}"], p.seconds[f"eval_episode:{kind}"] = per_step / workers, per_episode / workers


def measure_rates(size: str | ReproduceSize = "full", presets: str | Sequence[str] = PRESETS, n_workers: int = 2,
                  device: str = "auto", work_dir: str | Path | None = None, scale: float = 1.0) -> Rates:
    """Measure the rates of every kind of work of ``reproduce`` at ``size`` on this machine.

    Args:
        size: a size name or :class:`~sb3_egonav.pipelines.reproduce.ReproduceSize` (its camera,
            envs, vector env and cloning settings are what is timed).
        presets: the env presets to time each kind of work in (default: both tables'; the
            presets of :func:`stage_work`'s stages are the ones its estimate needs).
        n_workers: the evaluation and collection worker processes of the run to estimate.
        device: torch device of the training and evaluation probes.
        work_dir: where the probes write (default: a temporary folder, removed after).
        scale: multiplies every probe's length (more is steadier, and slower).

    Raises:
        ValueError: a ``scale`` that is not positive, or an unknown preset.
    """
    sz = _resolve_size(size)
    presets = [presets] if isinstance(presets, str) else list(presets)
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    limits = {preset: resolve_config(preset).max_episode_steps for preset in presets}  # an unknown one: now
    start = time.perf_counter()
    seconds, expert_steps, eval_expert_steps = {}, {}, {}
    pairs = max(8, round(200 * scale))
    with tempfile.TemporaryDirectory(prefix="sb3_egonav_estimate_") as tmp:
        odometer: tuple[float, Path] | None = None
        for preset in presets:
            p = _Probe(sz, Path(work_dir or tmp) / preset, preset, int(n_workers), device)
            _probe_collection(p, pairs)
            if odometer is None:  # the same network on the same arrays whatever the preset: timed once
                _probe_odometer(p, pairs, max(2, round(10 * scale)))
                odometer = p.seconds["vo_pair_epochs"], p.odometer
            p.seconds["vo_pair_epochs"], p.odometer = odometer
            _probe_cloning(p, max(2, round(8 * scale)), max(1, round(3 * scale)))
            _probe_cloning_rollouts(p, max(2, round(3 * scale)))
            _probe_ppo(p, max(3, round(3 * scale)))
            _probe_evaluation(p, max(2, round(3 * scale)))
            expert_steps[preset] = p.seconds.pop("_expert_steps")
            eval_expert_steps[preset] = p.seconds.pop("_eval_expert_steps")
            seconds.update({f"{k}@{preset}": v for k, v in p.seconds.items()})
    machine = f"{platform.node() or 'this machine'}, {os.cpu_count()} cores, device {device}"
    return Rates(seconds, expert_steps, limits, machine, time.perf_counter() - start, eval_expert_steps)
