"""Motion features of BorealTC runs: per run, per terrain class and per class and speed bin, and their tables."""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tcp.data.borealtc.runs import BorealRun, find_runs, read_run
from tcp.data.borealtc.segments import segment_by_distance
from tcp.stages.motion import build_motion, feature_names

DEFAULT_FEATURES = ("amplitude", "rms", "kurtosis", "skewness", "crest", "band_power")
DEFAULT_SPEED_BINS = (0.05, 0.15, 0.25, 0.35, 0.5, 1.0)
"""Edges of the speed bins (m/s): [0.05, 0.15), [0.15, 0.25), ..., [0.5, 1.0]. The first is the default
``min_speed``; the Husky of BorealTC tops out at 1 m/s, and its runs drive at about 0.2, 0.24, 0.39, 0.47 and
0.79 m/s."""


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
