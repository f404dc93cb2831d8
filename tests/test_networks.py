"""The shared network blocks: the models built from them keep their checkpoints' parameter names."""

from __future__ import annotations

import pytest
import torch

from sb3_egonav.networks import BasicBlock, freeze_trace, paper_cnn
from sb3_egonav.odometry.models import PaperVO, ResNetVO
from sb3_egonav.policies.extractors import ResNetEncoder, SimpleCNN, _BasicBlock

PAPER_KEYS = [f"{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")]


def test_paper_cnn_models_keep_their_parameter_names() -> None:
    fc = ["fc.0.weight", "fc.0.bias"]
    assert list(SimpleCNN(1, 64, 64).state_dict()) == [f"conv.{k}" for k in PAPER_KEYS] + fc
    assert list(PaperVO(64, 64, action_conditioning=True).state_dict()) == (
        [f"cnn.{k}" for k in PAPER_KEYS] + fc + ["head.action_embedding.weight", "head.out.weight", "head.out.bias"]
    )


def test_paper_cnn_pads_only_inputs_smaller_than_a_kernel() -> None:
    conv, fc = paper_cnn(2, 36, 50, 8)
    assert [m.padding for m in conv if isinstance(m, torch.nn.Conv2d)] == [(0, 0)] * 3
    assert fc(conv(torch.rand(1, 2, 36, 50))).shape == (1, 8)
    conv, _ = paper_cnn(1, 3, 5, 8)
    assert conv(torch.rand(2, 1, 3, 5)).shape == (2, 32)
    conv, fc = paper_cnn(1, 16, 16, 4, layers=[(8, 4, 2)])
    assert [m.out_channels for m in conv if isinstance(m, torch.nn.Conv2d)] == [8]
    assert fc[0].in_features == 8 * 7 * 7
    with pytest.raises(ValueError, match="3 widths"):
        PaperVO(64, 64, conv_channels=(8, 8))


def _keys_under(model: torch.nn.Module, prefix: str) -> list[str]:
    return [k[len(prefix):] for k in model.state_dict() if k.startswith(prefix)]


def test_residual_blocks_keep_their_parameter_names_and_compute_the_same() -> None:
    gn = ("weight", "bias")
    # the second block of each: stride 2, so it has a projected shortcut
    enc = _keys_under(ResNetEncoder(1, 32, 32, 16), "conv.4.")
    assert enc == ["body.0.weight", *(f"body.1.{p}" for p in gn), "body.3.weight", *(f"body.4.{p}" for p in gn),
                   "skip.0.weight", *(f"skip.1.{p}" for p in gn)]
    vo = _keys_under(ResNetVO(32, 32, base_width=8, blocks=(1, 1), groups=8), "encoder.4.")
    assert vo == ["conv1.weight", *(f"gn1.{p}" for p in gn), "conv2.weight", *(f"gn2.{p}" for p in gn),
                  "down.0.weight", *(f"down.1.{p}" for p in gn)]
    torch.manual_seed(0)
    a = _BasicBlock(8, 16, stride=2, groups=8)
    torch.manual_seed(0)
    b = BasicBlock(8, 16, stride=2, groups=8)
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(va, vb), (ka, kb)  # the same layers, drawn in the same order
    x = torch.randn(3, 8, 9, 9)
    assert torch.equal(a(x), b(x))


def test_freeze_trace_checks_the_trace() -> None:
    net = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.ReLU()).eval()
    x = torch.randn(4, 3)
    traced = freeze_trace(net, (x,), "net", "graph", "running eagerly")
    assert traced is not None and torch.allclose(traced(x), net(x))
    with pytest.warns(UserWarning, match="net: the traced graph disagrees with the eager one; running eagerly"):
        assert freeze_trace(net, (x,), "net", "graph", "running eagerly", agrees=lambda out: False) is None
    with pytest.warns(UserWarning, match=r"net: tracing failed \(.*boom.*\); running eagerly"):
        assert freeze_trace(net, (x,), "net", "graph", "running eagerly", call=_boom) is None


def _boom(fn: object, args: object) -> None:
    raise RuntimeError("boom")
