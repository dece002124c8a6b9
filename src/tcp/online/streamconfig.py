"""The streaming engine's parameters (:class:`StreamConfig`; :mod:`tcp.online.stream`)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from tcp.core.errors import InputError


@dataclass(frozen=True)
class StreamConfig:
    """The engine's parameters (times in seconds of stream time, lengths in metres).

    Attributes
    ----------
    queue_size : int
        Frames that may wait to be computed (the one being computed aside); a newer frame pushes the
        oldest out. 1 (the default, as an image node's ``queue_size=1`` subscription): under overload the
        frame computed next is always the newest, so a frame's latency stays within its computation, the
        one before it and the interval between frames; more frames of slack ride out bursts, each adding a
        computation to the latency.
    odom_wait : float
        How long a frame waits for an odometry sample at or after its stamp.
    odom_horizon : float
        Odometry kept behind the newest sample (must exceed ``odom_wait``).
    imu_horizon : float
        IMU samples kept behind the newest one.
    grid_size : int
        Cells per side of the local grid.
    resolution : float
        Metres per grid cell (0.05: ``tcp predict --costmap``'s default).
    max_age : float
        An observation leaves the grid's fusion once older than this.
    min_std : float
        Floor of a ROI's standard deviation in the fusion's weights.
    timing_window : int
        Processed frames the timing summary is taken over.
    recent_drops : int
        Drops kept for :meth:`StreamEngine.recent_drops`.
    """

    queue_size: int = 1
    odom_wait: float = 0.5
    odom_horizon: float = 10.0
    imu_horizon: float = 10.0
    grid_size: int = 200
    resolution: float = 0.05
    max_age: float = 30.0
    min_std: float = 1e-6
    timing_window: int = 1000
    recent_drops: int = 100

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "int" and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise InputError("stream config", f"field {f.name!r} must be an integer >= 1, got {v!r}")
            number = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            if f.type == "float" and not (number and np.isfinite(v) and v > 0):
                raise InputError("stream config", f"field {f.name!r} must be a finite number > 0, got {v!r}")
        if self.odom_horizon <= self.odom_wait:
            raise InputError(
                "stream config",
                f"field 'odom_horizon' ({self.odom_horizon}) must exceed 'odom_wait' ({self.odom_wait}): a frame "
                "waiting for odometry needs the samples before its stamp",
            )
