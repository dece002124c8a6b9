"""Write a run log as a ROS 1 or ROS 2 bag (:func:`write_rosbag`), with its side file.

Uses the pure-Python ``rosbags`` package. Topics written by :func:`write_rosbag` (``DEFAULT_TOPICS``):

``/camera/image/compressed``  ``sensor_msgs/msg/CompressedImage``  the run log's JPEG/PNG bytes unchanged
  or ``/camera/image_raw``    ``sensor_msgs/msg/Image``            (``image_format="raw"``) rgb8, bgr8 or mono8 pixels
``/camera/camera_info``       ``sensor_msgs/msg/CameraInfo``       K, D (``plumb_bob`` or ``rational_polynomial``),
                                                                   width, height (one per frame)
``/imu/data``                 ``sensor_msgs/msg/Imu``              ``linear_acceleration.z`` = az * 9.80665 m/s^2
                                                                   (REP-103 body frame: z up; specific force,
                                                                   about +9.8 at rest); no orientation
                                                                   (``orientation_covariance[0] = -1``)
``/odom``                     ``nav_msgs/msg/Odometry``            pose in REP-103 (x forward, y left, z up):
                                                                   ``position.x = z``, ``position.y = -x``,
                                                                   yaw = -heading (our heading is positive
                                                                   towards +x, i.e. to the right; ROS yaw is
                                                                   positive to the left); ``twist.linear.x`` =
                                                                   the signed forward speed, ``twist.angular.z``
                                                                   = the ROS yaw rate
  or ``/joint_states``        ``sensor_msgs/msg/JointState``       (``odometry="joint_states"``) the four wheels of
                                                                   a skid-steer platform (``WHEEL_JOINTS``),
                                                                   ``velocity`` in rad/s, ``position`` in rad

Times are ``header.stamp`` and the bag's receive time, both ``time_base_ns + round(t * 1e9)``. One writer
serves both bag formats: the messages are built by field name in the format's type store (ROS 1's
CameraInfo spells ``D, K, R, P``, ROS 2's ``d, k, r, p``; a ROS 1 Header has a ``seq``).

The camera pose (our ``R``, ``C``) and the robot geometry have no place in these messages; they are written
to the side file (:mod:`tcp.data.rosbag.sidefile`). A bag or side file already there is replaced only when
tcp wrote it, and only once the new one is complete.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import yaml

from tcp import G
from tcp.core.errors import InputError
from tcp.core.io import private_name, replace_path
from tcp.data.rosbag.sidefile import SIDE_FILE, SIDE_FORMAT, side_file_mapping, side_file_path, written_by_tcp_bag
from tcp.data.rosbag.topics import DEFAULT_TOPICS, ODOMETRY_KEYS, RAW_ENCODINGS, RAW_IMAGE_TOPIC, _typestore
from tcp.data.runlog import RunLog

if TYPE_CHECKING:
    from rosbags.rosbag1 import Writer as Ros1Writer
    from rosbags.rosbag2 import Writer as Ros2Writer

BAG_FORMATS = ("rosbag2", "rosbag1")
STORAGES = ("sqlite3", "mcap")
IMAGE_FORMATS = ("compressed", "raw")
WHEEL_JOINTS = ("front_left_wheel_joint", "rear_left_wheel_joint", "front_right_wheel_joint", "rear_right_wheel_joint")


def _ns(t, base_ns=0) -> int:
    return int(base_ns) + int(round(float(t) * 1e9))


class MessageFactory:
    """Builds messages of one type store by field name, so that one writer serves ROS 1 and ROS 2.

    Field names match case-insensitively (ROS 1 CameraInfo has ``D, K, R, P``, ROS 2 ``d, k, r, p``); a
    ROS 1 Header's ``seq`` is 0. A value for a field the type does not have is an error.
    """

    def __init__(self, typestore):
        self.typestore = typestore

    def __call__(self, typename, **values):
        lower = {k.lower(): v for k, v in values.items()}
        names = [name for name, _ in self.typestore.fielddefs[typename][1]]
        unused = set(lower) - {n.lower() for n in names}
        if unused:
            raise KeyError(f"{typename} has no field(s) {sorted(unused)}; fields: {names}")
        args = {}
        for name in names:
            if name.lower() in lower:
                args[name] = lower[name.lower()]
            elif typename == "std_msgs/msg/Header" and name == "seq":
                args[name] = 0
            else:
                raise KeyError(f"{typename}: no value given for field {name!r}")
        return self.typestore.types[typename](**args)

    def header(self, ns, frame):
        stamp = self("builtin_interfaces/msg/Time", sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return self("std_msgs/msg/Header", stamp=stamp, frame_id=frame)


def _ros_distortion(D):
    """(distortion_model, D) for CameraInfo from OpenCV coefficients; none is plumb_bob with five zeros."""
    D = np.asarray(D, float).ravel()
    if D.size == 0:
        return "plumb_bob", np.zeros(5)
    if D.size == 4:
        return "plumb_bob", np.concatenate([D, [0.0]])
    if D.size in (5, 8):
        return ("plumb_bob" if D.size == 5 else "rational_polynomial"), D.copy()
    raise ValueError(
        f"{D.size} distortion coefficients have no ROS distortion model (plumb_bob: 5, rational_polynomial: 8)"
    )


def _image_message(make, run, i, ns, image_format, encoding):
    """(typename, message) of frame ``i``: its compressed bytes unchanged, or its pixels as a raw Image."""
    if image_format == "compressed":
        data = run.image_path(i).read_bytes()
        fmt = "png" if data[:4] == b"\x89PNG" else "jpeg"
        return "sensor_msgs/msg/CompressedImage", make(
            "sensor_msgs/msg/CompressedImage",
            header=make.header(ns, "camera"),
            format=fmt,
            data=np.frombuffer(data, dtype=np.uint8),
        )
    rgb = run.load_image(i)
    pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)}[encoding]
    h, w = rgb.shape[:2]
    return "sensor_msgs/msg/Image", make(
        "sensor_msgs/msg/Image",
        header=make.header(ns, "camera"),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * RAW_ENCODINGS[encoding],
        data=np.ascontiguousarray(pixels).reshape(-1),
    )


def _camera_info_message(make, cal, ns):
    K = np.asarray(cal.K, float)
    model, D = _ros_distortion(cal.distortion)
    P = np.zeros((3, 4))
    P[:, :3] = K
    roi = make("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return make(
        "sensor_msgs/msg/CameraInfo",
        header=make.header(ns, "camera"),
        height=int(cal.height),
        width=int(cal.width),
        distortion_model=model,
        d=D,
        k=K.reshape(-1).copy(),
        r=np.eye(3).reshape(-1),
        p=P.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def _imu_messages(make, run, base_ns):
    V3, Q = "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion"
    no_cov, o_cov = np.zeros(9), np.zeros(9)
    o_cov[0] = -1.0  # REP: orientation not provided
    for t, az in zip(run.imu_t, run.imu_az):
        ns = _ns(t, base_ns)
        yield (
            ns,
            "imu",
            "sensor_msgs/msg/Imu",
            make(
                "sensor_msgs/msg/Imu",
                header=make.header(ns, "imu_link"),
                orientation=make(Q, x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=o_cov,
                angular_velocity=make(V3, x=0.0, y=0.0, z=0.0),
                angular_velocity_covariance=no_cov,
                linear_acceleration=make(V3, x=0.0, y=0.0, z=float(az) * G),
                linear_acceleration_covariance=no_cov,
            ),
        )


def _speeds(run):
    """Signed forward speed and yaw rate (positive towards +x) at the odometry samples, from the pose."""
    t = run.odom_t
    if t.size < 2:
        return np.zeros_like(t), np.zeros_like(t)
    with np.errstate(divide="ignore", invalid="ignore"):  # duplicate stamps: written as they are, rejected on reading
        dz, dx = np.gradient(run.odom_z, t), np.gradient(run.odom_x, t)
        v = dz * np.cos(run.odom_heading) + dx * np.sin(run.odom_heading)
        w = np.gradient(run.odom_heading, t)
    return v, w


def _odometry_messages(make, run, base_ns):
    V3, Q = "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion"
    v, w = _speeds(run)
    cov36 = np.zeros(36)
    for j in range(run.odom_t.size):
        ns = _ns(run.odom_t[j], base_ns)
        yaw = -float(run.odom_heading[j])
        pose = make(
            "geometry_msgs/msg/Pose",
            position=make("geometry_msgs/msg/Point", x=float(run.odom_z[j]), y=-float(run.odom_x[j]), z=0.0),
            orientation=make(Q, x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2)),
        )
        twist = make(
            "geometry_msgs/msg/Twist",
            linear=make(V3, x=float(v[j]), y=0.0, z=0.0),
            angular=make(V3, x=0.0, y=0.0, z=-float(w[j])),
        )
        yield (
            ns,
            "odom",
            "nav_msgs/msg/Odometry",
            make(
                "nav_msgs/msg/Odometry",
                header=make.header(ns, "odom"),
                child_frame_id="base_link",
                pose=make("geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=cov36),
                twist=make("geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=cov36),
            ),
        )


def _joint_state_messages(make, run, base_ns):
    """The wheel speeds of eq. 3.1 that give the run's forward speed and yaw rate, on all four wheels."""
    v, w = _speeds(run)
    r, L = run.robot.wheel_radius, run.robot.track_width
    omega_l, omega_r = (v + 0.5 * w * L) / r, (v - 0.5 * w * L) / r
    omega = np.column_stack([omega_l, omega_l, omega_r, omega_r])
    angle = np.zeros_like(omega)
    if omega.shape[0] > 1:
        angle[1:] = np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(run.odom_t)[:, None], axis=0)
    for j in range(run.odom_t.size):
        ns = _ns(run.odom_t[j], base_ns)
        yield (
            ns,
            "joint_states",
            "sensor_msgs/msg/JointState",
            make(
                "sensor_msgs/msg/JointState",
                header=make.header(ns, "base_link"),
                name=list(WHEEL_JOINTS),
                position=angle[j].copy(),
                velocity=omega[j].copy(),
                effort=np.zeros(0),
            ),
        )


def bag_messages(
    run: RunLog, make: MessageFactory, image_format="compressed", image_encoding="rgb8", odometry="odom", time_base_ns=0
) -> list:
    """Every message of ``run`` as ``(receive_ns, key, typename, message)``, in bag time order."""
    msgs = []
    for i in range(run.frame_id.size):
        ns = _ns(run.frame_t[i], time_base_ns)
        msgs.append((ns, "image", *_image_message(make, run, i, ns, image_format, image_encoding)))
        msgs.append((ns, "camera_info", "sensor_msgs/msg/CameraInfo", _camera_info_message(make, run.calibration, ns)))
    msgs.extend(_imu_messages(make, run, time_base_ns))
    msgs.extend((_odometry_messages if odometry == "odom" else _joint_state_messages)(make, run, time_base_ns))
    msgs.sort(key=lambda m: m[0])  # stable: bag time order
    return msgs


def _writer_topics(topics, image_format, odometry):
    base = {**DEFAULT_TOPICS, **({"image": RAW_IMAGE_TOPIC} if image_format == "raw" else {}), **dict(topics or {})}
    return {k: base[k] for k in ("image", "camera_info", "imu", odometry)}


def _check_writer_options(fmt, storage, image_format, image_encoding, odometry):
    for name, value, allowed in (
        ("format", fmt, BAG_FORMATS),
        ("storage", storage, STORAGES),
        ("image_format", image_format, IMAGE_FORMATS),
        ("image_encoding", image_encoding, tuple(RAW_ENCODINGS)),
        ("odometry", odometry, ODOMETRY_KEYS),
    ):
        if value not in allowed:
            raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")


def _bag_path(out_path, fmt) -> Path:
    out = Path(out_path)
    return out.with_name(out.name + ".bag") if fmt == "rosbag1" and out.suffix != ".bag" else out


def _check_replaceable(parts, overwrite: bool) -> None:
    """Refuse to write over an existing ``parts`` (a bag and, for ROS 1, its side file) unless ``overwrite``,
    and even then over anything that is not recognisably a tcp bag (:func:`written_by_tcp_bag`)."""
    for part in parts:
        if not (part.exists() or part.is_symlink()):
            continue
        if not overwrite:
            raise FileExistsError(f"{part} exists already (pass overwrite=True to replace it)")
        if not written_by_tcp_bag(part):
            raise InputError(
                part,
                f"exists and is not a bag written by tcp (no tcp side file {SIDE_FILE} with format "
                f"{SIDE_FORMAT}); not replaced: move it away or choose another destination",
            )


def _write_messages(out: Path, fmt, storage, typestore, topics, msgs):
    """Write ``(ns, key, typename, message)`` messages to a ROS 1 bag file or a ROS 2 bag folder."""
    writer: Ros1Writer | Ros2Writer
    if fmt == "rosbag2":
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Ros2Writer

        plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
        writer, serialize = Ros2Writer(out, version=8, storage_plugin=plugin), typestore.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer as Ros1Writer

        writer, serialize = Ros1Writer(out), typestore.serialize_ros1
    with writer:
        conns = {}
        for ns, key, typename, msg in msgs:
            if key not in conns:
                conns[key] = writer.add_connection(topics[key], typename, typestore=typestore)
            writer.write(conns[key], ns, serialize(msg, typename))


def write_rosbag(
    run: RunLog,
    out_path,
    format="rosbag2",
    storage="sqlite3",
    topics=None,
    image_format="compressed",
    image_encoding="rgb8",
    odometry="odom",
    time_base_ns=0,
    overwrite=False,
    edit=None,
) -> Path:
    """Write ``run`` as a bag plus its side file; returns the bag (a ROS 2 folder or a ROS 1 ``.bag`` file).

    Parameters
    ----------
    format : {'rosbag2', 'rosbag1'}
        A ROS 2 bag folder ``out_path`` (``storage`` sqlite3 or mcap) or a ROS 1 bag file (``.bag`` is
        appended to ``out_path`` when missing).
    topics : mapping, optional
        Topic names by key (``DEFAULT_TOPICS``; ``/camera/image_raw`` for raw images).
    image_format : {'compressed', 'raw'}
        ``CompressedImage`` with the run log's bytes unchanged, or ``Image`` with ``image_encoding``
        (rgb8, bgr8, mono8) pixels.
    odometry : {'odom', 'joint_states'}
        An ``Odometry`` pose topic, or ``JointState`` wheel velocities instead.
    overwrite : bool
        Replace an existing bag at ``out_path`` (and a ROS 1 bag's side file): only one tcp wrote
        (:func:`written_by_tcp_bag`; anything else raises InputError naming it), and only once the new
        one is complete (written under a private name, then swapped in; a failed write keeps the old one).
    edit : callable, optional
        Called with the ``(ns, key, typename, message)`` list before writing; it may change it in place
        (the tests write damaged bags with it).
    """
    _check_writer_options(format, storage, image_format, image_encoding, odometry)
    out = _bag_path(out_path, format)
    parts = [out] if format == "rosbag2" else [out, side_file_path(out)]
    _check_replaceable(parts, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    topics = _writer_topics(topics, image_format, odometry)
    typestore = _typestore(format)
    msgs = bag_messages(run, MessageFactory(typestore), image_format, image_encoding, odometry, time_base_ns)
    if edit is not None:
        edit(msgs)
    side = side_file_mapping(run, topics, time_base_ns)
    # written under private names, then swapped in: an existing bag goes only once the new one is complete
    tmp = {part: private_name(part) for part in parts}
    tmp_side = tmp[out] / SIDE_FILE if format == "rosbag2" else tmp[parts[1]]
    try:
        _write_messages(tmp[out], format, storage, typestore, topics, msgs)
        tmp_side.write_text(yaml.safe_dump(side, sort_keys=False))
        for part in parts:
            replace_path(tmp[part], part)
    finally:
        for t in tmp.values():
            if t.is_dir() and not t.is_symlink():
                shutil.rmtree(t, ignore_errors=True)
            elif t.exists() or t.is_symlink():
                t.unlink()
    return out


def write_rosbag2(
    run: RunLog, out_path, topics=None, storage="sqlite3", time_base_ns=0, overwrite=False, **options
) -> Path:
    """Write ``run`` as a ROS 2 bag folder (``storage`` sqlite3 or mcap); see :func:`write_rosbag`."""
    return write_rosbag(
        run, out_path, "rosbag2", storage, topics, time_base_ns=time_base_ns, overwrite=overwrite, **options
    )


def write_rosbag1(run: RunLog, out_path, topics=None, time_base_ns=0, overwrite=False, **options) -> Path:
    """Write ``run`` as a ROS 1 bag file ``<out_path>.bag``; see :func:`write_rosbag`."""
    return write_rosbag(
        run, out_path, "rosbag1", topics=topics, time_base_ns=time_base_ns, overwrite=overwrite, **options
    )
