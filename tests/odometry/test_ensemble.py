"""Odometer ensembles: the mean of the members' own predictions, saved and loaded as one
odometer, and refused where the members do not share an input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_egonav.cli import main as cli_main
from sb3_egonav.odometry.dataset import EgomotionDataset
from sb3_egonav.odometry.ensemble import ensemble_odometers
from sb3_egonav.odometry.export import export_odometer
from sb3_egonav.odometry.keyframe import KeyframeOdometer
from sb3_egonav.odometry.models import EnsembleVO, build_model
from sb3_egonav.odometry.odometer import Odometer
from sb3_egonav.pipelines.train_odometer import train_odometer
from tests.odometry.synthetic import make_synthetic_dataset

_TRAIN = {"epochs": 1, "batch_size": 50, "progress": False, "device": "cpu"}


@pytest.fixture(scope="module")
def members(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two geometric-input odometers trained on datasets of other seeds (so other stds), a
    plain one and one at another resolution."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("ens")
    a = make_synthetic_dataset(root / "a", {"train": 200, "val-unseen": 50}, seed=0)
    b = make_synthetic_dataset(root / "b", {"train": 200, "val-unseen": 50}, seed=1)
    small = make_synthetic_dataset(root / "s", {"train": 100, "val-unseen": 20}, height=36, width=36)
    return {
        "data": a,
        "geo_a": train_odometer(a, root / "geo_a.pt", geometric_inputs=True, refine_iterations=2, seed=0, **_TRAIN),
        "geo_b": train_odometer(b, root / "geo_b.pt", geometric_inputs=True, refine_iterations=2, seed=1, **_TRAIN),
        "plain_a": train_odometer(a, root / "plain_a.pt", seed=0, **_TRAIN),
        "plain_b": train_odometer(b, root / "plain_b.pt", seed=1, **_TRAIN),
        "geo_small": train_odometer(small, root / "geo_s.pt", geometric_inputs=True, seed=0, **_TRAIN),
    }


def _batch(members: dict[str, Path]) -> dict[str, np.ndarray]:
    return EgomotionDataset(members["data"], "val-unseen").get_batch(np.arange(20))


@pytest.mark.parametrize("kind", ["geo", "plain"])
@pytest.mark.parametrize("flip", [False, True])
def test_an_ensemble_predicts_the_mean_of_its_members(members: dict[str, Path], kind: str, flip: bool,
                                                      tmp_path: Path) -> None:
    a, b = Odometer.load(members[f"{kind}_a"], flip_average=flip), Odometer.load(members[f"{kind}_b"], flip_average=flip)
    assert not np.allclose(a.std, b.std)  # the rescaling to one normalization is exercised
    ens = Odometer.load(export_odometer([members[f"{kind}_a"], members[f"{kind}_b"]], tmp_path / "e.pt",
                                        flip_average=flip))
    assert isinstance(ens.model, EnsembleVO) and ens.flip_average == flip
    batch = _batch(members)
    x, acts = batch["x"], batch["action"]
    expected = 0.5 * (a.predict_inputs(x, acts) + b.predict_inputs(x, acts))
    np.testing.assert_allclose(ens.predict_inputs(x, acts), expected, atol=1e-5)
    assert not np.allclose(expected, a.predict_inputs(x, acts), atol=1e-4)  # the members differ
    src, tgt = {"depth": x[0, :1]}, {"depth": x[0, 1:2]}
    np.testing.assert_allclose(ens.predict(src, tgt, int(acts[0])),
                               0.5 * (a.predict(src, tgt, int(acts[0])) + b.predict(src, tgt, int(acts[0]))),
                               atol=1e-5)


def test_a_geometric_ensemble_refines_every_member(members: dict[str, Path], tmp_path: Path) -> None:
    out = export_odometer([members["geo_a"], members["geo_b"]], tmp_path / "e.pt", refine_iterations=3)
    ens = Odometer.load(out)
    assert ens.refine_iterations == 3 and all(m.iterations == 3 for m in ens.model.members)
    ens.model.iterations = 1
    assert [m.iterations for m in ens.model.members] == [1, 1]
    a, b = Odometer.load(members["geo_a"]), Odometer.load(members["geo_b"])
    x = _batch(members)["x"]
    src, tgt, start = {"depth": x[1, :1]}, {"depth": x[1, 1:2]}, (0.3, 0.02, 0.1)
    ens.model.iterations = a.model.iterations = b.model.iterations = 2
    np.testing.assert_allclose(ens.predict_from(src, tgt, 4, start),
                               0.5 * (a.predict_from(src, tgt, 4, start) + b.predict_from(src, tgt, 4, start)),
                               atol=1e-5)
    with pytest.warns(UserWarning, match="consecutive pairs only"):  # keyframes take it as one network
        assert isinstance(KeyframeOdometer(ens), KeyframeOdometer)
    info = ens.train_info["ensemble"]
    assert len(info) == 2 and ens.trained_on["dataset"] == ["a", "b"]
    plain = Odometer.load(export_odometer([members["plain_a"], members["plain_b"]], tmp_path / "p.pt"))
    assert plain.refine_iterations is None
    with pytest.raises(ValueError, match="geometric-input odometers only"):
        export_odometer([members["plain_a"], members["plain_b"]], tmp_path / "x.pt", refine_iterations=2)


def test_the_command_line_writes_an_ensemble(members: dict[str, Path], tmp_path: Path) -> None:
    dst = tmp_path / "cli.pt"
    assert cli_main(["export-odometer", str(members["geo_a"]), str(members["geo_b"]), str(dst),
                     "--flip-average", "--refine-iterations", "2"]) == 0
    ens = Odometer.load(dst)
    assert isinstance(ens.model, EnsembleVO) and len(ens.model.members) == 2 and ens.flip_average
    assert cli_main(["export-odometer", str(members["geo_a"]), str(members["geo_small"]), str(tmp_path / "y.pt")]) == 1
    assert not (tmp_path / "y.pt").exists()


def test_members_that_do_not_share_an_input_are_refused(members: dict[str, Path], tmp_path: Path) -> None:
    geo_a = Odometer.load(members["geo_a"])
    with pytest.raises(ValueError, match="at least two"):
        ensemble_odometers([geo_a])
    with pytest.raises(ValueError, match="member 1 contract height=36, member 0 40"):
        ensemble_odometers([geo_a, Odometer.load(members["geo_small"])])
    with pytest.raises(ValueError, match="geometry"):
        ensemble_odometers([geo_a, Odometer.load(members["plain_a"])])
    noisy = Odometer.load(members["geo_b"])
    noisy.trained_on = {**noisy.trained_on, "depth_noise": 1.0}
    with pytest.raises(ValueError, match="trained_on depth_noise=1.0"):
        ensemble_odometers([geo_a, noisy])
    nested = Odometer.load(export_odometer([members["geo_a"], members["geo_b"]], tmp_path / "e.pt"))
    with pytest.raises(ValueError, match="ensemble already"):
        ensemble_odometers([nested, geo_a])
    with pytest.raises(ValueError, match="at least one source"):
        export_odometer([], tmp_path / "z.pt")
    with pytest.raises(ValueError, match="another ensemble"):
        build_model({"name": "ensemble", "members": [nested.model_config, geo_a.model_config]})
    with pytest.raises(ValueError, match="lists its members"):
        build_model({"name": "ensemble", "members": "geo_a.pt"})
