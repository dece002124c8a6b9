"""Distance segments of a BorealTC run: consecutive stretches of travel, each kept or dropped with a reason."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from tcp.data.pairing import SKIP_IMU_GAP, SKIP_NOT_MOVING, window_speed

SKIP_ODOM_GAP = "odometry_gap_in_window"
SKIP_TOO_FEW = "too_few_imu_samples"
SKIP_INCOMPLETE = "run_ends_within_segment"
SKIP_REASONS = (SKIP_NOT_MOVING, SKIP_IMU_GAP, SKIP_ODOM_GAP, SKIP_TOO_FEW, SKIP_INCOMPLETE)
"""Why a segment is dropped, in order of precedence (a segment gets the first that applies)."""


@dataclass
class Segments:
    """Consecutive distance segments of one run: IMU index ranges ``[start, stop)`` and their fate."""

    start: np.ndarray  # (S,) int64
    stop: np.ndarray  # (S,) int64
    mean_speed: np.ndarray  # (S,) float64, m/s (NaN for an empty segment)
    reason: np.ndarray  # (S,) object: "" kept, else one of SKIP_REASONS
    length: float = 0.25
    # (S,) float64 m/s: distance over time between the segment's first and last IMU sample (odometry);
    # NaN with fewer than 2 samples
    speed: np.ndarray | None = None

    @property
    def ok(self) -> np.ndarray:
        return self.reason == ""

    @property
    def dropped(self) -> Counter:
        return Counter(self.reason[~self.ok].tolist())


def segment_by_distance(imu_t, distance, speed, length=0.25, min_speed=0.05, imu_gaps=(), odom_gaps=()) -> Segments:
    """Cut the IMU stream into consecutive segments of ``length`` metres of travel.

    Segment k holds the IMU samples with ``k * length <= distance < (k + 1) * length`` (samples with NaN
    distance, outside the odometry, belong to none). It is dropped, with the first reason that applies:

    * ``imu_gap_in_window``: an IMU gap ``(t0, t1)`` of ``imu_gaps`` lies in it (the gap spans the distance
      between the samples at t0 and t1, and every segment that distance touches is dropped);
    * ``odometry_gap_in_window``: a wheel-speed gap of ``odom_gaps`` overlaps its time span;
    * ``too_few_imu_samples``: fewer than 2 samples;
    * ``not_moving``: the mean of ``speed`` over its samples is below ``min_speed`` (m/s);
    * ``run_ends_within_segment``: the last, incomplete segment (the data ends before its distance),
      unless one of the reasons above applies to it (except ``too_few_imu_samples``).

    Returns
    -------
    Segments
    """
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"segment_length must be a positive distance in metres, got {length!r}")
    if not (np.isfinite(min_speed) and min_speed >= 0):
        raise ValueError(f"min_speed must be a non-negative speed in m/s, got {min_speed!r}")
    imu_t = np.asarray(imu_t, dtype=np.float64)
    distance = np.asarray(distance, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    cov = np.flatnonzero(np.isfinite(distance))
    empty = np.zeros(0, dtype=np.int64)
    if cov.size == 0:
        return Segments(empty, empty, np.zeros(0), np.zeros(0, dtype=object), length, np.zeros(0))
    i0 = cov[0]
    s = distance[cov]  # non-decreasing, covered samples are contiguous
    total = float(s[-1])
    n_full = int(np.floor(total / length))
    n_all = n_full + 1  # the last one is incomplete (it may hold no samples)
    edges = np.arange(n_all + 1) * length
    bounds = i0 + np.searchsorted(s, edges, side="left")
    start, stop = bounds[:-1].astype(np.int64), bounds[1:].astype(np.int64)
    count = stop - start
    mean_speed = np.full(n_all, np.nan)
    csum = np.concatenate([[0.0], np.cumsum(np.nan_to_num(speed))])
    nz = count > 0
    mean_speed[nz] = (csum[stop[nz]] - csum[start[nz]]) / count[nz]

    imu_gap = np.zeros(n_all, dtype=bool)
    for t0, t1 in imu_gaps:
        d0, d1 = np.interp([t0, t1], imu_t[cov], s, left=np.nan, right=np.nan)
        if np.isnan(d0) or np.isnan(d1):
            continue
        k0 = int(np.floor(d0 / length))
        k1 = int(np.ceil(d1 / length))  # the segment holding d1 too, unless d1 is exactly on an edge
        imu_gap[max(k0, 0) : min(max(k1, k0 + 1), n_all)] = True
    odom_gap = np.zeros(n_all, dtype=bool)
    seg_t0 = np.where(nz, imu_t[np.minimum(start, imu_t.size - 1)], np.nan)
    seg_t1 = np.where(nz, imu_t[np.maximum(stop - 1, 0)], np.nan)
    for t0, t1 in odom_gaps:
        odom_gap |= (seg_t0 < t1) & (seg_t1 > t0)

    # the last segment is incomplete; it says so unless a more telling reason applies (a run that never
    # moves is one incomplete segment that is better reported as not_moving)
    reason = np.full(n_all, "", dtype=object)
    reason[n_all - 1] = SKIP_INCOMPLETE
    reason[nz & (mean_speed < min_speed)] = SKIP_NOT_MOVING
    few = count < 2
    few[n_all - 1] = False
    reason[few] = SKIP_TOO_FEW
    reason[odom_gap] = SKIP_ODOM_GAP
    reason[imu_gap] = SKIP_IMU_GAP
    first, last = np.minimum(start, imu_t.size - 1), np.maximum(stop - 1, 0)
    seg_speed = np.where(count >= 2, window_speed(distance[first], distance[last], imu_t[first], imu_t[last]), np.nan)
    if count[-1] == 0:  # no sample beyond the last full segment: nothing to report
        start, stop, mean_speed, reason, seg_speed = start[:-1], stop[:-1], mean_speed[:-1], reason[:-1], seg_speed[:-1]
    return Segments(start, stop, mean_speed, reason, float(length), seg_speed)
