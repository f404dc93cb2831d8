"""LoCoBot actuation noise: exact truncated-normal moments, bounds, frames, determinism, errors.

Moments are checked against the analytic truncated-normal mean and variance (from the tables of
habitat-sim's PyRobot model, re-typed here independently of the module) within 5 standard errors:
SE(mean) = s / sqrt(n), SE(variance) = sqrt((m4 - s^4) / n) with the sample's own fourth central
moment. With a fixed seed and ~50 such checks at 5 SE the chance of a false failure is < 1e-4.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pytest

from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.sim.actuation_noise import (
    CONTROLLERS,
    ActuationNoiseModel,
    make_actuation_noise,
    normal_ppf,
)

# (mean along, mean lateral, mean rotation), (var along, var lateral, var rotation)
TABLE = {
    ("ilqr", "forward"): ((0.014, 0.009, 0.008), (0.006, 0.005, 0.004)),
    ("ilqr", "turn"): ((0.003, 0.003, 0.023), (0.002, 0.003, 0.012)),
    ("proportional", "forward"): ((0.017, 0.042, 0.031), (0.007, 0.023, 0.026)),
    ("proportional", "turn"): ((0.001, 0.005, 0.043), (0.001, 0.004, 0.017)),
    ("movebase", "forward"): ((0.074, 0.036, 0.189), (0.019, 0.033, 0.038)),
    ("movebase", "turn"): ((0.002, 0.003, 0.219), (0.0, 0.002, 0.019)),
}
N = 20_000
DEG = math.pi / 180.0


def _phi(x: float) -> float:
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def _cdf(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def truncated(mean: float, var: float, lower: float | None) -> tuple[float, float, float, float]:
    """(mean, variance, low, high) of N(mean, var) cut at +-3 std and optionally below ``lower``."""
    if var == 0.0:
        return mean, 0.0, mean, mean
    s = math.sqrt(var)
    a, b = -3.0, 3.0
    if lower is not None:
        a = max((lower - mean) / s, a)
    z = _cdf(b) - _cdf(a)
    d = (_phi(a) - _phi(b)) / z
    m = mean + s * d
    v = var * (1.0 + (a * _phi(a) - b * _phi(b)) / z - d * d)
    return m, v, mean + a * s, mean + b * s


def expected(controller: str, kind: str, amount: float, mult: float):
    """Per output component (dx, dy, dyaw): exact mean, variance, low and high bound."""
    means, variances = TABLE[(controller, kind)]
    lowers = [-0.95 * abs(amount), None, None] if kind == "forward" else [None, None, -0.95 * abs(amount)]
    raw = [truncated(m, v, lo) for m, v, lo in zip(means, variances, lowers)]
    sign = 1.0 if amount >= 0 else -1.0
    if kind == "forward":
        scale = [mult * sign, -mult * sign, mult]  # lateral is to the right in habitat
        offset = [amount, 0.0, 0.0]
    else:
        scale = [mult, -mult, mult * sign]
        offset = [0.0, 0.0, amount]
    out = []
    for (m, v, lo, hi), k, o in zip(raw, scale, offset):
        b1, b2 = o + k * lo, o + k * hi
        out.append((o + k * m, k * k * v, min(b1, b2), max(b1, b2)))
    return out


CASES = [
    (c, "forward", step, mult)
    for c in CONTROLLERS
    for step, mult in ((0.25, 1.0), (0.05, 1.0), (-0.25, 1.0), (0.25, 0.5))
] + [
    (c, "turn", angle, mult)
    for c in CONTROLLERS
    for angle, mult in ((10 * DEG, 1.0), (-10 * DEG, 1.0), (30 * DEG, 0.5), (-30 * DEG, 2.0))
]


def _check_moments(samples: np.ndarray, exp) -> None:
    n = len(samples)
    for j, (m, v, lo, hi) in enumerate(exp):
        x = samples[:, j]
        assert x.min() >= lo - 1e-12 and x.max() <= hi + 1e-12, (j, x.min(), x.max(), lo, hi)
        if v == 0.0:
            np.testing.assert_allclose(x, m, rtol=0, atol=1e-15)
            continue
        emp_mean, emp_var = x.mean(), x.var(ddof=1)
        m4 = np.mean((x - emp_mean) ** 4)
        se_mean = math.sqrt(emp_var / n)
        se_var = math.sqrt(max(m4 - emp_var**2, 0.0) / n)
        assert abs(emp_mean - m) < 5 * se_mean, (j, emp_mean, m, se_mean)
        assert abs(emp_var - v) < 5 * se_var, (j, emp_var, v, se_var)


@pytest.mark.parametrize("controller,kind,amount,mult", CASES)
def test_vectorized_moments_and_bounds(controller, kind, amount, mult):
    model = ActuationNoiseModel(controller, mult)
    samples = model.sample_many(kind, amount, N, np.random.default_rng(1234))
    assert samples.shape == (N, 3) and samples.dtype == np.float64
    _check_moments(samples, expected(controller, kind, amount, mult))


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_scalar_path_matches_vectorized(controller):
    model = ActuationNoiseModel(controller)
    for kind, amount, fn in (
        ("forward", 0.25, model.sample_forward),
        ("turn", -10 * DEG, model.sample_turn),
    ):
        rng = np.random.default_rng(7)
        scalar = np.array([fn(amount, rng) for _ in range(3000)])
        vector = model.sample_many(kind, amount, 3000, np.random.default_rng(7))
        np.testing.assert_allclose(scalar, vector, rtol=0, atol=1e-12)
        # and on its own the scalar stream has the right distribution
        _check_moments(scalar, expected(controller, kind, amount, 1.0))


def test_sample_dispatches_actions():
    model = ActuationNoiseModel("ilqr")
    step, turn = 0.25, 10 * DEG
    for action, fn, amount in (
        (MOVE_FORWARD, model.sample_forward, step),
        (TURN_LEFT, model.sample_turn, turn),
        (TURN_RIGHT, model.sample_turn, -turn),
    ):
        a = model.sample(action, step, turn, np.random.default_rng(3))
        b = fn(amount, np.random.default_rng(3))
        assert a == b
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    assert model.sample(STOP, step, turn, rng) == (0.0, 0.0, 0.0)
    assert rng.bit_generator.state == state  # STOP draws nothing
    # numpy integer action codes work too
    assert model.sample(np.int64(TURN_LEFT), step, turn, np.random.default_rng(3))[2] > 0


def test_directions_and_frame_convention():
    """Forward and turns overshoot on average; habitat's lateral (+X = right) is our -y."""
    model = ActuationNoiseModel("ilqr")
    rng = np.random.default_rng(0)
    fwd = model.sample_many("forward", 0.25, N, rng)
    assert fwd[:, 0].mean() > 0.25 and fwd[:, 0].min() > 0.0  # always some progress
    assert fwd[:, 1].mean() < 0.0  # drifts to the right
    left = model.sample_many("turn", 10 * DEG, N, rng)
    right = model.sample_many("turn", -10 * DEG, N, rng)
    assert left[:, 2].mean() > 10 * DEG and left[:, 2].min() >= 0.05 * 10 * DEG - 1e-12
    assert right[:, 2].mean() < -10 * DEG and right[:, 2].max() <= -0.05 * 10 * DEG + 1e-12
    # the translation noise of a turn is not sign-flipped (habitat: commanded translation is 0)
    assert left[:, 1].mean() < 0 and right[:, 1].mean() < 0


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_multiplier_zero_is_nominal(controller):
    model = ActuationNoiseModel(controller, 0.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert model.sample_forward(0.25, rng) == (0.25, 0.0, 0.0)
        assert model.sample_turn(-0.5, rng) == (0.0, 0.0, -0.5)
    many = model.sample_many("turn", 0.3, 100, rng)
    assert np.array_equal(many, np.tile([0.0, 0.0, 0.3], (100, 1)))


def test_seeded_determinism():
    model = ActuationNoiseModel("proportional", 0.5)
    a = [model.sample(MOVE_FORWARD, 0.25, 0.5, np.random.default_rng(11)) for _ in range(2)]
    assert a[0] == a[1]
    b = model.sample_many("forward", 0.25, 50, np.random.default_rng(11))
    c = model.sample_many("forward", 0.25, 50, np.random.default_rng(12))
    assert not np.allclose(b, c)


def test_controller_names_and_factory():
    assert ActuationNoiseModel("ILQR").controller == "ilqr"
    assert ActuationNoiseModel("ILQR") == ActuationNoiseModel("ilqr")
    assert make_actuation_noise("none") is None
    model = make_actuation_noise("movebase", 0.3)
    assert model == ActuationNoiseModel("movebase", 0.3)
    with pytest.raises(ValueError, match="none"):
        make_actuation_noise("dwa")


def test_bad_inputs():
    with pytest.raises(ValueError, match="ilqr.*proportional.*movebase"):
        ActuationNoiseModel("dwa")
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="multiplier"):
            ActuationNoiseModel("ilqr", bad)
    with pytest.raises(TypeError, match="multiplier"):
        ActuationNoiseModel("ilqr", "1.0")  # type: ignore[arg-type]
    model = ActuationNoiseModel()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="unknown action"):
        model.sample(NO_ACTION, 0.25, 0.2, rng)
    with pytest.raises(ValueError, match="integer"):
        model.sample(1.5, 0.25, 0.2, rng)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="forward.*turn"):
        model.sample_many("strafe", 0.25, 10, rng)
    with pytest.raises(ValueError, match="n must be"):
        model.sample_many("turn", 0.2, -1, rng)
    with pytest.raises(ValueError, match="finite"):
        model.sample_forward(float("nan"), rng)


def test_normal_ppf_matches_stdlib():
    p = np.concatenate([np.geomspace(1e-300, 0.02, 200), np.linspace(0.02, 0.98, 2001),
                        1.0 - np.geomspace(1e-15, 0.02, 200)])
    ref = np.array([NormalDist().inv_cdf(float(x)) for x in p])
    np.testing.assert_allclose(normal_ppf(p), ref, rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError):
        normal_ppf(np.array([0.0, 0.5]))
