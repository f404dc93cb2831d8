"""Redwood-style depth noise and Gaussian RGB noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.sim.sensor_noise import GaussianRGBNoise, RedwoodDepthNoise

C, S = 35.130, 8.0  # default disparity constant and subpixel steps


def _quantised(z: np.ndarray | float) -> np.ndarray:
    """Noise-free Redwood reading: disparity rounded to 1/8 px."""
    return C * S / np.rint(C * S / np.asarray(z, dtype=np.float64))


def test_output_shape_dtype_finite_and_deterministic():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 14.0, (48, 64)).astype(np.float32)
    depth[0, :5] = [0.0, -1.0, np.nan, np.inf, 3.0]
    model = RedwoodDepthNoise()
    out = model.apply(depth, np.random.default_rng(5))
    assert out.shape == depth.shape and out.dtype == np.float32
    assert np.all(np.isfinite(out)) and np.all(out >= 0)
    assert np.array_equal(out, model.apply(depth, np.random.default_rng(5)))
    assert not np.array_equal(out, model.apply(depth, np.random.default_rng(6)))
    out64 = model.apply(depth.astype(np.float64), np.random.default_rng(5))
    assert out64.dtype == np.float64 and out64.shape == depth.shape


def test_zeros_only_where_readings_are_lost():
    model = RedwoodDepthNoise(dropout_max=0.0)
    rng = np.random.default_rng(1)
    near = rng.uniform(0.3, 9.5, (64, 64)).astype(np.float32)
    assert np.all(model.apply(near, rng) > 0)  # every reading in range survives
    # left half at 2 m, right half beyond the 10 m range: zeros exactly on the right, except
    # where the position jitter (at most 2 px at the default 0.5 px std) crosses the border
    split = np.full((32, 64), 2.0, np.float32)
    split[:, 32:] = 12.0
    for _ in range(5):
        out = model.apply(split, rng)
        assert np.all(out[:, :30] > 0) and np.all(out[:, 34:] == 0)


def test_random_dropout_rate_rises_with_depth():
    model = RedwoodDepthNoise(dropout_start=5.0, dropout_max=0.2, max_range=10.0)
    rng = np.random.default_rng(2)
    n_images = 10
    for depth, p in ((3.0, 0.0), (7.5, 0.1), (9.0, 0.16)):
        img = np.full((64, 64), depth, np.float32)
        lost = np.mean([np.mean(model.apply(img, rng) == 0) for _ in range(n_images)])
        se = math.sqrt(max(p * (1 - p), 1e-12) / (n_images * 64 * 64))
        assert abs(lost - p) <= 5 * se + 2.0**-16, (depth, lost, p)


def test_quantisation_is_visible():
    # without random disparity noise or distortion a flat wall reads exactly the quantised depth
    model = RedwoodDepthNoise(disparity_noise_px=0.0, distortion=0.0, dropout_max=0.0)
    for z in (0.7, 2.3, 6.1, 9.3):
        out = model.apply(np.full((16, 16), z, np.float32), np.random.default_rng(0))
        np.testing.assert_allclose(out, _quantised(z), rtol=1e-6)
        assert abs(float(out[0, 0]) - z) > 1e-4  # the step is visible ...
        assert abs(C / out[0, 0] - C / z) <= 0.5 / S + 1e-6  # ... and at most half a step
    # with the full model every reading is still a quantised disparity: C * S / depth integer
    rng = np.random.default_rng(3)
    out = RedwoodDepthNoise().apply(rng.uniform(0.3, 9.0, (64, 64)).astype(np.float32), rng)
    k = C * S / out[out > 0].astype(np.float64)
    np.testing.assert_allclose(k, np.rint(k), atol=2e-3 * np.max(k))
    assert np.max(np.abs(k - np.rint(k))) < 0.05


def test_error_grows_with_depth():
    model = RedwoodDepthNoise(dropout_max=0.0)
    rng = np.random.default_rng(4)
    bias, spread = [], []
    for z in (1.0, 3.0, 5.0, 7.0, 9.0):
        out = np.concatenate([model.apply(np.full((64, 64), z, np.float32), rng).ravel()
                              for _ in range(4)]).astype(np.float64)
        bias.append(np.mean(np.abs(out - z)))
        spread.append(np.std(out))
    assert np.all(np.diff(bias) > 0), bias
    assert np.all(np.diff(spread) > 0), spread
    assert spread[0] > 0


def test_multiplier_zero_is_identity():
    depth = np.random.default_rng(0).uniform(0.0, 12.0, (20, 30)).astype(np.float32)
    out = RedwoodDepthNoise(0.0).apply(depth, np.random.default_rng(0))
    assert np.array_equal(out, depth) and out is not depth


def _clean(**kw):
    return dict(position_jitter_px=0.0, disparity_noise_px=0.0, dropout_max=0.0, **kw)


def test_distortion_table_lookup(tmp_path):
    # image cells: left half factor 1.0, right half 1.2
    path = tmp_path / "cells.npy"
    np.save(path, np.array([[[1.0, 1.2]]]))
    model = RedwoodDepthNoise.from_distortion_table(path, **_clean())
    out = model.apply(np.full((8, 8), 4.0, np.float32), np.random.default_rng(0))
    np.testing.assert_allclose(out[:, :4], _quantised(4.0), rtol=1e-6)
    np.testing.assert_allclose(out[:, 4:], _quantised(4.8), rtol=1e-6)
    # depth bins: centres at 2.5 m (1.0) and 7.5 m (1.2), linear in between, held beyond
    path = tmp_path / "bins.npy"
    np.save(path, np.array([1.0, 1.2]).reshape(2, 1, 1))
    model = RedwoodDepthNoise.from_distortion_table(path, **_clean())
    for z, f in ((1.0, 1.0), (5.0, 1.1), (6.25, 1.15), (9.0, 1.2)):
        out = model.apply(np.full((4, 4), z, np.float32), np.random.default_rng(0))
        np.testing.assert_allclose(out, _quantised(z * f), rtol=1e-5)


def test_distortion_table_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        RedwoodDepthNoise.from_distortion_table(tmp_path / "missing.npy")
    text = tmp_path / "text.npy"
    text.write_text("not an array")
    with pytest.raises(ValueError, match="cannot read"):
        RedwoodDepthNoise.from_distortion_table(text)
    bad = {
        "shape": np.ones((5, 5)),
        "non-finite": np.full((2, 2, 2), np.nan),
        "non-positive": np.zeros((2, 2, 2)),
        "real numbers": np.array([[["a"]]]),
    }
    for match, table in bad.items():
        path = tmp_path / f"{match}.npy"
        np.save(path, table)
        with pytest.raises(ValueError, match=match):
            RedwoodDepthNoise.from_distortion_table(path)
    archive = tmp_path / "archive.npz"
    np.savez(archive, a=np.ones((1, 1, 1)))
    with pytest.raises(ValueError, match="archive"):
        RedwoodDepthNoise.from_distortion_table(archive)
    with pytest.raises(ValueError, match="shape"):
        RedwoodDepthNoise(distortion_table=np.ones((3, 3)))


def test_depth_bad_inputs():
    with pytest.raises(ValueError, match="noise_multiplier"):
        RedwoodDepthNoise(-1.0)
    with pytest.raises(ValueError, match="dropout_start"):
        RedwoodDepthNoise(dropout_start=10.0, max_range=10.0)
    with pytest.raises(ValueError, match="dropout_max"):
        RedwoodDepthNoise(dropout_max=1.5)
    model = RedwoodDepthNoise()
    rng = np.random.default_rng(0)
    with pytest.raises(TypeError, match="floating"):
        model.apply(np.ones((4, 4), np.int32), rng)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        model.apply(np.ones((1, 4, 4), np.float32), rng)
    with pytest.raises(TypeError, match="Generator"):
        model.apply(np.ones((4, 4), np.float32), np.random.RandomState(0))  # type: ignore[arg-type]
    assert RedwoodDepthNoise(max_range=4.0).dropout_start == 2.0


def test_rgb_noise_statistics():
    intensity = 0.1
    model = GaussianRGBNoise(intensity)
    img = np.full((3, 64, 64), 128, np.uint8)
    rng = np.random.default_rng(0)
    noise = np.concatenate([model.apply(img, rng).astype(np.float64).ravel() - 128
                            for _ in range(4)])
    n, sigma = noise.size, intensity * 255.0
    var = sigma**2 + 1.0 / 12.0  # rounding to integers adds 1/12
    assert abs(noise.mean()) < 5 * sigma / math.sqrt(n)
    assert abs(noise.var() - var) < 5 * var * math.sqrt(2.0 / n)


def test_rgb_noise_clipping_identity_and_errors():
    model = GaussianRGBNoise(0.2)
    rng = np.random.default_rng(1)
    black = np.zeros((32, 32, 3), np.uint8)
    out = model.apply(black, rng)
    assert out.dtype == np.uint8 and out.shape == black.shape
    assert out.mean() > 5 and np.mean(out == 0) > 0.4  # half the draws clip at 0
    assert np.array_equal(model.apply(black, np.random.default_rng(2)),
                          model.apply(black, np.random.default_rng(2)))
    img = np.random.default_rng(0).integers(0, 256, (3, 8, 8), dtype=np.uint8)
    assert np.array_equal(GaussianRGBNoise(0.0).apply(img, rng), img)
    with pytest.raises(ValueError, match="intensity"):
        GaussianRGBNoise(-0.1)
    with pytest.raises(TypeError, match="uint8"):
        model.apply(img.astype(np.float32), rng)
