"""Network blocks shared by the policies' feature extractors and the visual odometers (pure torch).

* :func:`paper_cnn` — the paper's CNN: Conv 8x8 s4, Conv 4x4 s2, Conv 3x3 s1 (32, 64, 32
  channels), each followed by ReLU, then a fully connected layer with ReLU. The agent's depth
  encoder (:class:`~sb3_egonav.policies.extractors.SimpleCNN`) and the paper's odometer
  (:class:`~sb3_egonav.odometry.models.PaperVO`) are built from it.
* :func:`basic_block_layers` and :class:`BasicBlock` — the ResNet basic block with GroupNorm
  (batch statistics would depend on the padding of recurrent minibatches and on batch size).
* :func:`freeze_trace` — a module traced and frozen by TorchScript, checked against the eager
  module; ``None`` (with a warning) when tracing fails or disagrees.
* :func:`resolve_device` — a device name checked against the machine (``"cuda"`` without a GPU
  is an error naming it, raised before any worker starts).

The modules are built in a fixed order, so a seeded construction draws the same initial weights
whichever model builds them, and the submodule names are those of the models' checkpoints.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn

__all__ = [
    "PAPER_CNN_LAYERS",
    "conv_out_size",
    "paper_cnn",
    "group_count",
    "basic_block_layers",
    "BasicBlock",
    "freeze_trace",
    "resolve_device",
]

#: ``(out channels, kernel, stride)`` of the paper CNN's three convolutions.
PAPER_CNN_LAYERS: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (64, 4, 2), (32, 3, 1))


def conv_out_size(size: int, kernel: int, stride: int, padding: int) -> int:
    """Output size along one axis of a convolution (no dilation)."""
    return (size + 2 * padding - kernel) // stride + 1


def paper_cnn(
    in_channels: int,
    height: int,
    width: int,
    out_dim: int = 512,
    layers: Sequence[tuple[int, int, int]] = PAPER_CNN_LAYERS,
    inplace: bool = False,
) -> tuple[nn.Sequential, nn.Sequential]:
    """The paper CNN as ``(conv, fc)``: ``fc(conv(x))`` maps ``(B, C, H, W)`` to ``(B, out_dim)``.

    ``conv`` is ``Sequential(Conv, ReLU, ..., Conv, ReLU, Flatten)`` and ``fc`` is
    ``Sequential(Linear, ReLU)``. A convolution whose input is smaller than its kernel gets just
    enough zero padding to produce a 1-pixel output, so any input size (down to 1x1) works;
    with the paper's layers, inputs of at least 36x36 pixels get no padding.

    Args:
        in_channels: Number of input channels.
        height: Input height in pixels.
        width: Input width in pixels.
        out_dim: Size of the fully connected layer.
        layers: ``(out channels, kernel, stride)`` of each convolution (default: the paper's).
        inplace: Use in-place ReLUs.

    Returns:
        The convolution stack (flattened output) and the fully connected layer.
    """
    modules: list[nn.Module] = []
    h, w, c = int(height), int(width), int(in_channels)
    for out_c, k, s in layers:
        pad = max(0, math.ceil((k - min(h, w)) / 2))
        modules += [nn.Conv2d(c, out_c, kernel_size=k, stride=s, padding=pad), nn.ReLU(inplace=inplace)]
        h, w, c = conv_out_size(h, k, s, pad), conv_out_size(w, k, s, pad), out_c
    conv = nn.Sequential(*modules, nn.Flatten())
    fc = nn.Sequential(nn.Linear(c * h * w, out_dim), nn.ReLU(inplace=inplace))
    return conv, fc


def group_count(channels: int, groups: int) -> int:
    """The largest number of GroupNorm groups, at most ``groups``, that divides ``channels``."""
    g = min(groups, channels)
    while channels % g:
        g -= 1
    return g


def basic_block_layers(
    in_channels: int, out_channels: int, stride: int, groups: int
) -> tuple[nn.Conv2d, nn.GroupNorm, nn.Conv2d, nn.GroupNorm, nn.Module]:
    """The layers of a ResNet basic block with GroupNorm, built in this order.

    Returns:
        ``(conv1, gn1, conv2, gn2, down)``: two bias-free 3x3 convolutions (the first with
        ``stride``), their GroupNorms (:func:`group_count` groups), and the shortcut (identity,
        or a strided bias-free 1x1 convolution and GroupNorm when the shape changes). The block
        computes ``relu(gn2(conv2(relu(gn1(conv1(x))))) + down(x))``.
    """
    conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
    gn1 = nn.GroupNorm(group_count(out_channels, groups), out_channels)
    conv2 = nn.Conv2d(out_channels, out_channels, 3, stride=1, padding=1, bias=False)
    gn2 = nn.GroupNorm(group_count(out_channels, groups), out_channels)
    down: nn.Module = nn.Identity()
    if stride != 1 or in_channels != out_channels:
        down = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
            nn.GroupNorm(group_count(out_channels, groups), out_channels),
        )
    return conv1, gn1, conv2, gn2, down


class BasicBlock(nn.Module):
    """ResNet basic block with GroupNorm (see :func:`basic_block_layers`).

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        stride: Stride of the first convolution (and of the projected shortcut).
        groups: GroupNorm groups (reduced to a divisor of ``out_channels``).
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int, groups: int) -> None:
        super().__init__()
        conv1, gn1, conv2, gn2, down = basic_block_layers(in_channels, out_channels, stride, groups)
        self.conv1 = conv1
        self.gn1 = gn1
        self.conv2 = conv2
        self.gn2 = gn2
        self.relu = nn.ReLU(inplace=True)
        self.down = down

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Residual block forward pass."""
        out = self.relu(self.gn1(self.conv1(x)))
        out = self.gn2(self.conv2(out))
        return self.relu(out + self.down(x))


def _call(fn: Any, args: tuple[torch.Tensor, ...]) -> Any:
    return fn(*args)


def freeze_trace(
    module: nn.Module,
    args: tuple[torch.Tensor, ...],
    what: str,
    subject: str,
    fallback: str,
    agrees: Callable[[Any], bool] | None = None,
    call: Callable[[Any, tuple[torch.Tensor, ...]], Any] = _call,
    stacklevel: int = 1,
) -> Any | None:
    """A frozen TorchScript trace of ``module`` for ``args``, checked against the eager module.

    The trace is called twice through ``call`` (the first call of a frozen trace optimises it)
    and the second output is checked. Tracer warnings are silenced.

    Args:
        module: The module to trace (in eval mode).
        args: Example inputs.
        what: Names the traced object in the warnings (``"odometer"``, ``"policy"``).
        subject: Names the traced computation in the disagreement warning (``"network"``).
        fallback: What the caller does instead, ending the warnings (``"acting eagerly"``).
        agrees: Whether the trace's output is right; default: ``torch.allclose`` (rtol 1e-4,
            atol 1e-5) with ``module(*args)``.
        call: Runs a callable on ``args`` (e.g. with some backend setting switched).
        stacklevel: ``warnings.warn``'s stack level, counted from the caller of this function.

    Returns:
        The frozen trace, or ``None`` (after a ``UserWarning``) if tracing, running or checking
        it raised, or if it disagrees.
    """
    if agrees is None:

        def agrees(out: Any) -> bool:
            return torch.allclose(out, module(*args), rtol=1e-4, atol=1e-5)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traced = torch.jit.freeze(torch.jit.trace(module, args, check_trace=False))
            call(traced, args)
            ok = agrees(call(traced, args))
    except Exception as err:  # noqa: BLE001 - any tracing failure means: run eagerly
        warnings.warn(f"{what}: tracing failed ({err}); {fallback}", stacklevel=stacklevel + 1)
        return None
    if not ok:
        warnings.warn(f"{what}: the traced {subject} disagrees with the eager one; {fallback}",
                      stacklevel=stacklevel + 1)
        return None
    return traced


def resolve_device(device: str | torch.device) -> torch.device:
    """The torch device ``device`` names (``"auto"``: the GPU when there is one), checked.

    Raises:
        ValueError: An unknown device name, or a CUDA device on a machine without one (or with
            fewer GPUs than its index needs).
    """
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"unknown device {device!r}; use 'cpu', 'cuda', 'cuda:<index>' or 'auto'") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but this machine has no CUDA GPU "
                             "(torch.cuda.is_available() is False); use 'cpu' or 'auto'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r} requested but this machine has "
                             f"{torch.cuda.device_count()} CUDA GPU(s)")
    return dev
