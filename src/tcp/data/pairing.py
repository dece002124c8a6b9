"""Pairing images with vibration (SPEC §2, thesis eq. 3.15-3.17).

Frame i is taken at path distance s_i. Its ROIs cover the ground interval [s_i + z_near, s_i + z_far]
ahead of the robot origin. Its motion segment is the acceleration recorded while

* ``window="wheels"`` (default): any wheel's contact point is inside that interval, i.e. the origin is in
  [s_i + z_near - b/2, s_i + z_far + b/2] with b the wheelbase;
* ``window="origin"`` (thesis-literal): the origin itself is inside the interval.

All functions here are pure: arrays in, arrays out.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from tcp.core.contracts import COMBINES  # pairing.combine (also tcp.data.pairing.COMBINES)
from tcp.core.errors import ConfigError

WINDOWS = ("wheels", "origin")

SKIP_NOT_MOVING = "not_moving"
SKIP_NOT_COVERED = "window_not_covered_by_imu"
SKIP_IMU_GAP = "imu_gap_in_window"
SKIP_NOT_REACHED = "window_not_reached_by_odometry"

SPEED_SPAN = 0.25
"""Seconds either side of a frame over which :func:`pair_frames` takes its speed from the odometry."""


@dataclass
class PairingResult:
    """Per-frame IMU sample ranges ``[start, stop)``; frames with a skip reason have start = stop = -1."""

    start: np.ndarray  # (F,) int64
    stop: np.ndarray  # (F,) int64
    frame_s: np.ndarray  # (F,) float64 path distance at the frame
    reason: np.ndarray  # (F,) object: "" for a paired frame, else the skip reason
    skipped: Counter = field(default_factory=Counter)
    # (F,) float64 mean speed over the motion window (m/s): its length over the time the origin took to
    # cross it, both from odometry (:func:`window_speed`); NaN for a skipped frame
    speed: np.ndarray | None = None

    @property
    def ok(self) -> np.ndarray:
        return self.reason == ""


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and bool(np.isfinite(v))


def check_pairing_config(cfg) -> None:
    """Check a ``pairing`` config mapping (``window``, ``combine``, ``min_speed``, ``max_imu_gap``) up front.

    Raises
    ------
    ConfigError
        Naming the key, the bad value and what is allowed, e.g.
        ``pairing.combine='mean' is unknown; allowed: ['none', 'concat', 'max']``.
    """
    for key, allowed, default in (("window", WINDOWS, "wheels"), ("combine", COMBINES, "none")):
        v = cfg.get(key, default)
        if v not in allowed:
            raise ConfigError(f"pairing.{key}={v!r} is unknown; allowed: {list(allowed)}")
    v = cfg.get("min_speed", 0.05)
    if not (_is_number(v) and v >= 0):
        raise ConfigError(f"pairing.min_speed={v!r} is out of range; allowed: a finite number >= 0 (m/s)")
    v = cfg.get("max_imu_gap", 0.05)
    if not (_is_number(v) and v > 0):
        raise ConfigError(f"pairing.max_imu_gap={v!r} is out of range; allowed: a finite number > 0 (seconds)")


def imu_gaps(imu_t, max_gap):
    """Gaps in an IMU stream longer than ``max_gap`` seconds: (k, 2) float64 rows (t_before, t_after).

    These are the gaps for which :func:`pair_frames` (with the same ``max_imu_gap``) skips every frame whose
    motion window reaches into them (reason ``imu_gap_in_window``); readers report them by time.
    """
    imu_t = np.asarray(imu_t, dtype=np.float64)
    if not (np.isfinite(max_gap) and max_gap > 0):
        raise ValueError(f"max_imu_gap must be a number > 0 (seconds), got {max_gap!r}")
    k = np.flatnonzero(np.diff(imu_t) > max_gap)
    return np.column_stack([imu_t[k], imu_t[k + 1]])


def motion_window(frame_s, z_near, z_far, wheelbase, window="wheels"):
    """Origin path-distance interval (lo, hi) whose acceleration belongs to each frame (arrays (F,))."""
    if window not in WINDOWS:
        raise ValueError(f"pairing.window must be one of {list(WINDOWS)}, got {window!r}")
    if not z_far > z_near:
        raise ValueError(f"ROI interval must have z_far > z_near, got ({z_near}, {z_far})")
    half = 0.5 * wheelbase if window == "wheels" else 0.0
    frame_s = np.asarray(frame_s, dtype=np.float64)
    return frame_s + z_near - half, frame_s + z_far + half


def window_speed(lo, hi, t_lo, t_hi) -> np.ndarray:
    """Mean speed over each motion window (m/s): the path distance ``hi - lo`` over the time ``t_hi - t_lo``
    the origin took to cross it (the time average of the speed over the window, whatever it did inside).
    NaN where the window took no time (never reached, or an odometry standstill)."""
    lo, hi, t_lo, t_hi = (np.asarray(a, dtype=np.float64) for a in (lo, hi, t_lo, t_hi))
    dt = t_hi - t_lo
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(dt > 0, (hi - lo) / dt, np.nan)


def pair_frames(
    frame_t, imu_t, odom_t, odom_s, z_near, z_far, wheelbase, window="wheels", min_speed=0.05, max_imu_gap=0.05
):
    """Find each frame's motion segment in the IMU stream.

    Parameters
    ----------
    frame_t : (F,) float64
        Frame times on the IMU clock.
    imu_t : (N,) float64
        IMU sample times, strictly increasing.
    odom_t, odom_s : (M,) float64
        Odometry times and path distance travelled (monotone non-decreasing).
    z_near, z_far : float
        ROI ground interval ahead of the robot origin (metres).
    wheelbase : float
    window : {'wheels', 'origin'}
    min_speed : float
        A frame taken while the robot moves slower than this (m/s) produces no sample.
    max_imu_gap : float
        Largest allowed spacing of IMU samples inside a window (seconds).

    Returns
    -------
    PairingResult
    """
    if not (_is_number(min_speed) and min_speed >= 0):
        raise ValueError(f"pairing.min_speed must be a finite number >= 0 (m/s), got {min_speed!r}")
    frame_t = np.asarray(frame_t, dtype=np.float64)
    odom_t = np.asarray(odom_t, dtype=np.float64)
    odom_s = np.asarray(odom_s, dtype=np.float64)
    imu_t = np.asarray(imu_t, dtype=np.float64)
    F = frame_t.size
    frame_s = np.interp(frame_t, odom_t, odom_s)
    lo, hi = motion_window(frame_s, z_near, z_far, wheelbase, window)

    # speed at the frame, from odometry over a short span around it
    dt = SPEED_SPAN
    speed = (np.interp(frame_t + dt, odom_t, odom_s) - np.interp(frame_t - dt, odom_t, odom_s)) / (2 * dt)

    # times at which the origin reaches lo and hi (odom_s is monotone; make it strictly so for inversion)
    s_strict = odom_s + np.arange(odom_s.size) * 1e-12
    t_lo = np.interp(lo, s_strict, odom_t)
    t_hi = np.interp(hi, s_strict, odom_t)
    reached = hi <= odom_s[-1]

    start = np.searchsorted(imu_t, t_lo, side="left")
    stop = np.searchsorted(imu_t, t_hi, side="right")
    covered = (t_lo >= imu_t[0]) & (t_hi <= imu_t[-1]) & (stop - start >= 2)

    reason = np.full(F, "", dtype=object)
    gap_ok = np.ones(F, dtype=bool)
    for i in np.flatnonzero(covered):
        seg_t = imu_t[max(start[i] - 1, 0) : min(stop[i] + 1, imu_t.size)]
        gap_ok[i] = seg_t.size < 2 or np.max(np.diff(seg_t)) <= max_imu_gap
    reason[~gap_ok] = SKIP_IMU_GAP
    reason[~covered] = SKIP_NOT_COVERED
    reason[~reached] = SKIP_NOT_REACHED
    reason[np.abs(speed) < min_speed] = SKIP_NOT_MOVING
    bad = reason != ""
    start = np.where(bad, -1, start).astype(np.int64)
    stop = np.where(bad, -1, stop).astype(np.int64)
    v_window = np.where(bad, np.nan, window_speed(lo, hi, t_lo, t_hi))
    return PairingResult(
        start=start, stop=stop, frame_s=frame_s, reason=reason, skipped=Counter(reason[bad].tolist()), speed=v_window
    )
