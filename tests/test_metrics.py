"""Tests of sb3_egonav.metrics: habitat's definitions, the incremental tracker, bootstrap CIs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav import metrics as M


# --------------------------------------------------------------------------- success / SPL
@pytest.mark.parametrize(
    ("called_stop", "dist", "radius", "expected"),
    [
        (True, 0.1, 0.2, 1.0),
        (False, 0.1, 0.2, 0.0),  # no STOP, no success
        (True, 0.2, 0.2, 0.0),  # strictly below the radius
        (True, 0.19999, 0.2, 1.0),
        (True, 3.0, 0.36, 0.0),
    ],
)
def test_success(called_stop: bool, dist: float, radius: float, expected: float) -> None:
    assert M.success(called_stop, dist, radius) == expected


def test_spl_hand_computed() -> None:
    assert M.spl(1.0, 5.0, 10.0) == pytest.approx(0.5)
    assert M.spl(1.0, 5.0, 4.0) == pytest.approx(1.0)  # shorter than geodesic: capped at 1
    assert M.spl(1.0, 5.0, 5.0) == pytest.approx(1.0)
    assert M.spl(0.0, 5.0, 5.0) == 0.0
    assert M.spl(1.0, 2.0, 8.0) == pytest.approx(0.25)


def test_softspl_hand_computed() -> None:
    # progress 1 - 1/4 = 0.75, efficiency 4/8 = 0.5
    assert M.softspl(1.0, 4.0, 8.0) == pytest.approx(0.375)
    # ended farther than it started: clipped to 0, or -0.5 * 0.5 unclipped
    assert M.softspl(6.0, 4.0, 8.0) == 0.0
    assert M.softspl(6.0, 4.0, 8.0, allow_negative=True) == pytest.approx(-0.25)
    # reached the goal on the shortest path
    assert M.softspl(0.0, 4.0, 4.0) == pytest.approx(1.0)
    # no movement at all: no progress
    assert M.softspl(4.0, 4.0, 0.0) == pytest.approx(0.0)


def test_path_length() -> None:
    assert M.path_length([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]]) == pytest.approx(6.0)
    assert M.path_length(np.zeros((0, 2))) == 0.0
    assert M.path_length([[1.0, 2.0]]) == 0.0
    # (N, 3) poses: yaw ignored
    assert M.path_length([[0, 0, 0.3], [1, 0, 2.0]]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="shape"):
        M.path_length([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="NaN"):
        M.path_length([[0.0, 0.0], [np.nan, 1.0]])


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: M.success(True, -0.1, 0.2), "distance_to_goal must be >= 0"),
        (lambda: M.success(True, math.nan, 0.2), "finite"),
        (lambda: M.spl(1.0, 0.0, 1.0), "geodesic_start must be > 0"),
        (lambda: M.spl(1.0, 1.0, -2.0), "path_length must be >= 0"),
        (lambda: M.spl(1.5, 1.0, 1.0), r"success must be in \[0, 1\]"),
        (lambda: M.softspl(math.inf, 1.0, 1.0), "finite"),
        (lambda: M.softspl(1.0, -1.0, 1.0), "geodesic_start"),
    ],
)
def test_bad_inputs_raise(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()


def test_episode_metrics_keys_and_values() -> None:
    m = M.episode_metrics(
        called_stop=True,
        distance_to_goal=0.1,
        success_distance=0.2,
        geodesic_start=4.0,
        path_length=5.0,
        collisions=2,
        steps=30,
    )
    assert tuple(m) == M.METRIC_KEYS
    assert m["success"] == 1.0
    assert m["spl"] == pytest.approx(0.8)
    assert m["softspl"] == pytest.approx((1 - 0.1 / 4.0) * 0.8)
    assert m["softspl_unclipped"] == pytest.approx(m["softspl"])
    assert (m["collisions"], m["steps"], m["path_length"]) == (2.0, 30.0, 5.0)
    with pytest.raises(ValueError, match="collisions"):
        M.episode_metrics(
            called_stop=True,
            distance_to_goal=0.1,
            success_distance=0.2,
            geodesic_start=4.0,
            path_length=5.0,
            collisions=-1,
        )


# --------------------------------------------------------------------------- tracker
def test_tracker_equals_batch() -> None:
    rng = np.random.default_rng(3)
    start = np.array([1.0, -2.0])
    steps = rng.normal(scale=0.25, size=(40, 2))
    positions = np.vstack([start, start + np.cumsum(steps, axis=0)])
    collided = rng.random(40) < 0.2
    tracker = M.EpisodeMetricsTracker()
    tracker.reset(tuple(start), geodesic_start=3.0)
    for xy, c in zip(positions[1:], collided):
        tracker.step((float(xy[0]), float(xy[1])), bool(c))
    got = tracker.finish(called_stop=True, distance_to_goal=0.15, success_distance=0.2)
    expected = M.episode_metrics(
        called_stop=True,
        distance_to_goal=0.15,
        success_distance=0.2,
        geodesic_start=3.0,
        path_length=M.path_length(positions),
        collisions=int(collided.sum()),
        steps=40,
    )
    assert got.keys() == expected.keys()
    for key in expected:
        assert got[key] == pytest.approx(expected[key], rel=1e-12), key
    assert got["steps"] == 40.0 and got["collisions"] == float(collided.sum())


def test_tracker_reset_clears_and_requires_reset() -> None:
    t = M.EpisodeMetricsTracker()
    with pytest.raises(RuntimeError, match="before reset"):
        t.step((0.0, 0.0), False)
    t.reset((0.0, 0.0), 1.0)
    t.step((3.0, 4.0), True)
    assert t.path_length == pytest.approx(5.0) and t.collisions == 1
    t.reset((0.0, 0.0, 0.5), 2.0)  # a 3-D pose is accepted
    assert (t.path_length, t.collisions, t.steps) == (0.0, 0, 0)
    m = t.finish(called_stop=False, distance_to_goal=2.0, success_distance=0.2)
    assert m["success"] == 0.0 and m["softspl"] == 0.0
    with pytest.raises(ValueError, match="geodesic_start"):
        t.reset((0.0, 0.0), math.nan)


# --------------------------------------------------------------------------- aggregate
def _bernoulli_records(n: int, p: float, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{"success": float(v), "spl": float(v) * 0.8} for v in rng.random(n) < p]


def test_aggregate_mean_and_ci_contains_mean() -> None:
    recs = _bernoulli_records(200, 0.4, seed=1)
    agg = M.aggregate(recs, keys=["success", "spl"])
    values = np.array([r["success"] for r in recs])
    assert agg["success"]["mean"] == pytest.approx(values.mean())
    assert agg["success"]["n"] == 200
    for key in ("success", "spl"):
        assert agg[key]["low"] < agg[key]["mean"] < agg[key]["high"]
    # normal-approximation half-width 1.96 * sqrt(p (1 - p) / n)
    half = (agg["success"]["high"] - agg["success"]["low"]) / 2
    p = values.mean()
    assert half == pytest.approx(1.96 * math.sqrt(p * (1 - p) / 200), rel=0.2)


def test_aggregate_ci_shrinks_with_n() -> None:
    small = M.aggregate(_bernoulli_records(30, 0.5, seed=2), keys=["success"])["success"]
    large = M.aggregate(_bernoulli_records(3000, 0.5, seed=2), keys=["success"])["success"]
    assert (large["high"] - large["low"]) < 0.3 * (small["high"] - small["low"])


def test_aggregate_deterministic_with_seed() -> None:
    recs = _bernoulli_records(50, 0.3, seed=4)
    a = M.aggregate(recs, keys=["success"], seed=7)
    b = M.aggregate(recs, keys=["success"], seed=7)
    c = M.aggregate(recs, keys=["success"], seed=8)
    assert a == b
    assert 0.0 < a["success"]["mean"] < 1.0
    assert (a["success"]["low"], a["success"]["high"]) != (
        c["success"]["low"],
        c["success"]["high"],
    )


def test_aggregate_confidence_level_widens() -> None:
    recs = _bernoulli_records(100, 0.5, seed=5)
    narrow = M.aggregate(recs, keys=["success"], confidence=0.5)["success"]
    wide = M.aggregate(recs, keys=["success"], confidence=0.99)["success"]
    assert wide["high"] - wide["low"] > narrow["high"] - narrow["low"]


def test_aggregate_record_forms_and_defaults() -> None:
    flat = [{"success": 1.0, "spl": 0.5}, {"success": 0.0, "spl": 0.0}]
    nested = [{"episode_id": "a", "metrics": r} for r in flat]
    assert M.aggregate(flat) == M.aggregate(nested)
    assert set(M.aggregate(flat)) == {"success", "spl"}  # defaults present in the records
    const = M.aggregate([{"success": 1.0}] * 5)["success"]
    assert const == {"mean": 1.0, "low": 1.0, "high": 1.0, "n": 5.0}
    single = M.aggregate([{"spl": 0.3}])["spl"]
    assert single["low"] == single["high"] == single["mean"] == 0.3


def test_aggregate_errors() -> None:
    with pytest.raises(ValueError, match="at least one record"):
        M.aggregate([])
    with pytest.raises(ValueError, match=r"record 1: metric 'spl' is nan"):
        M.aggregate([{"spl": 0.1}, {"spl": math.nan}], keys=["spl"])
    with pytest.raises(KeyError, match="record 0 has no metric 'softspl'"):
        M.aggregate([{"spl": 0.1}], keys=["softspl"])
    with pytest.raises(ValueError, match="n_boot"):
        M.aggregate([{"spl": 0.1}], keys=["spl"], n_boot=0)
    with pytest.raises(ValueError, match="confidence"):
        M.aggregate([{"spl": 0.1}], keys=["spl"], confidence=1.5)
    with pytest.raises(TypeError, match="single string"):
        M.aggregate([{"spl": 0.1}], keys="spl")


def test_aggregate_large_n_blocks_match_unblocked() -> None:
    values = np.random.default_rng(0).random((500, 2))
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    a = M._bootstrap_means(values, 64, rng_a)
    b = M._bootstrap_means(values, 64, rng_b, max_block=1000)  # forces many small blocks
    assert a.shape == (64, 2)
    # same generator, same draws in the same order -> identical resample means
    np.testing.assert_allclose(a, b)


def test_paired_ratio_of_success_on_the_same_episodes() -> None:
    from sb3_egonav.metrics import paired_ratio

    rng = np.random.default_rng(3)
    gt = (rng.random(400) < 0.8).astype(float)
    ego = gt.copy()
    ego[np.flatnonzero(gt)[:40]] = 0.0  # ego fails 40 of GT's successes, nothing else differs
    recs = lambda v: [{"success": x, "scene_id": f"s{i % 7}", "episode_id": str(i)} for i, x in enumerate(v)]  # noqa: E731
    r = paired_ratio(recs(ego), recs(gt))
    assert r["ratio"] == pytest.approx(ego.mean() / gt.mean()) and r["n"] == 400.0
    assert r["low"] < r["ratio"] < r["high"] < 1.0  # every resample has ego below GT
    # an unpaired bootstrap (each side resampled on its own) is far wider: the pairing matters
    unpaired = [rng.choice(ego, 400).mean() / rng.choice(gt, 400).mean() for _ in range(1000)]
    lo, hi = np.quantile(unpaired, [0.025, 0.975])
    assert (r["high"] - r["low"]) < 0.7 * (hi - lo)
    same = paired_ratio(recs(gt), recs(gt))
    assert (same["ratio"], same["low"], same["high"]) == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="same episodes"):
        paired_ratio(recs(ego), recs(gt)[:-1])
    shuffled = recs(gt)[::-1]
    with pytest.raises(ValueError, match="paired with another episode"):
        paired_ratio(recs(ego), shuffled)
    with pytest.raises(ValueError, match="mean success is 0"):
        paired_ratio(recs(ego), recs(np.zeros(400)))


def test_paired_difference_counts_and_interval() -> None:
    from sb3_egonav.metrics import paired_difference

    rng = np.random.default_rng(4)
    gt = (rng.random(300) < 0.8).astype(float)
    ego = gt.copy()
    ego[np.flatnonzero(gt)[:30]] = 0.0  # 30 episodes lost
    ego[np.flatnonzero(gt == 0)[:5]] = 1.0  # 5 won
    recs = lambda v: [{"success": x, "scene_id": "s", "episode_id": str(i)} for i, x in enumerate(v)]  # noqa: E731
    d = paired_difference(recs(ego), recs(gt))
    assert d["difference"] == pytest.approx(-25 / 300) and (d["won"], d["lost"], d["n"]) == (5.0, 30.0, 300.0)
    assert d["low"] < d["difference"] < d["high"] < 0.0
    same = paired_difference(recs(gt), recs(gt))
    assert (same["difference"], same["low"], same["high"], same["won"], same["lost"]) == (0.0, 0.0, 0.0, 0.0, 0.0)
    # a constant shift of every episode's value is known exactly: every resample holds it
    spl = rng.random(50)
    shifted = paired_difference([{"spl": v + 0.25} for v in spl], [{"spl": v} for v in spl], key="spl")
    assert shifted["low"] == pytest.approx(0.25) and shifted["high"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="same episodes"):
        paired_difference(recs(ego), recs(gt)[:-1])


def test_paired_difference_interval_covers_the_true_difference() -> None:
    # episodes of varied difficulty, two agents whose true success rates differ by 0.05: the
    # 95% interval holds the true difference in about 95% of simulated evaluations
    from sb3_egonav.metrics import paired_difference

    rng = np.random.default_rng(5)
    hits = 0
    trials = 200
    for _ in range(trials):
        p = rng.uniform(0.3, 1.0, 200)  # each episode's success probability for the reference
        u = rng.random(200)
        b = (u < p).astype(float)
        a = (u < p - 0.05).astype(float)  # the same draw: a correlated, weaker agent
        d = paired_difference([{"success": x} for x in a], [{"success": x} for x in b], n_boot=400, seed=1)
        hits += d["low"] <= -0.05 <= d["high"]
    assert 0.88 * trials <= hits <= 0.99 * trials
