"""``tcp motion-stats``: motion features of BorealTC-style IMU + wheel-speed CSV logs."""

from __future__ import annotations


def motion_stats(argv):
    # deferred: for `tcp motion-stats` only
    from tcp.data.borealtc.command import main as motion_stats_main

    return motion_stats_main(argv)
