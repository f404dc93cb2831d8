"""Bundled pretrained models: registry, loading, contracts, and that they still work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav import load_pretrained
from sb3_egonav.actions import STOP
from sb3_egonav.agents import ShortestPathExpert
from sb3_egonav.pretrained import (
    available,
    model_info,
    pretrained_path,
    resolve_spec,
)


def test_registry_lists_bundled_files_with_provenance():
    names = available()
    assert "noiseless" in names
    for name in names:
        info = model_info(name)
        assert info["kind"] in ("odometer", "policy")
        assert info["commands"] and "seed" in info and info["metrics"]
        assert pretrained_path(name).stat().st_size > 0


def test_unknown_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown pretrained model 'nope'.*available"):
        load_pretrained("nope")
    with pytest.raises(ValueError, match="unknown pretrained model"):
        sb3_egonav.make_env(split="tiny", localization="ego", odometer="pretrained:nope")


def test_resolve_spec_maps_bundled_names_and_checks_their_kind(tmp_path):
    assert resolve_spec("pretrained:noiseless") == pretrained_path("noiseless")
    assert resolve_spec("pretrained:noiseless", kind="odometer") == pretrained_path("noiseless")
    assert resolve_spec(tmp_path / "mine.pt", kind="odometer") == tmp_path / "mine.pt"
    assert resolve_spec("runs/x.zip") == Path("runs/x.zip")
    with pytest.raises(ValueError, match="'pretrained:noiseless' is a bundled odometer, not a policy"):
        resolve_spec("pretrained:noiseless", kind="policy")
    with pytest.raises(ValueError, match="unknown pretrained model 'nope'"):
        resolve_spec("pretrained:nope", kind="odometer")
    with pytest.raises(ValueError, match="unknown model kind 'net'"):
        resolve_spec("pretrained:noiseless", kind="net")
    if "gt_policy" in available():
        with pytest.raises(ValueError, match="bundled policy, not an odometer; bundled odometers: .*noiseless"):
            sb3_egonav.make_env(split="tiny", localization="ego", odometer="pretrained:gt_policy")


def test_bundled_noiseless_odometer_matches_its_env_and_rejects_others():
    odo = load_pretrained("noiseless")
    env = sb3_egonav.make_env("habitat2019", "tiny")
    odo.check_compatible(env.unwrapped.sensor_contract())
    env.close()
    with pytest.raises(ValueError, match="64x64 depth, env gives 32x32"):  # its camera at another size
        sb3_egonav.make_env("habitat2019", "tiny", localization="ego", odometer="pretrained:noiseless",
                            width=48, height=48, odometer_width=32, odometer_height=32)
    with pytest.raises(ValueError, match="hfov 90 deg, env gives 70 deg"):
        sb3_egonav.make_env("habitat2019", "tiny", localization="ego", odometer="pretrained:noiseless", hfov=70.0)
    own = sb3_egonav.make_env("habitat2019", "tiny", localization="ego", odometer="pretrained:noiseless",
                              width=32, height=32)  # a policy camera of another size: the odometer gets its own
    assert (own.unwrapped.odometer_camera.width, own.unwrapped.odometer_camera.height) == (64, 64)
    own.close()


def test_bundled_noiseless_odometer_is_accurate_on_unseen_houses():
    """Per-step error on fresh pairs from the val houses stays near the measured figures."""
    odo = load_pretrained("noiseless")
    env = sb3_egonav.make_env("habitat2019", "val", seed=3)
    expert = ShortestPathExpert(env, exploration=0.1, seed=3)  # the data's action mix
    errors = []
    obs, _ = env.reset(seed=3, options={"episode_index": 7})
    for _ in range(150):
        a = expert.act()
        if a == STOP:
            obs, _ = env.reset()
            continue
        new, _, term, trunc, info = env.step(a)
        est = odo.predict(obs["depth"], new["depth"], a)
        errors.append(np.abs(np.asarray(est)[[0, 1, 3]] - info["egomotion"][[0, 1, 3]]))
        obs = new
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    err = np.mean(errors, axis=0)
    assert err[0] < 0.02 and err[1] < 0.02, err  # metres (measured on val-unseen: 0.3 cm in all)
    assert err[2] < np.radians(1.0), err  # measured: 0.09 degrees


def test_bundled_policy_loads_and_acts_with_any_localization():
    """The bundled policy stores no odometer: it runs with GT and with a swapped-in odometer."""
    model = load_pretrained("gt_policy")
    for loc, odo in (("gt", None), ("ego", "pretrained:noiseless")):
        env = sb3_egonav.make_env("habitat2019", "tiny", localization=loc, odometer=odo, seed=0)
        obs, _ = env.reset(seed=0)
        state, start = None, np.ones((1,), dtype=bool)
        for _ in range(5):
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
            start = np.zeros((1,), dtype=bool)
            assert int(action) in (0, 1, 2, 3)
            obs, _, term, trunc, _ = env.step(int(action))
            if term or trunc:
                break
        env.close()


def test_bundled_noisy_odometer_drifts_far_less_than_dead_reckoning():
    """Integrated along expert steps under noisy actuation in unseen houses (the measured ratio
    over 20 episodes of 100 steps is 15x); its stored defaults are flip averaging and 4 passes."""
    from sb3_egonav.evaluation.odometry import odometry_drift

    odo = load_pretrained("noisy")
    assert odo.flip_average and odo.refine_iterations == 4
    assert odo.trained_on["preset"] == "noisy"
    drift = odometry_drift("pretrained:noisy", preset="noisy", n_episodes=3, steps=60, seed=5)
    assert drift["ego"]["position_error"] < drift["dead_reckoning"]["position_error"] / 3, drift


def test_bundled_keyframe_odometer_registers_against_keyframes():
    """Trained with multi-step pairs (no warning when wrapped), it localizes along noisy expert
    steps far better than dead reckoning with keyframes and frame to frame; the keyframe path
    really registers against older frames (its estimates differ from frame-to-frame ones)."""
    import warnings

    from sb3_egonav.evaluation.odometry import odometry_drift
    from sb3_egonav.odometry.keyframe import KeyframeOdometer

    odo = load_pretrained("noisy_keyframe")
    assert max(odo.trained_on["gaps"]) == 4 and odo.flip_average and odo.refine_iterations == 4
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        kf = KeyframeOdometer(odo)
    assert (kf.max_steps, kf.max_distance) == (3, 0.5)
    drift = {name: odometry_drift(o, preset="noisy", n_episodes=3, steps=60, seed=5, exploration=0.2)
             for name, o in (("keyframe", kf), ("frame", odo))}
    for d in drift.values():
        assert d["ego"]["position_error"] < d["dead_reckoning"]["position_error"] / 3, drift
    assert drift["keyframe"]["ego"]["position_error"] != drift["frame"]["ego"]["position_error"]


def test_walls_correct_the_bundled_noisy_odometer():
    """The Manhattan correction (no training) cuts the bundled noisy odometer's drift along noisy
    expert episodes on the val houses: the heading's to a fraction, the position's less (on the
    exact geometry the agent slides along walls in contact, where a wall filling the view shows
    no motion along it; 8 episodes, since one wrong plane match decides 4)."""
    from sb3_egonav.evaluation.odometry import odometry_drift

    drift = {spec: odometry_drift(spec, preset="noisy", n_episodes=8, steps=100, seed=5, exploration=0.3)
             for spec in ("pretrained:noisy", "pretrained:noisy+manhattan")}  # fmt: skip
    plain, walls = drift["pretrained:noisy"]["ego"], drift["pretrained:noisy+manhattan"]["ego"]
    assert walls["heading_error"] < 0.2 * plain["heading_error"], drift
    assert walls["position_error"] < plain["position_error"], drift
    assert walls["position_error_median"] < 0.6 * plain["position_error_median"], drift


def test_bundled_noisy_policy_navigates_under_noisy_actuation():
    """The re-trained odometer + policy agent of the noisy preset, with the bundled noisy odometer,
    on 2 unseen-house episodes (measured SoftSPL 0.78 and 0.35; 600 episodes: MODELS.json)."""
    from sb3_egonav.evaluation import evaluate

    info = model_info("ego_policy_noisy")
    assert info["kind"] == "policy" and "--preset noisy" in info["commands"][0]
    res = evaluate(load_pretrained("ego_policy_noisy"), preset="noisy", split="val", localization="ego",
                   odometer="pretrained:noisy", n_episodes=2, progress=False, device="cpu")
    softspl = [r.metrics["softspl"] for r in res.records]
    assert np.mean(softspl) > 0.3, softspl


def test_bundled_noisy_gt_policy_reaches_goals_under_noisy_actuation():
    """The GT policy fine-tuned in the noisy preset reaches goals in unseen houses under LoCoBot
    noise (4 of these 6 val episodes when measured; 994 episodes: MODELS.json)."""
    from sb3_egonav.evaluation import evaluate

    info = model_info("gt_policy_noisy")
    assert info["kind"] == "policy" and "--preset noisy" in info["commands"][0]
    res = evaluate("pretrained:gt_policy_noisy", preset="noisy", split="val", n_episodes=6, progress=False,
                   device="cpu")
    assert sum(r.metrics["success"] for r in res.records) >= 3, [r.metrics for r in res.records]


def test_bundled_policy_trained_with_the_stopping_rule_keeps_it():
    """gt_policy_noisy_stop carries its stopping rule (0.1 m): with GT, every episode it stops ends
    within 0.1 m of the goal (measured on the records' poses), and it reaches goals under noise."""
    from sb3_egonav.evaluation import evaluate
    from sb3_egonav.rollout.models import load_sb3_model

    info = model_info("gt_policy_noisy_stop")
    assert info["kind"] == "policy" and "--stop-within 0.1" in info["commands"][0]
    assert load_sb3_model(pretrained_path("gt_policy_noisy_stop"), device="cpu", acting_only=True).policy.stop_within == 0.1
    res = evaluate("pretrained:gt_policy_noisy_stop", preset="noisy", split="val", n_episodes=6, progress=False,
                   device="cpu")
    ends = [np.hypot(*np.subtract(r.trajectory[-1][:2], r.goal[:2])) for r in res.records if r.actions[-1] == 0]
    assert len(ends) >= 3 and max(ends) <= 0.1 + 1e-6, ends
    assert sum(r.metrics["success"] for r in res.records) >= 3, [r.metrics for r in res.records]


def test_bundled_challenge_odometer_fits_the_challenge_camera_and_beats_dead_reckoning():
    """The challenge2021 odometer (64x36 depth, 20° tilt, depth noise, 30° turns) refuses another
    preset's camera and, along noisy expert steps in unseen houses, drifts far less than dead
    reckoning (the measured ratio over 20 episodes of 100 steps is in MODELS.json)."""
    from sb3_egonav.evaluation.odometry import odometry_drift

    odo = load_pretrained("challenge2021")
    assert odo.trained_on["preset"] == "challenge2021" and odo.flip_average
    env = sb3_egonav.make_env("challenge2021", "tiny")
    odo.check_compatible(env.unwrapped.sensor_contract())
    env.close()
    with pytest.raises(ValueError, match="tilt|64x36|height|hfov"):
        sb3_egonav.make_env("challenge2020", "tiny", localization="ego", odometer="pretrained:challenge2021")
    drift = odometry_drift("pretrained:challenge2021", preset="challenge2021", n_episodes=3, steps=60, seed=5)
    assert drift["ego"]["position_error"] < drift["dead_reckoning"]["position_error"] / 3, drift


def test_bundled_challenge_policy_navigates_in_its_setting_and_refuses_another_camera():
    """The challenge2021 GT policy (64x36 depth) reaches goals in unseen houses with GT and with
    the challenge odometer swapped in (measured figures: MODELS.json), and refuses the 64x64
    camera of the paper's presets by name."""
    from sb3_egonav.evaluation import evaluate

    info = model_info("gt_policy_challenge2021")
    assert info["kind"] == "policy" and "--preset challenge2021" in " ".join(info["commands"])
    model = load_pretrained("gt_policy_challenge2021")
    res = evaluate(model, preset="challenge2021", split="val", localization="ego", odometer="pretrained:challenge2021",
                   n_episodes=3, progress=False, device="cpu")
    assert np.mean([r.metrics["softspl"] for r in res.records]) > 0.3, [r.metrics for r in res.records]
    with pytest.raises(ValueError, match="'depth': the model reads \\(1, 36, 64\\)"):
        evaluate(model, preset="habitat2019", split="val", n_episodes=1, progress=False, device="cpu", n_workers=1)


def test_bundled_128x72_challenge_odometer_reads_a_camera_of_its_own():
    """The challenge2021 odometer at 128x72: make_env gives it that camera beside the policy's
    64x36, and along noisy expert steps in unseen houses it drifts far less than dead reckoning."""
    from sb3_egonav.evaluation.odometry import odometry_drift

    odo = load_pretrained("challenge2021_128x72")
    assert (odo.contract["width"], odo.contract["height"]) == (128, 72)
    env = sb3_egonav.make_env("challenge2021", "tiny", localization="ego", odometer="pretrained:challenge2021_128x72")
    obs, info = env.reset(seed=0)
    assert obs["depth"].shape == (1, 36, 64) and info["odometer_frame"]["depth"].shape == (1, 72, 128)
    env.close()
    drift = odometry_drift("pretrained:challenge2021_128x72", preset="challenge2021", n_episodes=3, steps=60, seed=5,
                           odometer_width=128, odometer_height=72)
    assert drift["ego"]["position_error"] < drift["dead_reckoning"]["position_error"] / 3, drift


def test_bundled_challenge_ensemble_holds_the_128x72_odometer_and_another():
    """The challenge2021 ensemble: two 128x72 networks, the first being the bundled
    challenge2021_128x72's weights, read through the odometer's own camera, and along noisy expert
    steps in unseen houses it drifts far less than dead reckoning."""
    import torch

    from sb3_egonav.evaluation.odometry import odometry_drift
    from sb3_egonav.odometry import EnsembleVO

    ens = load_pretrained("challenge2021_128x72_ens")
    assert isinstance(ens.model, EnsembleVO) and len(ens.model.members) == 2
    assert ens.flip_average and ens.refine_iterations == 4
    single = load_pretrained("challenge2021_128x72")
    assert ens.contract == single.contract
    for key, value in single.model.state_dict().items():
        assert torch.equal(ens.model.members[0].state_dict()[key], value), key
    assert not torch.equal(ens.model.members[1].state_dict()["encoder.head.out.weight"],
                           single.model.state_dict()["encoder.head.out.weight"])
    drift = odometry_drift("pretrained:challenge2021_128x72_ens+manhattan", preset="challenge2021", n_episodes=2,
                           steps=60, seed=5)
    assert drift["ego"]["position_error"] < drift["dead_reckoning"]["position_error"] / 3, drift


def test_bundled_challenge_ego_policy_keeps_its_rule_and_navigates_without_gps():
    """ego_policy_challenge2021 was trained with the challenge ensemble and walls in the loop and
    the 0.15 m stopping rule: it carries the rule, and with that odometer (no GPS+Compass) it
    makes progress towards the goal in unseen houses."""
    from sb3_egonav.evaluation import evaluate
    from sb3_egonav.rollout.models import load_sb3_model

    info = model_info("ego_policy_challenge2021")
    assert info["kind"] == "policy" and "--localization ego" in info["commands"][0]
    assert "--stop-within 0.15" in info["commands"][0]
    model = load_sb3_model(pretrained_path("ego_policy_challenge2021"), device="cpu", acting_only=True)
    assert model.policy.stop_within == 0.15
    res = evaluate("pretrained:ego_policy_challenge2021", preset="challenge2021", split="val", localization="ego",
                   odometer="pretrained:challenge2021_128x72_ens+manhattan", n_episodes=3, progress=False,
                   device="cpu", n_workers=1)
    assert np.mean([r.metrics["softspl"] for r in res.records]) > 0.3, [r.metrics for r in res.records]
