"""What the streaming engine's outputs hold, whatever carries them (issue 31): the live view
(:mod:`tcp.online.view`), the recording (:mod:`tcp.online.record`) and a ROS node build their messages from
these functions, so that every one of them says the same.

- :func:`roi_table`: one frame's exact numbers, one row per ROI (:data:`ROI_FIELDS`, float64): the body of
  the ``sensor_msgs/PointCloud2`` of the recording (and of a node's float topic).
- :func:`frame_costs`: the same frame as a JSON-ready mapping for a plot (Foxglove's Plot panel).
- :func:`diagnostic_items`: the engine's counters and latency percentiles as ``(key, text)`` pairs, a
  ``diagnostic_msgs/KeyValue`` list, and :func:`diagnostic_level`.
- :func:`overlay_jpeg`: the frame's image with its ROIs coloured by cost (:func:`tcp.online.overlay.draw_overlay`)
  as JPEG bytes.
- :func:`grid_layers`: the rolling grid's cost and std as occupancy (0-100, unknown -1:
  :func:`tcp.online.localgrid.occupancy`).

Stamps are the frames' stamps (seconds); :func:`stamp_ns` turns one into integer nanoseconds, as bags and
Foxglove want them.
"""

from __future__ import annotations

import cv2
import numpy as np

from tcp.core.errors import InputError
from tcp.data.images import decode_image_bytes
from tcp.online.localgrid import GridSnapshot
from tcp.online.overlay import draw_overlay
from tcp.online.results import SIDES
from tcp.online.streamstats import STAGES, StreamStats

ROI_FIELDS = ("x", "y", "z", "mean", "std", "q05", "q95", "non_uniform", "frame", "roi")
"""The columns of :func:`roi_table`: ``x, y`` the ROI's centre on the ground in the odometry frame (REP-103:
``x`` forward at the odometry's origin, ``y`` to the left; metres), ``z`` 0 (the ground plane, so that rviz
and Foxglove draw the points), the predicted ``mean`` cost, its ``std``, the 5% and 95% quantiles ``q05`` and
``q95`` (the model's target unit), ``non_uniform`` the TNUD label (1 or 0), ``frame`` the frame's index
(:func:`frame_index`) and ``roi`` 0 for the left ROI, 1 for the right."""
POINT_FLOAT64 = 8
"""``sensor_msgs/PointField.FLOAT64``: the datatype of every field of :func:`point_fields`."""
DIAGNOSTIC_NAME = "tcp stream"
"""The ``name`` of the engine's ``diagnostic_msgs/DiagnosticStatus``."""
JPEG_QUALITY = 90


def stamp_ns(stamp) -> int:
    """Integer nanoseconds of a stamp in seconds (rounded to the nearest), the time bags and Foxglove use.

    Raises
    ------
    InputError
        The stamp is not a finite number >= 0 (a ROS time has no sign).
    """
    t = float(stamp)
    if not (np.isfinite(t) and t >= 0):
        raise InputError("stamp", f"must be a finite number of seconds >= 0 to be written as a ROS time, got {stamp!r}")
    return int(round(t * 1e9))


def frame_index(frame_id, fallback: int) -> int:
    """The frame's index in :func:`roi_table`: its id where that is an integer (a run log's or bag's frame
    id), else ``fallback`` (the caller's count of frames)."""
    if isinstance(frame_id, (int, np.integer)) and not isinstance(frame_id, bool):
        return int(frame_id)
    return int(fallback)


def roi_table(result, index: int | None = None) -> np.ndarray:
    """``(2, len(ROI_FIELDS))`` float64: one row per ROI (left, right) of a
    :class:`tcp.online.stream.StreamResult`, the columns :data:`ROI_FIELDS`; ``index`` the frame's index
    where its id is not an integer (default 0)."""
    n = len(ROI_FIELDS)
    table = np.zeros((2, n), dtype=np.float64)
    col = {name: k for k, name in enumerate(ROI_FIELDS)}
    centres = np.asarray(result.centres, dtype=np.float64).reshape(2, 2)
    table[:, col["x"]], table[:, col["y"]] = centres[:, 0], centres[:, 1]
    for name in ("mean", "std", "q05", "q95"):
        table[:, col[name]] = np.asarray(getattr(result, name), dtype=np.float64)
    table[:, col["non_uniform"]] = np.asarray(result.non_uniform, dtype=bool).astype(np.float64)
    table[:, col["frame"]] = frame_index(result.frame_id, 0 if index is None else index)
    table[:, col["roi"]] = (0.0, 1.0)
    return table


def point_fields() -> list[tuple[str, int, int, int]]:
    """``(name, offset, datatype, count)`` of each ``sensor_msgs/PointField`` of a :func:`roi_table` packed as a
    little-endian ``PointCloud2`` (one point per ROI, ``point_step`` = 8 bytes per field)."""
    return [(name, 8 * k, POINT_FLOAT64, 1) for k, name in enumerate(ROI_FIELDS)]


def frame_costs(result, index: int | None = None) -> dict:
    """One frame as a JSON-ready mapping for a plot: ``stamp`` (s), ``frame``, ``left`` and ``right`` (each
    ``mean, std, q05, q95, non_uniform``, ``x, y`` its centre), ``speed`` (m/s or None) and ``latency_ms``
    with each stage's time (``timings_ms``)."""
    table = roi_table(result, index)
    out: dict = {"stamp": float(result.stamp), "frame": int(table[0, ROI_FIELDS.index("frame")])}
    for k, side in enumerate(SIDES):
        row = dict(zip(ROI_FIELDS, table[k].tolist()))
        out[side] = {
            "mean": row["mean"],
            "std": row["std"],
            "q05": row["q05"],
            "q95": row["q95"],
            "non_uniform": bool(row["non_uniform"]),
            "x": row["x"],
            "y": row["y"],
        }
    out["speed"] = None if result.speed is None else float(result.speed)
    out["latency_ms"] = float(result.timings.get("latency", np.nan)) * 1e3
    out["timings_ms"] = {k: float(v) * 1e3 for k, v in result.timings.items()}
    return out


FRAME_COSTS_SCHEMA = {
    "title": "tcp.FrameCosts",
    "type": "object",
    "properties": {
        "stamp": {"type": "number", "description": "the frame's stamp, seconds"},
        "frame": {"type": "integer"},
        **{
            side: {
                "type": "object",
                "properties": {
                    **{k: {"type": "number"} for k in ("mean", "std", "q05", "q95", "x", "y")},
                    "non_uniform": {"type": "boolean"},
                },
            }
            for side in SIDES
        },
        "speed": {"type": ["number", "null"]},
        "latency_ms": {"type": "number"},
        "timings_ms": {"type": "object", "additionalProperties": {"type": "number"}},
    },
}
"""The JSON schema of :func:`frame_costs`."""


def diagnostic_items(stats: StreamStats) -> list[tuple[str, str]]:
    """The engine's counters and timings as ``(key, text)`` pairs: ``received``, ``processed``, ``dropped``,
    ``dropped.<reason>``, ``refused.<stream>``, ``queued``, ``in_flight``, ``odometry``, ``imu``,
    ``callback_errors``, then per stage ``<stage>.median_ms``, ``<stage>.p95_ms`` (empty text before a frame)."""
    items = [("received", stats.received), ("processed", stats.processed), ("dropped", stats.dropped_total)]
    items += [(f"dropped.{k}", v) for k, v in stats.dropped.items()]
    items += [(f"refused.{k}", v) for k, v in stats.refused.items()]
    items += [
        ("queued", stats.queued),
        ("in_flight", stats.in_flight),
        ("odometry", stats.odometry),
        ("imu", stats.imu),
        ("callback_errors", stats.callback_errors),
    ]
    out = [(k, str(int(v))) for k, v in items]
    for stage in STAGES:
        t = stats.timings.get(stage)
        out.append((f"{stage}.median_ms", "" if t is None else f"{t.median * 1e3:.3f}"))
        out.append((f"{stage}.p95_ms", "" if t is None else f"{t.p95 * 1e3:.3f}"))
    return out


def diagnostic_level(stats: StreamStats) -> int:
    """0 (OK) while no frame was dropped or refused and no callback raised, else 1 (WARN): a
    ``diagnostic_msgs/DiagnosticStatus`` level."""
    troubled = stats.dropped_total or sum(stats.refused.values()) or stats.callback_errors
    return 1 if troubled else 0


def overlay_jpeg(image, result, cost_range, quality: int = JPEG_QUALITY) -> bytes:
    """JPEG bytes of the frame's image with its ROIs coloured by cost on the fixed scale ``cost_range``
    (:func:`tcp.online.overlay.draw_overlay`).

    Parameters
    ----------
    image : numpy.ndarray or bytes
        The RGB uint8 image the result was computed on, or its JPEG or PNG bytes.
    result : tcp.online.stream.StreamResult
    cost_range : (float, float)
    """
    if isinstance(image, (bytes, bytearray, memoryview)):
        image = decode_image_bytes(bytes(image), f"frame {result.frame_id!r}")
    rgb = draw_overlay(image, result.prediction, cost_range)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError(f"frame {result.frame_id!r}", "the overlay could not be encoded as JPEG")
    return buf.tobytes()


def grid_layers(snapshot: GridSnapshot, cost_range) -> tuple[np.ndarray, np.ndarray]:
    """``(cost, std)`` int8 occupancy grids of a snapshot, row-major as a ``nav_msgs/OccupancyGrid``'s
    ``data`` (:meth:`tcp.online.localgrid.GridSnapshot.occupancy`)."""
    return snapshot.occupancy(cost_range)
