"""The Hydra tasks: :func:`run` (``tcp train``: one experiment) and :func:`prepare` (``tcp prepare``: the
per-run feature cache, for a share of the runs; fits nothing).

An experiment is a short sequence of phases, each a function of the previous phase's frozen result:

====================  =========================================  ==============================================
phase                 function                                   result
====================  =========================================  ==============================================
settings              :func:`tcp.experiment.config.settings`     the config checked and typed, once
load                  :func:`tcp.experiment.samples.load`        the stages and the run logs
features              :func:`tcp.experiment.samples.features`    the samples, their folds, the models' inputs
cross-validation      :func:`tcp.experiment.fit.cross_validate`  per outer fold: models, baselines, metrics
final fit             :func:`tcp.experiment.fit.final_fit`       the model that is saved
evaluate              :func:`tcp.experiment.scoring.evaluate`   every metric with its interval, the tables
record                :func:`tcp.experiment.outputs.record`       the files of the run, logged to MLflow
====================  =========================================  ==============================================

Below :func:`tcp.experiment.config.settings` nothing reads the config or Hydra: where the job runs (its launch
and output folders, its sweep job) comes in as a :class:`tcp.core.jobplace.JobPlace`, read from Hydra by the
command line (:func:`tcp.cli.hydra_place.hydra_place`); without one (a call from Python) the job runs here,
writing into a fresh ``outputs/runs/<time>``.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from omegaconf import DictConfig

from tcp.core.contracts import split_text
from tcp.core.jobplace import JobPlace
from tcp.experiment.config import (
    STAGE_KINDS,
    Settings,
    build_stages,
    check_config,
    check_features,
    check_prepare,
    container,
    regressor_node,
    settings,
    takes_speed_input,
)
from tcp.experiment.fit import cross_validate, final_fit, final_training_rows
from tcp.experiment.outputs import gp_metrics, record
from tcp.experiment.prepare_job import prepare_cache, prepare_line, prepare_summary
from tcp.experiment.samples import features, load, with_speed
from tcp.experiment.scoring import Evaluation, evaluate, speed_line, tnud_detection
from tcp.model.evaluation import class_metrics
from tcp.reporting.tracking.job import JobRun
from tcp.reporting.tracking.params import flatten_config

__all__ = [
    "run",
    "search_trial",
    "prepare",
    "experiment",
    # the names tcp.experiment had as one module, for the code that imports them from here
    "STAGE_KINDS",
    "build_stages",
    "check_config",
    "check_features",
    "check_prepare",
    "class_metrics",
    "container",
    "final_training_rows",
    "gp_metrics",
    "prepare_line",
    "prepare_summary",
    "regressor_node",
    "speed_line",
    "split_text",
    "takes_speed_input",
    "tnud_detection",
    "with_speed",
]


def run(cfg: DictConfig, place: JobPlace | None = None) -> float:
    """Run one experiment; returns its objective (:func:`tcp.core.contracts.objective_key`): the TNUD-gated
    RMSE over all out-of-fold samples (the pooled one for ``tnud=none``): the test split's with
    ``split.folds=1``, the pooled k folds' otherwise.

    The config is checked first (:func:`tcp.experiment.config.settings`: a bad value fails at once, before any
    MLflow run or data); then the MLflow run opens, so a job that fails anywhere later is recorded FAILED (and
    so is its sweep's parent). ``place``: where the job runs (:meth:`JobPlace.here` when not given).
    """
    ev, _ = _run(cfg, place)
    return float(ev.metrics.get(ev.objective, float("nan")))


def search_trial(cfg: DictConfig, place: JobPlace | None = None) -> dict[str, Any]:
    """Run one experiment as a trial of a search (``hydra/sweeper=optuna``); returns what the search reads:

    ``validation``, the inner-validation objective ``val.<objective>`` (the pooled inner folds of the outer
    training rows: what the study minimises; never a test row), and under ``test`` the outer test rows' objective
    with its interval (``metric``, ``value``, ``low``, ``high``, ``level``), which the search reads only from the
    refit of its best setting; ``run_id``, the job's MLflow run (None without tracking).
    """
    from tcp.model.evaluation import ci_names  # deferred: torch and GPyTorch, imported when an evaluation runs

    ev, run_id = _run(cfg, place)
    level = ev.final.cv.features.settings.intervals.level
    low, high = ci_names(level)
    m, key = ev.metrics, ev.objective
    test = {
        "metric": key,
        "value": m.get(key),
        "low": m.get(f"{key}.{low}"),
        "high": m.get(f"{key}.{high}"),
        "level": level,
    }
    return {"objective": f"val.{key}", "validation": m.get(f"val.{key}"), "test": test, "run_id": run_id}


def _run(cfg: DictConfig, place: JobPlace | None) -> tuple[Evaluation, str | None]:
    s = settings(cfg)  # before the MLflow run and any data: a bad value is one line naming its key
    place = place or JobPlace.here()
    with JobRun({"tracking": asdict(s.tracking)}, tags=s.tags, place=place) as tr:
        ev = experiment(s, place, tr)
        run_id = tr.run_id
    return ev, run_id


def experiment(s: Settings, place: JobPlace, tr: JobRun) -> Evaluation:
    """The phases of one experiment, in order, logged to ``tr``; returns their :class:`Evaluation`."""
    tr.log_params(flatten_config(s.logged))
    tr.log_dict(s.logged, "config.yaml")
    loaded = load(s)
    sampled = features(loaded)
    cv = cross_validate(sampled)
    final = final_fit(cv)
    ev = evaluate(final)
    print(ev.text, flush=True)
    record(ev, place.output(), tr)
    return ev


def prepare(cfg: DictConfig, place: JobPlace | None = None) -> dict[str, Any]:
    """``tcp prepare``'s job: fill the per-run feature cache that ``tcp train`` with the same config reads,
    for this job's share of the run logs, fitting nothing (:func:`tcp.experiment.prepare_job.prepare_cache`).

    The config is checked as :func:`run` checks it (with ``prepare``). Nothing is logged to MLflow (no model,
    no metric: ``tcp prepare`` runs with ``tracking.enabled=false``). ``place``: where the job runs
    (:meth:`JobPlace.here` when not given); its output folder gets ``prepare.json``.

    Returns
    -------
    dict
        :func:`tcp.experiment.prepare_job.prepare_summary`.
    """
    return prepare_cache(settings(cfg), place or JobPlace.here())
