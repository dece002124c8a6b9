"""Finding, reading and validating BorealTC runs (``imu_NN.csv`` + ``pro_NN.csv``), and their wheel odometry.

See :mod:`tcp.data.borealtc` for the file format and the flow of the data.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tcp import G
from tcp.core.errors import InputError
from tcp.core.io import read_csv

IMU_COLUMNS = ("time", "az")
PRO_COLUMNS = ("time", "velL", "velR")
BAD_ROWS = ("error", "skip")
GAPS = ("skip", "error")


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
