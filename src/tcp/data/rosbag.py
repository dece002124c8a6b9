"""ROS bags without ROS (issue 3 B): write a run log as a ROS 1 or ROS 2 bag, read ROS 1 / ROS 2 bags into a RunLog.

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
to a side file (format ``tcp-rosbag-extrinsics``, version 1): ``<bag>/tcp_extrinsics.yaml`` in a ROS 2 bag
folder, ``<name>.tcp_extrinsics.yaml`` beside a ROS 1 ``<name>.bag`` file::

    format: tcp-rosbag-extrinsics
    version: 1
    name: run_000
    time_base_ns: 0          # subtracted from every stamp on reading
    camera: {convention: camera_pose, width, height, K, R, C, distortion}   # as in run.yaml
    robot: {wheel_radius, track_inner_half, wheel_width, wheelbase}
    frame_ids: [0, 1, ...]   # the run log's frame ids, in frame order
    topics: {image, camera_info, imu, odom | joint_states}

:func:`read_rosbag` reads any ROS 1 bag or ROS 2 bag (sqlite3 or MCAP) through ``rosbags.highlevel.AnyReader``
and converts REP-103 to the world frame of SPEC §1 at this boundary (x = -y_ros, y = -z_ros, z = x_ros).
The intrinsics and the lens distortion come from ``CameraInfo``; R, C and the robot geometry from the side
file or the config. Odometry is the ``Odometry`` pose or, without one, the wheel joint velocities of a
``JointState`` topic (eq. 3.1 from the mean left and right wheel velocities, the sides from the joint
names; a straight path from the mean of all wheels where the names do not tell: :func:`wheel_sides`).
The frames' compressed bytes are extracted, without decoding (raw images are stored as PNG, pixel for
pixel), to ``<cache>/bags/<hash>/images/`` so that the RunLog's per-frame path (``image_path``,
``load_image``) is the folder format's.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
from contextlib import ExitStack
from dataclasses import dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np
import yaml

from tcp import G
from tcp.core.cachekey import BAG_FRAME_LIBRARIES, BAG_FRAME_MODULES, cache_root, code_key, files_hash
from tcp.data.pairing import imu_gaps
from tcp.data.runlog import RunLog, integrate_wheel_odometry, path_distance
from tcp.core.errors import ConfigError, InputError
from tcp.core.io import file_lock, private_name, replace_path
from tcp.robot.camera import Calibration
from tcp.robot.geometry import RobotGeometry

log = logging.getLogger(__name__)

SIDE_FILE = "tcp_extrinsics.yaml"
SIDE_FORMAT = "tcp-rosbag-extrinsics"
SIDE_VERSION = 1
CACHE_VERSION = 2

DEFAULT_TOPICS = {
    "image": "/camera/image/compressed",
    "camera_info": "/camera/camera_info",
    "imu": "/imu/data",
    "odom": "/odom",
    "joint_states": "/joint_states",
}
RAW_IMAGE_TOPIC = "/camera/image_raw"  # the writer's image topic for image_format="raw"

_TYPES = {
    "image": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "imu": ("sensor_msgs/msg/Imu",),
    "odom": ("nav_msgs/msg/Odometry",),
    "joint_states": ("sensor_msgs/msg/JointState",),
}
ODOMETRY_KEYS = ("odom", "joint_states")

BAG_FORMATS = ("rosbag2", "rosbag1")
STORAGES = ("sqlite3", "mcap")
IMAGE_FORMATS = ("compressed", "raw")
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}  # channels
# ROS distortion models that are OpenCV's coefficient vectors, and the numbers of coefficients accepted
DISTORTION_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}
WHEEL_JOINTS = ("front_left_wheel_joint", "rear_left_wheel_joint", "front_right_wheel_joint", "rear_right_wheel_joint")
IMU_GAP_ACTIONS = ("skip", "error")


# ---------------------------------------------------------------------------------------------- writing
def _typestore(fmt="rosbag2"):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if fmt == "rosbag2" else Stores.ROS1_NOETIC)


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
    raise ValueError(f"{D.size} distortion coefficients have no ROS distortion model (plumb_bob: 5, rational_polynomial: 8)")


def _image_message(make, run, i, ns, image_format, encoding):
    """(typename, message) of frame ``i``: its compressed bytes unchanged, or its pixels as a raw Image."""
    if image_format == "compressed":
        data = run.image_path(i).read_bytes()
        fmt = "png" if data[:4] == b"\x89PNG" else "jpeg"
        return "sensor_msgs/msg/CompressedImage", make(
            "sensor_msgs/msg/CompressedImage", header=make.header(ns, "camera"), format=fmt, data=np.frombuffer(data, dtype=np.uint8))
    rgb = run.load_image(i)
    pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)}[encoding]
    h, w = rgb.shape[:2]
    return "sensor_msgs/msg/Image", make(
        "sensor_msgs/msg/Image", header=make.header(ns, "camera"), height=h, width=w, encoding=encoding, is_bigendian=0,
        step=w * RAW_ENCODINGS[encoding], data=np.ascontiguousarray(pixels).reshape(-1))


def _camera_info_message(make, cal, ns):
    K = np.asarray(cal.K, float)
    model, D = _ros_distortion(cal.distortion)
    P = np.zeros((3, 4))
    P[:, :3] = K
    roi = make("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return make("sensor_msgs/msg/CameraInfo", header=make.header(ns, "camera"), height=int(cal.height), width=int(cal.width),
                distortion_model=model, d=D, k=K.reshape(-1).copy(), r=np.eye(3).reshape(-1), p=P.reshape(-1),
                binning_x=0, binning_y=0, roi=roi)


def _imu_messages(make, run, base_ns):
    V3, Q = "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion"
    no_cov, o_cov = np.zeros(9), np.zeros(9)
    o_cov[0] = -1.0  # REP: orientation not provided
    for t, az in zip(run.imu_t, run.imu_az):
        ns = _ns(t, base_ns)
        yield ns, "imu", "sensor_msgs/msg/Imu", make(
            "sensor_msgs/msg/Imu", header=make.header(ns, "imu_link"), orientation=make(Q, x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=o_cov, angular_velocity=make(V3, x=0.0, y=0.0, z=0.0), angular_velocity_covariance=no_cov,
            linear_acceleration=make(V3, x=0.0, y=0.0, z=float(az) * G), linear_acceleration_covariance=no_cov)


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
        pose = make("geometry_msgs/msg/Pose", position=make("geometry_msgs/msg/Point", x=float(run.odom_z[j]), y=-float(run.odom_x[j]), z=0.0),
                    orientation=make(Q, x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2)))
        twist = make("geometry_msgs/msg/Twist", linear=make(V3, x=float(v[j]), y=0.0, z=0.0), angular=make(V3, x=0.0, y=0.0, z=-float(w[j])))
        yield ns, "odom", "nav_msgs/msg/Odometry", make(
            "nav_msgs/msg/Odometry", header=make.header(ns, "odom"), child_frame_id="base_link",
            pose=make("geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=cov36),
            twist=make("geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=cov36))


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
        yield ns, "joint_states", "sensor_msgs/msg/JointState", make(
            "sensor_msgs/msg/JointState", header=make.header(ns, "base_link"), name=list(WHEEL_JOINTS),
            position=angle[j].copy(), velocity=omega[j].copy(), effort=np.zeros(0))


def bag_messages(run: RunLog, make: MessageFactory, image_format="compressed", image_encoding="rgb8", odometry="odom",
                 time_base_ns=0) -> list:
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
    for name, value, allowed in (("format", fmt, BAG_FORMATS), ("storage", storage, STORAGES), ("image_format", image_format, IMAGE_FORMATS),
                                 ("image_encoding", image_encoding, tuple(RAW_ENCODINGS)), ("odometry", odometry, ODOMETRY_KEYS)):
        if value not in allowed:
            raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")


def _bag_path(out_path, fmt) -> Path:
    out = Path(out_path)
    return out.with_name(out.name + ".bag") if fmt == "rosbag1" and out.suffix != ".bag" else out


def side_file_path(bag: Path) -> Path:
    """Where the writer puts a bag's side file: inside a ROS 2 bag folder, ``<name>.tcp_extrinsics.yaml`` beside a ``.bag``."""
    bag = Path(bag)
    return bag.with_name(f"{bag.stem}.{SIDE_FILE}") if bag.suffix == ".bag" else bag / SIDE_FILE


def written_by_tcp_bag(path) -> bool:
    """Whether ``path`` is recognisably a bag tcp wrote, or such a bag's side file (neither a link): a ROS 2
    bag folder (``metadata.yaml``) or a ``.bag`` file whose side file (:func:`side_file_path`) is tcp's
    (``format:`` :data:`SIDE_FORMAT`), or that side file itself."""
    path = Path(path)
    if path.is_symlink():
        return False
    if path.name.endswith(SIDE_FILE):
        side = path
    elif (path.is_dir() and (path / "metadata.yaml").is_file()) or (path.is_file() and path.suffix == ".bag"):
        side = side_file_path(path)
    else:
        return False
    try:
        meta = yaml.safe_load(side.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return not side.is_symlink() and isinstance(meta, dict) and meta.get("format") == SIDE_FORMAT


def _check_replaceable(parts, overwrite: bool) -> None:
    """Refuse to write over an existing ``parts`` (a bag and, for ROS 1, its side file) unless ``overwrite``,
    and even then over anything that is not recognisably a tcp bag (:func:`written_by_tcp_bag`)."""
    for part in parts:
        if not (part.exists() or part.is_symlink()):
            continue
        if not overwrite:
            raise FileExistsError(f"{part} exists already (pass overwrite=True to replace it)")
        if not written_by_tcp_bag(part):
            raise InputError(part, f"exists and is not a bag written by tcp (no tcp side file {SIDE_FILE} with format "
                                   f"{SIDE_FORMAT}); not replaced: move it away or choose another destination")


def _write_messages(out: Path, fmt, storage, typestore, topics, msgs):
    """Write ``(ns, key, typename, message)`` messages to a ROS 1 bag file or a ROS 2 bag folder."""
    if fmt == "rosbag2":
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
        writer, serialize = Writer(out, version=8, storage_plugin=plugin), typestore.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(out), typestore.serialize_ros1
    with writer:
        conns = {}
        for ns, key, typename, msg in msgs:
            if key not in conns:
                conns[key] = writer.add_connection(topics[key], typename, typestore=typestore)
            writer.write(conns[key], ns, serialize(msg, typename))


def write_rosbag(run: RunLog, out_path, format="rosbag2", storage="sqlite3", topics=None, image_format="compressed",
                 image_encoding="rgb8", odometry="odom", time_base_ns=0, overwrite=False, edit=None) -> Path:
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
    side = {
        "format": SIDE_FORMAT, "version": SIDE_VERSION, "name": run.name, "time_base_ns": int(time_base_ns),
        "camera": run.calibration.to_dict(), "robot": run.robot.to_dict(),
        "frame_ids": [int(f) for f in run.frame_id], "topics": topics,
        "conventions": "REP-103 in the bag; camera R (camera-to-world), C and robot in the tcp world frame of SPEC §1",
    }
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


def write_rosbag2(run: RunLog, out_path, topics=None, storage="sqlite3", time_base_ns=0, overwrite=False, **options) -> Path:
    """Write ``run`` as a ROS 2 bag folder (``storage`` sqlite3 or mcap); see :func:`write_rosbag`."""
    return write_rosbag(run, out_path, "rosbag2", storage, topics, time_base_ns=time_base_ns, overwrite=overwrite, **options)


def write_rosbag1(run: RunLog, out_path, topics=None, time_base_ns=0, overwrite=False, **options) -> Path:
    """Write ``run`` as a ROS 1 bag file ``<out_path>.bag``; see :func:`write_rosbag`."""
    return write_rosbag(run, out_path, "rosbag1", topics=topics, time_base_ns=time_base_ns, overwrite=overwrite, **options)


# ---------------------------------------------------------------------------------------------- reading
LOCAL_OPTIONS = ("cache_dir", "side_file")  # paths of the machine that reads the bags: never saved in, nor taken from, a model


def shareable_options(options) -> dict:
    """Bag reading options (a mapping of :class:`RosbagConfig` fields) without the machine-local paths
    :data:`LOCAL_OPTIONS`: what a model file may carry of how its training bags were read."""
    return {k: v for k, v in dict(options).items() if k not in LOCAL_OPTIONS}


@dataclass
class RosbagConfig:
    """How to read a bag (``data.bag`` in the Hydra config, ``conf/data/folder.yaml``).

    ``topics``: topic names by key (image, camera_info, imu, odom, joint_states) overriding the side file's,
    which override ``DEFAULT_TOPICS``; a null value keeps the default.
    ``odometry``: ``odom`` (an Odometry pose), ``joint_states`` (wheel joint velocities, rad/s, times the
    robot's wheel radius, averaged over ``wheel_joints`` and integrated) or ``auto`` (odom when its topic
    is in the bag, else joint_states). ``wheel_joints``: the joint names (default: every joint of the
    message), or a mapping name -> sign (+1 / -1) for joints whose positive direction is backwards.
    ``camera`` / ``robot``: mappings as in run.yaml, overriding the side file's; ``camera`` may hold only
    ``R`` and ``C`` (the pose): K, D, width and height always come from CameraInfo.
    ``imu_axis``/``imu_sign``: the IMU axis (x, y or z) pointing up and its sign (+1 when +z is up, REP-103).
    ``image_type``: ``auto``, ``CompressedImage`` or ``Image``.
    ``side_file``: the extrinsics file (default :func:`side_file_path`, or ``tcp_extrinsics.yaml`` beside a .bag).
    ``camera_time_offset``: seconds added to frame times. ``max_imu_gap``: IMU gaps longer than this
    (seconds) are reported at read time, and with ``imu_gap: error`` refused; ``skip`` logs them and the
    pairing skips the frames whose windows reach into them (``imu_gap_in_window``).
    ``cache_dir``: default ``tcp.data.sources.cache_root()``.
    """

    topics: dict = field(default_factory=dict)
    odometry: str = "auto"
    wheel_joints: list | dict | None = None
    imu_axis: str = "z"
    imu_sign: float = 1.0
    image_type: str = "auto"
    camera: dict | None = None
    robot: dict | None = None
    side_file: str | None = None
    time_base_ns: int | None = None  # default: the side file's, else 0
    camera_time_offset: float = 0.0
    max_imu_gap: float | None = None
    imu_gap: str = "skip"
    cache_dir: str | None = None
    name: str | None = None

    @classmethod
    def coerce(cls, config, source="rosbag config") -> "RosbagConfig":
        """A RosbagConfig from None, a RosbagConfig or a mapping; every bad field raises a ConfigError naming it."""
        if config is None:
            c = cls()
        elif isinstance(config, cls):
            c = config
        elif isinstance(config, dict):
            names = {f.name for f in fields(cls)}
            unknown = set(config) - names
            if unknown:
                raise ConfigError(f"{source}: unknown field(s) {sorted(unknown)}; allowed: {sorted(names)}")
            c = cls(**{k: v for k, v in config.items() if not (k == "topics" and v is None)})
        else:
            raise ConfigError(f"{source}: expected a mapping, got {type(config).__name__}")
        c.validate(source)
        return c

    def validate(self, source="rosbag config"):
        def bad(name, expected):
            raise ConfigError(f"{source}.{name} must be {expected}, got {getattr(self, name)!r}")

        if not isinstance(self.topics, dict) or set(self.topics) - set(DEFAULT_TOPICS):
            bad("topics", f"a mapping with keys among {list(DEFAULT_TOPICS)}")
        if any(v is not None and not (isinstance(v, str) and v.startswith("/")) for v in self.topics.values()):
            bad("topics", "topic names starting with '/' (or null for the default)")
        choices = (("odometry", ("auto",) + ODOMETRY_KEYS), ("imu_axis", ("x", "y", "z")),
                   ("image_type", ("auto", "CompressedImage", "Image")), ("imu_gap", IMU_GAP_ACTIONS))
        for name, allowed in choices:
            if getattr(self, name) not in allowed:
                bad(name, f"one of {list(allowed)}")
        if self.imu_sign not in (1, -1):
            bad("imu_sign", "+1 or -1")
        if self.max_imu_gap is not None and not (isinstance(self.max_imu_gap, (int, float)) and self.max_imu_gap > 0):
            bad("max_imu_gap", "a number > 0 (seconds) or null")
        if not isinstance(self.camera_time_offset, (int, float)) or not np.isfinite(self.camera_time_offset):
            bad("camera_time_offset", "a number (seconds)")
        if not _valid_wheel_joints(self.wheel_joints):
            bad("wheel_joints", "null, a non-empty list of joint names or a mapping joint name -> +1 / -1")

    def wheel_signs(self, names):
        """{joint: sign} of the wheel joints, ``names`` (the first message's joints) when none are configured."""
        wj = self.wheel_joints
        if wj is None:
            return {n: 1.0 for n in names}
        return {n: float(s) for n, s in wj.items()} if isinstance(wj, dict) else {n: 1.0 for n in wj}


def _valid_wheel_joints(wj) -> bool:
    if wj is None:
        return True
    if isinstance(wj, dict):
        return bool(wj) and all(isinstance(n, str) and sign in (1, -1) for n, sign in wj.items())
    return isinstance(wj, (list, tuple)) and bool(wj) and all(isinstance(n, str) for n in wj)


@dataclass
class _Stream:
    """The messages of one topic: header stamps (ns) and the deserialised messages, in bag order."""

    topic: str
    where: str
    ns: list = field(default_factory=list)
    msgs: list = field(default_factory=list)
    msgtype: str = ""


def _bag_files(path: Path):
    return sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]


def _cache_key(path: Path, side_path: Path, image_topic: str) -> str:
    """Key of a bag's extracted frames: the bag's path and full content (:func:`tcp.core.cachekey.files_hash`),
    the image topic, the side file, and the bag reader's code."""
    import json

    h = hashlib.sha256(f"{CACHE_VERSION}|{path.resolve()}|{image_topic}".encode())
    h.update(json.dumps(code_key(BAG_FRAME_MODULES, BAG_FRAME_LIBRARIES), sort_keys=True).encode())
    h.update(f"|{files_hash(_bag_files(path))}".encode())
    if side_path.is_file():
        h.update(side_path.read_bytes())
    return h.hexdigest()[:16]


def _times(msg_ns, where, base_ns):
    t = (np.asarray(msg_ns, dtype=np.int64) - int(base_ns)) / 1e9
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        kind = "duplicate" if step[bad[0]] == 0 else "unsorted"
        raise InputError(where, f"message {i} at t={t[i]:.9f} s: {kind} header stamp (previous {t[i - 1]:.9f} s; times must increase strictly)")
    return t


def _finite(a, t, where, what):
    bad = np.flatnonzero(~np.all(np.isfinite(np.asarray(a, float).reshape(len(t), -1)), axis=1))
    if bad.size:
        raise InputError(where, f"message {bad[0]} at t={t[bad[0]]:.9f} s: non-finite {what} ({bad.size} such messages)")


def _image_bytes(msg, msgtype, where):
    """(bytes, ext) of one image message: compressed bytes as they are, a raw Image encoded as PNG (lossless)."""
    if msgtype.endswith("CompressedImage"):
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        if data[:2] == b"\xff\xd8":
            return data, "jpg"
        if data[:4] == b"\x89PNG":
            return data, "png"
        raise InputError(where, f"CompressedImage format {msg.format!r}: data is neither JPEG nor PNG")
    enc = msg.encoding.lower()
    ch = RAW_ENCODINGS.get(enc)
    if ch is None:
        raise InputError(where, f"Image encoding {msg.encoding!r} not supported (expected one of {', '.join(RAW_ENCODINGS)})")
    raw = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < msg.width * ch or raw.size != msg.height * msg.step:
        raise InputError(where, f"Image data size {raw.size} does not match height {msg.height} x step {msg.step} "
                                f"(width {msg.width} x {ch} bytes at least)")
    img = raw.reshape(msg.height, msg.step)[:, : msg.width * ch].reshape(msg.height, msg.width, ch)
    if enc == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError(where, "cannot encode the raw image as PNG")
    return buf.tobytes(), "png"


def _read_side_file(path: Path, cfg: RosbagConfig):
    """(side file path, its mapping or {} when there is none)."""
    if cfg.side_file:
        side_path = Path(cfg.side_file).expanduser()
    elif path.is_dir():
        side_path = path / SIDE_FILE
    else:
        side_path = side_file_path(path)
        if not side_path.is_file():
            side_path = path.with_name(SIDE_FILE)
    if not side_path.is_file():
        return side_path, {}
    try:
        side = yaml.safe_load(side_path.read_text()) or {}
    except yaml.YAMLError as e:
        raise InputError(side_path, f"malformed YAML: {e}") from None
    if not isinstance(side, dict) or side.get("format") != SIDE_FORMAT:
        raise InputError(side_path, f"field 'format' must be {SIDE_FORMAT!r}")
    return side_path, side


def _side_time_base(side: dict, side_path) -> int:
    """The side file's ``time_base_ns`` (0 when absent): an integer number of nanoseconds."""
    base = side.get("time_base_ns", 0)
    if isinstance(base, bool) or not isinstance(base, int) or not -2**63 <= base < 2**63:
        raise InputError(side_path, f"field 'time_base_ns' must be an integer (nanoseconds subtracted from every stamp), got {base!r}")
    return base


def side_frame_ids(side: dict, n_frames: int, side_path) -> np.ndarray:
    """The side file's ``frame_ids`` (one distinct integer per image message, in bag order) as int64.

    Absent (or no side file): ``0 .. n_frames - 1``. Anything else, a list of the wrong length included, is
    an InputError naming the side file and the field: a frame id is never guessed.
    """
    fids = side.get("frame_ids")
    if fids is None:
        return np.arange(n_frames, dtype=np.int64)
    where = "field 'frame_ids'"
    if not isinstance(fids, list):
        raise InputError(side_path, f"{where} must be a list of {n_frames} integers (one per image message), got {type(fids).__name__}")
    bad = [v for v in fids if not isinstance(v, int) or isinstance(v, bool)]
    if bad:
        raise InputError(side_path, f"{where} must hold integers, got {bad[0]!r} ({len(bad)} such values)")
    if len(fids) != n_frames:
        raise InputError(side_path, f"{where} has {len(fids)} ids but the bag has {n_frames} image messages; expected one id per message")
    if len(set(fids)) != len(fids):
        dup = next(v for v in fids if fids.count(v) > 1)
        raise InputError(side_path, f"{where} holds the id {dup} more than once; expected distinct ids")
    if any(not -2**63 <= v < 2**63 for v in fids):
        raise InputError(side_path, f"{where} holds an id outside the 64-bit integer range")
    return np.asarray(fids, dtype=np.int64)


def _resolve_topics(side, cfg):
    side_topics = side.get("topics") if isinstance(side.get("topics"), dict) else {}
    given = {k: v for k, v in cfg.topics.items() if v is not None}
    return {**DEFAULT_TOPICS, **{k: v for k, v in side_topics.items() if k in DEFAULT_TOPICS and v}, **given}


def _listing(present):
    return ", ".join(f"{t} ({m})" for t, m in sorted(present.items())) or "none"


def _odometry_key(cfg, topics, present, path):
    """Which odometry the bag gives: the configured one, or with ``auto`` Odometry before JointState."""
    if cfg.odometry != "auto":
        return cfg.odometry
    for key in ODOMETRY_KEYS:
        if topics[key] in present:
            return key
    raise InputError(path, f"neither an odometry topic {topics['odom']!r} (nav_msgs/Odometry) nor a joint-state topic "
                           f"{topics['joint_states']!r} (sensor_msgs/JointState) found; topics in the bag: {_listing(present)}")


def _check_topic(key, topic, present, cfg, path):
    if topic not in present:
        hint = " (set topics.odom, or odometry: joint_states to integrate wheel velocities)" if key == "odom" else ""
        raise InputError(path, f"topic {topic!r} ({key}) not found{hint}; topics in the bag: {_listing(present)}")
    want = _TYPES[key] if not (key == "image" and cfg.image_type != "auto") else (f"sensor_msgs/msg/{cfg.image_type}",)
    norm = [w.replace("/msg/", "/") for w in want]
    if present[topic] not in want and present[topic].replace("/msg/", "/") not in norm:
        raise InputError(path, f"topic {topic!r} has type {present[topic]}, expected {' or '.join(want)}")


def _read_streams(path: Path, topics, cfg, frames=None) -> dict:
    """{key: _Stream} of the image, camera_info, imu and odometry topics (odometry under "odom" or "joint_states").

    With ``frames`` (a :class:`_FrameSink`) each image message goes to it as it is read and only its stamp
    is kept: a bag's images are never all in memory."""
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([path], default_typestore=_typestore()) as reader:
            present = {c.topic: c.msgtype for c in reader.connections}
            keys = ("image", "camera_info", "imu", _odometry_key(cfg, topics, present, path))
            for key in keys:
                _check_topic(key, topics[key], present, cfg, path)
            streams = {k: _Stream(topics[k], f"{path} topic {topics[k]}", msgtype=present[topics[k]]) for k in keys}
            by_topic = {topics[k]: k for k in keys}
            conns = [c for c in reader.connections if c.topic in by_topic]
            for conn, ns, raw in reader.messages(connections=conns):
                s = streams[by_topic[conn.topic]]
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as e:  # noqa: BLE001 - any decoding failure is bad input
                    raise InputError(path, f"topic {conn.topic!r}, message at bag time {ns / 1e9:.9f} s: cannot deserialize ({e})") from None
                st = msg.header.stamp
                s.ns.append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
                if frames is not None and s is streams["image"]:
                    frames.add(len(s.ns) - 1, s.ns[-1], msg, s.msgtype)
                else:
                    s.msgs.append(msg)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - rosbags/sqlite/mcap raise many kinds on a damaged file
        raise InputError(path, f"cannot read bag (truncated or corrupt?): {type(e).__name__}: {e}") from None
    for key, s in streams.items():
        if not s.ns:
            raise InputError(path, f"topic {s.topic!r} ({key}) has no messages")
    return streams


# ---- camera
def _info_field(info, name):
    """A CameraInfo array field: ROS 2 spells it k, d; ROS 1 K, D."""
    return np.asarray(getattr(info, name.lower()) if hasattr(info, name.lower()) else getattr(info, name.upper()), float)


def camera_info_distortion(info, where) -> np.ndarray:
    """OpenCV distortion coefficients of a CameraInfo (empty for none); an unsupported model is an InputError."""
    D = _info_field(info, "d").ravel()
    model = str(info.distortion_model)
    if D.size == 0 or (not model and not np.any(D)):
        return np.zeros(0)
    if model not in DISTORTION_MODELS:
        raise InputError(where, f"distortion_model {model!r} is not supported (expected {' or '.join(DISTORTION_MODELS)}, "
                                f"OpenCV's k1, k2, p1, p2[, k3[, k4, k5, k6]]); rectify the images first, or publish "
                                f"CameraInfo of the rectified stream")
    if D.size not in DISTORTION_MODELS[model]:
        raise InputError(where, f"distortion_model {model!r} takes {' or '.join(map(str, DISTORTION_MODELS[model]))} coefficients, got {D.size}")
    if not np.all(np.isfinite(D)):
        raise InputError(where, f"non-finite distortion coefficients {D.tolist()}")
    return np.zeros(0) if not np.any(D) else D


def _check_constant_camera_info(stream: _Stream, base_ns):
    """tcp has one calibration per run: every CameraInfo must repeat the first one's size, K and D."""
    def sig(m):
        return (int(m.width), int(m.height), _info_field(m, "k").tobytes(), _info_field(m, "d").tobytes(), str(m.distortion_model))

    first = sig(stream.msgs[0])
    for i, m in enumerate(stream.msgs):
        if sig(m) != first:
            t = (stream.ns[i] - int(base_ns)) / 1e9
            raise InputError(stream.where, f"message {i} at t={t:.9f} s: the calibration (size, K, D or distortion_model) "
                                           f"differs from the first message's; expected one calibration per bag")


def _calibration(stream: _Stream, side, cfg, side_path, base_ns) -> Calibration:
    """Intrinsics and distortion from the first CameraInfo, the pose from the config or the side file."""
    _check_constant_camera_info(stream, base_ns)
    info = stream.msgs[0]
    cam = dict(side.get("camera") or {})
    cam.update(cfg.camera or {})
    if "R" not in cam or "C" not in cam:
        raise InputError(stream.where, f"camera extrinsics (R, C) not given: neither in {side_path} nor in config 'camera'")
    cam.update({"convention": "camera_pose", "K": _info_field(info, "k").reshape(3, 3).tolist(), "width": int(info.width),
                "height": int(info.height), "distortion": camera_info_distortion(info, stream.where).tolist()})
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
    text = (f"IMU gap of {t1 - t0:.6f} s from t={t0:.6f} s to t={t1:.6f} s exceeds max_imu_gap={cfg.max_imu_gap} s"
            + (f" ({n} such gaps, the longest {np.max(gaps[:, 1] - gaps[:, 0]):.6f} s)" if n > 1 else ""))
    if cfg.imu_gap == "error":
        raise InputError(where, text)
    log.warning("%s: %s; frames whose motion windows reach into a gap are skipped (imu_gap_in_window)", where, text)
    return gaps.tolist()


# ---- odometry
def _odometry_from_pose(stream: _Stream, base_ns):
    """REP-103 pose -> z = x_ros, x = -y_ros, heading = -yaw; path distance along the positions."""
    t = _times(stream.ns, stream.where, base_ns)
    pq = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                    m.pose.pose.orientation.z, m.pose.pose.orientation.w] for m in stream.msgs], float)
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
            raise InputError(stream.where, f"message {i} at t={t[i]:.9f} s: {vel.size} velocities for {len(names)} joints "
                                           f"(wheel odometry needs the velocity of every joint named)")
        missing = [n for n in signs if n not in names]
        if missing:
            raise InputError(stream.where, f"message {i} at t={t[i]:.9f} s: wheel joint(s) {missing} not in the message's joints {names}")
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


# ---- frames
class _FrameSink:
    """Writes each image message's bytes (:func:`_image_bytes`) under ``root`` as the bag is read, into a
    folder private to this process renamed to ``root`` by :meth:`commit` (an interrupted read leaves no half
    cache); a complete earlier extraction (``frames.txt`` and its files) is reused without writing anything.
    While it extracts, the sink holds ``root``'s file lock (:func:`tcp.core.io.file_lock`): another process
    reading the same bag waits, then reuses the frames this one wrote."""

    def __init__(self, root: Path, where: str, base_ns: int, offset: float):
        self.root, self.where, self.base_ns, self.offset = root, where, int(base_ns), float(offset)
        self.tmp = None
        self._lock = None
        self.cached = self._complete()
        if self.cached is None:
            self._lock = ExitStack()
            self._lock.enter_context(file_lock(root))
            self.cached = self._complete()  # extracted by another process while this one waited
            if self.cached is None:  # with the lock held, other build folders are left by reads that died
                for stale in [root.with_name(root.name + ".partial"), *root.parent.glob(f".{root.name}.*.partial")]:
                    if stale.is_dir():
                        shutil.rmtree(stale)
            else:
                self.release()
        self.files = []

    def _complete(self) -> list | None:
        index = self.root / "frames.txt"
        if index.is_file():
            files = index.read_text().split()
            if all((self.root / f).is_file() for f in files):
                return files
        return None

    def add(self, i: int, ns: int, msg, msgtype: str) -> None:
        if self.cached is not None:
            return
        if self.tmp is None:
            self.tmp = private_name(self.root)
            (self.tmp / "images").mkdir(parents=True)
        t = (ns - self.base_ns) / 1e9 + self.offset
        b, ext = _image_bytes(msg, msgtype, f"{self.where} (message {i} at t={t:.9f} s)")
        rel = f"images/{i:06d}.{ext}"
        (self.tmp / rel).write_bytes(b)
        self.files.append(rel)

    def commit(self, frame_id) -> list | None:
        """The frames' paths relative to ``root``, named by ``frame_id``; ``None`` when the reused cache
        does not hold one file per image message (then read the bag again without it)."""
        try:
            if self.cached is not None:
                return self.cached if len(self.cached) == len(frame_id) else None
            if self.tmp is None:
                self.tmp = private_name(self.root)
                (self.tmp / "images").mkdir(parents=True)
            files = []
            for i, rel in enumerate(self.files):
                named = f"images/{int(frame_id[i]):06d}{Path(rel).suffix}"
                files.append(named)
            if files != self.files:  # side-file frame ids: rename in two steps (new names may collide with old)
                for rel in self.files:
                    (self.tmp / rel).rename(self.tmp / (rel + ".tmp"))
                for rel, named in zip(self.files, files):
                    (self.tmp / (rel + ".tmp")).rename(self.tmp / named)
            (self.tmp / "frames.txt").write_text("\n".join(files) + "\n")
            if self.root.exists():
                shutil.rmtree(self.root)
            self.tmp.rename(self.root)
            self.tmp = None
            return files
        finally:
            self.release()

    def release(self) -> None:
        """Remove an uncommitted extraction and release the lock (also when reading the bag failed)."""
        if self.tmp is not None and self.tmp.is_dir():
            shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp = None
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __del__(self):
        self.release()


def _cache_dir(cfg) -> Path:
    if cfg.cache_dir is not None:
        return Path(cfg.cache_dir)

    return cache_root()


def read_rosbag(path, config=None) -> RunLog:
    """Read a ROS 1 bag (``.bag`` file) or ROS 2 bag (directory; sqlite3 or MCAP) into a RunLog.

    ``config``: a :class:`RosbagConfig` or a mapping of its fields. Every problem raises InputError naming
    the bag, the topic and the message time.
    """
    cfg = RosbagConfig.coerce(config)
    path = Path(path)
    if not path.exists():
        raise InputError(path, "bag not found")
    side_path, side = _read_side_file(path, cfg)
    base_ns = cfg.time_base_ns if cfg.time_base_ns is not None else _side_time_base(side, side_path)
    topics = _resolve_topics(side, cfg)
    root = _cache_dir(cfg) / "bags" / _cache_key(path, side_path, topics["image"])
    frames = _FrameSink(root, f"{path} topic {topics['image']}", base_ns, cfg.camera_time_offset)
    try:  # whatever fails, the sink's lock and private folder go now, not when it is collected
        streams = _read_streams(path, topics, cfg, frames)

        calibration = _calibration(streams["camera_info"], side, cfg, side_path, base_ns)
        robot_d = cfg.robot if cfg.robot is not None else side.get("robot")
        robot = RobotGeometry() if robot_d is None else RobotGeometry.from_dict(robot_d, source=f"{side_path} (robot)")
        t_imu, az, gaps = _imu(streams["imu"], cfg, base_ns)
        if "odom" in streams:
            t_odo, z, x, heading, s = _odometry_from_pose(streams["odom"], base_ns)
            heading_source = "odometry pose"
        else:
            t_odo, z, x, heading, s, heading_source = _odometry_from_joints(streams["joint_states"], cfg, robot, base_ns)

        images = streams["image"]
        t_fr = _times(images.ns, images.where, base_ns) + float(cfg.camera_time_offset)
        frame_id = side_frame_ids(side, t_fr.size, side_path)
        files = frames.commit(frame_id)
    finally:
        frames.release()
    if files is None:  # a damaged frame cache: remove it (holding its lock, as every writer of it does), extract again
        with file_lock(root):
            if root.exists():
                shutil.rmtree(root)
        return read_rosbag(path, cfg)

    name = cfg.name or side.get("name") or path.stem
    odometry = "odom" if "odom" in streams else "joint_states"
    return RunLog(
        root=root, name=str(name), calibration=calibration, robot=robot,
        frame_id=frame_id, frame_t=t_fr, frame_file=np.asarray(files, dtype=object),
        imu_t=t_imu, imu_az=az, odom_t=t_odo, odom_z=z, odom_x=x, odom_heading=heading, odom_s=s,
        meta={"format": "rosbag", "bag": str(path), "topics": {k: topics[k] for k in streams}, "odometry": odometry,
              "heading": heading_source,
              "side_file": str(side_path) if side else None, "imu_gaps": gaps},
    )
