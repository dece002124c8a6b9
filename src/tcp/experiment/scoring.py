"""The experiment's scores: :func:`evaluate` pools the outer folds' predictions, scores every model with its
block-bootstrap interval, summarises the folds, checks TNUD against the simulator's truth, and writes the
tables the run prints (:func:`tables`)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from tcp.core.contracts import is_primary, objective_key, split_text
from tcp.data.samples import Samples
from tcp.experiment.fit import CrossValidation, FinalFit
from tcp.gp.predictive import SPEED_SD_MIN, Prediction
from tcp.model import evaluation
from tcp.model.intervals import BlockBootstrap, nadeau_bengio_interval
from tcp.model.speed import SpeedInput
from tcp.reporting import report
from tcp.stages.tnud import tnud_labels

Array = npt.NDArray[Any]
Metrics = dict[str, Any]

# split=by_run: the Nadeau-Bengio interval over the runs' fold values is reported from this many folds on
MIN_RUNS_FOR_RUN_INTERVAL = 10


@dataclass(frozen=True)
class Evaluation:
    """The pooled out-of-fold predictions (``rows`` of the samples, their fold ``step`` and ``repeat``), every
    metric of the run, and its tables."""

    final: FinalFit
    rows: Array
    step: Array
    repeat: Array
    preds: dict[str, Prediction]  # model name -> its predictions of the rows
    y_repeat: Array | None  # the repeated measurement of the cost, where the data has one (all samples)
    detection: list[dict[str, float]]  # TNUD against the simulator's truth, per report_cd_gates gate
    metrics: Metrics
    objective: str  # the metric the run returns (tcp.core.contracts.objective_key)
    fit_warnings: list[str]
    text: str  # the tables the run prints (tables.txt)

    @property
    def cv(self) -> CrossValidation:
        return self.final.cv

    @property
    def samples(self) -> Samples:
        return self.final.cv.features.samples

    @property
    def main(self) -> Prediction:
        """The run's model's predictions: the TNUD-gated GP's, or the pooled GP's for ``tnud=none``."""
        return self.preds["tnud"] if self.tnud_enabled else self.preds["pooled"]

    @property
    def tnud_enabled(self) -> bool:
        return bool(self.final.cv.features.loaded.tnud.enabled)


def evaluate(final: FinalFit) -> Evaluation:
    """Every metric of the run (with ``time.<phase>_s`` of each phase) and its tables."""
    t0 = time.perf_counter()
    cv = final.cv
    f = cv.features
    tnud = f.loaded.tnud
    rows, step, repeat, preds = cv.oof.pooled()
    samples = f.samples
    y_repeat = samples.y_repeat if samples.y_repeat is not None and np.isfinite(samples.y_repeat).any() else None
    objective = objective_key(bool(tnud.enabled))
    metrics = scores(cv, rows, repeat, preds, y_repeat)
    metrics.update(fold_summaries(cv, objective))
    detection = tnud_detection(samples, tnud, list(f.settings.report_cd_gates))
    for r in detection:
        metrics[f"detection.cd{r['cd_gate']:.2f}.precision"] = r["precision"]
        metrics[f"detection.cd{r['cd_gate']:.2f}.recall"] = r["recall"]
    timings = {
        "data": f.loaded.seconds,
        "samples": f.seconds,
        "folds": cv.seconds,
        "final_fit": final.seconds,
        "evaluate": time.perf_counter() - t0,
    }
    metrics.update({f"time.{k}_s": v for k, v in timings.items()})
    metrics["fit_cache.hits"] = final.fit_cache_hits
    if final.speed is not None:
        metrics["speed.train_min"], metrics["speed.train_max"] = final.speed.low, final.speed.high
    if final.descriptor_fit is not None:
        metrics.update(descriptor_fit_metrics(final.descriptor_fit))
    fit_warnings = list(report.fit_warnings(final.model.info()))
    text = tables(final, metrics, detection, fit_warnings)
    return Evaluation(
        final=final,
        rows=rows,
        step=step,
        repeat=repeat,
        preds=preds,
        y_repeat=y_repeat,
        detection=detection,
        metrics=metrics,
        objective=objective,
        fit_warnings=fit_warnings,
        text=text,
    )


def scores(
    cv: CrossValidation, rows: Array, repeat: Array, preds: dict[str, Prediction], y_repeat: Array | None
) -> Metrics:
    """Every model's metrics over the pooled out-of-fold rows, with their block-bootstrap intervals (per sample
    and per frame)."""
    f = cv.features
    samples, boot_args = f.samples, f.settings.intervals.as_dict()
    yo, lo = samples.y[rows], f.label[rows]
    boot = BlockBootstrap.from_rows(samples.run[rows], samples.s[rows], **boot_args)
    metrics: Metrics = evaluation.model_metrics(yo, lo, preds)
    metrics.update(evaluation.interval_metrics(yo, lo, preds, boot, None if y_repeat is None else y_repeat[rows]))
    gps: dict[str, Prediction] = {k: preds[k] for k in ("tnud", "pooled") if k in preds}
    metrics.update(
        evaluation.per_frame_metrics(
            yo, gps, samples.group[rows], repeat, samples.run[rows], samples.s[rows], boot_args
        )
    )
    return metrics


def fold_summaries(cv: CrossValidation, objective: str) -> Metrics:
    """The folds in numbers: mean training and summed test counts per class, the objective's mean over the
    folds with its Nadeau-Bengio interval (from enough runs for ``split=by_run``), the validation metrics'
    means, the split's size, and the summed counts (``persistence.fallbacks``)."""
    split, logs, info = cv.features.settings.split, cv.fold_logs, cv.fold_info
    out: Metrics = {}
    for cls in ("all", "uniform", "non_uniform"):
        out[f"n.train.{cls}"] = float(np.mean([fm[f"n.train.{cls}"] for _, fm in logs]))
        out[f"n.test.{cls}"] = int(sum(fm[f"n.test.{cls}"] for _, fm in logs))
    # an interval over runs (the by_run folds) needs enough of them to estimate their spread
    if split["kind"] != "by_run" or len(cv.features.folds) >= MIN_RUNS_FOR_RUN_INTERVAL:
        out.update(
            fold_summary(
                [fm.get(objective, np.nan) for _, fm in logs],
                float(np.mean([i["n_test"] for i in info])),
                float(np.mean([i["n_train"] for i in info])),
                cv.features.settings.intervals.level,
                objective,
            )
        )
    for k in sorted({k for _, fm in logs for k in fm if k.startswith("val.")}):
        out[k] = float(np.nanmean([fm.get(k, np.nan) for _, fm in logs]))
    out["split.folds_total"] = len(cv.features.folds)
    out["split.repeats"] = int(split.get("repeats", 1))
    out.update(cv.counts)
    return out


def fold_summary(values: list[float], n_test: float, n_train: float, level: float, key: str) -> Metrics:
    """The mean of the J fold values of ``key`` with its Nadeau-Bengio interval (J >= 2)."""
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size < 2:
        return {}
    mean, lo, hi = nadeau_bengio_interval(v, n_test, n_train, level)
    lo_name, hi_name = evaluation.ci_names(level)
    return {f"{key}.folds_mean": mean, f"{key}.folds_nb_{lo_name}": lo, f"{key}.folds_nb_{hi_name}": hi}


def tnud_detection(samples: Samples, tnud_stage: Any, cd_gates: list[float]) -> list[dict[str, float]]:
    """TNUD precision/recall against the simulator's artifact ground truth for each CD gate (SPEC §8)."""
    if not samples.has_truth or not tnud_stage.enabled:
        return []
    truth = samples.truth_artifact
    rows = []
    side = np.where(samples.side < 0, 0, samples.side)
    for g in cd_gates:
        lab = tnud_labels(samples.top_cd, samples.roi_pixels, g, tnud_stage.pixel_gate, tnud_stage.scope)
        pred = lab[np.arange(len(samples)), side]
        tp = int((pred & truth).sum())
        rows.append(
            {
                "cd_gate": float(g),
                "non_uniform_fraction": float(pred.mean()) if pred.size else float("nan"),
                "precision": tp / pred.sum() if pred.sum() else float("nan"),
                "recall": tp / truth.sum() if truth.sum() else float("nan"),
            }
        )
    return rows


def descriptor_fit_metrics(fit: dict[str, Any]) -> Metrics:
    """``descriptor.<what>``: a trainable descriptor's fit in numbers (time, cache hit, epochs, ...)."""
    info = fit.get("fit") or {}
    out = {"descriptor.fit_s": fit["time_s"], "descriptor.cache_hit": float(fit["cache"] == "hit")}
    for k in ("fit_time_s", "epochs", "best_epoch", "best_val_loss", "n_fit", "n_val", "threads"):
        if isinstance(info.get(k), (int, float)) and not isinstance(info.get(k), bool):
            out[f"descriptor.{k}"] = float(info[k])
    return out


# ---- the printed tables -------------------------------------------------------------------------------------------


def tables(final: FinalFit, metrics: Metrics, detection: list[dict[str, float]], fit_warnings: list[str]) -> str:
    """The run's tables (thesis Tables 4.1 and 4.3, intervals, calibration, TNUD detection) and the lines
    that qualify them: skipped frames, class fallbacks, fit warnings, the descriptor's fit, the speed input."""
    f = final.cv.features
    s, tnud, samples = f.settings, f.loaded.tnud, f.samples
    text: str = report.evaluation_tables(
        metrics,
        tnud.cd_gate,
        bool(tnud.enabled),
        split_text(s.split, len(f.folds)),
        primary=is_primary(s.split["kind"], bool(tnud.enabled)),
        simulated=bool(samples.has_truth),
        level=s.intervals.level,
        block_length=s.intervals.block_length,
    )
    if detection:
        text += "\n\n" + report.tnud_detection_table(detection)
    skipped = samples.report["skipped"]
    text += f"\n\nframes skipped: {sum(skipped.values())} {dict(skipped) if skipped else ''}"
    if final.model.fallbacks:
        text += f"\nclass fallbacks to the pooled GP: {final.model.fallbacks}"
    for line in fit_warnings:
        text += "\n" + line
    if final.descriptor_fit is not None:
        text += "\n" + descriptor_fit_line(f.loaded.stages["descriptor"], final.descriptor_fit)
    if final.speed is not None:
        text += "\n" + speed_line(final.speed, s.regressor, final.model.info())
    return text


def descriptor_fit_line(descriptor: Any, fit: dict[str, Any]) -> str:
    """One line for the report: what training the descriptor cost (or that the cache had it)."""
    info = fit.get("fit") or {}
    name = type(descriptor).__name__
    where = "from the trained-feature cache (fitted earlier: " if fit["cache"] == "hit" else "("
    parts = []
    if info.get("cross_fit"):
        parts.append(
            f"cross-fitted: {int(info['cross_fit'])} networks, each without one fold of the training frames; "
            "per network"
        )
    if "n_fit" in info:
        parts.append(f"{info['n_fit']} training patches + {info.get('n_val', 0)} held out for early stopping")
    if "epochs" in info:
        parts.append(f"{info['epochs']} epochs, best {info.get('best_epoch')}")
    if "fit_time_s" in info:
        parts.append(f"{info['fit_time_s']:.1f} s training on {info.get('threads', '?')} thread(s)")
    return f"descriptor {name} fitted on the training split {where}{', '.join(parts)}); {fit['time_s']:.1f} s here"


def speed_line(record: SpeedInput, regressor: dict[str, Any], info: dict[str, Any] | None = None) -> str:
    """One line for the report: the speed input, its training range, and how the regressor takes it; where
    the saved model's ``info()`` says its GPs took the training speeds as one speed
    (:data:`tcp.gp.predictive.SPEED_SD_MIN`), a second line says so."""
    name = str(regressor.get("_target_", "")).rsplit(".", 1)[-1]
    how = (
        "speed_input=True"
        if regressor.get("speed_input")
        else "no speed_input option: speed is one more column of its kernel"
    )
    line = (
        f"speed input (features.speed=true): the last feature column is the window speed, {record.low:.4f}-"
        f"{record.high:.4f} m/s on the {record.n} training samples of the saved model; regressor {name}: {how}"
    )
    if any(k.endswith(".speed_one_speed") and v for k, v in (info or {}).items()):
        line += (
            f"\n  the training speeds' sd is below {SPEED_SD_MIN} m/s: the GPs take them as one speed, so the "
            "cost at any other speed is the prior slope's guess (flagged as speed_extrapolation)"
        )
    return line
