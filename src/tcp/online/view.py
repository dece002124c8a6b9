"""A live view of the streaming engine in Foxglove: a WebSocket server on this machine (the Foxglove SDK,
``foxglove-sdk``, the ``view`` extra) to which Foxglove (the app or the browser) connects (issue 31).

>>> from tcp.online.view import LiveView
>>> view = LiveView(engine.cost_range, port=0)          # 127.0.0.1, a free port: view.port, view.url
>>> view.publish(result, image=jpeg_bytes, stats=engine.stats())   # from the engine's on_result
>>> view.close()

In Foxglove: *Open connection*, *Foxglove WebSocket*, the URL :attr:`LiveView.url`. Channels
(:data:`VIEW_TOPICS`), each message's time and ``timestamp`` the frame's stamp:

``/tcp/overlay``  ``foxglove.CompressedImage`` (protobuf)  the frame with its ROIs filled in their cost colour,
                                                          value, +-sigma and TNUD label beside each, a colour
                                                          scale (JPEG; an Image panel)
``/tcp/grid``     ``foxglove.Grid`` (protobuf)            the rolling local grid in the odometry frame: fields
                                                          ``cost``, ``std`` and ``count`` (float64 each, NaN
                                                          cost and std where unknown; a 3D panel colours by
                                                          the field chosen)
``/tcp/costs``    ``tcp.FrameCosts`` (JSON)               the frame's numbers for a Plot panel:
                                                          ``/tcp/costs.left.mean``, ``.right.std``,
                                                          ``.left.non_uniform``, ``.latency_ms``, ...
                                                          (:func:`tcp.online.streamout.frame_costs`)
``/tcp/stats``    ``tcp.StreamStats`` (JSON)              the engine's counters and timings
                                                          (:meth:`tcp.online.streamstats.StreamStats.to_dict`)

The server listens on 127.0.0.1 unless told otherwise (no one else can connect); a port of 0 takes a free
one. A message is built only while a client subscribes to its channel (the overlay's JPEG, the grid's bytes):
a view nobody watches costs the engine nothing but a check. The live view is for watching; the record of a
run is :mod:`tcp.online.record`'s ROS 2 bag (Foxglove's own MCAP, with its own schemas, would not replay
in ROS 2).
"""

from __future__ import annotations

import json
import threading

import numpy as np

from tcp.core.errors import InputError
from tcp.online.streamout import FRAME_COSTS_SCHEMA, frame_costs, overlay_jpeg, stamp_ns

VIEW_TOPICS = {"overlay": "/tcp/overlay", "grid": "/tcp/grid", "costs": "/tcp/costs", "stats": "/tcp/stats"}
VIEW_SCHEMAS = {
    "overlay": "foxglove.CompressedImage",
    "grid": "foxglove.Grid",
    "costs": "tcp.FrameCosts",
    "stats": "tcp.StreamStats",
}
GRID_FIELDS = ("cost", "std", "count")
STATS_SCHEMA = {
    "title": "tcp.StreamStats",
    "type": "object",
    "properties": {
        "stamp": {"type": "number"},
        **{k: {"type": "integer"} for k in ("received", "processed", "odometry", "imu", "queued", "in_flight")},
        "dropped": {"type": "object", "additionalProperties": {"type": "integer"}},
        "refused": {"type": "object", "additionalProperties": {"type": "integer"}},
        "timings": {"type": "object"},
    },
}


def _import_foxglove():
    try:
        import foxglove  # deferred: the Foxglove SDK, the `view` extra, for the live view only
    except ImportError as e:
        raise InputError(
            "live view", f"needs the Foxglove SDK (pip install 'foxglove-sdk==0.30.3', tcp's 'view' extra): {e}"
        ) from None
    return foxglove


class _Subscriptions:
    """A Foxglove server listener that counts the clients subscribed to each topic."""

    def __init__(self) -> None:
        self.by_topic: dict[str, set] = {}
        self.cond = threading.Condition()

    def on_subscribe(self, client, channel) -> None:
        with self.cond:
            self.by_topic.setdefault(channel.topic, set()).add(client.id)
            self.cond.notify_all()

    def on_unsubscribe(self, client, channel) -> None:
        with self.cond:
            self.by_topic.get(channel.topic, set()).discard(client.id)
            self.cond.notify_all()


class LiveView:
    """The Foxglove WebSocket view of a stream (see the module's text).

    Parameters
    ----------
    cost_range : (float, float)
        The overlay's fixed colour scale (:attr:`tcp.online.stream.StreamEngine.cost_range`).
    host : str
        Address to listen on (default 127.0.0.1: this machine only).
    port : int
        0 for a free port (:attr:`port` says which).
    odom_frame, camera_frame : str
        The ``frame_id`` of the grid and of the overlay.
    name : str
        The server's name, shown by Foxglove.

    Raises
    ------
    InputError
        The Foxglove SDK is missing, or the server cannot listen there (the port in use, a bad address),
        naming the address.
    """

    def __init__(self, cost_range, host="127.0.0.1", port=8765, odom_frame="odom", camera_frame="camera", name="tcp"):
        foxglove = _import_foxglove()
        from foxglove import channels, messages  # deferred with foxglove: the view extra

        if isinstance(port, bool) or not isinstance(port, (int, np.integer)) or not 0 <= port <= 65535:
            raise InputError("live view", f"port must be an integer in 0..65535 (0: a free port), got {port!r}")
        self.cost_range = tuple(float(v) for v in cost_range)
        self.host, self.odom_frame, self.camera_frame = str(host), str(odom_frame), str(camera_frame)
        self._m = messages
        self._subs = _Subscriptions()
        self._lock = threading.Lock()
        self.frames = 0
        self.context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=name, host=self.host, port=int(port), context=self.context, server_listener=self._subs
            )
        except (RuntimeError, ValueError, OSError) as e:
            hint = "; choose another port, or 0 for a free one" if "in use" in str(e).lower() else ""
            raise InputError(f"{self.host}:{port}", f"cannot serve the live view: {e}{hint}") from None
        self._port = int(self._server.port)  # the server answers 0 once stopped
        ctx = self.context
        self._channels = {
            "overlay": channels.CompressedImageChannel(VIEW_TOPICS["overlay"], context=ctx),
            "grid": channels.GridChannel(VIEW_TOPICS["grid"], context=ctx),
            "costs": self._json_channel(foxglove, "costs", FRAME_COSTS_SCHEMA),
            "stats": self._json_channel(foxglove, "stats", STATS_SCHEMA),
        }
        self._open = True

    def _json_channel(self, foxglove, key, schema):
        s = foxglove.Schema(name=VIEW_SCHEMAS[key], encoding="jsonschema", data=json.dumps(schema).encode())
        return foxglove.Channel(VIEW_TOPICS[key], schema=s, message_encoding="json", context=self.context)

    @property
    def port(self) -> int:
        """The port the server listens (or, once closed, listened) on."""
        return self._port

    @property
    def url(self) -> str:
        """``ws://host:port``: what Foxglove's *Open connection* asks for."""
        return f"ws://{self.host}:{self.port}"

    def subscribed(self, topic=None) -> int:
        """Clients subscribed to ``topic`` (a :data:`VIEW_TOPICS` value), or to any channel."""
        with self._subs.cond:
            if topic is not None:
                return len(self._subs.by_topic.get(topic, ()))
            return len(set().union(*self._subs.by_topic.values())) if self._subs.by_topic else 0

    def wait_for_client(self, timeout: float, settle: float = 0.5) -> bool:
        """Wait up to ``timeout`` seconds for a client to subscribe to a channel, then up to ``settle`` seconds
        more for its subscriptions to the other channels (a client sends them together); whether one did."""
        subs = self._subs
        with subs.cond:
            if not subs.cond.wait_for(lambda: any(subs.by_topic.values()), timeout):
                return False
            subs.cond.wait_for(lambda: all(subs.by_topic.get(t) for t in VIEW_TOPICS.values()), settle)
            return True

    # -- publishing ---------------------------------------------------------------------------------

    def publish(self, result, image=None, stats=None) -> None:
        """One :class:`tcp.online.stream.StreamResult` on every channel a client subscribes to: the overlay
        where ``image`` (the RGB array or encoded bytes it was computed on) is given, the grid, the costs,
        and the statistics where ``stats`` is."""
        ns = stamp_ns(result.stamp)
        m = self._m
        ts = m.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        with self._lock:
            if not self._open:
                return
            index, self.frames = self.frames, self.frames + 1
            ch = self._channels
            if image is not None and ch["overlay"].has_sinks():
                data = overlay_jpeg(image, result, self.cost_range)
                msg = m.CompressedImage(timestamp=ts, frame_id=self.camera_frame, data=data, format="jpeg")
                ch["overlay"].log(msg, log_time=ns)
            if ch["grid"].has_sinks():
                ch["grid"].log(self._grid(ts, result.grid), log_time=ns)
            if ch["costs"].has_sinks():
                ch["costs"].log(frame_costs(result, index), log_time=ns)
        if stats is not None:
            self.publish_stats(stats, result.stamp)

    def publish_stats(self, stats, stamp) -> None:
        """The engine's statistics at ``stamp`` (seconds) on ``/tcp/stats``."""
        ns = stamp_ns(stamp)
        with self._lock:
            if self._open and self._channels["stats"].has_sinks():
                self._channels["stats"].log({"stamp": float(stamp), **stats.to_dict()}, log_time=ns)

    def _grid(self, ts, snapshot):
        m = self._m
        H, W = snapshot.mean.shape
        cells = np.empty((H, W, len(GRID_FIELDS)), dtype="<f8")
        cells[..., 0], cells[..., 1], cells[..., 2] = snapshot.mean, snapshot.std, snapshot.count
        F64 = m.PackedElementFieldNumericType.Float64
        step = 8 * len(GRID_FIELDS)
        return m.Grid(
            timestamp=ts,
            frame_id=self.odom_frame,
            pose=m.Pose(
                position=m.Vector3(x=float(snapshot.origin[0]), y=float(snapshot.origin[1]), z=0.0),
                orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            column_count=W,
            cell_size=m.Vector2(x=float(snapshot.resolution), y=float(snapshot.resolution)),
            row_stride=W * step,
            cell_stride=step,
            fields=[m.PackedElementField(name=n, offset=8 * k, type=F64) for k, n in enumerate(GRID_FIELDS)],
            data=cells.tobytes(),
        )

    # -- closing ------------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the server (its clients are disconnected)."""
        with self._lock:
            if not self._open:
                return
            self._open = False
            for c in self._channels.values():
                c.close()
            self._server.stop()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
