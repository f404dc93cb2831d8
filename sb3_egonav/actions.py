"""The discrete action codes of every PointNav env (part of the public interface)."""

from __future__ import annotations

STOP = 0
MOVE_FORWARD = 1
TURN_LEFT = 2
TURN_RIGHT = 3
#: Value of the ``prev_action`` observation at the start of an episode (no action taken yet).
NO_ACTION = 4

ACTION_NAMES = ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")

__all__ = ["STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT", "NO_ACTION", "ACTION_NAMES"]
