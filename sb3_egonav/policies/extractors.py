"""Feature extractors for the PointNav ``Dict`` observation.

:class:`EgoNavExtractor` encodes

* ``depth`` (float32 ``(C, H, W)`` in ``[0, 1]``, used as is: it is never divided by 255) with
  the paper's agent CNN (``cnn="simple"``: Conv 8x8 s4 (32), Conv 4x4 s2 (64), Conv 3x3 s1 (32),
  FC 512) or a small ResNet (``cnn="resnet"``);
* ``pointgoal`` ``(distance, angle)`` as ``(distance, cos angle, sin angle)`` through a linear
  layer (32 features);
* ``prev_action`` (``Discrete(5)``, which SB3's preprocessing one-hot encodes) through a linear
  layer on the one-hot vector, which is exactly an embedding table (32 features);
* ``rgb`` (uint8 ``(3, H, W)``) with its own CNN of the same kind, when present and enabled.

Every other key (in particular ``privileged`` and ``pose_estimate``) is ignored, so privileged
training targets can travel in the observation without ever reaching the policy.
Any resolution works: convolution padding is chosen at construction so no feature map
collapses to zero size. The paper CNN and the residual block come from :mod:`sb3_egonav.networks`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gymnasium as gym
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_egonav.networks import PAPER_CNN_LAYERS, basic_block_layers, conv_out_size, paper_cnn

__all__ = ["EgoNavExtractor", "SimpleCNN", "ResNetEncoder", "CNN_CHOICES"]

#: Names accepted by the ``cnn`` argument of :class:`EgoNavExtractor`.
CNN_CHOICES = ("simple", "resnet")


class SimpleCNN(nn.Module):
    """The paper's agent CNN: Conv 8x8 s4 (32), Conv 4x4 s2 (64), Conv 3x3 s1 (32), FC.

    A layer whose input is smaller than its kernel gets just enough zero padding to produce a
    1-pixel output, so any input resolution (down to 1x1) works.

    Args:
        in_channels: Number of input channels.
        height: Input height in pixels.
        width: Input width in pixels.
        out_dim: Size of the final fully connected layer.
    """

    LAYERS: tuple[tuple[int, int, int], ...] = PAPER_CNN_LAYERS

    def __init__(self, in_channels: int, height: int, width: int, out_dim: int = 512) -> None:
        super().__init__()
        if in_channels < 1 or height < 1 or width < 1:
            raise ValueError(
                f"SimpleCNN needs a positive input shape, got ({in_channels}, {height}, {width})"
            )
        self.conv, self.fc = paper_cnn(in_channels, height, width, out_dim, layers=self.LAYERS)
        self.out_dim = out_dim

    def forward(self, x: th.Tensor) -> th.Tensor:
        """Encode a batch ``(B, C, H, W)`` into ``(B, out_dim)``."""
        return self.fc(self.conv(x))


class _BasicBlock(nn.Module):
    """The residual block of :mod:`sb3_egonav.networks` with this encoder's submodule names.

    :class:`~sb3_egonav.networks.BasicBlock` computes the same; this one keeps the layers of
    :func:`~sb3_egonav.networks.basic_block_layers` as ``body`` (``conv1, gn1, ReLU, conv2,
    gn2``) and ``skip`` (``down``), the parameter names of this encoder's checkpoints.
    """

    def __init__(self, in_c: int, out_c: int, stride: int, groups: int) -> None:
        super().__init__()
        conv1, gn1, conv2, gn2, down = basic_block_layers(in_c, out_c, stride, groups)
        self.body = nn.Sequential(conv1, gn1, nn.ReLU(), conv2, gn2)
        self.skip = down
        self.act = nn.ReLU()

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.act(self.body(x) + self.skip(x))


class ResNetEncoder(nn.Module):
    """A small ResNet (one basic block per stage, GroupNorm), then a 1x1 compression and FC.

    Args:
        in_channels: Number of input channels.
        height: Input height in pixels.
        width: Input width in pixels.
        out_dim: Size of the final fully connected layer.
        base_channels: Channels of the first stage (doubled at every following stage).
        n_stages: Number of stride-2 stages after the stride-2 stem.
    """

    def __init__(
        self,
        in_channels: int,
        height: int,
        width: int,
        out_dim: int = 512,
        base_channels: int = 16,
        n_stages: int = 3,
    ) -> None:
        super().__init__()
        if in_channels < 1 or height < 1 or width < 1:
            raise ValueError(
                f"ResNetEncoder needs a positive input shape, got ({in_channels}, {height}, {width})"
            )
        if n_stages < 1 or base_channels < 8 or base_channels % 8:
            raise ValueError("ResNetEncoder needs n_stages >= 1 and base_channels a multiple of 8")
        groups = 8
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, base_channels, 3, stride=2, padding=1, bias=False),
            nn.GroupNorm(groups, base_channels),
            nn.ReLU(),
        ]
        h, w, c = conv_out_size(height, 3, 2, 1), conv_out_size(width, 3, 2, 1), base_channels
        for i in range(n_stages):
            out_c = base_channels * 2**i
            layers.append(_BasicBlock(c, out_c, stride=2 if i > 0 else 1, groups=groups))
            if i > 0:
                h, w = conv_out_size(h, 3, 2, 1), conv_out_size(w, 3, 2, 1)
            c = out_c
        compress = 32
        layers += [nn.Conv2d(c, compress, 1), nn.GroupNorm(groups, compress), nn.ReLU()]
        self.conv = nn.Sequential(*layers, nn.Flatten())
        self.fc = nn.Sequential(nn.Linear(compress * h * w, out_dim), nn.ReLU())
        self.out_dim = out_dim

    def forward(self, x: th.Tensor) -> th.Tensor:
        """Encode a batch ``(B, C, H, W)`` into ``(B, out_dim)``."""
        return self.fc(self.conv(x))


def _make_cnn(kind: str, shape: Sequence[int], out_dim: int) -> nn.Module:
    c, h, w = (int(v) for v in shape)
    if kind == "simple":
        return SimpleCNN(c, h, w, out_dim)
    if kind == "resnet":
        return ResNetEncoder(c, h, w, out_dim)
    raise ValueError(f"unknown cnn {kind!r}; valid choices: {', '.join(CNN_CHOICES)}")


class EgoNavExtractor(BaseFeaturesExtractor):
    """Features of the PointNav observation: depth CNN + goal encoding + previous-action embedding.

    Args:
        observation_space: The env's ``Dict`` observation space. It must hold ``depth``; the
            other known keys (``pointgoal``, ``prev_action``, ``rgb``) are used when present.
        cnn: Visual encoder, ``"simple"`` (the paper's agent CNN) or ``"resnet"``.
        cnn_features_dim: Output size of each visual encoder.
        goal_dim: Output size of the goal encoder.
        action_embedding_dim: Output size of the previous-action embedding.
        use_rgb: Encode ``rgb`` (when the space has it) with a second CNN of the same kind.
        use_goal: Use the ``pointgoal`` key (when the space has it).
        use_prev_action: Use the ``prev_action`` key (when the space has it).
        scale_uint8: Divide uint8 images (``rgb``) by 255. Leave it True with policies built with
            ``normalize_images=False`` (the default of this package's policies); set it False
            when the policy already normalizes images.

    Raises:
        TypeError: If the observation space is not a ``Dict`` or a key has an unexpected type.
        ValueError: If ``depth`` is missing or an argument is out of range.
    """

    def __init__(
        self,
        observation_space: gym.Space,
        cnn: str = "simple",
        cnn_features_dim: int = 512,
        goal_dim: int = 32,
        action_embedding_dim: int = 32,
        use_rgb: bool = True,
        use_goal: bool = True,
        use_prev_action: bool = True,
        scale_uint8: bool = True,
    ) -> None:
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(
                f"EgoNavExtractor needs a gymnasium.spaces.Dict observation, got {observation_space}"
            )
        if "depth" not in observation_space.spaces:
            raise ValueError(
                "EgoNavExtractor needs a 'depth' key; the observation has "
                f"{sorted(observation_space.spaces)}"
            )
        if cnn not in CNN_CHOICES:
            raise ValueError(f"unknown cnn {cnn!r}; valid choices: {', '.join(CNN_CHOICES)}")
        if min(cnn_features_dim, goal_dim, action_embedding_dim) < 1:
            raise ValueError("feature sizes must be positive")
        sp = observation_space.spaces
        depth_space = sp["depth"]
        if not isinstance(depth_space, spaces.Box) or len(depth_space.shape) != 3:
            raise TypeError(f"'depth' must be a Box of shape (C, H, W), got {depth_space}")
        self._use_rgb = bool(use_rgb and "rgb" in sp)
        self._use_goal = bool(use_goal and "pointgoal" in sp)
        self._use_action = bool(use_prev_action and "prev_action" in sp)
        total = cnn_features_dim * (2 if self._use_rgb else 1)
        total += goal_dim if self._use_goal else 0
        total += action_embedding_dim if self._use_action else 0
        super().__init__(observation_space, features_dim=total)

        self.cnn_kind = cnn
        self.depth_encoder = _make_cnn(cnn, depth_space.shape, cnn_features_dim)
        self._rgb_scale = 1.0
        if self._use_rgb:
            rgb_space = sp["rgb"]
            if not isinstance(rgb_space, spaces.Box) or len(rgb_space.shape) != 3:
                raise TypeError(f"'rgb' must be a Box of shape (C, H, W), got {rgb_space}")
            self.rgb_encoder = _make_cnn(cnn, rgb_space.shape, cnn_features_dim)
            if scale_uint8 and rgb_space.dtype == "uint8":
                self._rgb_scale = 1.0 / 255.0
        if self._use_goal:
            goal_space = sp["pointgoal"]
            if not isinstance(goal_space, spaces.Box) or goal_space.shape != (2,):
                raise TypeError(f"'pointgoal' must be a Box of shape (2,), got {goal_space}")
            self.goal_encoder = nn.Linear(3, goal_dim)
        if self._use_action:
            act_space = sp["prev_action"]
            if isinstance(act_space, spaces.Discrete):
                self._n_actions = int(act_space.n)
                self._action_one_hot_input = True
            elif isinstance(act_space, spaces.Box) and int(math.prod(act_space.shape)) == 1:
                self._n_actions = int(act_space.high.max()) + 1
                self._action_one_hot_input = False
            else:
                raise TypeError(f"'prev_action' must be Discrete(n) or a 1-element Box, got {act_space}")
            # A bias-free linear layer on a one-hot vector is an embedding table.
            self.action_embedding = nn.Linear(self._n_actions, action_embedding_dim, bias=False)
            nn.init.normal_(self.action_embedding.weight)

    @property
    def used_keys(self) -> tuple[str, ...]:
        """The observation keys this extractor reads (every other key is ignored)."""
        keys = ["depth"]
        if self._use_rgb:
            keys.append("rgb")
        if self._use_goal:
            keys.append("pointgoal")
        if self._use_action:
            keys.append("prev_action")
        return tuple(keys)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        """Encode preprocessed observations into ``(B, features_dim)``."""
        parts = [self.depth_encoder(observations["depth"].float())]
        if self._use_rgb:
            parts.append(self.rgb_encoder(observations["rgb"].float() * self._rgb_scale))
        if self._use_goal:
            goal = observations["pointgoal"].float()
            dist, ang = goal[:, 0:1], goal[:, 1:2]
            parts.append(self.goal_encoder(th.cat([dist, th.cos(ang), th.sin(ang)], dim=1)))
        if self._use_action:
            act = observations["prev_action"]
            # Discrete observations arrive one-hot encoded, as (B, n) or (B, 1, n).
            act = act.reshape(act.shape[0], -1)
            if not self._action_one_hot_input:
                idx = act.reshape(-1).round().long().clamp(0, self._n_actions - 1)
                act = nn.functional.one_hot(idx, self._n_actions)
            parts.append(self.action_embedding(act.float()))
        return th.cat(parts, dim=1)
