"""LoCoBot actuation noise, as habitat-sim's PyRobot noise model applies it.

The parameters were measured on a real LoCoBot by the PyRobot authors (Murali et al., 2019) for
three low-level position controllers and are the ones habitat-sim ships in
``habitat_sim/agent/controls/pyrobot_noisy_controls.py``; the paper (Datta et al., CoRL 2020)
uses LoCoBot with the ILQR controller at multiplier 1.0. Please cite PyRobot when you use them.

How a noisy action is drawn (reproducing habitat-sim's semantics):

* Each motion type (a forward move, a turn) has a diagonal Gaussian over the translation noise
  ``(along motion, lateral)`` and a Gaussian over the rotation noise. The tabulated numbers are
  **means and variances** (std = sqrt(variance)); a zero variance is a constant at the mean.
* Every component is drawn from a normal truncated at +-3 std around its mean. For a forward move
  the along-motion component is additionally truncated below at ``-0.95 * |step|``; for a turn the
  rotation component below at ``-0.95 * |angle|`` (so the robot always moves a little in the
  commanded direction). The truncated draw is then scaled by ``multiplier``.
* The along-motion and lateral noise of a forward move, and the rotation noise of a turn, are
  multiplied by the sign of the commanded amount (habitat: ``sign(amount + 1e-8)``), so forward
  moves and turns in either direction overshoot on average. A turn's translation noise and a
  forward move's rotation noise are not sign-flipped (their commanded amount is 0).
* Noise is added to both position and heading for every action: a forward move also turns a
  little, a turn also moves a little. STOP does not move and gets no noise.

Frames: habitat's lateral axis is the agent's +X, which points to the **right** in habitat
(-Z forward, +Y up). Our agent frame is x forward, y **left** (see :mod:`sb3_egonav.geometry`), so
the lateral noise enters ``dy`` with a minus sign: the positive lateral means of the tables make
the agent drift to the right. Yaw is counter-clockwise in both (habitat rotates about +Y up).
The returned motion ``(dx, dy, dyaw)`` is the commanded displacement in the agent frame *before*
the move followed by the heading change; habitat translates first and then rotates, which is
the same motion.

Example:
    >>> import numpy as np
    >>> model = ActuationNoiseModel("ilqr", multiplier=1.0)
    >>> dx, dy, dyaw = model.sample_forward(0.25, np.random.default_rng(0))
"""

from __future__ import annotations

import math
import numbers
import operator
from dataclasses import dataclass, field
from statistics import NormalDist
from types import MappingProxyType

import numpy as np

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT

__all__ = [
    "CONTROLLERS",
    "ACTUATION_NOISE_CHOICES",
    "MOTION_KINDS",
    "MotionNoise",
    "LOCOBOT_NOISE_MODELS",
    "ActuationNoiseModel",
    "make_actuation_noise",
    "normal_ppf",
]

#: Valid controller names (LoCoBot), lower case.
CONTROLLERS = ("ilqr", "proportional", "movebase")
#: Valid values of the env's ``actuation_noise`` argument ("none" = noiseless).
ACTUATION_NOISE_CHOICES = ("none",) + CONTROLLERS
#: Motion types with their own noise model.
MOTION_KINDS = ("forward", "turn")

#: Standardized truncation half-width of every component (habitat: ``a, b = -3, 3``).
TRUNCATION_STDS = 3.0
#: Fraction of the commanded amount below which a noisy move may not fall (habitat: 0.95).
MIN_PROGRESS_FRACTION = 0.95
_SIGN_EPS = 1e-8
_MAX_CACHE = 64


@dataclass(frozen=True)
class MotionNoise:
    """Noise of one motion type of one controller (habitat's ``MotionNoiseModel``).

    Attributes:
        translation_mean: Mean of the translation noise ``(along motion, lateral)`` in metres;
            lateral is habitat's +X axis, i.e. to the agent's right.
        translation_var: Variances of the two translation components (m^2).
        rotation_mean: Mean of the heading noise in radians (counter-clockwise).
        rotation_var: Variance of the heading noise (rad^2).
    """

    translation_mean: tuple[float, float]
    translation_var: tuple[float, float]
    rotation_mean: float
    rotation_var: float

    @property
    def mean(self) -> np.ndarray:
        """Means ``(along, lateral, rotation)`` as a float64 array of shape (3,)."""
        return np.array([*self.translation_mean, self.rotation_mean], dtype=np.float64)

    @property
    def std(self) -> np.ndarray:
        """Standard deviations ``(along, lateral, rotation)``, float64 array of shape (3,)."""
        return np.sqrt(np.array([*self.translation_var, self.rotation_var], dtype=np.float64))


#: LoCoBot noise models per controller and motion kind (values from habitat-sim / PyRobot).
LOCOBOT_NOISE_MODELS: MappingProxyType[str, MappingProxyType[str, MotionNoise]] = MappingProxyType(
    {
        "ilqr": MappingProxyType(
            {
                "forward": MotionNoise((0.014, 0.009), (0.006, 0.005), 0.008, 0.004),
                "turn": MotionNoise((0.003, 0.003), (0.002, 0.003), 0.023, 0.012),
            }
        ),
        "proportional": MappingProxyType(
            {
                "forward": MotionNoise((0.017, 0.042), (0.007, 0.023), 0.031, 0.026),
                "turn": MotionNoise((0.001, 0.005), (0.001, 0.004), 0.043, 0.017),
            }
        ),
        "movebase": MappingProxyType(
            {
                "forward": MotionNoise((0.074, 0.036), (0.019, 0.033), 0.189, 0.038),
                "turn": MotionNoise((0.002, 0.003), (0.0, 0.002), 0.219, 0.019),
            }
        ),
    }
)

# ---------------------------------------------------------------------------------------------
# Standard normal quantile function (Wichura 1988, algorithm AS241, as in Python's statistics).
# ---------------------------------------------------------------------------------------------
_STD_NORMAL = NormalDist()
_A = (2.509080928730122673e3, 3.343057558358812810e4, 6.726577092700870085e4,
      4.592195393154987146e4, 1.373169376550946112e4, 1.971590950306551443e3,
      1.331416678917843775e2, 3.387132872796366608e0)  # fmt: skip
_B = (5.226495278852854561e3, 2.872908573572194267e4, 3.930789580009271061e4,
      2.121379430158659587e4, 5.394196021424751108e3, 6.871870074920579083e2,
      4.231333070160091125e1, 1.0)  # fmt: skip
_C = (7.745450142783414076e-4, 2.272384498926918458e-2, 2.417807251774506118e-1,
      1.270458252452368383e0, 3.647848324763204605e0, 5.769497221460691406e0,
      4.630337846156545296e0, 1.423437110749683577e0)  # fmt: skip
_D = (1.050750071644416843e-9, 5.475938084995344946e-4, 1.519866656361645720e-2,
      1.481039764274800746e-1, 6.897673349851000046e-1, 1.676384830183803849e0,
      2.053191626637758822e0, 1.0)  # fmt: skip
_E = (2.010334399292288133e-7, 2.711555568743487578e-5, 1.242660947388078439e-3,
      2.653218952657612309e-2, 2.965605718285048912e-1, 1.784826539917291336e0,
      5.463784911164114370e0, 6.657904643501103777e0)  # fmt: skip
_F = (2.044263103389939786e-15, 1.421511758316445889e-7, 1.846318317510054682e-5,
      7.868691311456132591e-4, 1.487536129085061485e-2, 1.369298809227358053e-1,
      5.998322065558879377e-1, 1.0)  # fmt: skip


def _poly(coeffs: tuple[float, ...], r: np.ndarray) -> np.ndarray:
    out = np.full_like(r, coeffs[0])
    for c in coeffs[1:]:
        out = out * r + c
    return out


def normal_ppf(p: np.ndarray) -> np.ndarray:
    """Standard normal quantile (inverse CDF), vectorized, accurate to about 1e-16 relative.

    Wichura's algorithm AS241 (the one :class:`statistics.NormalDist` uses), so the scalar and the
    vectorized sampling paths of :class:`ActuationNoiseModel` agree to rounding.

    Args:
        p: Probabilities, strictly inside (0, 1).

    Returns:
        float64 array of the same shape with ``Phi^-1(p)``.

    Raises:
        ValueError: if any ``p`` is outside the open interval (0, 1).
    """
    p = np.asarray(p, dtype=np.float64)
    if not np.all((p > 0.0) & (p < 1.0)):
        raise ValueError("normal_ppf needs probabilities strictly inside (0, 1)")
    q = p - 0.5
    out = np.empty_like(p)
    central = np.abs(q) <= 0.425
    if np.any(central):
        qc = q[central]
        r = 0.180625 - qc * qc
        out[central] = qc * _poly(_A, r) / _poly(_B, r)
    tail = ~central
    if np.any(tail):
        qt = q[tail]
        r = np.sqrt(-np.log(np.where(qt <= 0.0, p[tail], 1.0 - p[tail])))
        near = r <= 5.0
        x = np.where(
            near,
            _poly(_C, r - 1.6) / _poly(_D, r - 1.6),
            _poly(_E, r - 5.0) / _poly(_F, r - 5.0),
        )
        out[tail] = np.where(qt < 0.0, -x, x)
    return out


def _normal_cdf(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def _sign(amount: float) -> float:
    """Habitat's ``np.sign(amount + 1e-8)`` (0 counts as positive)."""
    return 1.0 if amount + _SIGN_EPS >= 0.0 else -1.0


@dataclass(frozen=True)
class _Truncation:
    """Pre-computed inverse-CDF sampling constants of the 3 components of one (kind, amount)."""

    mean: np.ndarray  # (3,) means
    std: np.ndarray  # (3,) standard deviations (0 = constant)
    low: np.ndarray  # (3,) lowest allowed raw sample
    high: np.ndarray  # (3,) highest allowed raw sample
    p_low: np.ndarray  # (3,) Phi(a)
    p_width: np.ndarray  # (3,) Phi(b) - Phi(a)
    scalar: tuple[tuple[float, float, float, float, float, float], ...]  # per-component python

    @classmethod
    def build(cls, noise: MotionNoise, truncated: int, lower: float) -> _Truncation:
        """Constants for ``noise`` with component ``truncated`` additionally bounded below."""
        mean, std = noise.mean, noise.std
        a = np.full(3, -TRUNCATION_STDS)
        b = np.full(3, TRUNCATION_STDS)
        if std[truncated] > 0.0:
            a[truncated] = max((lower - mean[truncated]) / std[truncated], -TRUNCATION_STDS)
            if a[truncated] >= b[truncated]:
                raise ValueError(
                    f"truncation bound {lower} lies above mean + {TRUNCATION_STDS} std of the "
                    "noise model; the commanded amount is not sampleable"
                )
        p_low = np.array([_normal_cdf(v) for v in a])
        p_width = np.array([_normal_cdf(v) for v in b]) - p_low
        low, high = mean + a * std, mean + b * std
        scalar = tuple(
            (float(m), float(s), float(pl), float(pw), float(lo), float(hi))
            for m, s, pl, pw, lo, hi in zip(mean, std, p_low, p_width, low, high)
        )
        return cls(mean, std, low, high, p_low, p_width, scalar)

    def draw_one(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """Three raw (unscaled) truncated samples, python floats (the fast scalar path)."""
        u0, u1, u2 = rng.random(3).tolist()
        out = []
        for u, (m, s, pl, pw, lo, hi) in zip((u0, u1, u2), self.scalar):
            if s == 0.0:
                out.append(m)
                continue
            x = m + s * _STD_NORMAL.inv_cdf(pl + u * pw)
            out.append(lo if x < lo else hi if x > hi else x)
        return out[0], out[1], out[2]

    def draw_many(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, 3)`` raw truncated samples, consuming the stream as ``n`` :meth:`draw_one` do."""
        u = rng.random((n, 3))
        x = self.mean + self.std * normal_ppf(self.p_low + u * self.p_width)
        return np.clip(x, self.low, self.high)


@dataclass(frozen=True)
class ActuationNoiseModel:
    """LoCoBot actuation noise of one controller, scaled by a multiplier.

    Args:
        controller: One of :data:`CONTROLLERS` (case-insensitive): ``"ilqr"`` (the paper's
            choice and the best of the three), ``"proportional"`` (Habitat Challenge 2020/2021),
            ``"movebase"``.
        multiplier: Scale of every noise sample (after truncation, as habitat); 0 gives exact
            nominal motion. Must be finite and >= 0.

    Raises:
        ValueError: unknown controller, or a negative / non-finite multiplier.
        TypeError: a multiplier that is not a real number.
    """

    controller: str = "ilqr"
    multiplier: float = 1.0
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.controller, str) or self.controller.lower() not in CONTROLLERS:
            raise ValueError(
                f"unknown controller {self.controller!r}; valid controllers: {CONTROLLERS}"
            )
        object.__setattr__(self, "controller", self.controller.lower())
        if isinstance(self.multiplier, bool) or not isinstance(self.multiplier, numbers.Real):
            raise TypeError(f"multiplier must be a real number, got {self.multiplier!r}")
        if not math.isfinite(self.multiplier) or self.multiplier < 0.0:
            raise ValueError(f"multiplier must be finite and >= 0, got {self.multiplier!r}")
        object.__setattr__(self, "multiplier", float(self.multiplier))

    # -- parameters ---------------------------------------------------------------------------
    def motion_noise(self, kind: str) -> MotionNoise:
        """The tabulated :class:`MotionNoise` of ``kind`` ("forward" or "turn")."""
        if kind not in MOTION_KINDS:
            raise ValueError(f"unknown motion kind {kind!r}; valid kinds: {MOTION_KINDS}")
        return LOCOBOT_NOISE_MODELS[self.controller][kind]

    def _truncation(self, kind: str, amount: float) -> _Truncation:
        key = (kind, amount)
        trunc = self._cache.get(key)
        if trunc is None:
            noise = self.motion_noise(kind)
            if not math.isfinite(amount):
                raise ValueError(f"the commanded {kind} amount must be finite, got {amount!r}")
            lower = -MIN_PROGRESS_FRACTION * abs(amount)
            trunc = _Truncation.build(noise, 0 if kind == "forward" else 2, lower)
            if len(self._cache) >= _MAX_CACHE:
                self._cache.clear()
            self._cache[key] = trunc
        return trunc

    # -- sampling -----------------------------------------------------------------------------
    def sample_forward(self, step: float, rng: np.random.Generator) -> tuple[float, float, float]:
        """Noisy commanded egomotion of a forward move of ``step`` metres.

        Args:
            step: Commanded distance in metres (negative moves backward, as habitat's
                ``move_backward``).
            rng: Source of all randomness.

        Returns:
            ``(dx, dy, dyaw)``: displacement along forward and to the left (m) in the agent frame
            before the move, and the heading change (rad, counter-clockwise).
        """
        step = float(step)
        raw = self._truncation("forward", step).draw_one(rng)
        k = self.multiplier * _sign(step)
        return step + k * raw[0], -k * raw[1], self.multiplier * raw[2]

    def sample_turn(self, angle: float, rng: np.random.Generator) -> tuple[float, float, float]:
        """Noisy commanded egomotion of a turn by ``angle`` radians (positive = left / CCW).

        Args:
            angle: Signed commanded turn in radians.
            rng: Source of all randomness.

        Returns:
            ``(dx, dy, dyaw)`` as :meth:`sample_forward`.
        """
        angle = float(angle)
        raw = self._truncation("turn", angle).draw_one(rng)
        m = self.multiplier
        return m * raw[0], -m * raw[1], angle + m * _sign(angle) * raw[2]

    def sample(
        self, action: int, step: float, turn_angle: float, rng: np.random.Generator
    ) -> tuple[float, float, float]:
        """Noisy commanded egomotion of a discrete action (codes of :mod:`sb3_egonav.actions`).

        Args:
            action: STOP, MOVE_FORWARD, TURN_LEFT or TURN_RIGHT.
            step: Forward step in metres.
            turn_angle: Magnitude of a turn in radians (TURN_LEFT turns by ``+turn_angle``,
                TURN_RIGHT by ``-turn_angle``).
            rng: Source of all randomness.

        Returns:
            ``(dx, dy, dyaw)``; ``(0, 0, 0)`` for STOP (no motion, no noise).

        Raises:
            ValueError: an action code that is not one of the four.
        """
        try:
            code = operator.index(action)
        except TypeError:
            raise ValueError(f"action must be an integer code, got {action!r}") from None
        if code == MOVE_FORWARD:
            return self.sample_forward(step, rng)
        if code == TURN_LEFT:
            return self.sample_turn(abs(float(turn_angle)), rng)
        if code == TURN_RIGHT:
            return self.sample_turn(-abs(float(turn_angle)), rng)
        if code == STOP:
            return 0.0, 0.0, 0.0
        raise ValueError(
            f"unknown action {code}; valid actions: STOP={STOP}, MOVE_FORWARD={MOVE_FORWARD}, "
            f"TURN_LEFT={TURN_LEFT}, TURN_RIGHT={TURN_RIGHT}"
        )

    def sample_many(
        self, kind: str, amount: float, n: int, rng: np.random.Generator
    ) -> np.ndarray:
        """``n`` noisy egomotions of one motion at once (for statistics).

        Consumes ``rng`` exactly as ``n`` successive :meth:`sample_forward` /
        :meth:`sample_turn` calls, and returns the same values up to rounding.

        Args:
            kind: "forward" (``amount`` = step in metres) or "turn" (``amount`` = signed angle in
                radians).
            amount: Commanded amount.
            n: Number of samples (>= 0).
            rng: Source of all randomness.

        Returns:
            float64 array of shape ``(n, 3)`` with rows ``(dx, dy, dyaw)``.
        """
        n = operator.index(n)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        amount = float(amount)
        raw = self._truncation(kind, amount).draw_many(n, rng)
        m = self.multiplier
        out = np.empty((n, 3), dtype=np.float64)
        if kind == "forward":
            k = m * _sign(amount)
            out[:, 0] = amount + k * raw[:, 0]
            out[:, 1] = -k * raw[:, 1]
            out[:, 2] = m * raw[:, 2]
        else:
            out[:, 0] = m * raw[:, 0]
            out[:, 1] = -m * raw[:, 1]
            out[:, 2] = amount + m * _sign(amount) * raw[:, 2]
        return out


def make_actuation_noise(name: str, multiplier: float = 1.0) -> ActuationNoiseModel | None:
    """The actuation model for an env's ``actuation_noise`` setting.

    Args:
        name: One of :data:`ACTUATION_NOISE_CHOICES`; "none" means noiseless.
        multiplier: Noise multiplier (see :class:`ActuationNoiseModel`).

    Returns:
        ``None`` for "none", otherwise an :class:`ActuationNoiseModel`.

    Raises:
        ValueError: an unknown name.
    """
    if not isinstance(name, str) or name.lower() not in ACTUATION_NOISE_CHOICES:
        raise ValueError(
            f"unknown actuation noise {name!r}; valid choices: {ACTUATION_NOISE_CHOICES}"
        )
    if name.lower() == "none":
        return None
    return ActuationNoiseModel(name.lower(), multiplier)
