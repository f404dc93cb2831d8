"""Reproduce the paper's two results tables (noiseless and noisy actuation) on our houses.

``sb3-egonav reproduce OUT [--size quick|full]`` runs every stage in order and skips the stages
whose artifacts already exist in ``OUT``, so an interrupted run resumes where it stopped:

1. egomotion datasets (noiseless ``habitat2019`` and ``noisy``) and one odometer for each, each
   trained from random weights on its own dataset (the re-trained odometer of the noisy table);
   at ``quick`` and ``full`` exported flip-averaged with 4 refinement passes (``vo_export``), as
   the bundled ones, and used so by the policies and the rows;
2. policies (recurrent policies cloned from the shortest-path expert with DAgger rounds, then
   fine-tuned with PPO, the first steps training only the critic):
   GT-localization, ego-localization (the noiseless odometer in the loop while training),
   no-localization, aux-loss-goal and aux-loss-ego in
   ``habitat2019``; GT-localization, no-localization and ego-localization (with the noisy
   odometer) re-trained in ``noisy``. At the ``quick`` size the policies of
   ``ReproduceSize.warm_starts`` are not cloned but start from another's final model, then PPO:
   ego-localization from GT-localization, and each re-trained policy from its noiseless one;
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
* beyond the paper, in both tables (at sizes with ``beyond_paper``, not ``quick``): the
  ego-localization policy with its odometer's estimate refined by registering the two depth
  frames (GICP, odometer ``"<checkpoint>+gicp"``).

With ``backend="ray"`` (``reproduce --ray [ADDRESS]``) every stage not done yet is a Ray task
(``sb3_egonav.pipelines.ray_stages``), on this machine or a cluster, started as soon as the
artifacts it reads exist: the two odometers (each collecting its dataset) together; each policy
at once, or, trained with an odometer, when that odometer is written; each evaluation row when
its policy and odometer are. A collection or a row runs in ``n_workers`` local processes of its
task and a policy's envs in the size's ``n_envs``; each task reserves that many CPUs, and Ray
runs as many at once as the CPUs allow. Torch runs with this process's thread count in every
task (training results depend on it), so the odometers' and policies' weights, the records and
the tables are those of the local backend on this machine (DAgger's episodes are seeded by
their index, so cloning gives the same weights in any number of processes). Each task writes its
artifact into
``out_dir`` under a temporary name and renames it when done (an odometer
``odometers/.<setting>.partial.pt``, a policy's folder ``policies/.<name>.partial``, a row's
aggregate), so a run stopped at any point resumes from what the folder holds and never takes a
half-written artifact as done; an interrupted policy or odometer goes on from its checkpoints.
A stage that fails does not stop the others: those that do not need it finish and stay, and the
run then raises ``StageError`` naming it and the stages left out. The tables and figures are
written here at the end. On a cluster ``out_dir`` must be an absolute path on a filesystem
every node sees. Resuming works the same with either backend (a run started locally goes on
with Ray, and back).

``quick`` is the smallest size whose tables show the paper's findings (every learned row with
PPO); ``full`` is the recipe at a size where the numbers settle, its PPO on the fast path (16 batched
envs). How long a size takes on a machine is measured there by ``reproduce --size SIZE
--estimate`` (:mod:`~sb3_egonav.pipelines.reproduce_estimate`).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from sb3_egonav.agents.classic import ClassicAgent
from sb3_egonav.evaluation.evaluate import BACKENDS, evaluate
from sb3_egonav.evaluation.records import format_table, read_records
from sb3_egonav.fileio import atomic_write_bytes
from sb3_egonav.odometry.export import export_odometer
from sb3_egonav.pipelines.collect import collect_splits
from sb3_egonav.pipelines.ray_stages import Stage, run_stages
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
    n_envs: int = 2  # the cloning's worker processes, and PPO's envs unless ppo_envs is set
    vo_scenes: int | None = None  # houses per split for the VO data (None: all)
    # PPO after cloning: steps with the actor frozen first, then these RecurrentPPO overrides
    critic_warmup_steps: int = 0
    ppo_overrides: tuple[tuple[str, Any], ...] = ()
    # PPO's vector env: its envs (None: n_envs), kind and worker processes (batched: envs divided
    # among them), and whether an odometer in the loop runs once per vector step for all envs
    ppo_envs: int | None = None
    vec_env: str = "subproc"
    ppo_workers: int | None = None
    vec_localization: bool = False
    train_split: str = "train"
    eval_split: str = "val"
    # extra train_odometer arguments (e.g. geometric inputs)
    vo_kwargs: tuple[tuple[str, Any], ...] = ()
    # the inference defaults each trained odometer is exported with (export_odometer's
    # flip_average, refine_iterations), as the policies and rows then use it; () keeps it as trained
    vo_export: tuple[tuple[str, Any], ...] = ()
    # (policy, the policy it starts from): trained by PPO alone from that policy's final model,
    # without cloning of its own
    warm_starts: tuple[tuple[str, str], ...] = ()
    # (policy, ((field, value), ...)): the size's fields that differ for that policy's training
    policy_overrides: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()
    # whether the tables have the rows beyond the paper (the odometer refined by depth
    # registration, +gicp: the slowest rows to evaluate)
    beyond_paper: bool = True

    def __post_init__(self) -> None:
        for child, parent in self.warm_starts:  # (for_policy would make a size: checked again)
            if self._overrides(child).get("ppo_timesteps", self.ppo_timesteps) <= 0:
                raise ValueError(f"policy {child!r} starts from {parent!r}'s final model and is trained by PPO "
                                 "alone: it needs ppo_timesteps > 0")

    def parent(self, policy: str) -> str | None:
        """The policy whose final model ``policy`` starts from (``None``: cloned from the expert)."""
        return dict(self.warm_starts).get(policy)

    def _overrides(self, policy: str) -> dict[str, Any]:
        return dict(dict(self.policy_overrides).get(policy, ()))

    def for_policy(self, policy: str) -> ReproduceSize:
        """The size ``policy`` is trained at (this one with its ``policy_overrides``)."""
        return replace(self, **self._overrides(policy))


# the policies trained by PPO alone from another's final model: ego-localization from
# GT-localization (its goal from the odometer instead), and the noisy ones from their noiseless
# counterparts (re-trained under the noise, as the paper's re-trained policies)
_WARM_STARTS = (("ego", "gt"), ("gt_noisy", "gt"), ("none_noisy", "none"), ("ego_noisy", "ego"))
_PPO_FINE_TUNE = (("learning_rate", 1e-4), ("clip_range", 0.1), ("ent_coef", 0.0))
# the bundled odometers' inference defaults: flip-averaged, 4 refinement passes
_VO_EXPORT = (("flip_average", True), ("refine_iterations", 4))

SIZES = {
    # cloning + DAgger, then PPO for every policy (those of _WARM_STARTS by PPO alone from their
    # parent), PPO on the fast path, most of it for the GT policy that three others start from and
    # the least for the rows without a goal reading (no-localization and the aux-loss baselines,
    # which never reach the goal: their SPL is 0 whatever the budget); odometers with geometric
    # inputs; 400 episodes a row (what parts the neighbours' intervals on val), without the rows
    # beyond the paper: about two hours on 2 CPU cores
    "quick": ReproduceSize(pairs_per_scene=750, val_pairs_per_scene=40, vo_epochs=25, bc_episodes=200,
                           dagger_iters=2, dagger_episodes=100, ppo_timesteps=50_000, eval_episodes=400,
                           bc_epochs=5, dagger_max_steps=300, critic_warmup_steps=20_000,
                           ppo_overrides=_PPO_FINE_TUNE, ppo_envs=16, vec_env="batched", ppo_workers=2,
                           vec_localization=True, vo_kwargs=(("geometric_inputs", True), ("refine_iterations", 6)),
                           vo_export=_VO_EXPORT, warm_starts=_WARM_STARTS, beyond_paper=False,
                           policy_overrides=(
                               ("gt", (("bc_episodes", 1000), ("dagger_iters", 3), ("dagger_episodes", 300),
                                       ("ppo_timesteps", 400_000))),
                               ("ego", (("ppo_timesteps", 200_000),)),
                               ("gt_noisy", (("ppo_timesteps", 100_000),)),
                               ("ego_noisy", (("ppo_timesteps", 100_000),)))),
    # a few minutes: checks that every stage runs (numbers meaningless)
    "smoke": ReproduceSize(pairs_per_scene=24, val_pairs_per_scene=8, vo_epochs=1, bc_episodes=3,
                           dagger_iters=1, dagger_episodes=2, ppo_timesteps=256, eval_episodes=2,
                           resolution=40, vo_scenes=2, train_split="tiny", eval_split="tiny",
                           bc_epochs=1, dagger_epochs=1, vo_kwargs=(("geometric_inputs", True),),
                           vo_export=_VO_EXPORT, warm_starts=_WARM_STARTS),
    # the bundled gt_policy's recipe (cloning, then PPO with a critic warm-up), longer, PPO on the
    # fast path (16 envs in 2 batched workers, the odometer batched over them); the bundled
    # odometers' (geometric inputs, exported flip-averaged)
    "full": ReproduceSize(pairs_per_scene=1000, val_pairs_per_scene=150, vo_epochs=30, bc_episodes=2000,
                          dagger_iters=4, dagger_episodes=800, ppo_timesteps=2_000_000, eval_episodes=994,
                          dagger_max_steps=300, critic_warmup_steps=30_000,
                          ppo_overrides=(("learning_rate", 3e-5), ("clip_range", 0.1), ("ent_coef", 0.0)),
                          ppo_envs=16, vec_env="batched", ppo_workers=2, vec_localization=True,
                          vo_kwargs=(("geometric_inputs", True), ("refine_iterations", 6)), vo_export=_VO_EXPORT),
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
# the rows beyond the paper (made where ReproduceSize.beyond_paper)
_BEYOND_PAPER = frozenset(row[0] for rows in _ROWS.values() for row in rows if row[0].endswith("(beyond the paper)"))
#: The tables :func:`reproduce` can make.
TABLES = tuple(_ROWS)
_TABLE_PRESET = {"noiseless": "habitat2019", "noisy": "noisy"}
_ODOMETER_PRESET = {"noiseless": "habitat2019", "noisy": "noisy"}
_SETTINGS = ("noiseless", "noisy")


def _rows(table: str, sz: ReproduceSize) -> list[tuple]:
    """The rows of ``table`` at the size ``sz``."""
    return [row for row in _ROWS[table] if sz.beyond_paper or row[0] not in _BEYOND_PAPER]


def _needed_policies(tables: Sequence[str], sz: ReproduceSize) -> set[str]:
    """The policies the rows of ``tables`` evaluate, with the policies they start from."""
    needed = {row[1] for t in tables for row in _rows(t, sz)} - {"classic"}
    for name in list(needed):
        while (name := sz.parent(name)) is not None:
            needed.add(name)
    return needed


def _log(msg: str) -> None:
    print(f"[reproduce {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _state(ckpt: Path) -> Path:
    """The training state next to an odometer checkpoint (present while it trains)."""
    return ckpt.with_name(ckpt.name + ".train_state")


def _odometer_done(ckpt: Path) -> bool:
    return ckpt.exists() and not _state(ckpt).exists()


def _collect(out: Path, setting: str, size: ReproduceSize, progress: bool, workers: dict[str, Any]) -> Path:
    """The egomotion dataset of ``setting`` (``workers``: the collection's ``n_workers`` and backend)."""
    data = out / "egomotion" / setting
    _log(f"egomotion dataset ({setting}) -> {data}")
    extra = {} if size.vo_scenes is None else {"scenes": size.vo_scenes}
    collect_splits(data, preset=_ODOMETER_PRESET[setting], pairs_per_scene=size.pairs_per_scene,
                   val_pairs_per_scene=size.val_pairs_per_scene, seed=0, width=size.resolution,
                   height=size.resolution, progress=progress, **workers, **extra)
    return data


def _train_odometer(out: Path, setting: str, size: ReproduceSize, progress: bool, ckpt: Path) -> None:
    from sb3_egonav.pipelines.train_odometer import train_odometer

    _log(f"training the {setting} odometer -> {ckpt}")
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    train_odometer(out / "egomotion" / setting, ckpt, model="paper", epochs=size.vo_epochs, seed=0,
                   progress=progress, log_dir=out / "tb" / f"odometer_{setting}", **dict(size.vo_kwargs))
    _finish_odometer(ckpt, size)


def _finish_odometer(ckpt: Path, size: ReproduceSize) -> None:
    """Give a trained odometer checkpoint the size's inference defaults (``vo_export``), in place
    (its training state, while still there, resumes and finishes the same way)."""
    if size.vo_export:
        export_odometer(ckpt, ckpt, **dict(size.vo_export))


def _odometer(out: Path, setting: str, size: ReproduceSize, progress: bool, workers: dict[str, Any]) -> Path:
    """The odometer of ``setting``, its dataset collected first (``workers``: the collection's
    ``n_workers`` and backend)."""
    ckpt = out / "odometers" / f"{setting}.pt"
    if _odometer_done(ckpt):
        return ckpt
    _collect(out, setting, size, progress, workers)
    _train_odometer(out, setting, size, progress, ckpt)
    if _state(ckpt).exists():
        _state(ckpt).unlink()
    return ckpt


def _odometer_stage(out: Path, setting: str, size: ReproduceSize, n_workers: int) -> Path:
    """A Ray stage: the odometer of ``setting`` (its dataset collected in ``n_workers`` local
    processes), trained under a temporary name and renamed when done, so that a checkpoint with
    that name is always a finished one; an interrupted stage resumes from its training state."""
    ckpt = out / "odometers" / f"{setting}.pt"
    if _odometer_done(ckpt):
        return ckpt
    _collect(out, setting, size, False, {"n_workers": int(n_workers)})
    tmp = ckpt.with_name(f".{setting}.partial.pt")
    _train_odometer(out, setting, size, False, tmp)
    os.replace(tmp, ckpt)
    for stale in (_state(ckpt), _state(tmp)):  # a local run's unfinished state; this one's
        stale.unlink(missing_ok=True)
    return ckpt


def _odometer_spec(odometers: dict[str, Path], setting: str | None) -> str | None:
    """The ``odometer`` argument of a row: a checkpoint path, optionally ``+gicp`` refined."""
    if setting is None:
        return None
    name, plus, refine = setting.partition("+")
    return str(odometers[name]) + (plus + refine if plus else "")


def _policy(out: Path, spec: tuple, size: ReproduceSize, odometers: dict[str, Path], progress: bool) -> Path:
    final = out / "policies" / spec[0] / "final_model.zip"
    if final.exists():
        return final
    return _train_policy(out, out / "policies" / spec[0], spec, size, odometers, progress)


def _policy_stage(out: Path, spec: tuple, size: ReproduceSize, odometers: dict[str, Path]) -> Path:
    """A Ray stage: the policy of ``spec``, trained in a temporary folder renamed to
    ``policies/<name>`` when done, so that that folder always holds a finished policy; an
    interrupted stage resumes from the temporary folder's checkpoints."""
    run_dir = out / "policies" / spec[0]
    if (run_dir / "final_model.zip").exists():
        return run_dir / "final_model.zip"
    tmp = run_dir.with_name(f".{spec[0]}.partial")
    _train_policy(out, tmp, spec, size, odometers, False)  # its final model is not atomic: train (or resume)
    if run_dir.exists():  # an unfinished local run's folder (no final model)
        shutil.rmtree(run_dir)
    os.replace(tmp, run_dir)
    return run_dir / "final_model.zip"


def _train_policy(out: Path, run_dir: Path, spec: tuple, size: ReproduceSize, odometers: dict[str, Path],
                  progress: bool) -> Path:
    """Train the policy of ``spec`` in ``run_dir``: cloned from the expert, or, with a parent in
    ``size.warm_starts``, started from the parent's final model in ``out``; then PPO."""
    from sb3_egonav.pipelines.train_policy import train_policy

    name, preset, localization, aux, odo = spec
    parent, size = size.parent(name), size.for_policy(name)
    init_from = None if parent is None else out / "policies" / parent / "final_model.zip"
    _log(f"policy {name} ({preset}, localization={localization}, aux={aux}"
         + (f", from policy {parent})" if parent else ")"))
    return train_policy(
        init_from=init_from,
        localization=localization,
        preset=preset,
        total_timesteps=size.ppo_timesteps,
        n_envs=size.ppo_envs or size.n_envs,
        odometer=str(odometers[odo]) if odo else None,
        aux=aux,
        warm_start_bc_episodes=size.bc_episodes if parent is None else 0,
        bc_kwargs={"epochs": size.bc_epochs, "dagger_iters": size.dagger_iters,
                   "dagger_episodes": size.dagger_episodes, "dagger_epochs": size.dagger_epochs,
                   "beta": size.dagger_beta, "dagger_max_steps": size.dagger_max_steps,
                   "batch_episodes": 16, "n_workers": size.n_envs},
        seed=0,
        out_dir=run_dir,
        eval_freq=10**12,
        progress=progress,
        env_kwargs={"width": size.resolution, "height": size.resolution},
        split=size.train_split,
        eval_split=size.eval_split,
        critic_warmup_steps=size.critic_warmup_steps,
        vec_env_cls=size.vec_env,
        workers=size.ppo_workers,
        vec_localization=size.vec_localization and localization == "ego",
        **dict(size.ppo_overrides),
    )


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label).strip("_")


def _evaluate_row(out: Path, table: str, row: tuple, sz: ReproduceSize, n_eval: int, odometers: dict[str, Path],
                  policies: dict[str, Path], eval_kw: dict[str, Any]) -> dict[str, Any]:
    """Evaluate one row; its records (``<slug>.jsonl``, kept as each episode ends, so an
    interrupted row resumes) and aggregate (``<slug>.json``, written atomically) in ``eval/<table>``."""
    label, agent_key, loc, odo, extra = row
    cache = out / "eval" / table
    cache.mkdir(parents=True, exist_ok=True)
    agent = ClassicAgent.from_env if agent_key == "classic" else str(policies[agent_key])
    odometer = _odometer_spec(odometers, odo)
    preset = _TABLE_PRESET[table]
    _log(f"evaluating [{table}] {label}: split={sz.eval_split}, preset={preset}, "
         f"localization={loc}, odometer={odometer or '-'}, episodes={n_eval}, seed=0")
    res = evaluate(agent, preset=preset, split=sz.eval_split, localization=loc, odometer=odometer,
                   n_episodes=n_eval, seed=0, agent_name=label,
                   env_kwargs={"width": sz.resolution, "height": sz.resolution, **extra},
                   records_path=cache / f"{_slug(label)}.jsonl", **eval_kw)
    atomic_write_bytes(cache / f"{_slug(label)}.json", json.dumps(res.aggregate).encode())
    return res.aggregate



def _row_result(out: Path, table: str, label: str, n_eval: int) -> dict[str, Any] | None:
    """A row's aggregate if it was made over ``n_eval`` episodes (one over another count, e.g.
    before ``eval_episodes`` was raised, is evaluated again: its records resume)."""
    path = out / "eval" / table / f"{_slug(label)}.json"
    if not path.exists():
        return None
    aggregate = json.loads(path.read_text())
    return aggregate if int(aggregate["success"]["n"]) == n_eval else None


def _resolve_size(size: str | ReproduceSize) -> ReproduceSize:
    """The :class:`ReproduceSize` of a size name (or the size itself).

    Raises:
        ValueError: an unknown size name.
    """
    if isinstance(size, ReproduceSize):
        return size
    if size not in SIZES:
        raise ValueError(f"unknown size {size!r}; choose one of {sorted(SIZES)}")
    return SIZES[size]


def _check_tables(tables: Sequence[str]) -> None:
    """Raise ``ValueError`` naming the tables that are not among :data:`TABLES`."""
    unknown = set(tables) - set(_ROWS)
    if unknown:
        raise ValueError(f"unknown table(s) {sorted(unknown)}; choose from {sorted(_ROWS)}")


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
        n_workers: evaluation processes; with ``"ray"`` the local processes (and reserved CPUs)
            of each evaluation row's and each egomotion collection's task.
        tables: which tables to make.
        progress: progress bars.
        backend: ``"local"`` (this process and local processes) or ``"ray"``: every stage a Ray
            task, each as soon as what it needs exists (see the module docstring).
        ray_address: for ``"ray"``: the cluster to join (``"HOST:PORT"`` or ``"auto"``; default:
            the Ray instance of this process, else a new local one).

    Raises:
        ValueError: an unknown size, table or backend, or ``ray_address`` without ``"ray"``.
        StageError: with ``"ray"``: stages failed (the finished ones stay in ``out_dir``).
    """

    sz = _resolve_size(size)
    _check_tables(tables)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if ray_address is not None and backend != "ray":
        raise ValueError(f"ray_address is only used with backend='ray', not {backend!r}")
    n_eval = sz.eval_episodes if eval_episodes is None else int(eval_episodes)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps({"size": size, **asdict(sz), "eval_episodes": n_eval}, indent=2))
    t0 = time.time()
    timings = _Timings(out / "timings.json")
    odometers = {s: out / "odometers" / f"{s}.pt" for s in _SETTINGS}
    needed = _needed_policies(tables, sz)
    policies = {spec[0]: out / "policies" / spec[0] / "final_model.zip" for spec in _POLICIES if spec[0] in needed}
    eval_kw: dict[str, Any] | None = None
    if backend == "ray":  # every stage a Ray task (where the workers' folder may be another); the
        # tables below then read their results
        _run_on_ray(_ray_stages(out.resolve(), sz, tables, n_eval, int(n_workers)), ray_address, timings)
    else:  # the collection in 2 local processes, as always
        odometers = {s: timings.timed(f"odometer {s}", _odometer, out, s, sz, progress, {"n_workers": 2})
                     for s in _SETTINGS}
        policies = {
            spec[0]: timings.timed(f"policy {spec[0]}", _policy, out, spec, sz, odometers, progress)
            for spec in _POLICIES
            if spec[0] in needed
        }
        eval_kw = {"n_workers": n_workers, "progress": progress, "backend": backend, "ray_address": ray_address}
    results: dict[str, str] = {}
    for table in tables:
        rows: dict[str, Any] = {}
        for row in _rows(table, sz):
            done = _row_result(out, table, row[0], n_eval)
            if done is not None:
                rows[row[0]] = done
            elif eval_kw is None:
                raise RuntimeError(f"the Ray stages left no result for row {row[0]!r} of {table}")
            else:  # each episode is kept in the row's records as it ends: an interrupted row resumes
                rows[row[0]] = timings.timed(f"eval {table}: {row[0]}", _evaluate_row, out, table, row, sz,
                                             n_eval, odometers, policies, eval_kw)
        md = format_table(rows, fmt="markdown")
        (out / f"table_{table}.md").write_text(md + "\n")
        (out / f"table_{table}.csv").write_text(format_table(rows, fmt="csv"))
        results[table] = md
        _log(f"{table} table:\n{md}")
    _figures(out, odometers, policies, sz)
    _log(f"done in {(time.time() - t0) / 60:.1f} min; tables and figures in {out}")
    return results


class _Timings:
    """The seconds of each stage, in ``timings.json`` (the real work's: a skipped stage's
    near-zero time does not replace it)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seconds: dict[str, float] = {}
        if path.exists():
            try:
                self.seconds = dict(json.loads(path.read_text()))
            except (ValueError, TypeError) as exc:
                raise ValueError(f"corrupted stage timings {path} ({exc}); delete it to time the stages afresh "
                                 "(the stages' artifacts are kept)") from exc

    def record(self, key: str, seconds: float) -> None:
        if key not in self.seconds or seconds > 1.0:
            self.seconds[key] = round(seconds, 1)
            # atomic: a run killed while it writes must leave the previous file for its resume
            atomic_write_bytes(self.path, json.dumps(self.seconds, indent=2).encode())

    def timed(self, key: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        start = time.time()
        result = fn(*args, **kwargs)
        self.record(key, time.time() - start)
        return result


def _ray_stages(out: Path, sz: ReproduceSize, tables: Sequence[str], n_eval: int, n_workers: int) -> list[Stage]:
    """The stages not done yet in ``out``, each needing the unfinished stages whose artifacts it
    reads: the odometers; the policies (those trained with an odometer after it); the rows (after
    their policy and odometer). A collection or a row runs in ``n_workers`` local processes of its
    task, a policy's envs in ``n_envs``; each task reserves that many CPUs."""
    cpus = max(1, n_workers)
    odometers = {s: out / "odometers" / f"{s}.pt" for s in _SETTINGS}
    stages = [Stage(f"odometer {s}", _odometer_stage, (out, s, sz, n_workers), num_cpus=cpus)
              for s in _SETTINGS if not _odometer_done(odometers[s])]
    planned = {stage.name for stage in stages}

    def unfinished(*names: str) -> tuple[str, ...]:
        return tuple(n for n in names if n in planned)

    needed = _needed_policies(tables, sz)
    policies = {spec[0]: out / "policies" / spec[0] / "final_model.zip" for spec in _POLICIES if spec[0] in needed}
    for spec in _POLICIES:  # a policy after its parent
        if spec[0] in policies and not policies[spec[0]].exists():
            reads = [f"odometer {spec[4]}"] if spec[4] else []
            if sz.parent(spec[0]) is not None:
                reads.append(f"policy {sz.parent(spec[0])}")
            needs = unfinished(*reads)
            stages.append(Stage(f"policy {spec[0]}", _policy_stage, (out, spec, sz, odometers), needs, sz.n_envs))
            planned.add(stages[-1].name)
    for table in tables:
        for row in _rows(table, sz):
            if _row_result(out, table, row[0], n_eval) is not None:
                continue
            needs = unfinished(f"policy {row[1]}", f"odometer {(row[3] or '').partition('+')[0]}")
            args = (out, table, row, sz, n_eval, odometers, policies, {"n_workers": n_workers, "progress": False})
            stages.append(Stage(f"eval {table}: {row[0]}", _evaluate_row, args, needs, cpus))
    return stages


def _run_on_ray(stages: list[Stage], ray_address: str | None, timings: _Timings) -> None:
    """Run the stages on Ray, torch in each task with this process's thread count (training
    results depend on it: so the artifacts are those of a local run here)."""
    import torch

    _log(f"{len(stages)} stage(s) to run on Ray: {', '.join(s.name for s in stages) or '-'}")

    def done(name: str, result: Any, seconds: float) -> None:
        timings.record(name, seconds)
        _log(f"{name}: done in {seconds:.1f} s")

    run_stages(stages, on_done=done, address=ray_address, torch_threads=torch.get_num_threads())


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
