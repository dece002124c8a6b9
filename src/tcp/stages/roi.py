"""ROI extraction (SPEC §4, thesis eq. 3.9-3.10): the two wheel-track regions ahead of the robot.

Contract (every ``roi`` stage)
------------------------------
::

    interval = stage.ground_interval(calibration)          # (z_near, z_far) metres ahead of the robot origin
    polygons = stage.polygons(calibration, robot)           # (2, 4, 2) float64 pixel corners
    patches = stage.extract(image, calibration, robot)      # RoiPatches

Sides are ordered (left, right); left is x < 0 in the world frame (SPEC §1). Each polygon's corners are,
on the ground, (x_min, z_near), (x_max, z_near), (x_max, z_far), (x_min, z_far) — in the image: near-left,
near-right, far-right, far-left. ``extract`` warps each trapezoid to a metric rectangle (far edge on top,
x increasing to the right) and returns gray ``uint8`` patches ``(2, h, w)`` (or ``(2, h, w, 3)`` RGB when
``stage.colour`` is True). A trapezoid that leaves the image raises :class:`tcp.errors.FrameError` with
reason ``roi_outside_image``. The pairing uses ``ground_interval`` so image and vibration agree.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tcp.camera import Calibration
from tcp.geometry import RobotGeometry


@dataclass(frozen=True)
class RoiPatches:
    patches: np.ndarray  # (2, h, w) uint8, or (2, h, w, 3) uint8 RGB
    polygons: np.ndarray  # (2, 4, 2) float64 pixel corners


class Roi(Protocol):
    colour: bool

    def ground_interval(self, calibration: Calibration) -> tuple[float, float]: ...

    def polygons(self, calibration: Calibration, robot: RobotGeometry) -> np.ndarray: ...

    def extract(self, image: np.ndarray, calibration: Calibration, robot: RobotGeometry) -> RoiPatches: ...


# ---- built-in stages below ----------------------------------------------------------------------
