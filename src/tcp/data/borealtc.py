"""BorealTC-style CSV runs: real IMU and wheel-speed logs without images (SPEC §10).

A data folder holds one folder per terrain class (``ASPHALT``, ``SNOW``, ...), each with run pairs::

    imu_NN.csv   time,wx,wy,wz,ax,ay,az   seconds; rad/s; m/s^2 (az vertical, about +9.6 at rest); 100 Hz
    pro_NN.csv   time,curL,curR,velL,velR seconds; A; left/right wheel speed in m/s; about 6.5 Hz

Both files of a run share one clock. ``velL``/``velR`` are *linear* wheel (track) speeds in m/s, as the
data set's README states (not wheel angular rates in rad/s): the Husky's values stay within about
+-0.8 m/s (its top speed is 1 m/s), integer multiples of 1/127 m/s, and are used as given (no wheel
radius). A pivot turn (``velL = -velR``) has mean speed 0: it counts as standing still.

What this module does, in order (data flows one way):

1. :func:`read_run` reads and validates the two files of a run: only the columns it needs
   (``time``, ``az``; ``time``, ``velL``, ``velR``), ``az`` converted to g. Non-finite values and
   duplicate timestamps raise :class:`~tcp.core.errors.InputError` naming the file, row, column and time, or,
   with ``bad_rows="skip"``, drop the rows and count them. Times that go backwards always raise. IMU
   gaps longer than ``max_imu_gap`` are recorded (and their segments dropped) or, with
   ``gaps="error"``, raise.
2. :func:`odometry_distance`: the speed ``|(velL + velR) / 2|`` (the signed mean wheel speed is
   interpolated linearly to the IMU times, then its absolute value taken, so reversing counts as travel
   and a sign change passes through 0) and its trapezoidal integral, the path distance, at every IMU
   sample inside the odometry's time span.
3. :func:`segment_by_distance`: consecutive segments of ``segment_length`` metres of travel (0.25 m);
   each is kept or dropped with a reason (:data:`SKIP_REASONS`): its mean absolute speed below
   ``min_speed`` (0.05 m/s; the robot stood still during it), an IMU or odometry gap inside it, fewer
   than 2 IMU samples, or the run ending before the segment's distance is complete.
4. :func:`motion_stats` applies motion features (:mod:`tcp.stages.motion`) to ``az`` of every kept
   segment and summarises them per run, per class and per class and speed bin (:func:`speed_bin_rows`):
   medians over segments and counts, plus what was dropped and why. ``tcp motion-stats`` (:func:`main`)
   prints it.

A segment's speed (``Segments.speed``) is its distance over its time from the wheel speeds (the change of
the odometry distance over the change of time between its first and last IMU sample,
:func:`tcp.data.pairing.window_speed`, as the pairing of images computes it): the speed a sample of the
segment would carry. The speed bins (``--speed-bins``, :data:`DEFAULT_SPEED_BINS`) show how the motion
features change with the driving speed on real data.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from tcp import G
from tcp.data.pairing import SKIP_IMU_GAP, SKIP_NOT_MOVING, window_speed
from tcp.core.errors import InputError
from tcp.core.io import read_csv
from tcp.stages.motion import build_motion, feature_names

SKIP_ODOM_GAP = "odometry_gap_in_window"
SKIP_TOO_FEW = "too_few_imu_samples"
SKIP_INCOMPLETE = "run_ends_within_segment"
SKIP_REASONS = (SKIP_NOT_MOVING, SKIP_IMU_GAP, SKIP_ODOM_GAP, SKIP_TOO_FEW, SKIP_INCOMPLETE)
"""Why a segment is dropped, in order of precedence (a segment gets the first that applies)."""

IMU_COLUMNS = ("time", "az")
PRO_COLUMNS = ("time", "velL", "velR")
BAD_ROWS = ("error", "skip")
GAPS = ("skip", "error")
DEFAULT_FEATURES = ("amplitude", "rms", "kurtosis", "skewness", "crest", "band_power")
DEFAULT_SPEED_BINS = (0.05, 0.15, 0.25, 0.35, 0.5, 1.0)
"""Edges of the speed bins (m/s): [0.05, 0.15), [0.15, 0.25), ..., [0.5, 1.0]. The first is the default
``min_speed``; the Husky of BorealTC tops out at 1 m/s, and its runs drive at about 0.2, 0.24, 0.39, 0.47 and
0.79 m/s."""


@dataclass
class BorealRun:
    """One validated run. Times in seconds on the run's clock; ``az`` in g; wheel speeds in m/s."""

    terrain: str
    run: str
    imu_path: Path
    pro_path: Path
    imu_t: np.ndarray  # (N,) float64, strictly increasing
    az: np.ndarray  # (N,) float64, g (vertical specific force, about +1 at rest)
    pro_t: np.ndarray  # (M,) float64, strictly increasing
    vel_l: np.ndarray  # (M,) float64, m/s
    vel_r: np.ndarray  # (M,) float64, m/s
    skipped_rows: Counter = field(default_factory=Counter)  # "imu_XX.csv: non_finite" -> rows dropped
    imu_gaps: list = field(default_factory=list)  # (t_before, t_after) of IMU gaps > max_imu_gap
    odom_gaps: list = field(default_factory=list)  # (t_before, t_after) of odometry gaps > max_odom_gap

    @property
    def imu_rate(self) -> float:
        """Nominal IMU sampling rate in Hz, 1 / the median sample spacing."""
        return float(1.0 / np.median(np.diff(self.imu_t)))

    def odometry(self):
        """``(speed, distance)`` at the IMU times; NaN outside the odometry's time span. See :func:`odometry_distance`."""
        return odometry_distance(self.imu_t, self.pro_t, self.vel_l, self.vel_r)


# -- reading and validation ----------------------------------------------------------------------


def _clean_stream(path, cols: dict, bad_rows: str, skipped: Counter) -> dict:
    """Validate one stream's columns (``time`` first): non-finite rows, unsorted and duplicate times."""
    path = Path(path)
    t = cols["time"]
    row = np.arange(t.size) + 2  # file row numbers (header is row 1)
    finite = np.ones(t.size, dtype=bool)
    for v in cols.values():
        finite &= np.isfinite(v)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        i = bad[0]
        col = next(k for k, v in cols.items() if not np.isfinite(v[i]))
        if bad_rows == "error":
            raise InputError(
                path,
                f"row {row[i]}, column '{col}' (time {float(t[i])!r} s): non-finite value {float(cols[col][i])!r} "
                f"({bad.size} row(s) with non-finite values; bad_rows='skip' drops them)",
            )
        skipped[f"{path.name}: non_finite"] += int(bad.size)
        cols = {k: v[finite] for k, v in cols.items()}
        t, row = cols["time"], row[finite]
    if t.size < 2:
        raise InputError(path, f"{t.size} valid row(s); expected at least 2 with columns {list(cols)}")
    step = np.diff(t)
    back = np.flatnonzero(step < 0)
    if back.size:
        i = back[0] + 1
        raise InputError(
            path,
            f"row {row[i]}, column 'time': time {float(t[i])!r} s is before the previous row's "
            f"{float(t[i - 1])!r} s (times must increase; {back.size} such row(s))",
        )
    dup = np.flatnonzero(step == 0) + 1
    if dup.size:
        i = dup[0]
        if bad_rows == "error":
            raise InputError(
                path,
                f"row {row[i]}, column 'time': duplicate time {float(t[i])!r} s, same as row {row[i - 1]} "
                f"({dup.size} duplicate row(s); bad_rows='skip' keeps the first of each)",
            )
        skipped[f"{path.name}: duplicate_time"] += int(dup.size)
        keep = np.ones(t.size, dtype=bool)
        keep[dup] = False
        cols = {k: v[keep] for k, v in cols.items()}
    return cols


def _gaps(path, t, limit, what, gaps: str):
    """(t_before, t_after) of every spacing of ``t`` above ``limit``; with ``gaps='error'`` the first raises."""
    step = np.diff(t)
    idx = np.flatnonzero(step > limit)
    if idx.size and gaps == "error":
        i = idx[0]
        raise InputError(
            path,
            f"column 'time': gap of {step[i]:.3f} s between t={float(t[i])!r} s and t={float(t[i + 1])!r} s exceeds "
            f"{what}={limit} s ({idx.size} such gap(s); gaps='skip' drops the segments they fall in)",
        )
    return [(float(t[i]), float(t[i + 1])) for i in idx]


def read_run(
    imu_path,
    pro_path,
    terrain: str = "",
    run: str = "",
    max_imu_gap: float = 0.05,
    max_odom_gap: float = 1.0,
    bad_rows: str = "error",
    gaps: str = "skip",
) -> BorealRun:
    """Read and validate one BorealTC run (``imu_NN.csv`` + ``pro_NN.csv``).

    Parameters
    ----------
    imu_path, pro_path : path-like
        The two CSV files of the run (same clock).
    terrain, run : str
        Labels: the class folder's name and the run number ``NN``.
    max_imu_gap : float
        Largest allowed IMU sample spacing in seconds (100 Hz nominal: 0.01 s).
    max_odom_gap : float
        Largest allowed wheel-speed sample spacing in seconds (about 6.5 Hz nominal: 0.154 s).
    bad_rows : {'error', 'skip'}
        Non-finite values and duplicate times: raise InputError, or drop the rows and count them in
        ``BorealRun.skipped_rows`` (for duplicates the first row of a time is kept).
    gaps : {'skip', 'error'}
        Gaps above the limits: record them (the segments they fall in are dropped and counted), or raise.

    Returns
    -------
    BorealRun

    Raises
    ------
    InputError
        Naming the file, row, column and time of the first problem.
    """
    if bad_rows not in BAD_ROWS:
        raise ValueError(f"bad_rows must be one of {list(BAD_ROWS)}, got {bad_rows!r}")
    if gaps not in GAPS:
        raise ValueError(f"gaps must be one of {list(GAPS)}, got {gaps!r}")
    for name, v in (("max_imu_gap", max_imu_gap), ("max_odom_gap", max_odom_gap)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
    imu_path, pro_path = Path(imu_path), Path(pro_path)
    skipped: Counter[str] = Counter()
    imu = _clean_stream(imu_path, read_csv(imu_path, {c: float for c in IMU_COLUMNS}), bad_rows, skipped)
    pro = _clean_stream(pro_path, read_csv(pro_path, {c: float for c in PRO_COLUMNS}), bad_rows, skipped)
    return BorealRun(
        terrain=terrain,
        run=run,
        imu_path=imu_path,
        pro_path=pro_path,
        imu_t=imu["time"],
        az=imu["az"] / G,
        pro_t=pro["time"],
        vel_l=pro["velL"],
        vel_r=pro["velR"],
        skipped_rows=skipped,
        imu_gaps=_gaps(imu_path, imu["time"], max_imu_gap, "max_imu_gap", gaps),
        odom_gaps=_gaps(pro_path, pro["time"], max_odom_gap, "max_odom_gap", gaps),
    )


def find_runs(root) -> list[tuple[str, str, Path, Path]]:
    """``(terrain, run, imu_path, pro_path)`` for every ``<root>/<CLASS>/imu_NN.csv``, sorted.

    Raises InputError when ``root`` is missing, holds no run, or a run lacks its ``pro_NN.csv``.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(
            root,
            "BorealTC data folder not found (expected class folders such as ASPHALT/ with imu_NN.csv and pro_NN.csv)",
        )
    runs = []
    for cls in sorted(p for p in root.iterdir() if p.is_dir()):
        for imu in sorted(cls.glob("imu_*.csv")):
            nn = imu.stem[len("imu_") :]
            pro = cls / f"pro_{nn}.csv"
            if not pro.is_file():
                raise InputError(pro, f"missing: the wheel-speed file of run {nn} (its IMU file {imu.name} exists)")
            runs.append((cls.name, nn, imu, pro))
    if not runs:
        raise InputError(root, "no runs found: expected <root>/<CLASS>/imu_NN.csv with pro_NN.csv beside it")
    return runs


# -- odometry and segmentation (pure kernels) ----------------------------------------------------


def odometry_distance(imu_t, pro_t, vel_l, vel_r):
    """Speed and path distance at the IMU times, from the left/right wheel speeds.

    Parameters
    ----------
    imu_t : (N,) float64
        IMU times, increasing.
    pro_t, vel_l, vel_r : (M,) float64
        Wheel-speed times (same clock) and linear wheel speeds in m/s.

    Returns
    -------
    speed : (N,) float64
        ``|v|`` with ``v = (vel_l + vel_r) / 2`` linearly interpolated to ``imu_t``; NaN for an IMU time
        outside ``[pro_t[0], pro_t[-1]]`` (no extrapolation).
    distance : (N,) float64
        Trapezoidal integral of ``speed`` over ``imu_t`` from the first covered IMU sample (0 there),
        metres, non-decreasing; NaN where ``speed`` is.
    """
    imu_t = np.asarray(imu_t, dtype=np.float64)
    pro_t = np.asarray(pro_t, dtype=np.float64)
    v = 0.5 * (np.asarray(vel_l, dtype=np.float64) + np.asarray(vel_r, dtype=np.float64))
    covered = (imu_t >= pro_t[0]) & (imu_t <= pro_t[-1])
    speed = np.full(imu_t.size, np.nan)
    speed[covered] = np.abs(np.interp(imu_t[covered], pro_t, v))
    distance = np.full(imu_t.size, np.nan)
    idx = np.flatnonzero(covered)
    if idx.size:
        tc, sc = imu_t[idx], speed[idx]
        distance[idx] = np.concatenate([[0.0], np.cumsum(0.5 * (sc[1:] + sc[:-1]) * np.diff(tc))])
    return speed, distance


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


# -- statistics ----------------------------------------------------------------------------------


def _median(v):
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


class _HasValues(Protocol):
    """What :class:`_FeatureSummary` needs of the class it is mixed into: a field or a property."""

    @property
    def values(self) -> dict: ...


class _FeatureSummary:
    """Per-feature medians and counts of finite values, from a ``values`` mapping of feature -> array."""

    @property
    def medians(self: _HasValues) -> dict:
        return {f: _median(v) for f, v in self.values.items()}

    @property
    def counts(self: _HasValues) -> dict:
        return {f: int(np.isfinite(v).sum()) for f, v in self.values.items()}


@dataclass
class RunStats(_FeatureSummary):
    """Motion features of the kept segments of one run."""

    terrain: str
    run: str
    duration_s: float
    distance_m: float
    values: dict  # feature -> (S_kept,) float64 (NaN where the feature was undefined on the segment)
    mean_speed: np.ndarray  # (S_kept,) m/s
    speed: np.ndarray  # (S_kept,) m/s, distance over time (Segments.speed)
    dropped: Counter  # segment skip reason -> count
    dropped_s: Counter  # segment skip reason -> seconds of IMU data in those segments
    feature_errors: Counter  # "feature: message head" -> count (segment kept, that feature NaN)
    skipped_rows: Counter
    imu_gaps: list
    odom_gaps: list
    imu_outside_odometry: int  # IMU samples outside the odometry's time span (no distance known)

    @property
    def n_segments(self) -> int:
        return int(self.mean_speed.size)


@dataclass
class ClassStats(_FeatureSummary):
    """A terrain class: its runs' kept segments pooled (every segment weighs the same in the median)."""

    terrain: str
    runs: list

    @property
    def values(self) -> dict:
        feats = self.runs[0].values.keys() if self.runs else ()
        return {f: np.concatenate([r.values[f] for r in self.runs]) for f in feats}

    @property
    def n_segments(self) -> int:
        return sum(r.n_segments for r in self.runs)

    @property
    def speed(self) -> np.ndarray:
        """(S,) m/s: the speed of each pooled segment, aligned with :attr:`values`."""
        return np.concatenate([r.speed for r in self.runs]) if self.runs else np.zeros(0)

    @property
    def dropped(self) -> Counter:
        return sum((r.dropped for r in self.runs), Counter())


@dataclass
class MotionStats:
    features: tuple
    units: dict  # feature -> unit
    segment_length: float
    min_speed: float
    runs: list  # RunStats, in find_runs order
    classes: dict  # terrain -> ClassStats, sorted by name
    speed_bins: tuple = DEFAULT_SPEED_BINS  # edges (m/s) of the per-speed-bin table

    def format(self) -> str:
        return format_motion_stats(self)


def run_stats(run: BorealRun, features: dict, segment_length=0.25, min_speed=0.05) -> RunStats:
    """Segment one run and apply the built motion stages ``features`` (name -> stage) to each kept segment."""
    speed, distance = run.odometry()
    seg = segment_by_distance(run.imu_t, distance, speed, segment_length, min_speed, run.imu_gaps, run.odom_gaps)
    fs = run.imu_rate
    keep = np.flatnonzero(seg.ok)
    values = {name: np.full(keep.size, np.nan) for name in features}
    errors: Counter[str] = Counter()
    for j, k in enumerate(keep):
        a = run.az[seg.start[k] : seg.stop[k]]
        for name, stage in features.items():
            try:
                values[name][j] = stage(a, fs)
            except ValueError as e:
                head = str(e).split(":")[0].split(" (")[0]
                errors[f"{name}: {head[:60]}"] += 1
    covered = np.isfinite(distance)
    dropped_s: Counter[str] = Counter()
    for k in np.flatnonzero(~seg.ok):
        if seg.stop[k] > seg.start[k]:
            seconds = float(run.imu_t[seg.stop[k] - 1] - run.imu_t[seg.start[k]])
            # typeshed types a Counter's counts as int; the collections docs allow any number (seconds here)
            dropped_s[seg.reason[k]] += seconds  # type: ignore[assignment]
    assert seg.speed is not None  # segment_by_distance always measures it
    return RunStats(
        terrain=run.terrain,
        run=run.run,
        duration_s=float(run.imu_t[-1] - run.imu_t[0]),
        distance_m=float(np.nanmax(distance)) if covered.any() else 0.0,
        values=values,
        mean_speed=seg.mean_speed[keep],
        speed=seg.speed[keep],
        dropped=seg.dropped,
        dropped_s=dropped_s,
        feature_errors=errors,
        skipped_rows=run.skipped_rows,
        imu_gaps=run.imu_gaps,
        odom_gaps=run.odom_gaps,
        imu_outside_odometry=int((~covered).sum()),
    )


def check_speed_bins(edges) -> tuple:
    """The speed-bin edges as a tuple of floats: at least two, finite, >= 0 and strictly increasing (m/s).

    Raises
    ------
    ValueError
        ``speed_bins=<edges>: ...`` saying what is wrong.
    """
    try:
        e = tuple(float(x) for x in edges)
    except (TypeError, ValueError):
        raise ValueError(f"speed_bins={edges!r}: expected numbers (m/s)") from None
    if len(e) < 2 or not all(np.isfinite(e)) or e[0] < 0 or np.any(np.diff(e) <= 0):
        raise ValueError(f"speed_bins={list(e)!r}: expected at least two finite edges >= 0, strictly increasing (m/s)")
    return e


def speed_bin_index(speed, edges) -> np.ndarray:
    """(S,) int64: the bin of each speed, i for ``edges[i] <= v < edges[i + 1]`` (the last bin includes its
    upper edge); -1 outside the edges or NaN."""
    v = np.asarray(speed, dtype=np.float64)
    e = np.asarray(edges, dtype=np.float64)
    k = np.searchsorted(e, v, side="right") - 1
    k = np.where(v == e[-1], e.size - 2, k)
    return np.where(np.isfinite(v) & (k >= 0) & (k <= e.size - 2), k, -1).astype(np.int64)


def speed_bin_rows(st: "MotionStats") -> list[dict]:
    """Per class and speed bin with segments: ``terrain``, ``lo``, ``hi`` (m/s), ``n`` segments, the
    ``median_speed`` (m/s) and ``medians`` (feature -> median over the bin's segments); classes sorted, bins
    in order. Segments outside the edges are in no row (:func:`speed_bin_outside` counts them)."""
    rows = []
    e = st.speed_bins
    for c in st.classes.values():
        k = speed_bin_index(c.speed, e)
        vals = c.values
        for i in range(len(e) - 1):
            m = k == i
            if m.any():
                rows.append(
                    {
                        "terrain": c.terrain,
                        "lo": e[i],
                        "hi": e[i + 1],
                        "n": int(m.sum()),
                        "median_speed": _median(c.speed[m]),
                        "medians": {f: _median(v[m]) for f, v in vals.items()},
                    }
                )
    return rows


def speed_bin_outside(st: "MotionStats") -> int:
    """Kept segments whose speed lies outside the speed-bin edges."""
    return sum(int((speed_bin_index(c.speed, st.speed_bins) < 0).sum()) for c in st.classes.values())


def motion_stats(
    root,
    features=DEFAULT_FEATURES,
    segment_length=0.25,
    min_speed=0.05,
    max_imu_gap=0.05,
    max_odom_gap=1.0,
    bad_rows="error",
    gaps="skip",
    progress=False,
    speed_bins=DEFAULT_SPEED_BINS,
) -> MotionStats:
    """Motion features of every 0.25 m of travel of every BorealTC run under ``root``, per run and per class.

    Parameters
    ----------
    root : path-like
        A folder of class folders (``ASPHALT/imu_00.csv``, ``ASPHALT/pro_00.csv``, ...).
    features : sequence of str
        Built-in motion stage names (:func:`tcp.stages.motion.feature_names`), applied with their default
        options to ``az`` in g.
    segment_length : float
        Metres of travel per segment.
    min_speed : float
        A segment whose mean absolute speed is below this (m/s) is dropped as ``not_moving``.
    max_imu_gap, max_odom_gap, bad_rows, gaps
        As :func:`read_run`.
    progress : bool
        Show a progress bar on stderr.
    speed_bins : sequence of float
        Edges (m/s) of the per-class-and-speed-bin table (:func:`speed_bin_rows`), see :func:`check_speed_bins`.

    Returns
    -------
    MotionStats
        ``runs`` (:class:`RunStats`) and ``classes`` (:class:`ClassStats`), each with ``medians`` and
        ``counts`` per feature, ``n_segments`` kept and ``dropped`` (reason -> count).
    """
    features = tuple(features)
    speed_bins = check_speed_bins(speed_bins)
    if not features:
        raise ValueError(f"features must name at least one motion feature; allowed: {feature_names()}")
    stages = {name: build_motion(name) for name in features}
    found = find_runs(root)
    it = found
    if progress:
        from tqdm import tqdm

        it = tqdm(found, desc="BorealTC runs", unit="run", file=sys.stderr, disable=None)  # off when not a TTY
    runs = []
    for terrain, nn, imu, pro in it:
        run = read_run(
            imu, pro, terrain, nn, max_imu_gap=max_imu_gap, max_odom_gap=max_odom_gap, bad_rows=bad_rows, gaps=gaps
        )
        runs.append(run_stats(run, stages, segment_length, min_speed))
    classes: dict[str, ClassStats] = {}
    for r in runs:
        classes.setdefault(r.terrain, ClassStats(r.terrain, []))
        classes[r.terrain].runs.append(r)
    return MotionStats(
        features,
        {n: s.unit for n, s in stages.items()},
        float(segment_length),
        float(min_speed),
        runs,
        dict(sorted(classes.items())),
        speed_bins,
    )


# -- printing ------------------------------------------------------------------------------------


def _table(rows) -> str:
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    out = []
    for j, r in enumerate(rows):
        out.append(
            "  ".join(str(c).ljust(w) if i < 2 else str(c).rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
        )
        if j == 0:
            out.append("  ".join("-" * w for w in widths))
    return "\n".join(out)


def _fmt(x) -> str:
    return "-" if not np.isfinite(x) else f"{x:.4g}"


def _reasons(c: Counter, seconds: Counter | None = None) -> str:
    if seconds is None:
        return ", ".join(f"{k} {v}" for k, v in sorted(c.items())) or "-"
    return ", ".join(f"{k} {v} ({seconds.get(k, 0.0):.1f} s)" for k, v in sorted(c.items())) or "-"


def format_motion_stats(st: MotionStats) -> str:
    """The per-run table, the per-class table (medians over segments) and what was dropped and why."""
    feat_cols = [f"{f} [{st.units[f]}]" for f in st.features]
    head = ["class", "run", "time [s]", "dist [m]", "segments", "dropped"] + feat_cols
    rows = [head]
    for r in st.runs:
        rows.append(
            [r.terrain, r.run, f"{r.duration_s:.1f}", f"{r.distance_m:.2f}", r.n_segments, sum(r.dropped.values())]
            + [_fmt(r.medians[f]) for f in st.features]
        )
    parts = [
        f"Per run: medians over segments of {st.segment_length:g} m of travel (az in g; min speed {st.min_speed:g} m/s)",
        _table(rows),
        "",
    ]
    rows = [["class", "runs", "segments", "dropped"] + feat_cols]
    for c in st.classes.values():
        rows.append(
            [c.terrain, len(c.runs), c.n_segments, sum(c.dropped.values())] + [_fmt(c.medians[f]) for f in st.features]
        )
    parts += ["Per class: medians over the pooled segments of its runs", _table(rows), ""]
    rows = [["class", "speed [m/s]", "segments", "median speed [m/s]"] + feat_cols]
    for b in speed_bin_rows(st):
        rows.append(
            [b["terrain"], f"{b['lo']:g}-{b['hi']:g}", b["n"], f"{b['median_speed']:.3f}"]
            + [_fmt(b["medians"][f]) for f in st.features]
        )
    outside = speed_bin_outside(st)
    parts += [
        "Per class and speed bin: medians over the segments whose speed (distance over time, wheel "
        "odometry) falls in the bin" + (f"; {outside} segment(s) outside the bins" if outside else ""),
        _table(rows) if len(rows) > 1 else "(no segment in any bin)",
        "",
    ]
    parts.append("Dropped segments, and other skips, by run:")
    for r in st.runs:
        notes = []
        if r.dropped:
            notes.append(f"segments: {_reasons(r.dropped, r.dropped_s)}")
        if r.feature_errors:
            notes.append(f"feature undefined: {_reasons(r.feature_errors)}")
        if r.skipped_rows:
            notes.append(f"rows: {_reasons(r.skipped_rows)}")
        if r.imu_gaps:
            notes.append(f"{len(r.imu_gaps)} IMU gap(s), first at t={r.imu_gaps[0][0]:.2f}-{r.imu_gaps[0][1]:.2f} s")
        if r.odom_gaps:
            notes.append(
                f"{len(r.odom_gaps)} odometry gap(s), first at t={r.odom_gaps[0][0]:.2f}-{r.odom_gaps[0][1]:.2f} s"
            )
        if r.imu_outside_odometry:
            notes.append(f"{r.imu_outside_odometry} IMU sample(s) outside the odometry's time span")
        parts.append(f"  {r.terrain}/{r.run}: " + ("; ".join(notes) if notes else "nothing dropped"))
    total: Counter[str] = sum((r.dropped for r in st.runs), Counter())
    total_s: Counter[str] = sum((r.dropped_s for r in st.runs), Counter())
    parts.append(f"Total: {sum(r.n_segments for r in st.runs)} segments kept; dropped: {_reasons(total, total_s)}")
    return "\n".join(parts)


def main(argv=None) -> int:
    """``tcp motion-stats [ROOT]``: print the motion features of BorealTC runs per run and per class."""
    p = argparse.ArgumentParser(
        prog="tcp motion-stats",
        description="Motion features of every segment of travel of BorealTC-style CSV runs "
        "(<ROOT>/<CLASS>/imu_NN.csv + pro_NN.csv), with medians per run and per class.",
    )
    p.add_argument("root", nargs="?", type=Path, default=None, help="the data folder (default: $TCP_BOREALTC_DIR)")
    p.add_argument(
        "--features",
        default=",".join(DEFAULT_FEATURES),
        help=f"comma-separated motion features (default: all); allowed: {','.join(feature_names())}",
    )
    p.add_argument("--segment-length", type=float, default=0.25, help="metres of travel per segment (default: 0.25)")
    p.add_argument(
        "--min-speed",
        type=float,
        default=0.05,
        help="drop a segment whose mean |speed| is below this, m/s (default: 0.05)",
    )
    p.add_argument("--max-imu-gap", type=float, default=0.05, help="largest IMU sample spacing, s (default: 0.05)")
    p.add_argument(
        "--max-odom-gap", type=float, default=1.0, help="largest wheel-speed sample spacing, s (default: 1.0)"
    )
    p.add_argument(
        "--bad-rows",
        choices=BAD_ROWS,
        default="error",
        help="non-finite or duplicate-time rows: error (default) or skip and count",
    )
    p.add_argument(
        "--gaps",
        choices=GAPS,
        default="skip",
        help="gaps above the limits: skip their segments and count (default) or error",
    )
    p.add_argument(
        "--speed-bins",
        default=",".join(f"{e:g}" for e in DEFAULT_SPEED_BINS),
        metavar="EDGES",
        help="comma-separated speed-bin edges in m/s, increasing, for the per-class-and-speed table "
        f"(default: {','.join(f'{e:g}' for e in DEFAULT_SPEED_BINS)})",
    )
    a = p.parse_args(argv)
    root = a.root
    if root is None:
        env = os.environ.get("TCP_BOREALTC_DIR")
        if not env:
            p.error("give the data folder ROOT or set TCP_BOREALTC_DIR")
        root = Path(env)
    feats = [f.strip() for f in a.features.split(",") if f.strip()]
    unknown = [f for f in feats if f not in feature_names()]
    if unknown or not feats:
        p.error(f"unknown motion feature(s) {unknown}; allowed: {feature_names()}")
    try:
        bins = check_speed_bins(x for x in a.speed_bins.split(",") if x.strip())
    except ValueError as e:
        p.error(f"--speed-bins {a.speed_bins!r}: {e}")
    try:
        st = motion_stats(
            root,
            feats,
            a.segment_length,
            a.min_speed,
            a.max_imu_gap,
            a.max_odom_gap,
            a.bad_rows,
            a.gaps,
            progress=True,
            speed_bins=bins,
        )
    except (InputError, ValueError) as e:
        print(f"tcp motion-stats: error: {e}", file=sys.stderr)
        return 2
    print(st.format())
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
