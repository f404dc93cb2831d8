"""The action codes and their nominal motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.actions import (
    MOVE_FORWARD,
    NO_ACTION,
    STOP,
    TURN_LEFT,
    TURN_RIGHT,
    check_stop_within,
    lookup_motion,
    nominal_motion_table,
)


def test_nominal_motion_table() -> None:
    table = nominal_motion_table(0.25, 30.0)
    assert table.shape == (NO_ACTION + 1, 4)
    np.testing.assert_allclose(table[MOVE_FORWARD], [0.25, 0, 0, 0])
    np.testing.assert_allclose(table[TURN_LEFT], [0, 0, 0, math.radians(30)])
    np.testing.assert_allclose(table[TURN_RIGHT], [0, 0, 0, -math.radians(30)])
    assert not table[STOP].any() and not table[NO_ACTION].any()
    np.testing.assert_array_equal(lookup_motion(table, TURN_LEFT), table[TURN_LEFT])
    lookup_motion(table, TURN_LEFT)[3] = 0.0  # a copy: the table is unchanged
    assert table[TURN_LEFT, 3] > 0


def test_nominal_motion_errors() -> None:
    table = nominal_motion_table(0.25, 10.0)
    with pytest.raises(ValueError, match="unknown action 7"):
        lookup_motion(table, 7)
    with pytest.raises(ValueError, match="unknown action"):
        lookup_motion(table, NO_ACTION)
    with pytest.raises(ValueError, match="non-negative"):
        nominal_motion_table(-0.1, 10.0)


def test_stop_within_is_a_radius_in_metres() -> None:
    assert check_stop_within(None) is None
    assert check_stop_within("0.25") == 0.25 and check_stop_within(5) == 5.0
    for bad in (0, -0.1, float("nan"), float("inf"), 5.01, "near", [0.2]):
        with pytest.raises(ValueError, match="stop_within"):
            check_stop_within(bad)
