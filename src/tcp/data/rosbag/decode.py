"""From a bag's messages to a run log's arrays: the calibration from ``CameraInfo``, the IMU's vertical specific
force, the odometry from an ``Odometry`` pose or from wheel joint velocities, each converted from REP-103 to
the world frame of SPEC §1 (x = -y_ros, y = -z_ros, z = x_ros) and checked (order, finiteness, gaps), every
problem an InputError naming the topic and the message time.

Odometry is the ``Odometry`` pose or, without one, the wheel joint velocities of a ``JointState`` topic
(eq. 3.1 from the mean left and right wheel velocities, the sides from the joint names; a straight path
from the mean of all wheels where the names do not tell: :func:`wheel_sides`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from tcp import G
from tcp.core.errors import InputError
from tcp.data.pairing import imu_gaps
from tcp.data.runlog import integrate_wheel_odometry, path_distance
from tcp.robot.camera import Calibration
from tcp.robot.geometry import RobotGeometry

log = logging.getLogger(__name__)

# ROS distortion models that are OpenCV's coefficient vectors, and the numbers of coefficients accepted
DISTORTION_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}


@dataclass
class _Stream:
    """The messages of one topic: header stamps (ns) and the deserialised messages, in bag order."""

    topic: str
    where: str
    ns: list = field(default_factory=list)
    msgs: list = field(default_factory=list)
    msgtype: str = ""


def _times(msg_ns, where, base_ns):
    t = (np.asarray(msg_ns, dtype=np.int64) - int(base_ns)) / 1e9
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        kind = "duplicate" if step[bad[0]] == 0 else "unsorted"
        raise InputError(
            where,
            f"message {i} at t={t[i]:.9f} s: {kind} header stamp (previous {t[i - 1]:.9f} s; times must increase strictly)",
        )
    return t


def _finite(a, t, where, what):
    bad = np.flatnonzero(~np.all(np.isfinite(np.asarray(a, float).reshape(len(t), -1)), axis=1))
    if bad.size:
        raise InputError(
            where, f"message {bad[0]} at t={t[bad[0]]:.9f} s: non-finite {what} ({bad.size} such messages)"
        )


# ---- camera
def _info_field(info, name):
    """A CameraInfo array field: ROS 2 spells it k, d; ROS 1 K, D."""
    return np.asarray(
        getattr(info, name.lower()) if hasattr(info, name.lower()) else getattr(info, name.upper()), float
    )


def camera_info_distortion(info, where) -> np.ndarray:
    """OpenCV distortion coefficients of a CameraInfo (empty for none); an unsupported model is an InputError."""
    D = _info_field(info, "d").ravel()
    model = str(info.distortion_model)
    if D.size == 0 or (not model and not np.any(D)):
        return np.zeros(0)
    if model not in DISTORTION_MODELS:
        raise InputError(
            where,
            f"distortion_model {model!r} is not supported (expected {' or '.join(DISTORTION_MODELS)}, "
            f"OpenCV's k1, k2, p1, p2[, k3[, k4, k5, k6]]); rectify the images first, or publish "
            f"CameraInfo of the rectified stream",
        )
    if D.size not in DISTORTION_MODELS[model]:
        raise InputError(
            where,
            f"distortion_model {model!r} takes {' or '.join(map(str, DISTORTION_MODELS[model]))} coefficients, got {D.size}",
        )
    if not np.all(np.isfinite(D)):
        raise InputError(where, f"non-finite distortion coefficients {D.tolist()}")
    return np.zeros(0) if not np.any(D) else D


def _check_constant_camera_info(stream: _Stream, base_ns):
    """tcp has one calibration per run: every CameraInfo must repeat the first one's size, K and D."""

    def sig(m):
        return (
            int(m.width),
            int(m.height),
            _info_field(m, "k").tobytes(),
            _info_field(m, "d").tobytes(),
            str(m.distortion_model),
        )

    first = sig(stream.msgs[0])
    for i, m in enumerate(stream.msgs):
        if sig(m) != first:
            t = (stream.ns[i] - int(base_ns)) / 1e9
            raise InputError(
                stream.where,
                f"message {i} at t={t:.9f} s: the calibration (size, K, D or distortion_model) "
                f"differs from the first message's; expected one calibration per bag",
            )


def _calibration(stream: _Stream, side, cfg, side_path, base_ns) -> Calibration:
    """Intrinsics and distortion from the first CameraInfo, the pose from the config or the side file."""
    _check_constant_camera_info(stream, base_ns)
    info = stream.msgs[0]
    cam = dict(side.get("camera") or {})
    cam.update(cfg.camera or {})
    if "R" not in cam or "C" not in cam:
        raise InputError(
            stream.where, f"camera extrinsics (R, C) not given: neither in {side_path} nor in config 'camera'"
        )
    cam.update(
        {
            "convention": "camera_pose",
            "K": _info_field(info, "k").reshape(3, 3).tolist(),
            "width": int(info.width),
            "height": int(info.height),
            "distortion": camera_info_distortion(info, stream.where).tolist(),
        }
    )
    cam.pop("t", None)
    return Calibration.from_dict(cam, source=stream.where)


# ---- IMU
def _imu(stream: _Stream, cfg, base_ns):
    """IMU times (s) and vertical specific force (g), checked for order, finiteness and gaps."""
    t = _times(stream.ns, stream.where, base_ns)
    az = np.array([getattr(m.linear_acceleration, cfg.imu_axis) for m in stream.msgs], float) * float(cfg.imu_sign) / G
    _finite(az, t, stream.where, f"linear_acceleration.{cfg.imu_axis}")
    return t, az, _check_imu_gaps(t, stream.where, cfg)


def _check_imu_gaps(t, where, cfg) -> list:
    """IMU gaps longer than ``cfg.max_imu_gap`` as [t_before, t_after] rows: an InputError with ``imu_gap: error``,
    else logged (the pairing then skips the frames whose motion windows reach into them)."""
    if cfg.max_imu_gap is None:
        return []
    gaps = imu_gaps(t, float(cfg.max_imu_gap))
    if not len(gaps):
        return []
    (t0, t1), n = gaps[0], len(gaps)
    text = f"IMU gap of {t1 - t0:.6f} s from t={t0:.6f} s to t={t1:.6f} s exceeds max_imu_gap={cfg.max_imu_gap} s" + (
        f" ({n} such gaps, the longest {np.max(gaps[:, 1] - gaps[:, 0]):.6f} s)" if n > 1 else ""
    )
    if cfg.imu_gap == "error":
        raise InputError(where, text)
    log.warning("%s: %s; frames whose motion windows reach into a gap are skipped (imu_gap_in_window)", where, text)
    return gaps.tolist()


# ---- odometry
def _odometry_from_pose(stream: _Stream, base_ns):
    """REP-103 pose -> z = x_ros, x = -y_ros, heading = -yaw; path distance along the positions."""
    t = _times(stream.ns, stream.where, base_ns)
    pq = np.array(
        [
            [
                m.pose.pose.position.x,
                m.pose.pose.position.y,
                m.pose.pose.orientation.x,
                m.pose.pose.orientation.y,
                m.pose.pose.orientation.z,
                m.pose.pose.orientation.w,
            ]
            for m in stream.msgs
        ],
        float,
    )
    _finite(pq, t, stream.where, "pose")
    qx, qy, qz, qw = pq[:, 2], pq[:, 3], pq[:, 4], pq[:, 5]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    z, x = pq[:, 0], -pq[:, 1]
    return t, z, x, np.unwrap(-yaw), path_distance(z, x)


def _wheel_velocities(stream: _Stream, t, signs) -> np.ndarray:
    """(M, J) signed wheel joint velocities (rad/s) of the configured joints, checked per message."""
    out = np.empty((len(stream.msgs), len(signs)))
    sign = np.array(list(signs.values()))
    for i, m in enumerate(stream.msgs):
        names, vel = list(m.name), np.asarray(m.velocity, float)
        if vel.size != len(names):
            raise InputError(
                stream.where,
                f"message {i} at t={t[i]:.9f} s: {vel.size} velocities for {len(names)} joints "
                f"(wheel odometry needs the velocity of every joint named)",
            )
        missing = [n for n in signs if n not in names]
        if missing:
            raise InputError(
                stream.where,
                f"message {i} at t={t[i]:.9f} s: wheel joint(s) {missing} not in the message's joints {names}",
            )
        out[i] = vel[[names.index(n) for n in signs]] * sign
    return out


def wheel_sides(names) -> tuple[list, list] | None:
    """(left, right) column indices of wheel joints whose names say their side (``front_left_wheel_joint``,
    ``rear_right_wheel``: a name holding exactly one of "left" and "right"); ``None`` unless every joint
    says one and both sides are there."""
    left = [i for i, n in enumerate(names) if "left" in n.lower() and "right" not in n.lower()]
    right = [i for i, n in enumerate(names) if "right" in n.lower() and "left" not in n.lower()]
    return (left, right) if left and right and len(left) + len(right) == len(names) else None


def _odometry_from_joints(stream: _Stream, cfg, robot: RobotGeometry, base_ns):
    """Skid-steer dead reckoning from wheel joint velocities (thesis eq. 3.1): with left and right wheels
    (:func:`wheel_sides`), the mean velocity of each side gives the forward speed and the yaw rate, so the
    pose turns; otherwise the mean of all wheels gives the forward speed and the pose goes straight ahead.
    Returns ``(t, z, x, heading, s, heading_source)``."""
    t = _times(stream.ns, stream.where, base_ns)
    signs = cfg.wheel_signs(list(stream.msgs[0].name))
    if not signs:
        raise InputError(stream.where, "the first JointState message names no joints; set wheel_joints")
    omega = _wheel_velocities(stream, t, signs)
    _finite(omega, t, stream.where, f"velocity of joint(s) {list(signs)}")
    sides = wheel_sides(list(signs))
    if sides is None:
        mean = omega.mean(axis=1)
        return (t, *integrate_wheel_odometry(t, mean, mean, robot), "none (straight ahead: no left and right wheels)")
    left, right = omega[:, sides[0]].mean(axis=1), omega[:, sides[1]].mean(axis=1)
    return (t, *integrate_wheel_odometry(t, left, right, robot), "left and right wheel velocities")
