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
``stage.colour`` is True). With lens distortion (``calibration.distortion``) the polygons are the
distorted-image positions of the four ground corners (their edges are curves in the image, the polygon
is their 4-corner approximation) and the patches are undistorted: each patch pixel is sampled where its
ground point projects through the full camera model. A trapezoid that leaves the image raises :class:`tcp.core.errors.FrameError` with
reason ``roi_outside_image``. The pairing uses ``ground_interval`` so image and vibration agree.
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import dataclass as _dataclass
from typing import Protocol

import cv2
import numpy as np

from tcp.core.errors import ConfigError, FrameError
from tcp.core.limits import MAX_ROI_PATCH_PIXELS, MAX_ROI_PATCH_SIDE, over
from tcp.robot.camera import Calibration
from tcp.robot.geometry import RobotGeometry
from tcp.stages import StageSpec


@dataclass(frozen=True)
class RoiPatches:
    patches: np.ndarray  # (2, h, w) uint8, or (2, h, w, 3) uint8 RGB
    polygons: np.ndarray  # (2, 4, 2) float64 pixel corners


class Roi(Protocol):
    """The contract of a ``roi`` stage (the module docstring; checked at registration)."""

    colour: bool

    def ground_interval(self, calibration: Calibration) -> tuple[float, float]: ...

    def polygons(self, calibration: Calibration, robot: RobotGeometry) -> np.ndarray: ...

    def extract(self, image: np.ndarray, calibration: Calibration, robot: RobotGeometry) -> RoiPatches: ...


# ---- built-in stages below ----------------------------------------------------------------------
#
# Pixel conventions. Image: pixel (row i, column j) has its centre at (u, v) = (j, i), as in OpenCV and
# the calibration. Patch: the w x h patch tiles the ground rectangle [x_min, x_max] x [z_near, z_far]
# exactly; patch pixel (row r, column c) is the ground point
#     x = x_min + (c + 0.5) * W_r / w,    z = z_far - (r + 0.5) * l / h,
# so the far edge is on top, x grows to the right and the rectangle's corners are the patch coordinates
# (-0.5, -0.5) .. (w - 0.5, h - 0.5). For a pinhole camera, ground and image are related by a homography
# (the ground is a plane), which the four corners fix exactly; cv2.warpPerspective samples it bilinearly.
# With lens distortion the mapping is no homography: every patch pixel's ground point is projected with
# the distortion (``Calibration.project``) into a cv2.remap map, sampled bilinearly, and the map is kept
# for the next frame of the same calibration.


@_dataclass
class WheelTrackRoiConfig:
    """Options of the thesis's wheel-track ROIs (``roi=wheel_tracks``)."""

    _target_: str = "tcp.stages.roi.WheelTrackRoi"
    margin: float = 0.02  # m, added to the calibration's blind zone (SPEC §1)
    length: float = 0.25  # m, ROI length l along z
    resolution: float = 0.001  # m per patch pixel
    colour: bool = False  # RGB patches instead of gray


def wheel_track_x_bounds(robot: RobotGeometry) -> np.ndarray:
    """(2, 2) float64 ``[[x_min, x_max] left, [x_min, x_max] right]`` of the wheel tracks (eq. 3.10): the
    inner edge at +-L/2 = ``robot.track_inner_half``, the outer at +-(L/2 + W_r)."""
    inner, outer = robot.track_inner_half, robot.track_inner_half + robot.wheel_width
    return np.array([[-outer, -inner], [inner, outer]], dtype=np.float64)


def wheel_track_corners(robot: RobotGeometry, z_near: float, z_far: float) -> np.ndarray:
    """Ground corners of the two wheel-track rectangles (eq. 3.10), (2, 4, 3) float64, y = 0.

    Left (x < 0) first; per side (x_min, z_near), (x_max, z_near), (x_max, z_far), (x_min, z_far), with
    the inner edge at +-L/2 = ``robot.track_inner_half`` and the outer at +-(L/2 + W_r).
    """
    out = np.zeros((2, 4, 3))
    for side, (x_min, x_max) in enumerate(wheel_track_x_bounds(robot)):
        out[side] = [[x_min, 0.0, z_near], [x_max, 0.0, z_near], [x_max, 0.0, z_far], [x_min, 0.0, z_far]]
    return out


def patch_ground_points(x_min, x_max, z_near, z_far, h, w) -> np.ndarray:
    """Ground points (h, w, 3) of the patch pixel centres: row 0 is the far edge, column 0 is x_min."""
    x = x_min + (np.arange(w) + 0.5) * (x_max - x_min) / w
    z = z_far - (np.arange(h) + 0.5) * (z_far - z_near) / h
    zz, xx = np.meshgrid(z, x, indexing="ij")
    return np.stack([xx, np.zeros_like(xx), zz], axis=-1)


def _outside_image(uv, width, height):
    """Boolean mask of pixel positions (..., 2) that are NaN or outside [0, W-1] x [0, H-1]."""
    ok = np.isfinite(uv).all(axis=-1) & (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1)
    return ~(ok & (uv[..., 1] >= 0) & (uv[..., 1] <= height - 1))


def _calibration_key(calibration, robot) -> tuple:
    arrays = (calibration.K, calibration.R, calibration.C, calibration.distortion)
    return tuple(np.asarray(a, np.float64).tobytes() for a in arrays) + (calibration.width, calibration.height, robot)


class WheelTrackRoi:
    """The left and right wheel tracks over [Z_BZ + margin, Z_BZ + margin + length] ahead (SPEC §4).

    Parameters
    ----------
    margin : float
        Metres added to the blind zone ``calibration.blind_zone()`` (eq. 3.16).
    length : float
        ROI length l in metres.
    resolution : float
        Ground metres per patch pixel: the patch is ``round(W_r / resolution)`` wide and
        ``round(length / resolution)`` high (100 x 250 by default).
    colour : bool
        Return RGB patches instead of gray (``cv2.COLOR_RGB2GRAY`` luminance).
    """

    def __init__(self, margin=0.02, length=0.25, resolution=0.001, colour=False):
        try:
            margin, length, resolution = float(margin), float(length), float(resolution)
        except (TypeError, ValueError):
            raise ConfigError(
                f"roi.margin, roi.length and roi.resolution must be numbers (metres), got {margin!r}, {length!r}, {resolution!r}"
            ) from None
        if not (np.isfinite(margin) and margin >= 0.0):
            raise ConfigError(f"roi.margin must be a finite number >= 0 (metres), got {margin}")
        if not (np.isfinite(length) and length > 0.0):
            raise ConfigError(f"roi.length must be > 0 (metres), got {length}")
        if not (np.isfinite(resolution) and 0.0 < resolution <= length):
            raise ConfigError(f"roi.resolution must be in (0, roi.length] (metres per pixel), got {resolution}")
        h = float(np.round(length / resolution))  # a float: 1e-320 gives inf, not an OverflowError
        if over(h, MAX_ROI_PATCH_SIDE):
            raise ConfigError(
                f"roi.resolution={resolution!r}: the ROI patch would be {h:.0f} pixels long (roi.length={length!r} m "
                f"/ roi.resolution); allowed: at most {MAX_ROI_PATCH_SIDE} pixels a side "
                f"(roi.resolution >= {length / MAX_ROI_PATCH_SIDE:.3g} for this roi.length)"
            )
        self.margin, self.length, self.resolution, self.colour = margin, length, resolution, bool(colour)
        self._maps = None  # (calibration key, (2, h, w, 2) float32 sampling maps) of the last distorted camera

    def ground_interval(self, calibration):
        """(z_near, z_far) in metres ahead of the robot origin: blind zone + margin, plus the length."""
        z_near = calibration.blind_zone() + self.margin
        return z_near, z_near + self.length

    def patch_shape(self, robot: RobotGeometry) -> tuple[int, int]:
        """(h, w) of each patch in pixels.

        Raises
        ------
        tcp.core.errors.ConfigError
            ``roi.resolution=...: the ROI patch would be h x w pixels ...`` when a side exceeds
            :data:`tcp.core.limits.MAX_ROI_PATCH_SIDE` or the patch :data:`tcp.core.limits.MAX_ROI_PATCH_PIXELS`
            (``robot.wheel_width`` sets the width).
        """
        # floats until checked: a huge robot.wheel_width gives inf, not an OverflowError
        h, w = (max(1.0, float(np.round(v / self.resolution))) for v in (self.length, robot.wheel_width))
        if over(max(h, w), MAX_ROI_PATCH_SIDE) or over(h * w, MAX_ROI_PATCH_PIXELS):
            finest = max(
                self.length / MAX_ROI_PATCH_SIDE,
                robot.wheel_width / MAX_ROI_PATCH_SIDE,
                (self.length * robot.wheel_width / MAX_ROI_PATCH_PIXELS) ** 0.5,
            )
            raise ConfigError(
                f"roi.resolution={self.resolution!r}: the ROI patch would be {h:.0f} x {w:.0f} pixels ({h * w:.2g}) for "
                f"robot.wheel_width={robot.wheel_width!r}; allowed: at most {MAX_ROI_PATCH_PIXELS:.0e} pixels per "
                f"patch and {MAX_ROI_PATCH_SIDE} a side (roi.resolution >= {finest:.3g})"
            )
        return int(h), int(w)

    def polygons(self, calibration, robot):
        """(2, 4, 2) float64 pixel corners (u, v): near-left, near-right, far-right, far-left; left side first.

        Corners behind the camera are NaN. No check against the image here (see :meth:`extract`); the patch
        size this robot gives is checked (:meth:`patch_shape`), so that a placement is never made for a patch
        past its limit (a model file's robot and ROI options are checked here at load).
        """
        self.patch_shape(robot)
        z_near, z_far = self.ground_interval(calibration)
        P = wheel_track_corners(robot, z_near, z_far)
        return calibration.project(P.reshape(-1, 3)).reshape(2, 4, 2)

    def extract(self, image, calibration, robot):
        """Warp both trapezoids to metric rectangles (far edge on top, x to the right), bilinear.

        A pinhole calibration takes one perspective warp per trapezoid; a calibration with lens distortion
        samples every patch pixel through the full camera model (:meth:`sampling_maps`), so the patches
        are undistorted either way.

        Raises
        ------
        ValueError
            If the image is not (H, W, 3) uint8 of the calibration's size.
        tcp.core.errors.FrameError
            ``reason="roi_outside_image"`` when a corner lies outside [0, W-1] x [0, H-1] (or behind the
            camera), or, with distortion, any patch pixel does; the caller fills in the frame id.
        """
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"image must be an RGB uint8 array of shape (H, W, 3), got shape {image.shape} and dtype {image.dtype}"
            )
        if image.shape[:2] != (calibration.height, calibration.width):
            raise ValueError(
                f"image is {image.shape[1]} x {image.shape[0]} pixels but the calibration is for "
                f"{calibration.width} x {calibration.height}"
            )
        polygons = self.polygons(calibration, robot)
        W, H = calibration.width, calibration.height
        outside = _outside_image(polygons, W, H)
        if outside.any():
            side, corner = np.argwhere(outside)[0]
            raise FrameError(
                frame_id=None,
                reason="roi_outside_image",
                detail=f"{('left', 'right')[side]} ROI corner {corner} at (u, v) = {tuple(np.round(polygons[side, corner], 1))} "
                f"is outside the {W} x {H} image",
            )
        image = np.ascontiguousarray(image)
        if calibration.has_distortion:
            patches = self._remap_patches(image, calibration, robot)
        else:
            patches = self._warp_patches(image, polygons, robot)
        if not self.colour:
            patches = [cv2.cvtColor(p, cv2.COLOR_RGB2GRAY) for p in patches]
        return RoiPatches(patches=np.stack(patches), polygons=polygons)

    def _warp_patches(self, image, polygons, robot):
        """Pinhole camera: one perspective warp per trapezoid, fixed by its four corners."""
        h, w = self.patch_shape(robot)
        # patch coordinates of the ground corners (x_min, z_near), (x_max, z_near), (x_max, z_far), (x_min, z_far)
        dst = np.float32([[-0.5, h - 0.5], [w - 0.5, h - 0.5], [w - 0.5, -0.5], [-0.5, -0.5]])
        out = []
        for poly in polygons:
            M = cv2.getPerspectiveTransform(poly.astype(np.float32), dst)
            out.append(cv2.warpPerspective(image, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        return out

    def sampling_maps(self, calibration, robot):
        """(2, h, w, 2) float32 image positions (u, v) of every patch pixel's ground point, distortion applied."""
        key = _calibration_key(calibration, robot)
        if self._maps is None or self._maps[0] != key:
            z_near, z_far = self.ground_interval(calibration)
            h, w = self.patch_shape(robot)
            corners = wheel_track_corners(robot, z_near, z_far)
            maps = np.stack(
                [
                    calibration.project(
                        patch_ground_points(c[0, 0], c[1, 0], z_near, z_far, h, w).reshape(-1, 3)
                    ).reshape(h, w, 2)
                    for c in corners
                ]
            )
            self._maps = (key, maps.astype(np.float32))
        return self._maps[1]

    def _remap_patches(self, image, calibration, robot):
        """Distorted camera: sample each patch pixel where its ground point projects (cv2.remap, bilinear)."""
        maps = self.sampling_maps(calibration, robot)
        outside = _outside_image(maps, calibration.width, calibration.height)
        if outside.any():
            side, r, c = np.argwhere(outside)[0]
            raise FrameError(
                frame_id=None,
                reason="roi_outside_image",
                detail=f"{('left', 'right')[side]} ROI patch pixel (row {r}, column {c}) maps to (u, v) = "
                f"{tuple(np.round(maps[side, r, c].astype(float), 1))}, outside the {calibration.width} x {calibration.height} image",
            )
        return [
            cv2.remap(image, m[..., 0], m[..., 1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            for m in maps
        ]


def stage_specs():
    return [
        StageSpec(
            "roi",
            "wheel_tracks",
            WheelTrackRoiConfig,
            "left and right wheel tracks past the blind zone, warped to 1 mm/px (thesis)",
        ),
    ]
