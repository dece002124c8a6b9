"""The experiment's fits: :func:`cross_validate` (per outer fold: the models and the baselines fitted on its
training rows, its test rows predicted, the fold's metrics and its inner validation) and :func:`final_fit`
(the model that is saved).

Every GP comes from :func:`gated_model` (the settings' regressor, ``min_class_samples`` and the fit cache).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from tcp.data.samples import Samples
from tcp.data.splits import Fold, inner_folds
from tcp.experiment.config import Settings
from tcp.experiment.samples import Features, fold_inputs
from tcp.gp.predictive import Prediction
from tcp.model import evaluation
from tcp.model.evaluation import OutOfFold
from tcp.model.gated import FitCache, GatedModel
from tcp.model.speed import SpeedInput

Array = npt.NDArray[Any]
Metrics = dict[str, Any]


@dataclass(frozen=True)
class Models:
    """How every GP of the experiment is made: one gated model (per-class GPs and the pooled one) per fit."""

    stages: dict[str, Any]
    min_class_samples: int
    fit_cache: FitCache | None
    speed_last: bool  # features.speed=true: the last input column is the speed

    @property
    def tnud_on(self) -> bool:
        return bool(self.stages["tnud"].enabled)

    def gated_model(self, gated: bool) -> GatedModel:
        return GatedModel(
            self.stages["regressor"], min_class_samples=self.min_class_samples, gated=gated, fit_cache=self.fit_cache
        )


@dataclass(frozen=True)
class CrossValidation:
    """The outer folds' out-of-fold predictions and metrics (``fold_logs``: (step, metrics) per fold)."""

    features: Features
    models: Models
    oof: OutOfFold
    fold_logs: list[tuple[int, Metrics]]
    fold_info: list[dict[str, Any]]  # per fold: step, repeat, fold, n_train, n_test, the class fallbacks
    counts: dict[str, int]  # summed over the folds: persistence.fallbacks
    descriptor_fits: list[dict[str, Any]]  # a trainable descriptor's fit report per fold
    last_model: GatedModel
    last_inputs: Samples | None  # a trainable descriptor: the last fold's inputs (the single split's)
    fit_cache_hits: int
    seconds: float


@dataclass(frozen=True)
class FinalFit:
    """The model that is saved: the single split's, or (k folds) one refitted on every sample."""

    cv: CrossValidation
    model: GatedModel
    inputs: Samples  # the samples it was fitted on, with their features
    descriptor_fit: dict[str, Any] | None  # a trainable descriptor's fit report
    speed: SpeedInput | None  # features.speed=true: the training speeds of the saved model
    fit_cache_hits: int  # of every fit, the folds' and this one's
    seconds: float


def models_of(f: Features) -> Models:
    """The GPs of the settings: the regressor factory, ``min_class_samples`` and the fit cache (unless
    ``cache_fits=false``)."""
    s: Settings = f.settings
    cache = FitCache(s.fit_cache_dir, s.regressor) if s.fit_cache_dir is not None else None
    return Models(stages=f.loaded.stages, min_class_samples=s.min_class_samples, fit_cache=cache, speed_last=s.speed)


def cross_validate(f: Features) -> CrossValidation:
    """Every outer fold: fit on its training rows, predict its test rows (models and baselines), score them,
    and (``split.validation_folds``) validate inside its training rows."""
    t0 = time.perf_counter()
    models = models_of(f)
    y, label = f.samples.y, f.label
    oof = OutOfFold()
    fold_logs: list[tuple[int, Metrics]] = []
    fold_info: list[dict[str, Any]] = []
    descriptor_fits: list[dict[str, Any]] = []
    counts = {"persistence.fallbacks": 0}
    hits, model, fitted = 0, None, None
    for fold in f.folds:
        X = f.inputs.X
        if f.trainable:  # fitted on this fold's training rows only, cached by them
            fitted, dfit = fold_inputs(f, fold.train)
            X = fitted.X
            descriptor_fits.append(dfit)
        model, preds, extra = fold_predictions(models, X, y, label, fold.train, fold.test, f.persistence, f.truth_X)
        hits += len(model.fit_cache_hits)
        for k, v in extra.items():
            counts[k] = counts.get(k, 0) + v
        rows = np.flatnonzero(fold.test)
        oof.add(fold.step, fold.repeat, rows, preds)
        fold_logs.append((fold.step, fold_metrics(f, models, X, fold, rows, preds)))
        fold_info.append(
            {
                "step": fold.step,
                "repeat": fold.repeat,
                "fold": fold.index,
                "n_train": int(fold.train.sum()),
                "n_test": int(fold.test.sum()),
                "fallbacks": dict(model.fallbacks),
            }
        )
    assert model is not None  # make_folds makes at least one fold
    return CrossValidation(
        features=f,
        models=models,
        oof=oof,
        fold_logs=fold_logs,
        fold_info=fold_info,
        counts=counts,
        descriptor_fits=descriptor_fits,
        last_model=model,
        last_inputs=fitted,
        fit_cache_hits=hits,
        seconds=time.perf_counter() - t0,
    )


def fold_metrics(
    f: Features, models: Models, X: Array, fold: Fold, rows: Array, preds: dict[str, Prediction]
) -> Metrics:
    """One outer fold's metrics: the models' on its test rows, the class counts, its inner validation."""
    y, label = f.samples.y, f.label
    fm: Metrics = evaluation.model_metrics(y[rows], label[rows], preds)
    fm.update(class_counts(fold.train, label, "n.train"))
    fm.update(class_counts(fold.test, label, "n.test"))
    fm.update(validation_metrics(models, f.samples, X, y, label, fold, f.settings.split))
    return fm


def final_fit(cv: CrossValidation) -> FinalFit:
    """The model that is saved: with one split the split's (already fitted); with k folds one fitted on every
    sample (a trainable descriptor refitted on every sample first)."""
    t0 = time.perf_counter()
    f, models = cv.features, cv.models
    inputs = cv.last_inputs if cv.last_inputs is not None else f.inputs
    descriptor_fit = cv.descriptor_fits[-1] if cv.descriptor_fits else None
    model, hits = cv.last_model, cv.fit_cache_hits
    if len(f.folds) > 1:
        if f.trainable:
            inputs, descriptor_fit = fold_inputs(f, np.ones(len(f.samples), dtype=bool))
        model = models.gated_model(gated=models.tnud_on).fit(inputs.X, f.samples.y, f.label)
        hits += len(model.fit_cache_hits)
    seconds = time.perf_counter() - t0
    speed = (
        SpeedInput.from_speeds(np.asarray(f.samples.speed)[final_training_rows(f.folds, len(f.samples))])
        if f.settings.speed
        else None
    )
    return FinalFit(
        cv=cv,
        model=model,
        inputs=inputs,
        descriptor_fit=descriptor_fit,
        speed=speed,
        fit_cache_hits=hits,
        seconds=seconds,
    )


def final_training_rows(folds: list[Fold], n: int) -> Array:
    """(n,) bool: the rows the saved model is fitted on (the single split's training rows; with k folds every row)."""
    rows: Array = folds[0].train if len(folds) == 1 else np.ones(n, dtype=bool)
    return rows


def reference_prediction(models: Models, truth_X: Array, y: Array, train: Array, test: Array) -> Prediction:
    """The truth-feature reference: the pooled GP of the experiment fitted on the simulator's record of what
    lies under the wheels (:attr:`tcp.data.samples.Samples.truth_X`; columns constant on the training rows
    are left out, except the speed: with ``features.speed=true`` the last column is the window speed, kept
    last, as the regressor takes it)."""
    Xt = np.asarray(truth_X, dtype=np.float64)
    keep = Xt[train].std(axis=0) > 0
    if models.speed_last:
        keep[-1] = True
    if not keep.any():
        raise RuntimeError("truth-feature reference: every truth feature is constant on the training rows")
    ref = models.gated_model(gated=False).fit(Xt[train][:, keep], y[train], np.zeros(int(train.sum()), bool))
    out: Prediction = ref.predict_pooled(Xt[test][:, keep])
    return out


def fold_predictions(
    models: Models,
    X: Array,
    y: Array,
    label: Array,
    train: Array,
    test: Array,
    persistence: Array | None = None,
    truth_X: Array | None = None,
    baselines: bool = True,
) -> tuple[GatedModel, dict[str, Prediction], dict[str, int]]:
    """Fit the models on the ``train`` rows and predict the ``test`` rows: (the fitted GatedModel, model name
    -> Prediction of the test rows in order, counts such as ``persistence.fallbacks``)."""
    tnud_on = models.tnud_on
    model = models.gated_model(gated=tnud_on).fit(X[train], y[train], label[train])
    preds = {}
    if tnud_on:
        preds["tnud"] = model.predict(X[test], label[test])
    preds["pooled"] = model.predict_pooled(X[test])
    extra = {}
    if baselines:
        preds["constant"] = evaluation.constant_prediction(y[train], int(test.sum()))
        if tnud_on:  # without TNUD every sample is in one class: the per-class constant is the constant
            preds["class_constant"] = evaluation.class_constant_prediction(y[train], label[train], label[test])
        if persistence is not None:
            preds["persistence"], extra["persistence.fallbacks"] = evaluation.persistence_prediction(
                persistence[test], y[train]
            )
        if truth_X is not None:
            preds["reference"] = reference_prediction(models, truth_X, y, train, test)
    return model, preds, extra


def validation_metrics(
    models: Models, samples: Samples, X: Array, y: Array, label: Array, outer: Fold, split: dict[str, Any]
) -> Metrics:
    """``val.<model>.<class>.<metric>`` of the GPs over the inner folds of one outer training set
    (``split.validation_folds``; empty without): what a setting is chosen on, never the outer test rows."""
    inner = inner_folds(samples.group, samples.run, samples.s, outer, split)
    if not inner:
        return {}
    oof = OutOfFold()
    for f in inner:
        _, preds, _ = fold_predictions(models, X, y, label, f.train, f.test, baselines=False)
        oof.add(f.step, 0, np.flatnonzero(f.test), preds)
    rows, _, _, preds = oof.pooled()
    out: Metrics = evaluation.model_metrics(y[rows], label[rows], preds, prefix="val.")
    return out


def class_counts(mask: Array, label: Array, prefix: str) -> dict[str, int]:
    return {
        f"{prefix}.all": int(mask.sum()),
        f"{prefix}.uniform": int((mask & ~label).sum()),
        f"{prefix}.non_uniform": int((mask & label).sum()),
    }
