"""A short training run on a tiny synthetic dataset, checkpointing and resume."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_egonav.odometry.dataset import EgomotionDataset
from sb3_egonav.odometry.odometer import Odometer
from sb3_egonav.pipelines.train_odometer import normalization_std, train_odometer
from tests.odometry.synthetic import make_synthetic_dataset


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ego")
    return make_synthetic_dataset(root, {"train": 600, "val-seen": 100, "val-unseen": 100})


def test_training_beats_predicting_the_mean(synthetic: Path, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    out = train_odometer(
        synthetic, tmp_path / "vo.pt", epochs=6, batch_size=32, lr=1e-3, progress=False,
        log_dir=tmp_path / "tb",
    )
    odo = Odometer.load(out)
    history = odo.train_info["history"]
    assert len(history) == 6
    for split in ("val-seen", "val-unseen"):
        last = history[-1][split]
        assert last["loss"] < 0.5 * last["mean_baseline_loss"], (split, last)
        assert last["loss"] < history[0][split]["loss"]
    assert list((tmp_path / "tb").iterdir()), "TensorBoard events were written"
    # the checkpoint's predictions equal those of the trained network
    val = EgomotionDataset(synthetic, "val-unseen")
    b = val.get_batch(np.arange(8))
    pred = odo.predict_inputs(b["x"], b["action"])
    single = np.stack([odo.predict(b["x"][i, :1], b["x"][i, 1:], int(b["action"][i])) for i in range(8)])
    np.testing.assert_allclose(pred, single, atol=1e-5)
    assert odo.contract["width"] == 40 and odo.contract["channels"] == "depth"
    assert odo.trained_on["preset"] == "synthetic"


def test_resume_continues_from_the_last_epoch(synthetic: Path, tmp_path: Path, monkeypatch) -> None:
    """A run stopped after its second epoch and resumed ends with the weights and history of an
    uninterrupted run (the batch order, flips and optimiser state are restored)."""
    from sb3_egonav.pipelines import train_odometer as module

    torch.set_num_threads(1)
    kw = dict(epochs=3, batch_size=64, lr=1e-3, progress=False, model="resnet",
              model_kwargs={"base_width": 8, "blocks": [1, 1]})
    full_path = train_odometer(synthetic, tmp_path / "full.pt", **kw)
    full = Odometer.load(full_path)

    epoch = module._epoch

    def stop_at_the_third(run, number, *args, **kwargs):
        if number == 2:
            raise KeyboardInterrupt
        return epoch(run, number, *args, **kwargs)

    out = tmp_path / "vo.pt"
    monkeypatch.setattr(module, "_epoch", stop_at_the_third)
    with pytest.raises(KeyboardInterrupt):
        train_odometer(synthetic, out, **kw)
    assert len(Odometer.load(out).train_info["history"]) == 2
    monkeypatch.setattr(module, "_epoch", epoch)
    train_odometer(synthetic, out, **kw)
    resumed = Odometer.load(out)
    strip = [{k: v for k, v in h.items() if k != "seconds"} for h in full.train_info["history"]]
    assert [{k: v for k, v in h.items() if k != "seconds"} for h in resumed.train_info["history"]] == strip
    want, got = full.model.state_dict(), resumed.model.state_dict()
    assert want.keys() == got.keys()
    for key in want:
        assert torch.equal(want[key], got[key]), key
    with pytest.raises(ValueError, match="another configuration"):
        train_odometer(synthetic, out, **{**kw, "lr": 2e-3})


def test_normalization_std() -> None:
    y = np.array([[0.25, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.17], [0.0, 0.02, 0.0, -0.17]])
    std = normalization_std(y, flip_augment=True)
    assert std[2] == pytest.approx(1e-4)  # dz never varies: floor
    assert std[0] == pytest.approx(np.std(y[:, 0]), rel=1e-6)
    assert std[3] == pytest.approx(np.std(np.r_[y[:, 3], -y[:, 3]]), rel=1e-6)


def test_geometric_inputs_learn_noisy_egomotion_from_few_pairs(tmp_path: Path) -> None:
    """On real noisy-actuation pairs, the nominal-motion warp lets a small budget beat dead
    reckoning's yaw error by far, where the plain network does not learn it yet."""
    from sb3_egonav.pipelines.collect import collect_egomotion

    torch.set_num_threads(1)
    kw = dict(preset="noisy", env_split="tiny", pairs_per_episode=8, width=40, height=40,
              progress=False, n_workers=0)
    collect_egomotion(tmp_path / "ds", split="train", pairs_per_scene=200, seed=0, **kw)
    collect_egomotion(tmp_path / "ds", split="val-unseen", pairs_per_scene=40, seed=1, **kw)
    val = EgomotionDataset(tmp_path / "ds", "val-unseen")
    b = val.get_batch(np.arange(len(val)))
    turn = math.radians(10.0)
    nominal = {1: [0.25, 0, 0, 0], 2: [0, 0, 0, turn], 3: [0, 0, 0, -turn]}
    dr_yaw = np.abs(np.array([nominal[int(a)] for a in b["action"]]) - b["egomotion"])[:, 3].mean()
    yaw = {}
    for geo in (True, False):
        out = train_odometer(tmp_path / "ds", tmp_path / f"vo_{geo}.pt", epochs=8, batch_size=32,
                             lr=1e-3, progress=False, geometric_inputs=geo, refine_iterations=4,
                             device="cpu")
        odo = Odometer.load(out)
        err = np.abs(odo.predict_inputs(b["x"], b["action"]) - b["egomotion"])
        yaw[geo] = err[:, 3].mean()
    assert Odometer.load(tmp_path / "vo_True.pt").model_config["geometry"]["turn_angle"] == 10.0
    assert yaw[True] < 0.6 * dr_yaw, (yaw, dr_yaw)
    assert yaw[True] < 0.6 * yaw[False], (yaw, dr_yaw)


def test_geometric_inputs_errors_and_motion_contract(synthetic: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="action_conditioning"):
        train_odometer(synthetic, tmp_path / "a.pt", epochs=1, progress=False,
                       geometric_inputs=True, action_conditioning=False)
    with pytest.raises(ValueError, match="refine_iterations"):
        train_odometer(synthetic, tmp_path / "a.pt", epochs=1, progress=False,
                       geometric_inputs=True, refine_iterations=0)
    out = train_odometer(synthetic, tmp_path / "g.pt", epochs=1, batch_size=64, progress=False,
                         geometric_inputs=True, refine_iterations=2, device="cpu")
    odo = Odometer.load(out)
    contract = {**odo.contract, "forward_step": 0.25, "turn_angle": 10.0}
    odo.check_compatible(contract)
    with pytest.raises(ValueError, match="turn angle: checkpoint 10 deg"):
        odo.check_compatible({**contract, "turn_angle": 30.0})


def test_init_from_fine_tunes_an_existing_checkpoint(synthetic: Path, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    base = train_odometer(synthetic, tmp_path / "base.pt", epochs=3, batch_size=32, lr=1e-3,
                          progress=False, device="cpu")
    first = Odometer.load(base)
    # zero epochs of change: a tiny learning rate keeps the fine-tuned weights at the start's,
    # so the first epoch's validation loss is the base model's, not a random network's
    tuned = train_odometer(synthetic, tmp_path / "ft.pt", epochs=1, batch_size=32, lr=1e-9,
                           progress=False, device="cpu", init_from=base)
    odo = Odometer.load(tuned)
    assert odo.train_info["hparams"]["init_from"] == str(base)
    np.testing.assert_allclose(odo.std, first.std)
    for k, v in first.model.state_dict().items():
        torch.testing.assert_close(odo.model.state_dict()[k], v, atol=1e-6, rtol=0)
    fresh = train_odometer(synthetic, tmp_path / "fresh.pt", epochs=1, batch_size=32, lr=1e-9,
                           progress=False, device="cpu", seed=5)
    loss = {p: Odometer.load(p).train_info["history"][-1]["val-unseen"]["loss"] for p in (tuned, fresh)}
    assert loss[tuned] < 0.5 * loss[fresh], loss
    assert loss[tuned] == pytest.approx(first.train_info["history"][-1]["val-unseen"]["loss"], rel=1e-3)


def test_init_from_errors(synthetic: Path, tmp_path: Path) -> None:
    base = train_odometer(synthetic, tmp_path / "base.pt", epochs=1, batch_size=64, progress=False,
                          device="cpu")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        train_odometer(synthetic, tmp_path / "a.pt", epochs=1, progress=False,
                       init_from=tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="another network"):
        train_odometer(synthetic, tmp_path / "a.pt", epochs=1, progress=False, init_from=base,
                       model="resnet")
    with pytest.raises(ValueError, match="another network"):
        train_odometer(synthetic, tmp_path / "a.pt", epochs=1, progress=False, init_from=base,
                       geometric_inputs=True)
    other = make_synthetic_dataset(tmp_path / "other", {"train": 64}, width=48, height=48)
    with pytest.raises(ValueError, match="camera does not match"):
        train_odometer(other, tmp_path / "a.pt", epochs=1, progress=False, init_from=base)


def test_config_validates_before_reading_the_dataset(tmp_path) -> None:
    from sb3_egonav.pipelines.train_odometer import TrainOdometerConfig

    with pytest.raises(ValueError, match="epochs and batch_size must be >= 1"):
        TrainOdometerConfig(tmp_path / "missing", tmp_path / "o.pt", epochs=0)
    with pytest.raises(ValueError, match="unknown schedule 'linear'"):
        TrainOdometerConfig(tmp_path / "missing", tmp_path / "o.pt", schedule="linear")
    with pytest.raises(ValueError, match="needs action_conditioning"):
        TrainOdometerConfig(tmp_path / "missing", tmp_path / "o.pt", geometric_inputs=True, action_conditioning=False)
    cfg = TrainOdometerConfig(str(tmp_path / "d"), str(tmp_path / "o.pt"), init_from="pretrained:noisy")
    assert cfg.state_path == tmp_path / "o.pt.train_state"
    assert cfg.hparams()["init_from"] == "pretrained:noisy"


def test_an_rgbd_odometer_warps_grey_levels_records_textured_rgb_and_fits_only_such_envs(tmp_path: Path) -> None:
    from sb3_egonav.envs import PointNavEnv
    from sb3_egonav.pipelines.collect import collect_splits

    torch.set_num_threads(1)
    collect_splits(tmp_path / "ego", preset="habitat2019", pairs_per_scene=8, val_pairs_per_scene=4,
                   splits=("train", "val-unseen"), n_workers=1, env_split="tiny", pairs_per_episode=4,
                   width=40, height=40, rgb=True, progress=False)
    out = train_odometer(tmp_path / "ego", tmp_path / "vo.pt", channels="rgbd", geometric_inputs=True, epochs=1,
                         batch_size=8, progress=False)
    odo = Odometer.load(out)
    assert odo.contract["channels"] == "rgbd" and odo.contract["textures"] is True
    assert odo.model_config["photometric"] is True  # the grey levels are warped too
    depth_policy = PointNavEnv("habitat2019", "tiny", width=40, height=40, odometer_rgb=True)
    flat = PointNavEnv("habitat2019", "tiny", width=40, height=40, rgb=True, textures=False)
    try:
        odo.check_compatible(depth_policy.odometer_contract())
        with pytest.raises(ValueError, match="trained on textured RGB, env gives flat-coloured RGB"):
            odo.check_compatible(flat.odometer_contract())
    finally:
        depth_policy.close()
        flat.close()
