"""The streaming engine's counters and per-stage timings (issue 31): what a node reports as diagnostics.

Counters: frames received (accepted by :meth:`tcp.online.stream.StreamEngine.submit_frame`), processed (a
result delivered) and dropped, by reason (:data:`DROP_REASONS`); submissions refused (a bad stamp or value,
an input of the wrong type), by stream; odometry and IMU samples accepted. Every frame received is, at any
moment, processed, dropped, waiting in the queue (``queued``) or being computed (``in_flight``).

Timings, in seconds, per processed frame (:data:`STAGES`), in the order a speed-blind model's frame goes
through them: ``queue`` from submission to the frame's leaving the queue (waiting behind the frame in flight),
``decode`` (encoded bytes to RGB; 0 for an array), ``image_stages`` (ROI extraction, TNUD, descriptor:
:meth:`tcp.online.predictor.Predictor.extract`), ``regressor``
(:meth:`tcp.online.predictor.Predictor.regress`), ``pose_wait`` (from the image side's end to the odometry
pose at the stamp known: 0 when it had come by then), ``grid`` (the ROI rectangles, their cells and the
local grid's update), and ``latency``: from submission to the grid updated. A speed-aware model's regressor
needs the odometry's speed, so it runs after ``pose_wait``. The summary gives the median and the 95th
percentile over the last ``window`` processed frames (a bounded memory).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

DROP_REASONS = ("queue_full", "no_odometry", "no_speed", "bad_frame", "error", "reset")
"""Why a frame was dropped: ``queue_full`` (pushed out by a newer frame: drop-oldest), ``no_odometry`` (no
pose at its stamp within the wait, or its stamp before the odometry kept), ``no_speed`` (a speed-aware model
and no speed > 0 from the odometry), ``bad_frame`` (undecodable bytes, a wrong shape or size, ROIs outside
the image), ``error`` (anything else the frame raised: logged with its traceback; the engine goes on),
``reset`` (waiting in the queue at :meth:`tcp.online.stream.StreamEngine.reset`)."""
STREAMS = ("frame", "odometry", "imu")
STAGES = ("queue", "decode", "image_stages", "regressor", "pose_wait", "grid", "latency")


@dataclass(frozen=True)
class StageTiming:
    """One stage's timing summary: median and 95th percentile (seconds) over ``n`` frames."""

    median: float
    p95: float
    n: int


@dataclass(frozen=True)
class StreamStats:
    """The engine's counters and timings at one moment (see the module's text)."""

    received: int
    processed: int
    dropped: dict
    refused: dict
    odometry: int
    imu: int
    queued: int
    in_flight: int
    callback_errors: int
    timings: dict

    @property
    def dropped_total(self) -> int:
        return int(sum(self.dropped.values()))

    def to_dict(self) -> dict:
        """JSON-ready: the counters, and per stage ``{"median": s, "p95": s, "n": n}`` (None without a frame)."""
        return {
            "received": self.received,
            "processed": self.processed,
            "dropped": dict(self.dropped),
            "refused": dict(self.refused),
            "odometry": self.odometry,
            "imu": self.imu,
            "queued": self.queued,
            "in_flight": self.in_flight,
            "callback_errors": self.callback_errors,
            "timings": {
                k: None if v is None else {"median": v.median, "p95": v.p95, "n": v.n} for k, v in self.timings.items()
            },
        }

    def summary(self) -> str:
        """One line for a log: the counters, then median / p95 in ms per stage."""
        drops = ", ".join(f"{k} {v}" for k, v in self.dropped.items() if v) or "none"
        parts = [
            f"received {self.received}, processed {self.processed}, dropped {self.dropped_total} ({drops}), "
            f"queued {self.queued}"
        ]
        for k, v in self.timings.items():
            if v is not None:
                parts.append(f"{k} {v.median * 1e3:.1f}/{v.p95 * 1e3:.1f} ms")
        return "; ".join(parts) + " (median/p95)"


class Counters:
    """The mutable counters and timing windows behind :class:`StreamStats` (the engine holds its lock)."""

    def __init__(self, window: int):
        self.received = 0
        self.processed = 0
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.refused = dict.fromkeys(STREAMS, 0)
        self.callback_errors = 0
        self.times: dict[str, deque] = {k: deque(maxlen=window) for k in STAGES}

    def record(self, timings: dict) -> None:
        """One processed frame's timings (seconds per stage)."""
        self.processed += 1
        for k, v in timings.items():
            self.times[k].append(float(v))

    def stats(self, odometry: int, imu: int, queued: int, in_flight: int) -> StreamStats:
        timings = {}
        for k, values in self.times.items():
            a = np.fromiter(values, dtype=np.float64, count=len(values))
            timings[k] = StageTiming(float(np.median(a)), float(np.percentile(a, 95)), a.size) if a.size else None
        return StreamStats(
            received=self.received,
            processed=self.processed,
            dropped=dict(self.dropped),
            refused=dict(self.refused),
            odometry=odometry,
            imu=imu,
            queued=queued,
            in_flight=in_flight,
            callback_errors=self.callback_errors,
            timings=timings,
        )
