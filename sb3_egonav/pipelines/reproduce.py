"""Reproduce the paper's two results tables (noiseless and noisy actuation) on our houses.

``sb3-egonav reproduce OUT [--size quick|full]`` runs every stage in order and skips the stages
whose artifacts already exist in ``OUT``, so an interrupted run resumes where it stopped:

1. egomotion datasets (noiseless ``habitat2019`` and ``noisy``) and one odometer for each;
2. policies (recurrent policies cloned from the shortest-path expert with DAgger rounds, then,
   at the ``full`` size, fine-tuned with PPO, the first steps training only the critic):
   GT-localization, ego-localization (the noiseless odometer in the loop while training),
   no-localization, aux-loss-goal and aux-loss-ego in
   ``habitat2019``; GT-localization, no-localization and ego-localization (with the noisy
   odometer) re-trained in ``noisy``;
3. evaluation of every row on the same ``val`` episodes and seeds, written as Markdown and CSV
   tables, per-episode JSON lines and figures.

How the rows are made (the paper trains most of them for 2.5 billion frames; here the
learned agents share one recipe, sized by ``--size``):

* noiseless: no-localization, aux-loss-goal, aux-loss-ego, ego-localization and
  GT-localization (own policies); dead-reckoning (the GT-localization policy with dead
  reckoning swapped in); classic (mapping + planning localized by the noiseless odometer).
* noisy: no-localization (old = noiseless policy / re-trained); estimated localization (old
  = the noiseless ego-localization policy, + old odometer; old policy + re-trained odometer, the
  hot-swap; re-trained odometer + re-trained policy; dead-reckoning; classic with the re-trained
  odometer); GT-localization (old / re-trained).
* beyond the paper, in both tables: the ego-localization policy with its odometer's estimate
  refined by registering the two depth frames (GICP, odometer ``"<checkpoint>+gicp"``).

With ``backend="ray"`` (``reproduce --ray [ADDRESS]``) the evaluation rows and the egomotion
collection run on ``n_workers`` Ray actors, on this machine or a cluster (the same tables); the
training stages run in this process, as with the local backend. On a cluster ``out_dir`` must be
an absolute path on a filesystem every node sees: the actors write the egomotion shards there
and read the policies and odometers from it. Resuming works the same with either backend.

``quick`` finishes in about an hour on 2 CPU cores; ``full`` is the recipe at a size where the
numbers settle (several days on 2 cores, a few hours on a GPU machine).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from sb3_egonav.agents.classic import ClassicAgent
from sb3_egonav.evaluation.evaluate import BACKENDS, evaluate
from sb3_egonav.evaluation.records import format_table, read_records
from sb3_egonav.pipelines.collect import collect_splits
from sb3_egonav.tasks.splits import get_navgrid

__all__ = ["ReproduceSize", "SIZES", "TABLES", "reproduce"]


@dataclass(frozen=True)
class ReproduceSize:
    """How much data and training each stage gets."""

    pairs_per_scene: int
    val_pairs_per_scene: int
    vo_epochs: int
    bc_episodes: int
    dagger_iters: int
    ppo_timesteps: int
    eval_episodes: int
    bc_epochs: int = 6
    dagger_episodes: int | None = None  # per DAgger round (None: bc_episodes)
    dagger_epochs: int = 2
    dagger_beta: float = 0.8
    dagger_max_steps: int | None = None
    resolution: int = 64
    n_envs: int = 2
    vo_scenes: int | None = None  # houses per split for the VO data (None: all)
    # PPO after cloning: steps with the actor frozen first, then these RecurrentPPO overrides
    critic_warmup_steps: int = 0
    ppo_overrides: tuple[tuple[str, Any], ...] = ()
    train_split: str = "train"
    eval_split: str = "val"


SIZES = {
    # behaviour cloning + DAgger only (no PPO): the most navigation per CPU minute
    "quick": ReproduceSize(pairs_per_scene=250, val_pairs_per_scene=40, vo_epochs=8, bc_episodes=400,
                           dagger_iters=2, dagger_episodes=200, ppo_timesteps=0, eval_episodes=100,
                           bc_epochs=5, dagger_max_steps=300),
    # a few minutes: checks that every stage runs (numbers meaningless)
    "smoke": ReproduceSize(pairs_per_scene=24, val_pairs_per_scene=8, vo_epochs=1, bc_episodes=3,
                           dagger_iters=1, dagger_episodes=2, ppo_timesteps=256, eval_episodes=2,
                           resolution=40, vo_scenes=2, train_split="tiny", eval_split="tiny",
                           bc_epochs=1, dagger_epochs=1),
    # the bundled gt_policy's recipe (cloning, then PPO with a critic warm-up), longer
    "full": ReproduceSize(pairs_per_scene=1000, val_pairs_per_scene=150, vo_epochs=30, bc_episodes=2000,
                          dagger_iters=4, dagger_episodes=800, ppo_timesteps=2_000_000, eval_episodes=994,
                          dagger_max_steps=300, critic_warmup_steps=30_000,
                          ppo_overrides=(("learning_rate", 3e-5), ("clip_range", 0.1), ("ent_coef", 0.0))),
}

# (name, preset, localization, aux, odometer setting used while training)
_POLICIES = (
    ("gt", "habitat2019", "gt", None, None),
    ("ego", "habitat2019", "ego", None, "noiseless"),
    ("none", "habitat2019", "none", None, None),
    ("aux_goal", "habitat2019", "none", "goal", None),
    ("aux_ego", "habitat2019", "none", "ego", None),
    ("gt_noisy", "noisy", "gt", None, None),
    ("none_noisy", "noisy", "none", None, None),
    ("ego_noisy", "noisy", "ego", None, "noisy"),
)

# table -> [(row label, policy or "classic", localization, odometer setting, extra env kwargs)]
_ROWS = {
    "noiseless": [
        ("no-localization", "none", "none", None, {}),
        ("aux-loss-goal", "aux_goal", "none", None, {"privileged": "goal"}),
        ("aux-loss-ego", "aux_ego", "none", None, {"privileged": "ego"}),
        ("dead-reckoning", "gt", "dead_reckoning", None, {}),
        ("classic (mapping + planning, VO)", "classic", "ego", "noiseless", {"expose_pose": True}),
        ("ego-localization", "ego", "ego", "noiseless", {}),
        ("ego-localization, odometer refined by depth registration (beyond the paper)", "ego", "ego",
         "noiseless+gicp", {}),
        ("GT-localization", "gt", "gt", None, {}),
    ],
    "noisy": [
        ("no-localization, old policy", "none", "none", None, {}),
        ("no-localization, re-trained policy", "none_noisy", "none", None, {}),
        ("estimated, old policy + old odometer", "ego", "ego", "noiseless", {}),
        ("estimated, old policy + re-trained odometer (hot-swap)", "ego", "ego", "noisy", {}),
        ("estimated, re-trained odometer + policy", "ego_noisy", "ego", "noisy", {}),
        ("estimated, old policy + re-trained odometer refined by depth registration (beyond the paper)",
         "ego", "ego", "noisy+gicp", {}),
        ("estimated, dead-reckoning", "gt", "dead_reckoning", None, {}),
        ("estimated, classic (re-trained odometer)", "classic", "ego", "noisy", {"expose_pose": True}),
        ("GT-localization, old policy", "gt", "gt", None, {}),
        ("GT-localization, re-trained policy", "gt_noisy", "gt", None, {}),
    ],
}
#: The tables :func:`reproduce` can make.
TABLES = tuple(_ROWS)
_TABLE_PRESET = {"noiseless": "habitat2019", "noisy": "noisy"}
_ODOMETER_PRESET = {"noiseless": "habitat2019", "noisy": "noisy"}


def _log(msg: str) -> None:
    print(f"[reproduce {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _odometer(out: Path, setting: str, size: ReproduceSize, progress: bool, workers: dict[str, Any]) -> Path:
    """The odometer of ``setting``, its dataset collected first (``workers``: the collection's
    ``n_workers`` and backend)."""
    from sb3_egonav.pipelines.train_odometer import train_odometer

    ckpt = out / "odometers" / f"{setting}.pt"
    if ckpt.exists() and not (ckpt.parent / f"{setting}.pt.train_state").exists():
        return ckpt
    data = out / "egomotion" / setting
    _log(f"egomotion dataset ({setting}) -> {data}")
    extra = {} if size.vo_scenes is None else {"scenes": size.vo_scenes}
    collect_splits(data, preset=_ODOMETER_PRESET[setting], pairs_per_scene=size.pairs_per_scene,
                   val_pairs_per_scene=size.val_pairs_per_scene, seed=0, width=size.resolution,
                   height=size.resolution, progress=progress, **workers, **extra)
    _log(f"training the {setting} odometer -> {ckpt}")
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    train_odometer(data, ckpt, model="paper", epochs=size.vo_epochs, seed=0, progress=progress,
                   log_dir=out / "tb" / f"odometer_{setting}")
    state = ckpt.parent / f"{setting}.pt.train_state"
    if state.exists():
        state.unlink()
    return ckpt


def _odometer_spec(odometers: dict[str, Path], setting: str | None) -> str | None:
    """The ``odometer`` argument of a row: a checkpoint path, optionally ``+gicp`` refined."""
    if setting is None:
        return None
    name, plus, refine = setting.partition("+")
    return str(odometers[name]) + (plus + refine if plus else "")


def _policy(out: Path, spec: tuple, size: ReproduceSize, odometers: dict[str, Path], progress: bool) -> Path:
    from sb3_egonav.pipelines.train_policy import train_policy

    name, preset, localization, aux, odo = spec
    final = out / "policies" / name / "final_model.zip"
    if final.exists():
        return final
    _log(f"policy {name} ({preset}, localization={localization}, aux={aux})")
    return train_policy(
        localization=localization,
        preset=preset,
        total_timesteps=size.ppo_timesteps,
        n_envs=size.n_envs,
        odometer=str(odometers[odo]) if odo else None,
        aux=aux,
        warm_start_bc_episodes=size.bc_episodes,
        bc_kwargs={"epochs": size.bc_epochs, "dagger_iters": size.dagger_iters,
                   "dagger_episodes": size.dagger_episodes, "dagger_epochs": size.dagger_epochs,
                   "beta": size.dagger_beta, "dagger_max_steps": size.dagger_max_steps,
                   "batch_episodes": 16, "n_workers": size.n_envs},
        seed=0,
        out_dir=out / "policies" / name,
        eval_freq=10**12,
        progress=progress,
        env_kwargs={"width": size.resolution, "height": size.resolution},
        split=size.train_split,
        eval_split=size.eval_split,
        critic_warmup_steps=size.critic_warmup_steps,
        **dict(size.ppo_overrides),
    )


def reproduce(
    out_dir: str | Path = "egonav_reproduce",
    size: str = "quick",
    eval_episodes: int | None = None,
    n_workers: int = 2,
    tables: Sequence[str] = ("noiseless", "noisy"),
    progress: bool = True,
    backend: str = "local",
    ray_address: str | None = None,
) -> dict[str, str]:
    """Run (or resume) the whole reproduction and return the Markdown tables.

    Args:
        out_dir: working folder; existing artifacts in it are reused.
        size: ``"quick"`` or ``"full"`` (see :data:`SIZES`).
        eval_episodes: override the number of ``val`` episodes per row.
        n_workers: evaluation processes (or Ray actors; with ``"ray"`` also the collection's).
        tables: which tables to make.
        progress: progress bars.
        backend: ``"local"`` (local processes) or ``"ray"``: the evaluation rows and the
            egomotion collection on ``n_workers`` Ray actors (see the module docstring).
        ray_address: for ``"ray"``: the cluster to join (``"HOST:PORT"`` or ``"auto"``; default:
            the Ray instance of this process, else a new local one).

    Raises:
        ValueError: an unknown size, table or backend, or ``ray_address`` without ``"ray"``.
    """

    if size not in SIZES:
        raise ValueError(f"unknown size {size!r}; choose one of {sorted(SIZES)}")
    unknown = set(tables) - set(_ROWS)
    if unknown:
        raise ValueError(f"unknown table(s) {sorted(unknown)}; choose from {sorted(_ROWS)}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if ray_address is not None and backend != "ray":
        raise ValueError(f"ray_address is only used with backend='ray', not {backend!r}")
    # the collection: 2 local processes, as always, or the Ray actors of the evaluation
    workers: dict[str, Any] = {"n_workers": 2} if backend == "local" else {
        "n_workers": int(n_workers), "backend": "ray", "ray_address": ray_address}
    sz = SIZES[size]
    n_eval = sz.eval_episodes if eval_episodes is None else int(eval_episodes)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps({"size": size, **asdict(sz), "eval_episodes": n_eval}, indent=2))
    t0 = time.time()
    timings_path = out / "timings.json"
    timings: dict[str, float] = json.loads(timings_path.read_text()) if timings_path.exists() else {}

    def timed(key: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        start = time.time()
        result = fn(*args, **kwargs)
        if key not in timings or time.time() - start > 1.0:  # keep the time of the real work
            timings[key] = round(time.time() - start, 1)
            timings_path.write_text(json.dumps(timings, indent=2))
        return result

    odometers = {s: timed(f"odometer {s}", _odometer, out, s, sz, progress, workers) for s in ("noiseless", "noisy")}
    needed = {row[1] for t in tables for row in _ROWS[t]} - {"classic"}
    policies = {
        spec[0]: timed(f"policy {spec[0]}", _policy, out, spec, sz, odometers, progress)
        for spec in _POLICIES
        if spec[0] in needed
    }
    results: dict[str, str] = {}
    for table in tables:
        preset = _TABLE_PRESET[table]
        rows: dict[str, Any] = {}
        cache = out / "eval" / table
        cache.mkdir(parents=True, exist_ok=True)
        for label, agent_key, loc, odo, extra in _ROWS[table]:
            slug = "".join(c if c.isalnum() else "_" for c in label).strip("_")
            agg_path = cache / f"{slug}.json"
            if agg_path.exists():
                rows[label] = json.loads(agg_path.read_text())
                continue
            agent = ClassicAgent.from_env if agent_key == "classic" else str(policies[agent_key])
            odometer = _odometer_spec(odometers, odo)
            _log(f"evaluating [{table}] {label}: split={sz.eval_split}, preset={preset}, "
                 f"localization={loc}, odometer={odometer or '-'}, episodes={n_eval}, seed=0")
            # each episode is kept in the row's records as it ends: an interrupted row resumes
            res = timed(
                f"eval {table}: {label}", evaluate, agent, preset=preset, split=sz.eval_split,
                localization=loc, odometer=odometer,
                n_episodes=n_eval, seed=0, n_workers=n_workers, agent_name=label,
                progress=progress, env_kwargs={"width": sz.resolution, "height": sz.resolution, **extra},
                records_path=cache / f"{slug}.jsonl", backend=backend, ray_address=ray_address,
            )
            agg_path.write_text(json.dumps(res.aggregate))
            rows[label] = res.aggregate
        md = format_table(rows, fmt="markdown")
        (out / f"table_{table}.md").write_text(md + "\n")
        (out / f"table_{table}.csv").write_text(format_table(rows, fmt="csv"))
        results[table] = md
        _log(f"{table} table:\n{md}")
    _figures(out, odometers, policies, sz)
    _log(f"done in {(time.time() - t0) / 60:.1f} min; tables and figures in {out}")
    return results


def _figures(out: Path, odometers: dict[str, Path], policies: dict[str, Path], sz: ReproduceSize) -> None:
    """Trajectory figures (GT vs estimated path) and VO error histograms."""
    from sb3_egonav.evaluation.odometry import evaluate_odometer
    from sb3_egonav.evaluation.plots import plot_trajectory

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    for table, slug in (("noiseless", "ego_localization"),
                        ("noisy", "estimated__old_policy___re_trained_odometer__hot_swap")):
        path = out / "eval" / table / f"{slug}.jsonl"
        if path.exists():
            for rec in read_records(path)[:3]:
                grid = get_navgrid(rec.scene_id, 0.1, 1.5, 0.05)  # the 2019 and noisy agent
                plot_trajectory(rec, grid, figs / f"trajectory_{table}_{rec.episode_id}.png")
    for setting, ckpt in odometers.items():
        data = out / "egomotion" / setting
        if data.exists():
            evaluate_odometer(ckpt, data, plot_path=figs / f"vo_errors_{setting}.png")
