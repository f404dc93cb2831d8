"""Per-action egomotion statistics of the noiseless and noisy presets, and their figure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.evaluation.egomotion_stats import (
    ACTION_KEYS,
    collect_egomotion_stats,
    plot_egomotion_stats,
)

TEN_DEG = math.radians(10.0)


@pytest.fixture(scope="module")
def clean():
    return collect_egomotion_stats("habitat2019", n_steps=1500, seed=0)


@pytest.fixture(scope="module")
def noisy():
    return collect_egomotion_stats("noisy", n_steps=1500, seed=0)


def _free(stats, key):
    return stats[key][~stats[f"{key}_collided"]]


def test_layout(clean):
    assert sum(len(clean[k]) for k in ACTION_KEYS.values()) == 1500
    for key in ACTION_KEYS.values():
        assert clean[key].ndim == 2 and clean[key].shape[1] == 3
        assert clean[f"{key}_collided"].dtype == bool
        assert len(clean[f"{key}_collided"]) == len(clean[key])


def test_noiseless_motion_is_exact(clean):
    fwd = _free(clean, "move_forward")
    assert len(fwd) >= 20
    np.testing.assert_allclose(fwd, np.tile([0.25, 0.0, 0.0], (len(fwd), 1)), rtol=0, atol=1e-6)
    for key, sign in (("turn_left", 1.0), ("turn_right", -1.0)):
        turns = _free(clean, key)
        assert len(turns) >= 20
        np.testing.assert_allclose(
            turns, np.tile([0.0, 0.0, sign * TEN_DEG], (len(turns), 1)), rtol=0, atol=1e-6
        )
    # colliding forward moves never go further than commanded and never turn
    hit = clean["move_forward"][clean["move_forward_collided"]]
    assert np.all(np.hypot(hit[:, 0], hit[:, 1]) <= 0.25 + 1e-6)
    assert np.allclose(hit[:, 2], 0.0, atol=1e-9)


def test_noisy_motion_spreads(noisy):
    fwd = _free(noisy, "move_forward")
    assert len(fwd) >= 20
    # LoCoBot ILQR forward: along-motion std ~0.077 m, lateral ~0.069 m, yaw ~0.062 rad
    sd = fwd.std(axis=0)
    assert 0.03 < sd[0] < 0.15 and 0.03 < sd[1] < 0.15 and 0.02 < sd[2] < 0.12, sd
    assert abs(fwd[:, 0].mean() - 0.25) < 0.08
    for key, sign in (("turn_left", 1.0), ("turn_right", -1.0)):
        turns = _free(noisy, key)
        assert len(turns) >= 20
        sd = turns.std(axis=0)
        assert np.all(sd > 0), sd
        assert 0.03 < sd[2] < 0.2, sd  # ILQR turn yaw std ~0.09 rad after truncation
        assert np.all(sign * turns[:, 2] > 0)  # a noisy turn still turns the commanded way
        assert abs(turns[:, 2].mean() - sign * TEN_DEG) < 0.1


def test_plot(clean, noisy, tmp_path):
    out = plot_egomotion_stats([("noiseless", clean), ("noisy", noisy)], tmp_path / "a" / "e.png")
    assert out.exists() and out.stat().st_size > 10_000
    single = plot_egomotion_stats(clean, tmp_path / "single.png", exclude_collisions=True)
    assert single.exists()
    with pytest.raises(ValueError, match="move_forward"):
        plot_egomotion_stats({"turn_left": np.zeros((2, 3))}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="no stats"):
        plot_egomotion_stats([], tmp_path / "bad.png")


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_steps"):
        collect_egomotion_stats("habitat2019", n_steps=0)
    with pytest.raises(ValueError, match="action_probs"):
        collect_egomotion_stats("habitat2019", n_steps=5, action_probs=(1.0, -1.0, 0.5))
