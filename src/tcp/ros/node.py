"""The ROS 1 node: camera frames and odometry from topics into the streaming engine
(:class:`tcp.online.stream.StreamEngine`), its results out as messages (issue 31). A thin adapter: the
prediction, the pose at the image stamp and the grid are the engine's.

Subscribes (:mod:`tcp.ros.params` for the names):

- ``~image_topic``: ``sensor_msgs/CompressedImage`` (``~compressed``, the bytes go to the engine as they are)
  or ``sensor_msgs/Image`` (``rgb8``, ``bgr8`` or ``mono8``, decoded with ``np.frombuffer``; no cv_bridge);
- ``~odom_topic``: ``nav_msgs/Odometry`` (pose and ``twist.linear.x``, the speed of a speed-aware model);
- ``~imu_topic``: ``sensor_msgs/Imu`` (``linear_acceleration.z``), with ``~learn`` only: learning while driving
  (:mod:`tcp.ros.learn`).

Publishes, each stamped with its image's ``header.stamp``:

- ``~costmap`` (``nav_msgs/OccupancyGrid``, frame ``~odom_frame``): the rolling grid's fused cost, the training
  targets' range mapped to 0..100 (:func:`tcp.online.localgrid.occupancy`), unknown -1;
- ``~costmap_std`` (``nav_msgs/OccupancyGrid``): its standard deviation, 0..(hi - lo) mapped to 0..100;
- ``~rois`` (``sensor_msgs/PointCloud2``, float64 fields :data:`tcp.ros.convert.CLOUD_FIELDS`): the exact
  per-frame result, one point per ROI;
- ``~overlay`` (``sensor_msgs/Image``, rgb8) and ``~camera_info`` (``sensor_msgs/CameraInfo``, the model's
  calibration): while someone subscribes;
- ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``): the counters and latency percentiles, every
  ``~diagnostics_period`` wall seconds; with ``~learn``, a second status, the learning state
  (:func:`tcp.ros.learn.learning_values`);
- ``/tf_static`` (``tf2_msgs/TFMessage``, latched): ``~base_frame -> ~camera_frame``, the camera's pose.

Time: the engine works in message stamps, so with ``use_sim_time`` and ``rosbag play --clock`` its waits and
age limits are in bag time. A stamp earlier than the last one on its topic (a bag played again, ``rosbag play
-l``) resets the engine (:meth:`~tcp.online.stream.StreamEngine.reset`). A topic that has published nothing
``~topic_timeout`` wall seconds after the start is warned about (``rospy.logwarn``), once, by name.

``rospy`` and the messages come from Debian's ROS 1 (:mod:`tcp.ros.env`); this module imports them only in
the functions that need them, so it imports (and its documentation builds) without ROS.
"""

from __future__ import annotations

import threading
import time
from typing import Any
from collections import OrderedDict
from types import SimpleNamespace

import numpy as np

from tcp.core.errors import InputError
from tcp.data.images import decode_image_bytes
from tcp.online.overlay import draw_overlay
from tcp.online.predictor import Predictor
from tcp.online.stream import Dropped, StreamEngine, StreamResult
from tcp.online.streamstats import DROP_REASONS, STAGES
from tcp.ros import convert, learn
from tcp.ros.env import ros_path
from tcp.ros.params import NodeParams

NODE_NAME = "tcp_costmap"
KEEP_FRAMES = 16  # image stamps and data kept for the results still to come (the engine's queue and one in flight)


def load_ros() -> SimpleNamespace:
    """rospy, rosgraph and the message modules (after :func:`tcp.ros.env.ros_path`)."""
    ros_path()
    # deferred: Debian's ROS 1 packages, found only once ros_path() has appended their folder to sys.path
    import rosgraph
    import rospy
    from diagnostic_msgs import msg as diagnostic_msgs
    from geometry_msgs import msg as geometry_msgs
    from nav_msgs import msg as nav_msgs
    from sensor_msgs import msg as sensor_msgs
    from std_msgs import msg as std_msgs
    from tf2_msgs import msg as tf2_msgs

    return SimpleNamespace(
        rospy=rospy,
        rosgraph=rosgraph,
        diagnostic=diagnostic_msgs,
        geometry=geometry_msgs,
        nav=nav_msgs,
        sensor=sensor_msgs,
        std=std_msgs,
        tf2=tf2_msgs,
    )


class CostmapNode:
    """The node's state: the engine, the publishers and subscribers, the watchdog (see the module's text).

    Parameters
    ----------
    predictor : tcp.online.predictor.Predictor
    params : tcp.ros.params.NodeParams
    ros : types.SimpleNamespace
        :func:`load_ros`'s modules; ``rospy.init_node`` has been called.
    """

    def __init__(self, predictor: Predictor, params: NodeParams, ros: SimpleNamespace):
        self.params, self.ros, self.predictor = params, ros, predictor
        self.learning = learn.build_learning(predictor, params) if params.learn else None
        self.engine = StreamEngine(
            predictor, params.stream_config(), self._on_result, self._on_drop, learning=self.learning
        )
        self.cost_range = self.engine.cost_range
        self._lock = threading.Lock()  # frame counter, kept frames, last stamps, resets
        self._frames: OrderedDict[object, tuple] = OrderedDict()  # index -> (header stamp, image data)
        self._count = 0
        self._last: dict[str, float | None] = {"image": None, "odom": None, "imu": None}
        self._seen = {"image": 0, "odom": 0, "imu": 0}
        self._warned: set[str] = set()
        self._resets = 0
        self._drops_reported = 0
        self._stop = threading.Event()
        self._started = time.monotonic()
        self._pubs = self._advertise()
        self._subs: list = []
        self._thread: threading.Thread | None = None
        self.view: Any = None  # tcp.online.view.LiveView with ~view:=true, started by start()

    # -- set-up -------------------------------------------------------------------------------------

    def _advertise(self) -> SimpleNamespace:
        rospy, sensor, nav = self.ros.rospy, self.ros.sensor, self.ros.nav
        return SimpleNamespace(
            costmap=rospy.Publisher("~costmap", nav.OccupancyGrid, queue_size=2, latch=True),
            costmap_std=rospy.Publisher("~costmap_std", nav.OccupancyGrid, queue_size=2, latch=True),
            rois=rospy.Publisher("~rois", sensor.PointCloud2, queue_size=10),
            overlay=rospy.Publisher("~overlay", sensor.Image, queue_size=2),
            camera_info=rospy.Publisher("~camera_info", sensor.CameraInfo, queue_size=2),
            diagnostics=rospy.Publisher("/diagnostics", self.ros.diagnostic.DiagnosticArray, queue_size=10),
            tf_static=rospy.Publisher("/tf_static", self.ros.tf2.TFMessage, queue_size=1, latch=True),
        )

    def start(self) -> None:
        """Publish the camera's transform, start the engine's worker, subscribe, start the watchdog."""
        rospy, p = self.ros.rospy, self.params
        if p.view:
            from tcp.online.view import LiveView  # deferred: the Foxglove SDK (the view extra), only with ~view

            self.view = LiveView(
                self.cost_range, port=p.view_port, odom_frame=p.odom_frame, camera_frame=p.camera_frame
            )
            rospy.loginfo("tcp ros: live view on %s (Foxglove: Open connection, Foxglove WebSocket)", self.view.url)
        self._pubs.tf_static.publish(self._camera_tf())
        self.engine.start()
        image_type = self.ros.sensor.CompressedImage if p.compressed else self.ros.sensor.Image
        self._subs = [
            rospy.Subscriber(p.image_topic, image_type, self._on_image, queue_size=10, buff_size=2**24),
            rospy.Subscriber(p.odom_topic, self.ros.nav.Odometry, self._on_odom, queue_size=200),
        ]
        if self.learning is not None:
            self._subs.append(rospy.Subscriber(p.imu_topic, self.ros.sensor.Imu, self._on_imu, queue_size=2000))
            rospy.loginfo(
                "tcp ros: learning while driving from %s (sensor_msgs/Imu, %g Hz); %s",
                p.imu_topic,
                p.imu_rate,
                f"snapshots to {p.snapshot}" if p.snapshot else "no snapshot (~snapshot)",
            )
        elif p.snapshot or p.validation:
            rospy.logwarn("tcp ros: ~snapshot or ~validation is set, but ~learn is false: nothing is learnt")
        self._thread = threading.Thread(target=self._watch, name="tcp-ros-watch", daemon=True)
        self._thread.start()
        rospy.loginfo(
            "tcp ros: model %s; %s (%s) and %s (nav_msgs/Odometry) in, grids in frame %s out",
            self.predictor.source,
            p.image_topic,
            image_type._type,
            p.odom_topic,
            p.odom_frame,
        )

    def shutdown(self) -> None:
        """Stop the watchdog and the engine; log the counters."""
        self._stop.set()
        for sub in self._subs:
            sub.unregister()
        self.engine.stop(timeout=10.0)
        if self.view is not None:
            self.view.close()
        self.ros.rospy.loginfo("tcp ros: %s", self.engine.stats().summary())
        if self.learning is not None:
            learn.conclude(self.learning, not self.engine.running, self._stream_time(), self.ros.rospy)

    # -- inputs (rospy's callback threads) ----------------------------------------------------------

    def _on_image(self, msg) -> None:
        received = time.perf_counter()
        stamp = convert.stamp_seconds(msg.header.stamp.secs, msg.header.stamp.nsecs)
        data: bytes | np.ndarray
        if self.params.compressed:
            data = bytes(msg.data)
        else:
            where = f"{self.params.image_topic} (stamp {stamp!r} s)"
            try:
                data = convert.image_pixels(msg.encoding, msg.height, msg.width, msg.step, msg.data, where)
            except InputError as e:
                self.ros.rospy.logwarn_throttle(10.0, f"tcp ros: image not used: {e}")
                return
        with self._lock:
            self._seen["image"] += 1
            self._check_time("image", stamp)
            index = self._count
            self._count += 1
            self._frames[index] = (msg.header.stamp, data)
            while len(self._frames) > KEEP_FRAMES:
                self._frames.popitem(last=False)
        try:
            self.engine.submit_frame(stamp, data, frame_id=index, received=received)
        except InputError as e:
            self.ros.rospy.logwarn_throttle(10.0, f"tcp ros: frame refused: {e}")

    def _on_odom(self, msg) -> None:
        stamp = convert.stamp_seconds(msg.header.stamp.secs, msg.header.stamp.nsecs)
        pose = msg.pose.pose
        z, x, heading, speed = convert.odometry_sample(pose.position, pose.orientation, msg.twist.twist.linear.x)
        with self._lock:
            self._seen["odom"] += 1
            self._check_time("odom", stamp)
            if msg.header.frame_id and msg.header.frame_id.lstrip("/") != self.params.odom_frame.lstrip("/"):
                self._warn_once(
                    "odom_frame",
                    f"tcp ros: odometry on {self.params.odom_topic} is in frame {msg.header.frame_id!r}, not "
                    f"~odom_frame {self.params.odom_frame!r}: the grids are published in {self.params.odom_frame!r}",
                )
        try:
            self.engine.submit_odometry(stamp, z, x, heading, speed=speed)
        except InputError as e:
            self.ros.rospy.logwarn_throttle(10.0, f"tcp ros: odometry refused: {e}")

    def _on_imu(self, msg) -> None:
        stamp = convert.stamp_seconds(msg.header.stamp.secs, msg.header.stamp.nsecs)
        with self._lock:
            self._seen["imu"] += 1
            self._check_time("imu", stamp)
        try:
            self.engine.submit_imu(stamp, convert.imu_vertical(msg.linear_acceleration.z))
        except InputError as e:
            self.ros.rospy.logwarn_throttle(10.0, f"tcp ros: IMU sample refused: {e}")

    def _stream_time(self) -> float | None:
        """The latest stamp received on any input topic (s), None before the first."""
        with self._lock:
            stamps = [t for t in self._last.values() if t is not None]
        return max(stamps) if stamps else None

    def _check_time(self, stream: str, stamp: float) -> None:
        """Under the lock: a stamp before the last one of its stream is time jumping back: reset the engine."""
        last = self._last[stream]
        self._last[stream] = stamp
        if last is None or stamp >= last:
            return
        self.ros.rospy.logwarn(
            f"tcp ros: {stream} stamp {stamp:.9f} s is before the last one ({last:.9f} s): time jumped back "
            "(a bag played again?); the engine is reset (queue, odometry, grid)"
        )
        self.engine.stop()
        self.engine.reset()
        self.engine.start()
        self._resets += 1
        self._frames.clear()
        self._last = {"image": None, "odom": None, "imu": None, stream: stamp}

    # -- outputs (the engine's worker thread) -------------------------------------------------------

    def _on_result(self, result: StreamResult) -> None:
        with self._lock:
            kept = self._frames.pop(result.frame_id, None)
        stamp = kept[0] if kept is not None else self.ros.rospy.Time.from_sec(result.stamp)
        header = self.ros.std.Header(stamp=stamp, frame_id=self.params.odom_frame)
        self._pubs.rois.publish(self._cloud(result, header))
        cost, std = convert.grid_values(result.grid, self.cost_range)
        self._pubs.costmap.publish(self._grid(result.grid, cost, header))
        self._pubs.costmap_std.publish(self._grid(result.grid, std, header))
        if kept is not None and self.params.overlay and self._pubs.overlay.get_num_connections() > 0:
            self._publish_overlay(result, stamp, kept[1])
        if self._pubs.camera_info.get_num_connections() > 0:
            info = self._camera_info(stamp)
            if info is not None:
                self._pubs.camera_info.publish(info)
        if self.view is not None:
            self.view.publish(result, image=None if kept is None else kept[1], stats=self.engine.stats())

    def _on_drop(self, dropped: Dropped) -> None:
        with self._lock:
            self._frames.pop(dropped.frame_id, None)
        self.ros.rospy.logwarn_throttle(
            5.0,
            f"tcp ros: frame {dropped.frame_id} (stamp {dropped.stamp:.9f} s) dropped, {dropped.reason}: "
            f"{dropped.detail}",
        )

    def _cloud(self, result: StreamResult, header):
        sensor = self.ros.sensor
        points = convert.cloud_points(result, result.frame_id)
        n = len(convert.CLOUD_FIELDS)
        return sensor.PointCloud2(
            header=header,
            height=1,
            width=points.size,
            fields=[
                sensor.PointField(name=name, offset=8 * i, datatype=convert.FLOAT64, count=1)
                for i, name in enumerate(convert.CLOUD_FIELDS)
            ],
            is_bigendian=False,
            point_step=8 * n,
            row_step=8 * n * points.size,
            data=points.tobytes(),
            is_dense=True,
        )

    def _grid(self, snapshot, values: np.ndarray, header):
        nav, geometry = self.ros.nav, self.ros.geometry
        size = snapshot.mean.shape[0]
        origin = geometry.Pose(
            position=geometry.Point(x=float(snapshot.origin[0]), y=float(snapshot.origin[1]), z=0.0),
            orientation=geometry.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        )
        info = nav.MapMetaData(
            map_load_time=header.stamp, resolution=float(snapshot.resolution), width=size, height=size, origin=origin
        )
        return nav.OccupancyGrid(header=header, info=info, data=values.tolist())

    def _publish_overlay(self, result: StreamResult, stamp, data) -> None:
        try:
            image = decode_image_bytes(data, f"frame {result.frame_id}") if isinstance(data, bytes) else data
            drawn = draw_overlay(image, result.prediction, self.cost_range)
        except InputError as e:
            self.ros.rospy.logwarn_throttle(10.0, f"tcp ros: no overlay: {e}")
            return
        h, w = drawn.shape[:2]
        header = self.ros.std.Header(stamp=stamp, frame_id=self.params.camera_frame)
        msg = self.ros.sensor.Image(
            header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w, data=drawn.tobytes()
        )
        self._pubs.overlay.publish(msg)

    def _camera_info(self, stamp):
        fields = convert.camera_info_fields(self.predictor.calibration)
        if fields is None:
            return None
        header = self.ros.std.Header(stamp=stamp, frame_id=self.params.camera_frame)
        return self.ros.sensor.CameraInfo(header=header, **fields)

    def _camera_tf(self):
        geometry = self.ros.geometry
        (tx, ty, tz), (qx, qy, qz, qw) = convert.camera_transform(self.predictor.calibration)
        t = geometry.TransformStamped(
            header=self.ros.std.Header(stamp=self.ros.rospy.Time.now(), frame_id=self.params.base_frame),
            child_frame_id=self.params.camera_frame,
            transform=geometry.Transform(
                translation=geometry.Vector3(x=tx, y=ty, z=tz),
                rotation=geometry.Quaternion(x=qx, y=qy, z=qz, w=qw),
            ),
        )
        return self.ros.tf2.TFMessage(transforms=[t])

    # -- the watchdog and diagnostics (a wall-clock thread) -----------------------------------------

    def _watch(self) -> None:
        period = self.params.diagnostics_period
        while not self._stop.wait(period):
            if self.ros.rospy.is_shutdown():
                return
            self._check_silent()
            try:
                self._pubs.diagnostics.publish(self.diagnostics())
            except self.ros.rospy.ROSException:  # shutting down
                return

    def _check_silent(self) -> None:
        if time.monotonic() - self._started < self.params.topic_timeout:
            return
        p = self.params
        image_type = "sensor_msgs/CompressedImage" if p.compressed else "sensor_msgs/Image"
        watched = [
            ("image", p.image_topic, image_type, "~image_topic (and ~compressed)"),
            ("odom", p.odom_topic, "nav_msgs/Odometry", "~odom_topic"),
        ]
        if self.learning is not None:
            watched.append(("imu", p.imu_topic, "sensor_msgs/Imu", "~imu_topic (or ~learn:=false)"))
        for key, topic, kind, param in watched:
            if not self._seen[key]:
                self._warn_once(
                    key,
                    f"tcp ros: no message on {topic} ({kind}) in {p.topic_timeout:g} s: is it published "
                    f"(rostopic list, rostopic hz {topic})? Set {param} to the right topic",
                )

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.ros.rospy.logwarn(text)

    def diagnostics(self):
        """The ``diagnostic_msgs/DiagnosticArray`` of the engine's counters and timings now (status ``stream``)
        and, with ``~learn``, of the learning state (status ``learning``: :func:`tcp.ros.learn.learning_values`,
        WARN once a refit or a snapshot has failed)."""
        d = self.ros.diagnostic
        stats = self.engine.stats()
        values = {
            "received": stats.received,
            "processed": stats.processed,
            "dropped": stats.dropped_total,
            **{f"dropped {r}": stats.dropped[r] for r in DROP_REASONS},
            **{f"refused {k}": v for k, v in stats.refused.items()},
            "queued": stats.queued,
            "in flight": stats.in_flight,
            "odometry samples": stats.odometry,
            "image messages": self._seen["image"],
            "odometry messages": self._seen["odom"],
            "imu messages": self._seen["imu"],
            "resets": self._resets,
            "callback errors": stats.callback_errors,
        }
        for stage in STAGES:
            timing = stats.timings.get(stage)
            for q in ("median", "p95"):
                values[f"{stage} {q} ms"] = "" if timing is None else f"{getattr(timing, q) * 1e3:.3f}"
        new_drops, self._drops_reported = stats.dropped_total - self._drops_reported, stats.dropped_total
        silent = [k for k in ("image", "odom", "imu") if k in self._warned]
        level = d.DiagnosticStatus.WARN if new_drops or silent else d.DiagnosticStatus.OK
        statuses = [self._status(level, "stream", stats.summary(), values)]
        if self.learning is not None:
            state = self.learning.state(self._stream_time())
            level = d.DiagnosticStatus.WARN if learn.learning_warns(state) else d.DiagnosticStatus.OK
            statuses.append(
                self._status(level, "learning", learn.learning_summary(state), learn.learning_values(state))
            )
        header = self.ros.std.Header(stamp=self.ros.rospy.Time.now())
        return d.DiagnosticArray(header=header, status=statuses)

    def _status(self, level, part: str, message: str, values: dict):
        d = self.ros.diagnostic
        return d.DiagnosticStatus(
            level=level,
            name=f"{self.ros.rospy.get_name()}: {part}",
            message=message,
            hardware_id="tcp",
            values=[d.KeyValue(key=k, value=str(v)) for k, v in values.items()],
        )


def model_argument(argv) -> str | None:
    """The model a ``_model:=M`` argument names (the last one), None without one."""
    found = [a.split(":=", 1)[1] for a in argv if a.startswith("_model:=")]
    return found[-1] if found else None


def run_node(argv, model=None, sim_time=False) -> int:
    """Run the node until ROS shuts it down (Ctrl-C, ``rosnode kill``); returns the exit status.

    Parameters
    ----------
    argv : list of str
        ROS arguments: remaps (``/odom:=/robot/odom``) and private parameters (``_image_topic:=/cam``).
    model : str, optional
        The model (else ``_model:=`` or the ``~model`` parameter). Loaded before ROS is touched, so a bad
        model fails at once.
    sim_time : bool
        Set ``/use_sim_time`` to true on the master first (for ``rosbag play --clock``).

    Raises
    ------
    tcp.core.errors.InputError
        The model cannot be read (naming the file), a parameter is wrong, no master answers.
    tcp.ros.env.RosUnavailable
        Debian's ROS 1 packages cannot be imported.
    """
    ros = load_ros()
    ref = model or model_argument(argv)
    predictor = Predictor.load(ref) if ref is not None else None
    uri = ros.rosgraph.get_master_uri()
    if not ros.rosgraph.is_master_online():
        raise InputError("ROS_MASTER_URI", f"no ROS master answers at {uri}: start roscore (or scripts/roscore.py)")
    if sim_time:
        ros.rosgraph.Master("/tcp_ros").setParam("/use_sim_time", True)
    ros.rospy.init_node(NODE_NAME, argv=["tcp ros", *argv])
    params = NodeParams.from_getter(lambda name, default: ros.rospy.get_param("~" + name, default))
    if predictor is None:
        if params.model is None:
            raise InputError("~model", "no model given: pass --model M, _model:=M or set the ~model parameter")
        predictor = Predictor.load(params.model)
    node = CostmapNode(predictor, params, ros)
    node.start()
    try:
        ros.rospy.spin()
    finally:
        node.shutdown()
    return 0
