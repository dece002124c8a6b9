"""Pinhole camera model in the world frame of SPEC §1 (x right, y down, z forward; ground y = 0).

The calibration is stored as the camera *pose*: ``R`` rotates camera coordinates into the world and ``C``
is the camera centre in the world, so a world point ``P`` projects as ``p ~ K R^T (P - C)``. The
thesis's eq. 4.2 is this pose (SPEC §1 explains why it cannot be a world-to-camera transform); a file
may also give the extrinsic ``p ~ K (R_wc P + t)`` with ``convention: extrinsic``, converted on load.

Lens distortion follows OpenCV (``cv2.projectPoints``; ROS ``plumb_bob`` is its k1, k2, p1, p2, k3 and
``rational_polynomial`` its k1, k2, p1, p2, k3, k4, k5, k6): a camera point (X, Y, Z) goes to the ideal
normalised point (X/Z, Y/Z), is distorted there, and only then multiplied by K. Image pixels are
*distorted* pixels; ``undistort_pixels`` maps them back to the ideal pinhole pixels. An empty or all-zero
``distortion`` is the pinhole camera, and every method takes the exact pinhole path then.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tcp.core.errors import InputError, check_known_fields

THESIS_K = ((1370.68, 0.0, 980.71), (0.0, 1369.90, 539.52), (0.0, 0.0, 1.0))
THESIS_R = ((1.0, 0.0, 0.0), (0.0, 0.8599, 0.5105), (0.0, -0.5105, 0.8599))
THESIS_C = (0.0, -0.54, 0.0)

# OpenCV accepts these numbers of distortion coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]])
DISTORTION_SIZES = (0, 4, 5, 8, 12, 14)
# a camera centre farther than this from the robot origin (metres) is a unit or sign mistake, not a robot camera
MAX_CAMERA_DISTANCE = 1000.0
# cv2.undistortPoints iterates; its default (5 iterations) leaves ~0.1 px at the corners of a wide lens
_UNDISTORT_CRITERIA = (3, 100, 1e-12)  # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS


@dataclass(frozen=True)
class Calibration:
    """Intrinsics, camera pose in the robot's world frame, image size and optional distortion.

    Attributes
    ----------
    K : (3, 3) float64 array
    R : (3, 3) float64 array, camera-to-world rotation (columns: camera axes in world coordinates)
    C : (3,) float64 array, camera centre in world coordinates (metres)
    width, height : int, image size in pixels
    distortion : (k,) float64 array, OpenCV coefficients (k1, k2, p1, p2[, k3...]); empty (or zeros) for none
    """

    K: np.ndarray
    R: np.ndarray
    C: np.ndarray
    width: int
    height: int
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        # a list or tuple of coefficients (e.g. through dataclasses.replace) becomes the float64 vector
        object.__setattr__(self, "distortion", np.asarray(self.distortion, dtype=np.float64).ravel())

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero (the pinhole path is taken otherwise)."""
        return bool(self.distortion.size) and bool(np.any(self.distortion != 0))

    # -- projection -------------------------------------------------------------------------------
    def world_to_camera(self, P):
        """World points (N, 3) -> camera coordinates (N, 3)."""
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        return (P - self.C) @ self.R  # == (R^T (P - C)^T)^T

    def project(self, P):
        """Project world points (N, 3) to image pixels (N, 2) (u right, v down), lens distortion applied
        (``cv2.projectPoints`` semantics). Points behind the camera give NaN."""
        Pc = self.world_to_camera(P)
        z = Pc[:, 2]
        out = np.full((Pc.shape[0], 2), np.nan)
        ok = z > 1e-9
        if not np.any(ok):
            return out
        if self.has_distortion:
            import cv2

            pts, _ = cv2.projectPoints(
                np.ascontiguousarray(Pc[ok]).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.distortion
            )
            out[ok] = pts.reshape(-1, 2)
        else:
            uvw = Pc[ok] @ self.K.T
            out[ok] = uvw[:, :2] / uvw[:, 2:3]
        return out

    def undistort_pixels(self, uv):
        """Image pixels (N, 2) -> the ideal pinhole pixels K (x, y, 1) of the same rays (identity without distortion)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or len(uv) == 0:
            return uv.copy()
        import cv2

        out = cv2.undistortPoints(
            np.ascontiguousarray(uv).reshape(-1, 1, 2), self.K, self.distortion, None, None, self.K, _UNDISTORT_CRITERIA
        )
        return out.reshape(-1, 2).astype(np.float64)

    def pixel_rays(self, uv):
        """Unit ray directions in the world (N, 3) through image pixels (N, 2) (distortion removed first)."""
        uv = self.undistort_pixels(uv)
        h = np.column_stack([uv, np.ones(len(uv))])
        d = np.linalg.solve(self.K, h.T).T @ self.R.T
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def ground_point(self, uv, ground_y=0.0):
        """Intersect pixel rays with the plane y = ground_y; (N, 3), NaN where the ray misses it."""
        d = self.pixel_rays(uv)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (ground_y - self.C[1]) / d[:, 1]
        s = np.where(s > 0, s, np.nan)
        return self.C + s[:, None] * d

    def blind_zone(self) -> float:
        """Forward distance at which the centre of the bottom pixel row meets the ground (SPEC §1, eq. 3.16)."""
        p = self.ground_point([[(self.width - 1) / 2.0, self.height - 1.0]])[0]
        if not np.isfinite(p[2]):
            raise InputError("calibration", "the bottom image row does not see the ground; check R and C")
        return float(p[2])

    # -- (de)serialisation ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "convention": "camera_pose",
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "C": self.C.tolist(),
            "distortion": self.distortion.tolist(),
        }

    @classmethod
    def from_dict(cls, d, source="calibration") -> "Calibration":
        """Build from a mapping; every missing or malformed field raises an InputError naming it."""
        if not isinstance(d, dict):
            raise InputError(source, f"camera calibration must be a mapping, got {type(d).__name__}")
        conv = d.get("convention")
        if conv not in ("camera_pose", "extrinsic"):
            raise InputError(source, f"field 'camera.convention' must be 'camera_pose' or 'extrinsic', got {conv!r}")
        check_known_fields(d, CALIBRATION_FIELDS[conv], source, "camera.", f" for convention {conv}")

        def matrix(name, shape):
            if name not in d:
                raise InputError(source, f"missing field 'camera.{name}' (expected a {shape} list of numbers)")
            try:
                a = np.asarray(d[name], dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError(
                    source, f"field 'camera.{name}' must be numbers of shape {shape}, got {d[name]!r}"
                ) from None
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise InputError(
                    source, f"field 'camera.{name}' must be finite numbers of shape {shape}, got shape {a.shape}"
                )
            return a

        def size(name):
            v = d.get(name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise InputError(source, f"field 'camera.{name}' must be a positive integer (pixels), got {v!r}")
            return v

        width, height = size("width"), size("height")
        K = matrix("K", (3, 3))
        if conv == "camera_pose":
            R, C = matrix("R", (3, 3)), matrix("C", (3,))
        else:
            R_wc, t = matrix("R", (3, 3)), matrix("t", (3,))
            R, C = R_wc.T, -R_wc.T @ t
        _check_intrinsics(K, source)
        if not np.all(np.abs(C) <= MAX_CAMERA_DISTANCE):
            raise InputError(
                source,
                f"field 'camera.C' (or 't') must be the camera centre within {MAX_CAMERA_DISTANCE:g} m "
                f"of the robot origin (metres), got {C.tolist()}",
            )
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
            raise InputError(source, "field 'camera.R' must be a rotation matrix (orthonormal, det +1)")
        cal = cls(K=K, R=R, C=C, width=width, height=height, distortion=_distortion_field(d.get("distortion"), source))
        try:
            cal.blind_zone()
        except InputError as e:  # every use of a calibration places ROIs on the ground ahead
            raise InputError(source, f"fields 'camera.R', 'camera.C': {str(e).split(': ', 1)[-1]}") from None
        return cal


def _check_intrinsics(K, source) -> None:
    """InputError unless ``K`` is a pinhole intrinsic matrix: [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0."""
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[1, 0] == 0 and np.array_equal(K[2], [0.0, 0.0, 1.0])):
        raise InputError(
            source,
            f"field 'camera.K' must be an intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
            f"with fx, fy > 0 (pixels), got {K.tolist()}",
        )


# the fields of a calibration mapping (run.yaml's ``camera``) per convention
CALIBRATION_FIELDS = {
    "camera_pose": ("convention", "width", "height", "K", "R", "C", "distortion"),
    "extrinsic": ("convention", "width", "height", "K", "R", "t", "distortion"),
}


def _distortion_field(value, source) -> np.ndarray:
    """The optional ``camera.distortion`` list (absent, null or [] for none) as a float64 vector."""
    try:
        dist = np.asarray(value if value is not None else [], dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise InputError(
            source,
            f"field 'camera.distortion' must be a list of numbers (OpenCV k1, k2, p1, p2[, k3...]), got {value!r}",
        ) from None
    if dist.size not in DISTORTION_SIZES or not np.all(np.isfinite(dist)):
        raise InputError(
            source,
            f"field 'camera.distortion' must be {' or '.join(map(str, DISTORTION_SIZES))} finite "
            f"OpenCV coefficients (k1, k2, p1, p2[, k3...]), got {dist.tolist()}",
        )
    return dist


def thesis_calibration() -> Calibration:
    """The calibration of thesis eq. 4.2-4.3, read as the camera pose (SPEC §1)."""
    return Calibration(K=np.array(THESIS_K), R=np.array(THESIS_R), C=np.array(THESIS_C), width=1920, height=1080)


def rotation_pitch_roll(pitch: float, roll: float) -> np.ndarray:
    """Body rotation (world from body) for a pitch about +x (nose down positive, y down) and a roll about +z."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    Rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return Rz @ Rx
