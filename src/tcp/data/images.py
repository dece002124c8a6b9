"""Reading image files, the one way every path does it: the size a file declares is checked before it is decoded.

``tcp predict`` (images, folders, run logs, bags), the data sets, serving (:mod:`tcp.online.serving`) and the
simulator's texture photos (:mod:`tcp.sim.photos`) all decode images here. A file is read as data:

* Only PNG and JPEG are read (what run logs and bags hold and what serving accepts). Any other format
  OpenCV would decode (BMP, TIFF, WebP, PPM, JPEG 2000, OpenEXR, ...) is refused by its first bytes, so its
  header never reaches a decoder this module does not check.
* The width and height the file declares (:func:`image_size`: PNG's IHDR chunk, JPEG's first
  start-of-frame segment) are checked before anything is decoded: against the expected size when the
  caller knows it, and always against :func:`pixel_limit` (:data:`MAX_IMAGE_PIXELS`, 40 MP, or
  ``$TCP_MAX_IMAGE_PIXELS``), so a small file claiming a huge image costs nothing.
* Every decoding failure (OpenCV returning nothing, a ``cv2.error``, a decoded size that differs from the
  header's) is an :class:`~tcp.core.errors.InputError` naming the file: the error a folder run skips and
  counts.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tcp.core.errors import InputError
from tcp.core.limits import MAX_IMAGE_PIXELS, PIXEL_LIMIT_ENV, positive_int_from_env

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # start-of-frame markers (not DHT, JPG, DAC)
_JPEG_STANDALONE = frozenset(range(0xD0, 0xDA)) | {0x01}  # RSTn, SOI, EOI, TEM: no length field


def pixel_limit() -> int:
    """The pixel limit in force: ``$TCP_MAX_IMAGE_PIXELS`` (a positive integer) if set, else :data:`MAX_IMAGE_PIXELS`.

    Raises
    ------
    ConfigError
        The variable is set to anything but a positive integer.
    """
    return positive_int_from_env(PIXEL_LIMIT_ENV, MAX_IMAGE_PIXELS, "pixels")


def image_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` that a PNG or JPEG file declares in its header, without decoding it.

    PNG: the IHDR chunk, which must come first. JPEG: the first start-of-frame segment (SOF0..SOF15, not
    DHT/DAC) before the first scan.

    Parameters
    ----------
    data : bytes
        The start of the file (a PNG's first 24 bytes; a JPEG's segments up to its frame header).

    Returns
    -------
    (int, int) or None
        None when ``data`` is neither a PNG nor a JPEG, or its header is truncated or malformed.

    Examples
    --------
    >>> import struct
    >>> image_size(PNG_SIGNATURE + struct.pack(">I4sII", 13, b"IHDR", 640, 480))
    (640, 480)
    >>> image_size(b"GIF89a") is None
    True
    """
    data = bytes(data)
    if data.startswith(PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if not data.startswith(b"\xff\xd8"):
        return None
    return _jpeg_frame_size(data)


def _jpeg_frame_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` of a JPEG's first start-of-frame segment, walking the segments after SOI."""
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if length < 2:
            return None
        if marker in _JPEG_SOF:
            if length < 7 or i + 9 > len(data):
                return None
            height = int.from_bytes(data[i + 5 : i + 7], "big")
            width = int.from_bytes(data[i + 7 : i + 9], "big")
            return width, height
        if marker == 0xDA:  # a scan before any frame header
            return None
        i += 2 + length
    return None


def check_pixels(size: tuple[int, int], where, max_pixels: int | None = None) -> None:
    """InputError naming ``where`` unless ``size`` ``(width, height)`` is non-empty and at most ``max_pixels``
    (default :func:`pixel_limit`)."""
    width, height = size
    limit = pixel_limit() if max_pixels is None else int(max_pixels)
    if width * height > limit or width == 0 or height == 0:
        raise InputError(
            where,
            f"wrong image size: the image is {width} x {height} pixels; at most {limit} "
            "pixels (and none empty) are decoded",
        )


def decode_declared(data: bytes, size: tuple[int, int], where, described: str | None = None) -> np.ndarray:
    """RGB uint8 (H, W, 3) of encoded image bytes whose header declared ``size`` ``(width, height)`` (already
    checked); InputError naming ``where`` when they do not decode, whatever the decoder's failure, or decode
    to another size (a JPEG turned by its EXIF orientation, width and height swapped, is that size).
    ``described`` says what the bytes are in the message (default ``"<n> bytes"``)."""
    width, height = size
    described = f"{len(data)} bytes" if described is None else described
    try:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as e:
        detail = str(e).strip().splitlines()[-1] if str(e).strip() else "OpenCV error"
        raise InputError(where, f"cannot decode image: {described} that OpenCV refuses ({detail})") from None
    if img is None:
        raise InputError(where, f"cannot decode image: {described} that are not a JPEG or PNG file")
    if img.shape[:2] not in ((height, width), (width, height)):
        raise InputError(
            where,
            f"cannot decode image: its header declares {width} x {height} pixels but it decodes to "
            f"{img.shape[1]} x {img.shape[0]}",
        )
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_image_bytes(data: bytes, where, max_pixels: int | None = None) -> np.ndarray:
    """RGB uint8 (H, W, 3) of a PNG or JPEG file's bytes: header first (:func:`image_size`, :func:`check_pixels`),
    then :func:`decode_declared`. InputError naming ``where`` for anything else."""
    size = image_size(data)
    if size is None:
        raise InputError(
            where, f"cannot decode image (expected a JPEG or PNG file; its {len(data)} bytes start with neither header)"
        )
    check_pixels(size, where, max_pixels)
    return decode_declared(data, size, where)


def read_image_file(path, where=None, max_pixels: int | None = None) -> np.ndarray:
    """RGB uint8 (H, W, 3) of a PNG or JPEG file, its declared size checked before it is decoded.

    Parameters
    ----------
    path : path-like
    where : str, optional
        How errors name the file (default the path).
    max_pixels : int, optional
        Default :func:`pixel_limit`.

    Raises
    ------
    InputError
        The file is missing or unreadable, not a PNG or JPEG, declares more than ``max_pixels`` pixels (or
        none), or does not decode (any decoder failure).
    """
    path = Path(path)
    where = str(path) if where is None else where
    if not path.is_file():
        raise InputError(where, "image file not found")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(where, f"cannot read the image: {e.strerror or e}") from None
    return decode_image_bytes(data, where, max_pixels)
