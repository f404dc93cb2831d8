"""EgoNavExtractor: output shapes for every observation variant, key handling, no /255 on depth."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import preprocess_obs

from sb3_egonav.policies.extractors import EgoNavExtractor, ResNetEncoder, SimpleCNN

th.set_num_threads(1)


def _space(h: int, w: int, rgb: bool = False, extra: bool = False) -> spaces.Dict:
    d = {
        "depth": spaces.Box(0.0, 1.0, (1, h, w), np.float32),
        "pointgoal": spaces.Box(-np.inf, np.inf, (2,), np.float32),
        "prev_action": spaces.Discrete(5),
    }
    if rgb:
        d["rgb"] = spaces.Box(0, 255, (3, h, w), np.uint8)
    if extra:
        d["privileged"] = spaces.Box(-np.inf, np.inf, (3,), np.float32)
        d["pose_estimate"] = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    return spaces.Dict(d)


def _batch(space: spaces.Dict, n: int, seed: int = 0) -> dict[str, th.Tensor]:
    space.seed(seed)
    samples = [space.sample() for _ in range(n)]
    obs = {k: th.as_tensor(np.stack([np.asarray(s[k]) for s in samples])) for k in space.spaces}
    obs["pointgoal"] = obs["pointgoal"].clamp(-5, 5)
    return preprocess_obs(obs, space, normalize_images=False)


@pytest.mark.parametrize("cnn", ["simple", "resnet"])
@pytest.mark.parametrize("rgb", [False, True])
@pytest.mark.parametrize("hw", [(64, 64), (32, 32), (48, 80), (16, 16), (7, 5), (128, 96)])
def test_output_shape_every_variant(cnn: str, rgb: bool, hw: tuple[int, int]) -> None:
    space = _space(*hw, rgb=rgb)
    ext = EgoNavExtractor(space, cnn=cnn, cnn_features_dim=64)
    out = ext(_batch(space, 3))
    assert out.shape == (3, ext.features_dim)
    assert ext.features_dim == 64 * (2 if rgb else 1) + 32 + 32
    assert th.isfinite(out).all()
    assert set(ext.used_keys) == ({"depth", "pointgoal", "prev_action"} | ({"rgb"} if rgb else set()))


def test_optional_parts_and_depth_only() -> None:
    space = spaces.Dict({"depth": spaces.Box(0.0, 1.0, (2, 20, 24), np.float32)})
    ext = EgoNavExtractor(space, cnn_features_dim=16)
    assert ext.features_dim == 16
    assert ext(_batch_depth(space)).shape == (4, 16)
    full = _space(20, 24, rgb=True)
    assert EgoNavExtractor(full, use_rgb=False, use_goal=False, cnn_features_dim=16).features_dim == 48


def _batch_depth(space: spaces.Dict) -> dict[str, th.Tensor]:
    return {"depth": th.rand(4, *space["depth"].shape)}


def test_ignores_privileged_and_pose_estimate() -> None:
    space = _space(32, 32, extra=True)
    ext = EgoNavExtractor(space)
    obs = _batch(space, 4)
    a = ext(obs)
    obs2 = dict(obs, privileged=obs["privileged"] + 100.0, pose_estimate=th.randn(4, 3))
    assert th.equal(a, ext(obs2))


def test_depth_is_not_divided_and_rgb_is_scaled() -> None:
    space = _space(32, 32, rgb=True)
    ext = EgoNavExtractor(space)
    obs = _batch(space, 2)
    enc_in = []
    ext.depth_encoder.register_forward_hook(lambda m, i, o: enc_in.append(i[0]))
    ext.rgb_encoder.register_forward_hook(lambda m, i, o: enc_in.append(i[0]))
    ext(obs)
    th.testing.assert_close(enc_in[0], obs["depth"])
    assert enc_in[1].max() <= 1.0 and th.allclose(enc_in[1], obs["rgb"] / 255.0)


def test_prev_action_is_an_embedding() -> None:
    space = _space(16, 16)
    ext = EgoNavExtractor(space)
    obs = _batch(space, 5)
    for a in range(5):
        o = dict(obs, prev_action=th.nn.functional.one_hot(th.full((5,), a), 5).float())
        emb = ext(o)[:, -32:]
        th.testing.assert_close(emb, ext.action_embedding.weight[:, a].expand(5, -1))
    # buffer layout (B, 1, n) works too
    o = dict(obs, prev_action=th.nn.functional.one_hot(th.full((5, 1), 2), 5).float())
    assert ext(o).shape == (5, ext.features_dim)


def test_bad_inputs_raise_clear_errors() -> None:
    with pytest.raises(TypeError, match="Dict"):
        EgoNavExtractor(spaces.Box(0, 1, (1, 8, 8), np.float32))
    with pytest.raises(ValueError, match="depth"):
        EgoNavExtractor(spaces.Dict({"rgb": spaces.Box(0, 255, (3, 8, 8), np.uint8)}))
    with pytest.raises(ValueError, match="simple, resnet"):
        EgoNavExtractor(_space(8, 8), cnn="vgg")
    with pytest.raises(ValueError):
        SimpleCNN(1, 0, 8)
    with pytest.raises(ValueError):
        ResNetEncoder(1, 8, 8, base_channels=12)
