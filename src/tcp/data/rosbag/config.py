"""How to read a bag: :class:`RosbagConfig` (``data.bag`` in the Hydra config), checked field by field, and the
options that belong to the reading machine (:data:`LOCAL_OPTIONS`), which a model file never carries."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from tcp.core.errors import ConfigError
from tcp.data.rosbag.topics import DEFAULT_TOPICS, ODOMETRY_KEYS

IMU_GAP_ACTIONS = ("skip", "error")
LOCAL_OPTIONS = (
    "cache_dir",
    "side_file",
)  # paths of the machine that reads the bags: never saved in, nor taken from, a model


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
        choices = (
            ("odometry", ("auto",) + ODOMETRY_KEYS),
            ("imu_axis", ("x", "y", "z")),
            ("image_type", ("auto", "CompressedImage", "Image")),
            ("imu_gap", IMU_GAP_ACTIONS),
        )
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
