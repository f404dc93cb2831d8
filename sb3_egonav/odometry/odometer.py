"""Odometers: predict a step's egomotion ``(dx, dy, dz, dyaw)`` for the localization wrappers.

All odometers share :class:`BaseOdometer`'s wrapper-level call
``predict(src_obs, tgt_obs, action, info=...) -> np.ndarray (4,)`` (observations are the env's
observation dicts, ``info`` the step's info):

* :class:`Odometer` — a trained VO network loaded from a checkpoint. It also takes arrays:
  ``predict(depth_src, depth_tgt, action, rgb_src=None, rgb_tgt=None)`` and
  :meth:`Odometer.predict_batch`.
* :class:`OracleOdometer` — the true egomotion from ``info["egomotion"]`` (tests, upper bounds).
* :class:`DeadReckoningOdometer` — the nominal motion of each action.

Checkpoint format (one ``torch.save`` file)::

    {"format": "sb3_egonav.odometer", "format_version": 1,
     "model_config": {...build_model config...}, "state_dict": {...},
     "contract": {width, height, hfov, camera_height, camera_tilt, min_depth, max_depth,
                  channels, action_conditioning},
     "normalization": {"std": [4 floats]},
     "trained_on": {preset, actuation_noise, noise_multiplier, depth_noise},
     "motion": {forward_step, turn_angle}, "train_info": {...},
     "inference": {flip_average, refine_iterations}}

``inference`` holds the defaults :meth:`Odometer.load` uses unless told otherwise (absent in
older files: no flip averaging, the model's own refinement passes); ``sb3-egonav
export-odometer`` sets them.
"""

from __future__ import annotations

import io
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_egonav.actions import STOP
from sb3_egonav.fileio import atomic_write_bytes
from sb3_egonav.networks import freeze_trace, resolve_device
from sb3_egonav.odometry.base import BaseOdometer, DeadReckoningOdometer, OracleOdometer
from sb3_egonav.odometry.models import FLIP_SIGN, build_model, flip_actions

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "BaseOdometer",
    "Odometer",
    "OracleOdometer",
    "DeadReckoningOdometer",
    "check_contract",
    "read_checkpoint",
]

CHECKPOINT_FORMAT = "sb3_egonav.odometer"
CHECKPOINT_VERSION = 1
#: Contract fields compared with the env's sensor contract, with their absolute tolerance.
_FLOAT_FIELDS = {
    "hfov": ("hfov", "deg", 1e-3),
    "camera_height": ("camera height", "m", 1e-4),
    "camera_tilt": ("camera tilt", "deg", 1e-3),
    "min_depth": ("min depth", "m", 1e-6),
    "max_depth": ("max depth", "m", 1e-6),
}


#: Batch sizes whose traces an :class:`Odometer` keeps.
_BATCH_TRACES = 4


def check_contract(contract: Mapping[str, Any], sensor_contract: Mapping[str, Any]) -> list[str]:
    """Differences between a checkpoint's input contract and an env's sensor contract.

    Args:
        contract: The checkpoint's ``contract`` dict.
        sensor_contract: ``env.unwrapped.sensor_contract()``.

    Returns:
        One human-readable line per mismatching field (empty when compatible).
    """
    problems: list[str] = []
    ck_res = (int(contract["width"]), int(contract["height"]))
    env_res = (int(sensor_contract["width"]), int(sensor_contract["height"]))
    if ck_res != env_res:
        problems.append(
            f"checkpoint expects {ck_res[0]}x{ck_res[1]} depth, env gives {env_res[0]}x{env_res[1]} (an env "
            f"built with odometer_width={ck_res[0]}, odometer_height={ck_res[1]} gives the odometer a camera "
            "of its own at its size)"
        )
    for key, (label, unit, tol) in _FLOAT_FIELDS.items():
        if key not in contract or key not in sensor_contract:
            continue
        a, b = float(contract[key]), float(sensor_contract[key])
        if abs(a - b) > tol:
            problems.append(f"checkpoint expects {label} {a:g} {unit}, env gives {b:g} {unit}")
    if contract.get("channels") == "rgbd" and not sensor_contract.get("rgb", False):
        problems.append("checkpoint expects RGB-D input, env gives depth only (an env built with "
                        "odometer_rgb=True gives the odometer RGB while the policy reads depth)")
    elif contract.get("channels") == "rgbd" and bool(contract.get("textures")) != bool(sensor_contract.get("textures")):
        kind = {True: "textured", False: "flat-coloured"}
        problems.append(f"checkpoint was trained on {kind[bool(contract.get('textures'))]} RGB, env gives "
                        f"{kind[bool(sensor_contract.get('textures'))]} RGB (textures="
                        f"{bool(contract.get('textures'))} builds the env it expects)")
    return problems


def read_checkpoint(path: str | os.PathLike[str] | bytes) -> tuple[Any, str]:
    """The object saved in a checkpoint file (or bytes), and the name to use for it in errors.

    Raises:
        FileNotFoundError: No such file.
        ValueError: Not a readable torch file.
    """
    if isinstance(path, (bytes, bytearray)):
        source, fileobj = "<bytes>", io.BytesIO(path)
    else:
        source = str(path)
        if not Path(path).is_file():
            raise FileNotFoundError(f"odometer checkpoint {source} does not exist")
        fileobj = open(path, "rb")  # noqa: SIM115
    try:
        state = torch.load(fileobj, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types on garbage input
        raise ValueError(f"{source} is not a readable odometer checkpoint: {exc}") from exc
    finally:
        fileobj.close()
    return state, source


def _check_format(state: Any, source: str) -> None:
    """Raise ValueError unless ``state`` is an odometer checkpoint of a version this library reads."""
    if not isinstance(state, Mapping) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{source} is not an sb3_egonav odometer checkpoint")
    version = int(state.get("format_version", -1))
    if version > CHECKPOINT_VERSION or version < 1:
        raise ValueError(
            f"{source}: unsupported odometer checkpoint version {version} "
            f"(this library reads version {CHECKPOINT_VERSION})"
        )


class Odometer(BaseOdometer):
    """A trained visual odometer with its input contract.

    Use :meth:`load` to read a checkpoint. The network predicts egomotion normalized by the
    train split's per-component std; :meth:`predict` returns metres and radians.

    Args:
        model: The VO network.
        model_config: Its :func:`~sb3_egonav.odometry.models.build_model` configuration.
        contract: Input contract (width, height, hfov, camera_height, camera_tilt, min_depth,
            max_depth, channels, action_conditioning).
        std: Per-component normalization std (4,).
        trained_on: Preset / noise setting of the training data.
        motion: Nominal ``{"forward_step", "turn_angle"}`` of the training env.
        train_info: Free-form training record (epochs, losses, ...).
        device: ``"cpu"``, ``"cuda"``, ``"auto"`` or a torch device.
        flip_average: Average the prediction with that of the mirrored pair (test-time
            augmentation; doubles the work). It makes the odometer exactly mirror-equivariant,
            which cancels a network's small constant yaw bias — invisible per step, but it
            adds up along an episode.
        refine_iterations: Refinement passes of a geometric-input model
            (:class:`~sb3_egonav.odometry.models.GeometricInputVO`); ``None`` keeps the model's.
        trace: On the CPU, run single steps (:meth:`predict`) through a TorchScript trace of the
            network, frozen at the first call (faster at batch 1, where op dispatch dominates;
            ``benchmarks/vo_latency.py`` compares traced and eager). The trace is checked against the eager
            network on that first call and re-made when the weights or the pass count change; if
            tracing fails or disagrees, the odometer warns and stays eager.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        model_config: dict[str, Any],
        contract: dict[str, Any],
        std: np.ndarray | list[float],
        trained_on: dict[str, Any] | None = None,
        motion: dict[str, float] | None = None,
        train_info: dict[str, Any] | None = None,
        device: str | torch.device = "cpu",
        flip_average: bool = False,
        refine_iterations: int | None = None,
        trace: bool = True,
    ) -> None:
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        if refine_iterations is not None:
            if not hasattr(self.model, "iterations"):
                raise ValueError(
                    "refine_iterations applies to geometric-input odometers only "
                    f"(this one is {model_config.get('name')!r} on raw pairs)"
                )
            self.model.iterations = refine_iterations  # validated by the model
        self.model_config = dict(model_config)
        self.contract = dict(contract)
        self.std = np.asarray(std, dtype=np.float32).reshape(4)
        self.trained_on = dict(trained_on or {})
        self.motion = dict(motion or {})
        self.train_info = dict(train_info or {})
        self.flip_average = bool(flip_average)
        self.channels = self.contract.get("channels", "depth")
        self.action_conditioning = bool(self.contract.get("action_conditioning", False))
        self.height, self.width = int(self.contract["height"]), int(self.contract["width"])
        c = 2 if self.channels == "depth" else 8
        n = 2 if self.flip_average else 1
        self._x1 = torch.zeros((n, c, self.height, self.width), dtype=torch.float32)
        self._a1 = torch.zeros((n,), dtype=torch.int64)
        self._x1_dev = self._x1.to(self.device)
        self._a1_dev = self._a1.to(self.device)
        self._std_t = torch.as_tensor(self.std, device=self.device)
        self._sign_t = torch.tensor(FLIP_SIGN, dtype=torch.float32, device=self.device)
        self.trace = bool(trace) and self.device.type == "cpu"
        self._traced: Any = None
        self._traced_key: tuple[int, ...] | None = None
        self._traced_tensors: list[torch.Tensor] | None = None
        self._traced_from: Any = None  # the trace of predict_from's (x, actions, initial) call
        self._traced_from_key: tuple[int, ...] | None = None
        self._init1 = torch.zeros((n, 3), dtype=torch.float32)

    @property
    def model(self) -> torch.nn.Module:
        """The VO network (assigning another one drops the traced copy)."""
        return self._model

    @model.setter
    def model(self, value: torch.nn.Module) -> None:
        self._model = value
        self._traced, self._traced_key, self._traced_tensors = None, None, None
        self._traced_from, self._traced_from_key = None, None
        self._batch_traces: dict[tuple[int, ...], Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the traced copy (it is re-made on the first call after loading)."""
        state = self.__dict__.copy()
        state["_traced"], state["_traced_key"], state["_traced_tensors"] = None, None, None
        state["_traced_from"], state["_traced_from_key"] = None, None
        state["_batch_traces"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore a pickled odometer (older pickles lack the ``predict_from`` buffers).

        The per-call input buffers are made afresh: a multiprocessing pickler hands torch
        tensors over as shared memory, and two worker processes given the same odometer would
        otherwise write their inputs into one buffer.
        """
        self.__dict__.update(state)
        same = self._x1_dev is self._x1
        self._x1 = self._x1.detach().clone()
        self._x1_dev = self._x1 if same else self._x1_dev.detach().clone()
        same = self._a1_dev is self._a1
        self._a1 = self._a1.detach().clone()
        self._a1_dev = self._a1 if same else self._a1_dev.detach().clone()
        if "_init1" not in state:
            self._init1 = torch.zeros((self._x1.shape[0], 3), dtype=torch.float32)
            self._traced_from, self._traced_from_key = None, None
        else:
            self._init1 = self._init1.detach().clone()

    # ------------------------------------------------------------------ persistence
    def state(self) -> dict[str, Any]:
        """The checkpoint dict (weights on CPU)."""
        return {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "model_config": self.model_config,
            "state_dict": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "contract": self.contract,
            "normalization": {"std": [float(s) for s in self.std]},
            "trained_on": self.trained_on,
            "motion": self.motion,
            "train_info": self.train_info,
            "inference": {"flip_average": self.flip_average, "refine_iterations": self.refine_iterations},
        }

    @property
    def refine_iterations(self) -> int | None:
        """Refinement passes of a geometric-input model (``None`` for other models)."""
        it = getattr(self.model, "iterations", None)
        return None if it is None else int(it)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Save the checkpoint atomically to ``path`` and return the path."""
        path = Path(path)
        atomic_write_bytes(path, self.to_bytes())
        return path

    def to_bytes(self) -> bytes:
        """The checkpoint serialized to bytes (to ship to subprocess envs)."""
        buf = io.BytesIO()
        torch.save(self.state(), buf)
        return buf.getvalue()

    @classmethod
    def from_state(
        cls,
        state: Mapping[str, Any],
        device: str | torch.device = "cpu",
        flip_average: bool | None = None,
        source: str = "<state>",
        refine_iterations: int | None = None,
    ) -> Odometer:
        """Build an odometer from a checkpoint dict (see the module docstring).

        ``flip_average`` / ``refine_iterations`` left ``None`` take the checkpoint's
        ``inference`` defaults.
        """
        _check_format(state, source)
        inference = state.get("inference") or {}
        if not isinstance(inference, Mapping):
            raise ValueError(f"{source}: corrupted odometer checkpoint (inference is {inference!r})")
        if flip_average is None:
            flip_average = bool(inference.get("flip_average", False))
        if refine_iterations is None:
            refine_iterations = inference.get("refine_iterations")
        try:
            model = build_model(state["model_config"])
            model.load_state_dict(state["state_dict"])
            return cls(
                model,
                state["model_config"],
                state["contract"],
                state["normalization"]["std"],
                trained_on=state.get("trained_on"),
                motion=state.get("motion"),
                train_info=state.get("train_info"),
                device=device,
                flip_average=flip_average,
                refine_iterations=refine_iterations,
            )
        except (KeyError, RuntimeError, TypeError) as exc:
            raise ValueError(f"{source}: corrupted odometer checkpoint ({exc})") from exc

    @staticmethod
    def read_contract(path: str | os.PathLike[str] | bytes) -> Mapping[str, Any]:
        """The input contract of a checkpoint file (or bytes), read without building its network.

        Raises:
            FileNotFoundError: No such file.
            ValueError: Not an odometer checkpoint, or one without a contract.
        """
        state, source = read_checkpoint(path)
        _check_format(state, source)
        contract = state.get("contract")
        if not isinstance(contract, Mapping):
            raise ValueError(f"{source}: corrupted odometer checkpoint (contract is {contract!r})")
        return contract

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str] | bytes,
        device: str | torch.device = "cpu",
        flip_average: bool | None = None,
        refine_iterations: int | None = None,
    ) -> Odometer:
        """Load a checkpoint file (or the bytes of :meth:`to_bytes`).

        Args:
            path: Checkpoint file path, or serialized checkpoint bytes.
            device: ``"cpu"``, ``"cuda"``, ``"auto"`` or a torch device.
            flip_average: Test-time flip averaging (``None``: the checkpoint's default).
            refine_iterations: Refinement passes of a geometric-input model (``None``: the
                checkpoint's default).

        Raises:
            FileNotFoundError: No such file.
            ValueError: Not an odometer checkpoint, or corrupted (the message names the file).
        """
        state, source = read_checkpoint(path)
        return cls.from_state(
            state, device=device, flip_average=flip_average, source=source, refine_iterations=refine_iterations
        )

    # ------------------------------------------------------------------ compatibility
    def check_compatible(self, sensor_contract: Mapping[str, Any]) -> None:
        """Check the env's sensor contract against the checkpoint's input contract.

        Raises:
            ValueError: Naming every mismatching field.

        A different actuation-noise or preset setting only warns (hot-swapping odometers
        across dynamics is the point of the design, but it is worth knowing).
        """
        problems = check_contract(self.contract, sensor_contract)
        geometry = self.model_config.get("geometry")
        if geometry is not None:  # the network warps by the training env's nominal motion
            for key, unit in (("forward_step", "m"), ("turn_angle", "deg")):
                if key in sensor_contract and abs(float(sensor_contract[key]) - float(geometry[key])) > 1e-6:
                    problems.append(
                        f"{key.replace('_', ' ')}: checkpoint {float(geometry[key]):g} {unit} (its "
                        f"geometric inputs warp by it), env {float(sensor_contract[key]):g} {unit}"
                    )
        if problems:
            raise ValueError("odometer checkpoint does not match the env: " + "; ".join(problems))
        diffs = []
        for key in ("actuation_noise", "noise_multiplier", "depth_noise"):
            if key in self.trained_on and key in sensor_contract:
                if self.trained_on[key] != sensor_contract[key]:
                    diffs.append(f"{key}: trained {self.trained_on[key]!r}, env {sensor_contract[key]!r}")
        if diffs:
            warnings.warn(
                "odometer was trained with other noise settings than the env (" + "; ".join(diffs) + ")",
                UserWarning,
                stacklevel=2,
            )

    # ------------------------------------------------------------------ inference
    def _fill(
        self,
        x: torch.Tensor,
        row: int,
        depth_src: np.ndarray,
        depth_tgt: np.ndarray,
        rgb_src: np.ndarray | None,
        rgb_tgt: np.ndarray | None,
    ) -> None:
        ds = torch.from_numpy(np.asarray(depth_src, dtype=np.float32).reshape(self.height, self.width))
        dt = torch.from_numpy(np.asarray(depth_tgt, dtype=np.float32).reshape(self.height, self.width))
        if self.channels == "depth":
            x[row, 0].copy_(ds)
            x[row, 1].copy_(dt)
            return
        if rgb_src is None or rgb_tgt is None:
            raise ValueError("this odometer takes RGB-D pairs: pass rgb_src and rgb_tgt")
        x[row, 0:3].copy_(torch.from_numpy(np.asarray(rgb_src)).reshape(3, self.height, self.width))
        x[row, 0:3].mul_(1.0 / 255.0)
        x[row, 3].copy_(ds)
        x[row, 4:7].copy_(torch.from_numpy(np.asarray(rgb_tgt)).reshape(3, self.height, self.width))
        x[row, 4:7].mul_(1.0 / 255.0)
        x[row, 7].copy_(dt)

    def _weights_key(self) -> tuple[int, ...]:
        """Changes when the weights are modified in place (optimizer steps, ``load_state_dict``)
        or when the pass count changes: then a frozen trace is stale. Cheap (every step calls
        it): the tensors are listed once per trace; replacing the network (``odometer.model =
        ...``) drops the trace through :attr:`model`'s setter."""
        if self._traced_tensors is None:
            self._traced_tensors = list(self._model.state_dict(keep_vars=True).values())
        return (int(getattr(self._model, "iterations", 0)), *(t._version for t in self._traced_tensors))

    def _single_step_model(self, x: torch.Tensor, a: torch.Tensor | None) -> Any:
        """The network for :meth:`predict`'s fixed-shape input: a frozen trace when enabled."""
        if not self.trace:
            return self.model
        key = self._weights_key()
        if self._traced is not None and self._traced_key == key:
            return self._traced
        self._traced, self._traced_key, self._traced_tensors = None, None, None
        self._traced_from, self._traced_from_key = None, None
        key = self._weights_key()
        traced = self._make_trace(self.model, (x,) if a is None else (x, a))
        if traced is None:
            return self.model
        self._traced, self._traced_key = traced, key
        return traced

    def _from_model(self, x: torch.Tensor, a: torch.Tensor, initial: torch.Tensor) -> Any:
        """The network for :meth:`predict_from` (``(x, actions, initial)``): traced when enabled."""
        if not self.trace:
            return _FromInitial(self.model).eval()
        key = self._weights_key()
        if self._traced_from is not None and self._traced_from_key == key:
            return self._traced_from
        eager = _FromInitial(self.model).eval()
        traced = self._make_trace(eager, (x, a, initial))
        if traced is None:
            return eager
        self._traced_from, self._traced_from_key = traced, key
        return traced

    def _make_trace(self, module: torch.nn.Module, args: tuple[torch.Tensor, ...]) -> Any:
        """A frozen trace of ``module`` for ``args``, checked against it
        (:func:`~sb3_egonav.networks.freeze_trace`); ``None`` (and eager from now on, with a
        warning) if tracing fails or disagrees."""
        traced = freeze_trace(module, args, "odometer", "network", "running the network eagerly",
                              stacklevel=4)
        if traced is None:
            self.trace = False
        return traced

    def _batch_model(self, x: torch.Tensor, a: torch.Tensor | None) -> Any:
        """The network for a batch of ``x.shape[0]`` rows: a frozen trace per batch size when
        enabled (the vector-level localization calls it with one size every step); the last
        :data:`_BATCH_TRACES` sizes are kept."""
        if not self.trace:
            return self.model
        key = (int(x.shape[0]), *self._weights_key())
        traces: dict[tuple[int, ...], Any] = self.__dict__.setdefault("_batch_traces", {})
        if key in traces:
            return traces[key]
        while len(traces) >= _BATCH_TRACES:
            traces.pop(next(iter(traces)))
        traced = self._make_trace(self.model, (x,) if a is None else (x, a))
        if traced is None:
            return self.model
        traces[key] = traced
        return traced

    def _run(self, x: torch.Tensor, actions: torch.Tensor, flip: bool, single: bool = False) -> torch.Tensor:
        a = actions if self.action_conditioning else None
        model = self._single_step_model(x, a) if single else self._batch_model(x, a)
        return self._unflip((model(x) if a is None else model(x, a)) * self._std_t, flip)

    def _unflip(self, out: torch.Tensor, flip: bool) -> torch.Tensor:
        """Average each prediction with its mirrored pair's (the second half of ``out``)."""
        if not flip:
            return out
        b = out.shape[0] // 2
        return 0.5 * (out[:b] + out[b:] * self._sign_t)

    def _load_single(
        self,
        depth_src: np.ndarray,
        depth_tgt: np.ndarray,
        rgb_src: np.ndarray | None,
        rgb_tgt: np.ndarray | None,
        action: int,
    ) -> None:
        """Fill the single-step input buffers (and their mirrored row) on the device."""
        self._fill(self._x1, 0, depth_src, depth_tgt, rgb_src, rgb_tgt)
        self._a1[0] = int(action)
        if self.flip_average:
            self._x1[1].copy_(torch.flip(self._x1[0], dims=[-1]))
            self._a1[1] = int(flip_actions(self._a1[0:1])[0])
        if self._x1_dev is not self._x1:
            self._x1_dev.copy_(self._x1)
            self._a1_dev.copy_(self._a1)

    def predict(  # type: ignore[override]
        self,
        depth_src: np.ndarray | Mapping[str, Any],
        depth_tgt: np.ndarray | Mapping[str, Any],
        action: int,
        rgb_src: np.ndarray | Mapping[str, Any] | None = None,
        rgb_tgt: np.ndarray | None = None,
        *,
        info: Mapping[str, Any] | None = None,
    ) -> np.ndarray:
        """Egomotion ``(dx, dy, dz, dyaw)`` (float64, metres / radians) of one step.

        Args:
            depth_src: ``(1, H, W)`` normalized depth before the step, or the observation dict
                (then ``depth_tgt`` is the next observation dict and RGB is taken from them).
            depth_tgt: ``(1, H, W)`` normalized depth after the step (or observation dict).
            action: The action taken (STOP gives zero motion without running the network).
            rgb_src: ``(3, H, W)`` uint8 RGB before the step (RGB-D odometers only).
            rgb_tgt: ``(3, H, W)`` uint8 RGB after the step (RGB-D odometers only).
            info: Ignored (part of the :class:`BaseOdometer` call).
        """
        if isinstance(depth_src, Mapping):
            src, tgt = depth_src, depth_tgt
            if not isinstance(tgt, Mapping):
                raise TypeError("when src is an observation dict, tgt must be one too")
            depth_src, depth_tgt = src["depth"], tgt["depth"]
            rgb_src, rgb_tgt = src.get("rgb"), tgt.get("rgb")
        if int(action) == STOP:
            return np.zeros(4)
        with torch.inference_mode():
            self._load_single(depth_src, depth_tgt, rgb_src, rgb_tgt, action)  # type: ignore[arg-type]
            out = self._run(self._x1_dev, self._a1_dev, self.flip_average, single=True)
            return out[0].double().cpu().numpy()

    def predict_from(
        self,
        src: Mapping[str, Any],
        tgt: Mapping[str, Any],
        action: int,
        initial: np.ndarray | tuple[float, float, float],
    ) -> np.ndarray:
        """Egomotion ``(dx, dy, dz, dyaw)`` of the pair ``(src, tgt)``, refined from ``initial``.

        The geometric-input network's passes start from ``initial`` (``(dx, dy, dyaw)``, metres /
        radians) instead of the action's nominal motion: registering a frame against an older
        keyframe whose motion is known roughly (:class:`~sb3_egonav.odometry.keyframe.KeyframeOdometer`).

        Args:
            src: Observation dict of the source frame.
            tgt: Observation dict of the target frame.
            action: The action code given to the network (``NO_ACTION`` for several steps).
            initial: The first reference motion.

        Raises:
            ValueError: Not a geometric-input odometer.
        """
        if not hasattr(self.model, "nominal"):
            raise ValueError(
                "predict_from needs a geometric-input odometer (train-odometer --geometric-inputs)"
            )
        init = np.asarray(initial, dtype=np.float32).reshape(3)
        with torch.inference_mode():
            self._load_single(src["depth"], tgt["depth"], src.get("rgb"), tgt.get("rgb"), action)
            self._init1[0] = torch.from_numpy(init)
            if self.flip_average:
                self._init1[1] = self._init1[0] * self._sign_t[[0, 1, 3]].cpu()
            x, a, i0 = self._x1_dev, self._a1_dev, self._init1.to(self.device)
            out = self._from_model(x, a, i0)(x, a, i0) * self._std_t
            return self._unflip(out, self.flip_average)[0].double().cpu().numpy()

    def predict_batch(
        self,
        depth_src: np.ndarray,
        depth_tgt: np.ndarray,
        actions: np.ndarray,
        rgb_src: np.ndarray | None = None,
        rgb_tgt: np.ndarray | None = None,
    ) -> np.ndarray:
        """Egomotion of a batch of steps.

        Args:
            depth_src: ``(B, 1, H, W)`` normalized depth before the steps.
            depth_tgt: ``(B, 1, H, W)`` normalized depth after the steps.
            actions: ``(B,)`` actions (rows with STOP are zero).
            rgb_src: ``(B, 3, H, W)`` uint8 (RGB-D odometers only).
            rgb_tgt: ``(B, 3, H, W)`` uint8 (RGB-D odometers only).

        Returns:
            float64 array ``(B, 4)``.
        """
        ds = np.asarray(depth_src, dtype=np.float32)
        dt = np.asarray(depth_tgt, dtype=np.float32)
        b = ds.shape[0]
        ds = ds.reshape(b, 1, self.height, self.width)
        dt = dt.reshape(b, 1, self.height, self.width)
        if self.channels == "depth":
            x = np.concatenate([ds, dt], axis=1)
        else:
            if rgb_src is None or rgb_tgt is None:
                raise ValueError("this odometer takes RGB-D pairs: pass rgb_src and rgb_tgt")
            rs = np.asarray(rgb_src, dtype=np.float32).reshape(b, 3, self.height, self.width) / 255.0
            rt = np.asarray(rgb_tgt, dtype=np.float32).reshape(b, 3, self.height, self.width) / 255.0
            x = np.concatenate([rs, ds, rt, dt], axis=1)
        return self.predict_inputs(x, actions)

    def predict_inputs(self, x: np.ndarray | torch.Tensor, actions: np.ndarray) -> np.ndarray:
        """Egomotion ``(B, 4)`` of stacked model inputs ``(B, C, H, W)`` (as the dataset gives)."""
        acts = np.asarray(actions, dtype=np.int64).reshape(-1)
        with torch.inference_mode():
            xt = torch.as_tensor(x, dtype=torch.float32, device=self.device)
            at = torch.as_tensor(acts, device=self.device)
            if self.flip_average:
                xt = torch.cat([xt, torch.flip(xt, dims=[-1])])
                at = torch.cat([at, flip_actions(at)])
            out = self._run(xt, at, self.flip_average).double().cpu().numpy()
        out[acts == STOP] = 0.0
        return out

    def __repr__(self) -> str:
        """Short description."""
        extra = ""
        if self.refine_iterations is not None:
            extra += f", geometric inputs x{self.refine_iterations}"
        if self.flip_average:
            extra += ", flip-averaged"
        return (
            f"Odometer(model={self.model_config.get('name')!r}, {self.width}x{self.height} "
            f"{self.channels}{extra}, trained_on={self.trained_on.get('preset')!r}, device={self.device})"
        )


class _FromInitial(torch.nn.Module):
    """``(x, actions, initial) -> model(x, actions, initial=initial)``, a traceable call."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor, actions: torch.Tensor, initial: torch.Tensor) -> torch.Tensor:
        return self.model(x, actions, initial=initial)
