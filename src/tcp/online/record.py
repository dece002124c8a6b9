"""The streaming engine's outputs recorded as a ROS 2 bag: a rosbag2 folder of one MCAP file, standard ROS 2
message types serialized as CDR, written through ``rosbags`` (issue 31).

``rosbags`` (its AnyReader), the ``mcap`` reader, Foxglove and ``ros2 bag play`` all read it: the schemas
are the ROS 2 message definitions (``ros2msg``), not Foxglove's own. Topics (:data:`RECORD_TOPICS`), each
message stamped with its frame's stamp (header and bag time alike):

``/tcp/overlay/compressed``  ``sensor_msgs/msg/CompressedImage``  the frame with its ROIs coloured by cost (JPEG,
                                                                  :func:`tcp.online.streamout.overlay_jpeg`)
``/tcp/costmap``             ``nav_msgs/msg/OccupancyGrid``       the rolling grid's fused cost, 0-100 over the
                                                                  training targets' range, unknown -1
                                                                  (:func:`tcp.online.localgrid.occupancy`)
``/tcp/costmap_std``         ``nav_msgs/msg/OccupancyGrid``       its standard deviation, 0-100 over
                                                                  ``(0, hi - lo)``
``/tcp/rois``                ``sensor_msgs/msg/PointCloud2``      the exact per-frame numbers, float64, one
                                                                  point per ROI (:data:`tcp.online.streamout.ROI_FIELDS`)
``/diagnostics``             ``diagnostic_msgs/msg/DiagnosticArray``  counters and latency percentiles
                                                                  (:func:`tcp.online.streamout.diagnostic_items`),
                                                                  after each frame and once at the end

The grids and points are in the odometry frame (``frame_id`` ``odom`` by default), the image in the
camera's (``camera``). Beside the bag's ``metadata.yaml`` lies :data:`MARKER` (what tcp wrote: its topics,
the occupancy scale, the model).

Written atomically: the bag is built in a private folder beside the destination and renamed into place by
:meth:`Recorder.close`; :meth:`Recorder.abort` (or an exception in a ``with`` block) removes only that
folder. An existing destination is refused, unless ``overwrite`` and it is a recording tcp wrote
(:func:`written_by_tcp_recording`), which is then replaced only once the new one is complete.
"""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import numpy as np
import yaml

from tcp.core.errors import InputError
from tcp.core.io import private_name, replace_path
from tcp.data.rosbag.writer import MessageFactory
from tcp.online.streamout import (
    DIAGNOSTIC_NAME,
    ROI_FIELDS,
    diagnostic_items,
    diagnostic_level,
    grid_layers,
    overlay_jpeg,
    point_fields,
    roi_table,
    stamp_ns,
)

RECORD_TOPICS = {
    "overlay": "/tcp/overlay/compressed",
    "costmap": "/tcp/costmap",
    "costmap_std": "/tcp/costmap_std",
    "rois": "/tcp/rois",
    "diagnostics": "/diagnostics",
}
RECORD_TYPES = {
    "overlay": "sensor_msgs/msg/CompressedImage",
    "costmap": "nav_msgs/msg/OccupancyGrid",
    "costmap_std": "nav_msgs/msg/OccupancyGrid",
    "rois": "sensor_msgs/msg/PointCloud2",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
MARKER = "tcp_recording.yaml"
MARKER_FORMAT = "tcp-stream-recording"
MARKER_VERSION = 1


def written_by_tcp_recording(path) -> bool:
    """Whether ``path`` is a recording tcp wrote: a folder (not a link) with ``metadata.yaml`` and a
    :data:`MARKER` (not a link) whose ``format`` is :data:`MARKER_FORMAT`."""
    path = Path(path)
    marker = path / MARKER
    if path.is_symlink() or not (path.is_dir() and (path / "metadata.yaml").is_file()) or marker.is_symlink():
        return False
    try:
        meta = yaml.safe_load(marker.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return isinstance(meta, dict) and meta.get("format") == MARKER_FORMAT


def check_destination(out, overwrite: bool) -> Path:
    """``out`` as a Path, once it may be written: absent, or (with ``overwrite``) a recording tcp wrote.

    Raises
    ------
    FileExistsError
        ``out`` exists and ``overwrite`` is False.
    InputError
        ``out`` exists and is not a recording tcp wrote: never replaced.
    """
    out = Path(out)
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{out} exists already (pass overwrite to replace a recording tcp wrote)")
        if not written_by_tcp_recording(out):
            raise InputError(
                out,
                f"exists and is not a recording written by tcp (no {MARKER} with format {MARKER_FORMAT}); not "
                "replaced: move it away or choose another destination",
            )
    return out


class Recorder:
    """Record the engine's results to a rosbag2 MCAP folder (see the module's text). Its methods may be
    called from any thread (one at a time, under a lock).

    Parameters
    ----------
    out : path-like
        The bag folder to write (created by :meth:`close`).
    cost_range : (float, float)
        The occupancy and colour scale of the costs (:attr:`tcp.online.stream.StreamEngine.cost_range`).
    overwrite : bool
        Replace an existing recording tcp wrote (anything else is refused).
    odom_frame, camera_frame : str
        The ``frame_id`` of the grids and points, and of the overlay.
    model : str, optional
        The model's reference, noted in :data:`MARKER`.
    """

    def __init__(self, out, cost_range, overwrite=False, odom_frame="odom", camera_frame="camera", model=None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer  # deferred: rosbags, for a recording only
        from rosbags.typesys import Stores, get_typestore

        self.out = check_destination(out, overwrite)
        self.overwrite = bool(overwrite)
        self.cost_range = tuple(float(v) for v in cost_range)
        self.odom_frame, self.camera_frame, self.model = str(odom_frame), str(camera_frame), model
        self.counts = dict.fromkeys(RECORD_TOPICS, 0)
        self.frames = 0
        self._typestore = get_typestore(Stores.ROS2_HUMBLE)
        self._make = MessageFactory(self._typestore)
        self._lock = threading.Lock()
        self._last_ns: int | None = None
        self._holder = private_name(self.out)
        self._holder.mkdir(parents=True)
        self._bag = self._holder / self.out.name
        self._writer = Writer(self._bag, version=8, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
            self._conns = {
                key: self._writer.add_connection(RECORD_TOPICS[key], RECORD_TYPES[key], typestore=self._typestore)
                for key in RECORD_TOPICS
            }
        except BaseException:
            shutil.rmtree(self._holder, ignore_errors=True)
            raise
        self._open = True

    # -- writing ------------------------------------------------------------------------------------

    def write(self, result, image=None, stats=None) -> None:
        """One :class:`tcp.online.stream.StreamResult`: its points, both grids, the overlay where ``image``
        (the RGB array or encoded bytes it was computed on) is given, and the diagnostics where ``stats``
        (:meth:`tcp.online.stream.StreamEngine.stats`) is."""
        ns = stamp_ns(result.stamp)
        overlay = None if image is None else overlay_jpeg(image, result, self.cost_range)
        with self._lock:
            self._check_open()
            header = self._make.header(ns, self.odom_frame)
            self._put("rois", ns, self._points(header, roi_table(result, self.frames)))
            cost, std = grid_layers(result.grid, self.cost_range)
            self._put("costmap", ns, self._grid(header, ns, result.grid, cost))
            self._put("costmap_std", ns, self._grid(header, ns, result.grid, std))
            if overlay is not None:
                msg = self._make(
                    "sensor_msgs/msg/CompressedImage",
                    header=self._make.header(ns, self.camera_frame),
                    format="jpeg",
                    data=np.frombuffer(overlay, dtype=np.uint8),
                )
                self._put("overlay", ns, msg)
            if stats is not None:
                self._put("diagnostics", ns, self._diagnostics(ns, stats))
            self.frames += 1
            self._last_ns = ns if self._last_ns is None else max(self._last_ns, ns)

    def write_stats(self, stats, stamp=None) -> None:
        """A diagnostics message alone, at ``stamp`` (seconds; default the latest frame's, else 0)."""
        with self._lock:
            self._check_open()
            ns = stamp_ns(stamp) if stamp is not None else (self._last_ns or 0)
            self._put("diagnostics", ns, self._diagnostics(ns, stats))

    def close(self, stats=None) -> Path:
        """Finish the bag (a last diagnostics message with ``stats`` where given), write :data:`MARKER` and
        rename it into place; returns the bag folder. The destination is checked again first (something may
        have appeared there since the recording began)."""
        if stats is not None:
            self.write_stats(stats)
        with self._lock:
            self._check_open()
            self._open = False
            try:
                self._writer.close()
                (self._bag / MARKER).write_text(yaml.safe_dump(self._marker(), sort_keys=False))
                check_destination(self.out, self.overwrite)
                replace_path(self._bag, self.out)
            finally:
                shutil.rmtree(self._holder, ignore_errors=True)
        return self.out

    def abort(self) -> None:
        """Stop and remove what this recording wrote (its private folder); the destination is not touched."""
        with self._lock:
            if not self._open:
                return
            self._open = False
            try:
                self._writer.close()
            except Exception:  # a half-written bag is removed below whatever its writer says
                pass
            shutil.rmtree(self._holder, ignore_errors=True)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- messages -----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if not self._open:
            raise RuntimeError(f"the recording {self.out} is closed")

    def _put(self, key, ns, msg) -> None:
        typename = RECORD_TYPES[key]
        self._writer.write(self._conns[key], ns, self._typestore.serialize_cdr(msg, typename))
        self.counts[key] += 1

    def _points(self, header, table: np.ndarray):
        make = self._make
        fields = [
            make("sensor_msgs/msg/PointField", name=name, offset=offset, datatype=datatype, count=count)
            for name, offset, datatype, count in point_fields()
        ]
        step = 8 * len(ROI_FIELDS)
        data = np.frombuffer(np.ascontiguousarray(table, dtype="<f8").tobytes(), dtype=np.uint8)
        return make(
            "sensor_msgs/msg/PointCloud2",
            header=header,
            height=1,
            width=table.shape[0],
            fields=fields,
            is_bigendian=False,
            point_step=step,
            row_step=step * table.shape[0],
            data=data,
            is_dense=True,
        )

    def _grid(self, header, ns, snapshot, values: np.ndarray):
        make = self._make
        H, W = values.shape
        origin = make(
            "geometry_msgs/msg/Pose",
            position=make("geometry_msgs/msg/Point", x=float(snapshot.origin[0]), y=float(snapshot.origin[1]), z=0.0),
            orientation=make("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0),
        )
        stamp = make("builtin_interfaces/msg/Time", sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        info = make(
            "nav_msgs/msg/MapMetaData",
            map_load_time=stamp,
            resolution=float(snapshot.resolution),
            width=W,
            height=H,
            origin=origin,
        )
        return make("nav_msgs/msg/OccupancyGrid", header=header, info=info, data=values.astype(np.int8).ravel())

    def _diagnostics(self, ns, stats):
        make = self._make
        status = make(
            "diagnostic_msgs/msg/DiagnosticStatus",
            level=diagnostic_level(stats),
            name=DIAGNOSTIC_NAME,
            message=stats.summary(),
            hardware_id="",
            values=[make("diagnostic_msgs/msg/KeyValue", key=k, value=v) for k, v in diagnostic_items(stats)],
        )
        return make("diagnostic_msgs/msg/DiagnosticArray", header=make.header(ns, ""), status=[status])

    def _marker(self) -> dict:
        lo, hi = self.cost_range
        return {
            "format": MARKER_FORMAT,
            "version": MARKER_VERSION,
            "model": None if self.model is None else str(self.model),
            "frames": self.frames,
            "topics": {RECORD_TOPICS[k]: {"type": RECORD_TYPES[k], "messages": self.counts[k]} for k in RECORD_TOPICS},
            "frame_ids": {"grid": self.odom_frame, "image": self.camera_frame},
            "cost_range": [lo, hi],
            "occupancy": (
                f"cost: round(100 (c - {lo!r}) / ({hi!r} - {lo!r})) clipped to 0..100; std: round(100 s / "
                f"({hi!r} - {lo!r})) clipped to 0..100; unknown -1"
            ),
            "roi_fields": list(ROI_FIELDS),
        }
