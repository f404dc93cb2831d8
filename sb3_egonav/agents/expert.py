"""Non-learned reference agents: the shortest-path follower expert, a random agent and a blind
walker that bumps into things."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.geometry import wrap_angle
from sb3_egonav.sim.motion import move

__all__ = ["ShortestPathExpert", "RandomAgent", "CollisionWalker"]


class ShortestPathExpert:
    """Follows the geodesic shortest path to the goal (like Habitat's ``ShortestPathFollower``).

    It reads the simulator's privileged state (true pose and the geodesic field), aims at the
    point ``lookahead`` metres ahead on the shortest path, turns when that point is more than
    half a turn step off its heading, otherwise moves forward, and calls STOP once the
    geodesic distance is below the success distance.

    Args:
        env: a PointNav env (any wrapper stack around a ``PointNavEnv``).
        exploration: probability of a uniformly random non-STOP action instead (to diversify
            data, e.g. egomotion datasets).
        lookahead: distance (m) of the aim point along the path.
        stop_margin: STOP when the distance is below ``success_distance - stop_margin``.
        seed: seed of the exploration random generator.
    """

    def __init__(
        self,
        env: gym.Env,
        exploration: float = 0.0,
        lookahead: float = 0.5,
        stop_margin: float = 0.02,
        seed: int | None = None,
    ) -> None:
        if not 0.0 <= exploration <= 1.0:
            raise ValueError(f"exploration is a probability in [0, 1], got {exploration}")
        if lookahead <= 0:
            raise ValueError(f"lookahead must be > 0, got {lookahead}")
        self.env = env
        self.base = env.unwrapped
        if not hasattr(self.base, "field") or not hasattr(self.base, "navgrid"):
            raise TypeError("ShortestPathExpert needs an sb3_egonav PointNavEnv (or a wrapper of one)")
        self.exploration = float(exploration)
        self.lookahead = float(lookahead)
        self.stop_margin = float(stop_margin)
        self.rng = np.random.default_rng(seed)
        self._episode = None
        self._escape: int | None = None
        self._escape_steps = 0

    def seed(self, seed: int | None = None) -> None:
        """Reseed the exploration random generator."""
        self.rng = np.random.default_rng(seed)

    def act(self, observation: Any = None) -> int:
        """The expert action in the env's current state (the observation is not needed)."""
        base = self.base
        cfg = base.config
        if base.distance_to_goal < cfg.success_distance - self.stop_margin:
            return STOP
        if self.exploration > 0.0 and self.rng.random() < self.exploration:
            return int(self.rng.integers(1, 4))
        x, y, yaw = base.pose
        half = 0.5 * math.radians(cfg.turn_angle) + 1e-6
        d0 = base.distance_to_goal
        # aim far along the path; when the straight move that way is blocked (it would cut a
        # corner), aim at nearer points of the path, which can be reached without touching
        heading = yaw
        for reach in (self.lookahead, 0.5 * self.lookahead, 0.1):
            wx, wy = base.field.lookahead(x, y, reach)
            heading = math.atan2(wy - y, wx - x)
            (nx, ny, _), _ = move(base.navgrid, (x, y, heading), (cfg.forward_step, 0.0, 0.0), cfg.sliding)
            if d0 - base.field.distance(nx, ny) > 0.2 * cfg.forward_step:
                break
        err = wrap_angle(heading - yaw)
        if base.episode is not self._episode:
            self._episode, self._escape, self._escape_steps = base.episode, None, 0
        if abs(err) <= half or self._escape is not None:
            # check the move along the actual heading: a few degrees off the aim can hit a corner
            (nx, ny, _), _ = move(base.navgrid, (x, y, yaw), (cfg.forward_step, 0.0, 0.0), cfg.sliding)
            if d0 - base.field.distance(nx, ny) > 0.1 * cfg.forward_step:
                self._escape, self._escape_steps = None, 0
                return MOVE_FORWARD
            # blocked: keep turning one way until a forward move makes progress again; after a
            # full turn without one, a random action shakes the agent loose
            if self._escape is None:
                self._escape = TURN_LEFT if err >= 0 else TURN_RIGHT
            self._escape_steps += 1
            if self._escape_steps * math.radians(cfg.turn_angle) > 2 * math.pi:
                self._escape, self._escape_steps = None, 0
                return int(self.rng.choice([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT]))
            return self._escape
        return TURN_LEFT if err > 0 else TURN_RIGHT

    def predict(self, observation: Any = None, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict`` for one (non-vectorized) env."""
        return np.array(self.act()), state


class RandomAgent:
    """Uniformly random actions; by default STOP is excluded until the step limit.

    Args:
        action_space: the env's action space (or ``None`` for ``Discrete(4)``).
        allow_stop: whether STOP may be drawn.
        seed: random seed.
    """

    def __init__(self, action_space: gym.Space | None = None, allow_stop: bool = False,
                 seed: int | None = None) -> None:
        self.allow_stop = allow_stop
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int | None = None) -> None:
        """Reseed the random generator."""
        self.rng = np.random.default_rng(seed)

    def act(self, observation: Any = None) -> int:
        """A random action."""
        return int(self.rng.integers(0 if self.allow_stop else 1, 4))

    def predict(self, observation: Any = None, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict``; batched observations get one action per env."""
        n = None
        if isinstance(observation, dict) and "pointgoal" in observation:
            pg = np.asarray(observation["pointgoal"])
            n = pg.shape[0] if pg.ndim == 2 else None
        if n is None:
            return np.array(self.act()), state
        return np.array([self.act() for _ in range(n)]), state


class CollisionWalker:
    """A blind scripted walk that collides often: runs of forward steps, each followed by a few
    turns one way; never STOP. It ignores the goal and the observations, so it walks into walls
    and furniture and keeps pushing against them until its run ends: a test of localization
    where the agent bumps into things (sliding, blocked moves), as early learned policies do.

    Args:
        run: the inclusive range of forward steps per run.
        turns: the inclusive range of turns after a run (left or right, drawn per run).
        seed: seed of the random generator.
    """

    def __init__(self, run: tuple[int, int] = (4, 15), turns: tuple[int, int] = (1, 6),
                 seed: int | None = None) -> None:
        for name, (lo, hi) in (("run", run), ("turns", turns)):
            if not 1 <= int(lo) <= int(hi):
                raise ValueError(f"{name} must be a range (lo, hi) with 1 <= lo <= hi, got {(lo, hi)}")
        self.run, self.turns = (int(run[0]), int(run[1])), (int(turns[0]), int(turns[1]))
        self.seed(seed)

    def seed(self, seed: int | None = None) -> None:
        """Reseed the random generator and start a new run."""
        self.rng = np.random.default_rng(seed)
        self._plan: list[int] = []

    def reset(self) -> None:
        """Start a new episode with a new run (the random stream goes on)."""
        self._plan = []

    def act(self, observation: Any = None) -> int:
        """The next action of the walk."""
        if not self._plan:
            forward = int(self.rng.integers(self.run[0], self.run[1] + 1))
            n_turns = int(self.rng.integers(self.turns[0], self.turns[1] + 1))
            turn = TURN_LEFT if self.rng.random() < 0.5 else TURN_RIGHT
            self._plan = [MOVE_FORWARD] * forward + [turn] * n_turns
        return self._plan.pop(0)

    def predict(self, observation: Any = None, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict`` for one (non-vectorized) env."""
        return np.array(self.act()), state
