"""The streaming engine's rolling local grid: costs fused over frames in the odometry frame (issue 31).

Axes: the odometry frame's map axes of :mod:`tcp.online.costmap` (ROS REP-103: ``X = z`` forward at the
odometry's origin, ``Y = -x`` to the left, metres). The plane is cut into square cells of ``resolution``
metres at fixed positions: cell ``(i, j)`` (integers of any sign) covers ``X`` in ``[i r, (i + 1) r)`` and
``Y`` in ``[j r, (j + 1) r)``; its centre is ``((i + 1/2) r, (j + 1/2) r)``. A ROI's ground rectangle
covers the cells whose centre lies inside it (:func:`cells_in_quad`, the rule of
:func:`tcp.online.costmap.rasterise`, whose lattice is this one at the same resolution).

Window: the grid holds ``size x size`` cells around the robot. Its lower-left cell is
``(i0, j0) = floor(robot (X, Y) / r) - size // 2``: the window moves by whole cells as the robot moves, so a
cell keeps its world position, and only the cells that enter or leave the window change.

Fusion (precision-weighted, the product of Gaussians): every ROI of every frame is one observation
``(c_k, s_k)`` (its predicted mean and standard deviation) of each cell it covers. A cell's fused cost and
standard deviation over the observations ``k`` alive are

    mean = sum_k(c_k / s_k^2) / sum_k(1 / s_k^2),      std = sqrt(1 / sum_k(1 / s_k^2)),

with ``s_k`` floored at ``min_std`` (a zero std would weigh infinitely). This is the posterior of a constant
cost under independent Gaussian errors: the std shrinks as ``1/sqrt(n)`` with ``n`` equal observations,
which overstates the confidence where the observations' errors are correlated (the same terrain seen by
consecutive frames); ``count`` says how many observations a cell holds. An observation made at stamp ``t``
is alive while ``now - t <= max_age`` (stream time: the stamps, not the wall clock, so a bag replays the
same); ``now`` is the latest stamp the grid was given. The fused values are recomputed from the alive
observations at every update, so the grid is exactly a function of them and of the window, whatever the
path: a cell that leaves the window and comes back within ``max_age`` has its observations back. A ROI
whose mean or std is not finite is left out (counted in :attr:`LocalGrid.skipped`). Cells no alive
observation covers are unknown: NaN mean and std, count 0.

Arrays: ``mean[j - j0, i - i0]``, row by ``Y`` upwards from the origin, column by ``X``: the order of a
``nav_msgs/OccupancyGrid``'s ``data`` (``origin`` is its ``info.origin`` position, the lower-left corner of
cell ``(i0, j0)``), so ``occupancy(snapshot.mean, cost_range).ravel()`` is that message's data
(:func:`occupancy`).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from tcp.core.errors import InputError
from tcp.core.limits import MAX_COSTMAP_CELLS
from tcp.online.costmap import check_resolution, inside_convex

UNKNOWN_OCCUPANCY = -1
"""The occupancy of a cell without an observation (``nav_msgs/OccupancyGrid``'s unknown)."""
MAX_OCCUPANCY = 100


def cells_in_quad(quad, resolution) -> np.ndarray:
    """``(n, 2)`` int64 lattice indices ``(i, j)`` of the cells whose centre lies inside a convex quadrilateral.

    Parameters
    ----------
    quad : (4, 2) float array
        Corners (X, Y) in order, map axes (e.g. one ROI of :func:`tcp.online.costmap.roi_rectangles`).
    resolution : float
        Metres per cell.
    """
    quad = np.asarray(quad, dtype=np.float64).reshape(4, 2)
    lo = np.floor(quad.min(axis=0) / resolution).astype(np.int64)
    hi = np.ceil(quad.max(axis=0) / resolution).astype(np.int64)
    i = np.arange(lo[0], hi[0] + 1)
    j = np.arange(lo[1], hi[1] + 1)
    ig, jg = np.meshgrid(i, j)
    inside = inside_convex(quad, (ig + 0.5) * resolution, (jg + 0.5) * resolution)
    return np.column_stack([ig[inside], jg[inside]]).astype(np.int64)


def occupancy(values, value_range) -> np.ndarray:
    """int8 occupancy 0..100 of costs (or stds), unknown (NaN) as -1: a ``nav_msgs/OccupancyGrid``'s values.

    ``occupancy = round(100 (v - lo) / (hi - lo))`` (ties to even), clipped to 0..100: ``lo`` maps to 0 and
    ``hi`` to 100, linearly. The engine's cost grid uses the model's training targets' range
    (:attr:`tcp.online.predictor.Predictor.cost_range`); its std grid ``(0, hi - lo)``: 100 is a std as wide
    as the whole range of training costs.

    Parameters
    ----------
    values : float array
        NaN where unknown.
    value_range : (float, float)
        ``(lo, hi)`` with ``hi > lo``, both finite.

    Raises
    ------
    InputError
        The range is not two finite numbers with ``hi > lo``.
    """
    lo, hi = (float(v) for v in value_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise InputError("occupancy", f"value range must be two finite numbers lo < hi, got {tuple(value_range)}")
    v = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        level = np.clip(np.round(MAX_OCCUPANCY * (v - lo) / (hi - lo)), 0, MAX_OCCUPANCY)
    return np.where(np.isnan(v), UNKNOWN_OCCUPANCY, np.nan_to_num(level)).astype(np.int8)


@dataclass(frozen=True)
class GridSnapshot:
    """The local grid at one moment (copies: safe to keep and to read from another thread).

    Attributes
    ----------
    mean, std : (size, size) float64
        Fused cost and standard deviation per cell (the model's target unit), NaN where unknown.
    count : (size, size) int64
        Observations fused per cell.
    origin : (2,) float64
        Map (X, Y) of the lower-left corner of the grid, metres.
    cell_index : (2,) int64
        Lattice index ``(i0, j0)`` of the lower-left cell (``origin = cell_index * resolution``).
    resolution : float
        Metres per cell.
    stamp : float or None
        The stream time of the last update (seconds); None before any.
    """

    mean: np.ndarray
    std: np.ndarray
    count: np.ndarray
    origin: np.ndarray
    cell_index: np.ndarray
    resolution: float
    stamp: float | None

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) arrays of every cell's centre, shaped like :attr:`mean`."""
        H, W = self.mean.shape
        X = (self.cell_index[0] + np.arange(W) + 0.5) * self.resolution
        Y = (self.cell_index[1] + np.arange(H) + 0.5) * self.resolution
        return np.meshgrid(X, Y)

    def occupancy(self, cost_range) -> tuple[np.ndarray, np.ndarray]:
        """int8 ``(cost, std)`` occupancy grids (:func:`occupancy`): the cost over ``cost_range``, the std over
        ``(0, hi - lo)``."""
        lo, hi = (float(v) for v in cost_range)
        return occupancy(self.mean, (lo, hi)), occupancy(self.std, (0.0, hi - lo))


@dataclass(frozen=True)
class _Observation:
    stamp: float
    i: np.ndarray  # (n,) int64 lattice indices of the cells covered
    j: np.ndarray
    w: np.ndarray  # (n,) 1 / s^2
    wc: np.ndarray  # (n,) c / s^2


class LocalGrid:
    """A rolling grid of costs fused over frames (see the module's text for the rule).

    Only :meth:`update` (and :meth:`move_to`, :meth:`add`, :meth:`expire`) change it; call them from one
    thread. :meth:`snapshot` may be called from any.

    Parameters
    ----------
    size : int
        Cells per side (the window is ``size * resolution`` metres square).
    resolution : float
        Metres per cell (at least :data:`tcp.core.limits.MIN_COSTMAP_RESOLUTION`).
    max_age : float
        Seconds of stream time an observation stays in the fusion.
    min_std : float
        Floor of an observation's standard deviation in the weights.
    max_observations : int
        At most this many frames' observations are kept (the oldest go first), a bound on memory whatever
        the stamps do.
    """

    def __init__(self, size=200, resolution=0.05, max_age=30.0, min_std=1e-6, max_observations=10_000):
        self.size = _positive_int(size, "size")
        if self.size * self.size > MAX_COSTMAP_CELLS:
            raise InputError(
                "local grid", f"size {self.size} gives {self.size**2:.3g} cells; at most {MAX_COSTMAP_CELLS:.0e}"
            )
        self.resolution = check_resolution(resolution, "local grid resolution")
        self.max_age = _positive_float(max_age, "max_age")
        self.min_std = _positive_float(min_std, "min_std")
        self.skipped = 0
        self._obs: deque[_Observation] = deque(maxlen=_positive_int(max_observations, "max_observations"))
        self._index = np.zeros(2, dtype=np.int64)
        self._now: float | None = None
        self._lock = threading.Lock()
        self._snapshot = self._fuse()

    # -- changes ------------------------------------------------------------------------------------

    def move_to(self, robot_xy) -> None:
        """Centre the window on the robot's map (X, Y): lower-left cell ``floor(robot / r) - size // 2``."""
        xy = np.asarray(robot_xy, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(xy)):
            raise InputError("local grid", f"robot position must be finite, got {xy.tolist()}")
        self._index = np.floor(xy / self.resolution).astype(np.int64) - self.size // 2

    def add(self, stamp, cells, means, stds) -> None:
        """One frame's observations: ``cells[k]`` ((n_k, 2) lattice indices) observed with ``means[k]``, ``stds[k]``."""
        i, j, w, wc = [], [], [], []
        for c, m, s in zip(cells, np.asarray(means, np.float64).ravel(), np.asarray(stds, np.float64).ravel()):
            if not (np.isfinite(m) and np.isfinite(s)):
                self.skipped += 1
                continue
            c = np.asarray(c, dtype=np.int64).reshape(-1, 2)
            weight = 1.0 / max(float(s), self.min_std) ** 2
            i.append(c[:, 0])
            j.append(c[:, 1])
            w.append(np.full(len(c), weight))
            wc.append(np.full(len(c), weight * m))
        if i:
            self._obs.append(_Observation(float(stamp), *(np.concatenate(a) for a in (i, j, w, wc))))
        self._advance(stamp)

    def expire(self, now) -> None:
        """Drop the observations older than ``max_age`` at stream time ``now`` (the latest time given counts)."""
        latest = self._advance(now)
        while self._obs and latest - self._obs[0].stamp > self.max_age:
            self._obs.popleft()

    def update(self, stamp, robot_xy, cells, means, stds) -> GridSnapshot:
        """Move to the robot, add one frame's observations at ``stamp``, expire, fuse: the new snapshot."""
        self.move_to(robot_xy)
        self.add(stamp, cells, means, stds)
        self.expire(stamp)
        snap = self._fuse()
        with self._lock:
            self._snapshot = snap
        return snap

    def reset(self) -> None:
        """Forget every observation (a stream that starts again, e.g. a bag played anew)."""
        self._obs.clear()
        self._now = None
        snap = self._fuse()
        with self._lock:
            self._snapshot = snap

    # -- reading ------------------------------------------------------------------------------------

    def snapshot(self) -> GridSnapshot:
        """The grid as of the last :meth:`update`."""
        with self._lock:
            return self._snapshot

    @property
    def n_observations(self) -> int:
        """Frames whose observations are alive."""
        return len(self._obs)

    def _advance(self, now) -> float:
        now = float(now)
        self._now = now if self._now is None else max(self._now, now)
        return self._now

    def _fuse(self) -> GridSnapshot:
        n = self.size
        count = np.zeros(n * n, dtype=np.int64)
        sw = np.zeros(n * n)
        swc = np.zeros(n * n)
        if self._obs:
            li = np.concatenate([o.i for o in self._obs]) - self._index[0]
            lj = np.concatenate([o.j for o in self._obs]) - self._index[1]
            keep = (li >= 0) & (li < n) & (lj >= 0) & (lj < n)
            flat = (lj * n + li)[keep]
            count = np.bincount(flat, minlength=n * n)
            sw = np.bincount(flat, np.concatenate([o.w for o in self._obs])[keep], minlength=n * n)
            swc = np.bincount(flat, np.concatenate([o.wc for o in self._obs])[keep], minlength=n * n)
        known = count > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(known, swc / sw, np.nan)
            std = np.where(known, np.sqrt(1.0 / sw), np.nan)
        return GridSnapshot(
            mean=mean.reshape(n, n),
            std=std.reshape(n, n),
            count=count.astype(np.int64).reshape(n, n),
            origin=self._index * self.resolution,
            cell_index=self._index.copy(),
            resolution=self.resolution,
            stamp=self._now,
        )


def _positive_int(value, name) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError("local grid", f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _positive_float(value, name) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        raise InputError("local grid", f"{name} must be a finite number > 0, got {value!r}")
    return v
