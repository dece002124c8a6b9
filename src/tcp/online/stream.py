"""A middleware-neutral streaming engine: camera frames and odometry in, per-frame costs and a rolling local
costmap out, with the numbers ``tcp predict`` gives on the same frames (issue 31).

It knows nothing of ROS: its inputs are plain Python and numpy, submitted from any thread (a middleware's
callbacks), and a node is a thin adapter on it (messages to :meth:`StreamEngine.submit_frame`,
:meth:`~StreamEngine.submit_odometry`, :meth:`~StreamEngine.submit_imu`; results, the grid
(:class:`~tcp.online.localgrid.GridSnapshot`, :func:`~tcp.online.localgrid.occupancy`) and the statistics
(:class:`~tcp.online.streamstats.StreamStats`) to messages).

>>> from tcp.online.stream import StreamEngine
>>> engine = StreamEngine.load("model.npz", on_result=publish)   # or StreamEngine(predictor, StreamConfig(...))
>>> engine.start()                                                 # a background worker thread
>>> engine.submit_odometry(stamp, z, x, heading, speed=v)          # from the odometry callback
>>> engine.submit_frame(stamp, jpeg_bytes, frame_id=seq)           # from the camera callback (or an RGB array)
>>> engine.stop()

Per frame, in stamp order:

1. **Queue.** A frame waits in a bounded queue (:attr:`StreamConfig.queue_size`) while another is in
   flight; a frame arriving at a full queue pushes the oldest out (drop-oldest: the newest image matters most
   to a planner), counted ``queue_full``. The frame in flight (taken from the queue, computing or waiting for
   its pose) is never pushed out.
2. **Image side.** As soon as the engine is free the oldest frame is taken from the queue, and what needs no
   pose runs at once: encoded bytes are decoded (:func:`tcp.data.images.decode_image_bytes`: ``cv2.imdecode``,
   header checked first), then :meth:`tcp.online.predictor.Predictor.extract` and, for a speed-blind model,
   :meth:`~tcp.online.predictor.Predictor.regress`: the two halves of the call ``tcp predict`` makes per
   frame, so the same numbers. A frame that fails (corrupt bytes, a wrong shape or size, ROIs outside the
   image) is dropped ``bad_frame`` and reported, whether its odometry came or not; the engine goes on.
3. **Pose.** The odometry pose at the image's stamp, interpolated (:mod:`tcp.online.odometry`). The frame
   waits for a sample at or after its stamp for at most :attr:`StreamConfig.odom_wait` seconds of *stream
   time*: the latest stamp submitted on any stream (frames, odometry, IMU), so a bag played at any rate
   waits the same (stream time moves only with submissions: a stream that stops altogether holds its last
   frame until more comes, :meth:`~StreamEngine.stop`, or ``process_pending(flush=True)``). Past the wait,
   or with its stamp before the odometry kept, it is dropped ``no_odometry``: without computing it when
   that is known as it leaves the queue, else after its image side ran. The wait overlaps the image side,
   so a pose arriving while the image stages run costs nothing (the ``pose_wait`` timing is what remains).
   A speed-aware model (``features.speed=true``) is given the odometry's speed at the stamp (the twist's
   where given, else the poses' finite difference: :mod:`tcp.online.odometry`), so its regressor runs only
   now; without a speed > 0 the frame is dropped ``no_speed``.
4. **Grid.** The ROI ground rectangles at the pose (:func:`tcp.online.costmap.roi_rectangles`, the model's
   robot geometry and ROI ground interval), the lattice cells they cover (:func:`tcp.online.localgrid.cells_in_quad`)
   and the local grid's update (:class:`tcp.online.localgrid.LocalGrid`: precision-weighted, age-limited).

Two ways to run it: :meth:`StreamEngine.start` / :meth:`~StreamEngine.stop` (a worker thread; each result
to ``on_result``, each drop to ``on_drop``), or :meth:`StreamEngine.process_pending` /
:meth:`~StreamEngine.step` in the caller's thread, deterministic (tests, offline replays): the same steps,
a frame whose pose has not come staying taken, its image side done, until a later call. Callbacks run in
the thread that produced the outcome (the worker, the caller of ``process_pending``, or, for ``queue_full``,
the submitter): keep them short. An exception a callback raises is logged and counted, never fatal.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tcp.core.errors import FrameError, InputError
from tcp.data.images import decode_image_bytes
from tcp.online.costmap import roi_rectangles
from tcp.online.localgrid import GridSnapshot, LocalGrid, cells_in_quad
from tcp.online.odometry import BEFORE, READY, ImuBuffer, OdometryBuffer, check_stamp
from tcp.online.predictor import Predictor, StagedFrame
from tcp.online.results import FramePrediction
from tcp.online.streamconfig import StreamConfig
from tcp.online.streamstats import STAGES, Counters, StreamStats

log = logging.getLogger(__name__)
SOURCE = "stream"
"""The ``source`` of the engine's :class:`~tcp.online.results.FramePrediction`: ``stream frame <frame id>``."""


@dataclass(frozen=True)
class Dropped:
    """A frame the engine did not predict: its stamp, id, reason (:data:`tcp.online.streamstats.DROP_REASONS`)
    and what went wrong."""

    stamp: float
    frame_id: object
    reason: str
    detail: str = ""


@dataclass(frozen=True)
class StreamResult:
    """One frame's result.

    Attributes
    ----------
    stamp : float
        The image's stamp (seconds).
    frame_id : object
    prediction : tcp.online.results.FramePrediction
        What ``tcp predict`` gives for the frame (``t`` its stamp, ``pose`` the interpolated pose).
    pose : (3,) float64
        Odometry pose ``(z, x, heading)`` at the stamp.
    rectangles : (2, 4, 2) float64
        The ROIs' ground rectangles in the odometry frame's map axes (X, Y) (:func:`tcp.online.costmap.roi_rectangles`).
    centres : (2, 2) float64
        Their centres (X, Y).
    cells : tuple of two (n, 2) int64 arrays
        Lattice indices ``(i, j)`` of the cells each ROI covers (:mod:`tcp.online.localgrid`).
    grid : tcp.online.localgrid.GridSnapshot
        The local grid once this frame was fused.
    timings : dict
        Seconds per stage of this frame (:data:`tcp.online.streamstats.STAGES`).
    """

    stamp: float
    frame_id: object
    prediction: FramePrediction
    pose: np.ndarray
    rectangles: np.ndarray
    centres: np.ndarray
    cells: tuple
    grid: GridSnapshot
    timings: dict = field(default_factory=dict)

    @property
    def mean(self) -> np.ndarray:
        """(2,) predicted mean cost per ROI (left, right)."""
        return self.prediction.mean

    @property
    def std(self) -> np.ndarray:
        """(2,) predictive standard deviation per ROI."""
        return self.prediction.std

    @property
    def q05(self) -> np.ndarray:
        """(2,) 5% quantile per ROI."""
        return self.prediction.q05

    @property
    def q95(self) -> np.ndarray:
        """(2,) 95% quantile per ROI."""
        return self.prediction.q95

    @property
    def non_uniform(self) -> np.ndarray:
        """(2,) TNUD label per ROI."""
        return self.prediction.non_uniform

    @property
    def polygons(self) -> np.ndarray:
        """(2, 4, 2) ROI corners (u, v) in the image."""
        return self.prediction.polygons

    @property
    def speed(self) -> float | None:
        """The speed the cost was predicted at (m/s, from the odometry); None for a speed-blind model."""
        return self.prediction.speed

    @property
    def latency(self) -> float:
        """Seconds from submission to the grid updated."""
        return float(self.timings["latency"])


@dataclass
class _Pending:
    stamp: float
    frame_id: object
    image: object  # an array, or encoded bytes
    received: float  # time.perf_counter() at submission
    slot: Any = None  # its place in the learning's pairing (tcp.online.learning), when the engine learns


@dataclass
class _Taken:
    """The frame taken from the queue (the one in flight): its image side's results and timings."""

    pending: _Pending
    t_out: float  # time.perf_counter() when taken from the queue
    staged: StagedFrame | None = None  # Predictor.extract's
    prediction: FramePrediction | None = None  # a speed-blind model's, before the pose is known
    timings: dict = field(default_factory=dict)
    ready: float = 0.0  # time.perf_counter() when the image side was done


def _where(p: _Pending) -> str:
    return f"frame {p.frame_id!r} (stamp {p.stamp!r} s)"


def _failure(p: _Pending, e: Exception) -> Dropped:
    """The drop of a frame whose computation raised ``e``."""
    if isinstance(e, (InputError, FrameError)):
        return Dropped(p.stamp, p.frame_id, "bad_frame", str(e))
    if isinstance(e, _NoSpeed):
        return Dropped(p.stamp, p.frame_id, "no_speed", str(e))
    # the engine must outlive a frame; the traceback goes to the log
    log.error("tcp stream: frame %r (stamp %r) failed", p.frame_id, p.stamp, exc_info=e)
    return Dropped(p.stamp, p.frame_id, "error", f"{type(e).__name__}: {e}")


class StreamEngine:
    """Frames and odometry in, per-frame results and a rolling local grid out (see the module's text).

    Parameters
    ----------
    predictor : tcp.online.predictor.Predictor
        The model (:meth:`Predictor.load`). The engine uses it from one thread at a time.
    config : StreamConfig, optional
    on_result : callable, optional
        Called with each :class:`StreamResult`.
    on_drop : callable, optional
        Called with each :class:`Dropped`.
    learning : tcp.online.learning.EngineLearning, optional
        Learn while driving (``learn=true``): every sample and frame also goes to it, and it learns between
        frames in the computing thread (:mod:`tcp.online.learning`).
    """

    def __init__(
        self, predictor: Predictor, config: StreamConfig | None = None, on_result=None, on_drop=None, learning=None
    ):
        self.predictor = predictor
        self.learning = learning
        self.config = StreamConfig() if config is None else config
        self.on_result, self.on_drop = on_result, on_drop
        c = self.config
        self.ground_interval = tuple(float(v) for v in predictor.stages["roi"].ground_interval(predictor.calibration))
        self.local_grid = LocalGrid(c.grid_size, c.resolution, c.max_age, c.min_std)
        self._odometry = OdometryBuffer(c.odom_horizon)
        self._imu = ImuBuffer(c.imu_horizon)
        self._queue: deque[_Pending] = deque()
        self._taken: _Taken | None = None  # the frame in flight (taken from the queue, not yet concluded)
        self._counters = Counters(c.timing_window)
        self._drops: deque[Dropped] = deque(maxlen=c.recent_drops)
        self._last_frame: float | None = None
        self._now: float | None = None  # stream time: the latest stamp accepted on any stream
        self._next_id = 0
        self._in_flight = 0
        self._cond = threading.Condition()
        self._compute = threading.Lock()  # one computation at a time: the worker, or process_pending's caller
        self._thread: threading.Thread | None = None
        self._stopping = False

    @classmethod
    def load(cls, ref, config: StreamConfig | None = None, on_result=None, on_drop=None, **load_options):
        """An engine on the model ``ref`` (:meth:`Predictor.load` with ``load_options``: ``tracking_uri``,
        ``calibration``)."""
        return cls(Predictor.load(ref, **load_options), config, on_result, on_drop)

    @property
    def cost_range(self) -> tuple:
        """The training targets' range (:attr:`Predictor.cost_range`): the occupancy scale of the cost grid."""
        return self.predictor.cost_range

    # -- submission (any thread) --------------------------------------------------------------------

    def submit_frame(self, stamp, image, frame_id=None, received=None) -> None:
        """Queue one camera frame.

        Parameters
        ----------
        stamp : float
            The image's stamp, seconds (finite, not before the previous frame's).
        image : numpy.ndarray or bytes
            An RGB ``uint8`` array ``(H, W, 3)`` of the model's camera (not copied: do not change it after),
            or the bytes of a JPEG or PNG file (bytes, bytearray or memoryview).
        frame_id : object, optional
            Default: the count of frames submitted before.
        received : float, optional
            ``time.perf_counter()`` when the frame reached the caller (a callback's entry); default now. The
            latency is measured from it.

        Raises
        ------
        InputError
            A bad stamp, or an image that is neither an array nor bytes. A frame that only fails later
            (undecodable, wrong size) is dropped ``bad_frame`` instead.
        """
        t_in = time.perf_counter() if received is None else float(received)
        if isinstance(image, (bytes, bytearray, memoryview)):
            image = bytes(image)
        elif not isinstance(image, np.ndarray):
            self._refuse("frame")
            raise InputError(
                "frame",
                f"expected an RGB uint8 array (H, W, 3) or the bytes of a JPEG or PNG file, got {type(image).__name__}",
            )
        with self._cond:
            try:
                t = check_stamp("frame", stamp, self._last_frame)
            except InputError:
                self._counters.refused["frame"] += 1
                raise
            fid = self._next_id if frame_id is None else frame_id
            self._next_id += 1
            self._last_frame = t
            self._advance(t)
            self._counters.received += 1
            pushed = None
            if len(self._queue) >= self.config.queue_size:
                old = self._queue.popleft()
                pushed = self._drop_locked(
                    old, "queue_full", f"pushed out by frame {fid} (queue of {self.config.queue_size})"
                )
            slot = None if self.learning is None else self.learning.frame_submitted(t, fid)
            self._queue.append(_Pending(t, fid, image, t_in, slot))
            self._cond.notify_all()
        if pushed is not None:
            self._deliver_drop(pushed)

    def submit_odometry(self, stamp, z, x, heading, speed=None, distance=None) -> None:
        """One odometry sample: pose ``(z, x, heading)`` (tcp's frame: :mod:`tcp.online.odometry`) and, where
        the message has it, the forward speed from its twist (m/s); ``distance``: the path distance travelled
        (m), where the odometry integrates one (a learning engine's pairing: :mod:`tcp.online.learning`).

        Raises
        ------
        InputError
            A stamp not finite or before the previous odometry stamp; a value that is not a finite number.
        """
        with self._cond:
            try:
                keep = self._oldest_waiting_locked()  # that frame needs its pose
                t = self._odometry.append(stamp, z, x, heading, speed, keep=keep)
            except InputError:
                self._counters.refused["odometry"] += 1
                raise
            if self.learning is not None:
                self.learning.odometry(t, float(z), float(x), None if distance is None else float(distance))
            self._advance(t)
            self._cond.notify_all()

    def submit_imu(self, stamp, az) -> None:
        """One IMU sample: vertical acceleration ``az`` (g, up positive). Buffered and counted only.

        Raises
        ------
        InputError
            A stamp not finite or before the previous IMU stamp; ``az`` not a finite number.
        """
        with self._cond:
            try:
                t = self._imu.append(stamp, az)
            except InputError:
                self._counters.refused["imu"] += 1
                raise
            if self.learning is not None:
                self.learning.imu(t, float(az))
            self._advance(t)
            self._cond.notify_all()

    # -- synchronous running ------------------------------------------------------------------------

    def step(self, flush: bool = False):
        """Handle the next frame if it can be: a :class:`StreamResult` or :class:`Dropped`, else None (the
        queue is empty, or the frame taken from it still waits for its pose, its image side done: the next
        call finishes it once the pose has come). ``flush``: the stream has ended, so a frame waiting for
        odometry is dropped ``no_odometry`` now (one still queued before its image side runs).

        Raises
        ------
        RuntimeError
            The worker thread is running (:meth:`start`): it handles the frames.
        """
        if self.running:
            raise RuntimeError("the engine's worker thread is running: it handles the frames (stop() it first)")
        with self._compute:
            with self._cond:
                job = self._next_job(flush)
                if job is None and flush and self.learning is not None and self._taken is None and not self._queue:
                    self.learning.finish()
            if self.learning is not None:
                self.learning.learn()
            return None if job is None else self._handle(job, flush)

    def process_pending(self, flush: bool = False) -> list:
        """Every frame that can be handled now, in order (:meth:`step` until it returns None)."""
        out = []
        while (outcome := self.step(flush)) is not None:
            out.append(outcome)
        return out

    # -- the worker thread --------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> "StreamEngine":
        """Start the worker thread: it handles each frame as soon as it can. Returns the engine."""
        if self.running:
            raise RuntimeError("the engine's worker thread is already running")
        self._stopping = False
        self._thread = threading.Thread(target=self._work, name="tcp-stream", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float | None = None) -> None:
        """Stop the worker after the frame it is computing; frames still queued stay (:meth:`process_pending`),
        and so does a frame whose image side is done and whose pose the worker was waiting for."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            if not self._thread.is_alive():
                self._thread = None

    def __enter__(self) -> "StreamEngine":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _work(self) -> None:
        while True:
            job = None
            with self._cond:
                while not self._stopping:
                    job = self._next_job(False)
                    if job is not None:
                        break
                    self._cond.wait()
            if job is None:  # stopping
                return
            with self._compute:
                self._handle(job)
                if self.learning is not None:
                    self.learning.learn()

    # -- one frame ----------------------------------------------------------------------------------

    def _pose_locked(self, p: _Pending, flush: bool):
        """Under the lock: ``(lookup, None)`` when the pose at the stamp is known, ``(None, detail)`` when the
        frame must be dropped ``no_odometry``, ``(None, None)`` while it may still come."""
        found = self._odometry.lookup(p.stamp)
        if found.status == READY:
            return found, None
        if found.status == BEFORE:
            return None, f"stamp {p.stamp!r} s is before the oldest odometry kept ({found.oldest!r} s)"
        if flush or (self._now if self._now is not None else p.stamp) - p.stamp > self.config.odom_wait:
            latest = "none yet" if found.latest is None else f"the latest at {found.latest!r} s"
            detail = f"no odometry at or after stamp {p.stamp!r} s within {self.config.odom_wait} s ({latest})"
            return None, detail + ("; the stream ended" if flush else "")
        return None, None

    def _next_job(self, flush: bool):
        """Under the lock, what to do next: ``("finish", taken, lookup, t_pose)`` for the frame taken once its
        pose is known, ``("start", taken)`` for the oldest queued frame (taken from the queue: its image side
        runs before its pose is known), ``("drop", Dropped)``, or None (nothing to do now)."""
        taken = self._taken
        if taken is not None:  # its image side done: only its pose is awaited
            found, detail = self._pose_locked(taken.pending, flush)
            if found is not None:
                return "finish", taken, found, time.perf_counter()
            if detail is None:
                return None
            self._taken = None
            self._in_flight -= 1
            return "drop", self._drop_locked(taken.pending, "no_odometry", detail)
        if not self._queue:
            return None
        p = self._queue.popleft()
        found, detail = self._pose_locked(p, flush)
        if found is None and detail is not None:  # no pose will come: no use computing it
            return "drop", self._drop_locked(p, "no_odometry", detail)
        self._taken = _Taken(p, time.perf_counter())
        self._in_flight += 1
        return "start", self._taken

    def _handle(self, job, flush: bool = False):
        """Run ``job`` (:meth:`_next_job`) in the computing thread: its outcome, delivered, or None when the
        frame's image side is done and its pose not known yet (it stays taken: :meth:`_next_job` finishes it)."""
        if job[0] == "start":
            taken = job[1]
            try:
                self._image_side(taken)
            except Exception as e:
                return self._conclude(taken, _failure(taken.pending, e))
            with self._cond:  # the pose may have come meanwhile
                job = self._next_job(flush)
            if job is None:
                return None
        if job[0] == "drop":
            self._deliver_drop(job[1])
            return job[1]
        _, taken, found, t_pose = job
        outcome: StreamResult | Dropped
        try:
            outcome = self._finish(taken, found, t_pose)
        except Exception as e:
            outcome = _failure(taken.pending, e)
        return self._conclude(taken, outcome)

    def _conclude(self, taken: _Taken, outcome):
        """Count and deliver the outcome of the frame taken."""
        with self._cond:
            self._taken = None
            self._in_flight -= 1
            if isinstance(outcome, Dropped):
                self._count_drop_locked(outcome)
            else:
                self._counters.record(outcome.timings)
        if isinstance(outcome, Dropped):
            if taken.pending.slot is not None:
                self.learning.frame_dropped(taken.pending.slot)
            self._deliver_drop(outcome)
        else:
            self._call(self.on_result, outcome)
        return outcome

    def _image_side(self, taken: _Taken) -> None:
        """What needs no pose: decoding, the image stages and, for a speed-blind model, the regressor."""
        p, predictor = taken.pending, self.predictor
        t0 = time.perf_counter()
        image = decode_image_bytes(p.image, _where(p)) if isinstance(p.image, bytes) else p.image
        t1 = time.perf_counter()
        taken.staged = predictor.extract(image, p.frame_id, f"{SOURCE} frame {p.frame_id}")
        if p.slot is not None:
            self.learning.frame_computed(p.slot, taken.staged)
        t2 = time.perf_counter()
        taken.timings.update(decode=t1 - t0, image_stages=t2 - t1)
        if predictor.speed_input is None:
            taken.prediction = predictor.regress(taken.staged, None)
            taken.timings["regressor"] = time.perf_counter() - t2
        taken.ready = time.perf_counter()

    def _finish(self, taken: _Taken, found, t_pose) -> StreamResult:
        """What needs the pose: a speed-aware model's regressor (at the odometry's speed), the ROI rectangles
        and the grid's update."""
        p, predictor = taken.pending, self.predictor
        timings = {"queue": taken.t_out - p.received, **taken.timings, "pose_wait": t_pose - taken.ready}
        t3 = time.perf_counter()
        pred = taken.prediction
        if pred is None and taken.staged is not None:  # a speed-aware model
            try:
                speed, _ = predictor.check_speed(found.speed, "the odometry's speed", _where(p))
            except InputError as e:
                raise _NoSpeed(str(e)) from None
            pred = predictor.regress(taken.staged, speed)
            timings["regressor"] = time.perf_counter() - t3
            t3 = time.perf_counter()
        assert pred is not None  # the image side ran to its end
        pred.t, pred.pose = p.stamp, found.pose
        rect = roi_rectangles(found.pose[None], predictor.robot, *self.ground_interval)[0]
        cells = tuple(cells_in_quad(q, self.config.resolution) for q in rect)
        robot_xy = (found.pose[0], -found.pose[1])  # map axes: X = z, Y = -x
        snapshot = self.local_grid.update(p.stamp, robot_xy, cells, pred.mean, pred.std)
        t4 = time.perf_counter()
        timings.update(grid=t4 - t3, latency=t4 - p.received)
        return StreamResult(
            stamp=p.stamp,
            frame_id=p.frame_id,
            prediction=pred,
            pose=found.pose,
            rectangles=rect,
            centres=rect.mean(axis=1),
            cells=cells,
            grid=snapshot,
            timings={k: timings[k] for k in STAGES},
        )

    # -- reading ------------------------------------------------------------------------------------

    def grid(self) -> GridSnapshot:
        """The local grid as of the last frame fused (any thread)."""
        return self.local_grid.snapshot()

    def stats(self) -> StreamStats:
        """Counters and timing summary now (any thread)."""
        with self._cond:
            return self._counters.stats(len(self._odometry), self._imu.count, len(self._queue), self._in_flight)

    def recent_drops(self) -> list:
        """The last :attr:`StreamConfig.recent_drops` frames dropped, oldest first."""
        with self._cond:
            return list(self._drops)

    def imu(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t, az)`` of the IMU samples kept (:class:`tcp.online.odometry.ImuBuffer`)."""
        with self._cond:
            return self._imu.arrays()

    @property
    def stream_time(self) -> float | None:
        """The latest stamp accepted on any stream (seconds), None before any."""
        return self._now

    def reset(self) -> None:
        """Start the stream again (a clock that jumped back: a bag played anew): the frame taken and waiting for
        its pose and the queue (their frames dropped ``reset``), the odometry, the IMU samples, the grid and the
        stamps' order are cleared; the counters and timings are kept. Not while the worker runs."""
        if self.running:
            raise RuntimeError("stop() the engine's worker thread before reset()")
        with self._compute, self._cond:
            drops = []
            if self._taken is not None:  # its image side done, its pose awaited
                drops.append(self._drop_locked(self._taken.pending, "reset", "waiting for its pose at reset()"))
                self._taken = None
                self._in_flight -= 1
            drops += [self._drop_locked(p, "reset", "queued at reset()") for p in self._queue]
            self._queue.clear()
            self._odometry.clear()
            self._imu.clear()
            if self.learning is not None:
                self.learning.reset()
            self._last_frame = self._now = None
            self.local_grid.reset()
        for d in drops:
            self._deliver_drop(d)

    # -- helpers ------------------------------------------------------------------------------------

    def _oldest_waiting_locked(self) -> float | None:
        """The stamp of the oldest frame whose pose is still to be looked up: the one taken, else the queue's."""
        if self._taken is not None:
            return self._taken.pending.stamp
        return self._queue[0].stamp if self._queue else None

    def _advance(self, t: float) -> None:
        self._now = t if self._now is None else max(self._now, t)

    def _refuse(self, stream: str) -> None:
        with self._cond:
            self._counters.refused[stream] += 1

    def _drop_locked(self, p: _Pending, reason: str, detail: str) -> Dropped:
        if p.slot is not None:
            self.learning.frame_dropped(p.slot)
        d = Dropped(p.stamp, p.frame_id, reason, detail)
        self._count_drop_locked(d)
        return d

    def _count_drop_locked(self, d: Dropped) -> None:
        self._counters.dropped[d.reason] += 1
        self._drops.append(d)

    def _deliver_drop(self, d: Dropped) -> None:
        self._call(self.on_drop, d)

    def _call(self, callback, value) -> None:
        if callback is None:
            return
        try:
            callback(value)
        except Exception:
            log.exception("tcp stream: the callback %r raised", callback)
            with self._cond:
                self._counters.callback_errors += 1


class _NoSpeed(Exception):
    """A speed-aware model and no usable speed from the odometry (dropped ``no_speed``)."""
