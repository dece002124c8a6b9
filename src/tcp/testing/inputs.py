"""The inputs the plugin kit's checks feed a stage: textured patches, a 1080p frame with its camera, ROI
polygons, an acceleration segment and a small regression problem. Seeded, so every run sees the same.

Each function returns a fresh array (a stage that writes into its input cannot spoil the next check).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from tcp.robot.camera import Calibration, thesis_calibration
from tcp.robot.geometry import RobotGeometry

PATCH_SHAPE = (96, 48)
"""(h, w) of the check patches: small, and not square, so h and w cannot be swapped unnoticed."""

FS = 100.0
"""Hz, the sampling rate of the check segment (the simulator's IMU rate)."""


def make_patches(n: int, colour: bool, seed: int = 0) -> np.ndarray:
    """``n`` textured ``uint8`` patches of :data:`PATCH_SHAPE`: a gradient, blobs and noise, so features
    differ between patches. ``(n, h, w)`` gray, or ``(n, h, w, 3)`` RGB with ``colour``."""
    rng = np.random.default_rng(seed)
    h, w = PATCH_SHAPE
    rows, cols = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        base = 60 + 40 * np.sin(rows / (3 + i) + cols / (5 + 2 * i)) + rng.normal(0, 8 + 6 * i, (h, w))
        base += 50 * ((rows // (8 + i) + cols // 6) % 2)
        out.append(np.clip(base, 0, 255))
    gray = np.stack(out).astype(np.uint8)
    if colour:
        return np.stack([gray, np.roll(gray, 3, axis=1), 255 - gray], axis=-1)
    return gray


def camera() -> tuple[Calibration, RobotGeometry]:
    """The thesis's camera calibration (1920 x 1080) and robot geometry."""
    return thesis_calibration(), RobotGeometry()


@lru_cache(maxsize=1)
def _frame_1080p() -> np.ndarray:
    rng = np.random.default_rng(7)
    rows, cols = np.mgrid[0:1080, 0:1920].astype(np.float32)
    gray = 90 + 30 * np.sin(cols / 97.0) * np.cos(rows / 53.0)
    gray += 90 * np.exp(-((cols - 620) ** 2 + (rows - 900) ** 2) / (2 * 40.0**2))
    gray -= 60 * np.exp(-((cols - 1350) ** 2 + (rows - 820) ** 2) / (2 * 25.0**2))
    rgb = np.stack([gray, 0.9 * gray + 10, 0.7 * gray + 20], axis=-1) + rng.normal(0, 6, (1080, 1920, 3))
    return np.clip(rgb, 0, 255).astype(np.uint8)


def frame_1080p() -> np.ndarray:
    """A 1920 x 1080 RGB ``uint8`` frame: smooth shading, a bright and a dark blob, and noise."""
    return _frame_1080p().copy()


def roi_polygons() -> np.ndarray:
    """The thesis's wheel-track trapezoids on the 1080p frame, ``(2, 4, 2)`` float64."""
    from tcp.stages.roi import WheelTrackRoi  # deferred: OpenCV is heavy to import, and only the ROI checks need it

    return np.asarray(WheelTrackRoi().polygons(*camera()), dtype=np.float64)  # float64 already: no copy


def segment() -> np.ndarray:
    """A ``(128,)`` float64 vertical acceleration in g at :data:`FS`: 1 g, a 7 Hz vibration and noise."""
    rng = np.random.default_rng(3)
    t = np.arange(128) / FS
    return 1.0 + 0.2 * np.sin(2 * np.pi * 7 * t) + 0.05 * rng.normal(size=t.size)


def regression_problem() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X (30, 3), y (30,), X_new (7, 3))`` float64: a smooth target with a little noise."""
    rng = np.random.default_rng(11)
    X = rng.normal(size=(30, 3))
    y = np.sin(X[:, 0]) + 0.5 * X[:, 1] + 0.1 * rng.normal(size=30)
    X_new = rng.normal(size=(7, 3))
    return X, y, X_new
