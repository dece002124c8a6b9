"""``tcp motion-stats``: the command line over :func:`tcp.data.borealtc.stats.motion_stats`."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from tcp.core.errors import InputError
from tcp.data.borealtc.runs import BAD_ROWS, GAPS
from tcp.data.borealtc.stats import DEFAULT_FEATURES, DEFAULT_SPEED_BINS, check_speed_bins, motion_stats
from tcp.stages.motion import feature_names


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
