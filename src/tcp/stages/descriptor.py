"""Texture descriptors: ROI patches -> feature vectors (SPEC §5: SFTA is the default).

Contract (every ``descriptor`` stage)
-------------------------------------
::

    stage.fit(patches, y)          # trainable stages only; fitted on the training split only
    X = stage.transform(patches)   # (N, h, w) uint8 -> (N, d) float64, finite
    stage.dim                      # d, known before transform is called
    stage.feature_names()          # d strings

Attributes ``trainable`` (bool), ``colour`` (bool: wants (N, h, w, 3) RGB patches) and ``notes``, a
``collections.Counter`` of event names through which a stage reports deliberate departures (e.g. SFTA's
empty border image), which the run records (an empty ``Counter()`` where there is nothing to report).
``transform`` is deterministic, handles N = 0 (returns (0, d)) and raises ``ValueError`` naming the expected
dtype/shape. The members are those of :class:`Descriptor`.

Trainable stages (``trainable = True``, e.g. the CNN of ``plugins/cnn``) meet :class:`TrainableDescriptor`::

    stage.fit(patches, y, groups=None, progress=False)   # groups: frame keys (both ROIs of a frame share
                                                         # one) for an internal validation split
    stage.fitted                   # bool: transform works (after fit or load_state)
    stage.fit_info                 # dict, JSON-ready: what the fit did (epochs, time, ...), recorded by the run
    stage.state_arrays()           # dict[str, ndarray], no object arrays: the fitted state, saved in model.npz
    stage.load_state(arrays)       # restores it into a stage built from the same config; returns the stage
    stage.version                  # str: part of the trained-feature cache key (bump on changes; "" for none)
    stage.fit_transform_training(patches, y, groups=None, progress=False)   # fit, and return the (N, d)
                                   # features the *training* rows get (e.g. out of fold, from models that did
                                   # not see the row; else fit(...).transform(patches)); transform then gives
                                   # every other row's

Registration refuses a stage class that lacks one of these members, naming it
(:func:`tcp.core.plugins.check_stage_class`); tcp then uses them without asking.

tcp fits them on the training split only (:func:`tcp.data.dataset.trained_features`), after the split:
until then the samples carry the ROI patches. ``transform`` before fitting raises naming what to call.
"""

from __future__ import annotations

import collections
from typing import Optional, Protocol, cast

import numpy as np


class Descriptor(Protocol):
    """The contract of every ``descriptor`` stage (the module docstring; checked at registration).

    ``notes`` counts deliberate departures per event name (the run records them; tcp clears it after
    reading): a stage with nothing to report keeps an empty ``collections.Counter()``.
    """

    trainable: bool
    colour: bool
    dim: int
    notes: collections.Counter[str]

    def fit(self, patches: np.ndarray, y: np.ndarray) -> "Descriptor": ...

    def transform(self, patches: np.ndarray) -> np.ndarray: ...

    def feature_names(self) -> list[str]: ...


class DescriptorState(Protocol):
    """The fitted state of a trainable descriptor, as a model file keeps it (:meth:`GatedModel.attach_descriptor
    <tcp.model.gated.GatedModel.attach_descriptor>`): the fit report and the state as named plain arrays."""

    fit_info: dict

    def state_arrays(self) -> dict[str, np.ndarray]: ...

    def load_state(self, arrays: dict[str, np.ndarray]) -> "DescriptorState": ...


class TrainableDescriptor(Descriptor, DescriptorState, Protocol):
    """What a descriptor with ``trainable = True`` adds (the module docstring): checked at registration for
    a class that sets ``trainable = True`` (``tcp.core.plugins.KindSpec.capabilities``).

    ``version`` is part of the trained-feature cache key (``""``: no version). ``fit_transform_training``
    returns the features the *training* rows get; a stage with nothing special to do there returns
    ``self.fit(patches, y, groups=groups, progress=progress).transform(patches)``.
    """

    fitted: bool
    version: str

    def fit(self, patches: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None,
            progress: bool = False) -> "TrainableDescriptor": ...

    def fit_transform_training(self, patches: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None,
                               progress: bool = False) -> np.ndarray: ...


def as_trainable(descriptor: Descriptor) -> TrainableDescriptor | None:
    """``descriptor`` as a :class:`TrainableDescriptor` where its ``trainable`` says it is one, else None
    (the registry has checked that a trainable stage meets that protocol)."""
    return cast(TrainableDescriptor, descriptor) if descriptor.trainable else None


def check_gray_patches(patches, who: str) -> np.ndarray:
    """Validate a descriptor's input: a ``(N, h, w)`` ``uint8`` array (the contract above).

    Raises ``ValueError`` naming ``who`` (e.g. ``"Sfta.transform"``), what was expected and what was
    received. Every gray-patch descriptor, built in or plugin, uses this check.
    """
    if not isinstance(patches, np.ndarray) or patches.dtype != np.uint8 or patches.ndim != 3:
        got = f"shape {patches.shape} and dtype {patches.dtype}" if isinstance(patches, np.ndarray) else type(patches).__name__
        raise ValueError(f"{who} expects gray patches of shape (N, h, w) and dtype uint8, got {got}")
    return patches


# ---- built-in stages below ----------------------------------------------------------------------
#
# SFTA (SPEC §5; thesis §3.3.3; Costa, Humpire-Mamani and Traina 2012), as small pure functions:
#
#   histogram ─┬─ multiotsu_thresholds ─ +1 ─┐
#              └─ recursive_otsu_levels ─────┴─ levels ─ binary_decomposition ─ border_image
#                                                        ─ box_counts / box_counting_dimension ─ features
#
# ``sfta_features`` composes them; its hot path does the same arithmetic on bit-packed planes (one bit
# per binary image, so the 16 images of the thesis variant are one uint16 plane): the binary
# decomposition is one table look-up per pixel, the 8-neighbour erosion is four ANDs of shifted planes,
# the box occupancy is repeated 2x2 OR-pooling and each count is a 256-bin bincount of byte codes.
# ``tests/test_sfta.py`` checks that the packed path equals the composition of the public functions.

import math  # noqa: E402  (the built-in part starts below the contract)
from collections import Counter  # noqa: E402
from dataclasses import dataclass  # noqa: E402

from tcp.stages import StageSpec  # noqa: E402

N_BINS = 256
VARIANTS = ("thesis", "authors")
THRESHOLDS = ("multiotsu", "recursive")
_MAX_THRESHOLDS = N_BINS - 1
# bit b of byte value v, as a (256, 8) table: turns a histogram of byte codes into per-bit counts
_BIT_TABLE = ((np.arange(256)[:, None] >> np.arange(8)[None, :]) & 1).astype(np.int64)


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


# ---- thresholds ---------------------------------------------------------------------------------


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
    its levels equal theirs bit for bit; see :func:`level_cuts`.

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


# ---- the descriptor -----------------------------------------------------------------------------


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


@dataclass
class SftaConfig:
    """SFTA descriptor options (SPEC §5).

    ``thresholds=null`` (default) picks the variant's own method: ``multiotsu`` for ``variant=thesis``,
    ``recursive`` for ``variant=authors`` (the only one the authors' code has), so the single override
    ``descriptor.variant=authors`` reproduces the authors' code.
    """

    _target_: str = "tcp.stages.descriptor.Sfta"
    n_thresholds: int = 8
    variant: str = "thesis"
    thresholds: Optional[str] = None


class Sfta:
    """SFTA descriptor stage: (N, h, w) uint8 gray patches -> (N, d) float64 (SPEC §5).

    Parameters
    ----------
    n_thresholds, variant, thresholds
        See :func:`sfta_features`.

    Attributes
    ----------
    notes : collections.Counter
        ``'empty_border'``: binary images whose border image was empty (FD and mean gray set to 0, a
        deliberate departure from the authors' NaN), summed over every patch transformed; the thesis
        variant's repeated last image counts again.
    """

    trainable = False
    colour = False

    def __init__(self, n_thresholds: int = 8, variant: str = "thesis", thresholds: str | None = None):
        if thresholds is None:
            thresholds = "recursive" if variant == "authors" else "multiotsu"
        _check_options(variant, thresholds)
        self.n_thresholds = _check_n_thresholds(n_thresholds)
        self.variant = variant
        self.thresholds = thresholds
        self.dim = sfta_dim(self.n_thresholds, variant)
        self.notes = Counter()

    def fit(self, patches, y=None):
        """No-op (SFTA has nothing to learn); returns self."""
        return self

    def transform(self, patches):
        """SFTA vector of each patch.

        Parameters
        ----------
        patches : (N, h, w) uint8 ndarray

        Returns
        -------
        X : (N, d) float64 ndarray
        """
        check_gray_patches(patches, "Sfta.transform")
        out = np.empty((patches.shape[0], self.dim), dtype=np.float64)
        if patches.shape[0] == 0:
            return out
        if patches.shape[1] < 1 or patches.shape[2] < 1:
            raise ValueError(f"Sfta.transform expects non-empty patches, got shape {patches.shape}")
        empty = 0
        for i, patch in enumerate(patches):
            out[i], n_empty = _sfta_with_notes(
                np.ascontiguousarray(patch), self.n_thresholds, self.variant, self.thresholds
            )
            empty += n_empty
        if empty:
            self.notes["empty_border"] += empty
        return out

    def feature_names(self):
        return sfta_feature_names(self.n_thresholds, self.variant)

    def __repr__(self):
        return f"Sfta(n_thresholds={self.n_thresholds}, variant={self.variant!r}, thresholds={self.thresholds!r})"


def stage_specs():
    return [
        StageSpec(
            "descriptor",
            "sfta",
            SftaConfig,
            "Segmentation-based fractal texture analysis (Costa et al. 2012), thesis variant by default",
        )
    ]
