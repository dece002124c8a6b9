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

from dataclasses import dataclass
from typing import Protocol

import numpy as np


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
    enabled: bool
    cd_gate: float
    pixel_gate: float
    scope: str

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
        if np.any(need > 2 * k):
            raise ValueError(f"pixel_gate {pixel_gate} needs {int(need.max())} stored CD values per frame, only {2 * k} kept; raise tnud.max_pixel_gate")
        label = counts.sum(axis=1) >= need
        return np.repeat(label[:, None], 2, axis=1)
    gate = pixel_gate * roi_pixels
    need = np.floor(gate).astype(np.int64) + 1
    if np.any(need > k):
        raise ValueError(f"pixel_gate {pixel_gate} needs {int(need.max())} stored CD values per ROI, only {k} kept; raise tnud.max_pixel_gate")
    return counts >= need


# ---- built-in stages below ----------------------------------------------------------------------
