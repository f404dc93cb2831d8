"""Train a visual odometer on an egomotion dataset (smooth-L1 regression, Adam, LR schedule).

Python API: :func:`train_odometer`. Command line::

    sb3-egonav train-odometer DATASET_DIR OUT.pt --model paper --epochs 20

Every epoch writes the odometer checkpoint (``OUT.pt``, usable at once) and a training state
(``OUT.pt.train_state``: optimizer, schedule, RNG, history) atomically; a later call with
``resume=True`` continues from the last finished epoch.
"""

from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from sb3_egonav.actions import NO_ACTION
from sb3_egonav.envs.config import SensorContract
from sb3_egonav.networks import resolve_device
from sb3_egonav.odometry.dataset import EgomotionDataset, atomic_write_bytes
from sb3_egonav.odometry.models import build_model, default_model_config, flip_batch
from sb3_egonav.odometry.odometer import Odometer, check_contract
from sb3_egonav.odometry.warp import GEOMETRY_KEYS
from sb3_egonav.pipelines.memory import keep_freed_memory
from sb3_egonav.pretrained import resolve_spec

__all__ = ["train_odometer", "TrainOdometerConfig", "network_config", "normalization_std", "dataset_geometry"]

_STD_FLOOR = 1e-4
_VAL_SPLITS = ("val-seen", "val-unseen")


def normalization_std(egomotion: np.ndarray, flip_augment: bool) -> np.ndarray:
    """Per-component std of the regression targets (of the mirrored set too when flipping).

    Components that never vary (``dz`` of a ground robot) get a small floor so that their
    normalized target is 0 and their prediction stays tiny.
    """
    y = np.asarray(egomotion, dtype=np.float64)
    if flip_augment:
        y = np.concatenate([y, y * np.array([1.0, -1.0, 1.0, -1.0])])
    return np.maximum(y.std(axis=0), _STD_FLOOR).astype(np.float32)


def dataset_geometry(dataset: EgomotionDataset) -> dict[str, float]:
    """The camera and nominal motion of a dataset, as a geometric-input model's ``geometry``."""

    sc = dict(dataset.manifest.get("sensor_contract", {}))
    forward_step, turn_angle = dataset.nominal_motion
    sc.update(forward_step=forward_step, turn_angle=turn_angle)
    missing = [k for k in GEOMETRY_KEYS if k not in sc]
    if missing:
        raise ValueError(f"dataset manifest lacks {missing} in its sensor contract (needed for geometric inputs)")
    return {k: float(sc[k]) for k in GEOMETRY_KEYS}


def _iterate(n: int, batch_size: int, rng: np.random.Generator | None) -> list[np.ndarray]:
    idx = rng.permutation(n) if rng is not None else np.arange(n)
    return [idx[i : i + batch_size] for i in range(0, n, batch_size)]


@torch.no_grad()
def _validate(
    model: torch.nn.Module,
    data: EgomotionDataset,
    std_t: torch.Tensor,
    device: torch.device,
    batch_size: int,
    action_conditioning: bool,
) -> dict[str, float]:
    model.eval()
    tot_norm, tot_raw, n = 0.0, 0.0, 0
    abs_err = torch.zeros(4, dtype=torch.float64)
    refines = hasattr(model, "sample_reference")
    for batch_no, idx in enumerate(_iterate(len(data), batch_size, None)):
        b = data.get_batch(idx)
        x = torch.from_numpy(b["x"]).to(device)
        a = torch.from_numpy(b["action"]).to(device)
        y = torch.from_numpy(b["egomotion"]).to(device)
        multi = a == NO_ACTION
        if refines and bool(multi.any()):
            # a multi-step pair has no nominal motion: refine from its true motion perturbed by
            # 1 cm / 1 deg (seeded), like a keyframe's chained estimate at inference
            gen = torch.Generator().manual_seed(10_007 + batch_no)
            noise = torch.randn(len(idx), 3, generator=gen) * torch.tensor([0.01, 0.01, math.radians(1.0)])
            init = torch.where(multi.view(-1, 1), y[:, [0, 1, 3]] + noise.to(device), model.nominal(a))
            pred = model(x, a, initial=init)
        else:
            pred = model(x, a if action_conditioning else None)
        tot_norm += float(F.smooth_l1_loss(pred, y / std_t, reduction="sum")) / 4.0
        raw = pred * std_t
        tot_raw += float(F.smooth_l1_loss(raw, y, reduction="sum")) / 4.0
        abs_err += (raw - y).abs().sum(0).double().cpu()
        n += len(idx)
    mae = (abs_err / max(n, 1)).tolist()
    return {
        "loss": tot_norm / max(n, 1),
        "smooth_l1": tot_raw / max(n, 1),
        "mae_x": mae[0],
        "mae_y": mae[1],
        "mae_z": mae[2],
        "mae_yaw": mae[3],
    }


def _mean_baseline_loss(train: EgomotionDataset, val: EgomotionDataset, std: np.ndarray) -> float:
    mean = train.egomotion.mean(0) / std
    y = val.egomotion / std
    d = np.abs(y - mean)
    return float(np.where(d < 1.0, 0.5 * d**2, d - 0.5).mean())


def _initial_odometer(
    init_from: str | Path,
    config: dict[str, Any],
    train: EgomotionDataset,
    model: str | dict[str, Any],
    model_kwargs: dict[str, Any] | None,
    geometric_inputs: bool,
) -> tuple[Odometer, dict[str, Any]]:
    """The odometer to fine-tune from and the network configuration to train (its own)."""

    spec = str(init_from)
    path = resolve_spec(spec, kind="odometer")
    init = Odometer.load(path)
    problems = check_contract(init.contract, train.manifest["sensor_contract"])
    if problems:
        raise ValueError(f"init_from {spec}: its camera does not match the dataset's: " + "; ".join(problems))
    own = dict(init.model_config)
    customised = isinstance(model, dict) or bool(model_kwargs) or geometric_inputs or model != "paper"
    if customised:
        skip = {"iterations"}
        diff = sorted(k for k in set(own) | set(config) if k not in skip and own.get(k) != config.get(k))
        if diff:
            raise ValueError(
                f"init_from {spec} holds another network than the one asked for (differs in "
                f"{', '.join(diff)}); leave model / model_kwargs / geometric_inputs at their "
                "defaults to fine-tune that network as it is"
            )
    if "iterations" in config and "iterations" in own:
        own["iterations"] = config["iterations"]
    return init, own


@dataclass
class TrainOdometerConfig:
    """What :func:`train_odometer` trains, on which data, and how.

    Attributes:
        dataset_dir: Egomotion dataset root with ``train`` (and optionally ``val-seen`` /
            ``val-unseen``) splits.
        out_path: Checkpoint file to write (an :class:`~sb3_egonav.odometry.odometer.Odometer`
            checkpoint, rewritten after every epoch).
        model: ``"paper"``, ``"resnet"`` or a full :func:`~sb3_egonav.odometry.build_model`
            configuration dict.
        epochs: Number of epochs.
        batch_size: Pairs per batch.
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        schedule: ``"cosine"`` (to 5% of ``lr``), ``"step"`` (x0.1 at 60% and 85%) or ``"none"``.
        device: ``"auto"``, ``"cpu"`` or ``"cuda"``.
        flip_augment: Mirror half of every batch left-right (negating dy and dyaw, swapping
            the turn actions).
        action_conditioning: Condition the network on the action.
        channels: ``"depth"`` or ``"rgbd"``.
        dropout: Dropout before the head.
        seed: Seed of weights, batch order and augmentation.
        resume: Continue from ``out_path``'s training state when it exists.
        log_dir: TensorBoard log directory (``None``: no logging).
        progress: Show a tqdm progress bar.
        model_kwargs: Extra model constructor arguments (e.g. ``{"base_width": 16}``).
        geometric_inputs: Feed the network the source depth warped by the action's nominal
            motion (:mod:`sb3_egonav.odometry.warp`; camera and motion taken from the dataset)
            and train it to refine a reference motion; needs action conditioning.
        refine_iterations: Refinement passes of a geometric-input model at inference.
        init_from: Start from this odometer checkpoint's weights (a path or
            ``"pretrained:<name>"``) instead of random ones: fine-tuning, e.g. re-calibrating an
            odometer to noisy actuation. Its network and output normalization are kept; its
            camera must match the dataset's, and ``model`` / ``model_kwargs`` /
            ``geometric_inputs`` must describe the same network (or be left at their defaults).
        keep_freed_memory: Keep freed memory in the process for reuse
            (:func:`~sb3_egonav.pipelines.memory.keep_freed_memory`: without it glibc faults
            every large batch's pages in again at every step).

    Raises:
        ValueError: Bad numbers, an unknown schedule, or geometric inputs without action
            conditioning.
    """

    dataset_dir: str | Path
    out_path: str | Path
    model: str | dict[str, Any] = "paper"
    epochs: int = 20
    batch_size: int = 128
    lr: float = 5e-4
    weight_decay: float = 0.0
    schedule: str = "cosine"
    device: str = "auto"
    flip_augment: bool = True
    action_conditioning: bool = True
    channels: str = "depth"
    dropout: float = 0.0
    seed: int = 0
    resume: bool = True
    log_dir: str | Path | None = None
    progress: bool = True
    model_kwargs: dict[str, Any] | None = None
    geometric_inputs: bool = False
    refine_iterations: int = 4
    init_from: str | Path | None = None
    keep_freed_memory: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError("epochs and batch_size must be >= 1 and lr > 0")
        if self.schedule not in ("cosine", "step", "none"):
            raise ValueError(f"unknown schedule {self.schedule!r}; choose 'cosine', 'step' or 'none'")
        if self.geometric_inputs:
            if not self.action_conditioning:
                raise ValueError("geometric_inputs needs action_conditioning=True (the warp uses the action)")
            if int(self.refine_iterations) < 1:
                raise ValueError(f"refine_iterations must be >= 1, got {self.refine_iterations}")
        self.dataset_dir, self.out_path = Path(self.dataset_dir), Path(self.out_path)

    @property
    def state_path(self) -> Path:
        """The training state beside the checkpoint (optimizer, schedule, RNG, history)."""
        return self.out_path.with_name(self.out_path.name + ".train_state")

    def hparams(self) -> dict[str, Any]:
        """The settings a resumed run must share with the run it continues."""
        out: dict[str, Any] = {k: getattr(self, k) for k in
                               ("epochs", "batch_size", "lr", "weight_decay", "schedule", "flip_augment", "seed")}
        if self.init_from is not None:
            out["init_from"] = str(self.init_from)
        return out


@dataclass
class _Run:
    """One training run's data, network and optimisation state."""

    cfg: TrainOdometerConfig
    train: EgomotionDataset
    vals: dict[str, EgomotionDataset]
    config: dict[str, Any]
    std: np.ndarray
    net: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: Any
    rng: np.random.Generator
    device: torch.device
    history: list[dict[str, Any]] = field(default_factory=list)
    start_epoch: int = 0

    @property
    def action_conditioning(self) -> bool:
        return bool(self.config.get("action_conditioning", False))


def train_odometer(*args: Any, **kwargs: Any) -> Path:
    """Train an odometer and write its checkpoint; returns ``out_path``.

    Takes the fields of :class:`TrainOdometerConfig`, or one :class:`TrainOdometerConfig`.
    Steps: load the datasets and choose the network (:func:`network_config`), build or resume
    the optimisation (:func:`_start`), then per epoch train, validate and save the checkpoint
    and training state (:func:`_epoch`, :func:`_save`).

    Raises:
        ValueError: Bad numbers, an unknown schedule, a model for another image size, or an
            ``init_from`` checkpoint for another camera or network.
        FileNotFoundError: A missing dataset split or ``init_from`` checkpoint.
    """
    cfg = args[0] if len(args) == 1 and not kwargs and isinstance(args[0], TrainOdometerConfig) else \
        TrainOdometerConfig(*args, **kwargs)
    if cfg.keep_freed_memory:
        keep_freed_memory()
    run = _start(cfg)
    writer = None
    if cfg.log_dir is not None:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(cfg.log_dir))
    from tqdm.auto import tqdm

    n_batches = math.ceil(len(run.train) / cfg.batch_size)
    bar = tqdm(total=(cfg.epochs - run.start_epoch) * n_batches, disable=not cfg.progress, desc="train VO",
               unit="batch")
    baseline = {s: _mean_baseline_loss(run.train, v, run.std) for s, v in run.vals.items()}
    for epoch in range(run.start_epoch, cfg.epochs):
        record = _epoch(run, epoch, bar, writer, baseline)
        run.history.append(record)
        _save(run, epoch)
        if cfg.progress:
            summary = ", ".join(
                f"{s} loss {record[s]['loss']:.4f} (mean-baseline {baseline[s]:.4f})" for s in run.vals
            )
            bar.write(f"epoch {epoch}: train loss {record['train_loss']:.4f}; {summary}")
    bar.close()
    if writer is not None:
        writer.close()
    if run.start_epoch >= cfg.epochs and not cfg.out_path.is_file():
        raise ValueError(f"training state {cfg.state_path} says training finished but {cfg.out_path} is missing")
    return cfg.out_path


def network_config(
    cfg: TrainOdometerConfig, train: EgomotionDataset
) -> tuple[dict[str, Any], Odometer | None]:
    """The network configuration to train, and the odometer to fine-tune from (``init_from``)."""
    extra = dict(cfg.model_kwargs or {})
    if cfg.geometric_inputs:
        extra.setdefault("geometry", dataset_geometry(train))
        extra.setdefault("iterations", int(cfg.refine_iterations))
        if cfg.channels == "rgbd":  # the grey levels warped too: slides along flat textured surfaces
            extra.setdefault("photometric", True)
    if isinstance(cfg.model, dict):
        config = dict(cfg.model)
    else:
        config = default_model_config(cfg.model, height=train.height, width=train.width, channels=cfg.channels,
                                      action_conditioning=cfg.action_conditioning, dropout=cfg.dropout, **extra)
    if (int(config["height"]), int(config["width"])) != (train.height, train.width):
        raise ValueError(
            f"model expects {config['width']}x{config['height']} input, dataset has "
            f"{train.width}x{train.height}"
        )
    if cfg.init_from is None:
        return config, None
    init, config = _initial_odometer(cfg.init_from, config, train, cfg.model, cfg.model_kwargs,
                                     cfg.geometric_inputs)
    return config, init


def _start(cfg: TrainOdometerConfig) -> _Run:
    """Datasets, network, optimiser, schedule and RNG, resumed from the training state if any."""
    dev = resolve_device(cfg.device)
    train = EgomotionDataset(cfg.dataset_dir, "train", channels=cfg.channels)
    vals = {s: EgomotionDataset(cfg.dataset_dir, s, channels=cfg.channels)
            for s in _VAL_SPLITS if (cfg.dataset_dir / s / "manifest.json").is_file()}
    config, init = network_config(cfg, train)
    std = init.std if init is not None else normalization_std(train.egomotion, cfg.flip_augment)
    torch.manual_seed(cfg.seed)
    net = build_model(config).to(dev)
    if init is not None:
        net.load_state_dict(init.model.state_dict())
    if hasattr(net, "set_output_scale"):
        net.set_output_scale(std)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    run = _Run(cfg, train, vals, config, std, net, opt, _make_schedule(opt, cfg.schedule, cfg.epochs),
               np.random.default_rng(cfg.seed), dev)
    if cfg.resume and cfg.state_path.is_file():
        st = torch.load(cfg.state_path, map_location="cpu", weights_only=False)
        if st["model_config"] != config or st["hparams"] != cfg.hparams():
            raise ValueError(
                f"training state {cfg.state_path} was made with another configuration; "
                "pass resume=False or delete it"
            )
        net.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        run.sched.load_state_dict(st["scheduler"])
        run.rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        run.history = list(st["history"])
        run.start_epoch = int(st["epoch"]) + 1
    return run


def _epoch(run: _Run, epoch: int, bar: Any, writer: Any, baseline: dict[str, float]) -> dict[str, Any]:
    """One pass over the train split, then the validation of every val split."""
    cfg, net, dev = run.cfg, run.net, run.device
    std_t = torch.as_tensor(run.std, device=dev)
    refines = hasattr(net, "sample_reference")
    net.train()
    t0 = time.perf_counter()
    run_loss, seen = 0.0, 0
    global_step = epoch * math.ceil(len(run.train) / cfg.batch_size)
    for idx in _iterate(len(run.train), cfg.batch_size, run.rng):
        b = run.train.get_batch(idx)
        x, a, y = (torch.from_numpy(b[k]).to(dev) for k in ("x", "action", "egomotion"))
        if cfg.flip_augment:
            mask = torch.from_numpy(run.rng.random(len(idx)) < 0.5).to(dev)
            x, a, y = flip_batch(x, a, y, mask)
        if refines:
            pred = net(x, a, reference=net.sample_reference(y, a))
        else:
            pred = net(x, a if run.action_conditioning else None)
        loss = F.smooth_l1_loss(pred, y / std_t)
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        run.opt.step()
        loss_value = float(loss.detach())
        run_loss += loss_value * len(idx)
        seen += len(idx)
        global_step += 1
        bar.update(1)
        bar.set_postfix(epoch=epoch, loss=f"{run_loss / seen:.4f}")
        if writer is not None:
            writer.add_scalar("train/loss", loss_value, global_step)
    run.sched.step()
    record: dict[str, Any] = {"epoch": epoch, "train_loss": run_loss / max(seen, 1),
                              "lr": run.opt.param_groups[0]["lr"], "seconds": time.perf_counter() - t0}
    for split, data in run.vals.items():
        metrics = _validate(net, data, std_t, dev, max(cfg.batch_size, 256), run.action_conditioning)
        metrics["mean_baseline_loss"] = baseline[split]
        record[split] = metrics
        if writer is not None:
            for k, v in metrics.items():
                writer.add_scalar(f"{split}/{k}", v, epoch)
    if writer is not None:
        writer.add_scalar("train/epoch_loss", record["train_loss"], epoch)
        writer.add_scalar("train/lr", record["lr"], epoch)
        writer.flush()
    return record


def _save(run: _Run, epoch: int) -> None:
    """Write the odometer checkpoint, then the training state (both atomically)."""
    cfg, train = run.cfg, run.train
    sc = train.manifest["sensor_contract"]
    contract = SensorContract.camera_of(sc, f"dataset {cfg.dataset_dir}")
    contract.update(channels=cfg.channels, action_conditioning=run.action_conditioning)
    if cfg.channels == "rgbd":  # what the RGB looked like (flat colours before textures existed)
        contract["textures"] = bool(sc.get("textures", False))
    trained_on = {
        "preset": train.manifest.get("preset"),
        "actuation_noise": sc.get("actuation_noise"),
        "noise_multiplier": sc.get("noise_multiplier"),
        "depth_noise": sc.get("depth_noise"),
        "dataset": str(cfg.dataset_dir),
        "n_train_pairs": len(train),
        "gaps": list(train.manifest.get("collection", {}).get("gaps", [1])),
    }
    hparams = cfg.hparams()
    Odometer(run.net, run.config, contract, run.std, trained_on=trained_on, motion=train.manifest.get("motion"),
             train_info={"hparams": hparams, "history": run.history, "epochs_done": epoch + 1},
             device=run.device).save(cfg.out_path)
    run.net.train()
    buf = io.BytesIO()
    torch.save({"model_config": run.config, "hparams": hparams, "model": run.net.state_dict(),
                "optimizer": run.opt.state_dict(), "scheduler": run.sched.state_dict(),
                "rng": run.rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "history": run.history,
                "epoch": epoch}, buf)
    atomic_write_bytes(cfg.state_path, buf.getvalue())


def _make_schedule(opt: torch.optim.Optimizer, schedule: str, epochs: int) -> Any:
    if schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=epochs, eta_min=opt.param_groups[0]["lr"] * 0.05
        )
    if schedule == "step":
        milestones = sorted({max(1, int(epochs * 0.6)), max(1, int(epochs * 0.85))})
        return torch.optim.lr_scheduler.MultiStepLR(opt, milestones=milestones, gamma=0.1)
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda _e: 1.0)
