"""TNUD — terrain non-uniformity detection (SPEC §3, thesis eq. 3.2-3.8, Algorithm 1).

Contract (every ``tnud`` stage)
-------------------------------
A TNUD stage is called on one frame::

    result = stage(image, polygons)

``image`` is an RGB ``uint8`` array ``(H, W, 3)``; ``polygons`` is a ``float64`` array ``(2, 4, 2)``:
the left and right ROI trapezoids in pixel coordinates (u, v), corners in the order near-left,
near-right, far-right, far-left (see :mod:`tcp.stages.roi`). It returns a :class:`TnudResult` whose
``top_cd`` holds, per ROI, the largest map values inside that trapezoid in descending order — enough of
them that :func:`tnud_labels` gives the exact label for every CD gate and every pixel gate up to the
stage's ``max_pixel_gate`` without recomputing the image. The stage's own decision at its configured
gates is ``stage.label(result)``; ``stage.enabled`` is False only for ``tnud=none`` (pooled model alone).
Deterministic; raises ``ValueError`` naming what was expected for a wrong dtype or shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from tcp.core.errors import ConfigError
from tcp.core.limits import MAX_TNUD_BLOCK, MAX_TNUD_SCALES, over
from tcp.robot.color import srgb_to_lightness
from tcp.stages import StageSpec
from tcp.stages.contrast import _check_block, _check_scales, _fuse, _mean_std, lightness_pyramid, rgb_lightness_pyramid


@dataclass(frozen=True)
class TnudResult:
    """Per-frame TNUD output.

    Attributes
    ----------
    top_cd : (2, K) float32
        Per ROI (left, right), the K largest refined-map values inside the trapezoid, descending,
        padded with ``-inf`` where the trapezoid has fewer than K pixels.
    roi_pixels : (2,) int64
        Number of image pixels inside each trapezoid (the pixel gate is a fraction of their sum).
    cd_map : (H, W) float32 or None
        The refined contrast-distance map (only when the stage is asked to keep it, for figures).
    """

    top_cd: np.ndarray
    roi_pixels: np.ndarray
    cd_map: np.ndarray | None = None


class Tnud(Protocol):
    """The contract of a ``tnud`` stage (checked at registration: :func:`tcp.core.plugins.check_stage_class`).

    ``enabled`` is False only for a stage that labels nothing (``tnud=none``: one pooled regressor);
    ``cd_gate`` / ``pixel_gate`` / ``scope`` are the gates :meth:`label` applies (:func:`tnud_labels`), and
    ``label_fields`` names the config options that only label the stored values (the per-frame output
    does not depend on them, so the feature cache is shared across them; ``()`` for none).
    """

    enabled: bool
    cd_gate: float
    pixel_gate: float
    scope: str
    label_fields: tuple[str, ...]

    def __call__(self, image: np.ndarray, polygons: np.ndarray) -> TnudResult: ...

    def label(self, result: TnudResult) -> np.ndarray:
        """(2,) bool: non-uniform per ROI (scope=frame: both equal to the frame's label)."""
        ...


def tnud_labels(top_cd, roi_pixels, cd_gate, pixel_gate, scope="frame"):
    """Non-uniform labels from stored top CD values (the exact CD-gate sweep of SPEC §3).

    Parameters
    ----------
    top_cd : (N, 2, K) float array
        Per frame and ROI, the K largest CD values inside the trapezoid, descending.
    roi_pixels : (N, 2) int array
        Pixels per trapezoid.
    cd_gate : float
        A pixel counts when its CD value exceeds ``cd_gate``.
    pixel_gate : float
        Fraction of the pixels of both trapezoids (scope=frame) or of the ROI's own trapezoid
        (scope=roi): the frame or ROI is non-uniform when the count *exceeds* this many pixels.
    scope : {'frame', 'roi'}

    Returns
    -------
    (N, 2) bool
        Non-uniform per ROI; with scope='frame' both ROIs of a frame carry the frame's label.

    Raises
    ------
    ValueError
        If K is too small for the requested gate (the answer would not be exact) or scope is unknown.
    """
    top_cd = np.asarray(top_cd)
    roi_pixels = np.asarray(roi_pixels)
    if top_cd.ndim != 3 or top_cd.shape[1] != 2:
        raise ValueError(f"top_cd must have shape (N, 2, K), got {top_cd.shape}")
    if roi_pixels.shape != top_cd.shape[:2]:
        raise ValueError(f"roi_pixels must have shape {top_cd.shape[:2]}, got {roi_pixels.shape}")
    if scope not in ("frame", "roi"):
        raise ValueError(f"scope must be one of ['frame', 'roi'], got {scope!r}")
    k = top_cd.shape[2]
    counts = (top_cd > cd_gate).sum(axis=2)  # (N, 2) pixels above the gate, capped at K
    if scope == "frame":
        gate = pixel_gate * roi_pixels.sum(axis=1)  # (N,)
        need = np.floor(gate).astype(np.int64) + 1  # count > gate  <=>  count >= floor(gate) + 1
        # each ROI row is capped at K values, so the capped sum is exact only while need <= K
        if np.any(need > k):
            raise ValueError(
                f"pixel_gate {pixel_gate} needs {int(need.max())} stored CD values per ROI, only {k} kept; raise tnud.max_pixel_gate"
            )
        label = counts.sum(axis=1) >= need
        return np.repeat(label[:, None], 2, axis=1)
    gate = pixel_gate * roi_pixels
    need = np.floor(gate).astype(np.int64) + 1
    if np.any(need > k):
        raise ValueError(
            f"pixel_gate {pixel_gate} needs {int(need.max())} stored CD values per ROI, only {k} kept; raise tnud.max_pixel_gate"
        )
    return counts >= need


# ---- built-in stages below ----------------------------------------------------------------------
#
# The polygon rasteriser, then the two stages; the contrast-distance map they count is computed by the
# pure kernels of tcp.stages.contrast (arrays in, arrays out).
#
# Pixel convention (as OpenCV and the calibration): pixel (row i, column j) has its centre at the image
# point (u, v) = (j, i); a pixel belongs to a ROI trapezoid when its centre lies inside the polygon or on
# its boundary. Maps are indexed [row, column].

PYRAMID_SPACES = ("lab", "rgb")
SCOPES = ("frame", "roi")


# -- ROI rasteriser ----------------------------------------------------------------------------------


def _check_polygon(polygon, name="polygon"):
    p = np.asarray(polygon, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite (n >= 3, 2) pixel corners (u, v), got shape {np.shape(polygon)}")
    return p


def _edge_crosses(p):
    d = np.roll(p, -1, axis=0) - p
    return d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]


def polygon_box(polygons, shape):
    """Half-open pixel box ``(x0, y0, x1, y1)`` of the pixels whose centres can lie inside the polygons.

    Parameters
    ----------
    polygons : (..., n, 2) float array
        Corners (u, v) of one or more polygons.
    shape : (H, W)
        Image size; the box is clipped to it.

    Returns
    -------
    tuple of 4 int, or None when no pixel centre of the image can lie inside.
    """
    p = np.asarray(polygons, dtype=np.float64).reshape(-1, 2)
    H, W = int(shape[0]), int(shape[1])
    x0 = max(0, math.ceil(p[:, 0].min()))
    y0 = max(0, math.ceil(p[:, 1].min()))
    x1 = min(W, math.floor(p[:, 0].max()) + 1)
    y1 = min(H, math.floor(p[:, 1].max()) + 1)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


def polygon_mask(polygon, box):
    """Pixels of a box whose centres lie inside a convex polygon or on its boundary.

    Pixel (row i, column j) has its centre at (u, v) = (j, i). Each row's pixels inside form one run of
    columns, found from the half-planes of the edges: for every edge from p to q the centre c must
    satisfy ``cross(q - p, c - p) >= 0`` (polygon oriented positively; either orientation is accepted),
    solved for u in float64 (a centre within rounding of an edge may fall either way). This is the rule
    for every ROI pixel count in TNUD.

    Parameters
    ----------
    polygon : (n, 2) float array
        Corners (u, v), in order, of a convex polygon (a projected ROI trapezoid is convex).
    box : (x0, y0, x1, y1)
        Half-open pixel box (columns x0..x1-1, rows y0..y1-1) the mask covers.

    Returns
    -------
    (y1 - y0, x1 - x0) bool array

    Raises
    ------
    ValueError
        If the polygon is not (n >= 3, 2) finite corners or is not convex.

    Examples
    --------
    >>> polygon_mask([[0.5, 0.5], [2.0, 0.5], [2.0, 2.0], [0.5, 2.0]], (0, 0, 4, 3)).astype(int)
    array([[0, 0, 0, 0],
           [0, 1, 1, 0],
           [0, 1, 1, 0]])
    """
    p = _check_polygon(polygon)
    x0, y0, x1, y1 = (int(v) for v in box)
    crosses = _edge_crosses(p)
    if np.any(crosses > 0) and np.any(crosses < 0):
        raise ValueError(f"polygon must be convex with its corners in order, got {p.tolist()}")
    area2 = float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    nr, nc = max(0, y1 - y0), max(0, x1 - x0)
    if area2 == 0.0 or nr == 0 or nc == 0:
        return np.zeros((nr, nc), dtype=bool)
    sign = 1.0 if area2 > 0 else -1.0
    v = np.arange(y0, y1, dtype=np.float64)
    lo = np.full(nr, -np.inf)
    hi = np.full(nr, np.inf)
    for (px, py), (qx, qy) in zip(p, np.roll(p, -1, axis=0)):
        # sign * ((qx - px) (v - py) - (qy - py) (u - px)) >= 0   <=>   a u <= b
        a = sign * (qy - py)
        b = sign * ((qx - px) * (v - py)) + a * px
        if a > 0:
            np.minimum(hi, b / a, out=hi)
        elif a < 0:
            np.maximum(lo, b / a, out=lo)
        else:
            lo[b < 0] = np.inf  # a horizontal edge: rows on its outer side are empty
    u = np.arange(x0, x1, dtype=np.float64)[None, :]
    return (u >= lo[:, None]) & (u <= hi[:, None])


def roi_pixels(polygons, shape):
    """Number of image pixels inside each polygon (centre inside or on the boundary, see :func:`polygon_mask`).

    Parameters
    ----------
    polygons : (k, n, 2) float array
    shape : (H, W)
        Image size; pixels outside the image do not count.

    Returns
    -------
    (k,) int64
    """
    polygons = np.asarray(polygons, dtype=np.float64)
    if polygons.ndim != 3 or polygons.shape[2] != 2:
        raise ValueError(f"polygons must have shape (k, n, 2), got {polygons.shape}")
    out = np.zeros(len(polygons), dtype=np.int64)
    for i, p in enumerate(polygons):
        box = polygon_box(p, shape)
        if box is not None:
            out[i] = int(np.count_nonzero(polygon_mask(p, box)))
    return out


def top_values(values, k):
    """The k largest values, descending, padded with -inf to length k (float32).

    Examples
    --------
    >>> top_values(np.array([0.2, 0.9, 0.5]), 4)
    array([ 0.9,  0.5,  0.2, -inf], dtype=float32)
    """
    values = np.asarray(values, dtype=np.float32).ravel()
    out = np.full(int(k), -np.inf, dtype=np.float32)
    n = min(int(k), values.size)
    if n:
        part = values if n == values.size else np.partition(values, values.size - n)[values.size - n :]
        out[:n] = np.sort(part)[::-1]
    return out


def _tight_mask(polygon, shape):
    """(box, mask) of a polygon's pixels with the box shrunk to the rows and columns the mask uses;
    (None, None) when no pixel centre of the image lies inside. The mask is read-only."""
    box = polygon_box(polygon, shape)
    mask = polygon_mask(polygon, box) if box is not None else None
    if mask is None or not mask.any():
        return None, None
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    mask = mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1].copy()
    mask.flags.writeable = False
    x0, y0 = box[0] + int(cols[0]), box[1] + int(rows[0])
    return (x0, y0, x0 + mask.shape[1], y0 + mask.shape[0]), mask


# -- stages ------------------------------------------------------------------------------------------


def _check_frame(image, polygons):
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image must be an RGB array of shape (H, W, 3), got shape {image.shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 RGB, got dtype {image.dtype}")
    polygons = np.asarray(polygons)
    if polygons.shape != (2, 4, 2):
        raise ValueError(
            f"polygons must have shape (2, 4, 2) (left/right ROI, 4 corners, (u, v)), got {polygons.shape}"
        )
    if not np.issubdtype(polygons.dtype, np.floating) and not np.issubdtype(polygons.dtype, np.integer):
        raise ValueError(f"polygons must be a float array of pixel coordinates, got dtype {polygons.dtype}")
    polygons = polygons.astype(np.float64)
    if not np.all(np.isfinite(polygons)):
        raise ValueError("polygons must be finite pixel coordinates, got NaN or inf")
    return np.ascontiguousarray(image), polygons


@dataclass
class ContrastDistanceConfig:
    """Options of the thesis's TNUD (``tnud=contrast_distance``)."""

    _target_: str = "tcp.stages.tnud.ContrastDistanceTnud"
    cd_gate: float = 0.5  # a pixel counts when its refined CD exceeds this (thesis best; swept 0.35-0.5)
    pixel_gate: float = 0.01  # fraction of the pixels of both trapezoids (scope=frame) or of the ROI's own
    scales: list[float] = field(default_factory=lambda: [1.0, 0.5, 0.25])  # pyramid scales
    block: int = 16  # block side w, pixels, at every scale
    pyramid_space: str = "lab"  # lab: resize the L* plane; rgb: resize RGB then convert (thesis order)
    scope: str = "frame"  # frame: one label per frame; roi: each ROI against its own trapezoid
    max_pixel_gate: float = 0.05  # largest pixel gate a later sweep can ask for exactly (sets K)
    roi_only: bool = True  # compute the maps only where the ROIs need them (thesis §4.2.5)
    keep_map: bool = False  # keep the full refined map in the result (for figures; computes the whole image)


class ContrastDistanceTnud:
    """Terrain non-uniformity detection by multi-scale lightness contrast distance (thesis §3.3.1).

    L* (eq. 3.2-3.5) -> pyramid -> per-scale CD map (eq. 3.6-3.8) -> refined map (max over scales
    upscaled to full resolution) -> count of pixels with CD > ``cd_gate`` inside the ROI trapezoids
    (Algorithm 1). The result keeps, per ROI, the K = floor(max_pixel_gate * (n_left + n_right)) + 1
    largest CD values inside the trapezoid (fewer, padded with -inf, when the trapezoid has fewer
    pixels), which makes :func:`tnud_labels` exact for every CD gate and every pixel gate up to
    ``max_pixel_gate``, in both scopes.

    ``label_fields`` names the options that only label the stored values (the per-frame output does not
    depend on them), so the feature cache is shared by every CD gate of a sweep.

    Pixels: a pixel belongs to a trapezoid when its centre (u, v) = (column, row) lies inside or on the
    boundary (:func:`polygon_mask`); parts of a trapezoid outside the image have no pixels.

    With ``roi_only`` (default) the maps are computed only over each trapezoid's pixel box (each level's
    global contrast still over the whole level); the values equal the whole-image map's to float32
    rounding. ``keep_map`` computes the whole map (for figures) and takes the values from it.

    The parameters are the fields of :class:`ContrastDistanceConfig`, with their defaults and meanings.
    """

    enabled = True
    label_fields: tuple[str, ...] = ("cd_gate", "pixel_gate", "scope")

    def __init__(
        self,
        cd_gate=0.5,
        pixel_gate=0.01,
        scales=(1.0, 0.5, 0.25),
        block=16,
        pyramid_space="lab",
        scope="frame",
        max_pixel_gate=0.05,
        roi_only=True,
        keep_map=False,
    ):
        if pyramid_space not in PYRAMID_SPACES:
            raise ConfigError(f"tnud.pyramid_space must be one of {list(PYRAMID_SPACES)}, got {pyramid_space!r}")
        if scope not in SCOPES:
            raise ConfigError(f"tnud.scope must be one of {list(SCOPES)}, got {scope!r}")
        try:
            cd_gate, pixel_gate, max_pixel_gate = float(cd_gate), float(pixel_gate), float(max_pixel_gate)
        except (TypeError, ValueError):
            raise ConfigError(
                f"tnud.cd_gate, pixel_gate and max_pixel_gate must be numbers, got {cd_gate!r}, {pixel_gate!r}, {max_pixel_gate!r}"
            ) from None
        if not (math.isfinite(cd_gate) and cd_gate >= 0.0):
            raise ConfigError(f"tnud.cd_gate must be a finite number >= 0, got {cd_gate}")
        if not (0.0 <= max_pixel_gate <= 1.0):
            raise ConfigError(f"tnud.max_pixel_gate must be in [0, 1], got {max_pixel_gate}")
        if not (0.0 <= pixel_gate <= max_pixel_gate):
            raise ConfigError(
                f"tnud.pixel_gate must be in [0, tnud.max_pixel_gate = {max_pixel_gate}], got {pixel_gate}"
            )
        try:
            self.scales = _check_scales(scales)
            self.block = _check_block(block)
        except ValueError as e:
            raise ConfigError(f"tnud.{e}") from None
        if over(len(self.scales), MAX_TNUD_SCALES):
            raise ConfigError(
                f"tnud.scales: {len(self.scales)} pyramid levels; allowed: at most {MAX_TNUD_SCALES} (each level "
                "is up to a full image)"
            )
        if over(self.block, MAX_TNUD_BLOCK):
            b = self.block
            raise ConfigError(
                f"tnud.block={b}: a block of {b} x {b} pixels ({b * b:.2g}); allowed: at most {MAX_TNUD_BLOCK} "
                "pixels a side (the box filters pad every pyramid level by the block)"
            )
        self.cd_gate = cd_gate
        self.pixel_gate = pixel_gate
        self.max_pixel_gate = max_pixel_gate
        self.pyramid_space = pyramid_space
        self.scope = scope
        self.roi_only = bool(roi_only)
        self.keep_map = bool(keep_map)
        self._mask_cache = {}  # (polygons, shape) -> per-ROI (box, mask); see _roi_masks

    def _levels(self, image):
        if self.pyramid_space == "rgb":
            return rgb_lightness_pyramid(image, self.scales)
        return lightness_pyramid(srgb_to_lightness(image), self.scales)

    def __call__(self, image, polygons):
        image, polygons = _check_frame(image, polygons)
        shape = image.shape[:2]
        levels = self._levels(image)
        stats = [_mean_std(level) for level in levels]
        cd_map = _fuse(levels, stats, shape, self.block, None) if (self.keep_map or not self.roi_only) else None
        values = []
        for box, mask in self._roi_masks(polygons, shape):
            if mask is None:
                values.append(np.zeros(0, np.float32))
                continue
            if cd_map is not None:
                region = cd_map[box[1] : box[3], box[0] : box[2]]
            else:
                region = _fuse(levels, stats, shape, self.block, box)
            values.append(region[mask])
        n = np.array([v.size for v in values], dtype=np.int64)
        k = int(math.floor(self.max_pixel_gate * int(n.sum()))) + 1
        top = np.stack([top_values(v, k) for v in values])
        return TnudResult(top_cd=top, roi_pixels=n, cd_map=cd_map if self.keep_map else None)

    def _roi_masks(self, polygons, shape):
        """Per polygon, the tight pixel box of its mask and the mask (``(None, None)`` when empty).

        The ROIs come from the calibration, so they repeat frame after frame: the last few are kept.
        """
        key = (polygons.tobytes(), tuple(shape))
        cache = self._mask_cache
        hit = cache.get(key)
        if hit is None:
            hit = tuple(_tight_mask(p, shape) for p in polygons)
            if len(cache) >= 8:
                cache.pop(next(iter(cache)))
            cache[key] = hit
        return hit

    def label(self, result):
        """(2,) bool: non-uniform per ROI at this stage's gates and scope."""
        return tnud_labels(result.top_cd[None], result.roi_pixels[None], self.cd_gate, self.pixel_gate, self.scope)[0]


@dataclass
class NoTnudConfig:
    """No TNUD: one pooled regressor for every sample (``tnud=none``)."""

    _target_: str = "tcp.stages.tnud.NoTnud"


class NoTnud:
    """The ``tnud=none`` stage: everything is uniform and the pooled model runs alone.

    Returns a :class:`TnudResult` with ``top_cd`` of shape (2, 1) filled with -inf (no pixel exceeds
    any gate) and the trapezoids' pixel counts.
    """

    enabled = False
    cd_gate = math.inf
    pixel_gate = 0.0
    scope = "frame"
    label_fields: tuple[str, ...] = ()

    def __call__(self, image, polygons):
        image, polygons = _check_frame(image, polygons)
        return TnudResult(
            top_cd=np.full((2, 1), -np.inf, dtype=np.float32), roi_pixels=roi_pixels(polygons, image.shape[:2])
        )

    def label(self, result):
        return np.zeros(2, dtype=bool)


def stage_specs():
    return [
        StageSpec(
            "tnud",
            "contrast_distance",
            ContrastDistanceConfig,
            "multi-scale lightness contrast distance, gated by the ROI pixel count (thesis)",
        ),
        StageSpec("tnud", "none", NoTnudConfig, "no TNUD: every sample is uniform, one pooled regressor"),
    ]
