"""Tests of the VO networks and the flip helpers."""

from __future__ import annotations

import pytest
import torch

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.odometry.models import (
    PaperVO,
    ResNetVO,
    build_model,
    default_model_config,
    flip_actions,
    flip_batch,
    flip_egomotion,
)


def test_paper_vo_layers_and_shapes() -> None:
    net = PaperVO(64, 64)
    convs = [m for m in net.cnn if isinstance(m, torch.nn.Conv2d)]
    assert [c.kernel_size for c in convs] == [(8, 8), (4, 4), (3, 3)]
    assert [c.stride for c in convs] == [(4, 4), (2, 2), (1, 1)]
    assert [c.out_channels for c in convs] == [32, 64, 32]
    assert convs[0].in_channels == 2
    assert net.fc[0].out_features == 512
    assert net(torch.rand(3, 2, 64, 64)).shape == (3, 4)
    # any resolution: the flatten size is computed
    assert PaperVO(36, 64)(torch.rand(1, 2, 36, 64)).shape == (1, 4)


def test_paper_vo_rejects_small_images_and_bad_inputs() -> None:
    with pytest.raises(ValueError, match="at least 36x36"):
        PaperVO(32, 32)
    net = PaperVO(40, 40, action_conditioning=True)
    with pytest.raises(ValueError, match="action-conditioned"):
        net(torch.rand(1, 2, 40, 40))
    with pytest.raises(ValueError, match="expected input of shape"):
        net(torch.rand(1, 2, 48, 40), torch.tensor([1]))


def test_action_conditioning_changes_the_output() -> None:
    torch.manual_seed(0)
    net = PaperVO(40, 40, action_conditioning=True)
    x = torch.rand(1, 2, 40, 40)
    a = net(x, torch.tensor([TURN_LEFT]))
    b = net(x, torch.tensor([TURN_RIGHT]))
    assert not torch.allclose(a, b)


@pytest.mark.parametrize("channels", ["depth", "rgbd"])
def test_resnet_vo_small(channels: str) -> None:
    cfg = default_model_config("resnet", 32, 32, channels=channels, base_width=8, dropout=0.1)
    net = build_model(cfg)
    assert isinstance(net, ResNetVO)
    c = 2 if channels == "depth" else 8
    net.eval()
    assert net(torch.rand(2, c, 32, 32), torch.tensor([1, 2])).shape == (2, 4)
    assert any(isinstance(m, torch.nn.GroupNorm) for m in net.modules())


def test_build_model_errors() -> None:
    with pytest.raises(ValueError, match="unknown model"):
        build_model({"name": "vgg"})
    with pytest.raises(ValueError, match="unknown channels"):
        default_model_config("paper", channels="rgb")
    with pytest.raises(ValueError, match="bad configuration"):
        build_model({"name": "paper", "height": 64, "width": 64, "no_such_arg": 1})


def test_flip_helpers() -> None:
    acts = torch.tensor([STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT])
    assert flip_actions(acts).tolist() == [STOP, MOVE_FORWARD, TURN_RIGHT, TURN_LEFT]
    ego = torch.tensor([[0.25, 0.01, 0.0, 0.17]])
    assert flip_egomotion(ego)[0].tolist() == pytest.approx([0.25, -0.01, 0.0, -0.17])
    x = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(1, 2, 3, 4)
    fx, fa, fe = flip_batch(x, acts[2:3], ego)
    assert torch.equal(fx[0, :, :, 0], x[0, :, :, -1])
    assert fa.tolist() == [TURN_RIGHT]
    # flipping twice is the identity; a mask flips only selected samples
    x2 = torch.rand(4, 2, 8, 8)
    e2 = torch.rand(4, 4)
    mask = torch.tensor([True, False, True, False])
    mx, ma, me = flip_batch(x2, acts, e2, mask)
    assert torch.equal(mx[1], x2[1]) and torch.equal(mx[0], torch.flip(x2[0], dims=[-1]))
    assert ma.tolist() == [STOP, MOVE_FORWARD, TURN_RIGHT, TURN_RIGHT]
    assert torch.allclose(me[2], e2[2] * torch.tensor([1.0, -1.0, 1.0, -1.0]))
    bx, ba, be = flip_batch(*flip_batch(x2, acts, e2))
    assert torch.equal(bx, x2) and torch.equal(ba, acts) and torch.allclose(be, e2)
