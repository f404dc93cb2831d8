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
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_egonav.console import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_STATUS_HELP,
    EXIT_USAGE,
    HelpFormatter,
)

__all__ = ["main", "COMMANDS", "UsageError", "DEFAULT_WORKERS"]

#: Commands whose argument parsing lives in the module that implements them.
_DELEGATED = {
    "collect-egomotion": ("sb3_egonav.odometry.collect", "collect an egomotion dataset (train / val-seen / val-unseen)"),
    "train-odometer": ("sb3_egonav.odometry.train", "train a visual odometer on an egomotion dataset"),
    "evaluate-odometer": ("sb3_egonav.odometry.evaluate", "evaluate a visual odometer (errors, drift)"),
    "export-odometer": ("sb3_egonav.odometry.export", "copy an odometer with its inference defaults, without local paths"),
    "train-policy": ("sb3_egonav.policies.train", "train a PointNav policy with RecurrentPPO"),
    "export-policy": ("sb3_egonav.policies.export", "save a trained model without its optimizer state"),
    "reproduce": ("sb3_egonav.evaluation.reproduce", "reproduce the paper's results tables on our houses"),
}

COMMANDS = ("demo", "presets", "generate-episodes", "evaluate", "render", *_DELEGATED)

#: Evaluation worker processes of every command that evaluates (one per core of a 2-core laptop).
DEFAULT_WORKERS = 2
_SPLITS = ("train", "val", "test", "tiny")
_LOCALIZATIONS = ("gt", "none", "dead_reckoning", "ego")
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


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _bundled(kind: str) -> list[str]:
    """Names of the bundled models of one kind (empty where none are installed)."""
    try:
        from sb3_egonav.pretrained import available, model_info
    except ImportError:
        return []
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
    from sb3_egonav.evaluation import evaluate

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
    env_kwargs: dict[str, Any] = dict(width=args.size, height=args.size)
    if agent == "classic":  # the classic agent reads the estimated pose
        env_kwargs["expose_pose"] = True
    records = out / "records.jsonl"
    _print_config("demo", agent=name, split=args.split, preset=args.preset, localization=localization,
                  odometer=odometer, episodes=args.episodes, seed=args.seed, size=args.size,
                  workers=args.workers, records=records)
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
        progress=not args.quiet,
        resume=not args.no_resume,
    )
    resumed = res.extra.get("resumed", 0)
    print(f"\n{name} on {args.split} ({args.preset}, localization={localization}), "
          f"{len(res.records)} episodes{f' ({resumed} resumed from {records})' if resumed else ''}, "
          "mean [95% CI]:\n")
    print(res.table())
    from sb3_egonav.envs.config import resolve_config
    from sb3_egonav.evaluation.plots import plot_trajectory
    from sb3_egonav.tasks.splits import get_navgrid

    rec = res.records[0]
    cfg = resolve_config(args.preset)
    grid = get_navgrid(rec.scene_id, cfg.agent_radius, cfg.agent_height, cfg.nav_resolution)
    fig = plot_trajectory(rec, grid, out / "trajectory.png")
    print(f"\nrecords: {records}\ntrajectory figure (episode {rec.episode_id}): {fig}")
    if not args.no_video:
        from sb3_egonav.envs.factory import make_env
        from sb3_egonav.evaluation.video import replay_record_video

        env = make_env(args.preset, args.split, localization=localization, odometer=odometer,
                       render_mode="rgb_array", **env_kwargs)
        try:
            path = replay_record_video(env, rec, out / "episode.mp4")
        finally:
            env.close()
        print(f"video (the same episode, {len(rec.actions)} steps): {path}")
    return 0


def _demo_agent(args: argparse.Namespace) -> tuple[str, str, str | None, str]:
    """The demo's agent, localization, odometer and row name: the bundled ego-localization
    policy when shipped, else the classic agent with the bundled odometer, else the expert."""
    if args.agent == "expert":
        return "expert", "gt", None, "shortest-path expert"
    classic_label = "classic mapping + planning, localized by the bundled odometer"
    try:
        from sb3_egonav.pretrained import available, pretrained_path
    except ImportError:
        available = None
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
    from sb3_egonav.envs.config import PRESET_DESCRIPTIONS, resolve_config

    for name, desc in PRESET_DESCRIPTIONS.items():
        print(f"{name:14s} {desc}")
        if args.verbose:
            cfg = resolve_config(name)
            for k, v in vars(cfg).items():
                print(f"    {k} = {v!r}")
    return 0


def _generate_episodes(args: argparse.Namespace) -> int:
    from sb3_egonav.envs.config import resolve_config
    from sb3_egonav.tasks.splits import EPISODE_SEEDS, generate_split_episodes, save_split_episodes

    cfg = resolve_config(args.preset)
    seed = EPISODE_SEEDS[args.split] if args.seed is None else args.seed
    eps = generate_split_episodes(args.split, round(cfg.agent_radius, 2), round(cfg.agent_height, 2),
                                  n_episodes=args.episodes, seed=seed, progress=True)
    path = save_split_episodes(args.out, eps, args.split, cfg.agent_radius, cfg.agent_height, seed)
    print(f"wrote {len(eps)} episodes to {path}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from sb3_egonav.evaluation import evaluate, resolve_agent

    try:
        resolved = resolve_agent(args.agent)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    _check_localization(args.localization, args.odometer)
    env_kwargs: dict[str, Any] = {}
    if args.size:
        env_kwargs.update(width=args.size, height=args.size)
    agent_label = args.agent if resolved == args.agent or args.agent == "classic" else f"{args.agent} ({resolved})"
    _print_config("evaluate", agent=agent_label, split=args.split, preset=args.preset,
                  localization=args.localization, odometer=args.odometer,
                  episodes=args.episodes or "all", seed=args.seed,
                  actions="argmax" if args.deterministic else "sampled", size=args.size or "preset",
                  workers=args.workers, records=args.records)
    res = evaluate(args.agent, preset=args.preset, split=args.split, localization=args.localization,
                   odometer=args.odometer, n_episodes=args.episodes, seed=args.seed,
                   n_workers=args.workers, records_path=args.records, env_kwargs=env_kwargs,
                   agent_name=args.name, deterministic=args.deterministic, progress=not args.quiet,
                   resume=not args.no_resume)
    print(res.table())
    return 0


def _render(args: argparse.Namespace) -> int:
    from PIL import Image

    from sb3_egonav.agents import ShortestPathExpert
    from sb3_egonav.envs.factory import make_env
    from sb3_egonav.evaluation import episode_seed
    from sb3_egonav.evaluation.video import labelled_frame

    env = make_env(args.preset, args.split, render_mode="rgb_array", rgb=True, width=args.size,
                   height=args.size)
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
    print(f"wrote {args.out} (episode {args.episode} of {args.split}, after {steps} expert steps)")
    return 0


# --------------------------------------------------------------------------- parser
def _sub(sub: Any, name: str, help_text: str, description: str | None = None) -> argparse.ArgumentParser:
    """A subcommand parser with the command line's conventions."""
    return sub.add_parser(name, help=help_text, description=description or help_text,
                          formatter_class=HelpFormatter, allow_abbrev=False, epilog=EXIT_STATUS_HELP)


def _build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The top-level parser and the parser of each built-in command."""
    from sb3_egonav import __version__
    from sb3_egonav.envs.config import PRESETS
    from sb3_egonav.evaluation.evaluate import AGENT_HELP, AGENT_SPEC

    presets = tuple(PRESETS)
    p = argparse.ArgumentParser(
        prog="sb3-egonav", description="Realistic PointNav for Stable-Baselines3.",
        formatter_class=HelpFormatter, allow_abbrev=False,
        epilog="Run 'sb3-egonav COMMAND --help' for a command's flags and defaults. " + EXIT_STATUS_HELP,
    )
    p.add_argument("--version", action="version", version=f"sb3_egonav {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    parsers: dict[str, argparse.ArgumentParser] = {}

    d = parsers["demo"] = _sub(
        sub, "demo", "evaluate the bundled agent on the val houses (metrics, figure, video)",
        "Evaluate the bundled agent without GPS+Compass: the metrics table, records, a trajectory "
        "figure and a video of the first episode, in --out. Interrupted, it keeps the finished "
        "episodes; run it again to resume.")
    d.add_argument("--agent", choices=("auto", "ego", "classic", "expert"), default="auto",
                   help="auto: the bundled ego-localization policy (the classic agent where none is "
                   "bundled); ego: that policy; classic: mapping + planning with the bundled odometer; "
                   "expert: the shortest-path expert with GT localization")
    d.add_argument("--preset", choices=presets, default="habitat2019",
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
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_demo)

    pr = parsers["presets"] = _sub(sub, "presets", "list the presets")
    pr.add_argument("-v", "--verbose", action="store_true", help="print every field")
    pr.set_defaults(func=_presets)

    g = parsers["generate-episodes"] = _sub(sub, "generate-episodes", "generate a split's episode file (gzipped JSON)")
    g.add_argument("split", choices=_SPLITS, help="which split's houses")
    g.add_argument("out", help="output .json.gz path")
    g.add_argument("--preset", choices=presets, default="habitat2019", help="preset whose agent size is used")
    g.add_argument("--episodes", type=_positive, default=None, help="number of episodes (default: the split's)")
    g.add_argument("--seed", type=_non_negative, default=None, help="episode seed (default: the split's)")
    g.set_defaults(func=_generate_episodes)

    e = parsers["evaluate"] = _sub(
        sub, "evaluate", "evaluate an agent (expert, random, classic, a bundled policy or an SB3 .zip)",
        "Evaluate an agent on the first --episodes episodes of a split and print its metrics "
        "(mean and 95% bootstrap interval). With --records each finished episode is kept in "
        "the file at once; interrupted, the same command resumes from it.")
    e.add_argument("agent", metavar="AGENT", help=f"{AGENT_SPEC} ({AGENT_HELP})")
    e.add_argument("--preset", choices=presets, default="habitat2019", help="env preset")
    e.add_argument("--split", choices=_SPLITS, default="val", help="episode split")
    e.add_argument("--localization", default="gt", choices=_LOCALIZATIONS,
                   help="where the policy's goal vector comes from: gt (GPS+Compass), none (the goal at "
                   "the start), dead_reckoning (nominal motion integrated), ego (an odometer, --odometer)")
    e.add_argument("--odometer", default=None, help=_ODOMETER_HELP)
    e.add_argument("--episodes", type=_positive, default=None,
                   help="number of episodes, from the start of the split (default: all of them)")
    e.add_argument("--size", type=_positive, default=None,
                   help="camera resolution, square (default: the preset's)")
    e.add_argument("--seed", type=_non_negative, default=0, help="evaluation seed")
    e.add_argument("--workers", type=_positive, default=DEFAULT_WORKERS, help="evaluation worker processes")
    e.add_argument("--records", default=None,
                   help="JSON-lines file of per-episode records, written as each episode ends; an "
                   "existing file of the same evaluation is resumed (default: none kept)")
    e.add_argument("--no-resume", action="store_true",
                   help="start over, replacing the --records file, instead of resuming from it")
    e.add_argument("--name", default=None, help="row name in the table (default: from the agent)")
    e.add_argument("--deterministic", action="store_true",
                   help="argmax actions for a policy (default: sampled, seeded per episode, as habitat)")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_evaluate)

    r = parsers["render"] = _sub(
        sub, "render", "render a labelled frame of an episode (views + top-down map) to PNG",
        "Play the shortest-path expert for --steps steps of one episode and save a frame: RGB, "
        "depth (viridis over the frame's range, in metres) and the top-down map, labelled.")
    r.add_argument("--preset", choices=presets, default="habitat2019", help="env preset")
    r.add_argument("--split", choices=_SPLITS, default="val", help="episode split")
    r.add_argument("--episode", type=_non_negative, default=0,
                   help="index of the episode in the split (an index, not a count)")
    r.add_argument("--steps", type=_non_negative, default=20, help="expert steps before the frame")
    r.add_argument("--size", type=_positive, default=128, help="camera resolution (square, pixels)")
    r.add_argument("--seed", type=_non_negative, default=0,
                   help="evaluation seed (the episode is reset as evaluate resets it)")
    r.add_argument("--out", default="frame.png", help="output PNG")
    r.set_defaults(func=_render)

    for name, (_, help_text) in _DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return p, parsers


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


def _run_delegated(argv: list[str]) -> int:
    """A command whose parser lives in its module."""
    from sb3_egonav.console import silence_pybullet_banner

    module, _ = _DELEGATED[argv[0]]
    silence_pybullet_banner()
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        print(f"error: command {argv[0]!r} is not available: {exc}", file=sys.stderr)
        return EXIT_FAILED
    sys.argv[0] = f"sb3-egonav {argv[0]}"
    try:
        rc = mod.main(argv[1:])
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    return rc if isinstance(rc, int) else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sb3-egonav``: the command's exit status (a wrong command line exits with
    status 2 after printing the command's usage)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _DELEGATED:
        return _run_delegated(argv)
    parser, parsers = _build_parser()
    args, unknown = parser.parse_known_args(argv)
    command = getattr(args, "command", None)
    owner = parsers.get(command, parser)
    if unknown:
        owner.error(f"unrecognized arguments: {' '.join(unknown)}{_suggestion(unknown, owner)}")
    if command is None:
        parser.print_help()
        return 0
    if command != "presets":
        from sb3_egonav.console import silence_pybullet_banner

        silence_pybullet_banner()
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
