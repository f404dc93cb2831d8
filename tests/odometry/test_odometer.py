"""Tests of the Odometer checkpoint contract, the oracle and dead-reckoning odometers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.odometry.models import build_model, default_model_config
from sb3_egonav.odometry.odometer import DeadReckoningOdometer, Odometer, OracleOdometer

CONTRACT = {"width": 64, "height": 64, "hfov": 90.0, "camera_height": 1.25, "camera_tilt": 0.0,
            "min_depth": 0.0, "max_depth": 10.0, "channels": "depth", "action_conditioning": True}
SENSORS = {**{k: v for k, v in CONTRACT.items() if k not in ("channels", "action_conditioning")},
           "rgb": False, "preset": "habitat2019", "actuation_noise": "none",
           "noise_multiplier": 1.0, "depth_noise": 0.0}


def _odometer(flip_average: bool = False) -> Odometer:
    torch.manual_seed(0)
    cfg = default_model_config("paper", 64, 64, action_conditioning=True)
    return Odometer(build_model(cfg), cfg, CONTRACT, [0.1, 0.01, 1e-4, 0.1],
                    trained_on={"preset": "habitat2019", "actuation_noise": "none"},
                    flip_average=flip_average)


def test_save_load_round_trip(tmp_path: Path) -> None:
    odo = _odometer()
    path = odo.save(tmp_path / "vo.pt")
    again = Odometer.load(path)
    rng = np.random.default_rng(0)
    a, b = rng.random((1, 64, 64), dtype=np.float32), rng.random((1, 64, 64), dtype=np.float32)
    np.testing.assert_allclose(odo.predict(a, b, MOVE_FORWARD), again.predict(a, b, MOVE_FORWARD))
    assert again.predict(a, b, STOP).tolist() == [0.0, 0.0, 0.0, 0.0]
    from_bytes = Odometer.load(odo.to_bytes())
    np.testing.assert_allclose(from_bytes.predict(a, b, TURN_LEFT), odo.predict(a, b, TURN_LEFT))
    # observation-dict form (the wrapper-level protocol)
    np.testing.assert_allclose(odo.predict({"depth": a}, {"depth": b}, TURN_LEFT, info={}),
                               odo.predict(a, b, TURN_LEFT))
    batch = odo.predict_batch(np.stack([a, a]), np.stack([b, b]), np.array([TURN_LEFT, STOP]))
    np.testing.assert_allclose(batch[0], odo.predict(a, b, TURN_LEFT), atol=1e-6)
    assert batch[1].tolist() == [0.0] * 4


def test_an_odometer_sent_to_worker_processes_owns_its_input_buffers() -> None:
    """multiprocessing's pickler hands torch tensors over as shared memory: two evaluation
    workers given one Odometer object used to write their inputs into one buffer (a race that
    gave wrong egomotion and wrong traces). Each unpickled copy now has buffers of its own."""
    import pickle
    from multiprocessing.reduction import ForkingPickler

    import torch.multiprocessing  # noqa: F401 - registers the shared-memory tensor reductions

    odo = _odometer(flip_average=True)
    first, second = (pickle.loads(bytes(ForkingPickler.dumps(odo))) for _ in range(2))  # one per worker
    for buf in ("_x1", "_a1", "_init1"):
        assert not getattr(first, buf).is_shared(), buf
        getattr(first, buf).fill_(1)  # written in one copy, seen in no other
        assert float(getattr(second, buf).abs().sum()) == 0.0 and float(getattr(odo, buf).abs().sum()) == 0.0
    assert first._x1_dev is first._x1  # on the CPU the device buffer stays the same tensor
    rng = np.random.default_rng(1)
    a, b = rng.random((1, 64, 64), dtype=np.float32), rng.random((1, 64, 64), dtype=np.float32)
    want = odo.predict(a, b, MOVE_FORWARD)
    first.predict(b, a, TURN_LEFT)  # another input in one copy leaves the other's alone
    np.testing.assert_allclose(second.predict(a, b, MOVE_FORWARD), want, rtol=1e-5, atol=1e-7)


def test_flip_averaging_is_mirror_symmetric() -> None:
    odo = _odometer(flip_average=True)
    rng = np.random.default_rng(1)
    a, b = rng.random((1, 64, 64), dtype=np.float32), rng.random((1, 64, 64), dtype=np.float32)
    p = odo.predict(a, b, TURN_LEFT)
    q = odo.predict(a[..., ::-1].copy(), b[..., ::-1].copy(), TURN_RIGHT)
    np.testing.assert_allclose(q, p * np.array([1, -1, 1, -1]), atol=1e-5)
    pb = odo.predict_batch(a[None], b[None], np.array([TURN_LEFT]))
    np.testing.assert_allclose(pb[0], p, atol=1e-5)


def _geometric_odometer() -> Odometer:
    torch.manual_seed(0)
    geometry = {k: CONTRACT[k] for k in ("hfov", "camera_height", "camera_tilt", "min_depth", "max_depth")}
    geometry.update(forward_step=0.25, turn_angle=10.0)
    cfg = default_model_config("paper", 64, 64, geometry=geometry, iterations=3,
                               conv_channels=[8, 8, 8], embed_dim=32)
    return Odometer(build_model(cfg), cfg, CONTRACT, [0.1, 0.01, 1e-4, 0.1], flip_average=True,
                    motion={"forward_step": 0.25, "turn_angle": 10.0})


def test_traced_single_steps_match_eager_and_follow_weight_changes() -> None:
    import pickle

    odo, eager = _geometric_odometer(), _geometric_odometer()
    eager.trace = False
    rng = np.random.default_rng(2)
    a = rng.random((1, 64, 64), dtype=np.float32) * 0.5 + 0.1
    b = np.clip(a + 0.02 * rng.standard_normal((1, 64, 64)).astype(np.float32), 0, 1)
    for action in (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT):
        np.testing.assert_allclose(odo.predict(a, b, action), eager.predict(a, b, action), atol=1e-6)
    assert odo._traced is not None and eager._traced is None
    first = odo._traced
    # in-place weight changes (an optimizer step) and a new pass count re-make the trace
    with torch.no_grad():
        for net in (odo.model, eager.model):
            next(net.parameters()).add_(0.05)
    np.testing.assert_allclose(odo.predict(a, b, TURN_LEFT), eager.predict(a, b, TURN_LEFT), atol=1e-6)
    assert odo._traced is not first
    odo.model.iterations = eager.model.iterations = 1
    np.testing.assert_allclose(odo.predict(a, b, TURN_LEFT), eager.predict(a, b, TURN_LEFT), atol=1e-6)
    # a replaced network drops the trace
    import copy

    odo.model = copy.deepcopy(eager.model)
    assert odo._traced is None
    np.testing.assert_allclose(odo.predict(a, b, TURN_RIGHT), eager.predict(a, b, TURN_RIGHT), atol=1e-6)
    # pickles without the trace and traces again after loading
    again = pickle.loads(pickle.dumps(odo))
    assert again._traced is None
    np.testing.assert_allclose(again.predict(a, b, MOVE_FORWARD), eager.predict(a, b, MOVE_FORWARD), atol=1e-6)


def test_traced_batches_match_eager_per_batch_size_and_follow_weight_changes(monkeypatch) -> None:
    import pickle

    import sb3_egonav.odometry.odometer as odometer_module

    monkeypatch.setattr(odometer_module, "_BATCH_TRACES", 2)
    odo, eager = _geometric_odometer(), _geometric_odometer()
    eager.trace = False
    rng = np.random.default_rng(3)

    def batch(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = rng.random((n, 1, 64, 64), dtype=np.float32) * 0.5 + 0.1
        b = np.clip(a + 0.02 * rng.standard_normal(a.shape).astype(np.float32), 0, 1)
        return a, b, rng.integers(1, 4, n)

    for n in (3, 5, 3):
        src, tgt, actions = batch(n)
        np.testing.assert_allclose(odo.predict_batch(src, tgt, actions), eager.predict_batch(src, tgt, actions),
                                   atol=1e-6)
    assert sorted(k[0] for k in odo._batch_traces) == [6, 10]  # one per size (flip-averaged rows)
    assert not eager._batch_traces
    with torch.no_grad():  # an optimizer step re-makes the trace
        for net in (odo.model, eager.model):
            next(net.parameters()).add_(0.05)
    np.testing.assert_allclose(odo.predict_batch(src, tgt, actions), eager.predict_batch(src, tgt, actions), atol=1e-6)
    odo.predict_batch(*batch(1))  # a third size: the oldest trace goes
    assert len(odo._batch_traces) == 2 and (2,) == next(reversed(odo._batch_traces))[:1]
    assert not pickle.loads(pickle.dumps(odo))._batch_traces


def test_refine_iterations_are_validated() -> None:
    odo = _geometric_odometer()
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="refine iterations must be an integer >= 1"):
            odo.model.iterations = bad
    cfg, model = odo.model_config, odo.model
    with pytest.raises(ValueError, match="refine iterations"):
        Odometer(model, cfg, CONTRACT, [0.1, 0.01, 1e-4, 0.1], refine_iterations=0)
    assert Odometer(model, cfg, CONTRACT, [0.1, 0.01, 1e-4, 0.1], refine_iterations=2).refine_iterations == 2


def test_tracing_failure_falls_back_to_eager(monkeypatch: pytest.MonkeyPatch) -> None:
    odo, eager = _geometric_odometer(), _geometric_odometer()
    eager.trace = False

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("no tracer here")

    monkeypatch.setattr(torch.jit, "trace", broken)
    rng = np.random.default_rng(3)
    a, b = rng.random((1, 64, 64), dtype=np.float32), rng.random((1, 64, 64), dtype=np.float32)
    with pytest.warns(UserWarning, match="tracing failed .*no tracer here"):
        p = odo.predict(a, b, MOVE_FORWARD)
    assert odo.trace is False
    np.testing.assert_allclose(p, eager.predict(a, b, MOVE_FORWARD), atol=1e-6)


def test_check_compatible_names_each_mismatch() -> None:
    odo = _odometer()
    odo.check_compatible(SENSORS)  # matches
    bad = {**SENSORS, "width": 128, "height": 128, "hfov": 70.0, "max_depth": 5.0}
    with pytest.raises(ValueError) as exc:
        odo.check_compatible(bad)
    msg = str(exc.value)
    assert "checkpoint expects 64x64 depth, env gives 128x128" in msg
    assert "hfov 90 deg, env gives 70 deg" in msg
    assert "max depth 10 m, env gives 5 m" in msg
    with pytest.warns(UserWarning, match="actuation_noise"):
        odo.check_compatible({**SENSORS, "actuation_noise": "ilqr"})


def test_check_contract_names_missing_or_other_rgb() -> None:
    from sb3_egonav.odometry.odometer import check_contract

    rgbd = {**SENSORS, "channels": "rgbd", "rgb": True, "textures": True}
    assert check_contract(rgbd, {**SENSORS, "rgb": True, "textures": True}) == []
    (msg,) = check_contract(rgbd, {**SENSORS, "rgb": False})
    assert "expects RGB-D input, env gives depth only" in msg and "odometer_rgb=True" in msg
    (msg,) = check_contract(rgbd, {**SENSORS, "rgb": True, "textures": False})
    assert "trained on textured RGB, env gives flat-coloured RGB" in msg
    old = {k: v for k, v in rgbd.items() if k != "textures"}  # recorded before textures existed: flat
    (msg,) = check_contract(old, {**SENSORS, "rgb": True, "textures": True})
    assert "trained on flat-coloured RGB, env gives textured RGB (textures=False" in msg
    assert check_contract({**SENSORS, "channels": "depth"}, {**SENSORS, "rgb": True, "textures": True}) == []


def test_corrupted_and_foreign_files(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00\x01 definitely not a checkpoint")
    with pytest.raises(ValueError, match="garbage.pt"):
        Odometer.load(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ValueError, match="foreign.pt is not an sb3_egonav odometer checkpoint"):
        Odometer.load(foreign)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(_odometer().to_bytes()[:5000])
    with pytest.raises(ValueError, match="truncated.pt"):
        Odometer.load(truncated)
    broken = _odometer().state()
    broken["state_dict"].pop("fc.0.weight")
    torch.save(broken, tmp_path / "broken.pt")
    with pytest.raises(ValueError, match="broken.pt: corrupted"):
        Odometer.load(tmp_path / "broken.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        Odometer.load(tmp_path / "missing.pt")
    for bad, message in ((garbage, "garbage.pt"), (foreign, "foreign.pt is not an sb3_egonav"),
                         (tmp_path / "missing.pt", "missing.pt")):
        with pytest.raises((ValueError, FileNotFoundError), match=message):
            Odometer.read_contract(bad)
    no_contract = _odometer().state()
    no_contract.pop("contract")
    torch.save(no_contract, tmp_path / "no_contract.pt")
    with pytest.raises(ValueError, match="no_contract.pt: corrupted odometer checkpoint \\(contract"):
        Odometer.read_contract(tmp_path / "no_contract.pt")


def test_read_contract_equals_the_loaded_odometers(tmp_path: Path) -> None:
    odo = _odometer()
    (tmp_path / "vo.pt").write_bytes(odo.to_bytes())
    assert dict(Odometer.read_contract(tmp_path / "vo.pt")) == dict(Odometer.load(tmp_path / "vo.pt").contract)
    assert dict(Odometer.read_contract(odo.to_bytes())) == dict(odo.contract)


def test_oracle_and_dead_reckoning() -> None:
    info = {"egomotion": np.array([0.2, 0.01, 0.0, 0.05])}
    assert OracleOdometer().predict({}, {}, MOVE_FORWARD, info=info).tolist() == [0.2, 0.01, 0.0, 0.05]
    with pytest.raises(ValueError, match="egomotion"):
        OracleOdometer().predict({}, {}, MOVE_FORWARD, info={})
    dr = DeadReckoningOdometer(0.25, 30.0)
    assert dr.predict(None, None, MOVE_FORWARD).tolist() == [0.25, 0.0, 0.0, 0.0]
    assert dr.predict(None, None, TURN_RIGHT)[3] == pytest.approx(-math.radians(30))
    assert dr.predict(None, None, STOP).tolist() == [0.0] * 4
    with pytest.raises(ValueError, match="unknown action"):
        dr.predict(None, None, 7)


def test_predict_from_the_nominal_motion_equals_predict() -> None:
    import pickle

    from sb3_egonav.actions import NO_ACTION

    odo, eager = _geometric_odometer(), _geometric_odometer()
    eager.trace = False
    rng = np.random.default_rng(3)
    a = {"depth": rng.random((1, 64, 64), dtype=np.float32) * 0.5 + 0.1}
    b = {"depth": np.clip(a["depth"] + 0.02 * rng.standard_normal((1, 64, 64)).astype(np.float32), 0, 1)}
    nominal = {MOVE_FORWARD: (0.25, 0.0, 0.0), TURN_LEFT: (0.0, 0.0, math.radians(10)),
               TURN_RIGHT: (0.0, 0.0, -math.radians(10))}
    for action, init in nominal.items():
        np.testing.assert_allclose(odo.predict_from(a, b, action, init), odo.predict(a, b, action),
                                   atol=1e-6)
    guess = (0.3, -0.05, math.radians(25))
    got = odo.predict_from(a, b, NO_ACTION, guess)
    assert odo._traced_from is not None
    np.testing.assert_allclose(got, eager.predict_from(a, b, NO_ACTION, guess), atol=1e-6)
    # mirror-equivariant like predict (flip-averaged)
    mirrored = odo.predict_from({"depth": a["depth"][..., ::-1].copy()},
                                {"depth": b["depth"][..., ::-1].copy()}, NO_ACTION,
                                (guess[0], -guess[1], -guess[2]))
    np.testing.assert_allclose(mirrored, got * np.array([1, -1, 1, -1]), atol=1e-5)
    again = pickle.loads(pickle.dumps(odo))
    assert again._traced_from is None
    np.testing.assert_allclose(again.predict_from(a, b, NO_ACTION, guess), got, atol=1e-6)
    with pytest.raises(ValueError, match="geometric-input"):
        _odometer().predict_from(a, b, NO_ACTION, guess)
