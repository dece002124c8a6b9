"""sRGB -> CIE 1976 L*a*b* exactly as the thesis writes it (SPEC §3; thesis eq. 3.2-3.5).

The constants are the thesis's, not a colour library's: the linearisation of eq. 3.2 (threshold 0.04045),
the sRGB -> XYZ matrix of eq. 3.3, the D65 white ``(0.950456, 1, 1.088754)`` of eq. 3.4 and ``g`` of
eq. 3.5 (threshold 0.008856, linear branch ``7.787 t + 16/116``). TNUD uses only L*, which depends on Y
alone, so :func:`srgb_to_lightness` computes nothing else; for ``uint8`` input it linearises through a
256-entry lookup table.

Input convention: the last axis holds (R, G, B); ``uint8`` values are divided by 255, floating-point
values must already lie in [0, 1].
"""

from __future__ import annotations

import numpy as np

SRGB_THRESHOLD = 0.04045  # eq. 3.2
XYZ_FROM_RGB = np.array(  # eq. 3.3
    [
        [0.412453, 0.357580, 0.180423],
        [0.212671, 0.715160, 0.072169],
        [0.019334, 0.119193, 0.950227],
    ]
)
D65_WHITE = np.array([0.950456, 1.0, 1.088754])  # eq. 3.4, (X_r, Y_r, Z_r)
G_THRESHOLD = 0.008856  # eq. 3.5
G_SLOPE = 7.787  # eq. 3.5
G_OFFSET = 16.0 / 116.0  # eq. 3.5

_DTYPES = (np.float32, np.float64)


def _linearise(a):
    """Eq. 3.2 on an array of non-linear sRGB values in [0, 1] (float64 in, float64 out)."""
    return np.where(a <= SRGB_THRESHOLD, a / 12.92, ((a + 0.055) / 1.055) ** 2.4)


# eq. 3.2 for every uint8 value
_LINEAR_LUT = _linearise(np.arange(256, dtype=np.float64) / 255.0)


def cbrt_nonnegative(x, out=None):
    """Cube root of a float32 or float64 array of values >= 0, into ``out`` if given (same shape and
    dtype; may be ``x``).

    ``np.cbrt`` is vectorised only on CPUs with AVX-512; elsewhere it calls libm per element (measured
    on an AVX2 AMD EPYC: 43 ms for a 1080p float32 image, 7x the rest of the L* conversion). This takes
    ``cv2.pow(x, 1/3)`` (vectorised on any x86 CPU: 2 ms there) and one Newton step,
    ``y <- (2 y + x / y^2) / 3``, which brings its relative error (7e-7 in float32) to the dtype's
    rounding: within 2 ulp of the exact root in float32 and 4 ulp in float64 for normal numbers, exact
    at 0 (tested against ``np.cbrt`` in float64)."""
    import cv2

    x = np.ascontiguousarray(x)
    if out is None:
        out = np.empty_like(x)
    flat_x, flat_out = x.reshape(-1), out.reshape(-1)
    if not np.shares_memory(flat_out, out):
        raise ValueError("cbrt_nonnegative needs a contiguous out array")
    if flat_x.size == 0:
        return out
    if np.shares_memory(flat_x, flat_out):  # in place: keep x for the Newton step
        flat_x = flat_x.copy()
    t = flat_out.dtype.type
    cv2.pow(flat_x, 1.0 / 3.0, dst=flat_out)
    sq = np.multiply(flat_out, flat_out)
    # + the smallest normal number: x / y^2 is then 0 (not 0/0) where x = 0, and unchanged in the
    # dtype's precision wherever x is a normal number (y^2 > 2^24 tiny there)
    sq += np.finfo(t).tiny
    np.divide(flat_x, sq, out=sq)
    flat_out *= t(2.0)
    flat_out += sq
    flat_out *= t(1.0 / 3.0)
    return out


def _g(t):
    """Eq. 3.5, elementwise, in t's dtype."""
    t = np.asarray(t)
    return np.where(t > G_THRESHOLD, cbrt_nonnegative(t), t * t.dtype.type(G_SLOPE) + t.dtype.type(G_OFFSET))


def _check(rgb, dtype, name="rgb"):
    rgb = np.asarray(rgb)
    if rgb.ndim < 1 or rgb.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3) with (R, G, B) on the last axis, got shape {rgb.shape}")
    if rgb.dtype != np.uint8 and rgb.dtype not in _DTYPES:
        raise ValueError(f"{name} must be uint8 (0..255) or float32/float64 in [0, 1], got dtype {rgb.dtype}")
    if rgb.dtype in _DTYPES and rgb.size and not (np.nanmin(rgb) >= 0.0 and np.nanmax(rgb) <= 1.0):
        raise ValueError(
            f"{name} is floating point, so it must lie in [0, 1] (divide uint8 data by 255), "
            f"got values in [{np.nanmin(rgb)}, {np.nanmax(rgb)}]"
        )
    dtype = np.dtype(dtype)
    if dtype not in _DTYPES:
        raise ValueError(f"dtype must be one of ['float32', 'float64'], got {dtype}")
    return rgb, dtype


def srgb_to_lab(rgb, dtype=np.float32):
    """Convert sRGB to CIE 1976 L*a*b* with the thesis's constants (eq. 3.2-3.5).

    Parameters
    ----------
    rgb : (..., 3) uint8 or float array
        Non-linear sRGB. ``uint8`` is read as value / 255; float32/float64 must lie in [0, 1].
    dtype : {np.float32, np.float64}, optional
        Output dtype. The arithmetic is done in float64 either way.

    Returns
    -------
    lab : (..., 3) array of ``dtype``
        L* in [0, 100], a*, b* (D65 white ``(0.950456, 1, 1.088754)``).

    Raises
    ------
    ValueError
        If the last axis is not 3, the dtype is neither uint8 nor float, float values leave [0, 1],
        or ``dtype`` is not a float dtype.

    References
    ----------
    .. [1] Bekhti, thesis §3.3.1, eq. 3.2-3.5; Vu and Chandler (2011).

    Examples
    --------
    >>> srgb_to_lab(np.array([255, 255, 255], np.uint8)).round(6)  # the white is eq. 3.3's row sums
    array([100.,   0.,   0.], dtype=float32)
    """
    rgb, dtype = _check(rgb, dtype)
    if rgb.dtype == np.uint8:
        lin = _LINEAR_LUT[rgb]
    else:
        lin = _linearise(rgb.astype(np.float64))
    xyz = lin @ XYZ_FROM_RGB.T
    f = _g(xyz / D65_WHITE)
    fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
    lab = np.stack([116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)], axis=-1)
    return lab.astype(dtype, copy=False)


def srgb_to_lightness(rgb, dtype=np.float32):
    """CIE L* of sRGB pixels (eq. 3.2-3.5), computing only what L* needs (Y).

    L* = 116 g(Y / Y_r) - 16 with Y_r = 1; below the threshold this is ``116 (7.787 Y + 16/116) - 16``.

    Parameters
    ----------
    rgb : (..., 3) uint8 or float array
        Non-linear sRGB. ``uint8`` is read as value / 255 (linearised through a 256-entry table);
        float32/float64 must lie in [0, 1].
    dtype : {np.float32, np.float64}, optional
        Output dtype, also the working precision (float32 by default: fast, about 1e-5 absolute).

    Returns
    -------
    L : (...) array of ``dtype``
        Lightness in [0, 100].

    Raises
    ------
    ValueError
        As :func:`srgb_to_lab`.

    Examples
    --------
    >>> float(srgb_to_lightness(np.array([0.5, 0.5, 0.5]), dtype=np.float64))  # doctest: +ELLIPSIS
    53.38...
    """
    rgb, dtype = _check(rgb, dtype)
    shape = rgb.shape[:-1]
    if rgb.dtype == np.uint8 and 0 < rgb.size // 3 < 2**31 - 1:
        return _lightness_uint8(rgb, dtype).reshape(shape)
    if rgb.dtype == np.uint8:
        Y = (_LINEAR_LUT[rgb] @ XYZ_FROM_RGB[1]).astype(dtype, copy=False)
    else:
        Y = (_linearise(rgb.astype(np.float64)) @ XYZ_FROM_RGB[1]).astype(dtype, copy=False)
    Y = np.asarray(Y, dtype=dtype)
    out = np.empty_like(Y)
    _lightness_from_y(Y.reshape(-1), out.reshape(-1))
    return out


_CHUNK = 1 << 16  # pixels per chunk of the uint8 path: its float intermediates stay in cache
_CUBE = 116.0**3
# eq. 3.2 per channel, weighted by the Y row of eq. 3.3 and by 116^3, for cv2.LUT: cbrt of the sum of
# the three is 116 g(Y) on the cube-root branch of eq. 3.5 (the constant factor costs no pass over the image)
_Y116_LUTS = {
    dt: tuple(
        np.ascontiguousarray((_LINEAR_LUT * XYZ_FROM_RGB[1][c] * _CUBE).astype(dt)).reshape(1, 256) for c in range(3)
    )
    for dt in _DTYPES
}


def _lightness_uint8(rgb, dtype):
    """L* of uint8 sRGB, flat (n,) of ``dtype``: per chunk of pixels, three 256-entry tables (one per
    channel, cv2.LUT), their sum ``116^3 Y``, its cube root and the linear branch where it applies.
    The chunk buffers are allocated once per call and reused."""
    import cv2

    flat = np.ascontiguousarray(rgb).reshape(-1, 1, 3)
    n = flat.shape[0]
    out = np.empty(n, dtype)
    lut_r, lut_g, lut_b = _Y116_LUTS[dtype.type]
    t = dtype.type
    low_cut = t(G_THRESHOLD * _CUBE)
    size = 0
    for a in range(0, n, _CHUNK):
        k = min(_CHUNK, n - a)
        if k != size:  # the first chunk, and a shorter last one
            size = k
            planes = [np.empty((k, 1), np.uint8) for _ in range(3)]
            Y, tmp = np.empty((k, 1), dtype), np.empty((k, 1), dtype)
        r, g, b = cv2.split(flat[a : a + k], planes)
        cv2.LUT(r, lut_r, dst=Y)
        cv2.add(Y, cv2.LUT(g, lut_g, dst=tmp), dst=Y)
        cv2.add(Y, cv2.LUT(b, lut_b, dst=tmp), dst=Y)  # 116^3 Y
        y = Y.reshape(-1)
        o = out[a : a + k]
        cbrt_nonnegative(y, out=o)
        o -= t(16.0)
        if y.min() <= low_cut:
            low = y <= low_cut
            y_low = y[low].astype(np.float64) / _CUBE
            o[low] = ((y_low * G_SLOPE + G_OFFSET) * 116.0 - 16.0).astype(dtype)
    return out


def _lightness_from_y(Y, out):
    """L* = 116 g(Y / Y_r) - 16 with Y_r = 1 (eq. 3.4-3.5), written into ``out`` (1-D, Y's dtype)."""
    t = Y.dtype.type
    cbrt_nonnegative(Y, out=out)
    out *= t(116.0)
    out -= t(16.0)
    low = Y <= t(G_THRESHOLD)
    if np.any(low):
        out[low] = (Y[low] * t(G_SLOPE) + t(G_OFFSET)) * t(116.0) - t(16.0)
