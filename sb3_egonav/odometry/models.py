"""Visual-odometry networks (pure torch): observation pair -> egomotion ``(dx, dy, dz, dyaw)``.

Two encoders:

* :class:`PaperVO` — the paper's odometer: the two depth frames stacked as channels, three
  convolutions (8x8 stride 4, 4x4 stride 2, 3x3 stride 1, each followed by ReLU), a fully
  connected layer to a 512-d embedding and a linear head with 4 outputs.
* :class:`ResNetVO` — a ResNet-18-style encoder (BasicBlocks, GroupNorm), the paper's
  challenge variant that copes with depth noise; ``base_width`` makes it small enough for a CPU.

:class:`GeometricInputVO` wraps either with geometric input channels (the source depth warped by a
reference motion, :mod:`sb3_egonav.odometry.warp`) and iterative refinement from the action's
nominal motion: the configuration key ``geometry`` (camera and nominal motion) turns it on.
:class:`EnsembleVO` averages the predictions of several trained networks with one input
(configuration name ``"ensemble"``, made by ``sb3-egonav export-odometer A.pt B.pt DST.pt``).

Both optionally condition on the action (a learned embedding concatenated to the 512-d
embedding before the head, as in PointNav-VO) and use dropout before the head. Inputs are
``(B, C, H, W)`` float tensors: ``C = 2`` for a depth pair ``[depth_src, depth_tgt]`` (values in
``[0, 1]``), ``C = 8`` for an RGB-D pair ``[rgb_src/255, depth_src, rgb_tgt/255, depth_tgt]``.

The flip helpers implement left-right mirror augmentation: mirroring both frames maps an
egomotion ``(dx, dy, dz, dyaw)`` to ``(dx, -dy, dz, -dyaw)`` (:data:`FLIP_SIGN`) and swaps
TURN_LEFT / TURN_RIGHT.

The convolution stack and the residual block come from :mod:`sb3_egonav.networks`.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from sb3_egonav.actions import NO_ACTION, TURN_LEFT, TURN_RIGHT
from sb3_egonav.networks import PAPER_CNN_LAYERS, BasicBlock, group_count, paper_cnn
from sb3_egonav.odometry.warp import N_PHOTOMETRIC_CHANNELS, N_WARP_CHANNELS, NominalWarp

__all__ = [
    "CHANNELS",
    "FLIP_SIGN",
    "PaperVO",
    "ResNetVO",
    "GeometricInputVO",
    "EnsembleVO",
    "ENSEMBLE",
    "build_model",
    "ensemble_config",
    "default_model_config",
    "flip_images",
    "flip_actions",
    "flip_egomotion",
    "flip_batch",
]

#: Input channels of an observation pair per input kind.
CHANNELS = {"depth": 2, "rgbd": 8}
#: Number of action codes the embedding accepts (STOP, FORWARD, LEFT, RIGHT, NO_ACTION).
N_ACTION_CODES = 5
#: Sign applied to each egomotion component ``(dx, dy, dz, dyaw)`` by a left-right mirror.
FLIP_SIGN = (1.0, -1.0, 1.0, -1.0)


class _Head(nn.Module):
    """512-d embedding (+ optional action embedding) -> dropout -> 4 outputs."""

    def __init__(
        self, embed_dim: int, action_conditioning: bool, action_embed_dim: int, dropout: float
    ) -> None:
        super().__init__()
        self.action_conditioning = action_conditioning
        self.action_embedding = (
            nn.Embedding(N_ACTION_CODES, action_embed_dim) if action_conditioning else None
        )
        extra = action_embed_dim if action_conditioning else 0
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.out = nn.Linear(embed_dim + extra, 4)

    def forward(self, embedding: torch.Tensor, actions: torch.Tensor | None) -> torch.Tensor:
        """Map an embedding (and actions when conditioned) to the 4 egomotion outputs."""
        if self.action_embedding is not None:
            if actions is None:
                raise ValueError("this model is action-conditioned: pass the actions tensor")
            embedding = torch.cat([embedding, self.action_embedding(actions.long())], dim=1)
        return self.out(self.dropout(embedding))


def _check_input(x: torch.Tensor, in_channels: int, height: int, width: int) -> None:
    if x.dim() != 4 or x.shape[1] != in_channels or x.shape[2] != height or x.shape[3] != width:
        raise ValueError(
            f"expected input of shape (B, {in_channels}, {height}, {width}), got {tuple(x.shape)}"
        )


class PaperVO(nn.Module):
    """The paper's 3-layer CNN odometer.

    Args:
        height: Input image height in pixels (at least 36).
        width: Input image width in pixels (at least 36).
        in_channels: 2 for a depth pair, 8 for an RGB-D pair.
        embed_dim: Size of the fully connected embedding (512 in the paper).
        action_conditioning: Concatenate a learned action embedding before the head.
        action_embed_dim: Size of that action embedding.
        dropout: Dropout probability before the head (0 disables it).
        conv_channels: Widths of the three convolutions (the paper's agent CNN: 32, 64, 32).
    """

    def __init__(
        self,
        height: int = 64,
        width: int = 64,
        in_channels: int = 2,
        embed_dim: int = 512,
        action_conditioning: bool = False,
        action_embed_dim: int = 16,
        dropout: float = 0.0,
        conv_channels: tuple[int, int, int] = (32, 64, 32),
    ) -> None:
        super().__init__()
        if min(height, width) < 36:
            raise ValueError(
                f"PaperVO needs images of at least 36x36 pixels (8x8/4, 4x4/2, 3x3/1 convolutions), "
                f"got {height}x{width}; use ResNetVO for smaller images"
            )
        self.height, self.width, self.in_channels = int(height), int(width), int(in_channels)
        if len(conv_channels) != len(PAPER_CNN_LAYERS):
            raise ValueError(f"conv_channels must give {len(PAPER_CNN_LAYERS)} widths, got {conv_channels}")
        layers = [(int(c), k, s) for c, (_, k, s) in zip(conv_channels, PAPER_CNN_LAYERS)]
        # at least 36x36 pixels: no convolution is padded
        self.cnn, self.fc = paper_cnn(in_channels, height, width, embed_dim, layers=layers, inplace=True)
        self.head = _Head(embed_dim, action_conditioning, action_embed_dim, dropout)
        self.action_conditioning = action_conditioning

    def forward(self, x: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """Predict ``(B, 4)`` (normalized) egomotion from ``(B, C, H, W)`` pairs."""
        _check_input(x, self.in_channels, self.height, self.width)
        return self.head(self.fc(self.cnn(x)), actions)


class ResNetVO(nn.Module):
    """ResNet-18-style odometer: 4 stages of 2 BasicBlocks with GroupNorm.

    Args:
        height: Input image height in pixels (at least 16).
        width: Input image width in pixels (at least 16).
        in_channels: 2 for a depth pair, 8 for an RGB-D pair.
        base_width: Channels of the first stage (64 is ResNet-18; 16 is a CPU-sized variant).
        blocks: BasicBlocks per stage (``(2, 2, 2, 2)`` is ResNet-18).
        groups: GroupNorm groups.
        compression_channels: Channels of the 1x1 compression before flattening (keeps the
            spatial layout, which odometry needs, instead of global pooling).
        embed_dim: Size of the fully connected embedding.
        action_conditioning: Concatenate a learned action embedding before the head.
        action_embed_dim: Size of that action embedding.
        dropout: Dropout probability before the head.
    """

    def __init__(
        self,
        height: int = 64,
        width: int = 64,
        in_channels: int = 2,
        base_width: int = 32,
        blocks: tuple[int, ...] = (2, 2, 2, 2),
        groups: int = 16,
        compression_channels: int = 32,
        embed_dim: int = 512,
        action_conditioning: bool = False,
        action_embed_dim: int = 16,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if min(height, width) < 16:
            raise ValueError(f"ResNetVO needs images of at least 16x16 pixels, got {height}x{width}")
        if not blocks:
            raise ValueError("blocks must list at least one stage")
        self.height, self.width, self.in_channels = int(height), int(width), int(in_channels)
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, base_width, 5, stride=2, padding=2, bias=False),
            nn.GroupNorm(group_count(base_width, groups), base_width),
            nn.ReLU(inplace=True),
        ]
        cin = base_width
        for stage, n in enumerate(blocks):
            cout = base_width * (2**stage)
            for b in range(n):
                stride = 2 if (b == 0 and stage > 0) else 1
                layers.append(BasicBlock(cin, cout, stride, groups))
                cin = cout
        layers += [
            nn.Conv2d(cin, compression_channels, 1, bias=False),
            nn.GroupNorm(group_count(compression_channels, groups), compression_channels),
            nn.ReLU(inplace=True),
            nn.Flatten(),
        ]
        self.encoder = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.encoder(torch.zeros(1, in_channels, height, width)).shape[1]
        self.fc = nn.Sequential(nn.Linear(flat, embed_dim), nn.ReLU(inplace=True))
        self.head = _Head(embed_dim, action_conditioning, action_embed_dim, dropout)
        self.action_conditioning = action_conditioning

    def forward(self, x: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """Predict ``(B, 4)`` (normalized) egomotion from ``(B, C, H, W)`` pairs."""
        _check_input(x, self.in_channels, self.height, self.width)
        return self.head(self.fc(self.encoder(x)), actions)


_MODELS: dict[str, type[nn.Module]] = {"paper": PaperVO, "resnet": ResNetVO}
#: Index of the source and target depth channels per input kind.
_DEPTH_CHANNELS = {"depth": (0, 1), "rgbd": (3, 7)}
#: Configuration keys passed to :class:`~sb3_egonav.odometry.warp.NominalWarp`.
#: The configuration name of :class:`EnsembleVO`.
ENSEMBLE = "ensemble"
_WARP_KEYS = ("residual_scale", "gradient_scale", "max_residual", "max_gradient")


class GeometricInputVO(nn.Module):
    """An encoder fed the observation pair plus :class:`~sb3_egonav.odometry.warp.NominalWarp`
    channels: the source depth warped by a reference motion, the residual, and so on.

    The network predicts a correction to its reference motion. At inference the first reference
    is the action's nominal motion and each of ``iterations`` passes re-warps by the current
    estimate and adds the next correction, a learned Gauss-Newton refinement. Training feeds
    references near the truth (see :meth:`sample_reference`) as well as the nominal ones, so every
    pass sees inputs like those it was trained on.

    Outputs are egomotion normalized by ``output_scale`` (the training std, a buffer saved with the
    weights and set by :meth:`set_output_scale`), like the other models.

    Args:
        encoder: A :class:`PaperVO` or :class:`ResNetVO` built for
            ``in_channels + N_WARP_CHANNELS`` input channels.
        warp: The warp module (camera and nominal motion of the training env).
        channels: ``"depth"`` or ``"rgbd"`` (where the depth frames sit in the input).
        iterations: Refinement passes at inference (1: one correction of the nominal motion).
        photometric: with ``"rgbd"``, also warp the pair's grey levels (the encoder then takes
            ``N_PHOTOMETRIC_CHANNELS`` more channels): what shows a slide along a flat textured
            surface, which leaves depth unchanged.
    """

    def __init__(
        self, encoder: nn.Module, warp: nn.Module, channels: str = "depth", iterations: int = 1,
        photometric: bool = False,
    ) -> None:
        super().__init__()
        if photometric and channels != "rgbd":
            raise ValueError("photometric geometric inputs need RGB-D input (channels='rgbd')")
        self.photometric = bool(photometric)
        self.encoder = encoder
        self.warp = warp
        self.iterations = iterations
        self.src_index, self.tgt_index = _DEPTH_CHANNELS[channels]
        self.in_channels = CHANNELS[channels]
        self.height, self.width = encoder.height, encoder.width
        self.action_conditioning = True
        self.register_buffer("output_scale", torch.ones(4))

    @property
    def iterations(self) -> int:
        """Refinement passes at inference (at least 1)."""
        return self._iterations

    @iterations.setter
    def iterations(self, value: int) -> None:
        if isinstance(value, bool) or int(value) != value or int(value) < 1:
            raise ValueError(f"refine iterations must be an integer >= 1, got {value!r}")
        self._iterations = int(value)

    def set_output_scale(self, std: Any) -> None:
        """Set the per-component normalization std of the outputs (4 floats, positive)."""
        t = torch.as_tensor(std, dtype=torch.float32).reshape(4)
        if not bool((t > 0).all()):
            raise ValueError(f"output scale must be positive, got {t.tolist()}")
        self.output_scale.copy_(t.to(self.output_scale.device))

    def nominal(self, actions: torch.Tensor) -> torch.Tensor:
        """The ``(B, 3)`` nominal ``(dx, dy, dyaw)`` of each action."""
        return self.warp.motion[actions.long().clamp(0, self.warp.motion.shape[0] - 1)]

    def _step(
        self,
        x: torch.Tensor,
        actions: torch.Tensor,
        reference: torch.Tensor,
        points: tuple[torch.Tensor, ...] | None = None,
    ) -> torch.Tensor:
        i, j = self.src_index, self.tgt_index
        intensity = (x[:, 0:3].mean(1, keepdim=True), x[:, 4:7].mean(1, keepdim=True)) if self.photometric else None
        inputs = self.warp(
            x[:, i : i + 1], x[:, j : j + 1], actions, motion=reference, prefix=x, points=points,
            intensity=intensity,
        )
        out = self.encoder(inputs, actions)
        ref4 = torch.stack(
            [reference[:, 0], reference[:, 1], torch.zeros_like(reference[:, 0]), reference[:, 2]], dim=1
        )
        return ref4 / self.output_scale + out

    def forward(
        self,
        x: torch.Tensor,
        actions: torch.Tensor | None = None,
        reference: torch.Tensor | None = None,
        initial: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predict ``(B, 4)`` normalized egomotion from ``(B, C, H, W)`` pairs and actions.

        Args:
            x: Observation pairs.
            actions: ``(B,)`` action codes (required; ``NO_ACTION`` for a pair spanning several
                steps, whose motion then comes from ``initial``).
            reference: Optional ``(B, 3)`` reference ``(dx, dy, dyaw)``: one corrective pass
                from it (training) instead of the iterated refinement from the nominal motion.
            initial: Optional ``(B, 3)`` first reference of the iterated refinement (default:
                the actions' nominal motion), e.g. a keyframe's chained estimate.
        """
        _check_input(x, self.in_channels, self.height, self.width)
        if actions is None:
            raise ValueError("a geometric-input odometer needs the actions (their nominal motion)")
        if reference is not None:
            return self._step(x, actions, reference)
        ref = self.nominal(actions).to(x.dtype) if initial is None else initial.to(x.dtype)
        scale3 = self.output_scale[[0, 1, 3]]
        points = self.warp.target_points(x[:, self.tgt_index : self.tgt_index + 1])
        for _ in range(self.iterations):
            out = self._step(x, actions, ref, points)
            ref = out[:, [0, 1, 3]] * scale3
        return out

    def sample_reference(
        self, egomotion: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Training references: the nominal motion for a third of the batch, the true motion
        plus Gaussian noise (std log-uniform in 2 mm / 0.1 deg .. 8 cm / 5 deg) for the rest;
        multi-step pairs (``NO_ACTION``, no nominal motion) always get the noisy true motion."""
        b = egomotion.shape[0]
        dev, dt = egomotion.device, egomotion.dtype
        true3 = egomotion[:, [0, 1, 3]]
        u = torch.rand(b, 1, generator=generator, device=dev, dtype=dt)
        sigma = torch.exp(math.log(0.002) + u * (math.log(0.08) - math.log(0.002)))
        noise = torch.randn(b, 3, generator=generator, device=dev, dtype=dt) * sigma
        near = true3 + noise
        use_nominal = torch.rand(b, 1, generator=generator, device=dev, dtype=dt) < (1.0 / 3.0)
        use_nominal = use_nominal & (actions != NO_ACTION).view(-1, 1)
        return torch.where(use_nominal, self.nominal(actions).to(dt), near)


class EnsembleVO(nn.Module):
    """The mean prediction of several trained networks that read the same input.

    Independently trained odometers err partly independently, so their mean errs less than
    each (a deep ensemble). Each member keeps its own normalization: its output is rescaled by
    ``scales[m] = std_m / std`` to the ensemble's (the first member's) before averaging. A
    geometric-input ensemble refines each member from the same reference (``iterations`` sets
    every member's passes) and averages the results.

    Args:
        members: The networks (all :class:`GeometricInputVO`, or all plain encoders), one input
            shape and action conditioning.
        scales: ``(M, 4)`` per-member output rescaling (default: ones).

    Raises:
        ValueError: Fewer than two members, or members that differ in kind or input.
    """

    def __init__(self, members: list[nn.Module], scales: Any = None) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least two networks, got {len(members)}")
        first = members[0]
        for m in members[1:]:
            if isinstance(m, GeometricInputVO) != isinstance(first, GeometricInputVO):
                raise ValueError("ensemble members must all have geometric inputs, or none")
            if (m.height, m.width, m.in_channels) != (first.height, first.width, first.in_channels):
                raise ValueError(
                    f"ensemble members read different inputs: {first.in_channels}x{first.height}x"
                    f"{first.width} and {m.in_channels}x{m.height}x{m.width}"
                )
            if bool(m.action_conditioning) != bool(first.action_conditioning):
                raise ValueError("ensemble members must all be action-conditioned, or none")
        self.members = nn.ModuleList(members)
        self.height, self.width, self.in_channels = first.height, first.width, first.in_channels
        self.action_conditioning = bool(first.action_conditioning)
        t = torch.ones(len(members), 4) if scales is None else torch.as_tensor(scales, dtype=torch.float32)
        if tuple(t.shape) != (len(members), 4) or not bool((t > 0).all()):
            raise ValueError(f"scales must be {len(members)}x4 positive numbers, got {t.tolist()}")
        self.register_buffer("scales", t.clone())

    @property
    def geometric(self) -> bool:
        """Whether the members have geometric inputs (and refine iteratively)."""
        return isinstance(self.members[0], GeometricInputVO)

    @property
    def iterations(self) -> int:
        """Refinement passes of every member (geometric-input ensembles only)."""
        if not self.geometric:
            raise AttributeError("an ensemble of plain networks has no refinement passes")
        return self.members[0].iterations

    @iterations.setter
    def iterations(self, value: int) -> None:
        if not self.geometric:
            raise AttributeError("an ensemble of plain networks has no refinement passes")
        for m in self.members:
            m.iterations = value

    @property
    def nominal(self) -> Any:
        """The first member's nominal motion per action (geometric-input ensembles only)."""
        if not self.geometric:
            raise AttributeError("an ensemble of plain networks has no nominal motion")
        return self.members[0].nominal

    def forward(
        self,
        x: torch.Tensor,
        actions: torch.Tensor | None = None,
        reference: torch.Tensor | None = None,
        initial: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The members' mean ``(B, 4)`` normalized egomotion (arguments as the members')."""
        outs = []
        for m, scale in zip(self.members, self.scales):
            if self.geometric:
                out = m(x, actions, reference=reference, initial=initial)
            else:
                out = m(x, actions)
            outs.append(out * scale)
        return torch.stack(outs).mean(dim=0)


def default_model_config(
    name: str = "paper",
    height: int = 64,
    width: int = 64,
    channels: str = "depth",
    action_conditioning: bool = True,
    dropout: float = 0.0,
    **kwargs: Any,
) -> dict[str, Any]:
    """A complete model configuration dict for :func:`build_model`.

    Args:
        name: ``"paper"`` (:class:`PaperVO`) or ``"resnet"`` (:class:`ResNetVO`).
        height: Input height in pixels.
        width: Input width in pixels.
        channels: ``"depth"`` (a depth pair) or ``"rgbd"`` (an RGB-D pair).
        action_conditioning: Condition the head on the action.
        dropout: Dropout before the head.
        **kwargs: Further constructor arguments of the model class.

    Returns:
        The configuration, a JSON-serialisable dict.
    """
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of {sorted(_MODELS)}")
    if channels not in CHANNELS:
        raise ValueError(f"unknown channels {channels!r}; choose one of {sorted(CHANNELS)}")
    return {
        "name": name,
        "height": int(height),
        "width": int(width),
        "channels": channels,
        "action_conditioning": bool(action_conditioning),
        "dropout": float(dropout),
        **kwargs,
    }


def build_model(config: dict[str, Any]) -> nn.Module:
    """Build a VO network from a configuration dict (see :func:`default_model_config`).

    Args:
        config: ``{"name": "paper"|"resnet", "height", "width", "channels": "depth"|"rgbd",
            "action_conditioning", "dropout", ...}``; extra keys go to the model constructor.

    Returns:
        The (untrained) model.
    """
    cfg = dict(config)
    name = cfg.pop("name", "paper")
    if name == ENSEMBLE:
        return _build_ensemble(cfg)
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of {sorted(_MODELS)}")
    channels = cfg.pop("channels", "depth")
    if channels not in CHANNELS:
        raise ValueError(f"unknown channels {channels!r}; choose one of {sorted(CHANNELS)}")
    for key in ("blocks", "conv_channels"):
        if key in cfg and isinstance(cfg[key], list):
            cfg[key] = tuple(cfg[key])
    geometry = cfg.pop("geometry", None)
    warp_kwargs = {k: float(cfg.pop(k)) for k in _WARP_KEYS if k in cfg}
    iterations = cfg.pop("iterations", 1)
    photometric = bool(cfg.pop("photometric", False))
    in_channels = CHANNELS[channels]
    if photometric and (geometry is None or channels != "rgbd"):
        raise ValueError("photometric=True needs geometric inputs (geometry) and channels='rgbd'")
    if geometry is not None:
        if not cfg.get("action_conditioning", False):
            raise ValueError("geometric inputs need action_conditioning=True (the warp uses the action)")
        in_channels += N_WARP_CHANNELS + (N_PHOTOMETRIC_CHANNELS if photometric else 0)
    try:
        net = _MODELS[name](in_channels=in_channels, **cfg)
    except TypeError as exc:
        raise ValueError(f"bad configuration for model {name!r}: {exc}") from exc
    if geometry is None:
        return net
    warp = NominalWarp(net.height, net.width, geometry, **warp_kwargs)
    return GeometricInputVO(net, warp, channels, int(iterations), photometric=photometric)


def _build_ensemble(cfg: dict[str, Any]) -> nn.Module:
    """An untrained :class:`EnsembleVO` from ``{"members": [config, ...], "n_members": M}``."""
    members = cfg.get("members")
    if not isinstance(members, list) or not all(isinstance(m, dict) for m in members):
        raise ValueError(f"an ensemble configuration lists its members' configurations, got {members!r}")
    if any(m.get("name") == ENSEMBLE for m in members):
        raise ValueError("an ensemble cannot hold another ensemble: list the networks themselves")
    return EnsembleVO([build_model(m) for m in members])


def ensemble_config(members: list[dict[str, Any]]) -> dict[str, Any]:
    """The :func:`build_model` configuration of an ensemble of networks with these configurations.

    Keeps the first member's input keys (``height``, ``width``, ``channels``,
    ``action_conditioning``, ``geometry``) at the top, where the odometer and its wrappers read
    them.
    """
    top = {k: members[0][k] for k in ("height", "width", "channels", "action_conditioning", "geometry")
           if k in members[0]}
    return {"name": ENSEMBLE, **top, "members": [dict(m) for m in members]}


def flip_images(x: torch.Tensor) -> torch.Tensor:
    """Mirror ``(B, C, H, W)`` images left-right."""
    return torch.flip(x, dims=[-1])


def flip_actions(actions: torch.Tensor) -> torch.Tensor:
    """Swap TURN_LEFT and TURN_RIGHT in an action tensor (other codes unchanged)."""
    out = actions.clone()
    out[actions == TURN_LEFT] = TURN_RIGHT
    out[actions == TURN_RIGHT] = TURN_LEFT
    return out


def flip_egomotion(egomotion: torch.Tensor) -> torch.Tensor:
    """Egomotion ``(..., 4)`` of the mirrored motion: ``dy`` and ``dyaw`` negated."""
    sign = torch.tensor(FLIP_SIGN, dtype=egomotion.dtype, device=egomotion.device)
    return egomotion * sign


def flip_batch(
    x: torch.Tensor, actions: torch.Tensor, egomotion: torch.Tensor, mask: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mirror a training batch (all samples, or those where ``mask`` is True).

    Args:
        x: ``(B, C, H, W)`` observation pairs.
        actions: ``(B,)`` action codes.
        egomotion: ``(B, 4)`` targets.
        mask: Optional ``(B,)`` bool tensor selecting the samples to mirror.

    Returns:
        The mirrored ``(x, actions, egomotion)`` (new tensors).
    """
    if mask is None:
        return flip_images(x), flip_actions(actions), flip_egomotion(egomotion)
    m4 = mask.view(-1, 1, 1, 1)
    x = torch.where(m4, flip_images(x), x)
    actions = torch.where(mask, flip_actions(actions), actions)
    egomotion = torch.where(mask.view(-1, 1), flip_egomotion(egomotion), egomotion)
    return x, actions, egomotion
