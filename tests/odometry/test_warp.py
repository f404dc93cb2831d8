"""The nominal-motion warp: geometry against rendered frames, masks, flip symmetry, config errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.odometry.models import (
    GeometricInputVO,
    build_model,
    default_model_config,
    flip_actions,
)
from sb3_egonav.odometry.warp import GEOMETRY_KEYS, NominalWarp, check_geometry


def _geometry(env: object) -> dict[str, float]:
    sc = env.unwrapped.sensor_contract()  # type: ignore[attr-defined]
    return {k: float(sc[k]) for k in GEOMETRY_KEYS}


@pytest.fixture(scope="module")
def pairs() -> dict[str, torch.Tensor]:
    """Consecutive rendered depth frames of the noisy preset with their true egomotion."""
    env = sb3_egonav.make_env("noisy", "tiny", width=48, height=48, seed=3)
    obs, _ = env.reset(seed=3)
    src, tgt, acts, ego = [], [], [], []
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = int(rng.choice([MOVE_FORWARD, TURN_LEFT, TURN_RIGHT], p=[0.5, 0.25, 0.25]))
        nobs, _r, term, trunc, info = env.step(a)
        if not info["collided"]:
            src.append(obs["depth"])
            tgt.append(nobs["depth"])
            acts.append(a)
            ego.append(info["egomotion"])
        obs = nobs
        if term or trunc:
            obs, _ = env.reset()
    geometry = _geometry(env)
    env.close()
    return {
        "src": torch.as_tensor(np.stack(src)),
        "tgt": torch.as_tensor(np.stack(tgt)),
        "actions": torch.as_tensor(acts),
        "egomotion": torch.as_tensor(np.stack(ego), dtype=torch.float32),
        "geometry": geometry,  # type: ignore[dict-item]
    }


def _mean_abs_residual(out: torch.Tensor, warp: NominalWarp) -> float:
    res, valid = out[:, 1], out[:, 4]
    return float(res.abs().sum() / valid.sum()) / warp.residual_scale


def test_true_motion_aligns_the_frames(pairs: dict) -> None:
    warp = NominalWarp(48, 48, pairs["geometry"])
    true3 = pairs["egomotion"][:, [0, 1, 3]]
    aligned = warp(pairs["src"], pairs["tgt"], pairs["actions"], motion=true3)
    nominal = warp(pairs["src"], pairs["tgt"], pairs["actions"])
    still = warp(pairs["src"], pairs["tgt"], pairs["actions"], motion=torch.zeros_like(true3))
    r_true = _mean_abs_residual(aligned, warp)
    r_nom = _mean_abs_residual(nominal, warp)
    r_zero = _mean_abs_residual(still, warp)
    # the rendered target is the source seen from the true pose: residuals of a few mm only
    assert r_true < 0.01, r_true
    assert r_nom > 10 * r_true and r_zero > 1.5 * r_nom, (r_true, r_nom, r_zero)
    assert 0.5 < float(aligned[:, 4].mean()) <= 1.0


def _plain_warp(warp: NominalWarp, src: torch.Tensor, tgt: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """The warp channels written out point by point (the formulas of the module docstring)."""
    b, h, w = src.shape[0], warp.height, warp.width
    g = warp.geometry
    lo, hi = g["min_depth"], g["max_depth"]
    t = np.radians(g["camera_tilt"])
    fx = (w / 2.0) / np.tan(np.radians(g["hfov"]) / 2.0)
    u = (torch.arange(w, dtype=torch.float64) - (w - 1) / 2.0) / fx
    v = (torch.arange(h, dtype=torch.float64) - (h - 1) / 2.0) / fx
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    d_t = tgt[:, 0].double()
    z_t = d_t * (hi - lo) + lo
    # ray (agent frame) = forward + u * right + v * down, per unit optical depth
    rx, ry, rz = np.cos(t) + vv * np.sin(t), -uu, np.sin(t) - vv * np.cos(t)
    px, py, pz = rx * z_t, ry * z_t, rz * z_t
    m = m.double()
    c, s = torch.cos(m[:, 2]).view(b, 1, 1), torch.sin(m[:, 2]).view(b, 1, 1)
    x = c * px - s * py + m[:, 0].view(b, 1, 1)
    y = s * px + c * py + m[:, 1].view(b, 1, 1)
    optical = np.cos(t) * x + np.sin(t) * pz
    down = np.sin(t) * x - np.cos(t) * pz
    in_front = optical > max(lo, 1e-3)
    den = torch.where(in_front, optical, torch.ones_like(optical))
    gx = (-y * fx / den) / ((w - 1) / 2.0)
    gy = (down * fx / den) / ((h - 1) / 2.0)
    grid = torch.stack([gx, gy], dim=-1)
    raw = torch.nn.functional.grid_sample(
        src.double(), grid, mode="bilinear", padding_mode="border", align_corners=True
    )[:, 0]
    valid = (d_t > 1e-3) & (d_t < 1 - 1e-3) & in_front & (gx.abs() <= 1) & (gy.abs() <= 1)
    valid &= (raw > 1e-3) & (raw < 1 - 1e-3)
    raw_m = raw * (hi - lo) + lo
    res_m = raw_m - optical
    gu = torch.zeros_like(raw_m)
    gv = torch.zeros_like(raw_m)
    gu[:, :, 1:-1] = 0.5 * (raw_m[:, :, 2:] - raw_m[:, :, :-2])
    gv[:, 1:-1, :] = 0.5 * (raw_m[:, 2:, :] - raw_m[:, :-2, :])
    valid &= (gu.abs() < warp.max_gradient) & (gv.abs() < warp.max_gradient)
    valid &= res_m.abs() < warp.max_residual
    vf = valid.double()
    res = res_m * vf * warp.residual_scale
    k = warp.gradient_scale
    return torch.stack([raw * vf, res, gu * res * k, gv * res * k, vf], dim=1).float()


@pytest.mark.parametrize("tilt, min_depth", [(0.0, 0.0), (-20.0, 0.0), (0.0, 0.3), (15.0, 0.1)])
def test_warp_matches_the_plain_formulas(pairs: dict, tilt: float, min_depth: float) -> None:
    geometry = dict(pairs["geometry"], camera_tilt=tilt, min_depth=min_depth)
    warp = NominalWarp(48, 48, geometry)
    s, t, a = pairs["src"][:12], pairs["tgt"][:12], pairs["actions"][:12]
    gen = torch.Generator().manual_seed(1)
    motions = [
        warp.motion[a],  # nominal
        pairs["egomotion"][:12, [0, 1, 3]],  # true
        torch.randn(12, 3, generator=gen) * torch.tensor([0.3, 0.3, 0.5]),  # far off: points behind
    ]
    for m in motions:
        fast = warp(s, t, a, motion=m)
        plain = _plain_warp(warp, s, t, m)
        # masks agree but for pixels on a threshold within float32 rounding
        assert float((fast[:, 4] != plain[:, 4]).float().mean()) < 2e-3
        both = (fast[:, 4] * plain[:, 4]).bool().unsqueeze(1).expand_as(fast)
        torch.testing.assert_close(fast[both], plain[both], atol=2e-4, rtol=1e-3)
    # the prefix and precomputed target points give the same channels
    pts = warp.target_points(t)
    out = warp(s, t, a, prefix=torch.cat([s, t], dim=1), points=pts)
    torch.testing.assert_close(out[:, 2:], warp(s, t, a))
    torch.testing.assert_close(out[:, :2], torch.cat([s, t], dim=1))


def test_nominal_motion_table_and_stop_identity(pairs: dict) -> None:
    warp = NominalWarp(48, 48, pairs["geometry"])
    g = pairs["geometry"]
    np.testing.assert_allclose(warp.motion[MOVE_FORWARD].numpy(), [g["forward_step"], 0, 0])
    np.testing.assert_allclose(warp.motion[TURN_LEFT, 2].item(), np.radians(g["turn_angle"]), rtol=1e-6)
    assert warp.motion[TURN_RIGHT, 2].item() == -warp.motion[TURN_LEFT, 2].item()
    assert not warp.motion[STOP].any()
    # warping a frame onto itself by the identity (STOP) leaves no residual
    d = pairs["src"][:4]
    out = warp(d, d, torch.full((4,), STOP))
    assert float(out[:, 1].abs().max()) < 1e-4


def test_warp_is_mirror_symmetric(pairs: dict) -> None:
    warp = NominalWarp(48, 48, pairs["geometry"])
    s, t, a = pairs["src"], pairs["tgt"], pairs["actions"]
    out = warp(s, t, a)
    mirrored = warp(torch.flip(s, dims=[-1]), torch.flip(t, dims=[-1]), flip_actions(a))
    expected = torch.flip(out, dims=[-1])
    expected[:, 2] *= -1  # the horizontal gradient changes sign in a mirror
    torch.testing.assert_close(mirrored, expected, atol=2e-4, rtol=1e-4)


def test_geometric_model_refines_and_checks_inputs(pairs: dict) -> None:
    torch.manual_seed(0)
    cfg = default_model_config(
        "paper", 48, 48, geometry=pairs["geometry"], iterations=3, conv_channels=[8, 8, 8], embed_dim=32
    )
    net = build_model(cfg)
    assert isinstance(net, GeometricInputVO) and net.iterations == 3
    net.set_output_scale([0.1, 0.05, 1.0, 0.1])
    x = torch.cat([pairs["src"], pairs["tgt"]], dim=1)[:5]
    a = pairs["actions"][:5]
    assert net(x, a).shape == (5, 4)
    ref = pairs["egomotion"][:5, [0, 1, 3]]
    one = net(x, a, reference=ref)
    # one pass predicts reference + correction, in units of the output scale
    corr = one - torch.stack([ref[:, 0] / 0.1, ref[:, 1] / 0.05, torch.zeros(5), ref[:, 2] / 0.1], dim=1)
    assert torch.isfinite(corr).all()
    samples = net.sample_reference(pairs["egomotion"], pairs["actions"])
    assert samples.shape == (len(pairs["actions"]), 3)
    with pytest.raises(ValueError, match="needs the actions"):
        net(x)
    with pytest.raises(ValueError, match="positive"):
        net.set_output_scale([0.1, 0.0, 1.0, 0.1])
    with pytest.raises(ValueError, match="action_conditioning"):
        build_model({**cfg, "action_conditioning": False})
    with pytest.raises(ValueError, match="iterations"):
        build_model({**cfg, "iterations": 0})


def test_check_geometry_errors() -> None:
    good = dict(hfov=90, camera_height=1.25, camera_tilt=0, min_depth=0, max_depth=10,
                forward_step=0.25, turn_angle=10)
    assert check_geometry(good)["hfov"] == 90.0
    with pytest.raises(ValueError, match="missing keys"):
        check_geometry({k: v for k, v in good.items() if k != "hfov"})
    with pytest.raises(ValueError, match="unknown keys"):
        check_geometry({**good, "fov": 1})
    with pytest.raises(ValueError, match="hfov"):
        check_geometry({**good, "hfov": 200})
    with pytest.raises(ValueError, match="min_depth"):
        check_geometry({**good, "min_depth": 11})
    with pytest.raises(ValueError, match="mapping"):
        check_geometry([1, 2])  # type: ignore[arg-type]


def test_photometric_channels_see_a_slide_along_a_textured_wall() -> None:
    """Facing a flat wall, a sideways slide leaves every depth residual at zero whatever the
    motion; the warped intensity of rendered textured frames tells the true slide (small
    residual) from none (large residual)."""
    from sb3_egonav.scenes.spec import Box, SceneSpec
    from sb3_egonav.sim.camera import CameraSpec
    from sb3_egonav.sim.world import BulletWorld

    wall = Box((1.6, 0.0, 1.3), (0.1, 8.0, 1.3), color=(1.0, 1.0, 1.0, 1.0), kind="furniture")
    spec = SceneSpec("photometric_wall", bounds=(-6, -9, 6, 9), boxes=(wall,), floor_regions=((-6, -9, 6, 9),))
    cam = CameraSpec(width=48, height=48, hfov=60.0, camera_height=1.25, near=0.01, far=10.5)
    world = BulletWorld(cam, rgb=True, textures=True)
    try:
        world.load_scene(spec)
        frames = [world.render(0.0, y, 0.0) for y in (0.0, 0.06)]
    finally:
        world.close()
    depth = [torch.as_tensor(np.clip(d, 0, 10) / 10.0, dtype=torch.float32).view(1, 1, 48, 48) for d, _ in frames]
    grey = [torch.as_tensor(rgb.mean(axis=2) / 255.0, dtype=torch.float32).view(1, 1, 48, 48) for _, rgb in frames]
    geometry = dict(hfov=60.0, camera_height=1.25, camera_tilt=0.0, min_depth=0.0, max_depth=10.0,
                    forward_step=0.25, turn_angle=10.0)
    warp = NominalWarp(48, 48, geometry)
    a = torch.tensor([STOP])

    def channels(dy: float) -> torch.Tensor:
        return warp(depth[0], depth[1], a, motion=torch.tensor([[0.0, dy, 0.0]]), intensity=(grey[0], grey[1]))

    true, none = channels(0.06), channels(0.0)
    assert true.shape == (1, 9, 48, 48)
    torch.testing.assert_close(true[:, :5], warp(depth[0], depth[1], a, motion=torch.tensor([[0.0, 0.06, 0.0]])))
    on_wall = (true[0, 4] > 0) & (none[0, 4] > 0) & (torch.as_tensor(np.abs(frames[1][0] - 1.5)) < 0.01)
    assert int(on_wall.sum()) > 400
    # depth cannot tell them apart: the wall is equally far from both poses
    assert float(true[0, 1][on_wall].abs().max()) < 1e-3 and float(none[0, 1][on_wall].abs().max()) < 1e-3
    r_true, r_none = (float(c[0, 6][on_wall].abs().mean()) for c in (true, none))
    assert r_none > 3 * r_true, (r_true, r_none)


def test_photometric_model_needs_rgbd_and_geometry(pairs: dict) -> None:
    cfg = default_model_config("paper", 48, 48, channels="rgbd", geometry=pairs["geometry"], photometric=True,
                               conv_channels=[8, 8, 8], embed_dim=32)
    net = build_model(cfg)
    assert net.photometric and net.encoder.in_channels == 8 + 5 + 4
    x = torch.rand(3, 8, 48, 48)
    assert net(x, torch.tensor([MOVE_FORWARD, TURN_LEFT, TURN_RIGHT])).shape == (3, 4)
    with pytest.raises(ValueError, match="photometric=True needs geometric inputs"):
        build_model({**cfg, "channels": "depth"})
    with pytest.raises(ValueError, match="photometric=True needs geometric inputs"):
        build_model({k: v for k, v in cfg.items() if k != "geometry"})
