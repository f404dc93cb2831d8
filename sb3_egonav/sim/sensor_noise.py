"""Sensor noise: a Redwood-style depth noise model and additive Gaussian RGB noise.

:class:`RedwoodDepthNoise` follows the structure of the structured-light depth noise model of the
Redwood indoor dataset (Choi, Zhou, Koltun 2015, after Teichman et al.'s CLAMS calibration),
which habitat-sim ships as ``RedwoodDepthNoiseModel`` and the Habitat Challenge 2020/2021 used
for its depth sensor. For every output pixel it

1. reads the true depth at a jittered pixel position (Gaussian jitter, rounded to whole pixels,
   clamped to the image),
2. drops the reading (returns 0 = "no reading") when the depth is not positive, not finite, at
   or beyond ``max_range``, or, with a probability rising linearly from 0 at ``dropout_start``
   to ``dropout_max`` at ``max_range``, as a real sensor loses far, oblique returns,
3. distorts it with a depth- and position-dependent multiplicative factor (a built-in smooth
   default or a user table),
4. converts it to disparity ``disparity_constant / depth``, adds Gaussian disparity noise, and
   quantises the disparity to ``1 / subpixel_steps`` units, then converts back to depth.

Quantising in disparity makes the depth resolution coarsen with the square of the distance, and
the noise in disparity gives a spread (and, through ``1/x``, a positive bias) that grows with
depth: the two signatures of a stereo / structured-light sensor. The defaults are those of the
Redwood model for a 640x480 Kinect-like sensor (``35.130`` px*m baseline x focal, 1/8 subpixel
disparity, disparity noise std 1/36), with a position jitter of 0.5 px, a hard range of 10 m,
random loss of up to 20 % of the readings beyond 5 m, and a 2 % far-range distortion.

Everything is vectorized numpy, with per-image-shape index grids cached, so 64x64 costs well
under a tenth of a millisecond; all randomness comes from the ``rng`` passed to ``apply``.
"""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path

import numpy as np

from sb3_egonav.sim.actuation_noise import normal_ppf

__all__ = ["RedwoodDepthNoise", "GaussianRGBNoise"]

_CODE_BITS = 16
_CODE_LEVELS = 1 << _CODE_BITS


def _standard_normal_quantiles() -> np.ndarray:
    """Standard normal quantiles at ``(k + 0.5) / 2^16`` for every 16-bit code ``k``."""
    return normal_ppf((np.arange(_CODE_LEVELS) + 0.5) / _CODE_LEVELS)


def _random_codes(rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` uniform 16-bit codes (uint16) from the raw output of ``rng``'s bit generator."""
    raw = rng.bit_generator.random_raw((count + 3) // 4)
    return raw.view(np.uint16)[:count]


def _check_real(name: str, value: object, *, minimum: float | None = 0.0, open_min: bool = False
                ) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if minimum is not None and (v < minimum or (open_min and v == minimum)):
        op = ">" if open_min else ">="
        raise ValueError(f"{name} must be {op} {minimum}, got {value!r}")
    return v


def _check_rng(rng: object) -> None:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")


def _validate_table(table: object, source: str) -> np.ndarray:
    arr = np.asarray(table)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise ValueError(f"distortion table {source} must hold real numbers, got dtype {arr.dtype}")
    if arr.ndim != 3 or min(arr.shape) < 1:
        raise ValueError(
            f"distortion table {source} must have shape (depth_bins, rows, cols) with every "
            f"size >= 1, got shape {arr.shape}"
        )
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"distortion table {source} holds non-finite values")
    if not np.all(arr > 0.0):
        raise ValueError(
            f"distortion table {source} holds non-positive factors (min {arr.min():.4g}); "
            "every factor must be > 0"
        )
    return arr


class _ShapeGrids:
    """Index grids, padded buffers and distortion maps of one image shape (cached per model)."""

    def __init__(self, model: RedwoodDepthNoise, height: int, width: int) -> None:
        n = height * width
        k = model._jitter_reach
        self.height, self.width, self.reach = height, width, k
        self.padded_width = width + 2 * k
        rows, cols = np.divmod(np.arange(n, dtype=np.intp), width)
        # Flat index of each pixel in the edge-padded image, and the jitter offsets of each code
        # as flat steps in it (edge padding = clamping the jittered position to the image).
        self.base = (rows + k) * self.padded_width + (cols + k)
        self.row_steps = model._jitter_table * self.padded_width
        self.buffers: dict[np.dtype, np.ndarray] = {}
        table = model.distortion_table
        self.cells: np.ndarray | None = None
        self.slope: np.ndarray | None = None
        if table is None:
            # Normalized radius^2 in [0, 1]: 0 at the image centre, 1 at the corners.
            u = (cols + 0.5) / width * 2.0 - 1.0
            v = (rows + 0.5) / height * 2.0 - 1.0
            r2 = 0.5 * (u * u + v * v)
            # factor = 1 + depth * slope (slope per metre)
            self.slope = (
                model.distortion * (1.0 + model.radial_distortion * r2) / model.max_range
            ).astype(np.float32)
        else:
            bins, t_rows, t_cols = table.shape
            cell = (rows * t_rows // height) * t_cols + (cols * t_cols // width)
            # factor of every (depth bin, pixel), flattened bin-major: index bin * n + pixel
            self.cells = np.ascontiguousarray(
                table.reshape(bins, t_rows * t_cols)[:, cell], dtype=np.float32
            ).ravel()
            self.bins = bins
            self.pix = np.arange(n, dtype=np.intp)

    def padded(self, depth: np.ndarray) -> np.ndarray:
        """``depth`` copied into a reused edge-padded buffer, flattened."""
        buf = self.buffers.get(depth.dtype)
        k, h, w = self.reach, self.height, self.width
        if buf is None:
            buf = self.buffers[depth.dtype] = np.empty((h + 2 * k, w + 2 * k), depth.dtype)
        buf[k : k + h, k : k + w] = depth
        if k:
            buf[k : k + h, :k] = depth[:, :1]
            buf[k : k + h, k + w :] = depth[:, -1:]
            buf[:k] = buf[k]
            buf[k + h :] = buf[k + h - 1]
        return buf.ravel()


class RedwoodDepthNoise:
    """Redwood-style structured-light depth noise (see the module docstring for the steps).

    Args:
        noise_multiplier: Scale of the random parts (position jitter and disparity noise), as
            habitat's ``noise_multiplier``; the deterministic parts (range limit, dropout,
            distortion, quantisation) apply whenever it is > 0. ``0`` disables the whole model:
            :meth:`apply` then returns an exact copy. Must be finite and >= 0.
        disparity_constant: Baseline x focal length of the modelled sensor (m * px); disparity
            in pixels is ``disparity_constant / depth``. Default: Redwood's 35.130.
        subpixel_steps: Disparity quantisation steps per pixel (default 8, i.e. 1/8 px).
        position_jitter_px: Std (pixels) of the Gaussian jitter of the sampling position, before
            rounding to a whole pixel; multiplied by ``noise_multiplier``. Default 0.5.
        disparity_noise_px: Std (pixels) of the Gaussian disparity noise, multiplied by
            ``noise_multiplier``. Default 1/36 (Redwood's 0.027778).
        max_range: Depth (m) at and beyond which the sensor returns no reading. Default 10.
        dropout_start: Depth (m) from which readings get lost at random; ``None`` (default)
            means half of ``max_range`` (5 m for the default 10 m).
        dropout_max: Probability of losing a reading at ``max_range``; it rises linearly from 0
            at ``dropout_start``. 0 disables random dropout. Default 0.2.
        distortion: Built-in distortion (used without a table): relative depth error
            (multiplicative, positive = reads too far) at ``max_range`` at the image centre,
            growing linearly with depth. Default 0.02.
        radial_distortion: Extra relative distortion at the image corners of the built-in model:
            the factor is ``1 + distortion * depth / max_range * (1 + radial_distortion * r^2)``
            with ``r^2`` in [0, 1] from the centre to a corner. Default 0.5.
        distortion_table: Optional ``(D, H, W)`` table of positive multiplicative factors
            replacing the built-in distortion (see :meth:`from_distortion_table`).

    Raises:
        ValueError / TypeError: a parameter out of its range (named in the message).
    """

    def __init__(
        self,
        noise_multiplier: float = 1.0,
        *,
        disparity_constant: float = 35.130,
        subpixel_steps: float = 8.0,
        position_jitter_px: float = 0.5,
        disparity_noise_px: float = 0.027778,
        max_range: float = 10.0,
        dropout_start: float | None = None,
        dropout_max: float = 0.2,
        distortion: float = 0.02,
        radial_distortion: float = 0.5,
        distortion_table: np.ndarray | None = None,
    ) -> None:
        self.noise_multiplier = _check_real("noise_multiplier", noise_multiplier)
        self.disparity_constant = _check_real(
            "disparity_constant", disparity_constant, open_min=True
        )
        self.subpixel_steps = _check_real("subpixel_steps", subpixel_steps, open_min=True)
        self.position_jitter_px = _check_real("position_jitter_px", position_jitter_px)
        self.disparity_noise_px = _check_real("disparity_noise_px", disparity_noise_px)
        self.max_range = _check_real("max_range", max_range, open_min=True)
        if dropout_start is None:
            dropout_start = 0.5 * self.max_range
        self.dropout_start = _check_real("dropout_start", dropout_start)
        if self.dropout_start >= self.max_range:
            raise ValueError(
                f"dropout_start ({dropout_start}) must be below max_range ({max_range})"
            )
        self.dropout_max = _check_real("dropout_max", dropout_max)
        if self.dropout_max > 1.0:
            raise ValueError(f"dropout_max is a probability in [0, 1], got {dropout_max!r}")
        self.distortion = _check_real("distortion", distortion, minimum=-0.5)
        self.radial_distortion = _check_real("radial_distortion", radial_distortion)
        self.distortion_table = (
            None if distortion_table is None else _validate_table(distortion_table, "array")
        )
        if self.distortion_table is None and self.distortion * (1 + self.radial_distortion) <= -1:
            raise ValueError("distortion makes the depth factor non-positive within max_range")
        # All randomness is drawn as 16-bit codes from one raw call of the bit generator (four
        # codes per pixel: row jitter, column jitter, disparity noise, dropout) and mapped by
        # inverse-CDF lookup: Gaussian quantiles at (code + 0.5) / 2^16, exact to 2^-16 in
        # probability (tails cut at 4.3 std), and several times faster than normal draws.
        quantiles = _standard_normal_quantiles()
        jitter = np.rint(self.position_jitter_px * self.noise_multiplier * quantiles)
        self._jitter_table = jitter.astype(np.intp)
        self._jitter_reach = int(np.abs(self._jitter_table).max())
        self._disparity_table = (
            self.disparity_noise_px * self.noise_multiplier * self.subpixel_steps * quantiles
        ).astype(np.float32)
        self._grids: dict[tuple[int, int], _ShapeGrids] = {}

    @classmethod
    def from_distortion_table(
        cls, path: str | os.PathLike, noise_multiplier: float = 1.0, **kwargs: float
    ) -> RedwoodDepthNoise:
        """Build the model with a user distortion table loaded from a ``.npy`` file.

        The table is a real array of shape ``(D, H, W)``: ``D`` depth bins spanning
        ``[0, max_range]`` uniformly (bin ``k`` centred at ``(k + 0.5) * max_range / D``;
        factors are interpolated linearly in depth between bin centres and held constant beyond
        the first and last centre) by an ``H x W`` grid of cells covering the image (a pixel
        uses the cell its normalized position falls in, whatever the image resolution). A reading
        of true depth ``z`` becomes ``z * table[bin, cell]`` before quantisation. Note that the
        original Redwood file stores divisors (reading = z / f) over 5 depth bins at 1, 3, ...,
        9 m and a different axis order; convert it with ``1 / f`` and rearrange its axes to
        ``(D, H, W)`` first.

        Args:
            path: Path of the ``.npy`` file.
            noise_multiplier: See :class:`RedwoodDepthNoise`.
            **kwargs: Other constructor arguments.

        Raises:
            FileNotFoundError: the file does not exist.
            ValueError: not a loadable ``.npy`` array, wrong shape, non-finite or non-positive
                factors.
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"distortion table file not found: {p}")
        try:
            table = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as err:
            raise ValueError(f"cannot read distortion table {p} as a .npy array: {err}") from err
        if not isinstance(table, np.ndarray):
            raise ValueError(f"distortion table {p} must be a single .npy array, not an archive")
        return cls(noise_multiplier, distortion_table=_validate_table(table, str(p)), **kwargs)

    def __repr__(self) -> str:
        table = "None" if self.distortion_table is None else f"<{self.distortion_table.shape}>"
        return (
            f"RedwoodDepthNoise(noise_multiplier={self.noise_multiplier}, "
            f"position_jitter_px={self.position_jitter_px}, "
            f"disparity_noise_px={self.disparity_noise_px}, max_range={self.max_range}, "
            f"dropout_start={self.dropout_start}, dropout_max={self.dropout_max}, "
            f"distortion={self.distortion}, radial_distortion={self.radial_distortion}, "
            f"distortion_table={table})"
        )

    def _grids_for(self, height: int, width: int) -> _ShapeGrids:
        grids = self._grids.get((height, width))
        if grids is None:
            if len(self._grids) >= 8:
                self._grids.clear()
            grids = self._grids[(height, width)] = _ShapeGrids(self, height, width)
        return grids

    def apply(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of a depth image.

        Args:
            depth_m: ``(H, W)`` floating array of true depth in metres (0, negative, NaN or inf
                = no return).
            rng: Source of all randomness.

        Returns:
            Array of the same shape and dtype: noisy depth in metres, 0 where the reading is lost.
            Always finite.

        Raises:
            TypeError: not a floating numpy array, or ``rng`` not a ``numpy.random.Generator``.
            ValueError: not 2-D or empty.
        """
        if not isinstance(depth_m, np.ndarray) or not np.issubdtype(depth_m.dtype, np.floating):
            raise TypeError("depth_m must be a floating numpy array of depth in metres")
        if depth_m.ndim != 2 or depth_m.size == 0:
            raise ValueError(f"depth_m must be a non-empty (H, W) array, got shape {depth_m.shape}")
        _check_rng(rng)
        if self.noise_multiplier == 0.0:
            return depth_m.copy()
        h, w = depth_m.shape
        g = self._grids_for(h, w)
        n = h * w
        codes = _random_codes(rng, 4 * n)

        # 1. depth at the jittered sampling position (clamped to the image by edge padding)
        if self._jitter_reach:
            idx = g.base + np.take(g.row_steps, codes[:n])
            idx += np.take(self._jitter_table, codes[n : 2 * n])
            z = np.take(g.padded(depth_m), idx)
        else:
            z = depth_m.ravel().copy()

        # 2. lost readings: no return, out of range, or random far dropout (NaN compares False)
        valid = (z > 0.0) & (z < self.max_range)
        if self.dropout_max > 0.0:
            ramp = self.dropout_max * _CODE_LEVELS / (self.max_range - self.dropout_start)
            valid &= codes[3 * n :] >= (z - self.dropout_start) * ramp
        # lost pixels get a placeholder depth (masked out at the end) so that all is finite
        z = np.where(valid, z, 1.0).astype(z.dtype, copy=False)

        # 3. distortion
        if g.slope is not None:
            z *= 1.0 + z * g.slope
        elif g.bins == 1:
            z *= g.cells
        else:
            t = z * (g.bins / self.max_range) - 0.5
            np.clip(t, 0.0, g.bins - 1, out=t)
            i0 = np.minimum(t.astype(np.intp), g.bins - 2)
            frac = t - i0
            i0 *= n
            i0 += g.pix
            low = np.take(g.cells, i0)
            z *= low + frac * (np.take(g.cells, i0 + n) - low)

        # 4. disparity noise and quantisation to 1 / subpixel_steps
        steps = self.subpixel_steps
        disparity = np.divide(self.disparity_constant * steps, z, out=z)
        if self.disparity_noise_px > 0.0:
            disparity += np.take(self._disparity_table, codes[2 * n : 3 * n])
        q = np.rint(disparity, out=disparity)
        valid &= q > 0.5
        q = np.where(valid, q, np.inf)
        out = np.divide(self.disparity_constant * steps, q, out=q)
        return out.reshape(h, w)


class GaussianRGBNoise:
    """Additive Gaussian noise on an 8-bit colour image (habitat's ``GaussianNoiseModel``).

    Each channel value gets ``N(0, (intensity * 255)^2)`` added, is rounded to the nearest integer
    and clipped to [0, 255]. The Gaussian is sampled by inverse-CDF lookup of 16-bit codes
    (exact to 2^-16 in probability, tails cut at 4.3 std), already rounded to whole values, which
    is several times faster than drawing normals.

    Args:
        intensity: Noise std as a fraction of the full 0-255 range (default 0.1, i.e. std 25.5);
            0 returns an exact copy. Must be finite and >= 0.

    Raises:
        ValueError / TypeError: a negative, non-finite or non-numeric intensity.
    """

    def __init__(self, intensity: float = 0.1) -> None:
        self.intensity = _check_real("intensity", intensity)
        self._noise_table = np.rint(self.intensity * 255.0 * _standard_normal_quantiles()).astype(
            np.int16
        )

    def __repr__(self) -> str:
        return f"GaussianRGBNoise(intensity={self.intensity})"

    def apply(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of a uint8 image of any shape (e.g. ``(3, H, W)`` or ``(H, W, 3)``).

        Args:
            rgb: uint8 array.
            rng: Source of all randomness.

        Returns:
            uint8 array of the same shape.

        Raises:
            TypeError: not a uint8 numpy array, or ``rng`` not a ``numpy.random.Generator``.
        """
        if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8:
            raise TypeError("rgb must be a uint8 numpy array")
        _check_rng(rng)
        if self.intensity == 0.0:
            return rgb.copy()
        noisy = np.take(self._noise_table, _random_codes(rng, rgb.size)).reshape(rgb.shape)
        noisy += rgb
        np.clip(noisy, 0, 255, out=noisy)
        return noisy.astype(np.uint8)
