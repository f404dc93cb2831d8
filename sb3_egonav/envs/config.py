"""Environment configuration and the named presets (pure data, cheap to import).

A preset is a plain dict of constructor keywords; every keyword can be overridden.

=================  ====  =======  =====  ======================  ============  =======  ===========  ==========================
preset             turn  forward  slide  actuation noise         sensor noise  success  agent r/h    camera
=================  ====  =======  =====  ======================  ============  =======  ===========  ==========================
``habitat2019``    10°   0.25 m   yes    none                    none          0.2 m    0.1/1.5 m    90° hfov at 1.25 m
``noisy``          10°   0.25 m   yes    LoCoBot ILQR x1.0       none          0.2 m    0.1/1.5 m    90° hfov at 1.25 m
``challenge2020``  30°   0.25 m   no     LoCoBot Prop. x0.5      depth + RGB   0.36 m   0.18/0.88 m  70° hfov at 0.88 m, 16:9
``challenge2021``  30°   0.25 m   no     LoCoBot Prop. x0.5      depth + RGB   0.36 m   0.18/0.88 m  as 2020, tilted down 20°
=================  ====  =======  =====  ======================  ============  =======  ===========  ==========================
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

__all__ = ["EnvConfig", "SensorContract", "Preset", "PRESET_TABLE", "PRESETS", "PRESET_DESCRIPTIONS", "resolve_config", "CONTROLLER_CHOICES",
           "ODOMETER_FRAME_KEY"]

CONTROLLER_CHOICES = ("none", "ilqr", "proportional", "movebase")
#: The ``info`` key of the odometer camera's frame (``{"depth": ..., "rgb": ...}``, shaped as the
#: observation's), present when :attr:`EnvConfig.odometer_resolution` is set.
ODOMETER_FRAME_KEY = "odometer_frame"


@dataclass(frozen=True)
class EnvConfig:
    """Every knob of a PointNav environment. Angles in degrees, lengths in metres."""

    preset: str = "habitat2019"
    # camera
    width: int = 64
    height: int = 64
    hfov: float = 90.0
    camera_height: float = 1.25
    camera_tilt: float = 0.0
    rgb: bool = False
    #: procedural surface textures (wood, plaster, fabric) on the RGB of procedural houses, as
    #: real houses have; False: flat colours. Depth is the same either way.
    textures: bool = True
    min_depth: float = 0.0
    max_depth: float = 10.0
    renderer: str = "tiny"
    #: a camera of the odometer's own: the same mounting and field of view at another
    #: resolution (None: the odometer reads the policy's frames); its frames, with their own
    #: sensor noise drawn from a stream apart from the env's, come in ``info["odometer_frame"]``
    odometer_width: int | None = None
    odometer_height: int | None = None
    #: the odometer's camera renders RGB too while the policy's observations stay depth only:
    #: a camera of its own (at ``odometer_width`` x ``odometer_height``, or the policy's size)
    odometer_rgb: bool = False
    # actuation
    turn_angle: float = 10.0
    forward_step: float = 0.25
    sliding: bool = True
    actuation_noise: str = "none"
    noise_multiplier: float = 1.0
    # sensor noise
    depth_noise: float = 0.0
    rgb_noise: float = 0.0
    # agent and task
    agent_radius: float = 0.1
    agent_height: float = 1.5
    success_distance: float = 0.2
    max_episode_steps: int = 500
    success_reward: float = 1.0
    slack_reward: float = -0.01
    #: added to the reward of every step whose move collided (<= 0; 0 is the paper's reward): a
    #: penalty keeps a policy from pushing against obstacles, the steps an odometer errs most on
    collision_reward: float = 0.0
    nav_resolution: float = 0.05
    #: the radius within which STOP earns the success reward (None: ``success_distance``); a
    #: smaller one trains a policy to stop nearer the goal than the metrics' success radius, a
    #: margin for its localization error. Success, SPL and the episode metrics keep
    #: ``success_distance``.
    reward_success_distance: float | None = None

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(f"invalid env configuration: {msg}")

        for name in (
            "hfov", "camera_height", "camera_tilt", "min_depth", "max_depth", "turn_angle",
            "forward_step", "noise_multiplier", "depth_noise", "rgb_noise", "agent_radius",
            "agent_height", "success_distance", "success_reward", "slack_reward", "collision_reward",
            "nav_resolution",
        ):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                 f"{name} must be a finite number, got {v!r}")
        for name in ("width", "height", "max_episode_steps"):
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool), f"{name} must be an int, got {v!r}")
        need(8 <= self.width <= 2048 and 8 <= self.height <= 2048,
             f"resolution {self.width}x{self.height}: each side must be in [8, 2048]")
        ow, oh = self.odometer_width, self.odometer_height
        need((ow is None) == (oh is None),
             f"give odometer_width and odometer_height together, got {ow!r} and {oh!r}")
        need(ow is None or all(isinstance(v, int) and not isinstance(v, bool) and 8 <= v <= 2048 for v in (ow, oh)),
             f"odometer camera {ow!r}x{oh!r}: each side must be an int in [8, 2048]")
        need(0 < self.hfov < 180, f"hfov must be in (0, 180) degrees, got {self.hfov}")
        need(-90 < self.camera_tilt < 90, f"camera_tilt must be in (-90, 90) degrees, got {self.camera_tilt}")
        need(self.camera_height > 0, f"camera_height must be > 0, got {self.camera_height}")
        need(0 <= self.min_depth < self.max_depth,
             f"need 0 <= min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        need(0 < self.turn_angle <= 180, f"turn_angle must be in (0, 180] degrees, got {self.turn_angle}")
        need(0 < self.forward_step <= 2.0, f"forward_step must be in (0, 2] m, got {self.forward_step}")
        need(self.actuation_noise in CONTROLLER_CHOICES,
             f"unknown actuation_noise {self.actuation_noise!r}; choose one of {CONTROLLER_CHOICES}")
        need(self.noise_multiplier >= 0, f"noise_multiplier must be >= 0, got {self.noise_multiplier}")
        need(self.depth_noise >= 0, f"depth_noise (a multiplier) must be >= 0, got {self.depth_noise}")
        need(self.rgb_noise >= 0, f"rgb_noise (an intensity) must be >= 0, got {self.rgb_noise}")
        need(0 < self.agent_radius <= 1.0, f"agent_radius must be in (0, 1] m, got {self.agent_radius}")
        need(0 < self.agent_height <= 3.0, f"agent_height must be in (0, 3] m, got {self.agent_height}")
        need(self.success_distance > 0, f"success_distance must be > 0, got {self.success_distance}")
        r = self.reward_success_distance
        need(r is None or (isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r)
                           and 0 < r <= self.success_distance),
             f"reward_success_distance must be None or in (0, success_distance = {self.success_distance}] m, "
             f"got {r!r}")
        need(self.max_episode_steps >= 1, f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        need(self.collision_reward <= 0.0,
             f"collision_reward must be <= 0 (a penalty per collided step), got {self.collision_reward}")
        need(0 < self.nav_resolution <= 0.1, f"nav_resolution must be in (0, 0.1] m, got {self.nav_resolution}")
        need(self.renderer in ("tiny", "egl"), f"unknown renderer {self.renderer!r}; choose 'tiny' or 'egl'")
        for name in ("rgb", "sliding", "textures", "odometer_rgb"):
            need(isinstance(getattr(self, name), bool), f"{name} must be a bool, got {getattr(self, name)!r}")

    @property
    def stop_reward_radius(self) -> float:
        """The radius within which STOP earns the success reward."""
        return self.success_distance if self.reward_success_distance is None else float(self.reward_success_distance)

    @property
    def odometer_sees_rgb(self) -> bool:
        """Whether the odometer's frames carry RGB (the policy's camera has it, or ``odometer_rgb``)."""
        return self.rgb or self.odometer_rgb

    @property
    def odometer_resolution(self) -> tuple[int, int] | None:
        """``(width, height)`` of the odometer's own camera, or None when it reads the policy's."""
        own_rgb = self.odometer_rgb and not self.rgb
        if self.odometer_width is None or (self.odometer_width, self.odometer_height) == (self.width, self.height):
            return (self.width, self.height) if own_rgb else None
        return int(self.odometer_width), int(self.odometer_height)

    def replace(self, **changes: Any) -> EnvConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


_HABITAT2019: dict[str, Any] = {}
_CHALLENGE2020: dict[str, Any] = dict(
    turn_angle=30.0,
    sliding=False,
    actuation_noise="proportional",
    noise_multiplier=0.5,
    depth_noise=1.0,
    rgb_noise=0.1,
    success_distance=0.36,
    agent_radius=0.18,
    agent_height=0.88,
    hfov=70.0,
    camera_height=0.88,
    width=64,
    height=36,
    min_depth=0.1,
    max_depth=10.0,
)

@dataclasses.dataclass(frozen=True)
class Preset:
    """A named setting: a one-line description and the :class:`EnvConfig` fields it changes.

    Attributes:
        name: the preset's name (part of the public interface).
        description: one line for listings (``sb3-egonav presets``).
        overrides: the :class:`EnvConfig` fields that differ from the defaults.
    """

    name: str
    description: str
    overrides: Mapping[str, Any]

    def config(self, **overrides: Any) -> EnvConfig:
        """This preset's configuration with keyword ``overrides`` applied (validated)."""
        return resolve_config(self.name, **overrides)

    def __str__(self) -> str:
        return self.description


@dataclass(frozen=True, eq=False)
class SensorContract(Mapping[str, Any]):
    """What an env's sensors deliver: the camera, the depth range, RGB, and the noise and motion
    they were recorded under. Odometer checkpoints and datasets are checked against it.

    A read-only mapping too (``contract["hfov"]``, ``dict(contract)``), as checkpoints and
    dataset manifests store it.

    Attributes:
        width, height: image size in pixels.
        hfov: horizontal field of view, degrees.
        camera_height: camera height above the floor, metres.
        camera_tilt: camera pitch, degrees (negative looks down).
        min_depth, max_depth: the depth range the observation is scaled from, metres.
        rgb: whether observations carry RGB.
        textures: whether that RGB shows the procedural surface textures (False without RGB).
        preset: the env preset.
        depth_noise: depth noise multiplier.
        actuation_noise: actuation noise model (``"none"``, ``"ilqr"``, ...).
        noise_multiplier: its multiplier.
        forward_step: nominal MOVE_FORWARD step, metres.
        turn_angle: nominal turn, degrees.
    """

    width: int
    height: int
    hfov: float
    camera_height: float
    camera_tilt: float
    min_depth: float
    max_depth: float
    rgb: bool = False
    textures: bool = False
    preset: str | None = None
    depth_noise: float = 0.0
    actuation_noise: str = "none"
    noise_multiplier: float = 1.0
    forward_step: float = 0.25
    turn_angle: float = 10.0

    #: The fields that describe the camera and its depth range (what reading depth needs).
    CAMERA_FIELDS = ("width", "height", "hfov", "camera_height", "camera_tilt", "min_depth", "max_depth")

    @classmethod
    def from_config(cls, cfg: EnvConfig) -> SensorContract:
        """The contract of an env configuration."""
        return cls(
            width=cfg.width, height=cfg.height, hfov=float(cfg.hfov), camera_height=float(cfg.camera_height),
            camera_tilt=float(cfg.camera_tilt), min_depth=float(cfg.min_depth), max_depth=float(cfg.max_depth),
            rgb=bool(cfg.rgb), textures=bool(cfg.rgb and cfg.textures), preset=cfg.preset, depth_noise=float(cfg.depth_noise),
            actuation_noise=cfg.actuation_noise, noise_multiplier=float(cfg.noise_multiplier),
            forward_step=float(cfg.forward_step), turn_angle=float(cfg.turn_angle),
        )

    @classmethod
    def odometer_of(cls, cfg: EnvConfig) -> SensorContract:
        """The contract of the frames an odometer reads: the odometer's own camera, if any."""
        contract = cls.from_config(cfg)
        size = cfg.odometer_resolution
        if size is None:
            return contract
        rgb = cfg.odometer_sees_rgb
        return dataclasses.replace(contract, width=size[0], height=size[1], rgb=rgb, textures=rgb and cfg.textures)

    @classmethod
    def camera_of(cls, contract: Any, who: str) -> dict[str, Any]:
        """The :data:`CAMERA_FIELDS` of a contract (a :class:`SensorContract` or a mapping).

        Raises:
            ValueError: not a mapping, or fields missing (the message names them and ``who``).
        """
        if not isinstance(contract, Mapping):
            raise ValueError(f"{who} needs the camera: pass sensor_contract=env.unwrapped.sensor_contract()")
        missing = [k for k in cls.CAMERA_FIELDS if k not in contract]
        if missing:
            raise ValueError(f"{who} needs the camera: the sensor contract lacks {missing}; pass "
                             "env.unwrapped.sensor_contract()")
        return {k: contract[k] for k in cls.CAMERA_FIELDS}

    def __getitem__(self, key: str) -> Any:
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (JSON values)."""
        return dict(self)


def _presets(*presets: Preset) -> MappingProxyType:
    return MappingProxyType({p.name: p for p in presets})


#: Preset name -> :class:`Preset` (``sb3_egonav.presets``).
PRESET_TABLE: MappingProxyType = _presets(
    Preset("habitat2019", "the paper's noiseless setting (Habitat 2019): 10° turns, 0.25 m steps, sliding, "
           "0.2 m success, 90° camera at 1.25 m", MappingProxyType(_HABITAT2019)),
    Preset("noisy", "the paper's noisy setting: habitat2019 with LoCoBot ILQR actuation noise x1.0",
           MappingProxyType(dict(actuation_noise="ilqr", noise_multiplier=1.0))),
    Preset("challenge2020", "Habitat challenge 2020: 30° turns, no sliding, LoCoBot Proportional x0.5, depth "
           "and RGB noise, 0.36 m success, 0.18/0.88 m agent, 70° 16:9 camera at 0.88 m",
           MappingProxyType(_CHALLENGE2020)),
    Preset("challenge2021", "Habitat challenge 2021: challenge2020 with the camera tilted down 20°",
           MappingProxyType(dict(_CHALLENGE2020, camera_tilt=-20.0))),
)
#: Preset name -> constructor keywords (a view of :data:`PRESET_TABLE`).
PRESETS: MappingProxyType = MappingProxyType({n: p.overrides for n, p in PRESET_TABLE.items()})
#: Preset name -> one-line description (a view of :data:`PRESET_TABLE`).
PRESET_DESCRIPTIONS: MappingProxyType = MappingProxyType({n: p.description for n, p in PRESET_TABLE.items()})


def resolve_config(preset: str = "habitat2019", **overrides: Any) -> EnvConfig:
    """The configuration of a preset with keyword overrides applied.

    Example:
        >>> cfg = resolve_config("noisy", width=128, height=128)
        >>> cfg.actuation_noise, cfg.noise_multiplier, cfg.width, cfg.turn_angle
        ('ilqr', 1.0, 128, 10.0)

    Raises:
        ValueError: unknown preset, unknown keyword, or a nonsensical value.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(EnvConfig)} - {"preset"}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"unknown env keyword(s) {unknown}; valid keywords: {sorted(fields)}"
        )
    values = dict(PRESETS[preset])
    values.update(overrides)
    return EnvConfig(preset=preset, **values)
