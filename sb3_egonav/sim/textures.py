"""Procedural surface textures for the RGB camera of procedural houses.

Flat-coloured walls and floors give an RGB camera nothing to track: a slide along a wall or over
the floor changes no pixel. Real houses (and the scanned scenes of Gibson and Matterport3D) have
wood grain, tiles, plaster and fabric. Each surface kind here gets a seamless grey texture that
modulates the surface's colour (pybullet multiplies a texture by the shape's ``rgbaColor``), so a
house keeps its palette and gains detail. The textures tile every :data:`TILE_METRES` metres and
are band-limited (a blur of a few centimetres), because TinyRenderer samples the nearest texel
without mipmaps: detail finer than a camera pixel would alias into flicker between frames, noise
that a visual odometer could not track.

Depth is unaffected: textures change shading only.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

__all__ = ["SURFACE_KINDS", "TEXTURE_SIZE", "TILE_METRES", "surface_texture", "surface_uvs", "write_tga"]

#: Texture side in texels.
TEXTURE_SIZE = 256
#: Side of one texture tile on a surface, metres.
TILE_METRES = 4.0
#: The surface kinds with a texture of their own.
SURFACE_KINDS = ("floor", "ceiling", "wall", "furniture", "obstacle")
#: Plank width on the floor, in texels (0.25 m).
_PLANK = 16
#: Width (Gaussian sigma, texels) of the blur that band-limits every texture.
_BLUR = 2.0


def _periodic_noise(rng: np.random.Generator, size: int, beta: float, stretch: float = 1.0) -> np.ndarray:
    """Seamless ``(size, size)`` noise of zero mean and unit deviation with a ``1/f**beta``
    spectrum; ``stretch > 1`` makes it ``stretch`` times smoother along the rows (wood grain)."""
    f = np.fft.fftfreq(size)
    fy, fx = np.meshgrid(f, f * stretch, indexing="ij")
    r = np.hypot(fx, fy)
    r[0, 0] = np.inf
    spectrum = (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))) * r ** (-beta)
    img = np.fft.ifft2(spectrum).real
    return (img - img.mean()) / max(float(img.std()), 1e-12)


def _blur(img: np.ndarray, sigma: float = _BLUR) -> np.ndarray:
    """A periodic Gaussian blur (seamless textures stay seamless)."""
    f = np.fft.fftfreq(img.shape[0])
    fy, fx = np.meshgrid(f, f, indexing="ij")
    return np.fft.ifft2(np.fft.fft2(img) * np.exp(-2.0 * (np.pi * sigma) ** 2 * (fx**2 + fy**2))).real


def _floor(rng: np.random.Generator, size: int) -> np.ndarray:
    """Wooden planks: rows of planks with a tone each, staggered seams and grain along them."""
    rows = size // _PLANK
    value = 0.80 + 0.06 * _periodic_noise(rng, size, 1.6, stretch=8.0) + 0.02 * _periodic_noise(rng, size, 1.0)
    x = np.arange(size)
    for r in range(rows):
        band = slice(r * _PLANK, (r + 1) * _PLANK)
        seams = np.sort(rng.choice(size, size=2, replace=False))
        plank = np.searchsorted(seams, x, side="right") % 2  # two planks per row, wrapping around
        tones = rng.normal(0.0, 0.06, size=2)
        value[band] += tones[plank][None, :]
        value[band, seams] -= 0.35
        value[r * _PLANK] -= 0.3
    return value


def surface_texture(kind: str, size: int = TEXTURE_SIZE, seed: int = 0) -> np.ndarray:
    """A seamless grey texture ``(size, size, 3)`` uint8 for one surface kind.

    Args:
        kind: one of :data:`SURFACE_KINDS`.
        size: side in texels (a multiple of the plank width, 16).
        seed: the pattern's seed (the same seed gives the same texture).

    Raises:
        ValueError: unknown kind or a size that is not a positive multiple of 16.
    """
    if kind not in SURFACE_KINDS:
        raise ValueError(f"unknown surface kind {kind!r}; choose one of {SURFACE_KINDS}")
    if size <= 0 or size % _PLANK:
        raise ValueError(f"texture size must be a positive multiple of {_PLANK}, got {size}")
    rng = np.random.default_rng([seed, SURFACE_KINDS.index(kind)])
    if kind == "floor":
        value = _floor(rng, size)
    elif kind == "ceiling":
        value = 0.95 + 0.02 * _periodic_noise(rng, size, 2.0)
    elif kind == "wall":  # plaster: broad blotches and a fainter fine grain
        value = 0.88 + 0.05 * _periodic_noise(rng, size, 1.8) + 0.015 * _periodic_noise(rng, size, 1.0)
    else:  # furniture and obstacles: fabric or wood, more contrast
        value = 0.82 + 0.08 * _periodic_noise(rng, size, 1.4) + 0.02 * _periodic_noise(rng, size, 0.8)
    grey = np.clip(_blur(value), 0.0, 1.0) * 255.0
    return np.repeat(np.rint(grey).astype(np.uint8)[:, :, None], 3, axis=2)


def surface_uvs(vertices: np.ndarray, normals: np.ndarray, tile: float = TILE_METRES) -> np.ndarray:
    """Texture coordinates ``(N, 2)`` of planar-face vertices: the vertex's position in the
    face's plane in tiles (horizontal faces: ``x, y``; vertical faces: along the face and ``z``),
    so that a texture keeps its metric scale on every surface and continues across faces."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    horizontal = np.abs(n[:, 2]) > 0.5
    along = -n[:, 1] * v[:, 0] + n[:, 0] * v[:, 1]
    uv = np.where(horizontal[:, None], v[:, :2], np.stack([along, v[:, 2]], axis=1))
    return uv / float(tile)


def write_tga(path: str | Path, image: np.ndarray) -> None:
    """Write an ``(H, W, 3)`` uint8 image as an uncompressed TGA file (which pybullet's
    ``loadTexture`` reads)."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    h, w, _ = img.shape
    header = struct.pack("<BBBHHBHHHHBB", 0, 0, 2, 0, 0, 0, 0, 0, w, h, 24, 0)
    with open(path, "wb") as fh:
        fh.write(header)
        fh.write(np.ascontiguousarray(img[::-1, :, ::-1]).tobytes())  # bottom-up rows, BGR
