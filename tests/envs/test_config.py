"""Presets and `resolve_config`: every preset yields the documented table, overrides, errors."""

from __future__ import annotations

import dataclasses

import pytest

from sb3_egonav.envs.config import (
    CONTROLLER_CHOICES,
    PRESET_DESCRIPTIONS,
    PRESETS,
    EnvConfig,
    SensorContract,
    resolve_config,
)

# The table of DESIGN.md / the config module docstring, typed in independently.
HABITAT2019 = dict(
    turn_angle=10.0, forward_step=0.25, sliding=True, actuation_noise="none", depth_noise=0.0,
    rgb_noise=0.0, success_distance=0.2, agent_radius=0.1, agent_height=1.5, hfov=90.0,
    camera_height=1.25, camera_tilt=0.0, max_episode_steps=500, success_reward=1.0, slack_reward=-0.01,
)
EXPECTED = {
    "habitat2019": HABITAT2019,
    "noisy": dict(HABITAT2019, actuation_noise="ilqr", noise_multiplier=1.0),
    "challenge2020": dict(
        HABITAT2019, turn_angle=30.0, sliding=False, actuation_noise="proportional",
        noise_multiplier=0.5, success_distance=0.36, agent_radius=0.18, agent_height=0.88,
        hfov=70.0, camera_height=0.88,
    ),
}
for _k in ("depth_noise", "rgb_noise"):  # the challenges' sensor noise is checked as > 0
    del EXPECTED["challenge2020"][_k]
EXPECTED["challenge2021"] = dict(EXPECTED["challenge2020"], camera_tilt=-20.0)


@pytest.mark.parametrize("preset", sorted(EXPECTED))
def test_preset_configuration(preset):
    cfg = resolve_config(preset)
    assert cfg.preset == preset
    for name, value in EXPECTED[preset].items():
        assert getattr(cfg, name) == value, name
    if preset.startswith("challenge"):
        assert cfg.depth_noise > 0 and cfg.rgb_noise > 0  # depth + RGB noise
        assert cfg.width / cfg.height == pytest.approx(16 / 9)
    else:
        assert cfg.width == cfg.height
    assert PRESETS.keys() == EXPECTED.keys() == PRESET_DESCRIPTIONS.keys()
    assert PRESET_DESCRIPTIONS[preset]


def test_presets_are_read_only():
    with pytest.raises(TypeError):
        PRESETS["habitat2019"]["turn_angle"] = 5.0  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        resolve_config().turn_angle = 5.0  # type: ignore[misc]


def test_overrides():
    cfg = resolve_config("challenge2021", width=32, height=18, turn_angle=15.0, sliding=True, rgb=True)
    assert (cfg.width, cfg.height, cfg.turn_angle, cfg.sliding, cfg.rgb) == (32, 18, 15.0, True, True)
    assert cfg.camera_tilt == -20.0  # the rest of the preset stays
    assert cfg.replace(noise_multiplier=2.0).noise_multiplier == 2.0
    assert resolve_config("noisy", actuation_noise="movebase").actuation_noise == "movebase"


def test_unknown_preset_and_keyword():
    with pytest.raises(ValueError, match=r"unknown preset 'habitat2020'.*challenge2020.*habitat2019"):
        resolve_config("habitat2020")
    with pytest.raises(ValueError, match=r"unknown env keyword.*'fov'.*valid keywords.*hfov"):
        resolve_config("habitat2019", fov=90)


@pytest.mark.parametrize(
    "overrides, word",
    [
        (dict(noise_multiplier=-1.0), "noise_multiplier"),
        (dict(actuation_noise="pid"), "actuation_noise"),
        (dict(forward_step=0.0), "forward_step"),
        (dict(turn_angle=0.0), "turn_angle"),
        (dict(width=0), "resolution"),
        (dict(height=4), "resolution"),
        (dict(width=32.0), "width"),
        (dict(hfov=180.0), "hfov"),
        (dict(min_depth=5.0, max_depth=1.0), "min_depth"),
        (dict(agent_radius=0.0), "agent_radius"),
        (dict(success_distance=-0.1), "success_distance"),
        (dict(reward_success_distance=0.3), "reward_success_distance"),
        (dict(reward_success_distance=0.0), "reward_success_distance"),
        (dict(reward_success_distance="0.1"), "reward_success_distance"),
        (dict(max_episode_steps=0), "max_episode_steps"),
        (dict(depth_noise=-0.5), "depth_noise"),
        (dict(rgb_noise=-1.0), "rgb_noise"),
        (dict(camera_tilt=95.0), "camera_tilt"),
        (dict(renderer="vulkan"), "renderer"),
        (dict(hfov=float("nan")), "hfov"),
        (dict(rgb="yes"), "bool"),
    ],
)
def test_bad_values(overrides, word):
    with pytest.raises(ValueError, match=word):
        resolve_config("habitat2019", **overrides)


def test_controller_choices_listed():
    assert set(CONTROLLER_CHOICES) == {"none", "ilqr", "proportional", "movebase"}
    with pytest.raises(ValueError, match="choose one of"):
        EnvConfig(actuation_noise="ILQR-ish")


def test_sensor_contract_is_typed_and_a_mapping() -> None:
    from sb3_egonav.envs.config import SensorContract

    c = SensorContract.from_config(resolve_config("challenge2021", width=32, height=18))
    assert (c.width, c.height, c.hfov, c.camera_tilt) == (32, 18, 70.0, -20.0)
    assert c["preset"] == "challenge2021" and dict(c) == c.to_dict() and len(c) == len(c.to_dict())
    assert c == {**c.to_dict()} and "rgb" in c
    import json

    assert json.loads(json.dumps(c.to_dict()))["actuation_noise"] == "proportional"
    assert SensorContract.camera_of(c, "x") == {k: c[k] for k in SensorContract.CAMERA_FIELDS}
    with pytest.raises(ValueError, match=r"X needs the camera: the sensor contract lacks \['height'"):
        SensorContract.camera_of({"width": 3}, "X")
    with pytest.raises(KeyError):
        c["nope"]


@pytest.mark.parametrize("rgb, odometer_rgb", [(False, False), (True, False), (False, True), (True, True)])
def test_odometer_sees_rgb_with_either_camera(rgb, odometer_rgb) -> None:
    cfg = resolve_config("habitat2019", rgb=rgb, odometer_rgb=odometer_rgb)
    assert cfg.odometer_sees_rgb == (rgb or odometer_rgb)
    contract = SensorContract.odometer_of(cfg)
    assert contract.rgb == (rgb or odometer_rgb) and contract.textures == (rgb or odometer_rgb)
