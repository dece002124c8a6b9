"""The image stages over a run's frames: one frame (:func:`process_image`), then every paired frame of a run
(:func:`process_run`).

Data flows one way: run log -> pairing (which frames have a motion segment) -> per frame: decode, ROI
patches + polygons, TNUD top contrast-distance values, descriptor features -> the motion target over the
frame's window. The frames run in worker processes (:class:`FramePool`: one pool for every run of a build),
each holding the built stages once (its initializer). Training (:func:`tcp.data.dataset.build_samples`) and
``tcp predict`` share :func:`process_image`: a prediction runs exactly what training ran.

A *trainable* descriptor that is not yet fitted (:func:`awaits_fit`) has no features here: the ROI patches
are kept instead, and the descriptor is fitted after the split (:mod:`tcp.data.trained`).
"""

from __future__ import annotations

import json
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcp.core.errors import FrameError, InputError
from tcp.core.parallel import pool_context, pool_size, worker_allowance
from tcp.data.pairing import pair_frames
from tcp.data.runlog import RunLog, read_image
from tcp.data.truth import read_imu_repeat
from tcp.stages.descriptor import as_trainable

# -- per-frame work (runs in worker processes) ------------------------------------------------------
_W: dict[str, Any] = {}


def _init_worker(roi, tnud, descriptor, calibration=None, robot=None):
    import cv2

    cv2.setNumThreads(1)
    _W.update(roi=roi, tnud=tnud, descriptor=descriptor, calibration=calibration, robot=robot)


@dataclass(frozen=True)
class FrameOutput:
    """What the image stages make of one frame (see :func:`process_image`)."""

    rois: "object"  # tcp.stages.roi.RoiPatches: patches (2, h, w) and polygons (2, 4, 2)
    tnud: "object"  # tcp.stages.tnud.TnudResult
    features: np.ndarray | None  # (2, d) float64; None for a trainable descriptor
    notes: dict  # the descriptor's notes for this frame (event -> count)


def process_image(image, calibration, robot, roi, tnud, descriptor) -> FrameOutput:
    """The per-frame stage sequence, shared by training (:func:`tcp.data.dataset.build_samples`) and ``tcp predict``.

    ROI extraction -> TNUD on the trapezoids -> descriptor on the patches (unless it is trainable and not
    yet fitted: the experiment fits it per split; ``tcp predict`` gets it fitted, from the model's state).
    One code path: a prediction runs exactly what training ran.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB, of the calibration's size
    calibration, robot : tcp.robot.camera.Calibration, tcp.robot.geometry.RobotGeometry
    roi, tnud, descriptor : built stages

    Raises
    ------
    tcp.core.errors.FrameError
        The ROI leaves the image (``reason="roi_outside_image"``).
    ValueError
        The image is not RGB uint8 of the calibration's size.
    """
    rp = roi.extract(image, calibration, robot)
    t = tnud(image, rp.polygons)
    feats = None if awaits_fit(descriptor) else descriptor.transform(rp.patches)
    notes = dict(descriptor.notes)
    descriptor.notes.clear()
    return FrameOutput(rois=rp, tnud=t, features=feats, notes=notes)


def awaits_fit(descriptor) -> bool:
    """A trainable descriptor that is not fitted: its patches are kept, its features come after the split."""
    trainable = as_trainable(descriptor)
    return trainable is not None and not bool(trainable.fitted)


def _process_frame(job):
    """Decode one frame, extract the ROI patches, run TNUD and (if not trainable) the descriptor."""

    path, frame_id = job
    desc = _W["descriptor"]
    image = read_image(path, frame_id=frame_id)
    cal = _W["calibration"]
    if image.shape[:2] != (cal.height, cal.width):
        raise InputError(
            f"{path} (frame {frame_id})",
            f"image is {image.shape[1]}x{image.shape[0]}, calibration expects {cal.width}x{cal.height}",
        )
    try:
        out = process_image(image, cal, _W["robot"], _W["roi"], _W["tnud"], desc)
    except FrameError as e:
        return frame_id, e.reason, None
    t = out.tnud
    return (
        frame_id,
        "",
        (t.top_cd, t.roi_pixels, out.features, out.rois.patches if out.features is None else None, out.notes),
    )


def _process_run_frame(job):
    """:func:`_process_frame` in a :class:`FramePool` worker: the job carries its run's calibration and robot."""
    path, frame_id, calibration, robot = job
    _W["calibration"], _W["robot"] = calibration, robot
    return _process_frame((path, frame_id))


class FramePool:
    """Frame workers shared by the runs of one build (:func:`tcp.data.dataset.build_samples`, ``tcp prepare``):
    started by the first run that needs them, with the stages sent once; each job carries its run's calibration
    and robot geometry. A worker's start (a fresh interpreter importing tcp and the stages, about half a second
    of a core) is then paid once per build, not once per run. A context manager: leaving it stops the workers.

    Parameters
    ----------
    stages : dict
        The built stages (``roi``, ``tnud``, ``descriptor``) every run of the build runs.
    """

    def __init__(self, stages: dict):
        self._init = (stages["roi"], stages["tnud"], stages["descriptor"])
        self._ex: ProcessPoolExecutor | None = None
        self._size = 0

    def __enter__(self) -> FramePool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the workers (after the jobs already given to them)."""
        if self._ex is not None:
            self._ex.shutdown()
            self._ex, self._size = None, 0

    def map(self, jobs, calibration, robot, workers: int):
        """The results of :func:`_process_frame` of ``jobs`` in order, in ``workers`` processes (started now
        where fewer run; the pool's context starts where this process runs, inside a joblib job too:
        :func:`tcp.core.parallel.pool_context`)."""
        ex = self._ex
        if ex is None or self._size < workers:
            self.close()
            ex = self._ex = ProcessPoolExecutor(
                max_workers=workers, mp_context=pool_context(), initializer=_init_worker, initargs=self._init
            )
            self._size = workers
        return ex.map(_process_run_frame, [(p, f, calibration, robot) for p, f in jobs], chunksize=4)


def _run_frames(jobs, stages, calibration, robot, workers, progress, desc_label, pool=None):
    """:func:`_process_frame` of every job, in ``workers`` processes (in-process for one worker, fewer
    than 8 jobs, or a process that may not have children): those of ``pool`` (a :class:`FramePool` of the
    same stages), else of a pool of their own."""
    from tqdm import tqdm

    bar = dict(total=len(jobs), desc=desc_label, disable=not progress, unit="frame", leave=False)
    workers = pool_size(workers, len(jobs))
    if workers <= 1 or len(jobs) < 8:
        _init_worker(stages["roi"], stages["tnud"], stages["descriptor"], calibration, robot)
        return [r for r in tqdm(map(_process_frame, jobs), **bar)]
    if pool is None:
        with FramePool(stages) as own:
            return list(tqdm(own.map(jobs, calibration, robot, workers), **bar))
    return list(tqdm(pool.map(jobs, calibration, robot, workers), **bar))


def default_workers() -> int:
    """Frame workers of this process: its share of the cores (:func:`tcp.core.parallel.worker_allowance`: all of
    them at top level, ``cores // n_jobs`` inside a joblib job, 1 in a daemon), at most 8."""
    return max(1, min(worker_allowance(), 8))


def process_run(run: RunLog, stages: dict, pairing_cfg: dict, workers=1, progress=True, pool=None) -> dict:
    """All per-frame stage outputs of one run (before the samples are formed).

    Per kept frame (F of them): ``frame_id`` (F,) int64, ``s`` (F,) path distance (m, odometry), ``t`` (F,)
    frame time (s), ``t_window_start`` / ``t_window_end`` (F,) the times of the first and last IMU sample of
    its motion window (s), ``speed`` (F,) the mean speed over the window (m/s, odometry), ``y`` (F,) the motion stage's target on the logged IMU over that window,
    ``y_repeat`` (F,) the same on the simulator's second accelerometer draw over the same samples
    (:func:`tcp.data.truth.read_imu_repeat`; NaN for a run without one), ``top_cd`` (F, 2, K), ``roi_pixels``
    (F, 2), and ``X`` (F, 2, d) or, for a trainable descriptor, ``patches``; per run: ``skipped`` and
    ``notes`` (JSON), ``n_frames``. ``pool``: a :class:`FramePool` of these stages for the frames (else its own)."""
    roi = stages["roi"]
    z_near, z_far = roi.ground_interval(run.calibration)
    pr = pair_frames(
        run.frame_t,
        run.imu_t,
        run.odom_t,
        run.odom_s,
        z_near,
        z_far,
        run.robot.wheelbase,
        window=pairing_cfg.get("window", "wheels"),
        min_speed=pairing_cfg.get("min_speed", 0.05),
        max_imu_gap=pairing_cfg.get("max_imu_gap", 0.05),
    )
    skipped = Counter(pr.skipped)
    keep = np.flatnonzero(pr.ok)
    az_repeat = read_imu_repeat(run.root, run.imu_t) if run.truth_dir() is not None else None
    jobs = [(str(run.image_path(int(i))), int(run.frame_id[i])) for i in keep]
    results = _run_frames(jobs, stages, run.calibration, run.robot, workers, progress, run.name, pool)
    motion = stages["motion"]
    fs = run.imu_rate
    rows: dict[str, list[Any]] = {
        "index": [],
        "top_cd": [],
        "roi_pixels": [],
        "X": [],
        "patches": [],
        "y": [],
        "y_repeat": [],
    }
    notes: Counter[str] = Counter()
    for i, (_fid, reason, out) in zip(keep, results):
        if reason:
            skipped[reason] += 1
            continue
        top_cd, roi_pixels, feats, patches, n = out
        notes.update(n)
        rows["index"].append(i)
        rows["top_cd"].append(top_cd)
        rows["roi_pixels"].append(roi_pixels)
        rows["X"].append(feats)
        rows["patches"].append(patches)
        rows["y"].append(motion(run.imu_az[pr.start[i] : pr.stop[i]], fs))
        rows["y_repeat"].append(np.nan if az_repeat is None else motion(az_repeat[pr.start[i] : pr.stop[i]], fs))
    idx = np.asarray(rows["index"], dtype=np.int64)
    K = max([t.shape[1] for t in rows["top_cd"]], default=1)
    top = np.full((idx.size, 2, K), -np.inf, dtype=np.float32)
    for j, t in enumerate(rows["top_cd"]):
        top[j, :, : t.shape[1]] = t
    out = {
        "frame_id": run.frame_id[idx].astype(np.int64),
        "s": pr.frame_s[idx],
        "t": run.frame_t[idx].astype(np.float64),
        "t_window_start": run.imu_t[pr.start[idx]].astype(np.float64),
        "t_window_end": run.imu_t[pr.stop[idx] - 1].astype(np.float64),
        "speed": pr.speed[idx].astype(np.float64),
        "y": np.asarray(rows["y"], dtype=np.float64),
        "y_repeat": np.asarray(rows["y_repeat"], dtype=np.float64),
        "top_cd": top,
        "roi_pixels": np.asarray(rows["roi_pixels"], dtype=np.int64).reshape(-1, 2),
        "skipped": json.dumps(dict(skipped)),
        "notes": json.dumps(dict(notes)),
        "n_frames": np.int64(run.frame_id.size),
    }
    if not awaits_fit(stages["descriptor"]):
        d = stages["descriptor"].dim
        out["X"] = np.asarray(rows["X"], dtype=np.float64).reshape(-1, 2, d)
    else:
        out["patches"] = np.asarray(rows["patches"], dtype=np.uint8)
    return out
