"""Multi-scale uniform local binary pattern (LBP) histograms: a ``descriptor`` stage for tcp.

The descriptor contract is the docstring of :mod:`tcp.stages.descriptor`: ``transform`` maps gray
patches ``(N, h, w) uint8`` to features ``(N, d) float64``, ``dim`` is known before, ``N = 0`` gives
``(0, d)``, bad input raises ``ValueError`` naming the expected dtype and shape.

Layout, as in tcp's own stages: pure functions first (arrays in, arrays out), then the config dataclass
and the stage class that Hydra builds from it, then ``stage_specs`` (the entry point).

References
----------
.. [1] Ojala, T., Pietikäinen, M. and Mäenpää, T., "Multiresolution gray-scale and rotation invariant
       texture classification with local binary patterns", IEEE TPAMI 24 (7): 971-987, 2002.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from skimage.feature import local_binary_pattern

from tcp.core.errors import ConfigError
from tcp.core.limits import MAX_LBP_POINTS, MAX_LBP_SCALES, refuse_over
from tcp.stages import StageSpec
from tcp.stages.descriptor import check_gray_patches

# method -> number of histogram bins for P sampling points (skimage's code ranges)
METHODS = {
    "uniform": lambda p: p + 2,  # rotation-invariant uniform (riu2): 0..P ones, P + 1 = non-uniform
    "nri_uniform": lambda p: p * (p - 1) + 3,  # uniform, not rotation invariant
}
DEFAULT_POINTS = (8, 16, 24)
DEFAULT_RADII = (1.0, 2.0, 3.0)


# ---- pure functions -----------------------------------------------------------------------------


def _check_method(method):
    if method not in METHODS:
        raise ValueError(f"LBP method {method!r} is unknown; allowed values: {list(METHODS)}")
    return method


def _check_scale(points, radius):
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 2:
        raise ValueError(f"LBP points P must be an integer >= 2, got {points!r}")
    try:
        radius = float(radius)
    except (TypeError, ValueError):
        raise ValueError(f"LBP radius R must be a number > 0 (pixels), got {radius!r}") from None
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"LBP radius R must be a finite number > 0 (pixels), got {radius}")
    return int(points), radius


def _check_patch(patch):
    if not isinstance(patch, np.ndarray) or patch.dtype != np.uint8 or patch.ndim != 2:
        got = f"shape {patch.shape} and dtype {patch.dtype}" if isinstance(patch, np.ndarray) else type(patch).__name__
        raise ValueError(f"LBP expects one gray patch of shape (h, w) and dtype uint8, got {got}")
    return patch


def border_margin(radius):
    """Pixels at each border whose circle of radius ``radius`` leaves the patch: ``ceil(radius)``."""
    return int(math.ceil(float(radius)))


def lbp_dim(points=DEFAULT_POINTS, method="uniform"):
    """Length of the multi-scale LBP vector: the sum of the histogram lengths of every scale.

    Examples
    --------
    >>> lbp_dim((8, 16, 24))
    54
    """
    _check_method(method)
    return int(sum(METHODS[method](int(p)) for p in points))


def lbp_feature_names(points=DEFAULT_POINTS, radii=DEFAULT_RADII, method="uniform"):
    """Names of the features, scale by scale.

    ``lbp_p{P}_r{R}_u{k}`` is the fraction of pixels whose pattern is uniform with ``k`` neighbours at
    least as bright as the centre (k = 0..P); ``lbp_p{P}_r{R}_nonuniform`` the rest. For
    ``method='nri_uniform'`` the bins are ``lbp_p{P}_r{R}_bin{k}`` in skimage's code order.
    """
    _check_method(method)
    names = []
    for p, r in zip(points, radii):
        p, r = _check_scale(p, r)
        stem = f"lbp_p{p}_r{r:g}"
        if method == "uniform":
            names += [f"{stem}_u{k}" for k in range(p + 1)] + [f"{stem}_nonuniform"]
        else:
            names += [f"{stem}_bin{k}" for k in range(METHODS[method](p))]
    return names


def lbp_histogram(patch, points=8, radius=1.0, method="uniform", crop_border=True):
    """Normalised histogram of the LBP codes of one gray patch at one scale.

    Parameters
    ----------
    patch : (h, w) uint8 ndarray
        Gray values 0..255.
    points : int
        Number P of circularly symmetric neighbours (>= 2).
    radius : float
        Radius R of the circle in pixels (> 0); neighbours off the pixel grid are interpolated
        bilinearly, as ``skimage.feature.local_binary_pattern`` does.
    method : {'uniform', 'nri_uniform'}
        ``'uniform'``: rotation-invariant uniform patterns, P + 2 bins (bin k < P + 1: a uniform pattern
        with k neighbours >= the centre; bin P + 1: every non-uniform pattern). ``'nri_uniform'``:
        P (P - 1) + 3 bins, not rotation invariant.
    crop_border : bool
        Histogram only the pixels at least ``ceil(R)`` from every border, whose whole circle lies inside
        the patch (default). scikit-image reads the neighbours outside the patch as 0, so border pixels
        otherwise code the zero padding rather than the texture.

    Returns
    -------
    hist : (n_bins,) float64 ndarray
        Fractions of the counted pixels, summing to 1.

    Raises
    ------
    ValueError
        If the patch is not (h, w) uint8, is smaller than ``2 ceil(R) + 1`` on a side with
        ``crop_border``, or an option is out of range (the message lists the allowed methods).

    Examples
    --------
    A constant patch: every neighbour equals the centre, so every pixel has the uniform pattern with all
    P bits set (bin P).

    >>> lbp_histogram(np.full((9, 9), 7, np.uint8), 8, 1)
    array([0., 0., 0., 0., 0., 0., 0., 0., 1., 0.])
    """
    _check_patch(patch)
    points, radius = _check_scale(points, radius)
    _check_method(method)
    n_bins = METHODS[method](points)
    m = border_margin(radius) if crop_border else 0
    h, w = patch.shape
    if h < 2 * m + 1 or w < 2 * m + 1:
        raise ValueError(
            f"LBP at radius {radius:g} with crop_border needs a patch of at least {2 * m + 1} x {2 * m + 1} "
            f"pixels, got shape {patch.shape}"
        )
    codes = local_binary_pattern(patch, points, radius, method=method)
    if m:
        codes = codes[m:-m, m:-m]
    counts = np.bincount(codes.astype(np.intp).ravel(), minlength=n_bins)
    return counts.astype(np.float64) / codes.size


def multiscale_lbp(patch, points=DEFAULT_POINTS, radii=DEFAULT_RADII, method="uniform", crop_border=True):
    """The normalised LBP histograms of a patch at every (P, R) scale, concatenated.

    Parameters
    ----------
    patch : (h, w) uint8 ndarray
    points, radii : sequences of int and float, the same length
        The scales (P_i, R_i); default (8, 1), (16, 2), (24, 3).
    method, crop_border
        See :func:`lbp_histogram`.

    Returns
    -------
    x : (d,) float64 ndarray
        ``d = lbp_dim(points, method)``, ordered as :func:`lbp_feature_names`; each scale's block sums
        to 1.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> multiscale_lbp(rng.integers(0, 256, (32, 32), dtype=np.uint8)).shape
    (54,)
    """
    if len(points) != len(radii) or len(points) == 0:
        raise ValueError(
            f"LBP needs as many radii as points (one (P, R) per scale, at least one), got points={list(points)}, radii={list(radii)}"
        )
    return np.concatenate([lbp_histogram(patch, p, r, method, crop_border) for p, r in zip(points, radii)])


# ---- the stage ----------------------------------------------------------------------------------


@dataclass
class LbpConfig:
    """Options of the multi-scale LBP descriptor (``descriptor=lbp``).

    ``points[i]`` and ``radii[i]`` form scale i; override both together, e.g.
    ``descriptor.points=[8,16] descriptor.radii=[1,2]``.
    """

    _target_: str = "tcp_lbp.lbp.Lbp"
    points: list[int] = field(default_factory=lambda: list(DEFAULT_POINTS))
    radii: list[float] = field(default_factory=lambda: list(DEFAULT_RADII))
    method: str = "uniform"  # uniform (rotation-invariant, P + 2 bins) | nri_uniform (P (P - 1) + 3 bins)
    crop_border: bool = True  # histogram only pixels whose whole circle lies inside the patch


class Lbp:
    """Multi-scale uniform LBP descriptor: (N, h, w) uint8 gray patches -> (N, d) float64.

    Parameters
    ----------
    points, radii, method, crop_border
        See :class:`LbpConfig` and :func:`lbp_histogram`.

    Raises
    ------
    tcp.core.errors.ConfigError
        (a ``ValueError``) for an option out of range, naming the ``descriptor.<option>`` key.

    Attributes
    ----------
    notes : collections.Counter
        Nothing to report: empty (the descriptor contract's member, :class:`tcp.stages.descriptor.Descriptor`).
    """

    trainable = False
    colour = False

    def __init__(self, points=DEFAULT_POINTS, radii=DEFAULT_RADII, method="uniform", crop_border=True):
        points, radii = list(points), list(radii)
        if len(points) != len(radii) or not points:
            raise ConfigError(
                f"descriptor.points and descriptor.radii must have the same, non-zero length (one (P, R) per scale), "
                f"got points={points}, radii={radii}"
            )
        try:
            scales = [_check_scale(p, r) for p, r in zip(points, radii)]
            self.method = _check_method(method)
        except ValueError as e:
            raise ConfigError(f"descriptor: {e}") from None
        refuse_over(
            f"descriptor.points={points!r}",
            max(p for p, _ in scales),
            MAX_LBP_POINTS,
            f"{max(p for p, _ in scales)} sampling points (a histogram of up to P (P - 1) + 3 bins per scale)",
        )
        refuse_over("descriptor.points", len(scales), MAX_LBP_SCALES, f"{len(scales)} scales")
        self.points = tuple(p for p, _ in scales)
        self.radii = tuple(r for _, r in scales)
        self.crop_border = bool(crop_border)
        self.dim = lbp_dim(self.points, self.method)
        self.min_side = 2 * max(border_margin(r) for r in self.radii) + 1 if self.crop_border else 1
        self.notes: Counter[str] = Counter()

    def fit(self, patches, y=None):
        """No-op (LBP has nothing to learn); returns self."""
        return self

    def transform(self, patches):
        """Multi-scale LBP vector of each patch.

        Parameters
        ----------
        patches : (N, h, w) uint8 ndarray

        Returns
        -------
        X : (N, d) float64 ndarray
        """
        check_gray_patches(patches, "Lbp.transform")
        out = np.empty((patches.shape[0], self.dim), dtype=np.float64)
        if patches.shape[0] == 0:
            return out
        if min(patches.shape[1:]) < self.min_side:
            raise ValueError(
                f"Lbp.transform expects patches of at least {self.min_side} x {self.min_side} pixels for radius "
                f"{max(self.radii):g} with crop_border, got shape {patches.shape}"
            )
        for i, patch in enumerate(patches):
            out[i] = multiscale_lbp(np.ascontiguousarray(patch), self.points, self.radii, self.method, self.crop_border)
        return out

    def feature_names(self):
        return lbp_feature_names(self.points, self.radii, self.method)

    def __repr__(self):
        return f"Lbp(points={list(self.points)}, radii={list(self.radii)}, method={self.method!r}, crop_border={self.crop_border})"


def stage_specs():
    """Entry point of group ``tcp.stages`` (see this distribution's pyproject.toml)."""
    return [
        StageSpec(
            "descriptor",
            "lbp",
            LbpConfig,
            "multi-scale rotation-invariant uniform LBP histograms, (8,1)+(16,2)+(24,3) (Ojala et al. 2002)",
        )
    ]
