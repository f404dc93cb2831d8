"""PointNav metrics: success, SPL, SoftSPL, distance to goal, and their aggregation.

Definitions follow habitat-lab and the paper (Datta et al., CoRL 2020):

* ``success = 1`` iff the agent called STOP and the geodesic distance to the goal is
  strictly below the success distance.
* ``SPL = S * l / max(l, p)`` with ``l`` the geodesic start-goal distance and ``p`` the length of
  the path the agent actually travelled.
* ``SoftSPL = max(0, 1 - d_T / d_0) * l / max(l, p)`` with ``d_0 = l`` the geodesic distance at the
  start and ``d_T`` at the end. The paper allows negative progress (``1 - d_T / d_0`` unclipped);
  both are reported (``softspl`` and ``softspl_unclipped``).

Everything here is pure Python / numpy and never imports the environment.
:class:`EpisodeMetricsTracker` is the incremental form the env uses inside ``env.step``: its
per-step work is a handful of float operations.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "METRIC_KEYS",
    "DEFAULT_AGGREGATE_KEYS",
    "success",
    "spl",
    "softspl",
    "paired_difference",
    "paired_ratio",
    "path_length",
    "episode_metrics",
    "EpisodeMetricsTracker",
    "aggregate",
]

#: Keys of the dict returned by :func:`episode_metrics` (and the env's ``info["metrics"]``).
METRIC_KEYS: tuple[str, ...] = (
    "success",
    "spl",
    "softspl",
    "softspl_unclipped",
    "distance_to_goal",
    "path_length",
    "collisions",
    "geodesic_start",
    "steps",
)

#: Keys :func:`aggregate` summarises by default.
DEFAULT_AGGREGATE_KEYS: tuple[str, ...] = (
    "success",
    "spl",
    "softspl",
    "softspl_unclipped",
    "distance_to_goal",
    "path_length",
    "collisions",
    "steps",
)


def _check_distance(name: str, value: float, *, positive: bool = False) -> float:
    """Return ``value`` as a float, raising ``ValueError`` if it is NaN, infinite or negative."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {v}")
    if positive and v == 0.0:
        raise ValueError(f"{name} must be > 0 (a zero-length episode has no SPL), got {v}")
    return v


def success(called_stop: bool, distance_to_goal: float, success_distance: float) -> float:
    """Habitat's success: STOP was called within ``success_distance`` (geodesic) of the goal.

    Args:
        called_stop: whether the episode ended with the agent's STOP action.
        distance_to_goal: geodesic distance from the final position to the goal, metres.
        success_distance: success radius, metres (0.2 in the paper).

    Returns:
        ``1.0`` on success, else ``0.0``.

    Raises:
        ValueError: a distance is negative, NaN or infinite.
    """
    d = _check_distance("distance_to_goal", distance_to_goal)
    r = _check_distance("success_distance", success_distance)
    return 1.0 if (bool(called_stop) and d < r) else 0.0


def _efficiency(geodesic_start: float, path_length: float) -> float:
    """``l / max(l, p)`` for checked, non-negative ``l > 0`` and ``p``."""
    return geodesic_start / max(geodesic_start, path_length)


def spl(success: float, geodesic_start: float, path_length: float) -> float:
    """Success weighted by (normalised inverse) path length, ``S * l / max(l, p)``.

    Args:
        success: episode success, 0 or 1 (a value in ``[0, 1]`` is accepted).
        geodesic_start: geodesic distance from start to goal ``l``, metres (> 0).
        path_length: length of the path the agent travelled ``p``, metres.

    Returns:
        SPL in ``[0, 1]``.

    Raises:
        ValueError: ``success`` outside ``[0, 1]``, or a bad distance.
    """
    s = float(success)
    if not (0.0 <= s <= 1.0):
        raise ValueError(f"success must be in [0, 1], got {success!r}")
    l0 = _check_distance("geodesic_start", geodesic_start, positive=True)
    p = _check_distance("path_length", path_length)
    return s * _efficiency(l0, p)


def softspl(
    distance_to_goal_end: float,
    geodesic_start: float,
    path_length: float,
    allow_negative: bool = False,
) -> float:
    """SoftSPL: progress towards the goal weighted by path efficiency.

    ``max(0, 1 - d_T / d_0) * l / max(l, p)`` (habitat-lab); with ``allow_negative=True`` the
    progress term ``1 - d_T / d_0`` is not clipped, as in the paper's definition.

    Args:
        distance_to_goal_end: geodesic distance to the goal at the end ``d_T``, metres.
        geodesic_start: geodesic start-goal distance ``d_0 = l``, metres (> 0).
        path_length: length of the travelled path ``p``, metres.
        allow_negative: keep negative progress (agent ended farther than it started).

    Returns:
        SoftSPL, in ``[0, 1]`` (or ``<= 1`` with ``allow_negative``).

    Raises:
        ValueError: a bad distance.
    """
    d_t = _check_distance("distance_to_goal_end", distance_to_goal_end)
    l0 = _check_distance("geodesic_start", geodesic_start, positive=True)
    p = _check_distance("path_length", path_length)
    progress = 1.0 - d_t / l0
    if not allow_negative:
        progress = max(0.0, progress)
    return progress * _efficiency(l0, p)


def path_length(positions: Sequence[Sequence[float]] | np.ndarray) -> float:
    """Length of a polyline of 2-D positions.

    Args:
        positions: array-like of shape ``(N, 2)`` (``(N, k)`` with k >= 2 is accepted; only
            x and y are used, so ``(N, 3)`` poses work too). ``N`` may be 0 or 1 (length 0).

    Returns:
        The summed Euclidean length of consecutive segments, metres.

    Raises:
        ValueError: wrong shape or non-finite values.
    """
    pts = np.asarray(positions, dtype=np.float64)
    if pts.size == 0:
        return 0.0
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"positions must have shape (N, 2), got {pts.shape}")
    xy = pts[:, :2]
    if not np.all(np.isfinite(xy)):
        raise ValueError("positions contain NaN or infinite values")
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def episode_metrics(
    *,
    called_stop: bool,
    distance_to_goal: float,
    success_distance: float,
    geodesic_start: float,
    path_length: float,
    collisions: int = 0,
    steps: int = 0,
) -> dict[str, float]:
    """All metrics of one finished episode.

    Args:
        called_stop: whether the episode ended with STOP.
        distance_to_goal: final geodesic distance to the goal, metres.
        success_distance: success radius, metres.
        geodesic_start: geodesic start-goal distance, metres (> 0).
        path_length: travelled path length, metres.
        collisions: number of steps that collided.
        steps: number of actions taken (STOP included).

    Returns:
        Dict with the keys of :data:`METRIC_KEYS` (all values floats).

    Raises:
        ValueError: bad distances or negative counts.
    """
    if int(collisions) < 0 or int(steps) < 0:
        raise ValueError(f"collisions and steps must be >= 0, got {collisions}, {steps}")
    s = success(called_stop, distance_to_goal, success_distance)
    return {
        "success": s,
        "spl": spl(s, geodesic_start, path_length),
        "softspl": softspl(distance_to_goal, geodesic_start, path_length),
        "softspl_unclipped": softspl(
            distance_to_goal, geodesic_start, path_length, allow_negative=True
        ),
        "distance_to_goal": float(distance_to_goal),
        "path_length": float(path_length),
        "collisions": float(collisions),
        "geodesic_start": float(geodesic_start),
        "steps": float(steps),
    }


class EpisodeMetricsTracker:
    """Incremental episode metrics, as used inside ``env.step`` (O(1) pure-float work per step).

    Example:
        >>> t = EpisodeMetricsTracker()
        >>> t.reset((0.0, 0.0), geodesic_start=1.0)
        >>> t.step((0.5, 0.0), collided=False)
        >>> t.step((1.0, 0.0), collided=False)
        >>> t.finish(called_stop=True, distance_to_goal=0.0, success_distance=0.2)["spl"]
        1.0
    """

    def __init__(self) -> None:
        """Create a tracker; call :meth:`reset` before the first :meth:`step`."""
        self._x = 0.0
        self._y = 0.0
        self._geodesic_start = 0.0
        self.path_length = 0.0
        self.collisions = 0
        self.steps = 0
        self._active = False

    def reset(self, start_xy: Sequence[float], geodesic_start: float) -> None:
        """Start a new episode.

        Args:
            start_xy: start position ``(x, y)`` (a 3-D pose is accepted; extra entries ignored).
            geodesic_start: geodesic start-goal distance, metres (> 0).

        Raises:
            ValueError: bad ``geodesic_start`` or start position.
        """
        self._geodesic_start = _check_distance("geodesic_start", geodesic_start, positive=True)
        x, y = float(start_xy[0]), float(start_xy[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"start_xy must be finite, got {(x, y)}")
        self._x, self._y = x, y
        self.path_length = 0.0
        self.collisions = 0
        self.steps = 0
        self._active = True

    def step(self, xy: Sequence[float], collided: bool) -> None:
        """Record one action: the agent is now at ``xy``.

        Args:
            xy: position after the action (extra entries ignored).
            collided: whether this step collided.

        Raises:
            RuntimeError: called before :meth:`reset`.
        """
        if not self._active:
            raise RuntimeError("EpisodeMetricsTracker.step called before reset")
        x, y = float(xy[0]), float(xy[1])
        self.path_length += math.hypot(x - self._x, y - self._y)
        self._x, self._y = x, y
        self.steps += 1
        if collided:
            self.collisions += 1

    def finish(
        self, called_stop: bool, distance_to_goal: float, success_distance: float
    ) -> dict[str, float]:
        """Metrics of the episode so far (it can be called again; the tracker is not cleared).

        Args:
            called_stop: whether the episode ended with STOP.
            distance_to_goal: final geodesic distance to the goal, metres.
            success_distance: success radius, metres.

        Returns:
            The dict of :func:`episode_metrics`.

        Raises:
            RuntimeError: called before :meth:`reset`.
            ValueError: bad distances (e.g. NaN or negative).
        """
        if not self._active:
            raise RuntimeError("EpisodeMetricsTracker.finish called before reset")
        return episode_metrics(
            called_stop=called_stop,
            distance_to_goal=distance_to_goal,
            success_distance=success_distance,
            geodesic_start=self._geodesic_start,
            path_length=self.path_length,
            collisions=self.collisions,
            steps=self.steps,
        )


def _record_value(record: Any, key: str, index: int) -> float:
    """Value of metric ``key`` in a flat record, a record with a ``metrics`` dict or attribute."""
    if isinstance(record, Mapping):
        if key in record and not isinstance(record[key], Mapping):
            value = record[key]
        elif isinstance(record.get("metrics"), Mapping) and key in record["metrics"]:
            value = record["metrics"][key]
        else:
            raise KeyError(f"record {index} has no metric {key!r}")
    elif isinstance(getattr(record, "metrics", None), Mapping) and key in record.metrics:
        value = record.metrics[key]
    else:
        raise KeyError(f"record {index} has no metric {key!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"record {index}: metric {key!r} is not a number: {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"record {index}: metric {key!r} is {v} (NaN or infinite)")
    return v


def _bootstrap_means(
    values: np.ndarray, n_boot: int, rng: np.random.Generator, max_block: int = 4_000_000
) -> np.ndarray:
    """Column means of ``n_boot`` row resamples with replacement of ``values`` ``(n, k)``.

    All resamples are drawn as one index matrix (in bounded-memory blocks for large ``n``), and
    the same resampled episodes are used for every metric (a paired bootstrap).

    Returns:
        Array ``(n_boot, k)``.
    """
    n, k = values.shape
    per_block = max(1, max_block // (n * k))
    out = np.empty((n_boot, k), dtype=np.float64)
    for start in range(0, n_boot, per_block):
        stop = min(n_boot, start + per_block)
        idx = rng.integers(0, n, size=(stop - start, n))
        out[start:stop] = values[idx].mean(axis=1)
    return out


def _check_bootstrap(n_boot: int, confidence: float) -> None:
    if int(n_boot) < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    if not (0.0 < float(confidence) < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")


def aggregate(
    records: Iterable[Any],
    keys: Sequence[str] | None = None,
    n_boot: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> dict[str, dict[str, float]]:
    """Mean of each metric over episodes with a percentile bootstrap confidence interval.

    Args:
        records: per-episode records: flat dicts of metrics, dicts with a ``"metrics"`` dict, or
            objects with a ``metrics`` dict attribute (e.g.
            :class:`~sb3_egonav.evaluation.records.EpisodeRecord`).
        keys: metrics to aggregate; default: those of :data:`DEFAULT_AGGREGATE_KEYS` present in
            the first record.
        n_boot: number of bootstrap resamples (>= 1); all are drawn at once, and the same
            resampled episodes serve every metric.
        seed: seed of the resampling generator (same seed, same interval).
        confidence: central interval mass in ``(0, 1)``.

    Returns:
        ``{key: {"mean", "low", "high", "n"}}`` (``n`` as a float count of episodes).

    Raises:
        ValueError: no records, bad ``n_boot``/``confidence``, or a NaN metric.
        KeyError: a requested metric is missing from a record.
        TypeError: ``keys`` is a single string, or a metric is not a number.
    """
    recs = list(records)
    if not recs:
        raise ValueError("aggregate needs at least one record")
    _check_bootstrap(n_boot, confidence)
    if isinstance(keys, str):
        raise TypeError("keys must be a sequence of metric names, not a single string")
    if keys is None:
        first = recs[0]
        if isinstance(first, Mapping):
            available = first["metrics"] if isinstance(first.get("metrics"), Mapping) else first
        else:
            available = getattr(first, "metrics", {})
        keys = [k for k in DEFAULT_AGGREGATE_KEYS if k in available]
        if not keys:
            raise KeyError(f"first record has none of the default metrics {DEFAULT_AGGREGATE_KEYS}")
    keys = list(keys)
    if not keys:
        raise ValueError("keys is empty: name at least one metric")
    values = np.array(
        [[_record_value(r, key, i) for key in keys] for i, r in enumerate(recs)], dtype=np.float64
    )
    means = values.mean(axis=0)
    alpha = (1.0 - float(confidence)) / 2.0
    if len(recs) > 1:
        boot = _bootstrap_means(values, int(n_boot), np.random.default_rng(seed))
        lows, highs = np.quantile(boot, [alpha, 1.0 - alpha], axis=0)
    else:
        lows, highs = means, means
    return {
        key: {
            "mean": float(means[j]),
            "low": float(lows[j]),
            "high": float(highs[j]),
            "n": float(len(recs)),
        }
        for j, key in enumerate(keys)
    }


def _episode_key(record: Any) -> Any:
    if isinstance(record, Mapping):
        return record.get("scene_id"), record.get("episode_id")
    return getattr(record, "scene_id", None), getattr(record, "episode_id", None)


def _paired_values(a: list[Any], b: list[Any], key: str, who: str) -> np.ndarray:
    """``(n, 2)`` values of ``key`` on paired records (checked to be the same episodes)."""
    if not a or len(a) != len(b):
        raise ValueError(f"{who} needs the same episodes on both sides, got {len(a)} and {len(b)} records")
    for i, (ra, rb) in enumerate(zip(a, b)):
        ka, kb = _episode_key(ra), _episode_key(rb)
        if ka != (None, None) and kb != (None, None) and ka != kb:
            raise ValueError(f"record {i}: episode {ka} is paired with another episode {kb}")
    return np.array([[_record_value(ra, key, i), _record_value(rb, key, i)] for i, (ra, rb) in enumerate(zip(a, b))])


def paired_ratio(
    records: Iterable[Any],
    reference: Iterable[Any],
    key: str = "success",
    n_boot: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> dict[str, float]:
    """Ratio of a metric's mean over ``records`` to its mean over ``reference`` on the same
    episodes (e.g. ego-localization's success over GT's), with a paired percentile bootstrap
    interval: each resample draws episodes, and both agents' results on them.

    Records pair by position; where they carry ``scene_id`` / ``episode_id``, those must match.

    Returns:
        ``{"ratio", "low", "high", "n"}``.

    Raises:
        ValueError: different episode counts or episodes, no records, a zero reference mean, or
            bad ``n_boot`` / ``confidence``.
    """
    values = _paired_values(list(records), list(reference), key, "paired_ratio")
    _check_bootstrap(n_boot, confidence)
    if values[:, 1].mean() == 0.0:
        raise ValueError(f"the reference's mean {key} is 0: no ratio")
    boot = _bootstrap_means(values, int(n_boot), np.random.default_rng(seed))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = boot[:, 0] / boot[:, 1]
    alpha = (1.0 - float(confidence)) / 2.0
    low, high = np.nanquantile(ratios, [alpha, 1.0 - alpha])
    return {"ratio": float(values[:, 0].mean() / values[:, 1].mean()), "low": float(low), "high": float(high),
            "n": float(len(values))}


def paired_difference(
    records: Iterable[Any],
    reference: Iterable[Any],
    key: str = "success",
    n_boot: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> dict[str, float]:
    """Difference of a metric's mean over ``records`` and over ``reference`` on the same
    episodes, with a paired percentile bootstrap interval, and the episodes each side scores
    higher on: pairing removes the episodes' own spread (some goals are harder than others for
    every agent), so it separates two agents that unpaired intervals leave overlapping.

    Records pair as in :func:`paired_ratio`.

    Returns:
        ``{"difference", "low", "high", "n", "won", "lost"}``: ``won`` counts the episodes where
        ``records`` scores higher, ``lost`` those where ``reference`` does.

    Raises:
        ValueError: different episode counts or episodes, no records, or bad ``n_boot`` /
            ``confidence``.
    """
    values = _paired_values(list(records), list(reference), key, "paired_difference")
    _check_bootstrap(n_boot, confidence)
    diff = values[:, 0] - values[:, 1]
    boot = _bootstrap_means(diff[:, None], int(n_boot), np.random.default_rng(seed))[:, 0]
    alpha = (1.0 - float(confidence)) / 2.0
    low, high = np.quantile(boot, [alpha, 1.0 - alpha])
    return {"difference": float(diff.mean()), "low": float(low), "high": float(high), "n": float(len(diff)),
            "won": float((diff > 0).sum()), "lost": float((diff < 0).sum())}
