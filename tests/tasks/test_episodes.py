"""PointNav episode sampling (Habitat's filters), determinism and episode files."""

from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest

from sb3_egonav.scenes.spec import Box
from sb3_egonav.sim.navgrid import NavGrid
from sb3_egonav.tasks.episodes import (
    EPISODE_FORMAT,
    Episode,
    load_episodes,
    sample_episodes,
    save_episodes,
)


@pytest.fixture(scope="module")
def divided_room() -> NavGrid:
    """A 6 x 4 m room split by a wall from x = 0 to 4.5 m at y = 2, plus a small second room
    (an island under the ``min_island_area`` of 2 m^2)."""
    from sb3_egonav.scenes.spec import SceneSpec

    wall = Box((2.25, 2.0, 1.2), (2.25, 0.05, 1.2))
    spec = SceneSpec(
        scene_id="test_divided",
        bounds=(-0.5, -0.5, 9.5, 4.5),
        boxes=(wall,),
        floor_regions=((0.0, 0.0, 6.0, 4.0), (7.0, 0.0, 8.0, 1.0)),
    )
    return NavGrid.from_scene(spec, 0.1, 1.5, 0.05)


def test_filters_hold(divided_room):
    grid = divided_room
    eps = sample_episodes(
        grid, "test_divided", 60, np.random.default_rng(0), min_geodesic=1.5, max_geodesic=8.0,
        straight_keep_prob=0.0,
    )
    assert len(eps) == 60
    assert len({e.episode_id for e in eps}) == 60
    small_island = grid.island_of(7.5, 0.5)
    for e in eps:
        assert e.scene_id == "test_divided"
        sx, sy, syaw = e.start
        assert -math.pi <= syaw <= math.pi
        assert grid.is_navigable(sx, sy) and grid.is_navigable(*e.goal)
        assert grid.island_of(sx, sy) == grid.island_of(*e.goal) != small_island
        # recorded distances are the true ones
        geo = grid.geodesic_field(e.goal).distance(sx, sy)
        assert e.geodesic_distance == pytest.approx(geo, rel=1e-9)
        assert e.euclidean_distance == pytest.approx(math.dist((sx, sy), e.goal), rel=1e-9)
        assert 1.5 - 1e-6 <= e.geodesic_distance <= 8.0 + 1e-6
        assert e.geodesic_distance / e.euclidean_distance >= 1.1 - 1e-6


def test_straight_share_is_small(divided_room):
    """Near-straight episodes are a minority with Habitat's keep probability (most random pairs
    in this room are straight: all pairs within one half), and their share follows the knob."""

    def straight_share(keep: float) -> float:
        eps = sample_episodes(divided_room, "d", 120, np.random.default_rng(1), straight_keep_prob=keep)
        assert all(1.0 - 1e-6 <= e.geodesic_distance <= 30.0 for e in eps)
        return float(np.mean([e.geodesic_distance / e.euclidean_distance < 1.1 for e in eps]))

    default, often = straight_share(0.02), straight_share(0.5)
    assert 0.0 < default < 0.3, default
    assert often > default + 0.3, (default, often)


def test_keep_all_straight_in_open_room(room_factory):
    grid = NavGrid.from_scene(room_factory((5.0, 5.0)), 0.1, 1.5, 0.05)
    # an empty room has no episode with ratio >= 1.1: only kept straight ones can be found
    eps = sample_episodes(grid, "open", 10, np.random.default_rng(2), straight_keep_prob=1.0)
    assert all(e.geodesic_distance / e.euclidean_distance < 1.1 for e in eps)
    with pytest.raises(ValueError, match="could not sample"):
        sample_episodes(grid, "open", 1, np.random.default_rng(2), straight_keep_prob=0.0, max_goal_tries=5)


def test_deterministic_from_seed(divided_room):
    a = sample_episodes(divided_room, "s", 15, np.random.default_rng(7))
    b = sample_episodes(divided_room, "s", 15, np.random.default_rng(7))
    c = sample_episodes(divided_room, "s", 15, np.random.default_rng(8))
    assert a == b
    assert a != c
    assert sample_episodes(divided_room, "s", 3, np.random.default_rng(7), id_prefix="x")[0].episode_id == "x_00000"


def test_too_small_scene_is_a_bounded_clear_error(divided_room):
    with pytest.raises(ValueError, match=r"could not sample.*after 20 goals"):
        sample_episodes(divided_room, "s", 1, np.random.default_rng(0), min_geodesic=50.0,
                        max_geodesic=60.0, max_goal_tries=20)
    with pytest.raises(ValueError, match="island"):
        sample_episodes(divided_room, "s", 1, np.random.default_rng(0), min_island_area=1000.0)


@pytest.mark.parametrize(
    "kwargs, word",
    [(dict(n=-1), "number of episodes"), (dict(min_geodesic=5.0, max_geodesic=2.0), "min_geodesic"),
     (dict(min_geodesic=0.0), "min_geodesic"), (dict(min_ratio=0.5), "min_ratio")],
)
def test_bad_arguments(divided_room, kwargs, word):
    args = dict(n=1)
    args.update(kwargs)
    n = args.pop("n")
    with pytest.raises(ValueError, match=word):
        sample_episodes(divided_room, "s", n, np.random.default_rng(0), **args)


def test_file_round_trip(divided_room, tmp_path):
    eps = sample_episodes(divided_room, "s", 12, np.random.default_rng(3))
    path = save_episodes(tmp_path / "sub" / "eps.json.gz", eps, split="custom", seed=3)
    assert path.exists() and not list(path.parent.glob("*.tmp"))
    loaded, meta = load_episodes(path)
    assert loaded == eps
    assert all(isinstance(e, Episode) and isinstance(e.start, tuple) for e in loaded)
    assert meta["split"] == "custom" and meta["seed"] == 3 and meta["format"] == EPISODE_FORMAT
    # deterministic bytes (gzip mtime fixed)
    again = save_episodes(tmp_path / "again.json.gz", eps, split="custom", seed=3)
    assert again.read_bytes() == path.read_bytes()


def _write_gz(path, doc) -> None:
    with gzip.open(path, "wb") as fh:
        fh.write(json.dumps(doc).encode())


def test_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_episodes(tmp_path / "missing.json.gz")
    garbage = tmp_path / "garbage.json.gz"
    garbage.write_bytes(b"this is not gzip")
    with pytest.raises(ValueError, match="corrupted"):
        load_episodes(garbage)
    truncated = tmp_path / "truncated.json.gz"
    save_episodes(truncated, [Episode("e", "s", (0.0, 0.0, 0.0), (1.0, 1.0), 1.5, 1.4)])
    truncated.write_bytes(truncated.read_bytes()[:-12])
    with pytest.raises(ValueError, match="corrupted"):
        load_episodes(truncated)
    not_json = tmp_path / "not_json.json.gz"
    with gzip.open(not_json, "wb") as fh:
        fh.write(b"{not json")
    with pytest.raises(ValueError, match="corrupted"):
        load_episodes(not_json)
    wrong = tmp_path / "wrong.json.gz"
    _write_gz(wrong, {"format": "habitat", "episodes": []})
    with pytest.raises(ValueError, match="not an sb3_egonav episode file"):
        load_episodes(wrong)
    _write_gz(wrong, [1, 2, 3])
    with pytest.raises(ValueError, match="not an sb3_egonav episode file"):
        load_episodes(wrong)
    _write_gz(wrong, {"format": EPISODE_FORMAT, "version": 99, "episodes": []})
    with pytest.raises(ValueError, match="version"):
        load_episodes(wrong)
    rec = {"episode_id": "e", "scene_id": "s", "start": [0, 0], "goal": [1, 1],
           "geodesic_distance": 1.0, "euclidean_distance": 1.0}
    _write_gz(wrong, {"format": EPISODE_FORMAT, "version": 1, "episodes": [rec]})
    with pytest.raises(ValueError, match="malformed episode"):
        load_episodes(wrong)
    del rec["goal"]
    _write_gz(wrong, {"format": EPISODE_FORMAT, "version": 1, "episodes": [rec]})
    with pytest.raises(ValueError, match="malformed episode"):
        load_episodes(wrong)


def test_criteria_object_and_keywords_agree(divided_room) -> None:
    from sb3_egonav.tasks.episodes import EpisodeCriteria

    crit = EpisodeCriteria(min_geodesic=2.0, straight_keep_prob=0.5)
    a = sample_episodes(divided_room, "s", 6, np.random.default_rng(4), crit)
    b = sample_episodes(divided_room, "s", 6, np.random.default_rng(4), min_geodesic=2.0, straight_keep_prob=0.5)
    assert a == b and all(e.geodesic_distance >= 2.0 for e in a)
    with pytest.raises(ValueError, match="unknown episode criteria"):
        sample_episodes(divided_room, "s", 1, np.random.default_rng(0), max_distance=3.0)
    with pytest.raises(ValueError, match="min_ratio must be >= 1"):
        EpisodeCriteria(min_ratio=0.5)
