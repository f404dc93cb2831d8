"""The ``sb3-egonav`` command line: thin wrappers over the Python API.

Run ``sb3-egonav --help`` for the commands and ``sb3-egonav COMMAND --help`` for each one.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main", "COMMANDS"]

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


def _demo(args: argparse.Namespace) -> int:
    from sb3_egonav.evaluation import evaluate

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    agent, localization, odometer, name = _demo_agent(args)
    if args.walls:
        if odometer is None:
            raise SystemExit("error: --walls corrects the agent's odometer, and the shortest-path expert uses GT "
                             "localization; use --agent ego or classic")
        odometer, name = f"{odometer}+manhattan", f"{name}, corrected by the walls"
    if isinstance(agent, str) and agent.endswith(".zip") and args.size != 64:
        raise SystemExit(f"error: the bundled policy sees 64x64 depth; --size {args.size} cannot be used with it "
                         "(use --size 64, or --agent classic / expert)")
    env_kwargs = dict(width=args.size, height=args.size)
    if not isinstance(agent, str):  # the classic agent reads the estimated pose
        env_kwargs["expose_pose"] = True
    res = evaluate(
        agent,
        preset=args.preset,
        split=args.split,
        localization=localization,
        odometer=odometer,
        n_episodes=args.episodes,
        seed=args.seed,
        n_workers=args.workers,
        records_path=out / "records.jsonl",
        agent_name=name,
        env_kwargs=env_kwargs,
        progress=not args.quiet,
    )
    print(f"\n{name} on {args.split} ({args.preset}, localization={localization}), "
          f"{len(res.records)} episodes, mean [95% CI]:\n")
    print(res.table())
    from sb3_egonav.evaluation.plots import plot_trajectory
    from sb3_egonav.tasks.splits import get_navgrid

    rec = res.records[0]
    from sb3_egonav.envs.config import resolve_config

    cfg = resolve_config(args.preset)
    grid = get_navgrid(rec.scene_id, cfg.agent_radius, cfg.agent_height, cfg.nav_resolution)
    fig = plot_trajectory(rec, grid, out / "trajectory.png")
    print(f"\nrecords: {out / 'records.jsonl'}\ntrajectory figure: {fig}")
    if not args.no_video:
        from sb3_egonav.envs.factory import make_env
        from sb3_egonav.evaluation.video import record_episode_video

        env = make_env(args.preset, args.split, localization=localization, odometer=odometer,
                       render_mode="rgb_array", **env_kwargs)
        video_agent = agent(env) if callable(agent) and not isinstance(agent, str) else agent
        path = record_episode_video(env, video_agent, out / "episode.mp4", seed=args.seed, episode_index=0)
        env.close()
        print(f"video: {path}")
    return 0


def _demo_agent(args: argparse.Namespace):
    """The demo's agent: the bundled ego-localization policy when shipped, else the expert."""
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
        from sb3_egonav.agents.classic import ClassicAgent

        odometer = f"pretrained:{odo_name}"
        if args.agent == "classic":
            return ClassicAgent.from_env, "ego", odometer, classic_label
        for name in (policy_name, "ego_policy"):
            if name in available():
                # no GPS+Compass: the policy's goal comes from integrating the bundled odometer
                return (str(pretrained_path(name)), "ego", odometer,
                        f"ego-localization policy (bundled {name})")
        if args.agent != "ego":
            return ClassicAgent.from_env, "ego", odometer, classic_label
    if args.agent == "ego":
        raise SystemExit("error: no bundled ego-localization policy in this installation; use --agent expert")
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
    from sb3_egonav.evaluation import evaluate

    agent = args.agent
    env_kwargs = {}
    if args.size:
        env_kwargs.update(width=args.size, height=args.size)
    if agent == "classic":
        from sb3_egonav.agents.classic import ClassicAgent

        agent = ClassicAgent.from_env
        env_kwargs["expose_pose"] = True
    elif agent.startswith("pretrained:"):
        from sb3_egonav.pretrained import resolve_spec

        try:
            agent = str(resolve_spec(agent, kind="policy"))
        except (ValueError, FileNotFoundError) as exc:
            raise SystemExit(f"error: {exc}") from None
    elif agent not in ("expert", "random") and not Path(agent).exists():
        raise SystemExit(
            f"error: agent {agent!r} is neither expert/random/classic, pretrained:<policy> nor an "
            "existing .zip file"
        )
    res = evaluate(agent, preset=args.preset, split=args.split, localization=args.localization,
                   odometer=args.odometer, n_episodes=args.episodes, seed=args.seed,
                   n_workers=args.workers, records_path=args.records, env_kwargs=env_kwargs,
                   agent_name=args.name, deterministic=args.deterministic)
    print(res.table())
    return 0


def _render(args: argparse.Namespace) -> int:
    from PIL import Image

    from sb3_egonav.agents import ShortestPathExpert
    from sb3_egonav.envs.factory import make_env

    env = make_env(args.preset, args.split, render_mode="rgb_array", rgb=True, width=args.size,
                   height=args.size)
    env.reset(seed=args.seed, options={"episode_index": args.episode})
    expert = ShortestPathExpert(env)
    for _ in range(args.steps):
        _, _, term, trunc, _ = env.step(expert.act())
        if term or trunc:
            break
    Image.fromarray(env.render()).save(args.out)
    env.close()
    print(f"wrote {args.out}")
    return 0


def _build_parser() -> argparse.ArgumentParser:
    from sb3_egonav import __version__

    p = argparse.ArgumentParser(prog="sb3-egonav", description="Realistic PointNav for Stable-Baselines3.")
    p.add_argument("--version", action="version", version=f"sb3_egonav {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    d = sub.add_parser("demo", help="evaluate the bundled agent on the val houses (metrics, figure, video)")
    d.add_argument("--agent", choices=("auto", "ego", "classic", "expert"), default="auto",
                   help="auto: the bundled ego-localization policy (the classic agent where none is "
                   "bundled); classic: mapping + planning with the bundled odometer")
    d.add_argument("--preset", default="habitat2019")
    d.add_argument("--split", default="val")
    d.add_argument("--episodes", type=int, default=50, help="number of val episodes (default 50)")
    d.add_argument("--size", type=int, default=64, help="camera resolution (square)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--workers", type=int, default=2)
    d.add_argument("--out", default="egonav_demo", help="output folder")
    d.add_argument("--walls", action="store_true",
                   help="correct the odometer by the walls it sees (odometer '<name>+manhattan')")
    d.add_argument("--no-video", action="store_true")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=_demo)

    pr = sub.add_parser("presets", help="list the presets")
    pr.add_argument("-v", "--verbose", action="store_true", help="print every field")
    pr.set_defaults(func=_presets)

    g = sub.add_parser("generate-episodes", help="generate a split's episode file (gzipped JSON)")
    g.add_argument("split", choices=("train", "val", "test", "tiny"))
    g.add_argument("out", help="output .json.gz path")
    g.add_argument("--preset", default="habitat2019", help="preset whose agent size is used")
    g.add_argument("--episodes", type=int, default=None)
    g.add_argument("--seed", type=int, default=None)
    g.set_defaults(func=_generate_episodes)

    e = sub.add_parser("evaluate", help="evaluate an agent (expert, random, classic or an SB3 .zip)")
    e.add_argument("agent", help="expert | random | classic | pretrained:<policy> | path/to/model.zip")
    e.add_argument("--preset", default="habitat2019")
    e.add_argument("--split", default="val")
    e.add_argument("--localization", default="gt", choices=("gt", "none", "dead_reckoning", "ego"))
    e.add_argument(
        "--odometer",
        default=None,
        help="for ego: a checkpoint path or pretrained:<name> (or oracle, dead_reckoning, gicp); "
        "a '+gicp' suffix refines it by depth registration, '+keyframe' registers against keyframes, "
        "'+manhattan' corrects it by the walls (e.g. pretrained:noisy_keyframe+keyframe+manhattan)",
    )
    e.add_argument("--episodes", type=int, default=None)
    e.add_argument("--size", type=int, default=None)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--workers", type=int, default=1)
    e.add_argument("--records", default=None, help="write per-episode JSON lines here")
    e.add_argument("--name", default=None)
    e.add_argument("--deterministic", action="store_true",
                   help="argmax actions for a policy (default: sampled, seeded per episode, as habitat)")
    e.set_defaults(func=_evaluate)

    r = sub.add_parser("render", help="render an episode frame (egocentric view + top-down map) to PNG")
    r.add_argument("--preset", default="habitat2019")
    r.add_argument("--split", default="val")
    r.add_argument("--episode", type=int, default=0)
    r.add_argument("--steps", type=int, default=20, help="expert steps before the frame")
    r.add_argument("--size", type=int, default=128)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", default="frame.png")
    r.set_defaults(func=_render)

    for name, (_, help_text) in _DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sb3-egonav``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _DELEGATED:
        module, _ = _DELEGATED[argv[0]]
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            print(f"error: command {argv[0]!r} is not available: {exc}", file=sys.stderr)
            return 2
        sys.argv[0] = f"sb3-egonav {argv[0]}"
        rc = mod.main(argv[1:])
        return rc if isinstance(rc, int) else 0
    parser = _build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
