"""The experiment's first two phases: :func:`load` (the stages and the run logs of the data source) and
:func:`features` (the samples, their folds, and what the regressors see of them).

A trainable descriptor (``descriptor.trainable``) has no features until it is fitted on a fold's training
rows: :func:`fold_inputs` fits it (cached) and gives that fold's inputs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tcp.core.errors import InputError
from tcp.data.dataset import build_samples
from tcp.data.persistence import persistence_values
from tcp.data.samples import Samples
from tcp.data.sources import fingerprint_runs, resolve_runs
from tcp.data.splits import Fold, make_folds
from tcp.data.trained import trained_cache_key, trained_features
from tcp.experiment.config import Settings, stages_of
from tcp.model.speed import SPEED_FEATURE, append_speed

Array = npt.NDArray[Any]


@dataclass(frozen=True)
class Loaded:
    """The stages built from the settings, and the run logs of the data source (simulated once if need be)."""

    settings: Settings
    stages: dict[str, Any]  # kind -> stage; "regressor": a factory of fresh regressors
    run_paths: list[Path]
    seconds: float

    @property
    def tnud(self) -> Any:
        return self.stages["tnud"]


@dataclass(frozen=True)
class Features:
    """Every sample, the folds made of them, and the models' inputs.

    ``inputs`` are the samples with the features the regressors see (with ``features.speed=true`` the window
    speed last); for a trainable descriptor they are the samples awaiting their features (:func:`fold_inputs`).
    """

    loaded: Loaded
    samples: Samples
    folds: list[Fold]
    inputs: Samples
    label: Array  # (n,) bool: non-uniform by TNUD at its configured gates
    persistence: Array  # (n,) the persistence baseline's prediction of each sample
    truth_X: Array | None  # the simulator's truth features (with the speed column where the models have one)
    seconds: float

    @property
    def settings(self) -> Settings:
        return self.loaded.settings

    @property
    def trainable(self) -> bool:
        """Whether the descriptor is fitted per fold (its patches were kept, its features come after the split)."""
        return self.samples.patches is not None


def load(s: Settings) -> Loaded:
    """Build the stages (a bad stage option fails here, before any data) and resolve the run logs."""
    t0 = time.perf_counter()
    stages = stages_of(s)
    run_paths = resolve_runs(s.data, s.robot, progress=s.progress)
    return Loaded(settings=s, stages=stages, run_paths=run_paths, seconds=time.perf_counter() - t0)


def features(loaded: Loaded) -> Features:
    """The samples of every run (the per-run stage outputs cached), their folds, and the models' inputs.

    Raises
    ------
    RuntimeError
        Every frame was skipped.
    InputError
        ``features.speed=true`` and a sample has no speed (:func:`with_speed`).
    """
    s = loaded.settings
    t0 = time.perf_counter()
    samples = build_samples(
        loaded.run_paths, loaded.stages, s.stage_nodes, s.pairing, workers=s.workers, progress=s.progress
    )
    seconds = time.perf_counter() - t0
    if len(samples) == 0:
        raise RuntimeError(f"no samples: every frame was skipped ({samples.report['skipped']})")
    folds = make_folds(samples, s.split)
    label = samples.labels(loaded.tnud)
    trainable = samples.patches is not None
    inputs = samples if trainable else model_inputs(s, samples)  # a trainable descriptor's features: per fold
    if s.speed and trainable:
        with_speed(samples)  # a sample without a speed fails now, before any descriptor is trained
    persistence = persistence_values(samples.run, samples.t, samples.t_window_end, samples.y)
    truth_X = samples.truth_X
    if s.speed and truth_X is not None:  # the reference sees the same speed column
        truth_X = append_speed(truth_X, samples.speed)
    return Features(
        loaded=loaded,
        samples=samples,
        folds=folds,
        inputs=inputs,
        label=label,
        persistence=persistence,
        truth_X=truth_X,
        seconds=seconds,
    )


def model_inputs(s: Settings, samples: Samples) -> Samples:
    """What the regressors see of the samples: the descriptor's features, then (``features.speed=true``) the
    window speed, last."""
    return with_speed(samples) if s.speed else samples


def fold_inputs(f: Features, train: Array) -> tuple[Samples, dict[str, Any]]:
    """A trainable descriptor fitted on the ``train`` rows' patches and targets, every row transformed: the
    models' inputs (:func:`model_inputs`) and the fit report (:func:`tcp.data.trained.trained_features`).

    The features (and the fitted state) are cached keyed by the data, the upstream stage configs, the
    descriptor config, the split config and the training rows, so a CD-gate sweep trains it once.
    """
    s, loaded = f.settings, f.loaded
    key = trained_cache_key(
        loaded.stages, s.stage_nodes, s.pairing, fingerprint_runs(loaded.run_paths), s.split, f.samples, train
    )
    fitted, fit = trained_features(
        f.samples, loaded.stages["descriptor"], train, key=key, combine=s.combine, progress=s.progress
    )
    return model_inputs(s, fitted), fit


def with_speed(samples: Samples) -> Samples:
    """The samples with their window speed (m/s, :attr:`tcp.data.samples.Samples.speed`) as the last feature
    column, named :data:`tcp.model.speed.SPEED_FEATURE` (``features.speed=true``).

    Raises
    ------
    InputError
        A sample's speed is unknown (NaN) or not > 0: names its run and frame (speed comes from the run's
        odometry over the sample's motion window).
    """
    speed = np.asarray(samples.speed, dtype=np.float64)
    bad = np.flatnonzero(~(np.isfinite(speed) & (speed > 0)))
    if bad.size:
        i = bad[0]
        msg = (
            f"frame {int(samples.frame_id[i])}: the window speed is {float(speed[i])!r} (from the odometry over "
            f"its motion window), {bad.size} of {speed.size} samples without a speed > 0; features.speed=true needs "
            "every sample's speed: fix the run's odometry, or train with features.speed=false"
        )
        raise InputError(samples.run[i], msg)
    out: Samples = samples.with_features(append_speed(samples.X, speed), [*samples.feature_names, SPEED_FEATURE])
    return out
