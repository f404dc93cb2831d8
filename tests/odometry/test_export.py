"""export_odometer: inference defaults stored in the checkpoint, local paths dropped, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_egonav.cli import main as cli_main
from sb3_egonav.odometry.dataset import EgomotionDataset
from sb3_egonav.odometry.export import export_odometer
from sb3_egonav.odometry.models import flip_actions
from sb3_egonav.odometry.odometer import Odometer
from sb3_egonav.pipelines.train_odometer import train_odometer
from tests.odometry.synthetic import make_synthetic_dataset


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("exp")
    data = make_synthetic_dataset(root / "data", {"train": 200, "val-unseen": 50})
    geo = train_odometer(data, root / "geo.pt", epochs=1, batch_size=50, progress=False,
                         geometric_inputs=True, refine_iterations=3, device="cpu")
    plain = train_odometer(data, root / "plain.pt", epochs=1, batch_size=50, progress=False, device="cpu")
    return data, geo, plain


def test_export_sets_the_inference_defaults(trained: tuple[Path, Path, Path], tmp_path: Path) -> None:
    data, geo, _plain = trained
    src = Odometer.load(geo)
    assert src.refine_iterations == 3 and not src.flip_average
    assert Path(src.trained_on["dataset"]).is_absolute()
    out = export_odometer(geo, tmp_path / "sub" / "geo_export.pt", flip_average=True, refine_iterations=2)
    odo = Odometer.load(out)
    assert odo.flip_average and odo.refine_iterations == 2
    assert odo.trained_on["dataset"] == data.name
    assert "flip-averaged" in repr(odo) and "x2" in repr(odo)
    # the defaults give the same predictions as asking for the options explicitly
    b = EgomotionDataset(data, "val-unseen").get_batch(np.arange(16))
    explicit = Odometer.load(geo, flip_average=True, refine_iterations=2)
    np.testing.assert_allclose(odo.predict_inputs(b["x"], b["action"]),
                               explicit.predict_inputs(b["x"], b["action"]), atol=1e-6)
    # and explicit arguments still override the stored defaults
    assert not Odometer.load(out, flip_average=False).flip_average
    assert Odometer.load(out, refine_iterations=5).refine_iterations == 5


def test_flip_average_is_exactly_mirror_equivariant(trained: tuple[Path, Path, Path]) -> None:
    data, geo, _plain = trained
    odo = Odometer.load(geo, flip_average=True)
    with torch.no_grad():  # a constant yaw bias, as a network may keep after training
        odo.model.encoder.head.out.bias[3] += 0.5
    b = EgomotionDataset(data, "val-unseen").get_batch(np.arange(16))
    pred = odo.predict_inputs(b["x"], b["action"])
    mirrored = odo.predict_inputs(b["x"][..., ::-1].copy(),
                                  flip_actions(torch.as_tensor(b["action"])).numpy())
    np.testing.assert_allclose(mirrored, pred * np.array([1.0, -1.0, 1.0, -1.0]), atol=1e-5)
    biased = Odometer.load(geo)
    with torch.no_grad():
        biased.model.encoder.head.out.bias[3] += 0.5
    raw = biased.predict_inputs(b["x"], b["action"])
    raw_m = biased.predict_inputs(b["x"][..., ::-1].copy(),
                                  flip_actions(torch.as_tensor(b["action"])).numpy())
    assert np.abs(raw_m[:, 3] + raw[:, 3]).mean() > 0.5 * biased.std[3]  # not equivariant


def test_export_errors(trained: tuple[Path, Path, Path], tmp_path: Path) -> None:
    _data, geo, plain = trained
    with pytest.raises(FileNotFoundError, match="does not exist"):
        export_odometer(tmp_path / "missing.pt", tmp_path / "x.pt")
    with pytest.raises(ValueError, match="geometric-input odometers only"):
        export_odometer(plain, tmp_path / "x.pt", refine_iterations=2)
    with pytest.raises(ValueError, match=">= 1"):
        export_odometer(geo, tmp_path / "x.pt", refine_iterations=0)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.pt"):
        export_odometer(bad, tmp_path / "x.pt")
    assert cli_main(["export-odometer", str(bad), str(tmp_path / "x.pt")]) == 1  # the message names the file
    assert cli_main(["export-odometer", str(geo), str(tmp_path / "cli.pt"), "--flip-average",
                     "--refine-iterations", "4"]) == 0
    assert Odometer.load(tmp_path / "cli.pt").refine_iterations == 4


def test_export_drops_the_path_of_a_fine_tuning_start(trained: tuple[Path, Path, Path],
                                                      tmp_path: Path) -> None:
    data, _geo, plain = trained
    tuned = train_odometer(data, tmp_path / "tuned.pt", epochs=1, batch_size=50, progress=False,
                           device="cpu", init_from=plain)
    assert Odometer.load(tuned).train_info["hparams"]["init_from"] == str(plain)
    out = Odometer.load(export_odometer(tuned, tmp_path / "tuned_export.pt"))
    assert out.train_info["hparams"]["init_from"] == Path(plain).name
    assert out.train_info["history"] == Odometer.load(tuned).train_info["history"]
