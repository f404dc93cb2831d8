"""`make_env` and `make_vec_env`: the ways user code builds environments, assembled from a
`PointNavEnv`, a localization wrapper fed by an odometer and the optional privileged targets;
the gymnasium ids point here."""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
from gymnasium.utils import seeding

from sb3_egonav.envs import ENV_IDS
from sb3_egonav.envs.config import resolve_config
from sb3_egonav.odometry.spec import input_contract
from sb3_egonav.wrappers import make_localization
from sb3_egonav.wrappers.localization import LOCALIZATION_KINDS, check_goal_margin
from sb3_egonav.wrappers.privileged import PrivilegedTargets

__all__ = ["make_env", "make_vec_env", "with_odometer_camera", "register_envs", "LOCALIZATION_CHOICES", "VEC_ENV_CHOICES"]

LOCALIZATION_CHOICES = LOCALIZATION_KINDS
#: The ``vec_env_cls`` values of :func:`make_vec_env`.
VEC_ENV_CHOICES = ("subproc", "dummy", "batched", "ray")


def make_env(
    preset: str = "habitat2019",
    split: str = "train",
    *,
    localization: str = "gt",
    odometer: Any = None,
    seed: int | None = None,
    render_mode: str | None = None,
    expose_pose: bool = False,
    privileged: str | None = None,
    episodes: Any = None,
    episodes_per_scene: int = 8,
    **overrides: Any,
) -> gym.Env:
    """Build a PointNav environment with a localization source.

    Args:
        preset: a preset name (see ``sb3_egonav.presets``).
        split: ``train``, ``val``, ``test`` or ``tiny``.
        localization: where the ``pointgoal`` observation comes from: ``"gt"`` (GPS+Compass),
            ``"none"`` (the goal at the start, held fixed), ``"dead_reckoning"`` (nominal motion
            integrated) or ``"ego"`` (a visual odometer integrated, needs ``odometer``).
        odometer: for ``"ego"``: an odometer object, a checkpoint path, ``"pretrained:<name>"``,
            ``"oracle"`` or ``"dead_reckoning"``. A checkpoint trained at another resolution
            than the policy's camera gets a camera of its own at its resolution
            (``odometer_width`` / ``odometer_height``, unless given).
        seed: seeds the env's random generator (and its action space) without resetting it.
        render_mode: ``None`` or ``"rgb_array"``.
        expose_pose: add the estimated pose (start frame) as observation ``pose_estimate``.
        privileged: ``"goal"`` or ``"ego"`` adds the aux-loss target observation ``privileged``.
        episodes: replaces the split's episodes: an episode file (this package's format or
            Habitat's PointNav format), a list of episodes, or an
            :class:`~sb3_egonav.tasks.EpisodeSampling` (how episodes are sampled in ``scenes``).
        episodes_per_scene: random resets stay in one scene for this many episodes.
        **overrides: any :class:`~sb3_egonav.envs.config.EnvConfig` field; ``goal_margin``: metres
            added to the observed goal distance, so that a policy stops closer to where it
            believes the goal is (a margin for localization error; default 0); and ``scenes``: your
            own scenes: a mesh file, a folder of mesh files, a
            :class:`~sb3_egonav.scenes.SceneSpec`, a :class:`~sb3_egonav.scenes.MeshScenes`
            (files with a ``scale`` / ``z_up``), or a list of these. Without ``episodes``, episodes
            are sampled in them on first use (deterministic, cached on disk); with an episode
            file, its scene ids resolve among them and under their folders (for a Habitat file,
            pass its ``SCENES_DIR`` folder). See :doc:`/scenes`.

    Raises:
        ValueError: unknown preset, split, localization or keyword (the message lists the choices).
    """
    _check_localization(localization, odometer)
    goal_margin = overrides.pop("goal_margin", 0.0)
    overrides = with_odometer_camera(preset, localization, odometer, overrides)
    from sb3_egonav.envs.pointnav import PointNavEnv  # pybullet: not at ``import sb3_egonav``

    env: gym.Env = PointNavEnv(
        preset, split, episodes=episodes, render_mode=render_mode,
        episodes_per_scene=episodes_per_scene, **overrides,
    )
    if seed is not None:
        env.np_random, _ = seeding.np_random(int(seed))
        env.action_space.seed(int(seed))

    env = make_localization(env, localization, odometer=odometer, expose_pose=expose_pose, goal_margin=goal_margin)
    if privileged is not None:
        env = PrivilegedTargets(env, kind=privileged)
    return env


def make_vec_env(
    n_envs: int = 2,
    preset: str = "habitat2019",
    split: str = "train",
    *,
    seed: int = 0,
    vec_env_cls: str = "subproc",
    monitor: bool = True,
    workers: int | None = None,
    ray_address: str | None = None,
    vec_localization: bool = False,
    egl_devices: Sequence[int] | None = None,
    **kwargs: Any,
):
    """An SB3 ``VecEnv`` of ``n_envs`` PointNav envs (env ``i`` seeded with ``seed + i``).

    Args:
        n_envs: number of environments (>= 1).
        vec_env_cls: ``"subproc"`` (one process per env), ``"dummy"`` (in this process),
            ``"batched"`` (:class:`~sb3_egonav.envs.batched.BatchedVecEnv`: ``n_envs // workers``
            envs in each of ``workers`` processes, observations in shared memory) or ``"ray"``
            (:class:`~sb3_egonav.envs.ray_vec_env.RayVecEnv`: as ``"batched"``, in Ray actors).
        monitor: wrap each env in SB3's ``Monitor`` (episode returns and lengths for logging).
        workers: for ``"batched"`` and ``"ray"``: worker processes or actors, dividing ``n_envs``
            (default: the most that fit the usable cores).
        ray_address: for ``"ray"``: the cluster to join (``"HOST:PORT"`` or ``"auto"``; default: the
            Ray instance of this process, else a new local one).
        vec_localization: localize at the vector level
            (:class:`~sb3_egonav.wrappers.vec_localization.VecLocalization`): the envs run with
            ground-truth localization and the ``localization`` / ``odometer`` / ``expose_pose`` / ``goal_margin``
            given here are applied to all of them in this process, one batched odometer call per
            vector step, instead of one odometer per env inside each env's process.
        egl_devices: with ``renderer="egl"``: the EGL devices (GPUs) to render on, spread over the
            worker processes (``EGL_VISIBLE_DEVICES`` of worker ``w`` is ``egl_devices[w % len]``;
            with ``"subproc"`` each env is a worker).
        **kwargs: passed to :func:`make_env` (odometers must be picklable: pass a checkpoint path).

    Whichever ``vec_env_cls``, env ``i`` is built and seeded the same way, so the same actions
    give the same trajectories.

    Subprocess envs run torch (an odometer's network) on one thread each: a batch-1 prediction
    gains nothing from more, and ``n_envs`` processes with torch's default thread count each
    oversubscribe the cores, which slows every step many times over.
    """
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if vec_localization:  # ground-truth envs, localized here by one layer over all of them
        layer = {k: kwargs.pop(k) for k in ("localization", "odometer", "expose_pose", "goal_margin") if k in kwargs}
        kind, odometer = layer.get("localization", "gt"), layer.get("odometer")
        _check_localization(kind, odometer, require_odometer=True)
        kwargs = with_odometer_camera(preset, kind, odometer, kwargs)
        venv = make_vec_env(n_envs, preset, split, seed=seed, vec_env_cls=vec_env_cls, monitor=monitor,
                            workers=workers, ray_address=ray_address, egl_devices=egl_devices, **kwargs)
        from sb3_egonav.wrappers.vec_localization import VecLocalization  # stable-baselines3

        try:
            return VecLocalization(venv, kind, odometer, expose_pose=layer.get("expose_pose", False),
                                   goal_margin=layer.get("goal_margin", 0.0))
        except BaseException:
            venv.close()
            raise
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if vec_env_cls not in VEC_ENV_CHOICES:
        raise ValueError(f"unknown vec_env_cls {vec_env_cls!r}; choose one of {VEC_ENV_CHOICES}")
    if workers is not None and vec_env_cls not in ("batched", "ray"):
        raise ValueError(f"workers is only used with vec_env_cls='batched' or 'ray', not {vec_env_cls!r}")
    if ray_address is not None and vec_env_cls != "ray":
        raise ValueError(f"ray_address is only used with vec_env_cls='ray', not {vec_env_cls!r}")
    # validate the arguments once here, so errors surface in this process

    resolve_config(preset, **{k: v for k, v in kwargs.items() if k not in _MAKE_ENV_KEYS})
    if "goal_margin" in kwargs:
        check_goal_margin(kwargs["goal_margin"])

    if vec_env_cls in ("batched", "ray"):
        from sb3_egonav.envs.batched import check_workers

        workers = check_workers(n_envs, workers)
    subproc = vec_env_cls == "subproc" and n_envs > 1
    devices = _check_egl_devices(egl_devices, kwargs, vec_env_cls, n_envs)
    per_worker = n_envs // workers if vec_env_cls in ("batched", "ray") else 1

    def factory(i: int):
        def _init():
            if devices:  # before the env loads pybullet's EGL plugin, which reads it
                os.environ["EGL_VISIBLE_DEVICES"] = str(devices[(i // per_worker) % len(devices)])
            env = make_env(preset, split, seed=seed + i, **kwargs)
            if subproc and "torch" in sys.modules:  # a worker process that runs an odometer
                sys.modules["torch"].set_num_threads(1)
            return Monitor(env) if monitor else env

        return _init

    fns = [factory(i) for i in range(n_envs)]
    if vec_env_cls == "batched":
        from sb3_egonav.envs.batched import BatchedVecEnv

        if kwargs.get("odometer") is not None:
            _check_picklable(kwargs["odometer"])
        return BatchedVecEnv(fns, workers=workers, start_method="forkserver")
    if vec_env_cls == "ray":
        from sb3_egonav.envs.ray_vec_env import RayVecEnv  # ray: an optional extra

        if kwargs.get("odometer") is not None:
            _check_picklable(kwargs["odometer"])
        return RayVecEnv(fns, workers=workers, address=ray_address)
    if vec_env_cls == "dummy" or n_envs == 1:
        return DummyVecEnv(fns)
    return SubprocVecEnv(fns, start_method="forkserver")


def with_odometer_camera(preset: str, localization: str, odometer: Any, overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` plus the odometer camera that an ego odometer's checkpoint needs and that was
    not asked for: ``odometer_width`` / ``odometer_height`` when it reads another resolution than
    the env's camera, ``odometer_rgb`` when it reads RGB-D and the env has no RGB; ``overrides``
    itself otherwise."""
    if localization != "ego" or odometer is None:
        return overrides
    contract = input_contract(odometer)
    if contract is None or "width" not in contract or "height" not in contract:
        return overrides
    size = int(contract["width"]), int(contract["height"])
    cfg = resolve_config(preset, **{k: v for k, v in overrides.items() if k not in _MAKE_ENV_KEYS})
    out = dict(overrides)
    if size != (cfg.width, cfg.height) and not {"odometer_width", "odometer_height"} & set(overrides):
        out.update(odometer_width=size[0], odometer_height=size[1])
    if contract.get("channels") == "rgbd" and not cfg.rgb and "odometer_rgb" not in overrides:
        out["odometer_rgb"] = True
    return out if out != overrides else overrides


_MAKE_ENV_KEYS = {"localization", "odometer", "render_mode", "expose_pose", "goal_margin", "privileged", "episodes",
                  "episodes_per_scene", "scenes"}


def _check_localization(localization: str, odometer: Any, require_odometer: bool = False) -> None:
    """A known localization, an odometer only with ``"ego"`` (and, with ``require_odometer``,
    always with it: :func:`make_env` leaves that message to the localization wrapper)."""
    if localization not in LOCALIZATION_CHOICES:
        raise ValueError(f"unknown localization {localization!r}; choose one of {LOCALIZATION_CHOICES}")
    if localization != "ego" and odometer is not None:
        raise ValueError(f"an odometer is only used with localization='ego', not {localization!r}")
    if require_odometer and localization == "ego" and odometer is None:
        raise ValueError("localization='ego' with vec_localization: an odometer is needed (odometer=..., e.g. "
                         "'pretrained:noisy')")


def _check_egl_devices(devices: Sequence[int] | None, kwargs: dict[str, Any], vec_env_cls: str, n_envs: int) -> list[int]:
    """The EGL device indices, checked: non-negative integers, with the EGL renderer, in worker
    processes (one process cannot render on several)."""
    if devices is None:
        return []
    out = [int(d) for d in devices]
    if not out or any(d < 0 for d in out) or any(float(d) != float(o) for d, o in zip(out, devices)):
        raise ValueError(f"egl_devices must be a non-empty list of device indices >= 0, got {devices!r}")
    if kwargs.get("renderer") != "egl":
        raise ValueError("egl_devices is only used with renderer='egl'")
    if (vec_env_cls == "dummy" or n_envs == 1) and len(set(out)) > 1:
        raise ValueError("envs in one process render on one EGL device: use vec_env_cls='batched' or 'subproc' "
                         "to spread them over several")
    return out


def _check_picklable(odometer: Any) -> None:
    """Raise a ValueError naming the odometer if it cannot be sent to a worker process."""
    import cloudpickle

    try:
        cloudpickle.dumps(odometer)
    except Exception as exc:
        raise ValueError(
            f"the odometer {type(odometer).__name__} cannot be pickled for a worker process "
            f"({type(exc).__name__}: {exc}); pass a checkpoint path or 'pretrained:<name>'"
        ) from exc


def register_envs() -> None:
    """Register the ids of :data:`ENV_IDS` with gymnasium (idempotent, lazy entry points)."""
    for env_id, preset in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="sb3_egonav.make:make_env",
            kwargs={"preset": preset},
            max_episode_steps=500,
        )
