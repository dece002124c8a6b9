"""Samples from run logs: pairing, then the image stages per frame, then the motion target.

Data flows one way: run log -> pairing (which frames have a motion segment) -> per frame: decode, ROI
patches + polygons, TNUD top contrast-distance values, descriptor features -> motion target -> a
:class:`Samples` table with two rows per frame (left and right wheel track; SPEC §2).

Per-run stage outputs are cached (``<cache>/features/<key>/<run>-<fingerprint>.npz``), keyed by the run's
content fingerprint and the configs of the stages that produce them; :func:`prepare_runs` fills that cache
for some runs without forming samples (``tcp prepare``: a share of the runs per job, :func:`shard_runs`).
TNUD's gates (``cd_gate``, ``pixel_gate``, ``scope``) only label the stored top CD values, so a CD-gate sweep
never recomputes an image.

Beside the target, each kept frame keeps its time, its motion window's first and last IMU time and, for a
simulated run, the same motion stage on the simulator's second accelerometer draw (``y_repeat``: the noise
floor). What the simulator put under the wheels (the ROI truth and :func:`tcp.data.truth.truth_features`,
the truth-feature reference's inputs) is read per build from ``truth/``, outside the per-run cache.

A *trainable* descriptor (``descriptor.trainable``, e.g. the CNN of ``plugins/cnn``) has no features before
the split: the per-run cache keeps the ROI patches instead (keyed by the upstream configs and the
descriptor's ``colour`` only, so changing the network's options reuses the patches), :class:`Samples`
carries them in ``patches`` with ``X`` all NaN, and :func:`trained_features` fits the descriptor on the
training rows, transforms every row and caches the result keyed by the split as well
(``<cache>/trained/<key>.npz``: features, fitted state, fit report; one file written atomically). The
stage's ``fit_transform_training`` (:class:`tcp.stages.descriptor.TrainableDescriptor`) gives the training
rows their features (the CNN with ``cross_fit``: out of fold), and ``transform`` gives the others theirs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
import zipfile
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tcp.core.cachekey import FEATURE_LIBRARIES, cache_root, code_key, feature_modules
from tcp.core.contracts import COMBINES, combine_rois
from tcp.data.pairing import pair_frames
from tcp.data.runlog import RunLog, read_image
from tcp.data.sources import fingerprint_runs, read_run
from tcp.data.truth import read_imu_repeat, read_truth, roi_ground_truth, truth_feature_names, truth_features
from tcp.core.errors import FrameError, InputError
from tcp.core.buildonce import DamagedEntry, build_once
from tcp.core.io import safe_name
from tcp.core.parallel import pool_context, pool_size, worker_allowance
from tcp.stages.descriptor import TrainableDescriptor, as_trainable
from tcp.stages.roi import wheel_track_x_bounds
from tcp.stages.tnud import tnud_labels

CACHE_VERSION = "3"  # 3: the window speed per frame
SIDES = ("left", "right")


@dataclass
class Samples:
    """One row per sample (per ROI, or per frame with ``pairing.combine``)."""

    X: np.ndarray  # (n, d) float64
    y: np.ndarray  # (n,) float64
    run: np.ndarray  # (n,) object
    frame_id: np.ndarray  # (n,) int64
    side: np.ndarray  # (n,) int64: 0 left, 1 right, -1 both (combined)
    s: np.ndarray  # (n,) float64 path distance of the frame
    top_cd: np.ndarray  # (n, 2, K) float32: the frame's TNUD top values (both ROIs)
    roi_pixels: np.ndarray  # (n, 2) int64
    truth_artifact: np.ndarray  # (n,) bool (False where unknown)
    truth_terrain: np.ndarray  # (n,) object ("" where unknown)
    has_truth: bool
    feature_names: list
    report: dict = field(default_factory=dict)
    # trainable descriptor only: the ROI patches, (n, h, w[, 3]) uint8 per ROI, or (n, 2, h, w[, 3]) per frame
    # (pairing.combine=concat|max); X is all NaN until :meth:`with_features` fills it
    patches: np.ndarray | None = None
    t: np.ndarray | None = None  # (n,) float64 frame time (s, the run's IMU clock); NaN where unknown
    t_window_end: np.ndarray | None = None  # (n,) float64 time of the motion window's last IMU sample (s)
    # (n,) float64 mean speed over the motion window (m/s, from odometry: tcp.data.pairing.window_speed);
    # NaN where unknown. Beside the target, never a label; a model input only with features.speed
    speed: np.ndarray | None = None
    # (n,) float64 the motion stage on the second accelerometer draw (truth/imu_repeat.csv) over the same
    # window samples; NaN for a run without one
    y_repeat: np.ndarray | None = None
    # (n, k) float64 what the simulator put under the wheels (tcp.data.truth.truth_features), or None when a
    # run of the data set has no trajectory truth; its column names in truth_feature_names
    truth_X: np.ndarray | None = None
    truth_feature_names: list = field(default_factory=list)

    def __post_init__(self):
        n = len(self)
        for name in ("t", "t_window_end", "y_repeat", "speed"):
            if getattr(self, name) is None:
                setattr(self, name, np.full(n, np.nan))

    def __len__(self):
        return int(self.y.shape[0])

    @property
    def group(self) -> np.ndarray:
        """Frame key per sample: both ROIs of a frame share it and always fall in the same split."""
        return np.array([f"{r}/{f}" for r, f in zip(self.run, self.frame_id)], dtype=object)

    def labels(self, tnud_stage) -> np.ndarray:
        """(n,) bool non-uniform per sample from the stored top CD values (exact at any gate)."""
        if not tnud_stage.enabled:
            return np.zeros(len(self), dtype=bool)
        return self.labels_at(tnud_stage.cd_gate, tnud_stage.pixel_gate, tnud_stage.scope)

    def labels_at(self, cd_gate, pixel_gate, scope="frame") -> np.ndarray:
        """(n,) bool non-uniform per sample at these gates (a combined sample: either ROI non-uniform)."""

        lab = tnud_labels(self.top_cd, self.roi_pixels, cd_gate, pixel_gate, scope)
        side = np.where(self.side < 0, 0, self.side)
        per_sample = lab[np.arange(len(self)), side]
        return np.where(self.side < 0, lab.any(axis=1), per_sample)

    def take(self, idx) -> "Samples":
        idx = np.asarray(idx)
        arrays = {k: getattr(self, k)[idx] for k in ("X", "y", "run", "frame_id", "side", "s", "top_cd", "roi_pixels", "truth_artifact", "truth_terrain")}
        patches = None if self.patches is None else self.patches[idx]
        truth_X = None if self.truth_X is None else self.truth_X[idx]
        return Samples(**arrays, has_truth=self.has_truth, feature_names=self.feature_names, report=self.report,
                       patches=patches, t=self.t[idx], t_window_end=self.t_window_end[idx], y_repeat=self.y_repeat[idx],
                       speed=self.speed[idx], truth_X=truth_X, truth_feature_names=list(self.truth_feature_names))

    def with_features(self, X, feature_names=None) -> "Samples":
        """A copy with the features ``X`` (n, d) (of a fitted trainable descriptor); the patches are kept."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[0] != len(self):
            raise ValueError(f"features must have shape ({len(self)}, d) to match the samples, got shape {X.shape}")
        return dataclasses.replace(self, X=X, feature_names=list(feature_names if feature_names is not None else self.feature_names))


def stage_key(cfg: dict, ignore=()) -> str:
    blob = json.dumps({k: v for k, v in cfg.items() if k not in ignore}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# -- per-frame work (runs in worker processes) ------------------------------------------------------
_W = {}


def _init_worker(roi, tnud, descriptor, calibration, robot):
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
    """The per-frame stage sequence, shared by training (:func:`build_samples`) and ``tcp predict``.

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
    feats = None if _awaits_fit(descriptor) else descriptor.transform(rp.patches)
    notes = dict(descriptor.notes)
    descriptor.notes.clear()
    return FrameOutput(rois=rp, tnud=t, features=feats, notes=notes)


def _awaits_fit(descriptor) -> bool:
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
        raise InputError(f"{path} (frame {frame_id})", f"image is {image.shape[1]}x{image.shape[0]}, calibration expects {cal.width}x{cal.height}")
    try:
        out = process_image(image, cal, _W["robot"], _W["roi"], _W["tnud"], desc)
    except FrameError as e:
        return frame_id, e.reason, None
    t = out.tnud
    return frame_id, "", (t.top_cd, t.roi_pixels, out.features, out.rois.patches if out.features is None else None, out.notes)


def _run_frames(jobs, stages, calibration, robot, workers, progress, desc_label):
    """:func:`_process_frame` of every job, in ``workers`` processes (in-process for one worker, fewer
    than 8 jobs, or a process that may not have children); the pool's context is one that starts where
    this process runs (:func:`tcp.core.parallel.pool_context`: inside a joblib job too)."""
    from tqdm import tqdm

    init = (stages["roi"], stages["tnud"], stages["descriptor"], calibration, robot)
    bar = dict(total=len(jobs), desc=desc_label, disable=not progress, unit="frame", leave=False)
    workers = pool_size(workers, len(jobs))
    if workers <= 1 or len(jobs) < 8:
        _init_worker(*init)
        return [r for r in tqdm(map(_process_frame, jobs), **bar)]
    with ProcessPoolExecutor(max_workers=workers, mp_context=pool_context(), initializer=_init_worker, initargs=init) as ex:
        return list(tqdm(ex.map(_process_frame, jobs, chunksize=4), **bar))


def default_workers() -> int:
    """Frame workers of this process: its share of the cores (:func:`tcp.core.parallel.worker_allowance`: all of
    them at top level, ``cores // n_jobs`` inside a joblib job, 1 in a daemon), at most 8."""
    return max(1, min(worker_allowance(), 8))


def process_run(run: RunLog, stages: dict, pairing_cfg: dict, workers=1, progress=True) -> dict:
    """All per-frame stage outputs of one run (before the samples are formed).

    Per kept frame (F of them): ``frame_id`` (F,) int64, ``s`` (F,) path distance (m, odometry), ``t`` (F,)
    frame time (s), ``t_window_start`` / ``t_window_end`` (F,) the times of the first and last IMU sample of
    its motion window (s), ``speed`` (F,) the mean speed over the window (m/s, odometry), ``y`` (F,) the motion stage's target on the logged IMU over that window,
    ``y_repeat`` (F,) the same on the simulator's second accelerometer draw over the same samples
    (:func:`tcp.data.truth.read_imu_repeat`; NaN for a run without one), ``top_cd`` (F, 2, K), ``roi_pixels``
    (F, 2), and ``X`` (F, 2, d) or, for a trainable descriptor, ``patches``; per run: ``skipped`` and
    ``notes`` (JSON), ``n_frames``."""
    roi = stages["roi"]
    z_near, z_far = roi.ground_interval(run.calibration)
    pr = pair_frames(
        run.frame_t, run.imu_t, run.odom_t, run.odom_s, z_near, z_far, run.robot.wheelbase,
        window=pairing_cfg.get("window", "wheels"), min_speed=pairing_cfg.get("min_speed", 0.05),
        max_imu_gap=pairing_cfg.get("max_imu_gap", 0.05),
    )
    skipped = Counter(pr.skipped)
    keep = np.flatnonzero(pr.ok)
    az_repeat = read_imu_repeat(run.root, run.imu_t) if run.truth_dir() is not None else None
    jobs = [(str(run.image_path(i)), int(run.frame_id[i])) for i in keep]
    results = _run_frames(jobs, stages, run.calibration, run.robot, workers, progress, run.name)
    motion = stages["motion"]
    fs = run.imu_rate
    rows = {"index": [], "top_cd": [], "roi_pixels": [], "X": [], "patches": [], "y": [], "y_repeat": []}
    notes = Counter()
    for i, (fid, reason, out) in zip(keep, results):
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
        rows["y"].append(motion(run.imu_az[pr.start[i]:pr.stop[i]], fs))
        rows["y_repeat"].append(np.nan if az_repeat is None else motion(az_repeat[pr.start[i]:pr.stop[i]], fs))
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
    if not _awaits_fit(stages["descriptor"]):
        d = stages["descriptor"].dim
        out["X"] = np.asarray(rows["X"], dtype=np.float64).reshape(-1, 2, d)
    else:
        out["patches"] = np.asarray(rows["patches"], dtype=np.uint8)
    return out


def _truth_for(run: RunLog, frame_ids, roi_stage, truth=None):
    """Per-frame per-side simulator ground truth, or None for a log without truth/ (``truth``: the run's
    :func:`read_truth`, when the caller has read it)."""
    if run.truth_dir() is None:
        return None

    z_near, z_far = roi_stage.ground_interval(run.calibration)
    truth = read_truth(run.root) if truth is None else truth
    return roi_ground_truth(truth, frame_ids, z_near, z_far, wheel_track_x_bounds(run.robot))


def truth_terrain_types(truths) -> list | None:
    """The truth features' terrain-type columns: the sorted union of the types in every run's terrain table;
    None unless every run has ground truth with a trajectory (then no sample gets truth features)."""
    if not truths or any(t is None or t.trajectory is None for t in truths):
        return None
    return sorted({str(k) for t in truths for k in t.terrain["type"]})


def _truth_features_for(run: RunLog, out: dict, truth, roi_stage, types) -> np.ndarray:
    """(F, 2, k) :func:`tcp.data.truth.truth_features` of a run's kept frames (``out``: :func:`process_run`'s)."""
    z_near, z_far = roi_stage.ground_interval(run.calibration)
    return truth_features(truth, out["frame_id"], out["t_window_start"], out["t_window_end"], z_near, z_far,
                          wheel_track_x_bounds(run.robot), run.robot.wheelbase, run.robot.wheel_radius, types)


def build_samples(run_paths, stages: dict, stage_cfgs: dict, pairing_cfg: dict, workers=None, progress=True, use_cache=True) -> Samples:
    """Samples of every run, with the per-run stage outputs cached.

    Parameters
    ----------
    run_paths : list of Path
    stages : dict
        Built stages: ``roi``, ``tnud``, ``descriptor``, ``motion``.
    stage_cfgs : dict
        Their resolved configs (plain dicts), for the cache key.
    pairing_cfg : dict
        ``window``, ``min_speed``, ``max_imu_gap``, ``combine`` (none | concat | max).
    """
    workers = default_workers() if workers is None else workers
    cache_dir = feature_cache_dir(stages, stage_cfgs, pairing_cfg)
    per_run, report = [], {"runs": {}, "skipped": Counter(), "notes": Counter(), "cache": {"hits": 0, "misses": 0}}
    truths = []
    for path in run_paths:
        run = read_run(path)
        cache_file = run_cache_file(cache_dir, run, path)
        if use_cache:
            out, hit = _cached_run_outputs(cache_file, lambda: process_run(run, stages, pairing_cfg, workers=workers, progress=progress))
        else:
            out, hit = process_run(run, stages, pairing_cfg, workers=workers, progress=progress), False
        report["cache"]["hits" if hit else "misses"] += 1
        skipped = Counter(json.loads(out["skipped"]))
        report["skipped"].update(skipped)
        report["notes"].update(json.loads(out["notes"]))
        report["runs"][run.name] = {"frames": int(out["n_frames"]), "paired": int(out["y"].size), "skipped": dict(skipped)}
        truth = read_truth(run.root) if run.truth_dir() is not None else None
        truths.append(truth)
        per_run.append((run, out, _truth_for(run, out["frame_id"], stages["roi"], truth)))
    # the truth-feature reference's inputs (simulated runs only): outside the per-run cache, as the ROI truth
    types = truth_terrain_types(truths)
    truth_X = None if types is None else [_truth_features_for(run, out, tr, stages["roi"], types)
                                          for (run, out, _), tr in zip(per_run, truths)]
    combine = pairing_cfg.get("combine", "none")
    return _form_samples(per_run, stages, combine, report, truth_X=truth_X, truth_types=types)


def feature_cache_dir(stages, stage_cfgs, pairing_cfg) -> Path:
    """``<cache>/features/<key>``: the folder of the per-run stage outputs of these stages and configs (the
    key of :func:`_per_run_key`), which :func:`build_samples` and :func:`prepare_runs` share."""
    return cache_root() / "features" / stage_key(_per_run_key(stages, stage_cfgs, pairing_cfg))


def run_cache_file(cache_dir: Path, run: RunLog, path) -> Path:
    """The cache entry of one run log in ``cache_dir``: ``<run name>-<content fingerprint>.npz`` (run.yaml's
    name, sanitised as a path part only; :func:`tcp.data.sources.fingerprint_runs` of the run's files)."""
    return Path(cache_dir) / f"{safe_name(run.name)}-{fingerprint_runs([path])}.npz"


def shard_runs(run_paths, shard: int, shards: int) -> list[Path]:
    """Share ``shard`` of ``shards`` of the run logs: the paths sorted (by their text), then every
    ``shards``-th from the ``shard``-th (``sorted[shard::shards]``). The shares of ``0 .. shards - 1``
    partition the runs, and every job of a sweep computes the same ones.

    Raises
    ------
    ValueError
        ``shards < 1`` or ``shard`` not in ``[0, shards)``.
    """
    ints = all(isinstance(v, int) and not isinstance(v, bool) for v in (shard, shards))
    if not (ints and shards >= 1 and 0 <= shard < shards):
        raise ValueError(f"shard {shard!r} of {shards!r}: expected integers with shards >= 1 and "
                         f"0 <= shard < shards")
    return sorted((Path(p) for p in run_paths), key=str)[shard::shards]


@dataclass(frozen=True)
class PreparedRun:
    """One run log's feature-cache entry after :func:`prepare_runs`."""

    run: str  # the run's name (run.yaml)
    path: str  # its run-log folder or bag
    status: str  # "built": this process ran the stages and wrote the entry | "cached": it was there already
    frames: int  # frames of the run log (before pairing)
    seconds: float  # wall time of the run: reading, fingerprint, and the stages where it was built
    cache_file: str


def prepare_runs(run_paths, stages: dict, stage_cfgs: dict, pairing_cfg: dict, workers=None,
                 progress=True) -> list[PreparedRun]:
    """Fill the per-run stage-output cache of :func:`build_samples` for ``run_paths``, forming no samples.

    Each run gets exactly the entry :func:`build_samples` with the same arguments reads (the same key
    and file name), built under its file lock (:func:`_cached_run_outputs`): jobs that need the same entry
    at the same time build it once. A run whose entry exists is only fingerprinted; its frame count is
    read from the entry.

    Parameters
    ----------
    run_paths : list of Path
        Run-log folders or bags (e.g. one job's :func:`shard_runs`).
    stages, stage_cfgs, pairing_cfg, workers, progress
        As for :func:`build_samples`.

    Returns
    -------
    list of PreparedRun
        In the order of ``run_paths``.
    """
    workers = default_workers() if workers is None else workers
    cache_dir = feature_cache_dir(stages, stage_cfgs, pairing_cfg)
    done = []
    for path in run_paths:
        t0 = time.perf_counter()
        run = read_run(path)
        cache_file = run_cache_file(cache_dir, run, path)
        def build(run=run):
            return process_run(run, stages, pairing_cfg, workers=workers, progress=progress)

        out, hit = _cached_run_outputs(cache_file, build, read=_read_frame_count)
        done.append(PreparedRun(run=run.name, path=str(path), status="cached" if hit else "built",
                                frames=int(out["n_frames"]), seconds=time.perf_counter() - t0,
                                cache_file=str(cache_file)))
    return done


def _read_frame_count(cache_file: Path) -> dict:
    """``{"n_frames": ...}`` of a cache entry, reading that array only."""
    with np.load(cache_file, allow_pickle=False) as z:
        return {"n_frames": z["n_frames"]}


def _cached_run_outputs(cache_file: Path, build, read=None) -> tuple[dict, bool]:
    """A run's stage outputs from ``cache_file``, else ``build()`` stored there; returns (outputs, hit).

    Built once (:func:`tcp.core.buildonce.build_once`): concurrent builders (the jobs of a parallel sweep)
    wait on the entry's file lock, one builds, the others then read its result; the file appears complete,
    in one rename, or not at all, with a manifest (``<entry>.manifest.json``: its size and SHA-256) that every
    read checks first. A damaged entry (truncated, altered, unreadable) is reported, removed and rebuilt.
    ``read`` reads an existing entry (default :func:`_read_run_outputs`: all of it).
    """
    read = _read_run_outputs if read is None else read

    def write(tmp: Path) -> dict:
        out = build()
        with open(tmp, "wb") as f:
            np.savez(f, **out)
        return out

    return build_once(cache_file, write, read=_damage_as(read), check="sha256", what="feature cache entry")


def _damage_as(read):
    """``read`` with the errors of an unreadable ``.npz`` (a bad zip, a missing array) as :class:`DamagedEntry`."""

    def checked(cache_file: Path):
        try:
            return read(cache_file)
        except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as e:
            raise DamagedEntry(f"{type(e).__name__}: {e}") from e

    return checked


def _read_run_outputs(cache_file: Path) -> dict:
    with np.load(cache_file, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    out["skipped"], out["notes"] = str(out["skipped"]), str(out["notes"])
    return out


def _upstream_configs(stages, stage_cfgs, pairing_cfg) -> dict:
    """The configs the per-frame outputs depend on, less TNUD's label-only gates and ``pairing.combine``."""
    tnud = stages["tnud"]
    return {
        "roi": stage_cfgs["roi"],
        "tnud": {k: v for k, v in stage_cfgs["tnud"].items() if k not in tnud.label_fields},
        "motion": stage_cfgs["motion"],
        "pairing": {k: v for k, v in pairing_cfg.items() if k != "combine"},
    }


def _per_run_key(stages, stage_cfgs, pairing_cfg) -> dict:
    """What the per-run cache is keyed by. A trainable descriptor stores patches, which depend on its
    ``colour`` only, so changing the network's options does not recompute an image."""
    desc = stages["descriptor"]
    descriptor = {"trainable_patches": True, "colour": bool(desc.colour)} if _awaits_fit(desc) else stage_cfgs["descriptor"]
    return {"version": CACHE_VERSION, **_upstream_configs(stages, stage_cfgs, pairing_cfg), "descriptor": descriptor,
            "code": _feature_code(stages)}


def _feature_code(stages) -> dict:
    """The code the per-run outputs depend on (:func:`tcp.core.cachekey.feature_modules`: the configured
    stages' modules, a plugin's whole package, pairing, the frame loop, run-log and bag reading)."""

    return code_key(feature_modules(stages), FEATURE_LIBRARIES)


def _form_samples(per_run, stages, combine, report, truth_X=None, truth_types=None) -> Samples:
    """The samples of ``per_run`` ((run, process_run outputs, ROI truth or None) per run); ``truth_X``: each
    run's (F, 2, k) truth features or None, with ``truth_types`` the terrain-type columns they were made with."""
    if combine not in COMBINES:
        raise ValueError(f"pairing.combine must be one of {list(COMBINES)}, got {combine!r}")
    desc = stages["descriptor"]
    trainable = _awaits_fit(desc)
    cols = {k: [] for k in ("X", "y", "run", "frame_id", "side", "s", "top_cd", "roi_pixels", "truth_artifact",
                            "truth_terrain", "t", "t_window_end", "y_repeat", "speed", "patches")}
    tx_cols = []
    K = max([o["top_cd"].shape[2] for _, o, _ in per_run], default=1)
    has_truth = all(t is not None for _, _, t in per_run) and len(per_run) > 0
    for r, (run, o, truth) in enumerate(per_run):
        F = o["y"].size
        top = np.full((F, 2, K), -np.inf, dtype=np.float32)
        top[:, :, : o["top_cd"].shape[2]] = o["top_cd"]
        art = truth["has_artifact"] if truth is not None else np.zeros((F, 2), bool)
        ter = truth["terrain"] if truth is not None else np.full((F, 2), "", dtype=object)
        if trainable:  # features after the split: NaN until Samples.with_features
            P = o["patches"]  # (F, 2, h, w[, 3])
            X = np.full((F, 2, desc.dim), np.nan)
            if F:  # a run with every frame skipped has no patch array of the right rank
                cols["patches"].append(P.reshape(F * 2, *P.shape[2:]) if combine == "none" else P)
        else:
            X = o["X"]  # (F, 2, d)
        if combine == "none":
            reps = 2
            cols["X"].append(X.reshape(F * 2, X.shape[2]))  # explicit width: F may be 0
            cols["side"].append(np.tile([0, 1], F))
            cols["truth_artifact"].append(np.asarray(art, bool).reshape(-1))
            cols["truth_terrain"].append(np.asarray(ter, dtype=object).reshape(-1))
            if truth_X is not None:
                tx_cols.append(truth_X[r].reshape(F * 2, truth_X[r].shape[2]))
        else:
            reps = 1
            cols["X"].append(combine_rois(X, combine))
            cols["side"].append(np.full(F, -1))
            cols["truth_artifact"].append(np.asarray(art, bool).any(axis=1))
            cols["truth_terrain"].append(np.asarray(ter, dtype=object)[:, 0])
            if truth_X is not None:  # one sample per frame: the left track's view (left, then right)
                tx_cols.append(truth_X[r][:, 0, :])
        cols["y"].append(np.repeat(o["y"], reps))
        cols["run"].append(np.full(F * reps, run.name, dtype=object))
        cols["frame_id"].append(np.repeat(o["frame_id"], reps))
        cols["s"].append(np.repeat(o["s"], reps))
        for k in ("t", "t_window_end", "y_repeat", "speed"):
            cols[k].append(np.repeat(np.asarray(o[k], dtype=np.float64), reps))
        cols["top_cd"].append(np.repeat(top, reps, axis=0))
        cols["roi_pixels"].append(np.repeat(o["roi_pixels"], reps, axis=0))
    patches = cols.pop("patches")
    arrays = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    if trainable:
        arrays["patches"] = np.concatenate(patches) if patches else np.zeros((0, 0, 0), np.uint8)
    # a trainable stage may only know its feature names once fitted: trained_features sets them
    names = [] if trainable else combined_names(desc.feature_names(), combine)
    report["skipped"] = dict(report["skipped"])
    report["notes"] = dict(report["notes"])
    truth_names = []
    if truth_X is not None:
        truth_names = truth_feature_names(truth_types, ("own", "other") if combine == "none" else SIDES)
        arrays["truth_X"] = np.concatenate(tx_cols) if tx_cols else np.zeros((0, len(truth_names)))
    return Samples(**arrays, has_truth=has_truth, feature_names=names, report=report, truth_feature_names=truth_names)


def combined_names(names, combine) -> list:
    """Feature names of a sample: the descriptor's, or both sides' with ``pairing.combine=concat``."""
    return [f"{s}.{n}" for s in SIDES for n in names] if combine == "concat" else list(names)


# -- trainable descriptors: fitted on the training split, features cached keyed by the split -------------

TRAINED_CACHE_VERSION = "1"


def descriptor_features(descriptor, patches, combine="none") -> np.ndarray:
    """Features of samples' patches: ``(n, d)`` per ROI, or per frame ``(n, 2d)`` (concat) / ``(n, d)`` (max)."""
    if combine == "none":
        return descriptor.transform(patches)
    n = patches.shape[0]
    return _per_sample(descriptor.transform(patches.reshape(n * 2, *patches.shape[2:])), n, combine)


def _per_sample(per_roi, n, combine) -> np.ndarray:
    """Per-ROI features (2n, d) of n combined samples (rows 2i, 2i + 1: frame i's ROIs) -> (n, 2d) or (n, d)."""
    per_side = np.asarray(per_roi).reshape(n, 2, -1)
    return per_side.reshape(n, -1) if combine == "concat" else per_side.max(axis=1)


def _trainable(descriptor) -> TrainableDescriptor:
    """``descriptor`` as the trainable stage it must be here; ``ValueError`` naming it where it is not."""
    trainable = as_trainable(descriptor)
    if trainable is None:
        raise ValueError(f"descriptor {type(descriptor).__qualname__} is not trainable (its trainable is False): "
                         "it has no fit on the training split")
    return trainable


def _training_inputs(samples: "Samples", train, combine):
    """(patches, y, groups) per ROI of the training rows; both ROIs of a combined sample get the frame's target."""
    train = np.asarray(train, dtype=bool)
    if train.shape != (len(samples),):
        raise ValueError(f"train mask must have shape ({len(samples)},), got shape {train.shape}")
    if samples.patches is None:
        raise ValueError("these samples carry no patches: they were built for a descriptor that is not trainable")
    P, y, g = samples.patches[train], samples.y[train], samples.group[train]
    if combine != "none":
        P = P.reshape(P.shape[0] * 2, *P.shape[2:])
        y, g = np.repeat(y, 2), np.repeat(g, 2)
    return P, y, g


def fit_descriptor(descriptor, samples: "Samples", train, combine="none", progress=False):
    """Fit a trainable descriptor on the training rows' patches and targets only (both ROIs of a
    combined sample get the frame's target); returns the descriptor."""
    P, y, g = _training_inputs(samples, train, combine)
    return _trainable(descriptor).fit(P, y, groups=g, progress=progress)


def train_membership_hash(samples: "Samples", train) -> str:
    """Which rows trained a stage, and on which targets: frame keys, sides and y of the training rows."""
    train = np.asarray(train, dtype=bool)
    h = hashlib.sha256()
    h.update("\n".join(f"{g}:{s}" for g, s in zip(samples.group[train], samples.side[train])).encode())
    h.update(np.ascontiguousarray(samples.y[train], dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def trained_cache_key(stages, stage_cfgs, pairing_cfg, data_fingerprint, split_cfg, samples, train) -> str:
    """Key of a trainable descriptor's cached features: data, upstream configs, descriptor config, split
    config and the training rows (:func:`train_membership_hash`)."""
    desc = stages["descriptor"]
    return stage_key({
        "version": TRAINED_CACHE_VERSION,
        "data": data_fingerprint,
        **_upstream_configs(stages, stage_cfgs, pairing_cfg),
        "combine": pairing_cfg.get("combine", "none"),
        "descriptor": stage_cfgs["descriptor"],
        "descriptor_class": f"{type(desc).__module__}.{type(desc).__qualname__}",
        "descriptor_version": str(_trainable(desc).version),
        "split": split_cfg,
        "train": train_membership_hash(samples, train),
        "code": _feature_code(stages),
    })


def trained_features(samples: "Samples", descriptor, train, key: str | None = None, combine="none", progress=False):
    """Fit a trainable descriptor on the training rows, features of every row (:func:`_fit_trained`: the
    training rows' from ``fit_transform_training`` where the stage has it); cached under ``key``.

    Parameters
    ----------
    samples : Samples
        With ``patches`` (built for this trainable descriptor).
    descriptor : the trainable stage (unfitted; fitted or restored in place)
    train : (n,) bool
        The training rows: the only ones whose patches and targets the stage sees.
    key : str, optional
        :func:`trained_cache_key`; None: no cache.
    combine : {'none', 'concat', 'max'}

    Returns
    -------
    samples : Samples
        With ``X`` filled and the descriptor's feature names.
    info : dict
        ``cache`` ("hit", "miss" or "off"), ``fit`` (the stage's ``fit_info``), ``time_s``.
    """
    import time

    t0 = time.perf_counter()
    descriptor = _trainable(descriptor)
    use_cache = key is not None
    path = cache_root() / "trained" / f"{key}.npz" if use_cache else None
    if not use_cache:
        X, fit_info = _fit_trained(descriptor, samples, train, combine, progress)
    else:
        def fit_and_store(tmp: Path):
            X, fit_info = _fit_trained(descriptor, samples, train, combine, progress)
            arrays = {f"state/{k}": np.asarray(v) for k, v in descriptor.state_arrays().items()}
            arrays.update(X=np.asarray(X, np.float64), fit_info=np.array(json.dumps(fit_info, default=float)))
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
            return X, fit_info

        # concurrent jobs fitting the same split wait for one fit; the entry appears complete or not at all
        found, hit = build_once(path, fit_and_store, read=lambda p: _read_trained(p, descriptor, samples, combine),
                                check=None, what="trained-feature cache entry", damaged="unusable", then="refitting")
        if hit:
            out, fit_info = found
            return out, {"cache": "hit", "fit": fit_info, "time_s": time.perf_counter() - t0, "key": key}
        X, fit_info = found
    out = samples.with_features(X, combined_names(descriptor.feature_names(), combine))
    return out, {"cache": "miss" if use_cache else "off", "fit": fit_info, "time_s": time.perf_counter() - t0, "key": key}


def _fit_trained(descriptor, samples, train, combine, progress):
    """Fit the trainable descriptor on the training rows; (features of every row, its fit_info).

    The stage's ``fit_transform_training(patches, y, groups=, progress=)`` returns the features of the
    training rows (e.g. a cross-fitted CNN's out of fold: each from a model that did not see the row), and
    ``transform`` gives the other rows theirs.
    """
    train = np.asarray(train, dtype=bool)
    P, y, g = _training_inputs(samples, train, combine)
    per_roi = np.asarray(descriptor.fit_transform_training(P, y, groups=g, progress=progress), dtype=np.float64)
    if per_roi.ndim != 2 or per_roi.shape[0] != P.shape[0]:
        raise ValueError(f"{type(descriptor).__qualname__}.fit_transform_training returned features of shape "
                         f"{per_roi.shape}, expected ({P.shape[0]}, d): one row per training patch")
    X_train = per_roi if combine == "none" else _per_sample(per_roi, int(train.sum()), combine)
    X_rest = descriptor_features(descriptor, samples.patches[~train], combine)
    X = np.empty((len(samples), X_train.shape[1]), dtype=np.float64)
    X[train], X[~train] = X_train, X_rest
    return X, dict(descriptor.fit_info or {})


def _read_trained(path: Path, descriptor, samples, combine):
    """(samples with the features, fit_info) of a trained-feature cache entry, the descriptor's state
    restored from it (the whole ``.npz`` is read: each member's CRC-32 checked). An entry that is unusable,
    unreadable or stale (e.g. another version) raises :class:`DamagedEntry`: it is then reported, refitted
    and replaced (:func:`tcp.core.buildonce.build_once`)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            X = z["X"]
            fit_info = json.loads(str(z["fit_info"][()]))
            state = {k[len("state/"):]: z[k] for k in z.files if k.startswith("state/")}
        descriptor.load_state(state)
        return samples.with_features(X, combined_names(descriptor.feature_names(), combine)), fit_info
    except Exception as e:  # a damaged entry costs a refit, never a wrong feature
        raise DamagedEntry(f"{type(e).__name__}: {e}") from e
