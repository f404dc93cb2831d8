"""The ``sb3-egonav`` command line: thin wrappers over the Python API.

Run ``sb3-egonav --help`` for the commands and ``sb3-egonav COMMAND --help`` for each one (every
flag with its default). Every command that evaluates prints the configuration it runs first, and
keeps each finished episode in its records file at once: interrupted with Ctrl-C it says how many
episodes it kept, and the same command run again resumes, giving the table of an uninterrupted
run. Exit status: :data:`~sb3_egonav.console.EXIT_STATUS_HELP`.
"""

from __future__ import annotations

import argparse
import difflib
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_egonav import __version__
from sb3_egonav.actions import check_stop_within
from sb3_egonav.console import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_STATUS_HELP,
    EXIT_USAGE,
    HelpFormatter,
    command_parser,
)
from sb3_egonav.envs.config import PRESET_TABLE, PRESETS, resolve_config
from sb3_egonav.evaluation import episode_seed, evaluate, resolve_agent
from sb3_egonav.evaluation.compare import compare_records
from sb3_egonav.evaluation.evaluate import AGENT_HELP, AGENT_SPEC
from sb3_egonav.evaluation.records import source_label
from sb3_egonav.evaluation.video import labelled_frame, replay_record_video
from sb3_egonav.make import VEC_ENV_CHOICES, make_env
from sb3_egonav.metrics import METRIC_KEYS
from sb3_egonav.odometry.dataset import DEPTH_ENCODINGS, SPLITS
from sb3_egonav.odometry.export import export_odometer
from sb3_egonav.pipelines.collect import collect_splits
from sb3_egonav.pretrained import available, model_info, pretrained_path
from sb3_egonav.scenes import MeshScenes, scene_set
from sb3_egonav.sim.world import import_pybullet
from sb3_egonav.wrappers.localization import LOCALIZATION_KINDS, check_goal_margin

__all__ = ["main", "COMMANDS", "UsageError", "DEFAULT_WORKERS"]

COMMANDS = ("demo", "presets", "generate-episodes", "evaluate", "compare", "render", "collect-egomotion", "train-odometer",
            "evaluate-odometer", "export-odometer", "train-policy", "export-policy", "reproduce", "zoo-train")

#: Evaluation worker processes of every command that evaluates (one per core of a 2-core laptop).
DEFAULT_WORKERS = 2
_SPLITS = ("train", "val", "test", "tiny")
_ODOMETER_HELP = (
    "the odometer of --localization ego: a checkpoint path, pretrained:<name> (a bundled "
    "odometer), oracle, dead_reckoning or gicp; a '+gicp' suffix refines it by depth "
    "registration, '+keyframe' registers against keyframes, '+manhattan' corrects it by the walls "
    "(e.g. pretrained:noisy_keyframe+keyframe+manhattan)"
)


class UsageError(Exception):
    """A command line that cannot run as given: the command's usage is printed, exit status 2."""


def _positive(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _goal_margin(text: str) -> float:
    try:
        return check_goal_margin(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _stop_within(text: str) -> float:
    try:
        return check_stop_within(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _bundled(kind: str) -> list[str]:
    """Names of the bundled models of one kind (empty where none are installed)."""
    return [n for n in available() if model_info(n).get("kind") == kind]


def _check_localization(localization: str, odometer: str | None) -> None:
    """The odometer goes with ``--localization ego`` and only with it."""
    if localization == "ego" and odometer is None:
        names = ", ".join(f"pretrained:{n}" for n in _bundled("odometer")) or "none installed"
        raise UsageError(
            "--localization ego needs --odometer: a checkpoint path, pretrained:<name> (bundled: "
            f"{names}), oracle, dead_reckoning or gicp"
        )
    if localization != "ego" and odometer is not None:
        raise UsageError(f"--odometer is only used with --localization ego, not {localization}")


def _print_config(command: str, **fields: Any) -> None:
    """The configuration a command runs, on one line, before it starts."""
    text = ", ".join(f"{k}={'-' if v is None else v}" for k, v in fields.items())
    print(f"{command}: {text}", flush=True)


# --------------------------------------------------------------------------- commands
def _demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    agent, localization, odometer, name = _demo_agent(args)
    if args.walls:
        if odometer is None:
            raise UsageError("--walls corrects the agent's odometer, and the shortest-path expert uses GT "
                             "localization; use --agent ego or classic")
        odometer, name = f"{odometer}+manhattan", f"{name}, corrected by the walls"
    if agent.endswith(".zip") and args.size != 64:
        raise UsageError(f"the bundled policy sees 64x64 depth; --size {args.size} cannot be used with it "
                         "(use --size 64, or --agent classic / expert)")
    scene_kwargs = _scene_kwargs(args)
    env_kwargs: dict[str, Any] = dict(width=args.size, height=args.size, **scene_kwargs)
    if agent == "classic":  # the classic agent reads the estimated pose
        env_kwargs["expose_pose"] = True
    records = out / "records.jsonl"
    _print_config("demo", agent=name, split=source_label(scene_kwargs, args.split), preset=args.preset,
                  localization=localization,
                  odometer=odometer, episodes=args.episodes, seed=args.seed, size=args.size,
                  workers=args.workers, records=records, **_scene_labels(args))
    out.mkdir(parents=True, exist_ok=True)
    res = evaluate(
        agent,
        preset=args.preset,
        split=args.split,
        localization=localization,
        odometer=odometer,
        n_episodes=args.episodes,
        seed=args.seed,
        n_workers=args.workers,
        records_path=records,
        agent_name=name,
        env_kwargs=env_kwargs,
        progress=not args.no_progress,
        resume=not args.no_resume,
    )
    resumed = res.extra.get("resumed", 0)
    print(f"\n{name} on {res.split} ({args.preset}, localization={localization}), "
          f"{len(res.records)} episodes{f' ({resumed} resumed from {records})' if resumed else ''}, "
          "mean [95% CI]:\n")
    print(res.table())
    from sb3_egonav.evaluation.plots import plot_trajectory
    from sb3_egonav.tasks.navcache import scene_and_grid

    rec = res.records[0]
    env = make_env(args.preset, args.split, localization=localization, odometer=odometer,
                   render_mode="rgb_array", **env_kwargs)
    try:
        base, cfg = env.unwrapped, resolve_config(args.preset)
        _ = base.episodes  # resolves the scenes of user episodes
        grid = scene_and_grid(rec.scene_id, base.scenes, cfg.agent_radius, cfg.agent_height, cfg.nav_resolution)[1]
        fig = plot_trajectory(rec, grid, out / "trajectory.png")
        print(f"\nrecords: {records}\ntrajectory figure (episode {rec.episode_id}): {fig}")
        if not args.no_video:
            path = replay_record_video(env, rec, out / "episode.mp4")
            print(f"video (the same episode, {len(rec.actions)} steps): {path}")
    finally:
        env.close()
    return 0


def _demo_agent(args: argparse.Namespace) -> tuple[str, str, str | None, str]:
    """The demo's agent, localization, odometer and row name: the bundled ego-localization
    policy when shipped, else the classic agent with the bundled odometer, else the expert."""
    if args.agent == "expert":
        return "expert", "gt", None, "shortest-path expert"
    classic_label = "classic mapping + planning, localized by the bundled odometer"
    # the noisy preset gets the odometer (and, where bundled, the policy) re-trained for its noise
    noisy = args.preset == "noisy"
    odo_name, policy_name = ("noisy", "ego_policy_noisy") if noisy else ("noiseless", "ego_policy")
    if available is not None and odo_name in available():
        odometer = f"pretrained:{odo_name}"
        if args.agent == "classic":
            return "classic", "ego", odometer, classic_label
        for name in (policy_name, "ego_policy"):
            if name in available():
                # no GPS+Compass: the policy's goal comes from integrating the bundled odometer
                return (str(pretrained_path(name)), "ego", odometer,
                        f"ego-localization policy (bundled {name})")
        if args.agent != "ego":
            return "classic", "ego", odometer, classic_label
    if args.agent == "ego":
        raise UsageError("no bundled ego-localization policy in this installation; use --agent expert")
    print("note: no bundled learned agent in this installation: running the shortest-path expert")
    return "expert", "gt", None, "shortest-path expert"


def _presets(args: argparse.Namespace) -> int:
    for name, desc in PRESET_TABLE.items():
        print(f"{name:14s} {desc}")
        if args.verbose:
            cfg = resolve_config(name)
            for k, v in vars(cfg).items():
                print(f"    {k} = {v!r}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    names = tuple(args.names) if args.names else None
    result = compare_records(args.a, args.b, keys=args.metrics, names=names, n_boot=args.n_boot, seed=args.seed)
    print(result.table())
    return 0


def _generate_episodes(args: argparse.Namespace) -> int:
    from sb3_egonav.tasks.splits import EPISODE_SEEDS, generate_split_episodes, save_split_episodes

    if args.scenes or args.scene_dir:
        return _generate_scene_episodes(args)
    if args.split is None:
        raise UsageError("give a SPLIT, or --scenes PATH... (your own meshes)")
    if args.habitat:
        raise UsageError("--habitat writes the episodes of --scenes (the built-in houses have no scene files)")
    cfg = resolve_config(args.preset)
    seed = EPISODE_SEEDS[args.split] if args.seed is None else args.seed
    eps = generate_split_episodes(args.split, round(cfg.agent_radius, 2), round(cfg.agent_height, 2),
                                  n_episodes=args.episodes, seed=seed, progress=True)
    path = save_split_episodes(args.out, eps, args.split, cfg.agent_radius, cfg.agent_height, seed)
    print(f"wrote {len(eps)} episodes to {path}")
    return 0


def _generate_scene_episodes(args: argparse.Namespace) -> int:
    """``generate-episodes OUT --scenes PATH...``: episodes sampled in your own meshes."""
    from sb3_egonav.tasks import (
        EpisodeSampling,
        sample_scene_episodes,
        save_episodes,
        save_habitat_episodes,
    )

    if args.split is not None:
        raise UsageError("give a SPLIT or --scenes, not both")
    if not args.scenes:
        raise UsageError("--scene-dir resolves the scene ids of an episode file; sample episodes with --scenes")
    cfg = resolve_config(args.preset)
    sampling = EpisodeSampling(per_scene=args.episodes or EpisodeSampling.per_scene,
                               seed=0 if args.seed is None else args.seed)
    scenes = scene_set(_scene_kwargs(args)["scenes"])
    eps = sample_scene_episodes(scenes, cfg.agent_radius, cfg.agent_height, cfg.nav_resolution, sampling)
    if args.habitat:
        path = save_habitat_episodes(args.out, eps, scenes)
    else:
        path = save_episodes(args.out, list(eps), scenes=list(scenes.ids), agent_radius=cfg.agent_radius,
                             agent_height=cfg.agent_height, seed=sampling.seed)
    print(f"wrote {len(eps)} episodes of {len(scenes)} scenes to {path}"
          f"{' (Habitat format)' if args.habitat else ''}")
    return 0


def _scene_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The ``scenes`` / ``episodes`` env keywords of ``--scenes``, ``--episodes-file``,
    ``--habitat-episodes`` and ``--scene-dir``."""
    from sb3_egonav.tasks import EpisodeSampling

    habitat = getattr(args, "habitat_episodes", None)
    file = getattr(args, "episodes_file", None)
    if habitat and file:
        raise UsageError("give --episodes-file or --habitat-episodes, not both")
    if habitat:
        from sb3_egonav.tasks.habitat import is_habitat_episode_file

        if not Path(habitat).is_file():
            raise UsageError(f"--habitat-episodes: file not found: {habitat}")
        if not is_habitat_episode_file(habitat):
            raise UsageError(f"--habitat-episodes: {habitat} is not a Habitat PointNav file (use --episodes-file)")
        file = habitat
    paths = list(args.scenes or []) + ([args.scene_dir] if args.scene_dir else [])
    out: dict[str, Any] = {}
    if paths and args.scene_scale == 1.0 and args.scene_up == "auto":
        out["scenes"] = paths  # plain paths: the records file's settings name them
    elif paths:
        out["scenes"] = MeshScenes(tuple(paths), scale=args.scene_scale,
                                   z_up={"auto": None, "z": True, "y": False}[args.scene_up])
    elif args.scene_scale != 1.0 or args.scene_up != "auto":
        raise UsageError("--scene-scale and --scene-up go with --scenes or --scene-dir")
    if file:
        out["episodes"] = file
    elif args.scenes and getattr(args, "episodes_per_scene", None):
        out["episodes"] = EpisodeSampling(per_scene=args.episodes_per_scene)
    elif args.scene_dir and not args.scenes:
        raise UsageError("--scene-dir resolves the scene ids of --episodes-file / --habitat-episodes")
    return out


def _scene_labels(args: argparse.Namespace) -> dict[str, Any]:
    """The scene flags for the configuration line (only those given)."""
    labels = {"scenes": " ".join(args.scenes or []) or None, "scene_dir": args.scene_dir,
              "episodes_file": getattr(args, "episodes_file", None) or getattr(args, "habitat_episodes", None)}
    return {k: v for k, v in labels.items() if v}


def _evaluate(args: argparse.Namespace) -> int:
    try:
        resolved = resolve_agent(args.agent)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    _check_localization(args.localization, args.odometer)
    env_kwargs: dict[str, Any] = _scene_kwargs(args)
    if args.size:
        env_kwargs.update(width=args.size, height=args.size)
    if args.goal_margin:
        env_kwargs["goal_margin"] = args.goal_margin
    agent_label = args.agent if resolved == args.agent or args.agent == "classic" else f"{args.agent} ({resolved})"
    _print_config("evaluate", agent=agent_label, split=source_label(env_kwargs, args.split), preset=args.preset,
                  localization=args.localization, odometer=args.odometer,
                  episodes=args.episodes or "all", seed=args.seed,
                  actions="argmax" if args.deterministic else "sampled", size=args.size or "preset",
                  goal_margin=args.goal_margin, stop_within=args.stop_within or "policy's choice",
                  workers=args.workers, records=args.records, backend="ray" if args.ray else "local",
                  **_scene_labels(args))
    res = evaluate(args.agent, preset=args.preset, split=args.split, localization=args.localization,
                   odometer=args.odometer, n_episodes=args.episodes, seed=args.seed,
                   n_workers=args.workers, records_path=args.records, env_kwargs=env_kwargs,
                   agent_name=args.name, deterministic=args.deterministic, progress=not args.no_progress,
                   resume=not args.no_resume, backend="local" if args.ray is None else "ray",
                   ray_address=None if args.ray in (None, "local") else args.ray,
                   stop_within=args.stop_within)
    print(res.table())
    return 0


def _render(args: argparse.Namespace) -> int:
    from PIL import Image

    from sb3_egonav.agents import ShortestPathExpert

    env = make_env(args.preset, args.split, render_mode="rgb_array", rgb=True, width=args.size,
                   height=args.size, **_scene_kwargs(args))
    try:
        obs, info = env.reset(seed=episode_seed(args.seed, args.episode),
                              options={"episode_index": args.episode})
        expert = ShortestPathExpert(env)
        estimated = [info.get("pose_estimate", info["pose"])]
        action, steps = None, 0
        for _ in range(args.steps):
            action = expert.act()
            obs, _, term, trunc, info = env.step(action)
            estimated.append(info.get("pose_estimate", info["pose"]))
            steps += 1
            if term or trunc:
                break
        frame = labelled_frame(env, obs, step=steps, action=action,
                               distance=info.get("distance_to_goal"), estimated_path=estimated)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(frame).save(args.out)
    finally:
        env.close()
    where = info["scene_id"] if args.scenes or args.scene_dir or args.episodes_file else args.split
    print(f"wrote {args.out} (episode {args.episode} of {where}, after {steps} expert steps)")
    return 0


# --------------------------------------------------------------------------- parser
def _sub(sub: Any, name: str, help_text: str, description: str | None = None) -> argparse.ArgumentParser:
    """A subcommand parser with the command line's conventions."""
    return sub.add_parser(name, help=help_text, description=description or help_text,
                          formatter_class=HelpFormatter, allow_abbrev=False, epilog=EXIT_STATUS_HELP)


def _add_no_progress(p: argparse.ArgumentParser) -> None:
    """``--no-progress`` (alias ``--quiet``): every long-running command takes both spellings."""
    p.add_argument("--no-progress", "--quiet", dest="no_progress", action="store_true",
                   help="no progress bars (for logs and scripts)")


def _add_scene_flags(p: argparse.ArgumentParser, habitat: bool = True, sampled: bool = True) -> None:
    """The flags of your own scenes and episode files."""
    p.add_argument("--scenes", nargs="+", default=None, metavar="PATH",
                   help="your own scenes instead of the split's houses: mesh files (.obj, .glb, .gltf, .ply, "
                   ".urdf) or folders of them; episodes are sampled in them (once, then cached) unless an "
                   "episode file is given")
    if sampled:
        p.add_argument("--episodes-per-scene", type=_positive, default=None,
                       help="with --scenes: episodes sampled in each scene (default: 50)")
    p.add_argument("--episodes-file", default=None, metavar="FILE",
                   help="episodes from this file (written by generate-episodes) instead of the split's")
    if habitat:
        p.add_argument("--habitat-episodes", default=None, metavar="FILE",
                       help="episodes from a Habitat PointNav dataset file (.json.gz); its scene ids are "
                       "relative to --scene-dir")
    p.add_argument("--scene-dir", default=None, metavar="DIR",
                   help="the folder the scene ids of an episode file are relative to (Habitat's SCENES_DIR)")
    p.add_argument("--scene-scale", type=float, default=1.0, help="scale of the mesh files to metres")
    p.add_argument("--scene-up", choices=("auto", "z", "y"), default="auto",
                   help="the up axis of the mesh files (auto: y for .glb / .gltf, z for the others; Habitat "
                   "episodes read every file y-up)")


def _add_demo(sub: Any) -> argparse.ArgumentParser:
    """The ``demo`` command."""
    d = _sub(
        sub, "demo", "evaluate the bundled agent on the val houses (metrics, figure, video)",
        "Evaluate the bundled agent without GPS+Compass: the metrics table, records, a trajectory "
        "figure and a video of the first episode, in --out. Interrupted, it keeps the finished "
        "episodes; run it again to resume.")
    d.add_argument("--agent", choices=("auto", "ego", "classic", "expert"), default="auto",
                   help="auto: the bundled ego-localization policy (the classic agent where none is "
                   "bundled); ego: that policy; classic: mapping + planning with the bundled odometer; "
                   "expert: the shortest-path expert with GT localization")
    d.add_argument("--preset", choices=tuple(PRESETS), default="habitat2019",
                   help="env preset (noisy: the models re-trained for actuation noise)")
    d.add_argument("--split", choices=_SPLITS, default="val", help="episode split")
    d.add_argument("--episodes", type=_positive, default=50, help="number of episodes, from the start of the split")
    d.add_argument("--size", type=_positive, default=64, help="camera resolution (square, pixels)")
    d.add_argument("--seed", type=_non_negative, default=0, help="evaluation seed")
    d.add_argument("--workers", type=_positive, default=DEFAULT_WORKERS, help="evaluation worker processes")
    d.add_argument("--out", default="egonav_demo", help="output folder")
    d.add_argument("--walls", action="store_true",
                   help="correct the odometer by the walls it sees (odometer '<name>+manhattan')")
    d.add_argument("--no-video", action="store_true", help="skip the episode video")
    d.add_argument("--no-resume", action="store_true",
                   help="start over, replacing the records in --out, instead of resuming from them")
    _add_no_progress(d)
    _add_scene_flags(d)
    d.set_defaults(func=_demo)
    return d


def _add_presets(sub: Any) -> argparse.ArgumentParser:
    """The ``presets`` command."""
    pr = _sub(sub, "presets", "list the presets")
    pr.add_argument("-v", "--verbose", action="store_true", help="print every field")
    pr.set_defaults(func=_presets)
    return pr


def _add_generate_episodes(sub: Any) -> argparse.ArgumentParser:
    """The ``generate-episodes`` command."""
    g = _sub(sub, "generate-episodes", "generate a split's episode file, or one of your own scenes (gzipped JSON)",
             "Write the episodes of a built-in split (SPLIT OUT), or sample episodes in your own meshes "
             "(OUT --scenes PATH...): deterministic from --seed, scene ids relative to their folders.")
    g.add_argument("split", nargs="?", choices=_SPLITS, default=None,
                   help="which split's houses (leave out with --scenes)")
    g.add_argument("out", help="output .json.gz path")
    g.add_argument("--preset", choices=tuple(PRESETS), default="habitat2019", help="preset whose agent size is used")
    g.add_argument("--episodes", type=_positive, default=None,
                   help="number of episodes (default: the split's; with --scenes: per scene, default 50)")
    g.add_argument("--seed", type=_non_negative, default=None,
                   help="episode seed (default: the split's; with --scenes: 0)")
    g.add_argument("--habitat", action="store_true",
                   help="with --scenes: write Habitat's PointNav format (positions in its y-up frame)")
    _add_scene_flags(g, habitat=False, sampled=False)
    g.set_defaults(func=_generate_episodes)
    return g


def _add_evaluate(sub: Any) -> argparse.ArgumentParser:
    """The ``evaluate`` command."""
    e = _sub(
        sub, "evaluate", "evaluate an agent (expert, random, classic, a bundled policy or an SB3 .zip)",
        "Evaluate an agent on the first --episodes episodes of a split and print its metrics "
        "(mean and 95% bootstrap interval). With --records each finished episode is kept in "
        "the file at once; interrupted, the same command resumes from it.")
    e.add_argument("agent", metavar="AGENT", help=f"{AGENT_SPEC} ({AGENT_HELP})")
    e.add_argument("--preset", choices=tuple(PRESETS), default="habitat2019", help="env preset")
    e.add_argument("--split", choices=_SPLITS, default="val", help="episode split")
    e.add_argument("--localization", default="gt", choices=LOCALIZATION_KINDS,
                   help="where the policy's goal vector comes from: gt (GPS+Compass), none (the goal at "
                   "the start), dead_reckoning (nominal motion integrated), ego (an odometer, --odometer)")
    e.add_argument("--odometer", default=None, help=_ODOMETER_HELP)
    e.add_argument("--goal-margin", type=_goal_margin, default=0.0, metavar="METRES",
                   help="add this to the goal distance the agent observes, so that it stops closer to "
                   "where it believes the goal is: a margin for its localization error")
    e.add_argument("--stop-within", type=_stop_within, default=None, metavar="METRES",
                   help="the stopping rule: a policy may STOP only while the goal distance it observes "
                   "is at most this (set it below the success radius by its localization error)")
    e.add_argument("--episodes", type=_positive, default=None,
                   help="number of episodes, from the start of the split (default: all of them)")
    e.add_argument("--size", type=_positive, default=None,
                   help="camera resolution, square (default: the preset's)")
    e.add_argument("--seed", type=_non_negative, default=0, help="evaluation seed")
    e.add_argument("--workers", type=_positive, default=DEFAULT_WORKERS, help="evaluation worker processes")
    e.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="play the episodes on --workers Ray actors: of a new local Ray instance, or of "
                   "the cluster at ADDRESS (HOST:PORT or auto); needs the ray extra")
    e.add_argument("--records", default=None,
                   help="JSON-lines file of per-episode records, written as each episode ends; an "
                   "existing file of the same evaluation is resumed (default: none kept)")
    e.add_argument("--no-resume", action="store_true",
                   help="start over, replacing the --records file, instead of resuming from it")
    e.add_argument("--name", default=None, help="row name in the table (default: from the agent)")
    e.add_argument("--deterministic", action="store_true",
                   help="argmax actions for a policy (default: sampled, seeded per episode, as habitat)")
    _add_no_progress(e)
    _add_scene_flags(e)
    e.set_defaults(func=_evaluate)
    return e


def _add_compare(sub: Any) -> argparse.ArgumentParser:
    """The ``compare`` command."""
    c = _sub(
        sub, "compare", "compare two agents' records on the same episodes (paired differences and ratios)",
        "Pair two records files (evaluate --records) by episode and print, per metric, both means on "
        "the episodes both hold, A - B and A / B with paired 95% bootstrap intervals, and the episodes "
        "each scores higher on. A partial run compares on the episodes it has finished.")
    c.add_argument("a", metavar="A", help="records file of the agent compared")
    c.add_argument("b", metavar="B", help="records file of the reference (e.g. the GT-localization agent)")
    c.add_argument("--metrics", nargs="+", choices=METRIC_KEYS, default=["success", "spl", "softspl"],
                   help="the metrics compared")
    c.add_argument("--names", nargs=2, default=None, metavar=("NAME_A", "NAME_B"),
                   help="the two sides' names in the header (default: the file names)")
    c.add_argument("--n-boot", type=_positive, default=1000, help="bootstrap resamples")
    c.add_argument("--seed", type=_non_negative, default=0, help="bootstrap seed")
    c.set_defaults(func=_compare)
    return c


def _add_render(sub: Any) -> argparse.ArgumentParser:
    """The ``render`` command."""
    r = _sub(
        sub, "render", "render a labelled frame of an episode (views + top-down map) to PNG",
        "Play the shortest-path expert for --steps steps of one episode and save a frame: RGB, "
        "depth (viridis over the frame's range, in metres) and the top-down map, labelled.")
    r.add_argument("--preset", choices=tuple(PRESETS), default="habitat2019", help="env preset")
    r.add_argument("--split", choices=_SPLITS, default="val", help="episode split")
    r.add_argument("--episode", type=_non_negative, default=0,
                   help="index of the episode in the split (an index, not a count)")
    r.add_argument("--steps", type=_non_negative, default=20, help="expert steps before the frame")
    r.add_argument("--size", type=_positive, default=128, help="camera resolution (square, pixels)")
    r.add_argument("--seed", type=_non_negative, default=0,
                   help="evaluation seed (the episode is reset as evaluate resets it)")
    r.add_argument("--out", default="frame.png", help="output PNG")
    _add_scene_flags(r)
    r.set_defaults(func=_render)
    return r


def _build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The top-level parser and the parser of each built-in command."""
    p = argparse.ArgumentParser(
        prog="sb3-egonav", description="Realistic PointNav for Stable-Baselines3.",
        formatter_class=HelpFormatter, allow_abbrev=False,
        epilog="Run 'sb3-egonav COMMAND --help' for a command's flags and defaults. " + EXIT_STATUS_HELP,
    )
    p.add_argument("--version", action="version", version=f"sb3_egonav {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    parsers = {
        "demo": _add_demo(sub),
        "presets": _add_presets(sub),
        "generate-episodes": _add_generate_episodes(sub),
        "evaluate": _add_evaluate(sub),
        "compare": _add_compare(sub),
        "render": _add_render(sub),
    }
    for name, (help_text, _, _) in _PIPELINE_COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)  # the full parser: _pipeline_parser
    sub.add_parser("zoo-train", help="rl_zoo3.train with BatchedVecEnv vector envs", add_help=False)
    return p, parsers


# --------------------------------------------------------------------------- pipeline commands
# Their parsers are built only when the command runs: the choices of some flags come from
# modules that import torch, which ``sb3-egonav --help`` does not need.
def _key_values(items: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` items as a dict, each value read as JSON where it parses (else a string)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"expected KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _add_collect_egomotion(p: argparse.ArgumentParser) -> None:
    p.add_argument("out_dir", help="dataset folder (one sub-folder per split)")
    p.add_argument("--preset", default="habitat2019", choices=tuple(PRESETS), help="env preset")
    p.add_argument("--splits", nargs="+", default=list(SPLITS), choices=list(SPLITS), help="splits to collect")
    p.add_argument("--pairs-per-scene", type=_positive, default=1000, help="train pairs per house")
    p.add_argument("--val-pairs-per-scene", type=_positive, default=None,
                   help="val pairs per house (default: a fifth of --pairs-per-scene)")
    p.add_argument("--pairs-per-episode", type=_positive, default=8, help="pairs kept per episode")
    p.add_argument("--workers", type=_positive, default=DEFAULT_WORKERS, help="worker processes (or Ray actors)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="collect the shards on --workers Ray actors: of a new local Ray instance, or of the "
                   "cluster at ADDRESS (HOST:PORT or auto; OUT_DIR on a filesystem every node sees); "
                   "needs the ray extra")
    p.add_argument("--agent", default="expert",
                   help="whose trajectories: expert (default), random, classic, pretrained:<policy> or a "
                   "policy .zip (acting on the GT point goal, sampling as in evaluation)")
    p.add_argument("--exploration", type=float, default=0.1,
                   help="probability of a random motion action instead of the agent's")
    p.add_argument("--seed", type=_non_negative, default=0, help="base seed")
    p.add_argument("--width", type=_positive, default=None, help="camera width (default: the preset's)")
    p.add_argument("--height", type=_positive, default=None, help="camera height (default: the preset's)")
    p.add_argument("--odometer-width", type=_positive, default=None,
                   help="record the pairs through a camera of this width of their own while a policy "
                   "--agent reads the camera it was trained on (with --odometer-height)")
    p.add_argument("--odometer-height", type=_positive, default=None,
                   help="that camera's height (with --odometer-width)")
    p.add_argument("--rgb", action="store_true", help="also keep RGB frames")
    p.add_argument("--depth-encoding", default="uint16_mm", choices=list(DEPTH_ENCODINGS), help="depth storage")
    p.add_argument("--gaps", type=_positive, nargs="+", default=[1],
                   help="step gaps of the train pairs, each drawn uniformly from this list (e.g. 1 1 2 3 4: "
                   "half consecutive pairs, half multi-step ones for keyframe odometers); the val splits "
                   "keep consecutive pairs")
    p.add_argument("--walk-share", type=float, default=0.0,
                   help="share of the train trajectories that are a blind walk colliding often (forward runs "
                   "with turns) instead of the expert's, for odometers that hold where the agent bumps into "
                   "things (default 0); the val splits keep the expert's")
    _add_no_progress(p)
    p.set_defaults(func=_collect_egomotion)


def _collect_egomotion(args: argparse.Namespace) -> int:
    if (args.odometer_width is None) != (args.odometer_height is None):
        raise UsageError("give --odometer-width and --odometer-height together")
    overrides: dict[str, Any] = {k: getattr(args, k) for k in ("width", "height", "odometer_width", "odometer_height")
                                 if getattr(args, k)}
    if args.rgb:
        overrides["rgb"] = True
    collect_splits(args.out_dir, preset=args.preset, pairs_per_scene=args.pairs_per_scene,
                   val_pairs_per_scene=args.val_pairs_per_scene, splits=args.splits,
                   pairs_per_episode=args.pairs_per_episode, n_workers=args.workers,
                   agent=None if args.agent == "expert" else args.agent, exploration=args.exploration,
                   seed=args.seed, depth_encoding=args.depth_encoding,
                   train_gaps=args.gaps, train_walk_share=args.walk_share,
                   backend="local" if args.ray is None else "ray",
                   ray_address=None if args.ray in (None, "local") else args.ray,
                   progress=not args.no_progress, **overrides)
    return 0


def _add_train_odometer(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset_dir", help="egomotion dataset (from collect-egomotion)")
    p.add_argument("out_path", help="the odometer checkpoint to write (.pt)")
    p.add_argument("--model", default="paper", choices=["paper", "resnet"], help="VO network")
    p.add_argument("--epochs", type=_positive, default=20, help="passes over the train split")
    p.add_argument("--batch-size", type=_positive, default=128, help="pairs per batch")
    p.add_argument("--lr", type=float, default=5e-4, help="Adam learning rate")
    p.add_argument("--schedule", default="cosine", choices=["cosine", "step", "none"], help="learning-rate schedule")
    p.add_argument("--device", default="auto", help="torch device")
    p.add_argument("--no-flip", action="store_true", help="disable flip augmentation")
    p.add_argument("--no-action", action="store_true", help="disable action conditioning")
    p.add_argument("--channels", default="depth", choices=["depth", "rgbd"], help="input channels")
    p.add_argument("--dropout", type=float, default=0.0, help="dropout of the regression head")
    p.add_argument("--seed", type=_non_negative, default=0, help="training seed")
    p.add_argument("--no-resume", action="store_true", help="start over instead of resuming a checkpoint")
    p.add_argument("--log-dir", default=None, help="TensorBoard log folder")
    p.add_argument("--threads", type=_positive, default=None, help="torch CPU threads")
    p.add_argument("--model-kwargs", default="{}", help="JSON dict of extra model arguments")
    p.add_argument("--geometric-inputs", action="store_true",
                   help="add the source depth warped by the nominal motion as input and refine iteratively")
    p.add_argument("--refine-iterations", type=_positive, default=4, help="refinement passes at inference")
    p.add_argument("--init-from", default=None,
                   help="fine-tune this odometer checkpoint (a path or pretrained:<name>) instead of "
                   "training from random weights")
    _add_no_progress(p)
    p.set_defaults(func=_train_odometer)


def _train_odometer(args: argparse.Namespace) -> int:
    import torch

    from sb3_egonav.pipelines.train_odometer import train_odometer

    try:
        model_kwargs = json.loads(args.model_kwargs)
    except json.JSONDecodeError as exc:
        raise UsageError(f"--model-kwargs is not a JSON object: {exc}") from None
    if args.threads:
        torch.set_num_threads(args.threads)
    path = train_odometer(
        args.dataset_dir, args.out_path, model=args.model, epochs=args.epochs, batch_size=args.batch_size,
        lr=args.lr, schedule=args.schedule, device=args.device, flip_augment=not args.no_flip,
        action_conditioning=not args.no_action, channels=args.channels, dropout=args.dropout,
        seed=args.seed, resume=not args.no_resume, log_dir=args.log_dir, model_kwargs=model_kwargs,
        geometric_inputs=args.geometric_inputs, refine_iterations=args.refine_iterations,
        init_from=args.init_from, progress=not args.no_progress,
    )
    print(f"wrote {path}")
    return 0


def _add_evaluate_odometer(p: argparse.ArgumentParser) -> None:
    p.add_argument("odometer", help="odometer checkpoint or specification (e.g. pretrained:noisy+manhattan)")
    p.add_argument("dataset_dir", nargs="?", default=None, help="egomotion dataset for the per-step errors")
    p.add_argument("--plot", default=None, help="write error histograms to this image")
    p.add_argument("--drift-preset", default=None, choices=tuple(PRESETS), help="also measure drift in this preset")
    p.add_argument("--drift-episodes", type=_positive, default=20, help="episodes of the drift")
    p.add_argument("--drift-steps", type=_positive, default=100, help="steps per drift episode")
    p.add_argument("--drift-agent", default="expert",
                   help="whose paths the drift follows: expert (shortest paths), walk (a blind walk that "
                   "collides often), or pretrained:<policy> / a .zip (the policy's own paths, GT goal)")
    p.add_argument("--device", default="cpu", help="torch device")
    p.set_defaults(func=_evaluate_odometer)


def _evaluate_odometer(args: argparse.Namespace) -> int:
    from sb3_egonav.evaluation.odometry import evaluate_odometer, odometry_drift

    if not args.dataset_dir and not args.drift_preset:
        raise UsageError("give a dataset folder (per-step errors), --drift-preset (drift), or both")
    report: dict[str, Any] = {}
    if args.dataset_dir:
        report["per_step"] = evaluate_odometer(args.odometer, args.dataset_dir, plot_path=args.plot,
                                               device=args.device)
    if args.drift_preset:
        drift = odometry_drift(args.odometer, args.drift_preset, n_episodes=args.drift_episodes,
                               steps=args.drift_steps, device=args.device, agent=args.drift_agent)
        for k in ("ego", "dead_reckoning"):
            drift[k].pop("position_curve")
        report["drift"] = drift
    print(json.dumps(report, indent=1))
    return 0


def _add_export_odometer(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="+",
                   help="odometer checkpoint (.pt); two or more: the output is their ensemble, "
                        "which averages their predictions")
    p.add_argument("dst", help="output checkpoint (.pt)")
    flip = p.add_mutually_exclusive_group()
    flip.add_argument("--flip-average", dest="flip", action="store_true", default=None,
                      help="average each prediction with that of the mirrored pair by default")
    flip.add_argument("--no-flip-average", dest="flip", action="store_false", help="no flip averaging by default")
    p.add_argument("--refine-iterations", type=_positive, default=None,
                   help="refinement passes of a geometric-input odometer")
    p.set_defaults(func=_export_odometer)


def _export_odometer(args: argparse.Namespace) -> int:
    from sb3_egonav.odometry.odometer import Odometer

    out = export_odometer(args.src, args.dst, flip_average=args.flip, refine_iterations=args.refine_iterations)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): {Odometer.load(out)!r}")
    return 0


def _add_train_policy(p: argparse.ArgumentParser) -> None:
    from sb3_egonav.policies.aux_ppo import AUX_KINDS

    p.add_argument("--localization", default="gt", choices=LOCALIZATION_KINDS, help="the policy's goal source")
    p.add_argument("--preset", default="habitat2019", choices=tuple(PRESETS), help="env preset")
    p.add_argument("--total-timesteps", type=_non_negative, default=1_000_000,
                   help="env steps of PPO (0: behaviour cloning only, with --bc-episodes)")
    p.add_argument("--n-envs", type=_positive, default=2, help="parallel envs")
    p.add_argument("--odometer", default=None, help=_ODOMETER_HELP)
    p.add_argument("--aux", default=None, choices=AUX_KINDS, help="auxiliary loss")
    p.add_argument("--bc-episodes", type=_non_negative, default=0, help="behaviour-cloning warm start episodes")
    p.add_argument("--seed", type=_non_negative, default=0, help="training seed")
    p.add_argument("--out-dir", default=None, help="run folder (default: egonav_runs/<name>)")
    p.add_argument("--eval-freq", type=_non_negative, default=50_000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=_positive, default=20, help="val episodes per evaluation")
    p.add_argument("--no-resume", action="store_true", help="start over instead of resuming the latest checkpoint")
    _add_no_progress(p)
    p.add_argument("--device", default="auto", help="torch device")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE", help="env arguments")
    p.add_argument("--ppo-kwargs", nargs="*", default=[], metavar="KEY=VALUE", help="RecurrentPPO arguments")
    p.add_argument("--bc-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                   help="behaviour_cloning arguments, e.g. epochs=6 dagger_iters=3 n_workers=2")
    p.add_argument("--init-from", default=None, help="saved model (or pretrained:<name>) to start from")
    p.add_argument("--stop-within", type=_stop_within, default=None, metavar="METRES",
                   help="train the policy with the stopping rule in its action distribution: STOP only "
                   "while the observed goal distance is at most this (kept by the saved policy)")
    p.add_argument("--vec-env", default="subproc", choices=VEC_ENV_CHOICES,
                   help="subproc: a process per env; batched: --workers processes, n_envs/workers envs each")
    p.add_argument("--workers", type=_positive, default=None,
                   help="with --vec-env batched or ray: worker processes or actors, dividing --n-envs "
                   "(default: the cores)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="the envs in Ray actors (--vec-env ray): of a new local Ray instance, or of the "
                   "cluster at ADDRESS (HOST:PORT or auto); needs the ray extra")
    p.add_argument("--checkpoint-freq", type=_positive, default=100_000, help="checkpoint period in env steps")
    p.add_argument("--critic-warmup-steps", type=_non_negative, default=0,
                   help="PPO steps with the actor frozen (only the critic learns) at the start")
    p.add_argument("--threads", type=_positive, default=1, help="torch threads")
    p.add_argument("--update-threads", type=_positive, default=None,
                   help="torch threads of the PPO updates (default: --threads); the env workers wait "
                   "while the update runs, so it may use every core")
    p.add_argument("--vec-localization", action="store_true",
                   help="localize all envs at once in this process (one batched odometer call per "
                   "vector step) instead of one odometer per env in the env workers")
    p.set_defaults(func=_train_policy)


def _train_policy(args: argparse.Namespace) -> int:
    import torch

    from sb3_egonav.pipelines.train_policy import train_policy

    env_kwargs, bc_kwargs, ppo_kwargs = (_key_values(x) for x in (args.env_kwargs, args.bc_kwargs, args.ppo_kwargs))
    torch.set_num_threads(args.threads)
    path = train_policy(
        localization=args.localization, preset=args.preset, total_timesteps=args.total_timesteps,
        n_envs=args.n_envs, odometer=args.odometer, aux=args.aux, warm_start_bc_episodes=args.bc_episodes,
        seed=args.seed, out_dir=args.out_dir, eval_freq=args.eval_freq, eval_episodes=args.eval_episodes,
        resume=not args.no_resume, progress=not args.no_progress, device=args.device,
        env_kwargs=env_kwargs, verbose=1, bc_kwargs=bc_kwargs, init_from=args.init_from,
        vec_env_cls="ray" if args.ray else args.vec_env, workers=args.workers,
        ray_address=None if args.ray in (None, "local") else args.ray, critic_warmup_steps=args.critic_warmup_steps,
        checkpoint_freq=args.checkpoint_freq, vec_localization=args.vec_localization,
        policy_kwargs={"stop_within": args.stop_within} if args.stop_within else None, **ppo_kwargs,
        **({"update_threads": args.update_threads} if args.update_threads else {}),
    )
    print(path)
    return 0


def _add_export_policy(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", help="saved model (.zip)")
    p.add_argument("dst", help="output .zip")
    p.set_defaults(func=_export_policy)


def _export_policy(args: argparse.Namespace) -> int:
    from sb3_egonav.policies.export import export_policy

    out = export_policy(args.src, args.dst)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


def _add_reproduce(p: argparse.ArgumentParser) -> None:
    from sb3_egonav.pipelines.reproduce import SIZES, TABLES

    p.add_argument("out_dir", nargs="?", default="egonav_reproduce", help="working folder")
    p.add_argument("--size", choices=sorted(SIZES), default="quick",
                   help="quick: the smallest size whose tables show the paper's findings (hours on 2 CPU "
                   "cores); full: the recipe where the numbers settle (about a day); --estimate "
                   "measures a size's time on this machine; smoke: minutes, checks the pipeline only")
    p.add_argument("--eval-episodes", type=_positive, default=None, help="val episodes per row (default: the size's)")
    p.add_argument("--workers", type=_positive, default=DEFAULT_WORKERS,
                   help="evaluation worker processes; with --ray the processes (and CPUs reserved) of "
                   "each egomotion collection's and each evaluation row's task")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run every stage (odometers, policies, evaluation rows) as a Ray task, each as soon "
                   "as what it needs exists: on a new local Ray instance, or on the cluster at ADDRESS "
                   "(HOST:PORT or auto; OUT_DIR then an absolute path on a filesystem every node sees); "
                   "needs the ray extra")
    p.add_argument("--tables", nargs="+", choices=sorted(TABLES), default=["noiseless", "noisy"],
                   help="which tables to make")
    _add_no_progress(p)
    p.add_argument("--estimate", action="store_true",
                   help="run no stage: time a little of each kind of work here (a few minutes) and print the "
                   "size's expected time per stage")
    p.add_argument("--device", default="auto", help="with --estimate: torch device of the timed training and "
                   "evaluation (e.g. cuda on a GPU machine)")
    p.set_defaults(func=_reproduce)


def _reproduce(args: argparse.Namespace) -> int:
    from sb3_egonav.pipelines.reproduce import reproduce

    if args.estimate:
        from sb3_egonav.pipelines.reproduce_estimate import (
            format_estimate,
            measure_rates,
            stage_work,
        )

        work = stage_work(args.size, args.tables, args.eval_episodes)
        print(f"timing each kind of work of --size {args.size} on this machine (a few minutes) ...", flush=True)
        presets = list(dict.fromkeys(w.preset for w in work))  # the stages' presets, in order
        rates = measure_rates(args.size, presets, n_workers=args.workers, device=args.device)
        print(format_estimate(work, rates, args.size))
        return 0
    reproduce(args.out_dir, args.size, args.eval_episodes, args.workers, args.tables, not args.no_progress,
              backend="local" if args.ray is None else "ray",
              ray_address=None if args.ray in (None, "local") else args.ray)
    return 0


def _zoo_train(argv: Sequence[str]) -> int:
    """``sb3-egonav zoo-train [--workers N] <rl_zoo3.train args>``: the zoo's arguments pass through."""
    p = command_parser(prog="sb3-egonav zoo-train",
                       description="Run rl_zoo3.train with every vector env of the run a BatchedVecEnv (several "
                       "envs per worker process); every other argument goes to rl_zoo3.train.")
    p.add_argument("--workers", type=_positive, default=None,
                   help="worker processes per vector env (default: the most that divide its envs within the cores)")
    args, rest = p.parse_known_args(argv)
    from rl_zoo3.train import train

    from sb3_egonav.envs.batched import install_zoo_hook

    install_zoo_hook(args.workers)
    sys.argv = ["rl_zoo3.train", *rest]
    train()
    return 0


#: Command -> (one-line help, description or None, add_arguments).
_PIPELINE_COMMANDS: dict[str, tuple[str, str | None, Any]] = {
    "collect-egomotion": ("collect an egomotion dataset (train / val-seen / val-unseen)", None,
                          _add_collect_egomotion),
    "train-odometer": ("train a visual odometer on an egomotion dataset", None, _add_train_odometer),
    "evaluate-odometer": ("evaluate a visual odometer (errors, drift)", None, _add_evaluate_odometer),
    "export-odometer": ("copy an odometer (or an ensemble of several) with its inference defaults, "
                        "without local paths", None,
                        _add_export_odometer),
    "train-policy": ("train a PointNav policy with RecurrentPPO", None, _add_train_policy),
    "export-policy": ("save a trained model without its optimizer state", None, _add_export_policy),
    "reproduce": ("reproduce the paper's results tables on our houses",
                  "Reproduce the paper's results tables on our houses. Every stage whose artifacts exist "
                  "in OUT_DIR is skipped, and an interrupted evaluation resumes from its records: run the "
                  "same command again to go on.", _add_reproduce),
}


def _suggestion(unknown: Sequence[str], parser: argparse.ArgumentParser) -> str:
    """' (did you mean --x?)' for the first unknown flag close to a known one."""
    known = [s for a in parser._actions for s in a.option_strings]
    for arg in unknown:
        if arg.startswith("-"):
            close = difflib.get_close_matches(arg.split("=")[0], known, n=1)
            if close:
                return f" (did you mean {close[0]}?)"
    return ""


def _interrupted(exc: KeyboardInterrupt) -> int:
    """One line about a Ctrl-C: what was kept and how to resume."""
    kept, path = getattr(exc, "kept", None), getattr(exc, "records_path", None)
    if kept is None:
        print("\ninterrupted", file=sys.stderr)
    elif path is None:
        print(f"\ninterrupted: {kept} of {exc.total} episodes had finished, none kept "
              "(give --records FILE to keep them and resume)", file=sys.stderr)
    else:
        print(f"\ninterrupted: {kept} of {exc.total} episodes kept in {path}; "
              "run the same command again to resume", file=sys.stderr)
    return EXIT_INTERRUPTED


def _pipeline_parser(name: str) -> argparse.ArgumentParser:
    """The full parser of a pipeline command."""
    help_text, description, add_arguments = _PIPELINE_COMMANDS[name]
    p = command_parser(prog=f"sb3-egonav {name}", description=description or help_text[0].upper() + help_text[1:])
    add_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sb3-egonav``: the command's exit status (a wrong command line exits with
    status 2 after printing the command's usage)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, parsers = _build_parser()
    if argv and argv[0] == "zoo-train":
        return _zoo_train(argv[1:])
    if argv and argv[0] in _PIPELINE_COMMANDS:
        command, owner = argv[0], _pipeline_parser(argv[0])
        args, unknown = owner.parse_known_args(argv[1:])
    else:
        args, unknown = parser.parse_known_args(argv)
        command = getattr(args, "command", None)
        owner = parsers.get(command, parser)
    if unknown:
        owner.error(f"unrecognized arguments: {' '.join(unknown)}{_suggestion(unknown, owner)}")
    if command is None:
        parser.print_help()
        return 0
    if command not in ("presets", "compare"):
        import_pybullet()
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        owner.error(str(exc))  # exits with status 2
        return EXIT_USAGE  # pragma: no cover
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
