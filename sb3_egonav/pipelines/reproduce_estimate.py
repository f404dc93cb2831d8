"""How long ``sb3-egonav reproduce`` takes at a size, from rates measured on the machine.

:func:`stage_work` counts what each stage of :func:`~sb3_egonav.pipelines.reproduce.reproduce`
does at a size: egomotion pairs collected, odometer pairs x epochs, expert and DAgger episodes,
cloning episodes x epochs, PPO steps, evaluation episodes. :func:`measure_rates` times a little
of each kind of work here, through the functions the stages call, with the size's camera, env
count and vector env (a few minutes on 2 cores); :func:`estimate` prices the one with the
other. ``sb3-egonav reproduce OUT --size full --estimate`` prints it without running a stage;
on a GPU machine, ``--device cuda`` measures that machine's rates.

The figures are linear extrapolations of the rates, and the rates leave out start-up costs
(each is the difference of two runs of different lengths). Two parts are bounds: DAgger
episodes are timed with an untrained learner, which runs to the step cap (an upper bound), and
an evaluation row lies between episodes as long as the expert's and episodes that all run to
the env's step limit.
"""

from __future__ import annotations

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
from sb3_egonav.odometry.dataset import SPLITS as DATA_SPLITS
from sb3_egonav.pipelines.collect import ENV_SPLIT_OF, collect_egomotion
from sb3_egonav.pipelines.reproduce import (
    _POLICIES,
    _SETTINGS,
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
from sb3_egonav.scenes import scene_ids

__all__ = ["EVAL_KINDS", "Rates", "StageWork", "estimate", "format_estimate", "measure_rates", "stage_work"]

#: How an evaluation row's steps are priced: a policy alone, with a learned odometer, with the
#: odometer refined by registration (``+gicp``), or the classic agent with an odometer.
EVAL_KINDS = ("policy", "odometer", "gicp", "classic")


@dataclass(frozen=True)
class StageWork:
    """One stage of the reproduction (named as in ``timings.json``) and its work, in units
    (``collect_pairs``, ``vo_pair_epochs``, ``expert_episodes``, ``dagger_episodes``,
    ``clone_episode_epochs``, ``ppo_steps``, ``ppo_steps_odometer``, ``eval_episodes:<kind>``)."""

    stage: str
    units: dict[str, float]


@dataclass(frozen=True)
class Rates:
    """Seconds per unit of work on one machine (evaluation: seconds per env step of each kind,
    the eval workers together), the expert's mean episode length and the env's step limit."""

    seconds_per: dict[str, float]
    expert_steps: float
    max_steps: int
    machine: str = ""
    probe_seconds: float = 0.0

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
    """The cloning's work at ``sz``: expert and DAgger episodes, and episode-epochs of training."""
    n, per_round = sz.bc_episodes, sz.dagger_episodes or sz.bc_episodes
    epochs = sz.bc_epochs * n + sum(sz.dagger_epochs * (n + i * per_round) for i in range(1, sz.dagger_iters + 1))
    return {"expert_episodes": n, "dagger_episodes": sz.dagger_iters * per_round, "clone_episode_epochs": epochs}


def stage_work(size: str | ReproduceSize, tables: Sequence[str] = TABLES, eval_episodes: int | None = None
               ) -> list[StageWork]:
    """The work of every stage of :func:`~sb3_egonav.pipelines.reproduce.reproduce` at ``size``.

    Raises:
        ValueError: an unknown size or table.
    """
    sz = _resolve_size(size)
    _check_tables(tables)
    train, val = _pairs(sz)
    work = [StageWork(f"odometer {s}", {"collect_pairs": train + val, "vo_pair_epochs": (train + val) * sz.vo_epochs})
            for s in _SETTINGS]
    needed = _needed_policies(tables, sz)
    for name, _preset, localization, _aux, _odo in _POLICIES:
        if name in needed:  # a policy warm-started from another one is not cloned
            ppo = "ppo_steps_odometer" if localization == "ego" else "ppo_steps"
            own = sz.for_policy(name)
            clone = _clone_work(own) if sz.parent(name) is None else {}
            work.append(StageWork(f"policy {name}", {**clone, ppo: own.ppo_timesteps}))
    episodes = sz.eval_episodes if eval_episodes is None else int(eval_episodes)
    for table in tables:
        for label, agent, _loc, odo, _extra in _rows(table, sz):
            work.append(StageWork(f"eval {table}: {label}", {f"eval_episodes:{_eval_kind(agent, odo)}": episodes}))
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
                lo, hi = _price(unit, amount, rates)
                low, high = low + lo, high + hi
        out.append((stage.stage, low, high))
    return out


def _price(unit: str, amount: float, rates: Rates) -> tuple[float, float]:
    """``(low, high)`` seconds of ``amount`` units: evaluation episodes from the expert's length
    to the step limit, any other unit at its one rate."""
    if unit.startswith("eval_episodes:"):
        per_step = rates.seconds_per[f"eval_step:{unit.partition(':')[2]}"]
        return amount * rates.expert_steps * per_step, amount * rates.max_steps * per_step
    cost = amount * rates.seconds_per[unit]
    return cost, cost


_UNIT_NAMES = {
    "collect_pairs": ("egomotion collection", "pairs", 1e3),
    "vo_pair_epochs": ("odometer training", "pair-epochs", 1e3),
    "expert_episodes": ("expert episodes", "episodes", 1.0),
    "dagger_episodes": ("DAgger episodes", "episodes", 1.0),
    "clone_episode_epochs": ("cloning", "episode-epochs", 1.0),
    "ppo_steps": ("PPO", "steps", 1e3),
    "ppo_steps_odometer": ("PPO, odometer in the loop", "steps", 1e3),
}


def _hours(low: float, high: float) -> str:
    same = abs(high - low) <= 1e-9 * max(high, 1.0)
    return f"{low / 3600:.2f}" if same else f"{low / 3600:.2f}-{high / 3600:.2f}"


def format_estimate(work: Sequence[StageWork], rates: Rates, size: str) -> str:
    """The estimate as Markdown: hours per stage (the rows of a table together), then per kind
    of work with its amount and measured rate, and the total."""
    rows = estimate(work, rates)
    stages: dict[str, list[float]] = {}
    for stage, low, high in rows:
        acc = stages.setdefault(stage.split(":")[0] if stage.startswith("eval") else stage, [0.0, 0.0])
        acc[0], acc[1] = acc[0] + low, acc[1] + high
    kinds: dict[str, list[float]] = {}
    for stage in work:
        for unit, amount in stage.units.items():
            if amount:
                kinds.setdefault(unit, [0.0])[0] += amount
    lines = [f"Expected time of `reproduce --size {size}` (rates measured in {rates.probe_seconds:.0f} s on "
             f"{rates.machine}):", "", "| stage | hours |", "|---|---|"]
    lines += [f"| {k} | {_hours(*v)} |" for k, v in stages.items()]
    total_low, total_high = sum(r[1] for r in rows), sum(r[2] for r in rows)
    lines += [f"| **total** | **{_hours(total_low, total_high)}** |", "",
              "| work | amount | measured rate | hours |", "|---|---|---|---|"]
    for unit, (amount,) in kinds.items():
        if unit.startswith("eval_episodes:"):
            kind = unit.partition(":")[2]
            per_step = rates.seconds_per[f"eval_step:{kind}"]
            span = _hours(*_price(unit, amount, rates))
            lines.append(f"| evaluation ({kind}) | {amount:,.0f} episodes | {per_step * 1e3:.2f} ms/step | {span} |")
        else:
            name, what, per = _UNIT_NAMES[unit]
            sec = rates.seconds_per[unit]
            rate = f"{sec * 1e3:.2f} ms/{what[:-1]}" if per > 1 else f"{sec:.2f} s/{what[:-1]}"
            lines.append(f"| {name} | {amount:,.0f} {what} | {rate} | {_hours(*_price(unit, amount, rates))} |")
    lines.append(f"\nEvaluation: from episodes of the expert's mean length ({rates.expert_steps:.0f} steps) to "
                 f"episodes that all run to the step limit ({rates.max_steps}).")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- measuring
def _difference(run: Callable[[int], float], n: int, units: Callable[[int], float]) -> float:
    """Seconds per unit from ``run(n)`` and ``run(3 n)`` (which return seconds): their difference
    over the difference of their ``units``, which leaves out what both pay once; the longer
    run's mean where the machine's noise makes the difference meaningless."""
    short, long = run(n), run(3 * n)
    extra = units(3 * n) - units(n)
    return (long - short) / extra if long > short else long / units(3 * n)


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


def _probe_collection(p: _Probe, pairs: int) -> None:
    """Seconds per egomotion pair (2 houses, ``pairs`` and 3x as many per house), then the
    small val splits the odometer probe validates on."""

    def run(n: int) -> float:
        start = time.perf_counter()
        collect_egomotion(p.root / f"ego{n}", p.preset, "train", pairs_per_scene=n, scenes=2, n_workers=p.n_workers,
                          progress=False, **p.env_kwargs)
        return time.perf_counter() - start

    p.seconds["collect_pairs"] = _difference(run, pairs, lambda n: 2.0 * n)
    for split in ("val-seen", "val-unseen"):
        collect_egomotion(p.root / f"ego{3 * pairs}", p.preset, split, pairs_per_scene=max(4, pairs // 2), scenes=1,
                          n_workers=1, progress=False, **p.env_kwargs)


def _probe_odometer(p: _Probe, pairs: int) -> None:
    """Seconds per pair and epoch of the odometer's training (its val pairs counted as pairs):
    runs of one and of three epochs."""
    data = p.root / f"ego{3 * pairs}"
    n_pairs = 2 * 3 * pairs + 2 * max(4, pairs // 2)

    def run(epochs: int) -> float:
        start = time.perf_counter()
        train_odometer(data, p.root / f"vo{epochs}.pt", model="paper", epochs=epochs, seed=0, progress=False,
                       device=p.device, **dict(p.size.vo_kwargs))
        return time.perf_counter() - start

    p.seconds["vo_pair_epochs"] = _difference(run, 1, lambda epochs: float(epochs * n_pairs))
    p.odometer = p.root / "vo3.pt"
    _finish_odometer(p.odometer, p.size)  # priced in the loop as the reproduction uses it


def _policy_kwargs(p: _Probe) -> dict[str, Any]:
    sz = p.size
    return dict(preset=p.preset, n_envs=sz.ppo_envs or sz.n_envs, vec_env_cls=sz.vec_env, workers=sz.ppo_workers,
                eval_freq=0, checkpoint_freq=0, progress=False, device=p.device, env_kwargs=p.env_kwargs, seed=0)


def _probe_cloning(p: _Probe, episodes: int) -> None:
    """Seconds per expert episode, DAgger episode (an untrained learner: to the step cap) and
    cloning episode-epoch: cloning with one DAgger round, at ``episodes`` and 3x as many."""
    sz, runs = p.size, {}
    bc = {"epochs": 1, "dagger_iters": 1, "dagger_epochs": 1, "beta": sz.dagger_beta,
          "dagger_max_steps": sz.dagger_max_steps, "batch_episodes": 16, "n_workers": sz.n_envs}
    for n in (episodes, 3 * episodes):
        out = p.root / f"bc{n}"
        train_policy(localization="gt", total_timesteps=0, warm_start_bc_episodes=n, out_dir=out,
                     bc_kwargs={**bc, "dagger_episodes": n}, **_policy_kwargs(p))
        runs[n] = json.loads((out / "bc.json").read_text())
    short, long = runs[episodes], runs[3 * episodes]
    extra = {"expert": 2 * episodes, "dagger": 2 * episodes, "train": 3 * 2 * episodes}  # 1 + 2 episode-epochs
    for key, unit in (("expert", "expert_episodes"), ("dagger", "dagger_episodes"), ("train", "clone_episode_epochs")):
        diff = long["seconds"][key] - short["seconds"][key]
        p.seconds[unit] = diff / extra[key] if diff > 0 else long["seconds"][key] / (3 * extra[key] / 2)
    p.policy = p.root / f"bc{3 * episodes}" / "final_model.zip"


def _probe_ppo(p: _Probe, rollouts: int) -> None:
    """PPO seconds per env step, with GT and with the probe's odometer in the loop, from the
    second of ``rollouts`` rollouts on."""
    sz = p.size
    steps = rollouts * 128 * (sz.ppo_envs or sz.n_envs)
    for unit, extra in (("ppo_steps", {"localization": "gt"}),
                        ("ppo_steps_odometer", {"localization": "ego", "odometer": str(p.odometer),
                                                "vec_localization": sz.vec_localization})):
        clock = _RolloutClock()
        train_policy(total_timesteps=steps, out_dir=p.root / unit, extra_callbacks=[clock], **extra, **_policy_kwargs(p))
        p.seconds[unit] = clock.seconds / max(clock.steps, 1)


def _probe_evaluation(p: _Probe, episodes: int) -> None:
    """Seconds per evaluation step of each kind, ``n_workers`` processes together (in-process
    runs of 1 and ``1 + episodes`` episodes, cut at 100 steps; their difference), and the
    expert's mean episode length."""
    expert = evaluate("expert", preset=p.preset, split="val", n_episodes=2 * episodes, n_workers=1, progress=False,
                      env_kwargs=p.env_kwargs)
    p.seconds["_expert_steps"] = sum(len(r.actions) for r in expert.records) / len(expert.records)
    cases = {"policy": (str(p.policy), "gt", None), "odometer": (str(p.policy), "ego", str(p.odometer)),
             "gicp": (str(p.policy), "ego", f"{p.odometer}+gicp"), "classic": ("classic", "ego", str(p.odometer))}
    for kind, (agent, localization, odometer) in cases.items():
        done = []
        for n in (1, 1 + episodes):
            start = time.perf_counter()
            res = evaluate(agent, preset=p.preset, split="val", localization=localization, odometer=odometer,
                           n_episodes=n, n_workers=1, progress=False, device=p.device,
                           env_kwargs={**p.env_kwargs, "max_episode_steps": 100})
            done.append((time.perf_counter() - start, sum(len(r.actions) for r in res.records)))
        (t1, s1), (t2, s2) = done
        per_step = (t2 - t1) / (s2 - s1) if t2 > t1 and s2 > s1 else t2 / s2
        p.seconds[f"eval_step:{kind}"] = per_step / max(1, min(p.n_workers, os.cpu_count() or 1))


def measure_rates(size: str | ReproduceSize = "full", preset: str = "noisy", n_workers: int = 2,
                  device: str = "auto", work_dir: str | Path | None = None, scale: float = 1.0) -> Rates:
    """Measure the rates of every kind of work of ``reproduce`` at ``size`` on this machine.

    Args:
        size: a size name or :class:`~sb3_egonav.pipelines.reproduce.ReproduceSize` (its camera,
            envs, vector env and cloning settings are what is timed).
        preset: the env preset the probes run in (``noisy``, the costlier of the two tables').
        n_workers: the evaluation and collection worker processes of the run to estimate.
        device: torch device of the training and evaluation probes.
        work_dir: where the probes write (default: a temporary folder, removed after).
        scale: multiplies every probe's length (more is steadier, and slower).
    """
    sz = _resolve_size(size)
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="sb3_egonav_estimate_") as tmp:
        p = _Probe(sz, Path(work_dir or tmp), preset, int(n_workers), device)
        _probe_collection(p, max(8, round(60 * scale)))
        _probe_odometer(p, max(8, round(60 * scale)))
        _probe_cloning(p, max(2, round(4 * scale)))
        _probe_ppo(p, max(3, round(3 * scale)))
        _probe_evaluation(p, max(2, round(3 * scale)))
    expert_steps = p.seconds.pop("_expert_steps")
    machine = f"{platform.node() or 'this machine'}, {os.cpu_count()} cores, device {device}"
    return Rates(p.seconds, expert_steps, resolve_config(preset).max_episode_steps, machine,
                 time.perf_counter() - start)
