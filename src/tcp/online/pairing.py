"""Streaming pairing: the label of each frame, computed while the robot drives (issue 32).

:func:`tcp.data.pairing.pair_frames` pairs a whole run log at once. A robot that learns while it drives gets
its frames, odometry and IMU samples one at a time; :class:`StreamPairer` holds each frame (and the caller's
features for it, an opaque ``payload``) until the wheels have passed over its ROIs, then cuts the vibration
window and runs the motion stage on it, with the numbers the offline pairing gives on the same log.

>>> pairer = StreamPairer(z_near, z_far, robot.wheelbase, motion, imu_rate=100.0)
>>> pairer.add_odometry(stamp, s)                  # path distance travelled (m); PoseDistance from poses
>>> pairer.add_imu(stamp, az)                      # vertical acceleration (g)
>>> for lab in pairer.add_frame(stamp, frame_id, features):   # every add_* returns the frames decided now
...     learn(lab.payload, lab.y)
>>> pairer.finish()                                # the stream's end: the rest decided, as at a log's end

When a frame is decided
-----------------------
A frame at stamp ``t`` waits, in three steps, for what the offline rule reads of it, and no longer:

1. an odometry sample at or after ``t + 0.25`` s: its path distance ``s`` (``np.interp`` at ``t``), its speed
   (over ``t +- 0.25`` s, :data:`tcp.data.pairing.SPEED_SPAN`) and its motion window ``[lo, hi]`` in path
   distance (:func:`tcp.data.pairing.motion_window`). A speed below ``min_speed`` decides it
   ``not_moving``;
2. an odometry sample with ``s >= hi`` (and its strictly increasing stand-in ``s + 1e-12 k`` above ``hi``,
   ``k`` the sample's index since the stream began, as offline): the times ``t_lo``, ``t_hi`` at which the
   origin passed ``lo`` and ``hi``;
3. an IMU sample after ``t_hi`` (the one after the window, which the gap check reads): the window's samples,
   the gap check (``imu_gap_in_window``), and the label ``motion(az[start:stop], imu_rate)``.

Streams may arrive in any interleaving (IMU in late bursts, frames after their features were computed): a
frame's outcome depends only on the samples, never on when they came, so long as it is decided before it
expires and its samples were kept (below). The arithmetic is that of :func:`~tcp.data.pairing.pair_frames`,
on the samples kept: the same ``np.interp`` brackets, the same sample indices, the same order of operations,
so ``y``, ``s``, ``speed`` and the window's times are the offline values bit for bit (a test replays
simulated logs through it and compares every frame with ``==``).

What differs from offline
-------------------------
* ``imu_rate`` (the ``fs`` the motion stage is given) is a parameter, the IMU's nominal rate: offline it is
  ``RunLog.imu_rate``, 1 / median spacing of the whole log's IMU stamps, which a stream cannot know before
  its end. For the default motion stage (peak-to-peak amplitude) the rate plays no part.
* **Expiry.** A frame still undecided when the stream time (the latest stamp of any stream) is more than
  ``expire_time`` seconds past its stamp, or when the odometry is more than ``expire_distance`` metres past
  its window's far end ``hi`` (the window's IMU samples have not come), is dropped, counted
  :data:`SKIP_EXPIRED`. The defaults, 60 s and 2 m: a frame of the default ROI (``hi`` 0.82 m ahead) taken at
  the lowest speed paired, 0.05 m/s, is decided after 16.5 s; a robot that parks for a minute drops the frames
  whose ROIs it has not driven over. Offline these would be paired with the drive that followed, or be
  ``window_not_reached_by_odometry`` at a log that ends there.
* **Late frames.** Samples are kept ``horizon`` seconds (default 10) behind each stream's newest, and as
  long as a waiting frame needs them. A frame whose samples are gone when it is decided (it came more than
  ``horizon`` late) is counted :data:`SKIP_LATE`, never labelled from other samples.
* **Motion errors.** A motion stage that raises ``ValueError`` on a window (the kurtosis of a constant
  segment) fails the whole offline build; here the frame is counted :data:`SKIP_MOTION`.
* **Repeated stamps.** An odometry sample at the previous sample's stamp is ignored (counted in
  :attr:`StreamPairer.repeated_odometry`): a log cannot hold one. IMU samples may share a stamp.
* **The stream's end.** :meth:`StreamPairer.finish` decides every frame still waiting as offline at the
  log's end (``window_not_reached_by_odometry``, ``window_not_covered_by_imu``); with no odometry at all a
  frame is ``window_not_reached_by_odometry``, with no IMU ``window_not_covered_by_imu`` (offline raises).

Memory is bounded: the odometry and IMU kept reach back ``horizon`` seconds from each stream's newest sample,
or to the first sample the oldest waiting frame may still read (its window's start, once the odometry is past
it), and frames wait at most ``expire_time`` seconds of stream time. A robot parked inside a window keeps
that window's IMU samples until the frame expires; the odometry it keeps stays within ``horizon``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tcp.core.errors import ConfigError, InputError
from tcp.data.pairing import (
    SKIP_IMU_GAP,
    SKIP_NOT_COVERED,
    SKIP_NOT_MOVING,
    SKIP_NOT_REACHED,
    SPEED_SPAN,
    check_pairing_config,
    motion_window,
    window_speed,
)
from tcp.online.odometry import check_stamp, check_value

SKIP_EXPIRED = "expired"
"""A frame still undecided past ``expire_time`` or ``expire_distance`` (the module's text)."""
SKIP_LATE = "samples_trimmed"
"""A frame whose odometry or IMU samples were no longer kept when it was decided (it came too late)."""
SKIP_MOTION = "motion_stage_error"
"""The motion stage raised ``ValueError`` on the frame's window."""
REASONS = (SKIP_NOT_MOVING, SKIP_NOT_REACHED, SKIP_NOT_COVERED, SKIP_IMU_GAP, SKIP_EXPIRED, SKIP_LATE, SKIP_MOTION)
"""Every reason a frame gets no label: the offline pairing's (:mod:`tcp.data.pairing`) and the stream's own."""

STRICT_STEP = 1e-12
"""What :func:`~tcp.data.pairing.pair_frames` adds per odometry sample to make the path distance strictly
increasing (``s + k * 1e-12``, ``k`` the sample's index since the stream began) before inverting it."""

_AT_FRAME, _WINDOW, _LABEL = 0, 1, 2  # a frame's step: waiting for its s and speed, its window's times, its IMU


@dataclass(frozen=True)
class Labelled:
    """A frame whose label is decided: the columns :func:`tcp.data.perframe.process_run` gives a frame.

    Attributes
    ----------
    frame_id : object
    payload : object
        What the caller passed with the frame (its features), untouched.
    y : float
        The motion stage's value over the frame's window (the data set's target).
    speed : float
        Mean speed over the window (m/s): its length over the time the origin took to cross it.
    t : float
        The frame's stamp (s).
    s : float
        Path distance at the frame (m).
    t_window_start, t_window_end : float
        Stamps of the window's first and last IMU sample (s).
    """

    frame_id: object
    payload: object
    y: float
    speed: float
    t: float
    s: float
    t_window_start: float
    t_window_end: float


class _Series:
    """One stream's kept samples: float64 columns in one growable array, and how many were trimmed before
    them (the global index of the first kept sample)."""

    def __init__(self, columns: int, capacity: int = 1024):
        self._buf = np.empty((columns, capacity))
        self._head = self._tail = 0
        self.trimmed = 0

    def __len__(self) -> int:
        return self._tail - self._head

    @property
    def total(self) -> int:
        """Samples appended since the stream began."""
        return self.trimmed + len(self)

    @property
    def capacity(self) -> int:
        return int(self._buf.shape[1])

    def col(self, k: int) -> np.ndarray:
        """Column ``k`` of the kept samples (a contiguous view)."""
        return self._buf[k, self._head : self._tail]

    def last(self, k: int) -> float:
        return float(self._buf[k, self._tail - 1])

    def append(self, row: tuple[float, ...]) -> None:
        if self._tail == self._buf.shape[1]:
            n = len(self)
            buf = np.empty((self._buf.shape[0], 2 * self._buf.shape[1])) if 2 * n > self._buf.shape[1] else self._buf
            buf[:, :n] = self._buf[:, self._head : self._tail]  # numpy copies overlapping slices safely
            self._buf, self._head, self._tail = buf, 0, n
        self._buf[:, self._tail] = row
        self._tail += 1

    def keep_from(self, index: int) -> None:
        """Drop the samples before global index ``index``."""
        cut = min(max(index - self.trimmed, 0), len(self))
        self._head += cut
        self.trimmed += cut


@dataclass
class _Frame:
    t: float
    frame_id: object
    payload: object
    odom_from: int | None  # global index of the first odometry sample it may still read (None: none)
    imu_from: float  # it may still read the last IMU sample before this stamp, and every later one
    step: int = _AT_FRAME
    s: float = math.nan
    lo: float = math.nan
    hi: float = math.nan
    t_lo: float = math.nan
    t_hi: float = math.nan


def _positive(name: str, value, zero_ok: bool = False) -> float:
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    v = float(value) if number else math.nan
    if not (math.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
        bound = ">= 0" if zero_ok else "> 0"
        raise ConfigError(f"stream pairing: {name}={value!r} is out of range; expected a finite number {bound}")
    return v


class StreamPairer:
    """Frames, odometry and IMU samples in; each frame's label out once decided (the module's text). Pure
    logic: no threads, no I/O; not thread-safe (one caller, or a lock around it).

    Parameters
    ----------
    z_near, z_far : float
        The ROI ground interval ahead of the robot origin (m; the ROI stage's ``ground_interval``).
    wheelbase : float
        Of the robot (m).
    motion : callable
        The motion stage, ``motion(segment, fs) -> float`` (:mod:`tcp.stages.motion`).
    imu_rate : float
        The ``fs`` given to the motion stage (Hz): the IMU's nominal rate (offline: ``RunLog.imu_rate``).
    window, min_speed, max_imu_gap
        As :func:`tcp.data.pairing.pair_frames` (the ``pairing`` config's).
    expire_distance : float
        Metres the odometry may go past a frame's window before the undecided frame expires (default 2).
    expire_time : float
        Seconds of stream time past its stamp before an undecided frame expires (default 60).
    horizon : float
        Seconds of each stream kept behind its newest sample, for frames still to come (default 10).
    on_skip : callable, optional
        ``on_skip(frame_id, stamp, reason)`` for every frame that gets no label, after the call that decided it.

    Raises
    ------
    tcp.core.errors.ConfigError
        A parameter out of range, naming it.
    """

    def __init__(
        self,
        z_near: float,
        z_far: float,
        wheelbase: float,
        motion: Callable[[np.ndarray, float], float],
        imu_rate: float,
        window: str = "wheels",
        min_speed: float = 0.05,
        max_imu_gap: float = 0.05,
        expire_distance: float = 2.0,
        expire_time: float = 60.0,
        horizon: float = 10.0,
        on_skip: Callable[[object, float, str], None] | None = None,
    ):
        check_pairing_config({"window": window, "min_speed": min_speed, "max_imu_gap": max_imu_gap})
        for name, v in (("z_near", z_near), ("z_far", z_far)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise ConfigError(f"stream pairing: {name}={v!r} is not a finite number of metres")
        if not z_far > z_near:
            raise ConfigError(f"stream pairing: the ROI interval needs z_far > z_near, got ({z_near}, {z_far})")
        self.z_near, self.z_far = float(z_near), float(z_far)
        self.wheelbase = _positive("wheelbase", wheelbase, zero_ok=True)
        self.imu_rate = _positive("imu_rate", imu_rate)
        self.expire_distance = _positive("expire_distance", expire_distance)
        self.expire_time = _positive("expire_time", expire_time)
        self.horizon = _positive("horizon", horizon)
        self.window, self.min_speed, self.max_imu_gap = window, float(min_speed), float(max_imu_gap)
        self.motion, self.on_skip = motion, on_skip
        self.skipped: Counter[str] = Counter()
        """Frames that got no label, by reason (:data:`REASONS`)."""
        self.labelled = 0
        """Frames labelled so far."""
        self.repeated_odometry = 0
        """Odometry samples ignored: at the previous sample's stamp."""
        self._odom = _Series(3)  # t, s, s + k * 1e-12
        self._imu = _Series(2)  # t, az
        self._frames: list[_Frame] = []
        self._last: dict[str, float | None] = {"frame": None, "odometry": None, "imu": None}
        self._imu_first: float | None = None
        self._now: float | None = None
        self._finished = False

    @classmethod
    def from_stages(cls, stages: dict, pairing_cfg: dict, calibration, robot, imu_rate: float, **options):
        """The pairer of built stages (``roi`` for the ground interval, ``motion``) and a ``pairing`` config
        mapping, as :func:`tcp.data.perframe.process_run` pairs a run; ``options``: the stream's own
        parameters (``expire_distance``, ``expire_time``, ``horizon``, ``on_skip``)."""
        check_pairing_config(pairing_cfg)
        z_near, z_far = stages["roi"].ground_interval(calibration)
        return cls(
            z_near,
            z_far,
            robot.wheelbase,
            stages["motion"],
            imu_rate,
            window=pairing_cfg.get("window", "wheels"),
            min_speed=pairing_cfg.get("min_speed", 0.05),
            max_imu_gap=pairing_cfg.get("max_imu_gap", 0.05),
            **options,
        )

    # -- the streams ------------------------------------------------------------------------------
    def add_frame(self, stamp, frame_id, payload=None) -> list[Labelled]:
        """A frame taken at ``stamp`` (s, the IMU's clock), with the caller's ``payload`` (its features).

        Returns
        -------
        list of Labelled
            The frames decided by this call (this one, when its samples have all come).

        Raises
        ------
        tcp.core.errors.InputError
            A stamp that is not finite or is before the previous frame's (``frame: ...``).
        """
        self._open()
        t = self._accept("frame", stamp)
        o = self._odom
        imu_from = float(o.col(0)[0]) if len(o) else -math.inf
        self._frames.append(_Frame(t, frame_id, payload, odom_from=o.trimmed, imu_from=imu_from))
        return self._advance()

    def add_odometry(self, stamp, s) -> list[Labelled]:
        """An odometry sample: the path distance ``s`` travelled at ``stamp`` (m, non-decreasing).

        Returns the frames decided by this call. Raises :class:`~tcp.core.errors.InputError` (``odometry:
        ...``) for a bad stamp, a non-finite ``s`` or one below the previous sample's.
        """
        self._open()
        previous = self._last["odometry"]
        t = check_stamp("odometry", stamp, previous)
        value = check_value("odometry", "s", s, t)
        if t == previous:
            self.repeated_odometry += 1
            return []
        o = self._odom
        if len(o) and value < o.last(1):
            raise InputError(
                "odometry",
                f"s={value!r} m at stamp {t!r} s is below the previous sample's {o.last(1)!r} m; the path "
                "distance travelled must be non-decreasing",
            )
        self._accept("odometry", t)
        o.append((t, value, value + o.total * STRICT_STEP))
        return self._advance()

    def add_imu(self, stamp, az) -> list[Labelled]:
        """An IMU sample: the vertical acceleration ``az`` (g) at ``stamp`` (s). Returns the frames decided by
        this call; :class:`~tcp.core.errors.InputError` (``imu: ...``) for a bad stamp or a non-finite ``az``."""
        self._open()
        t = check_stamp("imu", stamp, self._last["imu"])
        value = check_value("imu", "az", az, t)
        self._accept("imu", t)
        self._imu.append((t, value))
        if self._imu_first is None:
            self._imu_first = t
        return self._advance()

    def finish(self) -> list[Labelled]:
        """The end of the streams: every frame still waiting is decided as the offline pairing decides it at
        the log's end. The pairer takes no more samples afterwards."""
        self._open()
        self._finished = True
        return self._advance()

    # -- state --------------------------------------------------------------------------------------
    @property
    def waiting(self) -> int:
        """Frames not decided yet."""
        return len(self._frames)

    @property
    def stream_time(self) -> float | None:
        """The latest stamp accepted on any stream (s)."""
        return self._now

    def buffered(self) -> dict[str, int]:
        """Samples kept per stream (``odometry``, ``imu``), frames ``waiting``, and the arrays' ``capacity``."""
        return {
            "odometry": len(self._odom),
            "imu": len(self._imu),
            "waiting": len(self._frames),
            "capacity": self._odom.capacity + self._imu.capacity,
        }

    def _open(self) -> None:
        if self._finished:
            raise RuntimeError("StreamPairer.finish() was called: it takes no more samples (make a new one)")

    def _accept(self, stream: str, stamp) -> float:
        t = check_stamp(stream, stamp, self._last[stream])
        self._last[stream] = t
        self._now = t if self._now is None else max(self._now, t)
        return t

    # -- deciding -------------------------------------------------------------------------------------
    def _advance(self) -> list[Labelled]:
        """Take every waiting frame as far as the samples allow; expire those past the limits; trim."""
        out: list[Labelled] = []
        skips: list[tuple[object, float, str]] = []
        waiting: list[_Frame] = []
        for f in self._frames:
            result = self._decide(f)
            if result is None:
                result = self._expired(f)
            if result is None:
                waiting.append(f)
            elif isinstance(result, Labelled):
                out.append(result)
            else:
                skips.append((f.frame_id, f.t, result))
        self._frames = waiting
        self.labelled += len(out)
        self.skipped.update(reason for *_, reason in skips)
        self._trim()
        if self.on_skip is not None:
            for skip in skips:
                self.on_skip(*skip)
        return out

    def _decide(self, f: _Frame) -> Labelled | str | None:
        """The frame's label or skip reason, or None while a sample it needs has not come."""
        while f.step != _LABEL:
            step = f.step
            reason = self._at_frame(f) if step == _AT_FRAME else self._window(f)
            if reason is not None:
                return reason
            if f.step == step:
                return None
        return self._label(f)

    def _at_frame(self, f: _Frame) -> str | None:
        """Step 1: the path distance at the frame, its speed (``not_moving``) and its motion window."""
        o = self._odom
        if not len(o):
            return SKIP_NOT_REACHED if self._finished else None
        ot, os_ = o.col(0), o.col(1)
        if not self._finished and ot[-1] < f.t + SPEED_SPAN:
            return None
        if o.trimmed and ot[0] > f.t - SPEED_SPAN:
            return SKIP_LATE
        s = float(np.interp(f.t, ot, os_))
        speed = (float(np.interp(f.t + SPEED_SPAN, ot, os_)) - float(np.interp(f.t - SPEED_SPAN, ot, os_))) / (
            2 * SPEED_SPAN
        )
        if abs(speed) < self.min_speed:
            return SKIP_NOT_MOVING
        lo, hi = motion_window(s, self.z_near, self.z_far, self.wheelbase, self.window)
        ss = o.col(2)
        if o.trimmed and ss[0] > lo:
            return SKIP_LATE
        j = max(int(np.searchsorted(ss, lo, side="right")) - 1, 0)  # the bracket np.interp takes for lo
        f.s, f.lo, f.hi = s, float(lo), float(hi)
        f.odom_from, f.imu_from, f.step = o.trimmed + j, float(ot[j]), _WINDOW
        return None

    def _window(self, f: _Frame) -> str | None:
        """Step 2: the times the origin passed the window's ends (``window_not_reached_by_odometry``); each
        as soon as the odometry is past it, so that only the samples around the other stay needed."""
        o = self._odom
        ot, ss = o.col(0), o.col(2)
        if math.isnan(f.t_lo) and (self._finished or ss[-1] > f.lo):
            if o.trimmed and ss[0] > f.lo:
                return SKIP_LATE
            f.t_lo = float(np.interp(f.lo, ss, ot))
        if not self._finished and not (o.last(1) >= f.hi and ss[-1] > f.hi):
            # the bracket still to come only moves on: keep from the newest sample below its end
            first = math.isnan(f.t_lo)
            j = max(int(np.searchsorted(ss, f.lo if first else f.hi, side="right")) - 1, 0)
            f.odom_from, f.imu_from = o.trimmed + j, float(ot[j]) if first else f.t_lo
            return None
        if o.trimmed and ss[0] > f.hi:
            return SKIP_LATE
        if not f.hi <= o.last(1):  # only at the stream's end
            return SKIP_NOT_REACHED
        f.t_hi = float(np.interp(f.hi, ss, ot))
        f.odom_from, f.imu_from, f.step = None, f.t_lo, _LABEL
        return None

    def _label(self, f: _Frame) -> Labelled | str | None:
        """Step 3: the window's IMU samples, covered and without a gap, and the motion stage's value."""
        im = self._imu
        if not self._finished and not (len(im) and im.last(0) > f.t_hi):
            return None
        if not len(im) or self._imu_first is None:
            return SKIP_NOT_COVERED
        it = im.col(0)
        if im.trimmed and not it[0] < f.t_lo:
            return SKIP_LATE
        a = int(np.searchsorted(it, f.t_lo, side="left"))
        b = int(np.searchsorted(it, f.t_hi, side="right"))
        if not (f.t_lo >= self._imu_first and f.t_hi <= it[-1] and b - a >= 2):
            return SKIP_NOT_COVERED
        seg = it[max(a - 1, 0) : b + 1]  # a >= 1 whenever samples were trimmed (checked above)
        if seg.size >= 2 and not np.max(np.diff(seg)) <= self.max_imu_gap:
            return SKIP_IMU_GAP
        try:
            y = float(self.motion(np.array(im.col(1)[a:b]), self.imu_rate))
        except ValueError:
            return SKIP_MOTION
        speed = float(window_speed(f.lo, f.hi, f.t_lo, f.t_hi))
        return Labelled(f.frame_id, f.payload, y, speed, f.t, f.s, float(it[a]), float(it[b - 1]))

    def _expired(self, f: _Frame) -> str | None:
        if self._finished or self._now is None:
            return None
        if self._now - f.t > self.expire_time:
            return SKIP_EXPIRED
        if f.step == _LABEL and self._odom.last(1) - f.hi > self.expire_distance:
            return SKIP_EXPIRED
        return None

    def _trim(self) -> None:
        """Drop the samples no waiting frame can read and older than ``horizon`` behind their stream's newest."""
        o, im = self._odom, self._imu
        if len(o) > 1:
            ot = o.col(0)
            keep = o.trimmed + max(int(np.searchsorted(ot, ot[-1] - self.horizon, side="left")) - 1, 0)
            for f in self._frames:
                if f.odom_from is not None:
                    keep = min(keep, f.odom_from)
            o.keep_from(keep)
        if len(im) > 1:
            it = im.col(0)
            cut = min([it[-1] - self.horizon] + [f.imu_from for f in self._frames])
            im.keep_from(im.trimmed + max(int(np.searchsorted(it, cut, side="left")) - 1, 0))


class PoseDistance:
    """The path distance travelled, accumulated from poses ``(z, x)`` as :func:`tcp.data.runlog.path_distance`
    computes it over a whole log (the same sums in the same order: the same numbers), for a caller whose
    odometry gives poses only.

    >>> dist = PoseDistance()
    >>> pairer.add_odometry(stamp, dist.update(z, x))
    """

    def __init__(self):
        self.s = 0.0
        self._previous: tuple[float, float] | None = None

    def update(self, z: float, x: float) -> float:
        """Add the pose and return the distance travelled so far (m): 0 at the first pose."""
        z, x = float(z), float(x)
        if self._previous is not None:
            self.s = float(self.s + np.hypot(z - self._previous[0], x - self._previous[1]))
        self._previous = (z, x)
        return self.s


class WheelDistance:
    """The path distance travelled, accumulated from wheel angular speeds as
    :func:`tcp.data.runlog.integrate_wheel_odometry` integrates a whole log (trapezoidal in time, the same
    numbers), for a caller whose odometry is the wheels' (a run log's ``wheels.csv``).

    Parameters
    ----------
    wheel_radius : float
        Metres (``RobotGeometry.wheel_radius``).
    """

    def __init__(self, wheel_radius: float):
        self.wheel_radius = float(wheel_radius)
        self.s = 0.0
        self._previous: tuple[float, float] | None = None

    def update(self, t: float, omega_l: float, omega_r: float) -> float:
        """Add the sample (stamp in s, wheel speeds in rad/s) and return the distance so far (m)."""
        t = float(t)
        v = 0.5 * self.wheel_radius * (float(omega_l) + float(omega_r))
        if self._previous is not None:
            t0, v0 = self._previous
            self.s = self.s + 0.5 * (abs(v) + abs(v0)) * (t - t0)
        self._previous = (t, v)
        return self.s
