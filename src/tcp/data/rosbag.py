"""ROS bags without ROS (issue 3 B): write a run log as a ROS 2 bag, read ROS 1 / ROS 2 bags into a RunLog.

Uses the pure-Python ``rosbags`` package. Topics written by :func:`write_rosbag2` (``DEFAULT_TOPICS``):

``/camera/image/compressed``  ``sensor_msgs/msg/CompressedImage``  the run log's JPEG/PNG bytes unchanged
``/camera/camera_info``       ``sensor_msgs/msg/CameraInfo``       K, D, width, height (one per frame)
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

Times are ``header.stamp`` and the bag's receive time, both ``time_base_ns + round(t * 1e9)``.

The camera pose (our ``R``, ``C``) and the robot geometry have no place in these messages; they are written
to a side file ``<bag>/tcp_extrinsics.yaml`` (format ``tcp-rosbag-extrinsics``, version 1)::

    format: tcp-rosbag-extrinsics
    version: 1
    name: run_000
    time_base_ns: 0          # subtracted from every stamp on reading
    camera: {convention: camera_pose, width, height, K, R, C, distortion}   # as in run.yaml
    robot: {wheel_radius, track_inner_half, wheel_width, wheelbase}
    frame_ids: [0, 1, ...]   # the run log's frame ids, in frame order
    topics: {image, camera_info, imu, odom}

:func:`read_rosbag` reads any ROS 1 bag or ROS 2 bag (sqlite3 or MCAP) through ``rosbags.highlevel.AnyReader``
and converts REP-103 to the world frame of SPEC §1 at this boundary (x = -y_ros, y = -z_ros, z = x_ros).
The intrinsics come from ``CameraInfo``; R, C and the robot geometry from the side file or the config. The
frames' compressed bytes are extracted, without decoding, to ``<cache>/bags/<hash>/images/`` so that the
RunLog's per-frame path (``image_path``, ``load_image``) is the folder format's.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import cv2
import numpy as np
import yaml

from tcp import G
from tcp.camera import Calibration
from tcp.data.runlog import RunLog, path_distance
from tcp.errors import InputError
from tcp.geometry import RobotGeometry

SIDE_FILE = "tcp_extrinsics.yaml"
SIDE_FORMAT = "tcp-rosbag-extrinsics"
SIDE_VERSION = 1
CACHE_VERSION = 1

DEFAULT_TOPICS = {
    "image": "/camera/image/compressed",
    "camera_info": "/camera/camera_info",
    "imu": "/imu/data",
    "odom": "/odom",
}

_TYPES = {
    "image": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "imu": ("sensor_msgs/msg/Imu",),
    "odom": ("nav_msgs/msg/Odometry",),
}


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _ns(t, base_ns=0) -> int:
    return int(base_ns) + int(round(float(t) * 1e9))


def _stamp(ts, ns):
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _header(ts, ns, frame):
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, ns), frame_id=frame)


def write_rosbag2(run: RunLog, out_path, topics=DEFAULT_TOPICS, storage="sqlite3", time_base_ns=0, overwrite=False) -> Path:
    """Write ``run`` as a ROS 2 bag directory ``out_path`` (storage ``sqlite3`` or ``mcap``) plus its side file.

    Returns the bag directory. The image bytes go in unchanged (format ``jpeg`` or ``png``).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
    if storage not in plugins:
        raise ValueError(f"storage must be one of {list(plugins)}, got {storage!r}")
    topics = {**DEFAULT_TOPICS, **dict(topics)}
    out = Path(out_path)
    if out.exists():
        if not overwrite:
            raise FileExistsError(f"{out} exists already (pass overwrite=True to replace it)")
        shutil.rmtree(out)
    ts = _typestore()
    T = ts.types
    cal, robot = run.calibration, run.robot
    msgs = []  # (ns, key, message)

    K = np.asarray(cal.K, float)
    D = np.asarray(cal.distortion, float)
    P = np.zeros((3, 4))
    P[:, :3] = K
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    for i in range(run.frame_id.size):
        ns = _ns(run.frame_t[i], time_base_ns)
        data = run.image_path(i).read_bytes()
        fmt = "png" if data[:4] == b"\x89PNG" else "jpeg"
        msgs.append((ns, "image", T["sensor_msgs/msg/CompressedImage"](
            header=_header(ts, ns, "camera"), format=fmt, data=np.frombuffer(data, dtype=np.uint8))))
        msgs.append((ns, "camera_info", T["sensor_msgs/msg/CameraInfo"](
            header=_header(ts, ns, "camera"), height=int(cal.height), width=int(cal.width),
            distortion_model="rational_polynomial" if D.size == 8 else "plumb_bob",
            d=D.copy(), k=K.reshape(-1).copy(), r=np.eye(3).reshape(-1), p=P.reshape(-1).copy(),
            binning_x=0, binning_y=0, roi=roi)))

    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    no_cov = np.zeros(9)
    o_cov = np.zeros(9)
    o_cov[0] = -1.0  # REP: orientation not provided
    for t, az in zip(run.imu_t, run.imu_az):
        ns = _ns(t, time_base_ns)
        msgs.append((ns, "imu", T["sensor_msgs/msg/Imu"](
            header=_header(ts, ns, "imu_link"), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=o_cov,
            angular_velocity=V3(x=0.0, y=0.0, z=0.0), angular_velocity_covariance=no_cov,
            linear_acceleration=V3(x=0.0, y=0.0, z=float(az) * G), linear_acceleration_covariance=no_cov)))

    # signed forward speed and yaw rate, for consumers that integrate the twist (the reader uses the pose)
    t_o = run.odom_t
    if t_o.size > 1:
        with np.errstate(divide="ignore", invalid="ignore"):  # duplicate stamps: written as they are, rejected on reading
            dz, dx = np.gradient(run.odom_z, t_o), np.gradient(run.odom_x, t_o)
            v = dz * np.cos(run.odom_heading) + dx * np.sin(run.odom_heading)
            w = np.gradient(run.odom_heading, t_o)
    else:
        v = w = np.zeros_like(t_o)
    Pose, Point = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"]
    Twist = T["geometry_msgs/msg/Twist"]
    cov36 = np.zeros(36)
    for j in range(t_o.size):
        ns = _ns(t_o[j], time_base_ns)
        yaw = -float(run.odom_heading[j])
        pose = Pose(position=Point(x=float(run.odom_z[j]), y=-float(run.odom_x[j]), z=0.0),
                    orientation=Q(x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2)))
        twist = Twist(linear=V3(x=float(v[j]), y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=-float(w[j])))
        msgs.append((ns, "odom", T["nav_msgs/msg/Odometry"](
            header=_header(ts, ns, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov36),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov36))))

    msgs.sort(key=lambda m: m[0])  # stable: bag time order
    with Writer(out, version=8, storage_plugin=plugins[storage]) as writer:
        conns = {key: writer.add_connection(topics[key], _TYPES[key][0], typestore=ts) for key in DEFAULT_TOPICS}
        for ns, key, msg in msgs:
            writer.write(conns[key], ns, ts.serialize_cdr(msg, _TYPES[key][0]))
    side = {
        "format": SIDE_FORMAT, "version": SIDE_VERSION, "name": run.name, "time_base_ns": int(time_base_ns),
        "camera": cal.to_dict(), "robot": robot.to_dict(),
        "frame_ids": [int(f) for f in run.frame_id], "topics": {k: topics[k] for k in DEFAULT_TOPICS},
        "conventions": "REP-103 in the bag; camera R (camera-to-world), C and robot in the tcp world frame of SPEC §1",
    }
    (out / SIDE_FILE).write_text(yaml.safe_dump(side, sort_keys=False))
    return out


# ---------------------------------------------------------------------------------------------- reading
@dataclass
class RosbagConfig:
    """How to read a bag. ``camera`` / ``robot``: mappings as in run.yaml, overriding the side file's.

    ``camera`` may hold only ``R`` and ``C`` (the pose); K, D, width and height then come from CameraInfo.
    ``imu_axis``/``imu_sign``: the IMU axis (x, y or z) pointing up and its sign (+1 when +z is up, REP-103).
    ``image_type``: ``auto``, ``CompressedImage`` or ``Image``. ``cache_dir``: default ``tcp.data.sources.cache_root()``.
    """

    topics: dict = field(default_factory=lambda: dict(DEFAULT_TOPICS))
    imu_axis: str = "z"
    imu_sign: float = 1.0
    image_type: str = "auto"
    camera: dict | None = None
    robot: dict | None = None
    side_file: str | None = None  # default <bag>/tcp_extrinsics.yaml (or next to a ROS 1 .bag file)
    time_base_ns: int | None = None  # default: the side file's, else 0
    camera_time_offset: float = 0.0  # seconds added to frame times
    cache_dir: str | None = None
    name: str | None = None

    @classmethod
    def coerce(cls, config) -> "RosbagConfig":
        if config is None:
            return cls()
        if isinstance(config, cls):
            return config
        if not isinstance(config, dict):
            raise InputError("rosbag config", f"expected a mapping, got {type(config).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = set(config) - names
        if unknown:
            raise InputError("rosbag config", f"unknown field(s) {sorted(unknown)}; allowed: {sorted(names)}")
        c = cls(**config)
        return replace(c, topics={**DEFAULT_TOPICS, **dict(c.topics or {})})


def _bag_files(path: Path):
    return sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]


def _cache_key(path: Path) -> str:
    h = hashlib.sha256(f"{CACHE_VERSION}|{path.resolve()}".encode())
    for p in _bag_files(path):
        st = p.stat()
        h.update(f"|{p.name}:{st.st_size}:{st.st_mtime_ns}".encode())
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
    """(bytes, ext) of one image message: compressed bytes as they are, a raw Image encoded as PNG."""
    if msgtype.endswith("CompressedImage"):
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        if data[:2] == b"\xff\xd8":
            return data, "jpg"
        if data[:4] == b"\x89PNG":
            return data, "png"
        raise InputError(where, f"CompressedImage format {msg.format!r}: data is neither JPEG nor PNG")
    enc = msg.encoding.lower()
    ch = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(enc)
    if ch is None:
        raise InputError(where, f"Image encoding {msg.encoding!r} not supported (rgb8, bgr8, mono8)")
    raw = np.asarray(msg.data, dtype=np.uint8)
    try:
        img = raw.reshape(msg.height, msg.step)[:, : msg.width * ch].reshape(msg.height, msg.width, ch)
    except ValueError:
        raise InputError(where, f"Image data size {raw.size} does not match {msg.height}x{msg.step}") from None
    if enc == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError(where, "cannot encode the raw image as PNG")
    return buf.tobytes(), "png"


def read_rosbag(path, config=None) -> RunLog:
    """Read a ROS 1 bag (``.bag`` file) or ROS 2 bag (directory; sqlite3 or MCAP) into a RunLog.

    Every problem raises InputError naming the bag, the topic and the message time.
    """
    from rosbags.highlevel import AnyReader

    cfg = RosbagConfig.coerce(config)
    path = Path(path)
    if not path.exists():
        raise InputError(path, "bag not found")
    if cfg.imu_axis not in ("x", "y", "z"):
        raise InputError("rosbag config", f"imu_axis must be x, y or z, got {cfg.imu_axis!r}")
    if cfg.image_type not in ("auto", "CompressedImage", "Image"):
        raise InputError("rosbag config", f"image_type must be auto, CompressedImage or Image, got {cfg.image_type!r}")

    side_path = Path(cfg.side_file) if cfg.side_file else (path / SIDE_FILE if path.is_dir() else path.with_name(SIDE_FILE))
    side = {}
    if side_path.is_file():
        try:
            side = yaml.safe_load(side_path.read_text()) or {}
        except yaml.YAMLError as e:
            raise InputError(side_path, f"malformed YAML: {e}") from None
        if not isinstance(side, dict) or side.get("format") != SIDE_FORMAT:
            raise InputError(side_path, f"field 'format' must be {SIDE_FORMAT!r}")
    base_ns = cfg.time_base_ns if cfg.time_base_ns is not None else int(side.get("time_base_ns", 0))
    topics = cfg.topics

    data = {k: {"ns": [], "msg": []} for k in DEFAULT_TOPICS}
    try:
        with AnyReader([path], default_typestore=_typestore()) as reader:
            present = {c.topic: c.msgtype for c in reader.connections}
            conns = []
            for key in DEFAULT_TOPICS:
                topic = topics[key]
                if topic not in present:
                    listing = ", ".join(f"{t} ({m})" for t, m in sorted(present.items())) or "none"
                    raise InputError(path, f"topic {topic!r} ({key}) not found; topics in the bag: {listing}")
                want = _TYPES[key] if not (key == "image" and cfg.image_type != "auto") else (f"sensor_msgs/msg/{cfg.image_type}",)
                if present[topic] not in want and present[topic].replace("/msg/", "/") not in [w.replace("/msg/", "/") for w in want]:
                    raise InputError(path, f"topic {topic!r} has type {present[topic]}, expected {' or '.join(want)}")
                conns += [c for c in reader.connections if c.topic == topic]
            by_topic = {topics[k]: k for k in DEFAULT_TOPICS}
            for conn, ns, raw in reader.messages(connections=conns):
                key = by_topic[conn.topic]
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as e:  # noqa: BLE001 - any decoding failure is bad input
                    raise InputError(path, f"topic {conn.topic!r}, message at bag time {ns / 1e9:.9f} s: cannot deserialize ({e})") from None
                st = msg.header.stamp
                data[key]["ns"].append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
                data[key]["msg"].append((msg, conn.msgtype))
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - rosbags/sqlite/mcap raise many kinds on a damaged file
        raise InputError(path, f"cannot read bag (truncated or corrupt?): {type(e).__name__}: {e}") from None

    for key in DEFAULT_TOPICS:
        if not data[key]["ns"]:
            raise InputError(path, f"topic {topics[key]!r} ({key}) has no messages")
    where = {k: f"{path} topic {topics[k]}" for k in DEFAULT_TOPICS}

    # camera: intrinsics from the first CameraInfo, pose from config / side file
    info = data["camera_info"]["msg"][0][0]
    cam = dict(side.get("camera") or {})
    cam.update(cfg.camera or {})
    if "R" not in cam or "C" not in cam:
        raise InputError(where["camera_info"], f"camera extrinsics (R, C) not given: neither in {side_path} nor in config 'camera'")
    k = np.asarray(info.k if hasattr(info, "k") else info.K, float)  # ROS 2: k, d; ROS 1: K, D
    dist = np.asarray(info.d if hasattr(info, "d") else info.D, float)
    cam.update({"convention": "camera_pose", "K": k.reshape(3, 3).tolist(), "width": int(info.width), "height": int(info.height),
                "distortion": dist.tolist()})
    cam.pop("t", None)
    calibration = Calibration.from_dict(cam, source=where["camera_info"])
    robot_d = cfg.robot if cfg.robot is not None else side.get("robot")
    robot = RobotGeometry() if robot_d is None else RobotGeometry.from_dict(robot_d, source=f"{side_path} (robot)")

    # IMU: vertical specific force in g
    t_imu = _times(data["imu"]["ns"], where["imu"], base_ns)
    az = np.array([getattr(m.linear_acceleration, cfg.imu_axis) for m, _ in data["imu"]["msg"]], float) * float(cfg.imu_sign) / G
    _finite(az, t_imu, where["imu"], f"linear_acceleration.{cfg.imu_axis}")

    # odometry: REP-103 pose -> z = x_ros, x = -y_ros, heading = -yaw
    t_odo = _times(data["odom"]["ns"], where["odom"], base_ns)
    pq = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                    m.pose.pose.orientation.z, m.pose.pose.orientation.w] for m, _ in data["odom"]["msg"]], float)
    _finite(pq, t_odo, where["odom"], "pose")
    qx, qy, qz, qw = pq[:, 2], pq[:, 3], pq[:, 4], pq[:, 5]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    z, x, heading = pq[:, 0], -pq[:, 1], np.unwrap(-yaw)
    s = path_distance(z, x)

    # frames: extract the bytes to the cache, once per bag version
    t_fr = _times(data["image"]["ns"], where["image"], base_ns) + float(cfg.camera_time_offset)
    F = t_fr.size
    fids = side.get("frame_ids")
    frame_id = np.asarray(fids, dtype=np.int64) if isinstance(fids, list) and len(fids) == F else np.arange(F, dtype=np.int64)
    if cfg.cache_dir is None:
        from tcp.data.sources import cache_root

        cache = cache_root()
    else:
        cache = Path(cfg.cache_dir)
    root = cache / "bags" / _cache_key(path)
    index_path = root / "frames.txt"
    files = None
    if index_path.is_file():
        files = index_path.read_text().split()
        if len(files) != F or not all((root / f).is_file() for f in files):
            files = None
    if files is None:
        tmp = root.with_name(root.name + ".partial")
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "images").mkdir(parents=True)
        files = []
        for i, (msg, mt) in enumerate(data["image"]["msg"]):
            b, ext = _image_bytes(msg, mt, f"{where['image']} (message {i} at t={t_fr[i]:.9f} s)")
            rel = f"images/{int(frame_id[i]):06d}.{ext}"
            (tmp / rel).write_bytes(b)
            files.append(rel)
        (tmp / "frames.txt").write_text("\n".join(files) + "\n")
        if root.exists():
            shutil.rmtree(root)
        tmp.rename(root)

    name = cfg.name or side.get("name") or path.stem
    return RunLog(
        root=root, name=str(name), calibration=calibration, robot=robot,
        frame_id=frame_id, frame_t=t_fr, frame_file=np.asarray(files, dtype=object),
        imu_t=t_imu, imu_az=az, odom_t=t_odo, odom_z=z, odom_x=x, odom_heading=heading, odom_s=s,
        meta={"format": "rosbag", "bag": str(path), "topics": dict(topics), "side_file": str(side_path) if side else None},
    )
