"""SFTA, segmentation-based fractal texture analysis (SPEC §5; thesis §3.3.3; Costa, Humpire-Mamani and
Traina 2012), as small pure functions (numpy only; the thresholds are :mod:`tcp.stages.otsu`'s)::

    histogram ─┬─ multiotsu_thresholds ─ +1 ─┐
               └─ recursive_otsu_levels ─────┴─ levels ─ binary_decomposition ─ border_image
                                                         ─ box_counts / box_counting_dimension ─ features

:func:`sfta_features` composes them; its hot path does the same arithmetic on bit-packed planes (one bit
per binary image, so the 16 images of the thesis variant are one uint16 plane): the binary
decomposition is one table look-up per pixel, the 8-neighbour erosion is four ANDs of shifted planes,
the box occupancy is repeated 2x2 OR-pooling and each count is a 256-bin bincount of byte codes.
``tests/test_sfta.py`` checks that the packed path equals the composition of the public functions.
The descriptor stage that applies it to ROI patches is :class:`tcp.stages.descriptor.Sfta`.
"""

from __future__ import annotations

import numpy as np

from tcp.stages.otsu import N_BINS, _check_n_thresholds, gray_histogram, multiotsu_thresholds, recursive_otsu_levels

VARIANTS = ("thesis", "authors")
THRESHOLDS = ("multiotsu", "recursive")
# bit b of byte value v, as a (256, 8) table: turns a histogram of byte codes into per-bit counts
_BIT_TABLE = ((np.arange(256)[:, None] >> np.arange(8)[None, :]) & 1).astype(np.int64)


def _check_options(variant, thresholds):
    if variant not in VARIANTS:
        raise ValueError(f"SFTA variant {variant!r} is unknown; allowed values: {list(VARIANTS)}")
    if thresholds not in THRESHOLDS:
        raise ValueError(f"SFTA thresholds {thresholds!r} is unknown; allowed values: {list(THRESHOLDS)}")
    if variant == "authors" and thresholds != "recursive":
        raise ValueError(
            "SFTA variant 'authors' reproduces the authors' code, which computes its thresholds by recursive Otsu: "
            f"it needs thresholds='recursive' (descriptor.thresholds=recursive), got thresholds={thresholds!r}; "
            "allowed combinations: thesis+multiotsu, thesis+recursive, authors+recursive"
        )


def _check_patch(patch):
    if not isinstance(patch, np.ndarray) or patch.dtype != np.uint8 or patch.ndim != 2:
        got = f"shape {patch.shape} and dtype {patch.dtype}" if isinstance(patch, np.ndarray) else type(patch).__name__
        raise ValueError(f"SFTA expects one gray patch of shape (h, w) and dtype uint8, got {got}")
    if patch.shape[0] < 1 or patch.shape[1] < 1:
        raise ValueError(f"SFTA expects a non-empty patch, got shape {patch.shape}")
    return patch


# ---- binary decomposition -----------------------------------------------------------------------


def level_cuts(levels):
    """Gray cut values of levels, as the authors' code compares them.

    A pixel is at or above level L when ``I > cut(L)`` with ``cut(L) = (L / 256) * 255`` (their
    ``im2bw(I, L / 256)`` and ``I > (L / 256) * range``). For an integer L in 1..256 this is exactly
    ``I >= L``; an unreached recursive slot (L = 0) gives ``I > 0``.

    Parameters
    ----------
    levels : (n,) array_like of float

    Returns
    -------
    cuts : (n,) float64 ndarray
    """
    return (np.asarray(levels, dtype=np.float64) / N_BINS) * 255.0


def _membership_table(levels, variant):
    """(m, 256) bool: whether gray g is in binary image i (singles, then bands, then for the thesis the
    last single again)."""
    cuts = level_cuts(levels)
    g = np.arange(N_BINS, dtype=np.float64)[None, :]
    above = g > cuts[:, None]
    bands = above[:-1] & (g < cuts[1:, None])
    parts = [above, bands]
    if variant == "thesis":
        parts.append(above[-1:])
    return np.concatenate(parts, axis=0)


def binary_decomposition(patch, levels, variant="thesis"):
    """Two-threshold binary decomposition (thesis eq. 3.11; SPEC §5): singles first, then bands.

    Parameters
    ----------
    patch : (h, w) uint8 ndarray
    levels : (n,) array_like of float
        Ascending levels: ``multiotsu_thresholds(...) + 1`` or ``recursive_otsu_levels(...)``.
    variant : {'thesis', 'authors'}
        ``'authors'``: the n singles ``I >= level_i`` and the n - 1 bands ``level_i <= I < level_{i+1}``
        (2n - 1 images). ``'thesis'`` adds the band ``level_n <= I <= 255``, the last single again
        (2n images). Comparisons are the authors' (:func:`level_cuts`).

    Returns
    -------
    images : (m, h, w) bool ndarray
    """
    _check_patch(patch)
    if variant not in VARIANTS:
        raise ValueError(f"SFTA variant {variant!r} is unknown; allowed values: {list(VARIANTS)}")
    table = _membership_table(levels, variant)
    return table[:, patch]


# ---- borders and box counting -------------------------------------------------------------------


def _erode3x3(x, fill):
    """3x3 erosion (AND over the 8-neighbourhood and the pixel) of the last two axes of a bool or
    unsigned-int bit-plane array, with pixels outside counting as ``fill`` (all ones)."""
    pad = [(0, 0)] * (x.ndim - 2) + [(1, 1), (1, 1)]
    p = np.pad(x, pad, constant_values=fill)
    rows = p[..., :-2, :] & p[..., 1:-1, :] & p[..., 2:, :]
    return rows[..., :-2] & rows[..., 1:-1] & rows[..., 2:]


def border_image(binary):
    """Border image of a binary image (thesis eq. 3.12).

    A pixel is a border pixel when it is 1 and at least one of its 8 neighbours is 0; pixels outside
    the patch count as 1, so the patch's own edge is not a border.

    Parameters
    ----------
    binary : (..., h, w) bool ndarray
        One binary image or a stack of them (the last two axes are the image).

    Returns
    -------
    border : (..., h, w) bool ndarray

    Examples
    --------
    >>> b = np.ones((4, 4), bool); b[1, 1] = False
    >>> border_image(b).astype(int)
    array([[1, 1, 1, 0],
           [1, 0, 1, 0],
           [1, 1, 1, 0],
           [0, 0, 0, 0]])
    """
    b = np.asarray(binary)
    if b.ndim < 2:
        raise ValueError(f"border_image expects a binary image of shape (..., h, w), got shape {b.shape}")
    b = b.astype(bool, copy=False)
    return b & ~_erode3x3(b, True)


def _dyadic_side(h, w):
    """N = 2**ceil(log2(max(h, w))) and the number of box sizes N, N/2, ..., 1."""
    levels = max(int(max(h, w)) - 1, 0).bit_length()  # ceil(log2(max(h, w))), exact for ints
    return 1 << levels, levels + 1


def box_counts(border):
    """Box counts of a binary image on the dyadic grid (thesis eq. 3.13; the authors' ``hausDim``).

    The image is padded with zeros at the bottom and right to a square of side
    ``N = 2**ceil(log2(max(h, w)))``; for box sizes ``s = 1, 2, 4, ..., N`` on a grid from the top-left
    corner, ``N(s)`` is the number of boxes holding at least one nonzero pixel. Computed by repeated
    2x2 max-pooling, O(N**2) in all.

    Parameters
    ----------
    border : (h, w) bool ndarray

    Returns
    -------
    sizes : (L,) int64 ndarray
        ``1, 2, 4, ..., N``.
    counts : (L,) int64 ndarray
        ``N(s)`` for each size.
    """
    b = np.asarray(border)
    if b.ndim != 2 or b.shape[0] < 1 or b.shape[1] < 1:
        raise ValueError(f"box_counts expects a non-empty 2-D binary image, got shape {b.shape}")
    x = b.astype(bool, copy=False)
    _, n_sizes = _dyadic_side(*x.shape)
    counts = np.empty(n_sizes, dtype=np.int64)
    counts[0] = np.count_nonzero(x)
    for k in range(1, n_sizes):
        x = _pool2x2(x)
        counts[k] = np.count_nonzero(x)
    return 1 << np.arange(n_sizes, dtype=np.int64), counts


def _pool2x2(x):
    """OR over 2x2 blocks of the last two axes (zero-padding odd sides at the bottom/right)."""
    h, w = x.shape[-2:]
    if h % 2 or w % 2:
        x = np.pad(x, [(0, 0)] * (x.ndim - 2) + [(0, h % 2), (0, w % 2)])
    x = x[..., 0::2, :] | x[..., 1::2, :]
    return x[..., 0::2] | x[..., 1::2]


def _fractal_slopes(counts):
    """OLS slopes of log N(s) against log(1/s) for rows of box counts (m, L) with sizes 1, 2, ..., 2**(L-1);
    0 where the image is empty or there is a single size."""
    counts = np.asarray(counts, dtype=np.float64)
    m, n_sizes = counts.shape
    out = np.zeros(m, dtype=np.float64)
    ok = counts[:, 0] > 0
    if n_sizes < 2 or not ok.any():
        return out
    x = np.log(1.0 / (2.0 ** np.arange(n_sizes)))
    xc = x - x.mean()
    y = np.log(counts[ok])
    out[ok] = ((y - y.mean(axis=1, keepdims=True)) @ xc) / (xc @ xc)
    return out


def box_counting_dimension(border):
    """Box-counting (Minkowski-Bouligand) dimension of a binary image, as in SFTA.

    The slope of the ordinary least-squares line through all points ``(log(1/s), log N(s))`` of
    :func:`box_counts`. An empty image (no nonzero pixel, where the authors' code returns NaN) and a
    1x1 image (a single box size) give 0.

    Parameters
    ----------
    border : (h, w) bool ndarray

    Returns
    -------
    float

    Examples
    --------
    >>> box_counting_dimension(np.ones((8, 8), bool))
    2.0
    """
    _, counts = box_counts(border)
    return float(_fractal_slopes(counts[None, :])[0])


# ---- the SFTA vector ----------------------------------------------------------------------------


def sfta_dim(n_thresholds=8, variant="thesis"):
    """Length of the SFTA vector: 2n (thesis) or 3 (2n - 1) = 6n - 3 (authors)."""
    n = _check_n_thresholds(n_thresholds)
    if variant not in VARIANTS:
        raise ValueError(f"SFTA variant {variant!r} is unknown; allowed values: {list(VARIANTS)}")
    return 2 * n if variant == "thesis" else 3 * (2 * n - 1)


def sfta_feature_names(n_thresholds=8, variant="thesis"):
    """Names of the SFTA features, in order.

    Binary images are named ``single{i}`` (``I >= level_i``) and ``band{i}`` (``level_i <= I <
    level_{i+1}``; for the thesis variant ``band{n}`` is ``level_n <= I <= 255``). The thesis variant has
    ``sfta_fd_<image>``; the authors' has ``sfta_<image>_fd``, ``_mean``, ``_area`` image by image.
    """
    n = _check_n_thresholds(n_thresholds)
    dim = sfta_dim(n, variant)
    images = [f"single{i}" for i in range(1, n + 1)] + [f"band{i}" for i in range(1, n)]
    if variant == "thesis":
        names = [f"sfta_fd_{im}" for im in images + [f"band{n}"]]
    else:
        names = [f"sfta_{im}_{q}" for im in images for q in ("fd", "mean", "area")]
    assert len(names) == dim
    return names


def sfta_levels(patch, n_thresholds=8, thresholds="multiotsu"):
    """The n threshold levels of a patch (level L: the binary single is ``I >= L``).

    ``'multiotsu'``: ``multiotsu_thresholds(hist) + 1`` (integers 1..255). ``'recursive'``:
    ``recursive_otsu_levels(hist)``.
    """
    _check_patch(patch)
    if thresholds not in THRESHOLDS:
        raise ValueError(f"SFTA thresholds {thresholds!r} is unknown; allowed values: {list(THRESHOLDS)}")
    hist = gray_histogram(patch)
    if thresholds == "multiotsu":
        return (multiotsu_thresholds(hist, n_thresholds) + 1).astype(np.float64)
    return recursive_otsu_levels(hist, n_thresholds)


def _pack_table(table):
    """Pack a (m, 256) membership table into per-gray words: returns (W, 256) little-endian unsigned
    words (bit i % bits of word i // bits is image i) with the smallest word that holds m bits, uint64
    words side by side beyond 64 images."""
    m = table.shape[0]
    n_bytes = next((b for b in (1, 2, 4, 8) if 8 * b >= m), 8)
    n_words = -(-m // (8 * n_bytes))
    packed = np.packbits(table, axis=0, bitorder="little")  # (ceil(m / 8), 256): byte j holds images 8j..8j+7
    packed = np.pad(packed, ((0, n_words * n_bytes - packed.shape[0]), (0, 0)))
    words = np.ascontiguousarray(packed.T).view(f"<u{n_bytes}")  # (256, W)
    return np.ascontiguousarray(words.T)


def _per_bit_counts(x, m, weights=None):
    """For bit-packed planes x (W, ...), the number of cells (or the sum of ``weights`` over cells) with
    each of the first m bits set."""
    n_words = x.shape[0]
    xb = x.reshape(n_words, -1).view(np.uint8)  # little-endian words: byte j holds bits 8j..8j+7
    n_bytes = x.dtype.itemsize
    rows = []
    for w in range(n_words):
        for j in range(n_bytes):
            hist = np.bincount(xb[w, j::n_bytes], weights=weights, minlength=256)
            rows.append(hist @ _BIT_TABLE)
    return np.concatenate(rows)[:m]


def _sfta_packed(patch, levels, variant):
    """SFTA of one patch on bit-packed planes. Returns (features, number of empty border images)."""
    table = _membership_table(levels, variant)  # (m, 256)
    m = table.shape[0]
    words = _pack_table(table)  # (W, 256)
    planes = np.stack([np.take(wd, patch) for wd in words])  # (W, h, w): the m binary images
    border = planes & ~_erode3x3(planes, np.iinfo(planes.dtype).max)
    _, n_sizes = _dyadic_side(*patch.shape)
    counts = np.empty((m, n_sizes), dtype=np.int64)
    counts[:, 0] = _per_bit_counts(border, m)
    x = border
    for k in range(1, n_sizes):
        x = _pool2x2(x)
        counts[:, k] = _per_bit_counts(x, m)
    fd = _fractal_slopes(counts)
    n_empty = int(np.count_nonzero(counts[:, 0] == 0))
    if variant == "thesis":
        return fd, n_empty
    area = counts[:, 0].astype(np.float64)
    gray_sum = _per_bit_counts(border, m, weights=patch.ravel().astype(np.float64))
    mean = np.zeros(m, dtype=np.float64)
    np.divide(gray_sum, area, out=mean, where=area > 0)
    return np.stack([fd, mean, area], axis=1).ravel(), n_empty


def _sfta_with_notes(patch, n_thresholds, variant, thresholds):
    _check_options(variant, thresholds)
    n = _check_n_thresholds(n_thresholds)
    _check_patch(patch)
    levels = sfta_levels(patch, n, thresholds)
    return _sfta_packed(patch, levels, variant)


def sfta_features(patch, n_thresholds=8, variant="thesis", thresholds="multiotsu"):
    """Segmentation-based fractal texture analysis (SFTA) of one gray patch (SPEC §5).

    The patch is split into binary images at ``n_thresholds`` levels (:func:`sfta_levels`,
    :func:`binary_decomposition`); each binary image gives its border image (:func:`border_image`) and
    the border's box-counting dimension (:func:`box_counting_dimension`).

    Parameters
    ----------
    patch : (h, w) uint8 ndarray
        Gray values 0..255, no preprocessing.
    n_thresholds : int, optional
        Number of thresholds n (thesis: 8), 1..255.
    variant : {'thesis', 'authors'}, optional
        ``'thesis'``: the fractal dimension of 2n binary images (x has 2n values).
        ``'authors'``: the SFTA authors' code, [FD, mean gray of the patch over the border pixels,
        number of border pixels] for each of 2n - 1 binary images, image by image (6n - 3 values).
    thresholds : {'multiotsu', 'recursive'}, optional
        ``'multiotsu'`` (:func:`multiotsu_thresholds`, the thesis's multilevel Otsu) or ``'recursive'``
        (:func:`recursive_otsu_levels`, the authors' code). ``variant='authors'`` requires
        ``'recursive'``.

    Returns
    -------
    x : (d,) float64 ndarray
        Ordered as :func:`sfta_feature_names`. A binary image whose border image is empty gets FD 0 and
        mean gray 0 (the authors' code gives NaN there).

    References
    ----------
    .. [1] Costa, A. F., Humpire-Mamani, G. and Traina, A. J. M., "An Efficient Algorithm for Fractal
           Analysis of Textures", SIBGRAPI 2012, pp. 39-46.
    .. [2] Bekhti, M. A., "Traversability Cost Prediction of Outdoor Terrains for Mobile Robot Using
           Image Features", Shizuoka University, §3.3.3.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> sfta_features(rng.integers(0, 256, (32, 32), dtype=np.uint8)).shape
    (16,)
    """
    return _sfta_with_notes(patch, n_thresholds, variant, thresholds)[0]
