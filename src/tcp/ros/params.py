"""The ROS 1 node's private parameters (``~name``), read and checked without ROS (issue 31).

=====================  ==============================  =================================================================
parameter              default                         meaning
=====================  ==============================  =================================================================
``~model``             (required)                      the model file (``tcp train``'s ``model.npz``), a run id or URI
``~image_topic``       ``/camera/image/compressed``    the camera topic
``~compressed``        true                            ``sensor_msgs/CompressedImage`` (JPEG/PNG) on it; false: ``Image``
``~odom_topic``        ``/odom``                       the ``nav_msgs/Odometry`` topic
``~odom_frame``        ``odom``                        the frame of the grids and ROI centres (the odometry's)
``~base_frame``        ``base_link``                   the robot's body frame (the odometry's child frame)
``~camera_frame``      ``camera_optical_frame``        the camera's optical frame (TF ``base_frame -> camera_frame``)
``~grid_size``         200                             cells per side of the rolling grid
``~resolution``        0.05                            metres per cell
``~max_age``           30.0                            seconds (message stamps) an observation stays in the grid
``~odom_wait``         0.5                             seconds (stamps) a frame waits for odometry after its stamp
``~queue_size``        1                               frames waiting to be computed (drop-oldest beyond)
``~topic_timeout``     10.0                            wall seconds after which a silent input topic is warned about
``~diagnostics_period``  1.0                           wall seconds between ``/diagnostics`` messages
``~overlay``           true                            publish the overlay image (only while someone subscribes)
``~view``              false                           also serve the live Foxglove view (``tcp.online.view``)
``~view_port``         8765                            its WebSocket port on 127.0.0.1
``~learn``             false                           learn while driving (:mod:`tcp.ros.learn`, issue 32)
``~imu_topic``         ``/imu/data``                   the ``sensor_msgs/Imu`` topic (learning: the vibration targets)
``~imu_rate``          100.0                           the IMU's nominal rate, Hz (the motion stage's sampling rate)
``~learn_budget``      2000                            samples one GP keeps (>= 2)
``~learn_policy``      ``oldest``                      which sample leaves a GP at its budget: ``oldest``, ``redundant``
``~learn_start``       ``model``                       ``model``: from the model's samples; ``empty``: from none
``~refit_every``       250                             new rows of a GP between two background refits (0: never)
``~snapshot``          (none)                          the model file the learnt model is written to (a path)
``~snapshot_every``    100                             labelled frames between two snapshots (0: only at shutdown)
``~validation``        (none)                          a held-out run-log folder: its error is published
``~eval_every``        20                              labelled frames between two held-out evaluations
=====================  ==============================  =================================================================

A parameter marked (none) is none when left out or ``""``. Integers are ``>= 1`` unless
the table says otherwise (``~refit_every`` and ``~snapshot_every`` take 0).
"""

from __future__ import annotations

import numbers
import os
from dataclasses import dataclass, field, fields

from tcp.core.errors import InputError
from tcp.online.learner import POLICIES, STARTS, LearnConfig
from tcp.online.stream import StreamConfig


@dataclass(frozen=True)
class NodeParams:
    """The node's parameters (see the module's table)."""

    model: str | None = None
    image_topic: str = "/camera/image/compressed"
    compressed: bool = True
    odom_topic: str = "/odom"
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    camera_frame: str = "camera_optical_frame"
    grid_size: int = 200
    resolution: float = 0.05
    max_age: float = 30.0
    odom_wait: float = 0.5
    queue_size: int = 1
    topic_timeout: float = 10.0
    diagnostics_period: float = 1.0
    overlay: bool = True
    view: bool = False
    view_port: int = 8765
    learn: bool = False
    imu_topic: str = "/imu/data"
    imu_rate: float = 100.0
    learn_budget: int = field(default=2000, metadata={"min": 2})
    learn_policy: str = field(default="oldest", metadata={"choices": POLICIES})
    learn_start: str = field(default="model", metadata={"choices": STARTS})
    refit_every: int = field(default=250, metadata={"min": 0})
    snapshot: str = field(default="", metadata={"empty": True})
    snapshot_every: int = field(default=100, metadata={"min": 0})
    validation: str = field(default="", metadata={"empty": True})
    eval_every: int = 20

    @classmethod
    def from_getter(cls, get) -> "NodeParams":
        """Read each field with ``get(name, default)`` (``rospy.get_param("~" + name, default)``) and check it.

        Raises
        ------
        InputError
            A value of the wrong type or out of range, naming the parameter (``~grid_size``) and what was expected.
        """
        values = {}
        for f in fields(cls):
            v = get(f.name, f.default)
            values[f.name] = _check(f"~{f.name}", v, str(f.type), f.default, f.metadata)
        return cls(**values)

    def stream_config(self) -> StreamConfig:
        """The engine's configuration (:class:`tcp.online.stream.StreamConfig`; the rest at its defaults, the
        odometry horizon at least twice the wait)."""
        horizon = max(StreamConfig.odom_horizon, 2.0 * self.odom_wait)
        try:
            return StreamConfig(
                queue_size=self.queue_size,
                odom_wait=self.odom_wait,
                odom_horizon=horizon,
                grid_size=self.grid_size,
                resolution=self.resolution,
                max_age=self.max_age,
            )
        except InputError as e:
            raise InputError("node parameters", str(e)) from None

    def learn_config(self) -> LearnConfig:
        """The online learner's configuration (:class:`tcp.online.learner.LearnConfig`) from the ``~learn_*``,
        ``~refit_every`` and ``~snapshot*`` parameters (a snapshot path with ``~`` expanded)."""
        try:
            return LearnConfig(
                budget=self.learn_budget,
                policy=self.learn_policy,
                start=self.learn_start,
                refit_every=self.refit_every,
                snapshot_every=self.snapshot_every,
                snapshot=os.path.expanduser(self.snapshot) if self.snapshot else None,
            )
        except InputError as e:
            raise InputError("node parameters", str(e)) from None


def _check(name: str, value, kind: str, default, rules=None):
    rules = rules or {}
    if value is None and default is None:
        return None
    bad = None
    if kind == "bool":
        if isinstance(value, str) and value.lower() in ("true", "false"):
            value = value.lower() == "true"
        bad = None if isinstance(value, bool) else "true or false"
    elif kind == "int":
        least = rules.get("min", 1)
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool) and int(value) >= least
        value, bad = (int(value), None) if ok else (value, f"an integer >= {least}")
    elif kind == "float":
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and 0 < float(value) < float("inf")
        value, bad = (float(value), None) if ok else (value, "a finite number > 0")
    elif "choices" in rules:
        choices = list(rules["choices"])
        bad = None if value in choices else f"one of {choices}"
    elif rules.get("empty"):  # a str where "" (or null, YAML's None) is none
        value = "" if value is None else value
        bad = None if isinstance(value, str) else 'a string ("" for none)'
    else:  # str, or str | None
        bad = None if isinstance(value, str) and value else "a non-empty string"
    if bad is not None:
        raise InputError("node parameters", f"{name} must be {bad}, got {value!r}")
    return value
