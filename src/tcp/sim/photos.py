"""Terrain textures from the user's photos (``sim.terrain_texture_files``): read, checked, made seamless.

A photo (PNG or JPEG, any size, read with OpenCV) is turned into a texture exactly as the built-in
scikit-image photos are (:func:`texture_image`: grey, float, optionally transposed, mean 1), after two
steps of its own: a photo larger than :data:`MAX_PHOTO_SIDE` is shrunk (area average) so that the
renderer's texture stays small, and the photo is mirrored into a 2 x 2 tile (:func:`mirror_tile`), which
repeats without a seam (the built-in photos are wrapped as they are: their tiling is part of the
published results). The tint, contrast and macro variation of the type's look, the run's sun, the type's
micro-roughness and the artifacts are applied by the renderer as for a built-in look.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tcp.core.errors import ConfigError, InputError
from tcp.data.images import decode_image_bytes

MIN_PHOTO_SIDE = 32
"""Smallest accepted side, pixels. A smaller image is almost surely a mistake (an icon or a thumbnail); at
the built-in looks' scales (0.12-0.9 m per width) 32 pixels are texels of 4-28 mm, already coarser than a
frame pixel on the ground near the wheel-track ROIs (about 2-4 mm), so a smaller photo would be drawn as
visible blocks, and its mean and contrast would rest on fewer than 1,024 pixels."""
MAX_PHOTO_SIDE = 1024
"""A photo whose longer side exceeds this is shrunk to it (``cv2.INTER_AREA``): at a scale of 1 m per width
that is still 1 mm per texel, finer than a frame pixel on the ground, and it bounds the renderer's texture
(mirrored: 2,048 x 2,048 float32, 16 MiB per type)."""


def texture_image(img, rotate: bool) -> np.ndarray:
    """A texture image of mean 1 from an RGB (H, W, 3) or grey (H, W) image: grey (``cv2.COLOR_RGB2GRAY``),
    float32, transposed when ``rotate`` (fibres across instead of along), divided by its mean.

    The one conversion of every photo texture, the built-in scikit-image photos' and the user's."""
    img = np.asarray(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    img = img.astype(np.float32)
    if rotate:
        img = np.ascontiguousarray(img.T)
    return img / img.mean()


def mirror_tile(img) -> np.ndarray:
    """The (2H, 2W) tile ``[[img, fliplr(img)], [flipud(img), flipud(fliplr(img))]]``: repeated, it has no
    seam (each border joins a row or column to its own mirror image), and it has the histogram of ``img``."""
    top = np.concatenate([img, img[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([top, top[::-1]], axis=0))


def read_photo(path, what: str) -> np.ndarray:
    """The RGB uint8 (H, W, 3) image of a PNG or JPEG file (any bit depth and channels: OpenCV's
    ``IMREAD_COLOR`` conversion), checked.

    Parameters
    ----------
    path : path-like
    what : str, how the config names it, for the error (``"sim.terrain_texture_files[1] (grass)"``)

    Raises
    ------
    ConfigError
        The file is missing, does not decode as an image, has a side below :data:`MIN_PHOTO_SIDE`, or is
        black (mean 0: a texture of mean 1 cannot be made of it). The message names ``what`` and the file.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what}: {str(path)!r} does not exist or is not a file; expected a PNG or JPEG image")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{what}: cannot read {str(path)!r}: {e.strerror or e}") from None
    try:  # its declared size checked before it is decoded, as every image tcp reads (tcp.data.images)
        rgb = decode_image_bytes(data, str(path))
    except InputError as e:
        raise ConfigError(
            f"{what}: {str(path)!r} is not a readable image ({str(e).removeprefix(f'{path}: ')}); "
            "expected a PNG or JPEG image"
        ) from None
    h, w = rgb.shape[:2]
    if min(h, w) < MIN_PHOTO_SIDE:
        raise ConfigError(
            f"{what}: {str(path)!r} is {w} x {h} pixels; expected at least {MIN_PHOTO_SIDE} pixels on each side"
        )
    if not rgb.any():
        raise ConfigError(f"{what}: {str(path)!r} is black (every pixel 0); a texture needs some light")
    return rgb


def photo_texture(rgb) -> np.ndarray:
    """The renderer's texture of a user's photo: shrunk to :data:`MAX_PHOTO_SIDE` if larger,
    :func:`texture_image` (grey, mean 1; never transposed: a look's ``rotate`` turns a built-in photo into
    another material, the user's photo is drawn as it was taken), then :func:`mirror_tile`; float32 (2H', 2W')."""
    rgb = np.asarray(rgb)
    h, w = rgb.shape[:2]
    f = MAX_PHOTO_SIDE / max(h, w)
    if f < 1.0:
        rgb = cv2.resize(rgb, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    return mirror_tile(texture_image(rgb, False))


def seam_step(tex) -> tuple[float, float]:
    """Mean absolute step between neighbouring pixels of a texture repeated by wrapping: (across the tile
    border, inside the tile), both directions pooled. A seamless tile has a border step no larger than the
    inside one; a photo wrapped as it is has a larger one where its opposite edges differ."""
    t = np.asarray(tex, np.float64)
    border = np.concatenate([np.abs(t[:, 0] - t[:, -1]), np.abs(t[0, :] - t[-1, :])])
    inside = np.concatenate([np.abs(np.diff(t, axis=1)).ravel(), np.abs(np.diff(t, axis=0)).ravel()])
    return float(border.mean()), float(inside.mean())
