"""Per-step evaluation on the val splits and drift along expert episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_egonav.evaluation.odometry import evaluate_odometer, odometry_drift
from sb3_egonav.odometry.dataset import EgomotionDataset
from sb3_egonav.pipelines.train_odometer import train_odometer
from tests.odometry.synthetic import make_synthetic_dataset


def test_evaluate_odometer_reports_and_plots(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    root = make_synthetic_dataset(tmp_path / "ego", {"train": 300, "val-seen": 60, "val-unseen": 60})
    ckpt = train_odometer(root, tmp_path / "vo.pt", epochs=3, batch_size=32, lr=1e-3, progress=False)
    res = evaluate_odometer(ckpt, root, plot_path=tmp_path / "hist.png", return_errors=True)
    assert set(res) == {"val-seen", "val-unseen"}
    r = res["val-unseen"]
    assert r["n"] == 60 and r["errors"].shape == (60, 4)
    # dead reckoning's error, computed independently: nominal 0.25 m forward, 10 deg turns
    val = EgomotionDataset(root, "val-unseen")
    nominal = np.zeros((len(val), 4))
    nominal[val.actions == MOVE_FORWARD, 0] = 0.25
    nominal[val.actions == TURN_LEFT, 3] = np.radians(10)
    nominal[val.actions == TURN_RIGHT, 3] = -np.radians(10)
    dr_abs = np.abs(nominal - val.egomotion)
    assert r["dead_reckoning"]["mae_x"] == pytest.approx(dr_abs[:, 0].mean(), rel=1e-5)
    assert r["dead_reckoning"]["mae_yaw"] == pytest.approx(dr_abs[:, 3].mean(), rel=1e-5)
    assert r["mae_x"] == pytest.approx(np.abs(r["errors"][:, 0]).mean())
    assert r["collision"]["n"] == 0
    assert (tmp_path / "hist.png").stat().st_size > 1000
    with pytest.raises(FileNotFoundError):
        evaluate_odometer(ckpt, tmp_path / "nowhere")


def test_drift_oracle_is_exact_and_dead_reckoning_drifts_under_noise() -> None:
    res = odometry_drift("oracle", "noisy", "tiny", n_episodes=2, steps=25, width=16, height=16)
    assert res["ego"]["position_error"] < 1e-6 and res["ego"]["heading_error"] < 1e-6
    assert res["dead_reckoning"]["position_error"] > 1e-3
    assert len(res["ego"]["position_curve"]) == 26
    same = odometry_drift("dead_reckoning", "noisy", "tiny", n_episodes=2, steps=25,
                          width=16, height=16)
    assert same["ratio_position"] == pytest.approx(1.0)


def test_drift_along_a_collision_walk_and_a_policys_own_paths() -> None:
    """The blind walk collides far more often than the expert, and dead reckoning, blind to
    blocked moves, drifts more there; a policy's own paths are measured the same way."""
    kw = dict(n_episodes=3, steps=40, width=16, height=16)
    expert = odometry_drift("dead_reckoning", "habitat2019", "tiny", **kw)
    walk = odometry_drift("dead_reckoning", "habitat2019", "tiny", agent="walk", **kw)
    oracle = odometry_drift("oracle", "habitat2019", "tiny", agent="walk", **kw)
    assert walk["agent"] == "walk" and expert["agent"] == "expert"
    assert walk["collision_rate"] > 0.2 > expert["collision_rate"], (walk["collision_rate"], expert["collision_rate"])
    assert walk["mean_steps"] == 40  # the walk never stops
    # the noiseless preset: dead reckoning errs only where a move was blocked or slid
    assert walk["dead_reckoning"]["position_error"] > 5 * max(expert["dead_reckoning"]["position_error"], 1e-3)
    assert oracle["ego"]["position_error"] < 1e-6
    policy = odometry_drift("oracle", "habitat2019", "val", n_episodes=2, steps=15, width=64, height=64,
                            agent="pretrained:gt_policy")
    again = odometry_drift("oracle", "habitat2019", "val", n_episodes=2, steps=15, width=64, height=64,
                           agent="pretrained:gt_policy")
    assert policy["agent"] == "pretrained:gt_policy" and policy["ego"]["position_error"] < 1e-6
    assert policy["dead_reckoning"]["position_curve"] == again["dead_reckoning"]["position_curve"]  # seeded
    with pytest.raises(ValueError, match="unknown agent"):
        odometry_drift("oracle", "habitat2019", "tiny", agent="wander", **kw)
    with pytest.raises(ValueError, match="exploration is the expert's"):
        odometry_drift("oracle", "habitat2019", "tiny", agent="walk", exploration=0.2, **kw)


def test_the_collision_walker_runs_forward_then_turns_one_way() -> None:
    from sb3_egonav.agents import CollisionWalker

    walker = CollisionWalker(run=(3, 3), turns=(2, 2), seed=0)
    acts = [walker.act() for _ in range(10)]
    assert acts[:3] == [MOVE_FORWARD] * 3 and acts[3] == acts[4] in (TURN_LEFT, TURN_RIGHT)
    assert acts[5:8] == [MOVE_FORWARD] * 3
    walker.reset()
    assert walker.act() == MOVE_FORWARD
    with pytest.raises(ValueError, match="run must be a range"):
        CollisionWalker(run=(0, 3))


def test_depth_registration_drifts_far_less_than_dead_reckoning_under_noise() -> None:
    pytest.importorskip("small_gicp")
    res = odometry_drift("gicp", "noisy", "tiny", n_episodes=3, steps=40, width=32, height=32)
    assert res["dead_reckoning"]["position_error"] > 0.05
    assert res["ratio_position"] > 3.0, res["ratio_position"]


def test_per_step_errors_of_a_bundled_odometer_by_name(tmp_path: Path) -> None:
    """``pretrained:<name>`` names a bundled network; a composite (its corrections need whole
    episodes) and a bundled policy are refused with the reason."""
    from sb3_egonav.pipelines.collect import collect_egomotion

    collect_egomotion(tmp_path, preset="noisy", split="val-unseen", env_split="tiny", pairs_per_scene=4,
                      pairs_per_episode=2, n_workers=0, progress=False)
    res = evaluate_odometer("pretrained:noisy", tmp_path)
    assert res["val-unseen"]["n"] == 12 and res["val-unseen"]["mae_translation"] < 0.05
    with pytest.raises(ValueError, match="composite"):
        evaluate_odometer("pretrained:noisy+manhattan", tmp_path)
    with pytest.raises(ValueError, match="bundled policy"):
        evaluate_odometer("pretrained:gt_policy", tmp_path)
