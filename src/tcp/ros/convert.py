"""What the ROS 1 node computes from and into messages, without ROS: poses from ``nav_msgs/Odometry``,
pixels from ``sensor_msgs/Image``, the vertical acceleration from ``sensor_msgs/Imu``, the per-frame result as ``sensor_msgs/PointCloud2`` fields, the grids as
``nav_msgs/OccupancyGrid`` values, the camera's pose as a transform (issue 31).

Frames (ROS REP-103 and tcp's SPEC §1): tcp's world frame has ``x`` right, ``y`` down, ``z`` forward; a ROS
body frame (``base_link``) has ``X`` forward, ``Y`` left, ``Z`` up, so a tcp point ``(x, y, z)`` is the body
point ``(z, -x, -y)`` (:data:`TCP_TO_BODY`). tcp's camera coordinates (``x`` right, ``y`` down, ``z`` along the
optical axis) are ROS's optical frame, so the camera's rotation in the body frame is ``TCP_TO_BODY @ R`` and its
position ``TCP_TO_BODY @ C`` (:func:`camera_transform`). An odometry pose becomes tcp's
``(z, x, heading) = (position.x, -position.y, -yaw)`` (:mod:`tcp.online.odometry`).
"""

from __future__ import annotations

import math

import numpy as np

from tcp import G
from tcp.core.errors import InputError
from tcp.online.localgrid import GridSnapshot

TCP_TO_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Rotation from tcp's world axes (x right, y down, z forward) to a ROS body frame's (X forward, Y left, Z up)."""

CLOUD_FIELDS = ("x", "y", "z", "cost", "std", "std_f", "q05", "q95", "non_uniform", "roi", "frame", "stamp")
"""The float64 fields of the per-frame ``sensor_msgs/PointCloud2``, one point per ROI (left ``roi=0``, right
``roi=1``): ``x, y`` the ROI's ground-rectangle centre in the odometry frame (metres), ``z = 0``; ``cost``, ``std``
(of the cost, noise included), ``std_f`` (of the latent function), ``q05``, ``q95`` as ``tcp predict`` gives them;
``non_uniform`` the TNUD label (1.0 or 0.0); ``frame`` the node's frame index (0 for the first image received);
``stamp`` the image's stamp in seconds (also the message's ``header.stamp``)."""
CLOUD_DTYPE = np.dtype([(name, "<f8") for name in CLOUD_FIELDS])
FLOAT64 = 8
"""``sensor_msgs/PointField.FLOAT64``."""

RAW_ENCODINGS = ("rgb8", "bgr8", "mono8")


def stamp_seconds(secs, nsecs) -> float:
    """A ROS 1 time's seconds as float, computed as ``rospy.Time.to_sec`` computes it (``secs + nsecs / 1e9``), so
    a replay outside ROS gets the very same float."""
    return float(secs) + float(nsecs) / 1e9


def yaw_of(qx, qy, qz, qw) -> float:
    """The yaw (radians, about ``Z``, counter-clockwise) of a unit quaternion ``(x, y, z, w)``: the heading a
    ``nav_msgs/Odometry`` orientation gives, roll and pitch aside."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def odometry_sample(position, orientation, twist_x) -> tuple:
    """``(z, x, heading, speed)`` of an odometry message's pose and forward twist, in tcp's frame (see the module's
    text). ``position`` and ``orientation`` are objects with ``x, y, z`` (and ``w``) attributes."""
    yaw = yaw_of(orientation.x, orientation.y, orientation.z, orientation.w)
    return float(position.x), -float(position.y), -yaw, float(twist_x)


def imu_vertical(linear_acceleration_z) -> float:
    """The vertical specific force in g (up positive) of a ``sensor_msgs/Imu``'s ``linear_acceleration.z``
    (m/s^2, REP-103: ``Z`` up), divided by :data:`tcp.G` as the bag reader divides it
    (:mod:`tcp.data.rosbag.decode`, its default ``imu_axis: z``, ``imu_sign: 1``): what
    :meth:`tcp.online.stream.StreamEngine.submit_imu` takes."""
    return float(linear_acceleration_z) / G


def image_pixels(encoding: str, height: int, width: int, step: int, data, where: str) -> np.ndarray:
    """RGB uint8 ``(height, width, 3)`` of a ``sensor_msgs/Image``'s fields (``rgb8``, ``bgr8`` or ``mono8``;
    rows ``step`` bytes apart), decoded with ``np.frombuffer`` (no cv_bridge).

    Raises
    ------
    InputError
        Another encoding, or a data length that does not match ``height * step``, naming ``where``.
    """
    if encoding not in RAW_ENCODINGS:
        raise InputError(where, f"image encoding {encoding!r} is not supported; expected one of {list(RAW_ENCODINGS)}")
    channels = 1 if encoding == "mono8" else 3
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    if height < 1 or width < 1 or step < width * channels or buf.size != height * step:
        raise InputError(
            where,
            f"{encoding} image of {height}x{width} with step {step} needs {height * step} bytes "
            f"(step >= {width * channels}), got {buf.size}",
        )
    pixels = buf.reshape(height, step)[:, : width * channels].reshape(height, width, channels)
    if encoding == "mono8":
        return np.repeat(pixels, 3, axis=2)
    return np.ascontiguousarray(pixels[..., ::-1] if encoding == "bgr8" else pixels)


def cloud_points(result, frame_index) -> np.ndarray:
    """The two points (:data:`CLOUD_DTYPE`) of one :class:`tcp.online.stream.StreamResult`."""
    pts = np.zeros(2, dtype=CLOUD_DTYPE)
    pred = result.prediction
    pts["x"], pts["y"] = result.centres[:, 0], result.centres[:, 1]
    for name, values in (("cost", pred.mean), ("std", pred.std), ("std_f", pred.std_f)):
        pts[name] = values
    pts["q05"], pts["q95"] = pred.q05, pred.q95
    pts["non_uniform"] = np.asarray(pred.non_uniform, dtype=np.float64)
    pts["roi"] = (0.0, 1.0)
    pts["frame"] = float(frame_index)
    pts["stamp"] = float(result.stamp)
    return pts


def read_cloud(data: bytes, fields) -> np.ndarray:
    """The points of a PointCloud2's ``data`` whose ``fields`` (names, in order) are float64: what a subscriber
    does to read :func:`cloud_points` back."""
    dtype = np.dtype([(str(name), "<f8") for name in fields])
    return np.frombuffer(bytes(data), dtype=dtype)


def grid_values(snapshot: GridSnapshot, cost_range) -> tuple[np.ndarray, np.ndarray]:
    """``(cost, std)`` int8 occupancy values of the grid, row-major from the lower-left cell: the ``data`` of the
    two ``nav_msgs/OccupancyGrid`` messages (:func:`tcp.online.localgrid.occupancy`: cost ``lo..hi`` of the
    training targets to 0..100, std ``0..hi-lo`` to 0..100, unknown -1: the grid's own
    :meth:`~tcp.online.localgrid.GridSnapshot.occupancy`, flattened)."""
    cost, std = snapshot.occupancy(cost_range)
    return cost.ravel(), std.ravel()


def quaternion_of(rotation) -> tuple:
    """The unit quaternion ``(x, y, z, w)`` of a 3x3 rotation matrix (Shepperd's method: the largest of the four
    squared components first, so no division by a small number)."""
    m = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] >= m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    n = math.sqrt(sum(v * v for v in q))
    return tuple(float(v) / n for v in q)


def camera_transform(calibration) -> tuple:
    """``(translation, quaternion)`` of the camera's optical frame in the body frame: the static transform
    ``base_frame -> camera_frame`` (see the module's text)."""
    rotation = TCP_TO_BODY @ np.asarray(calibration.R, dtype=np.float64)
    translation = TCP_TO_BODY @ np.asarray(calibration.C, dtype=np.float64)
    return tuple(float(v) for v in translation), quaternion_of(rotation)


def camera_info_fields(calibration) -> dict | None:
    """The ``sensor_msgs/CameraInfo`` fields of a calibration (``K``, ``D``, ``R``, ``P``, size, distortion
    model), or None for distortion coefficients ROS has no model for (other than 0, 4, 5 or 8 of them)."""
    d = np.asarray(calibration.distortion, dtype=np.float64)
    if d.size in (0, 4, 5):
        model, d = "plumb_bob", np.concatenate([d, np.zeros(5 - d.size)])
    elif d.size == 8:
        model = "rational_polynomial"
    else:
        return None
    K = np.asarray(calibration.K, dtype=np.float64)
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "width": int(calibration.width),
        "height": int(calibration.height),
        "distortion_model": model,
        "D": [float(v) for v in d],
        "K": [float(v) for v in K.ravel()],
        "R": [float(v) for v in np.eye(3).ravel()],
        "P": [float(v) for v in P.ravel()],
    }
