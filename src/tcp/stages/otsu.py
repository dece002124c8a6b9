"""Otsu thresholds of a 256-bin gray histogram, for SFTA's binary decomposition (SPEC §5; thesis §3.3.3).

:func:`gray_histogram` counts a patch's gray values; :func:`multiotsu_thresholds` finds the exact
multi-level Otsu thresholds (Liao et al. 2001, by dynamic programming: the thesis's method) and
:func:`recursive_otsu_levels` reproduces the SFTA authors' recursive Otsu (their ``otsurec``) bit for bit;
:func:`between_class_variance` scores a partition. Pure functions, numpy only; :mod:`tcp.stages.sfta`
turns the thresholds into levels, binary images and the SFTA vector.
"""

from __future__ import annotations

import math

import numpy as np

N_BINS = 256
_MAX_THRESHOLDS = N_BINS - 1


def _check_histogram(hist):
    h = np.asarray(hist)
    if h.shape != (N_BINS,):
        raise ValueError(f"hist must be a 1-D array of {N_BINS} bin counts (bin g counts gray g), got shape {h.shape}")
    h = h.astype(np.float64)
    if not np.all(np.isfinite(h)) or np.any(h < 0):
        raise ValueError("hist must hold finite, non-negative counts")
    return h


def _check_n_thresholds(n_thresholds):
    if isinstance(n_thresholds, bool) or not isinstance(n_thresholds, (int, np.integer)):
        raise ValueError(f"n_thresholds must be an int in 1..{_MAX_THRESHOLDS}, got {n_thresholds!r}")
    if not 1 <= n_thresholds <= _MAX_THRESHOLDS:
        raise ValueError(f"n_thresholds must be in 1..{_MAX_THRESHOLDS} (a 256-bin histogram), got {n_thresholds}")
    return int(n_thresholds)


def gray_histogram(patch):
    """256-bin histogram of a gray uint8 patch.

    Parameters
    ----------
    patch : (h, w) uint8 ndarray

    Returns
    -------
    hist : (256,) int64 ndarray
        ``hist[g]`` is the number of pixels of gray value ``g``.
    """
    return np.bincount(np.asarray(patch, dtype=np.uint8).ravel(), minlength=N_BINS).astype(np.int64)


# 0 on and above the diagonal, -inf below it (i > j is not a class)
_NEG_LOWER = np.where(np.tri(N_BINS, k=-1, dtype=bool), -np.inf, 0.0)


def _class_term_matrix(counts, grays):
    """``T[i, j] = s(i, j)**2 / w(i, j)`` for the class of bins i..j (0 for an empty class; -inf for
    i > j), w the pixel count and s the sum of gray values of the class."""
    n = counts.size
    w0 = np.concatenate(([0.0], np.cumsum(counts)))
    s0 = np.concatenate(([0.0], np.cumsum(counts * grays)))
    w = w0[None, 1:] - w0[:-1, None]
    s = s0[None, 1:] - s0[:-1, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        term = np.where(w > 0, s * s / w, 0.0)
    term += _NEG_LOWER[:n, :n]
    return term


def _multiotsu_dp(counts, grays, n):
    """Lexicographically smallest maximiser of sum_k s_k**2 / w_k over n strictly increasing split
    indices into ``counts`` (the last bin of each class but the last)."""
    m = counts.size
    term = _class_term_matrix(counts, grays)
    # G[k][i]: best sum over bins i..m-1 split into k + 1 classes; -inf where fewer than k + 1 bins remain
    G = np.full((n, m + 1), -np.inf)
    G[0, :m] = term[:, m - 1]
    head = term[:, : m - 1]
    buf = np.empty_like(head)
    for k in range(1, n):
        # column t: the first class ends at bin t, the other k classes cover t + 1..m-1
        np.add(head, G[k - 1, 1:m], out=buf)
        buf.max(axis=1, out=G[k, :m])
    out = np.empty(n, dtype=np.int64)
    start = 0
    for r in range(n):
        value = head[start] + G[n - 1 - r, 1:m]
        t = int(np.argmax(value))  # the first maximum: lexicographically smallest
        out[r] = t
        start = t + 1
    return out


def multiotsu_thresholds(hist, n_thresholds):
    """Exact multi-level Otsu thresholds of a 256-bin histogram, by dynamic programming.

    Finds the ``n_thresholds`` thresholds ``t_1 < ... < t_n`` (gray values 0..254) that maximise
    Otsu's between-class variance ``sum_k w_k (mu_k - mu)**2``; threshold ``t`` splits the gray values
    into ``<= t`` and ``> t``, so class k holds the grays ``t_{k-1} + 1 .. t_k``. Equivalent to
    maximising ``sum_k s_k**2 / w_k`` (w_k pixel count, s_k sum of grays of class k), which is what is
    computed, in float64 on the integer counts. The search is the exact optimum of Liao et al. (2001)
    in O(n * 256**2): a suffix table ``G[k][i]`` (best split of grays i..255 into k + 1 classes) is
    built with one vectorised max over the split point per k, then the thresholds are read off from the
    left.

    Ties are broken towards the lexicographically smallest threshold vector, as
    :func:`skimage.filters.threshold_multiotsu` does (it keeps the first maximum of its lexicographic
    scan). In particular a threshold that falls in a run of empty bins sits at the last occupied gray
    value below the gap. The result equals scikit-image's wherever scikit-image finds the optimum;
    scikit-image 0.26 accumulates its moments in float32 and starts its first moment at ``prob[0]``
    instead of 0, so on a few histograms (about 2 % of random crops of its sample images, 3-4 classes)
    its thresholds have a lower between-class variance than these.

    Parameters
    ----------
    hist : (256,) array_like of non-negative counts
        ``hist[g]`` counts gray value ``g``.
    n_thresholds : int
        Number of thresholds, 1..255 (``n_thresholds + 1`` classes).

    Returns
    -------
    thresholds : (n_thresholds,) int64 ndarray
        Strictly increasing, in 0..254.

    Notes
    -----
    Degenerate histograms (fewer distinct gray values than ``n_thresholds + 1`` classes, where
    scikit-image raises): every distinct value gets its own class, which already reaches the maximum
    (the total variance); the thresholds left over create empty classes and, by the same
    lexicographic rule, take the smallest positions available. Example: grays {10, 200} with three
    thresholds give ``[0, 1, 10]``; a constant patch gives ``[0, 1, ..., n - 1]``. An empty histogram is
    treated the same way (all partitions tie). The result is always ``n_thresholds`` strictly increasing
    values, so the descriptor keeps its dimension.

    References
    ----------
    .. [1] Liao, P-S., Chen, T-S. and Chung, P-C., "A fast algorithm for multilevel thresholding",
           Journal of Information Science and Engineering 17 (5): 713-727, 2001.

    Examples
    --------
    >>> hist = np.zeros(256); hist[[20, 21, 120, 121, 220, 221]] = 100
    >>> multiotsu_thresholds(hist, 2)
    array([ 21, 121])
    """
    counts = _check_histogram(hist)
    n = _check_n_thresholds(n_thresholds)
    grays = np.arange(N_BINS, dtype=np.float64)
    occupied = np.flatnonzero(counts)
    if occupied.size >= n + 1:
        # every class of the optimum is then non-empty, so the thresholds lie in the occupied range:
        # the same float64 values (the cumulative sums only skip zeros), on fewer bins
        lo, hi = int(occupied[0]), int(occupied[-1])
        return _multiotsu_dp(counts[lo : hi + 1], grays[lo : hi + 1], n) + lo
    return _multiotsu_dp(counts, grays, n)


def between_class_variance(hist, levels):
    """Otsu's between-class variance of the partition of a histogram at integer levels.

    Parameters
    ----------
    hist : (256,) array_like of non-negative counts
    levels : (n,) array_like of int
        Class boundaries as levels: class k holds grays ``level_{k-1} <= g < level_k`` (a multi-Otsu
        threshold ``t`` is the level ``t + 1``). Levels outside 0..256 are clipped.

    Returns
    -------
    float
        ``sum_k w_k (mu_k - mu)**2`` with ``w_k`` the class probabilities (0 for an empty histogram).
    """
    counts = _check_histogram(hist)
    total = counts.sum()
    if total == 0:
        return 0.0
    p = counts / total
    g = np.arange(N_BINS, dtype=np.float64)
    mu = float((p * g).sum())
    edges = np.unique(np.clip(np.asarray(levels, dtype=np.int64), 0, N_BINS))
    edges = np.concatenate(([0], edges[(edges > 0) & (edges < N_BINS)], [N_BINS]))
    var = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        w = p[a:b].sum()
        if w > 0:
            var += w * ((p[a:b] * g[a:b]).sum() / w - mu) ** 2
    return float(var)


def _authors_otsu_position(counts):
    """The authors' ``otsu``: 1-based in-slice position of the maximum of sigma_b**2, mean of ties, 0
    if there is no finite maximum. Same float operations in the same order as their MATLAB."""
    with np.errstate(divide="ignore", invalid="ignore"):
        p = counts / counts.sum()
        omega = np.cumsum(p)
        mu = np.cumsum(p * np.arange(1, counts.size + 1, dtype=np.float64))
        mu_t = mu[-1]
        sigma_b_squared = (mu_t * omega - mu) ** 2 / (omega * (1 - omega))
    finite = sigma_b_squared[~np.isnan(sigma_b_squared)]  # MATLAB's max ignores NaN
    if finite.size == 0:
        return 0.0
    maxval = finite.max()
    if not np.isfinite(maxval):
        return 0.0
    return float(np.mean(np.flatnonzero(sigma_b_squared == maxval) + 1.0))


def recursive_otsu_levels(hist, n_thresholds):
    """The SFTA authors' recursive Otsu levels (their ``otsurec``), exactly.

    Bins are 1-based: bin k counts gray k - 1. An Otsu step on the bins ``ceil(lo)..ceil(hi)`` takes
    the 1-based in-slice position k* of the maximum of ``(mu_T omega(k) - mu(k))**2 / (omega(k) (1 -
    omega(k)))`` (mu from the in-slice index); tied maxima give the *mean* of their positions; NaNs are
    ignored and a slice with no finite maximum gives k* = 0. The level is ``L = k* + lo``. Over
    threshold slots 1..n, each call writes L into slot ``ceil((lower + upper) / 2)``, then recurses on
    bins ``lo..L`` with the slots below and on ``L + 1..hi`` with the slots above; a call does nothing
    when no slot is left or ``lo >= hi``. Slots never reached stay 0.

    Parameters
    ----------
    hist : (256,) array_like of non-negative counts
        ``hist[g]`` counts gray value ``g`` (the authors' ``imhist``).
    n_thresholds : int
        Number of slots, 1..255.

    Returns
    -------
    levels : (n_thresholds,) float64 ndarray
        Ascending where reached; 0 in unreached slots. The authors' code stores ``levels / 256`` and
        binarises with ``I > 255 * (L / 256)``; for an integer level in 1..256 that is ``I >= L``.

    Notes
    -----
    The level is usually an integer; a tie in sigma_b**2 makes it the mean of the tied positions,
    e.g. 12.5, and the authors' MATLAB carries that non-integer value on unchanged: it is stored as a
    level, offsets the recursion (``L + 1`` starts the upper slice, sliced from ``ceil(L + 1)``) and is
    compared as ``I > 255 * L / 256``. This function does the same, in the same float64 operations, so
    its levels equal theirs bit for bit; see :func:`tcp.stages.sfta.level_cuts`.

    On the full histogram, without ties at the optimum, the root level (slot ``ceil((1 + n) / 2)``)
    equals ``skimage.filters.threshold_otsu(image) + 2``: the lower Otsu class is grays ``<= L - 2``.

    References
    ----------
    .. [1] Costa, A. F., Humpire-Mamani, G. and Traina, A. J. M., "An Efficient Algorithm for Fractal
           Analysis of Textures", SIBGRAPI 2012, pp. 39-46.

    Examples
    --------
    >>> recursive_otsu_levels(np.ones(256), 3)
    array([ 65.5, 129. , 193.5])

    Two grays, 50 and 200: every split in the gap between them ties, so the root level is the mean of
    the tied positions; each half then holds a single gray, its Otsu step finds no finite maximum
    (k* = 0) and its level is its ``lo``:

    >>> hist = np.zeros(256); hist[[50, 200]] = 10
    >>> recursive_otsu_levels(hist, 3)
    array([  1. , 126.5, 127.5])
    """
    counts = _check_histogram(hist)
    n = _check_n_thresholds(n_thresholds)
    levels = np.zeros(n, dtype=np.float64)
    stack = [(1.0, float(N_BINS), 1, n)]  # (lo, hi, lower slot, upper slot), 1-based as in MATLAB
    while stack:
        lo, hi, t_lo, t_hi = stack.pop()
        if t_hi < t_lo or lo >= hi:
            continue
        level = _authors_otsu_position(counts[math.ceil(lo) - 1 : math.ceil(hi)]) + lo
        slot = math.ceil((t_lo + t_hi) / 2)
        levels[slot - 1] = level
        # the order of the two calls does not matter: they write disjoint slots
        stack.append((level + 1, hi, slot + 1, t_hi))
        stack.append((lo, level, t_lo, slot - 1))
    return levels
