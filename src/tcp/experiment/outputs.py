"""The experiment's last phase: :func:`record` writes what the run leaves behind into its output folder (the
model file, ``tables.txt``, ``predictions.csv``, the figures, ``report.json``) and logs it all to its MLflow
run (:class:`tcp.reporting.tracking.job.JobRun`; nothing with ``tracking.enabled=false``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tcp.core import contracts
from tcp.core.contracts import split_text
from tcp.core.io import write_csv
from tcp.data.featurecache import stage_key
from tcp.data.rosbag.config import shareable_options
from tcp.data.sources import fingerprint_runs, read_run
from tcp.data.splits import folds_digest
from tcp.experiment.scoring import Evaluation
from tcp.model.calibration import plot_reliability, prediction_reliability
from tcp.reporting import report
from tcp.reporting.figures import write_data_figures
from tcp.reporting.tracking.job import JobRun
from tcp.reporting.tracking.provenance import provenance

Metrics = dict[str, Any]


@dataclass(frozen=True)
class Record:
    """What the run wrote: its output folder, the figures (each an artifact) and the run's report."""

    out: Path
    figures: list[Path]  # prediction_vs_truth, reliability, texture_pca
    data_figures: list[Path]
    run_report: dict[str, Any]


def record(ev: Evaluation, out: Path, tr: JobRun) -> Record:
    """Write the run's files into ``out`` (created if need be), then log them and the metrics to ``tr``."""
    out.mkdir(parents=True, exist_ok=True)
    loaded = ev.cv.features.loaded
    data_figs = write_data_figures(
        loaded.run_paths,
        out / "data_figures",
        roi_stage=loaded.stages["roi"],
        window=loaded.settings.window,
        cache_key=stage_key(loaded.settings.stage_nodes["roi"]),
    )
    save_model(ev, out / "model.npz")
    (out / "tables.txt").write_text(ev.text + "\n")
    write_csv(out / "predictions.csv", predictions(ev))  # the out-of-fold predictions, also without tracking
    rec = Record(out=out, figures=figures(ev, out), data_figures=data_figs, run_report=run_report(ev))
    (out / "report.json").write_text(json.dumps(rec.run_report, indent=1, default=str))
    log_run(tr, ev, rec)
    return rec


def predictions(ev: Evaluation) -> dict[str, Any]:
    """``predictions.csv``: one row per out-of-fold prediction, the columns of
    :data:`tcp.core.contracts.PREDICTION_COLUMNS`, then the baselines the run has and ``y_repeat``."""
    samples, rows, main, pooled = ev.samples, ev.rows, ev.main, ev.preds["pooled"]
    values = (
        ev.repeat,
        ev.step,
        samples.run[rows],
        samples.frame_id[rows],
        samples.side[rows],
        samples.s[rows],
        np.asarray(samples.speed)[rows],
        samples.y[rows],
        ev.cv.features.label[rows],
        samples.truth_artifact[rows],
        samples.truth_terrain[rows],
        main.mean,
        main.std_y,
        main.std_f,
        pooled.mean,
        pooled.std_y,
    )
    table = dict(zip(contracts.PREDICTION_COLUMNS, values, strict=True))
    for name in contracts.BASELINES:
        if name in ev.preds:
            table[contracts.baseline_column(name)] = ev.preds[name].mean
    if ev.y_repeat is not None:
        table[contracts.Y_REPEAT_COLUMN] = ev.y_repeat[rows]
    return table


def model_meta(ev: Evaluation) -> dict[str, Any]:
    """The model file's metadata (:mod:`tcp.core.contracts`, ``META_*``): what ``tcp predict`` rebuilds the
    experiment's stages, camera and inputs from."""
    final, loaded = ev.final, ev.cv.features.loaded
    s = loaded.settings
    first_run = read_run(loaded.run_paths[0])
    meta = {
        contracts.META_STAGES: s.stage_nodes,
        contracts.META_REGRESSOR: s.regressor,
        contracts.META_TNUD_ENABLED: ev.tnud_enabled,
        contracts.META_CALIBRATION: first_run.calibration.to_dict(),
        contracts.META_ROBOT: first_run.robot.to_dict(),
        contracts.META_FEATURE_NAMES: list(final.inputs.feature_names),
        contracts.META_COMBINE: s.combine,
        contracts.META_PAIRING: dict(s.pairing),
    }
    if final.speed is not None:  # tcp predict then needs a planned speed, and flags one outside this range
        meta[contracts.META_SPEED] = {
            **final.speed.to_meta(),
            "regressor_speed_input": bool(s.regressor.get("speed_input")),
        }
    if s.bag is not None:  # how the training bags were read: tcp predict reads new bags the same way
        meta[contracts.META_BAG] = shareable_options(s.bag)  # no cache_dir / side_file of this machine
    return meta


def save_model(ev: Evaluation, path: Path) -> None:
    """The final model with its metadata (and a trainable descriptor's fitted state) in ``path``."""
    final, loaded = ev.final, ev.cv.features.loaded
    meta = model_meta(ev)
    if final.descriptor_fit is not None:  # tcp predict rebuilds the fitted descriptor from this state
        final.model.attach_descriptor(loaded.stages["descriptor"], loaded.settings.stage_nodes["descriptor"])
    final.model.save(path, meta=meta)


def figures(ev: Evaluation, out: Path) -> list[Path]:
    """The prediction, reliability and texture-PCA figures: ``prediction_vs_truth.png``, ``reliability.png``,
    ``texture_pca.png``."""
    f = ev.cv.features
    samples, s, tnud, main = f.samples, f.settings, f.loaded.tnud, ev.main
    yo, lo = samples.y[ev.rows], f.label[ev.rows]
    curves = {"TNUD-gated" if ev.tnud_enabled else "pooled": prediction_reliability(yo, main)}
    if ev.tnud_enabled:
        curves["no TNUD"] = prediction_reliability(yo, ev.preds["pooled"])
    reliability = plot_reliability(out / "reliability.png", curves)
    X_all = (
        ev.final.inputs.X[:, :-1] if s.speed else ev.final.inputs.X
    )  # the texture PCA: the descriptor's features only
    groups = samples.truth_terrain if samples.has_truth else np.where(f.label, "non-uniform (TNUD)", "uniform (TNUD)")
    descriptor = s.tags["stage.descriptor"]
    pca = report.plot_texture_pca(
        X_all,
        groups,
        out / "texture_pca.png",
        feature_label=f"{descriptor} features",
        title=f"PCA of the {descriptor} features, all samples (thesis Fig. 4.3)",
    )
    first = ev.repeat == 0  # one prediction per sample in the figure
    what = "out-of-fold, " if len(f.folds) > 1 else ""
    model = f"TNUD-gated GP, CD_gate={tnud.cd_gate}" if ev.tnud_enabled else "pooled GP"
    fig = report.plot_predictions(
        yo[first],
        main.mean[first],
        main.std_y[first],
        lo[first],
        out / "prediction_vs_truth.png",
        title=f"{model} ({what}{split_text(s.split, len(f.folds))})",
    )
    return [Path(fig), Path(reliability), Path(pca)]


def run_report(ev: Evaluation) -> dict[str, Any]:
    """``report.json``: the data's report (skipped frames, descriptor notes, cache, runs), the model's fallbacks,
    regressors, fit-cache hits and warnings, the folds, and a trainable descriptor's fit."""
    samples, model = ev.samples, ev.final.model
    out = {
        "skipped": samples.report["skipped"],
        "descriptor_notes": samples.report["notes"],
        "cache": samples.report["cache"],
        "runs": samples.report["runs"],
        "fallbacks": model.fallbacks,
        "regressors": model.info(),
        "fit_cache_hits": model.fit_cache_hits,
        "fit_warnings": ev.fit_warnings,
        "folds": ev.cv.fold_info,
    }
    if ev.final.descriptor_fit is not None:
        out["descriptor_fit"] = ev.final.descriptor_fit
    return out


def log_run(tr: JobRun, ev: Evaluation, rec: Record) -> None:
    """The run in MLflow: provenance and the folds' digest as tags, every metric (the folds' as a history),
    the GPs' numbers, and the files as artifacts (the model also as a pyfunc model)."""
    f = ev.cv.features
    tr.set_tags(
        {
            **provenance(fingerprint_runs(f.loaded.run_paths)),
            "split.folds_digest": folds_digest(f.folds, f.samples.group),
        }
    )
    tr.log_metrics({k: float(v) for k, v in ev.metrics.items()})
    for fold_step, fm in ev.cv.fold_logs:
        tr.log_metrics({f"fold.{k}": float(v) for k, v in fm.items()}, step=fold_step)
    tr.log_metrics(gp_metrics(ev.final.model.info()))
    tr.log_artifact(str(rec.out / "predictions.csv"))
    tr.log_dict(rec.run_report, "report.json")
    tr.log_text(ev.text, "tables.txt")
    for fig in rec.figures:
        tr.log_artifact(str(fig))
    for data_fig in rec.data_figures:
        tr.log_artifact(str(data_fig), artifact_path="data")
    tr.log_artifact(str(rec.out / "model.npz"))
    tr.log_pyfunc_model(rec.out / "model.npz")  # runs:/<run id>/model for `mlflow models serve` (tcp.online.serving)


def gp_metrics(model_info: dict[str, Any]) -> dict[str, float]:
    """The numeric entries of :meth:`tcp.model.GatedModel.info` as ``gp.<name>`` metrics (booleans as
    1.0 / 0.0: ``gp.pooled.converged``, ``gp.uniform.converged``, ...)."""
    return {f"gp.{k}": float(v) for k, v in model_info.items() if isinstance(v, (int, float))}
