"""The streaming engine's time series: stamps checked per stream, odometry poses interpolated at an image's
stamp, IMU samples buffered (issue 31).

Poses are tcp's (the run logs' ``odometry.csv``, :mod:`tcp.data.runlog`): ``(z, x, heading)`` in the world
frame of SPEC §1, metres and radians, heading positive towards ``+x``; the map axes of the costmap are
``X = z``, ``Y = -x`` (:mod:`tcp.online.costmap`). A ROS adapter converts ``nav_msgs/Odometry``
(``position.x`` forward, ``position.y`` left, yaw counter-clockwise) as ``z = position.x``,
``x = -position.y``, ``heading = -yaw``.

The pose at a stamp ``t`` between samples ``i`` and ``j = i + 1`` (``t_i < t <= t_j``), with
``a = (t - t_i) / (t_j - t_i)``: ``z = z_i + a (z_j - z_i)``, ``x`` likewise, and
``heading = heading_i + a d`` with ``d`` the shortest signed angle from ``heading_i`` to ``heading_j``
(``math.remainder(heading_j - heading_i, 2 pi)``, in ``[-pi, pi]``). A heading is not wrapped afterwards, so a
continuous (unwrapped) heading gives what ``np.interp`` over ``np.unwrap`` gives (what ``tcp predict`` does
for a run log). At a sample's own stamp the pose is that sample.

The speed at ``t`` (for a speed-aware model, m/s): the twist's forward speed, interpolated linearly the same
way, where both samples around ``t`` carry one (at a sample's own stamp: its own, where it carries one); else
the finite difference of the two poses around ``t``, ``hypot(z_j - z_i, x_j - x_i) / (t_j - t_i)`` (at a
sample's own stamp: the interval that ends there, or the one that starts there for the first sample). The
finite difference is a speed over one odometry interval, unsigned; a twist's speed keeps its sign.
"""

from __future__ import annotations

import bisect
import math
import numbers
from collections import deque
from dataclasses import dataclass

import numpy as np

from tcp.core.errors import InputError

READY, WAIT, BEFORE = "ready", "wait", "before"
"""What :meth:`OdometryBuffer.lookup` finds at a stamp: a pose; no sample at or after it yet; the stamp lies
before the oldest sample kept (no pose will ever come)."""


def check_stamp(stream: str, stamp, previous) -> float:
    """A stream's stamp as a float, checked: a finite number of seconds, not before ``previous`` (the stream's
    last accepted stamp, or None).

    Raises
    ------
    InputError
        ``odometry: stamp 12.3 s is before the previous odometry stamp 12.5 s; stamps must be non-decreasing
        per stream``, naming the stream, the stamp and what was expected.
    """
    real = isinstance(stamp, numbers.Real) and not isinstance(stamp, (bool, np.bool_))
    value = float(stamp) if real else float("nan")
    if not math.isfinite(value):
        raise InputError(stream, f"stamp {stamp!r} is not a finite time in seconds")
    if previous is not None and value < previous:
        raise InputError(
            stream,
            f"stamp {value!r} s is before the previous {stream} stamp {previous!r} s; stamps must be "
            "non-decreasing per stream (a clock that jumps back, e.g. a bag played again, needs a reset)",
        )
    return value


def check_value(stream: str, name: str, value, stamp) -> float:
    """A sample's value as a finite float; InputError naming the stream, the value and the stamp otherwise."""
    real = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
    v = float(value) if real else float("nan")
    if not math.isfinite(v):
        raise InputError(stream, f"{name}={value!r} at stamp {stamp!r} s: expected a finite number")
    return v


def shortest_angle(a: float, b: float) -> float:
    """The signed angle from ``a`` to ``b`` of least magnitude, in ``[-pi, pi]`` (radians)."""
    return math.remainder(b - a, math.tau)


@dataclass(frozen=True)
class PoseLookup:
    """What the odometry says at one stamp.

    Attributes
    ----------
    status : str
        :data:`READY`, :data:`WAIT` or :data:`BEFORE`.
    pose : (3,) float64 or None
        ``(z, x, heading)`` when ready.
    speed : float or None
        The speed at the stamp (m/s; see the module's text), None when ready with a single sample and no twist.
    latest : float or None
        The newest odometry stamp kept.
    oldest : float or None
        The oldest odometry stamp kept.
    """

    status: str
    pose: np.ndarray | None = None
    speed: float | None = None
    latest: float | None = None
    oldest: float | None = None


class OdometryBuffer:
    """The recent odometry samples, for the pose and speed at an image's stamp. Not thread-safe by itself:
    the engine calls it under its lock.

    Parameters
    ----------
    horizon : float
        Seconds of stream time kept behind the newest sample (one more sample before them is kept, so that a
        stamp at the horizon still has its pose), and never those a frame still waiting needs (``keep`` of
        :meth:`append`: odometry that arrives faster than frames are computed, as from a bag played fast).
    max_samples : int
        At most this many samples are kept (the oldest go first), a bound on memory whatever the rate.
    """

    def __init__(self, horizon=10.0, max_samples=100_000):
        self.horizon = float(horizon)
        self.max_samples = int(max_samples)
        self._t: list[float] = []
        self._rows: list[tuple[float, float, float, float]] = []  # z, x, heading, twist speed (NaN: none)

    def __len__(self) -> int:
        return len(self._t)

    @property
    def latest(self) -> float | None:
        return self._t[-1] if self._t else None

    def append(self, stamp, z, x, heading, speed=None, keep=None) -> float:
        """Add one sample (its stamp checked by :func:`check_stamp`, its values finite); a sample at the newest
        stamp replaces that sample. ``keep``: a stamp whose pose must stay available (the oldest frame waiting),
        whatever the horizon. Returns the stamp.

        Raises
        ------
        InputError
            A bad stamp, or a value (z, x, heading, speed) that is not a finite number.
        """
        t = check_stamp("odometry", stamp, self.latest)
        row = (
            check_value("odometry", "z", z, t),
            check_value("odometry", "x", x, t),
            check_value("odometry", "heading", heading, t),
            math.nan if speed is None else check_value("odometry", "speed", speed, t),
        )
        if self._t and self._t[-1] == t:
            self._rows[-1] = row
        else:
            self._t.append(t)
            self._rows.append(row)
        self._trim(keep)
        return t

    def _trim(self, keep) -> None:
        start = self._t[-1] - self.horizon if keep is None else min(self._t[-1] - self.horizon, float(keep))
        cut = bisect.bisect_left(self._t, start) - 1  # keep one sample before the start
        cut = max(cut, len(self._t) - self.max_samples)
        if cut > 0 and (cut >= 64 or len(self._t) > self.max_samples):  # amortised: a few deletions at a time
            del self._t[:cut], self._rows[:cut]

    def clear(self) -> None:
        self._t.clear()
        self._rows.clear()

    def lookup(self, stamp: float) -> PoseLookup:
        """The pose (and speed) at ``stamp``: :data:`READY` once a sample at or after it exists, :data:`WAIT`
        before, :data:`BEFORE` when ``stamp`` precedes every sample kept."""
        t = self._t
        if not t or stamp > t[-1]:
            return PoseLookup(WAIT, latest=self.latest, oldest=t[0] if t else None)
        j = bisect.bisect_left(t, stamp)  # t[j] >= stamp
        if t[j] == stamp:
            z, x, h, v = self._rows[j]
            at: float | None = v
            if not math.isfinite(v):
                k = j if j > 0 else 1  # the interval ending at j, or the first one
                at = self._finite_difference(k - 1, k) if k < len(t) else None
            return PoseLookup(READY, np.array([z, x, h]), at, t[-1], t[0])
        if j == 0:
            return PoseLookup(BEFORE, latest=t[-1], oldest=t[0])
        i = j - 1
        a = (stamp - t[i]) / (t[j] - t[i])
        (zi, xi, hi, vi), (zj, xj, hj, vj) = self._rows[i], self._rows[j]
        pose = np.array([zi + a * (zj - zi), xi + a * (xj - xi), hi + a * shortest_angle(hi, hj)])
        if math.isfinite(vi) and math.isfinite(vj):
            speed: float | None = vi + a * (vj - vi)
        else:
            speed = self._finite_difference(i, j)
        return PoseLookup(READY, pose, speed, t[-1], t[0])

    def _finite_difference(self, i: int, j: int) -> float:
        (zi, xi, *_), (zj, xj, *_) = self._rows[i], self._rows[j]
        return math.hypot(zj - zi, xj - xi) / (self._t[j] - self._t[i])


class ImuBuffer:
    """The recent IMU samples (stamp, vertical acceleration in g), buffered and counted only: a later issue
    learns from them. Keeps ``horizon`` seconds of stream time behind the newest sample, at most
    ``max_samples``."""

    def __init__(self, horizon=10.0, max_samples=100_000):
        self.horizon = float(horizon)
        self._samples: deque[tuple[float, float]] = deque(maxlen=int(max_samples))
        self.count = 0

    @property
    def latest(self) -> float | None:
        return self._samples[-1][0] if self._samples else None

    def append(self, stamp, az) -> float:
        """Add one sample; InputError for a bad stamp (:func:`check_stamp`) or a non-finite ``az``."""
        t = check_stamp("imu", stamp, self.latest)
        self._samples.append((t, check_value("imu", "az", az, t)))
        self.count += 1
        while self._samples and t - self._samples[0][0] > self.horizon:
            self._samples.popleft()
        return t

    def clear(self) -> None:
        self._samples.clear()

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t, az)`` of the samples kept, (n,) float64 each."""
        if not self._samples:
            return np.empty(0), np.empty(0)
        t, az = np.array(self._samples, dtype=np.float64).T
        return t, az
