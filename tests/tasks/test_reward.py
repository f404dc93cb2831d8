"""The paper's reward: ``r_t = s * 1[success] + (d_{t-1} - d_t) + slack``."""

from __future__ import annotations

import pytest

from sb3_egonav.tasks.reward import pointnav_reward


@pytest.mark.parametrize(
    "prev, now, success, expected",
    [
        (5.0, 4.75, False, 0.25 - 0.01),  # a forward step straight towards the goal
        (5.0, 5.0, False, -0.01),  # a turn
        (5.0, 5.2, False, -0.2 - 0.01),  # moving away
        (0.15, 0.15, True, 1.0 - 0.01),  # STOP inside the success radius
        (0.5, 0.5, False, -0.01),  # STOP too far
    ],
)
def test_paper_reward(prev, now, success, expected):
    assert pointnav_reward(prev, now, success) == pytest.approx(expected, abs=1e-12)


def test_custom_coefficients():
    assert pointnav_reward(2.0, 1.0, True, success_reward=2.5, slack_reward=-0.1) == pytest.approx(3.4)
    assert pointnav_reward(2.0, 1.0, False, success_reward=2.5, slack_reward=0.0) == pytest.approx(1.0)


def test_telescoping_sum():
    ds = [4.0, 3.75, 3.5, 3.6, 3.6, 3.1, 0.1]
    total = sum(pointnav_reward(a, b, False) for a, b in zip(ds[:-1], ds[1:]))
    assert total == pytest.approx((ds[0] - ds[-1]) - 0.01 * (len(ds) - 1))


def test_collision_reward_is_added_when_the_move_collided():
    assert pointnav_reward(2.0, 2.0, False, collided=True, collision_reward=-0.05) == pytest.approx(-0.06)
    assert pointnav_reward(2.0, 2.0, False, collided=False, collision_reward=-0.05) == pytest.approx(-0.01)
    assert pointnav_reward(2.0, 1.9, False, collided=True) == pytest.approx(0.09)  # the paper's: no penalty
