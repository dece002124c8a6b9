"""The contrast-distance map of TNUD (SPEC §3, thesis eq. 3.6-3.8, §3.3.1): pure kernels, arrays in, arrays out.

The global contrast of a lightness plane (:func:`global_contrast`, eq. 3.6), the block contrast at every
pixel (:func:`block_contrast`, eq. 3.7) and their distance (:func:`contrast_distance_map`, eq. 3.8); the
L* pyramid (:func:`lightness_pyramid`, or the thesis's order: :func:`rgb_lightness_pyramid`) and the
refined map, each level's CD map upscaled to full resolution and fused with max (:func:`fuse_cd_levels`,
:func:`refined_cd_map`), computed over a pixel box only where a ROI needs no more (``region``).
:class:`tcp.stages.tnud.ContrastDistanceTnud` counts the refined map's pixels above its gate in the ROIs.

Pixel convention (as OpenCV and the calibration): pixel (row i, column j) has its centre at the image
point (u, v) = (j, i). Maps are indexed [row, column].
"""

from __future__ import annotations

import cv2
import numpy as np

from tcp.robot.color import srgb_to_lightness


def _check_plane(L, name="L"):
    L = np.asarray(L)
    if L.ndim != 2 or L.shape[0] == 0 or L.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty 2-D lightness plane (H, W), got shape {L.shape}")
    if L.dtype not in (np.float32, np.float64):
        raise ValueError(f"{name} must be float32 or float64 (L* in [0, 100]), got dtype {L.dtype}")
    return np.ascontiguousarray(L)


def _check_block(block):
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 2:
        raise ValueError(f"block must be an integer >= 2 (pixels), got {block!r}")
    return int(block)


def _mean_std(L):
    """Mean and population standard deviation of a plane (OpenCV, float64 accumulation)."""
    mean, std = cv2.meanStdDev(L)
    return float(mean[0, 0]), float(std[0, 0])


def global_contrast(L):
    """Global lightness contrast of a plane, ``STD(L*) / max(MEAN(L*), 1)`` (thesis eq. 3.6).

    Parameters
    ----------
    L : (H, W) float32 or float64 array
        Lightness plane (the whole image at one pyramid scale).

    Returns
    -------
    float
        Population standard deviation over the larger of the mean and 1.

    Raises
    ------
    ValueError
        If ``L`` is not a non-empty 2-D float plane.

    Examples
    --------
    >>> global_contrast(np.array([[40.0, 60.0]]))
    0.2
    """
    L = _check_plane(L)
    mean, std = _mean_std(L)
    return std / max(mean, 1.0)


def block_contrast(L, block=16, centre=None):
    """Contrast ``STD(B) / max(MEAN(B), 1)`` of the dense w x w block at every pixel (thesis eq. 3.7).

    The block of pixel (i, j) covers rows ``i - w//2 .. i - w//2 + w - 1`` and the same columns
    (OpenCV's default anchor: ``x - w/2 .. x + w/2 - 1`` for even w), stride 1, with reflect-101 borders
    (``cv2.BORDER_REFLECT_101``: ``dcb|abcd|cba``). Moments come from box filters in float64
    (``cv2.boxFilter``, ``cv2.sqrBoxFilter``) on the plane minus ``centre``, so ``E[L^2] - E[L]^2`` does
    not cancel; the variance is clamped at 0; the standard deviation is the population one.

    Parameters
    ----------
    L : (H, W) float32 or float64 array
        Lightness plane.
    block : int, optional
        Block side w in pixels (>= 2).
    centre : float, optional
        Value subtracted before the moments (default: the plane's mean). Any value gives the same
        answer up to rounding; the plane's (or whole image's) mean gives the least rounding.

    Returns
    -------
    (H, W) array, dtype of ``L``
        C(B) per pixel.

    Raises
    ------
    ValueError
        If ``L`` is not a non-empty 2-D float plane or ``block`` is not an integer >= 2.
    """
    L = _check_plane(L)
    block = _check_block(block)
    if centre is None:
        centre = _mean_std(L)[0]
    # float32 planes are centred in float32 (that rounding is below L*'s own float32 rounding); the
    # box filters sum, square and return in float64 either way
    x = cv2.subtract(L, float(centre)) if L.dtype == np.float32 else L - float(centre)
    box = dict(ddepth=cv2.CV_64F, ksize=(block, block), normalize=True, borderType=cv2.BORDER_REFLECT_101)
    mu = cv2.boxFilter(x, **box)
    var = cv2.sqrBoxFilter(x, **box)  # E[x^2]
    var -= mu * mu
    np.maximum(var, 0.0, out=var)
    np.sqrt(var, out=var)  # now the std
    mu += centre  # now the block mean
    np.maximum(mu, 1.0, out=mu)
    var /= mu
    return var.astype(L.dtype, copy=False)


def contrast_distance_map(L, block=16, global_c=None):
    """Contrast distance ``CD(B) = |C(L*) - C(B)|`` at every pixel of one scale (thesis eq. 3.8).

    Parameters
    ----------
    L : (H, W) float32 or float64 array
        Lightness plane of the whole image at this scale.
    block : int, optional
        Block side w (see :func:`block_contrast` for the block's placement and borders).
    global_c : float, optional
        C(L*) of eq. 3.6; default :func:`global_contrast` of ``L``.

    Returns
    -------
    (H, W) array, dtype of ``L``
    """
    L = _check_plane(L)
    mean, std = _mean_std(L)
    if global_c is None:
        global_c = std / max(mean, 1.0)
    C = block_contrast(L, block, centre=mean)
    return np.abs(C - L.dtype.type(global_c))


def _scaled_size(shape, scale):
    """(width, height) of a pyramid level, as ``cv2.resize(fx=scale)`` would make it (at least 1)."""
    H, W = shape
    return max(1, int(round(W * scale))), max(1, int(round(H * scale)))


def _check_scales(scales):
    try:
        scales = tuple(float(s) for s in scales)
    except TypeError:
        raise ValueError(f"scales must be a sequence of numbers in (0, 1], got {scales!r}") from None
    if not scales or not all(0.0 < s <= 1.0 for s in scales):
        raise ValueError(f"scales must be a non-empty sequence of numbers in (0, 1], got {list(scales)}")
    return scales


def lightness_pyramid(L, scales=(1.0, 0.5, 0.25)):
    """Resize a full-resolution L* plane to each scale (``cv2.INTER_AREA``; scale 1 is ``L`` itself).

    A level whose size divides an earlier level's by an integer (1/4 of 1080p from 1/2) is made from
    that level: the same area average, to float rounding, from a quarter of the pixels.

    Parameters
    ----------
    L : (H, W) float32 or float64 array
    scales : sequence of float in (0, 1]
        Level size ``round(W * s) x round(H * s)``.

    Returns
    -------
    list of 2-D arrays, dtype of ``L``
    """
    L = _check_plane(L)
    scales = _check_scales(scales)
    out = []
    for s in scales:
        out.append(_next_level(L, out, _scaled_size(L.shape, s)))
    return out


def _next_level(L, levels, size):
    """The level of ``size`` (width, height) of plane ``L``, given the levels already made.

    An area average over k x k blocks of a level that is itself an area average of the plane over
    equal square blocks is the plane's area average (to float rounding): it starts from the smallest
    such level, so 1/4 is made from 1/2 and reads a quarter of the pixels.
    """
    if size == (L.shape[1], L.shape[0]):
        return L
    src = L
    for level in levels:
        h, w = level.shape
        if (
            h * w < src.size
            and h % size[1] == 0
            and w % size[0] == 0
            and h // size[1] == w // size[0]
            and L.shape[0] % h == 0
            and L.shape[1] % w == 0
            and L.shape[0] // h == L.shape[1] // w
        ):
            src = level
    return cv2.resize(src, size, interpolation=cv2.INTER_AREA)


def rgb_lightness_pyramid(rgb, scales=(1.0, 0.5, 0.25), dtype=np.float32):
    """The thesis's order: resize the RGB image (``cv2.INTER_AREA``), then convert each level to L*.

    A ``uint8`` image stays ``uint8`` when resized (rounded, as MATLAB's ``imresize`` does).

    Parameters
    ----------
    rgb : (H, W, 3) uint8 or float array in [0, 1]
    scales : sequence of float in (0, 1]
    dtype : {np.float32, np.float64}

    Returns
    -------
    list of 2-D arrays of ``dtype``
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"rgb must be an (H, W, 3) image, got shape {rgb.shape}")
    scales = _check_scales(scales)
    rgb = np.ascontiguousarray(rgb)
    out = []
    for s in scales:
        size = _scaled_size(rgb.shape[:2], s)
        level = rgb if size == (rgb.shape[1], rgb.shape[0]) else cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        out.append(srgb_to_lightness(level, dtype=dtype))
    return out


def _linear_taps(n_src, n_dst, d0, d1):
    """Source indices and weights of ``cv2.resize(INTER_LINEAR)`` for destination indices d0..d1-1.

    OpenCV maps destination pixel d to ``(d + 0.5) * n_src / n_dst - 0.5``, clamped to [0, n_src - 1].
    """
    d = np.arange(d0, d1, dtype=np.float64)
    f = (d + 0.5) * (1.0 / (n_dst / n_src)) - 0.5
    np.clip(f, 0.0, n_src - 1, out=f)
    i0 = np.floor(f).astype(np.intp)
    i1 = np.minimum(i0 + 1, n_src - 1)
    return i0, i1, (f - i0).astype(np.float32)


def _cd_region(level, mean, gc, block, r0, r1, c0, c1):
    """CD map of a whole level, evaluated only on rows r0..r1-1 and columns c0..c1-1 (same values).

    The box filters run on the region plus the block's reach on every side (``w//2`` before, ``w - w//2 - 1``
    after; clipped at the level's border, where reflect-101 then applies exactly as on the whole level),
    so every returned pixel sees exactly the pixels it would see in the whole-level computation.
    """
    H, W = level.shape
    before, after = block // 2, block - block // 2 - 1  # the block of pixel x: x - before .. x + after
    a0, a1 = max(0, r0 - before), min(H, r1 + after)
    b0, b1 = max(0, c0 - before), min(W, c1 + after)
    C = block_contrast(level[a0:a1, b0:b1], block, centre=mean)
    return np.abs(C[r0 - a0 : r1 - a0, c0 - b0 : c1 - b0] - level.dtype.type(gc))


def fuse_cd_levels(levels, shape, block=16, region=None):
    """Refined contrast-distance map: each level's CD map resized to full resolution, fused with max.

    Each level's CD map uses that level's own global contrast (eq. 3.6 over the whole level). Maps are
    upscaled with ``cv2.INTER_LINEAR``.

    Parameters
    ----------
    levels : sequence of 2-D float arrays
        L* planes of the whole image at each scale (e.g. from :func:`lightness_pyramid`).
    shape : (H, W)
        Full resolution.
    block : int, optional
        Block side w, the same at every scale.
    region : (x0, y0, x1, y1), optional
        Half-open pixel box of the full-resolution map to compute (columns x0..x1-1, rows y0..y1-1);
        only the pixels each level needs for it are filtered. The values equal the whole-image map's in
        that box up to float rounding (OpenCV's resize weights are float32), bit for bit where each
        level's size divides the full size by a power of two (1080p at 1/2, 1/4). Default: the whole image.

    Returns
    -------
    (y1 - y0, x1 - x0) float32 array
        The refined map over ``region`` (the whole image by default).
    """
    if len(levels) == 0:
        raise ValueError("levels must hold at least one L* plane")
    levels = [_check_plane(level, "levels[i]") for level in levels]
    return _fuse(levels, [_mean_std(level) for level in levels], shape, _check_block(block), region)


def _fuse(levels, stats, shape, block, region):
    """:func:`fuse_cd_levels` with each level's (mean, std) already computed."""
    H, W = int(shape[0]), int(shape[1])
    if region is None:
        region = (0, 0, W, H)
    else:
        region = tuple(int(v) for v in region)
        x0, y0, x1, y1 = region
        if not (0 <= x0 < x1 <= W and 0 <= y0 < y1 <= H):
            raise ValueError(
                f"region must be (x0, y0, x1, y1) with 0 <= x0 < x1 <= {W}, 0 <= y0 < y1 <= {H}, got {region}"
            )
    out = None
    for level, stat in zip(levels, stats):
        m = _level_cd_map(level, stat, (H, W), block, region)
        out = m if out is None else np.maximum(out, m, out=out)  # m is always a fresh array (or a view of one)
    return out


def _level_cd_map(level, stat, shape, block, region):
    """One level's CD map (eq. 3.8, its own global contrast from ``stat`` = (mean, std)) at full
    resolution ``shape`` over the half-open ``region`` (x0, y0, x1, y1), float32: always a new array
    (or a view of one made here), so the caller may write into it."""
    H, W = shape
    x0, y0, x1, y1 = region
    mean, std = stat
    h, w = level.shape
    gc = std / max(mean, 1.0)
    if (h, w) == (H, W):
        return _cd_region(level, mean, gc, block, y0, y1, x0, x1).astype(np.float32, copy=False)
    if region == (0, 0, W, H):
        cd = _cd_region(level, mean, gc, block, 0, h, 0, w).astype(np.float32, copy=False)
        return cv2.resize(cd, (W, H), interpolation=cv2.INTER_LINEAR)
    return _upscaled_region(level, mean, gc, block, (H, W), region)


def _upscaled_region(level, mean, gc, block, shape, region):
    """One level's CD map, upscaled to ``shape`` (``cv2.INTER_LINEAR``), over the half-open ``region``.

    Only the level pixels whose taps reach the region are filtered. When the full size is an integer
    multiple of the level's (scales 1/2, 1/4 of 1080p), ``cv2.resize`` of that crop by the same integer
    factor reproduces the whole-map resize exactly: every destination pixel maps to the same source
    position (the factor is a power of two, so ``(d + 0.5) / f - 0.5`` is exact) with the same weights,
    and the crop keeps every tap of the region, so no clamping differs. Otherwise the two separable
    passes are done here with OpenCV's taps (:func:`_linear_taps`), to float rounding of OpenCV's.
    """
    H, W = shape
    x0, y0, x1, y1 = region
    h, w = level.shape
    iy0, iy1, wy = _linear_taps(h, H, y0, y1)
    ix0, ix1, wx = _linear_taps(w, W, x0, x1)
    r0, r1, c0, c1 = int(iy0[0]), int(iy1[-1]) + 1, int(ix0[0]), int(ix1[-1]) + 1
    cd = _cd_region(level, mean, gc, block, r0, r1, c0, c1).astype(np.float32, copy=False)
    fy, fx = H // h, W // w
    if fy * h == H and fx * w == W and _is_power_of_two(fy) and _is_power_of_two(fx):
        up = cv2.resize(cd, ((c1 - c0) * fx, (r1 - r0) * fy), interpolation=cv2.INTER_LINEAR)
        return up[y0 - fy * r0 : y1 - fy * r0, x0 - fx * c0 : x1 - fx * c0]
    ix0, ix1, iy0, iy1 = ix0 - c0, ix1 - c0, iy0 - r0, iy1 - r0
    t = cd[:, ix0] * (1.0 - wx) + cd[:, ix1] * wx  # horizontal pass first, as OpenCV
    return t[iy0] * (1.0 - wy)[:, None] + t[iy1] * wy[:, None]


def _is_power_of_two(n):
    return n >= 1 and (n & (n - 1)) == 0


def refined_cd_map(L, block=16, scales=(1.0, 0.5, 0.25), region=None):
    """Refined contrast-distance map of a full-resolution L* plane (thesis §3.3.1, SPEC §3).

    The L* plane is resized to each scale (``cv2.INTER_AREA``), each level's CD map (eq. 3.8, with the
    level's own global contrast) is upscaled to full resolution (``cv2.INTER_LINEAR``) and the maps are
    fused with max. For the thesis's order (resize RGB, then convert) build the levels with
    :func:`rgb_lightness_pyramid` and call :func:`fuse_cd_levels`.

    Parameters
    ----------
    L : (H, W) float32 or float64 array
    block : int, optional
        Block side w at every scale.
    scales : sequence of float in (0, 1], optional
    region : (x0, y0, x1, y1), optional
        Compute only this half-open box (see :func:`fuse_cd_levels`).

    Returns
    -------
    float32 array, (H, W) or the region's shape
    """
    L = _check_plane(L)
    return fuse_cd_levels(lightness_pyramid(L, scales), L.shape, block, region)
