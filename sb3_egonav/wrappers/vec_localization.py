"""Localization at the vector level: every env's estimate from one batched odometer call.

The per-env wrappers (:mod:`sb3_egonav.wrappers.localization`) run the odometer once per env
and step, inside each env's process. :class:`VecLocalization` wraps a ``VecEnv`` of
ground-truth envs instead and, each vector step, gives the odometer's network all the envs'
frame pairs at once (one ``predict_batch`` call), in the training process (where a GPU, if any,
is). The estimates are kept per env, with the same integration as the per-env wrappers
(:class:`~sb3_egonav.wrappers.localization.LocalizationEstimate`), so the observations and the
``info`` entries (``pose_estimate``, ``pointgoal_estimate``, the ``terminal_observation`` of a
finished episode) are those of the per-env wrapper, up to float rounding of the batched network.

Odometers that keep per-episode state around a network (``+manhattan``, ``+keyframe``,
``+gicp``) get one copy per env sharing the one network: the network's prediction for each env's
pair is computed in the batch and handed to that env's copy when it asks for it. Odometers without
a network (oracle, dead reckoning) run per env.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvObs,
    VecEnvStepReturn,
    VecEnvWrapper,
)

from sb3_egonav.odometry.base import DeadReckoningOdometer, odometer_view
from sb3_egonav.odometry.spec import nominal_motion, resolve_odometer
from sb3_egonav.wrappers.localization import (
    LOCALIZATION_KINDS,
    LocalizationEstimate,
    localization_space,
)

__all__ = ["VecLocalization", "network_of"]


class _EnvView:
    """What the odometer grammar reads from an env (its configuration, cameras and sensor
    contracts), fetched once from env 0 of a VecEnv."""

    def __init__(self, venv: VecEnv) -> None:
        self.config = venv.get_attr("config", indices=[0])[0]
        self.camera = venv.get_attr("camera", indices=[0])[0]
        self.odometer_camera = venv.get_attr("odometer_camera", indices=[0])[0] if venv.has_attr("odometer_camera") else None
        self._contract = venv.env_method("sensor_contract", indices=[0])[0]
        self._odometer_contract = (venv.env_method("odometer_contract", indices=[0])[0]
                                   if venv.has_attr("odometer_contract") else self._contract)

    @property
    def unwrapped(self) -> _EnvView:
        return self

    def sensor_contract(self) -> Any:
        return self._contract

    def odometer_contract(self) -> Any:
        return self._odometer_contract


def network_of(odometer: Any, depth: int = 4) -> Any | None:
    """The network odometer (an object with ``predict_batch``) an odometer runs, or None.

    ``odometer`` itself when it has ``predict_batch``, else the first one among the odometers it
    wraps (attributes with a ``predict`` method, searched ``depth`` levels deep).
    """
    if callable(getattr(odometer, "predict_batch", None)):
        return odometer
    if depth <= 0:
        return None
    for value in vars(odometer).values() if hasattr(odometer, "__dict__") else ():
        if value is not odometer and callable(getattr(value, "predict", None)):
            found = network_of(value, depth - 1)
            if found is not None:
                return found
    return None


class _Prefetched:
    """Stands in for the shared network inside one env's copy of a stateful odometer: answers
    ``predict`` for this step's pair with the row computed in the batch, and forwards everything
    else (other pairs, ``predict_from``, attributes) to the network."""

    def __init__(self, network: Any) -> None:
        self._network = network
        self._pair: tuple[Any, Any, int] | None = None
        self._value: np.ndarray | None = None

    def prime(self, src: Any, tgt: Any, action: int, value: np.ndarray) -> None:
        """Set the prediction for the pair ``(src, tgt, action)`` of this step."""
        self._pair, self._value = (src, tgt, int(action)), value

    def predict(self, src_obs: Any, tgt_obs: Any, action: int, *args: Any, **kwargs: Any) -> np.ndarray:
        """The batched row for this step's pair; the network's own answer for any other."""
        pair = self._pair
        if pair is not None and src_obs is pair[0] and tgt_obs is pair[1] and int(action) == pair[2]:
            return np.array(self._value, dtype=np.float64)
        return self._network.predict(src_obs, tgt_obs, action, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._network, name)

    def __deepcopy__(self, memo: dict[int, Any]) -> _Prefetched:
        return _Prefetched(self._network)


class VecLocalization(VecEnvWrapper):
    """A localization layer for all envs of a VecEnv (see the module docstring).

    Args:
        venv: A VecEnv of PointNav envs with ground-truth localization (``localization="gt"``),
            whose ``reset_infos`` carry each new episode's ``start_pose`` (SB3's vector envs and
            this package's do).
        kind: ``"gt"``, ``"none"``, ``"dead_reckoning"`` or ``"ego"``.
        odometer: For ``"ego"``: any odometer specification of
            :func:`~sb3_egonav.odometry.spec.resolve_odometer`.
        expose_pose: Add the observation key ``"pose_estimate"`` (pose relative to the start).
        device: Device of an odometer loaded from a checkpoint.
        check: Check the odometer's input contract against the envs' sensors.
        threads: Torch threads of the batched network call on the CPU (None: the process's
            setting). The env workers wait while it runs, so it may use every core; on a machine
            busy with other work keep it at 1.
        goal_margin: Metres added to every env's observed goal distance (see
            :mod:`sb3_egonav.wrappers.localization`).

    Raises:
        ValueError: An unknown ``kind``, ``"ego"`` without an odometer (or another kind with one),
            or an odometer that does not match the envs' sensors.
    """

    def __init__(
        self,
        venv: VecEnv,
        kind: str = "ego",
        odometer: Any = None,
        expose_pose: bool = False,
        device: str = "cpu",
        check: bool = True,
        threads: int | None = None,
        goal_margin: float = 0.0,
    ) -> None:
        if threads is not None and int(threads) < 1:
            raise ValueError(f"threads must be >= 1 or None, got {threads}")
        self.threads = None if threads is None else int(threads)
        if kind not in LOCALIZATION_KINDS:
            raise ValueError(f"unknown localization {kind!r}; choose one of {LOCALIZATION_KINDS}")
        if (kind == "ego") != (odometer is not None):
            raise ValueError("VecLocalization takes an odometer with kind='ego' and only then, "
                             f"got kind={kind!r}, odometer={odometer!r}")
        space = localization_space(venv.observation_space, expose_pose, type(self).__name__)
        super().__init__(venv, observation_space=space)
        self.kind, self.device = kind, device
        self._view = _EnvView(venv)
        self._estimates = [LocalizationEstimate(kind == "gt", expose_pose, goal_margin) for _ in range(self.num_envs)]
        self._odometers: list[Any] = [None] * self.num_envs
        self._networks: list[Any] = [None] * self.num_envs
        self._prev: list[dict[str, np.ndarray]] = []
        self._actions = np.zeros(self.num_envs, dtype=np.int64)
        if kind == "ego":
            self.set_odometer(odometer, check=check)
        elif kind == "dead_reckoning":
            self._assign(DeadReckoningOdometer(*nominal_motion(self._view)), range(self.num_envs))

    # -- odometers ------------------------------------------------------------------
    def set_odometer(self, odometer: Any, indices: Sequence[int] | int | None = None, check: bool = True) -> None:
        """Replace the odometer of the envs ``indices`` (default: all); their estimates so far
        are kept (the hot-swap).

        Raises:
            ValueError: Not an ``"ego"`` layer, or an odometer that does not match the sensors.
        """
        if self.kind != "ego":
            raise ValueError(f"set_odometer needs an 'ego' localization layer, this one is {self.kind!r}")
        odo = resolve_odometer(odometer, self._view, device=self.device)
        if check and hasattr(odo, "check_compatible"):
            odo.check_compatible(self._view.odometer_contract())
        targets = range(self.num_envs) if indices is None else ([indices] if isinstance(indices, int) else indices)
        self._assign(odo, targets)

    def _assign(self, odometer: Any, indices: Any) -> None:
        """Give each env of ``indices`` the odometer: the network itself when it is one, else
        its own copy (around the shared network, if it has one)."""
        network = network_of(odometer)
        for i in indices:
            if network is odometer:
                self._odometers[i], self._networks[i] = odometer, network
            elif network is not None:
                proxy = _Prefetched(network)
                self._odometers[i] = copy.deepcopy(odometer, memo={id(network): proxy})
                self._networks[i] = proxy
            else:
                self._odometers[i], self._networks[i] = copy.deepcopy(odometer), None

    # -- VecEnv API -------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        """Reset every env; each estimate starts at its start pose and true goal."""
        obs = self.venv.reset()
        infos = self._reset_infos()
        self._prev = [odometer_view(self._row(obs, i), infos[i]) for i in range(self.num_envs)]
        for i in range(self.num_envs):
            self._start(i, self._prev[i], infos[i])
        return self._observe(obs, infos)

    def step_async(self, actions: np.ndarray) -> None:
        """Send the actions (kept: the odometer needs them)."""
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(np.int64)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every env and integrate each one's egomotion estimate (one batched network call)."""
        if not self._prev:
            raise RuntimeError("call reset() before step()")
        obs, rewards, dones, infos = self.venv.step_wait()
        targets = [self._target(obs, infos, dones, i) for i in range(self.num_envs)]
        if self.kind == "gt":
            for i, est in enumerate(self._estimates):
                est.follow_env(targets[i], infos[i])
        elif self.kind == "ego" or self.kind == "dead_reckoning":
            for est, delta in zip(self._estimates, self._egomotion(targets, infos)):
                est.integrate(delta)
        else:  # "none": the goal given at the start, held fixed
            for est in self._estimates:
                est.integrate(np.zeros(4))
        reset_infos = self._reset_infos() if bool(np.any(dones)) else None
        for i in np.flatnonzero(dones):
            info = infos[i]
            info["terminal_observation"] = self._estimates[i].observe(info["terminal_observation"], info)
        for i in range(self.num_envs):
            # a continuing env's target is already its copied row; a finished one's is terminal
            self._prev[i] = odometer_view(self._row(obs, i), reset_infos[i]) if dones[i] else targets[i]
            if dones[i]:
                self._start(i, self._prev[i], reset_infos[i])
        return self._observe(obs, infos, dones), rewards, dones, infos

    # -- helpers ---------------------------------------------------------------------
    def _reset_infos(self) -> list[dict[str, Any]]:
        """The wrapped VecEnv's ``reset_infos`` (this layer's are the same dicts)."""
        infos = getattr(self.venv, "reset_infos", None)
        if infos is None or len(infos) != self.num_envs:
            raise RuntimeError(f"VecLocalization needs a VecEnv with reset_infos (SB3 >= 2), got {type(self.venv).__name__}")
        self.reset_infos = infos
        return infos

    def _start(self, i: int, obs: Mapping[str, Any], info: dict[str, Any]) -> None:
        self._estimates[i].reset(obs, info)
        reset = getattr(self._odometers[i], "reset", None)
        if callable(reset):
            reset()

    @staticmethod
    def _row(obs: Mapping[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
        """Env ``i``'s observation, copied (vector envs reuse their buffers)."""
        return {k: np.array(v[i], copy=True) for k, v in obs.items()}

    def _target(self, obs: Any, infos: list[dict[str, Any]], dones: np.ndarray, i: int) -> Mapping[str, Any]:
        """What the odometer reads of the observation env ``i``'s step ended on (the terminal one
        for a finished episode)."""
        row = dict(infos[i]["terminal_observation"]) if dones[i] else self._row(obs, i)
        return odometer_view(row, infos[i])

    def _egomotion(self, targets: list[dict[str, Any]], infos: list[dict[str, Any]]) -> list[np.ndarray]:
        """Each env's egomotion estimate of this step: the networks' rows for all envs in one
        batch per network, then each env's odometer."""
        rows = self._network_rows(targets)
        out = []
        for i, odo in enumerate(self._odometers):
            src, tgt, a = self._prev[i], targets[i], int(self._actions[i])
            if odo is self._networks[i] and i in rows:
                out.append(rows[i])
                continue
            if isinstance(self._networks[i], _Prefetched):
                self._networks[i].prime(src, tgt, a, rows[i])
            out.append(np.asarray(odo.predict(src, tgt, a, info=infos[i]), dtype=np.float64))
        return out

    def _network_rows(self, targets: list[dict[str, Any]]) -> dict[int, np.ndarray]:
        """``{env: network estimate}`` for every env with a network, one ``predict_batch`` per
        distinct network."""
        groups: dict[int, list[int]] = {}
        nets: dict[int, Any] = {}
        for i, net in enumerate(self._networks):
            if net is not None:
                real = net._network if isinstance(net, _Prefetched) else net
                groups.setdefault(id(real), []).append(i)
                nets[id(real)] = real
        rows: dict[int, np.ndarray] = {}
        if not groups:
            return rows
        previous = th.get_num_threads()
        if self.threads is not None:
            th.set_num_threads(self.threads)
        try:
            for key, envs in groups.items():
                rows.update(self._batch_rows(nets[key], envs, targets))
        finally:
            th.set_num_threads(previous)
        return rows

    def _batch_rows(self, network: Any, envs: list[int], targets: list[dict[str, Any]]) -> dict[int, np.ndarray]:
        """One ``predict_batch`` call of ``network`` for the envs ``envs``."""
        src = [self._prev[i] for i in envs]
        tgt = [targets[i] for i in envs]
        rgb = "rgb" in src[0] and "rgb" in tgt[0]
        out = network.predict_batch(
            np.stack([s["depth"] for s in src]), np.stack([t["depth"] for t in tgt]), self._actions[envs],
            rgb_src=np.stack([s["rgb"] for s in src]) if rgb else None,
            rgb_tgt=np.stack([t["rgb"] for t in tgt]) if rgb else None,
        )
        return {i: np.asarray(row, dtype=np.float64) for i, row in zip(envs, out)}

    def _observe(self, obs: dict[str, np.ndarray], infos: Sequence[dict[str, Any]], dones: Any = None) -> dict[str, np.ndarray]:
        """The vector observation with every env's estimate; the estimates written into the
        infos (into ``reset_infos`` for envs that just reset, as the per-env wrapper does)."""
        rows = []
        reset_infos = self._reset_infos()
        for i, est in enumerate(self._estimates):
            fresh = dones is None or bool(dones[i])
            info = reset_infos[i] if fresh else infos[i]
            rows.append(est.observe({"pointgoal": obs["pointgoal"][i]}, info))
        out = dict(obs)
        out["pointgoal"] = np.stack([r["pointgoal"] for r in rows]).astype(np.float32)
        if self._estimates[0].expose_pose:
            out["pose_estimate"] = np.stack([r["pose_estimate"] for r in rows]).astype(np.float32)
        return out
