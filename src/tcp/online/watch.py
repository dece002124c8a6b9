"""``tcp watch``: a run log or a bag replayed through the streaming engine, as a robot would stream it, into
the live view (:mod:`tcp.online.view`) and/or a recording (:mod:`tcp.online.record`); no ROS needed (issue 31).

The run's odometry samples and camera frames (their JPEG or PNG bytes, as a ``CompressedImage`` carries them)
are submitted to a :class:`tcp.online.stream.StreamEngine` in stamp order (an odometry sample before a frame
of the same stamp):

- at ``rate`` times the run's own pace (1: real time, as ``rosbag play``), the engine's worker thread
  computing as frames come, so that a model slower than the camera drops frames as it would on the robot;
- or as fast as possible (``rate=None``): each frame handled before the next is submitted, nothing dropped,
  deterministic: the costs are ``tcp predict``'s on the same run, frame by frame.

Ctrl-C ends a replay early as a normal end: the recording is closed with the frames handled so far. Any other
failure leaves no recording (and replaces none).

A run log is read with :func:`tcp.data.runlog.read_runlog`, a ROS 1 ``.bag`` or ROS 2 bag folder with
:func:`tcp.data.rosbag.read_rosbag` and the model's bag options (:attr:`tcp.online.predictor.Predictor.bag`),
the readers ``tcp predict`` uses.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from tcp.core.errors import InputError
from tcp.data.rosbag.reader import read_rosbag
from tcp.data.runlog import RunLog, read_runlog
from tcp.data.sources import is_bag
from tcp.online.record import Recorder, check_destination
from tcp.online.stream import StreamConfig, StreamEngine
from tcp.online.view import LiveView


def read_run(path, bag_options=None) -> RunLog:
    """The run log or bag at ``path`` (frames with stamps, odometry).

    Raises
    ------
    InputError
        ``path`` is neither a run-log folder (with ``run.yaml``) nor a ROS bag, or cannot be read.
    """
    path = Path(path)
    if is_bag(path):
        return read_rosbag(path, bag_options)
    if path.is_dir() and (path / "run.yaml").is_file():
        return read_runlog(path)
    what = "no such file or folder" if not path.exists() else "neither a run-log folder (with run.yaml) nor a ROS bag"
    raise InputError(
        path,
        f"{what}; tcp watch replays a run log or a ROS bag (a .bag file or a ROS 2 bag folder with metadata.yaml): "
        "frames with stamps and odometry",
    )


def run_events(run: RunLog) -> list[tuple[float, int, int]]:
    """``(stamp, kind, index)`` of the run's odometry samples (kind 0) and frames (kind 1), in stamp order."""
    events = [(float(t), 0, k) for k, t in enumerate(run.odom_t)]
    events += [(float(t), 1, i) for i, t in enumerate(run.frame_t)]
    return sorted(events)


@dataclass
class Outputs:
    """Where the engine's results go: a live view and/or a recorder, each given the frame's encoded image
    (kept from its submission until its result or drop) and the engine's statistics. The first exception a
    sink raises is kept in :attr:`error` (the replay stops on it) rather than only logged by the engine."""

    engine: StreamEngine | None = None
    view: LiveView | None = None
    recorder: Recorder | None = None
    error: BaseException | None = None
    results: list = field(default_factory=list)
    keep_results: bool = False
    _images: dict = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def submitted(self, frame_id, data: bytes) -> None:
        with self._lock:
            self._images[frame_id] = data

    def on_result(self, result) -> None:
        with self._lock:
            image = self._images.pop(result.frame_id, None)
        if self.keep_results:
            self.results.append(result)
        if self.error is not None:
            return
        try:
            stats = self.engine.stats() if self.engine is not None else None
            if self.view is not None:
                self.view.publish(result, image=image, stats=stats)
            if self.recorder is not None:
                self.recorder.write(result, image=image, stats=stats)
        except BaseException as e:  # kept for the replay to raise in its own thread
            self.error = e

    def on_drop(self, dropped) -> None:
        with self._lock:
            self._images.pop(dropped.frame_id, None)


def replay(engine: StreamEngine, run: RunLog, outputs: Outputs, rate: float | None = 1.0) -> None:
    """Submit the run to ``engine`` (see the module's text); ``rate`` None: as fast as possible, synchronous.

    Raises
    ------
    Exception
        The first one an output raised (:attr:`Outputs.error`), once the engine is stopped.
    """
    events = run_events(run)
    sync = rate is None
    speed = 1.0 if rate is None else float(rate)
    if not sync:
        engine.start()
    wall0, t0 = time.perf_counter(), events[0][0] if events else 0.0
    try:
        for t, kind, k in events:
            if outputs.error is not None:
                break
            if not sync:
                delay = wall0 + (t - t0) / speed - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            if kind == 0:
                engine.submit_odometry(t, run.odom_z[k], run.odom_x[k], run.odom_heading[k])
                continue
            fid = int(run.frame_id[k])
            try:
                data = run.image_path(k).read_bytes()
            except OSError as e:
                print(f"tcp watch: warning: frame {fid}: {e.filename}: {e.strerror or e}; skipped", file=sys.stderr)
                continue
            outputs.submitted(fid, data)
            engine.submit_frame(t, data, frame_id=fid)
            if sync:
                engine.process_pending()
    finally:
        if not sync:
            engine.stop()
        if outputs.error is None:
            engine.process_pending(flush=True)
    if outputs.error is not None:
        raise outputs.error


def summary(stats) -> str:
    """The replay's line: frames received, processed and dropped (by reason), latency median and p95."""
    drops = ", ".join(f"{k} {v}" for k, v in stats.dropped.items() if v)
    line = f"{stats.received} frames received, {stats.processed} processed, {stats.dropped_total} dropped" + (
        f" ({drops})" if drops else ""
    )
    lat = stats.timings.get("latency")
    if lat is not None:
        line += f"; latency median {lat.median * 1e3:.1f} ms, p95 {lat.p95 * 1e3:.1f} ms over {lat.n} frames"
    return line


def watch(
    path,
    model,
    port: int | None = None,
    record=None,
    rate: float | None = 1.0,
    overwrite=False,
    host="127.0.0.1",
    wait_for_client: float = 0.0,
    config: StreamConfig | None = None,
    out=None,
) -> dict:
    """Replay ``path`` through an engine on ``model``, into a live view on ``host:port`` (None: no view; 0: a
    free port) and/or a recording ``record``; print what it does and a summary to ``out`` (stdout).

    Returns ``{"stats": StreamStats, "port": int or None, "record": Path or None}``.

    Raises
    ------
    InputError
        Neither a view nor a recording asked for, a bad rate, a model or input that cannot be read, a port
        that cannot be served, a recording destination that may not be written.
    """
    out = sys.stdout if out is None else out
    if port is None and record is None:
        raise InputError("tcp watch", "nothing to do: ask for a live view (--port) and/or a recording (--record DIR)")
    if rate is not None and not (float(rate) > 0 and float(rate) < float("inf")):
        raise InputError("tcp watch", f"--rate must be a finite number > 0, got {rate!r}")
    if record is not None:
        check_destination(record, overwrite)  # before the model is loaded: a refusal costs nothing
    engine = StreamEngine.load(model, config)
    run = read_run(path, engine.predictor.bag)
    outputs = Outputs(engine=engine)
    engine.on_result, engine.on_drop = outputs.on_result, outputs.on_drop
    view = recorder = None
    served = None
    try:
        if port is not None:
            view = outputs.view = LiveView(engine.cost_range, host=host, port=port)
            served = view.port
            print(f"tcp watch: live view on {view.url} (Foxglove: Open connection, Foxglove WebSocket)", file=out)
            out.flush()
            if wait_for_client > 0 and not view.wait_for_client(wait_for_client):
                print(f"tcp watch: no client subscribed within {wait_for_client:g} s; replaying anyway", file=out)
        if record is not None:
            recorder = outputs.recorder = Recorder(record, engine.cost_range, overwrite=overwrite, model=model)
        pace = "as fast as possible" if rate is None else f"at {float(rate):g}x"
        print(f"tcp watch: replaying {path} ({run.frame_id.size} frames) {pace} (Ctrl-C ends it early)", file=out)
        out.flush()
        try:
            replay(engine, run, outputs, rate)
        except KeyboardInterrupt:  # a watch the user ends is a normal end: the frames so far are kept
            print("tcp watch: interrupted; the frames so far are kept", file=out)
        stats = engine.stats()
        written = recorder.close(stats) if recorder is not None else None
        recorder = None
    except BaseException:
        if recorder is not None:
            recorder.abort()
        raise
    finally:
        if view is not None:
            view.close()
    print(f"tcp watch: {summary(stats)}", file=out)
    if written is not None:
        print(f"tcp watch: recorded {written} (rosbag2, MCAP)", file=out)
    return {"stats": stats, "port": served, "record": written}
