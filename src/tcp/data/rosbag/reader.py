"""Read a ROS 1 or ROS 2 bag into a RunLog (:func:`read_rosbag`).

:func:`read_rosbag` reads any ROS 1 bag or ROS 2 bag (sqlite3 or MCAP) through ``rosbags.highlevel.AnyReader``:
the image, camera_info, IMU and odometry topics (:func:`_read_streams`; names from the config, the side file
or ``DEFAULT_TOPICS``) become the RunLog's arrays (:mod:`tcp.data.rosbag.decode`), the conversion from
REP-103 to the world frame of SPEC §1 made at this boundary. The intrinsics and the lens distortion come
from ``CameraInfo``; R, C and the robot geometry from the side file or the config. The image messages go,
as they are read, to the frame cache (:mod:`tcp.data.rosbag.frames`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tcp.core.errors import InputError
from tcp.core.io import file_lock
from tcp.data.rosbag.config import RosbagConfig
from tcp.data.rosbag.decode import _calibration, _imu, _odometry_from_joints, _odometry_from_pose, _Stream, _times
from tcp.data.rosbag.frames import _cache_dir, _cache_key, _FrameSink
from tcp.data.rosbag.sidefile import _read_side_file, _side_time_base, side_frame_ids
from tcp.data.rosbag.topics import _TYPES, DEFAULT_TOPICS, ODOMETRY_KEYS, _typestore
from tcp.data.runlog import RunLog
from tcp.robot.geometry import RobotGeometry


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
    raise InputError(
        path,
        f"neither an odometry topic {topics['odom']!r} (nav_msgs/Odometry) nor a joint-state topic "
        f"{topics['joint_states']!r} (sensor_msgs/JointState) found; topics in the bag: {_listing(present)}",
    )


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
                try:  # a message of a type built at run time from the bag's definitions
                    msg: Any = reader.deserialize(raw, conn.msgtype)
                except Exception as e:  # noqa: BLE001 - any decoding failure is bad input
                    raise InputError(
                        path, f"topic {conn.topic!r}, message at bag time {ns / 1e9:.9f} s: cannot deserialize ({e})"
                    ) from None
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
            t_odo, z, x, heading, s, heading_source = _odometry_from_joints(
                streams["joint_states"], cfg, robot, base_ns
            )

        images = streams["image"]
        t_fr = _times(images.ns, images.where, base_ns) + float(cfg.camera_time_offset)
        frame_id = side_frame_ids(side, t_fr.size, side_path)
        files = frames.commit(frame_id)
    finally:
        frames.release()
    if files is None:  # a damaged frame cache: remove it (holding its lock, as every writer of it does), extract again
        with file_lock(root):
            held = len(frames.cached) if frames.cached is not None else 0  # set: commit refuses only a reused cache
            frames.entry.reject(f"it holds {held} frames, the bag {len(frame_id)} image messages")
        return read_rosbag(path, cfg)

    name = cfg.name or side.get("name") or path.stem
    odometry = "odom" if "odom" in streams else "joint_states"
    return RunLog(
        root=root,
        name=str(name),
        calibration=calibration,
        robot=robot,
        frame_id=frame_id,
        frame_t=t_fr,
        frame_file=np.asarray(files, dtype=object),
        imu_t=t_imu,
        imu_az=az,
        odom_t=t_odo,
        odom_z=z,
        odom_x=x,
        odom_heading=heading,
        odom_s=s,
        meta={
            "format": "rosbag",
            "bag": str(path),
            "topics": {k: topics[k] for k in streams},
            "odometry": odometry,
            "heading": heading_source,
            "side_file": str(side_path) if side else None,
            "imu_gaps": gaps,
        },
    )
