"""Samples from run logs: each run's stage outputs (cached), then the samples of every run.

Data flows one way: run log -> pairing -> per frame the image stages (:mod:`tcp.data.perframe`) -> motion
target, each run's outputs cached (:mod:`tcp.data.featurecache`) -> a :class:`tcp.data.samples.Samples` table
with two rows per frame (left and right wheel track; SPEC §2), or one with ``pairing.combine``.

Beside the target, each kept frame keeps its time, its motion window's first and last IMU time and, for a
simulated run, the same motion stage on the simulator's second accelerometer draw (``y_repeat``: the noise
floor). What the simulator put under the wheels (the ROI truth and :func:`tcp.data.truth.truth_features`,
the truth-feature reference's inputs) is read per build from ``truth/``, outside the per-run cache.

A *trainable* descriptor's samples carry the ROI patches with ``X`` all NaN; its features come after the
split (:func:`tcp.data.trained.trained_features`).
"""

from __future__ import annotations

import json
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from tcp.core.contracts import COMBINES, combine_rois
from tcp.data.featurecache import feature_cache_dir, run_cache_file, run_outputs
from tcp.data.perframe import FramePool, awaits_fit, default_workers
from tcp.data.runlog import RunLog
from tcp.data.samples import ROW_ARRAYS, SIDES, Samples, combined_names
from tcp.data.sources import fingerprint_runs, is_bag, read_run
from tcp.data.truth import read_truth, roi_ground_truth, truth_feature_names, truth_features
from tcp.stages.roi import wheel_track_x_bounds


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
    """(F, 2, k) :func:`tcp.data.truth.truth_features` of a run's kept frames (``out``:
    :func:`tcp.data.perframe.process_run`'s)."""
    z_near, z_far = roi_stage.ground_interval(run.calibration)
    return truth_features(
        truth,
        out["frame_id"],
        out["t_window_start"],
        out["t_window_end"],
        z_near,
        z_far,
        wheel_track_x_bounds(run.robot),
        run.robot.wheelbase,
        run.robot.wheel_radius,
        types,
    )


def _run_outputs(path, stages, pairing_cfg, cache_dir, use_cache, workers, progress, pool):
    """(run, its stage outputs, whether the cache held them) of one run log (:func:`run_outputs`)."""
    run = read_run(path)
    cache_file = run_cache_file(cache_dir, run, path) if use_cache else None
    out, hit = run_outputs(run, stages, pairing_cfg, cache_file, workers=workers, progress=progress, pool=pool)
    return run, out, hit


def _read_ahead(path, use_cache: bool):
    """What :func:`build_samples` needs of a run besides its frames, in a thread while the frame workers run the
    run before: the run log (:func:`read_run` remembers it), its fingerprint (the file digests are remembered)
    and its ground truth (returned; None without). A bag is left to the main thread (its frames are extracted
    under a file lock, which is the process's, not the thread's)."""
    if is_bag(Path(path)):
        return None
    run = read_run(path)
    if use_cache:
        fingerprint_runs([path])
    return read_truth(run.root) if run.truth_dir() is not None else None


def _waited(early):
    """The result of a :func:`_read_ahead` (None for none, or when it failed: the main thread then reads the run
    itself and reports its own error)."""
    if early is None:
        return None
    try:
        return early.result()
    except Exception:  # read again where it is needed, which raises the error it names
        return None


def _all_run_outputs(run_paths, stages, pairing_cfg, cache_dir, use_cache, workers, progress) -> list:
    """(run, its stage outputs, whether the cache held them, its ground truth if read ahead) of every run log:
    one set of frame workers for every run that is not cached (:class:`tcp.data.perframe.FramePool`) and, while
    they run one run, a thread reading the next ones (:func:`_read_ahead`)."""
    reader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tcp-read-ahead")
    try:
        ahead = [None, *(reader.submit(_read_ahead, path, use_cache) for path in run_paths[1:])]
        with FramePool(stages) as pool:
            out = []
            for path, early in zip(run_paths, ahead):
                truth = _waited(early)  # this run's reading done (not done twice at once)
                out.append(
                    (*_run_outputs(path, stages, pairing_cfg, cache_dir, use_cache, workers, progress, pool), truth)
                )
            return out
    finally:
        reader.shutdown(wait=True, cancel_futures=True)  # on an error, the runs not yet read are not read


def build_samples(
    run_paths, stages: dict, stage_cfgs: dict, pairing_cfg: dict, workers=None, progress=True, use_cache=True
) -> Samples:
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
    per_run: list[tuple[RunLog, dict, Any]] = []
    report: dict[str, Any] = {"runs": {}, "skipped": Counter(), "notes": Counter(), "cache": {"hits": 0, "misses": 0}}
    truths = []
    for run, out, hit, truth_ahead in _all_run_outputs(
        run_paths, stages, pairing_cfg, cache_dir, use_cache, workers, progress
    ):
        report["cache"]["hits" if hit else "misses"] += 1
        skipped = Counter(json.loads(out["skipped"]))
        report["skipped"].update(skipped)
        report["notes"].update(json.loads(out["notes"]))
        report["runs"][run.name] = {
            "frames": int(out["n_frames"]),
            "paired": int(out["y"].size),
            "skipped": dict(skipped),
        }
        truth = truth_ahead
        if truth is None and run.truth_dir() is not None:
            truth = read_truth(run.root)
        truths.append(truth)
        per_run.append((run, out, _truth_for(run, out["frame_id"], stages["roi"], truth)))
    # the truth-feature reference's inputs (simulated runs only): outside the per-run cache, as the ROI truth
    types = truth_terrain_types(truths)
    truth_X = (
        None
        if types is None
        else [_truth_features_for(run, out, tr, stages["roi"], types) for (run, out, _), tr in zip(per_run, truths)]
    )
    combine = pairing_cfg.get("combine", "none")
    return _form_samples(per_run, stages, combine, report, truth_X=truth_X, truth_types=types)


def _form_samples(per_run, stages, combine, report, truth_X=None, truth_types=None) -> Samples:
    """The samples of ``per_run`` ((run, process_run outputs, ROI truth or None) per run); ``truth_X``: each
    run's (F, 2, k) truth features or None, with ``truth_types`` the terrain-type columns they were made with."""
    if combine not in COMBINES:
        raise ValueError(f"pairing.combine must be one of {list(COMBINES)}, got {combine!r}")
    desc = stages["descriptor"]
    trainable = awaits_fit(desc)
    cols: dict[str, list[Any]] = {k: [] for k in (*ROW_ARRAYS, "t", "t_window_end", "y_repeat", "speed", "patches")}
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
