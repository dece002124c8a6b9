"""The persistence baseline: predict a frame's cost by the cost the robot measured last.

When frame i is taken (time ``t_i``), the robot has finished driving the motion windows of some earlier
frames of the same run: those whose window's last IMU sample is at or before ``t_i``. Persistence
predicts the measured target of the latest of them: what a robot that only remembers the last thing it
felt would say about the ground ahead. A frame's own window lies ahead of the frame (it starts when the
wheels reach the ROI), so it never counts as finished.

Only the samples passed in count: a frame that pairing skipped, or one left out of the arrays, has no
measured target to remember. Pure functions of arrays; nothing here reads a run.
"""

from __future__ import annotations

import numpy as np


def _check(run, t, t_window_end):
    run = np.asarray(run, dtype=object).ravel()
    t = np.asarray(t, dtype=np.float64).ravel()
    t_end = np.asarray(t_window_end, dtype=np.float64).ravel()
    n = run.size
    for name, a in (("t", t), ("t_window_end", t_end)):
        if a.size != n:
            raise ValueError(f"{name} must have one value per sample ({n}), got {a.size}")
    for name, a in (("t", t), ("t_window_end", t_end)):
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"{name} holds {int((~np.isfinite(a)).sum())} non-finite value(s); "
                "persistence needs every frame's times"
            )
    return run, t, t_end


def persistence_index(run, t, t_window_end) -> np.ndarray:
    """(n,) int64: for each sample, the sample whose measured target persistence reports, or -1 when none.

    Among the samples of the same ``run`` whose motion window had ended at or before this sample's frame
    time (``t_window_end[j] <= t[i]``), the one whose window ended last; of several ending at the same time
    (the two ROI rows of a frame, which share their target), the one with the latest frame time, then the
    highest index.

    Parameters
    ----------
    run : (n,) run names
    t : (n,) float64, frame times (s, the run's clock)
    t_window_end : (n,) float64, time of each sample's last motion-window IMU sample (s)

    Raises
    ------
    ValueError
        Arrays of different lengths, or a non-finite time.
    """
    run, t, t_end = _check(run, t, t_window_end)
    out = np.full(run.size, -1, dtype=np.int64)
    for name in dict.fromkeys(run.tolist()):
        rows = np.flatnonzero(run == name)
        order = rows[np.lexsort((rows, t[rows], t_end[rows]))]  # by window end, then frame time, then index
        k = np.searchsorted(t_end[order], t[rows], side="right") - 1
        out[rows] = np.where(k >= 0, order[np.maximum(k, 0)], -1)
    return out


def persistence_values(run, t, t_window_end, y) -> np.ndarray:
    """(n,) float64: the persistence prediction of each sample, ``y[persistence_index(...)]``; NaN where the
    robot had finished no window of the run yet (the run's first frames).

    Parameters
    ----------
    run, t, t_window_end : as :func:`persistence_index`
    y : (n,) float64, the measured targets
    """
    y = np.asarray(y, dtype=np.float64).ravel()
    j = persistence_index(run, t, t_window_end)
    if y.size != j.size:
        raise ValueError(f"y must have one value per sample ({j.size}), got {y.size}")
    return np.where(j >= 0, y[np.maximum(j, 0)], np.nan)
