"""The MLflow store a run logs to: the job config's ``tracking`` section, the client, the experiment (created with
its artifacts beside a local SQLite store), and params and tags written in MLflow's batch sizes."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

from omegaconf import DictConfig

from tcp.core.errors import ConfigError
from tcp.core.uri import sqlite_path
from tcp.reporting.tracking.params import (
    MAX_PARAM_VALUE_LENGTH,
    MAX_PARAMS_TAGS_PER_BATCH,
    MAX_TAG_VALUE_LENGTH,
    _truncate,
    sanitize_key,
)


def _tracking_section(cfg: Mapping | None) -> Mapping | None:
    if cfg is None:
        return None
    if isinstance(cfg, DictConfig):
        return cfg.get("tracking", None)
    if isinstance(cfg, Mapping):
        return cfg.get("tracking")
    raise ConfigError(f"expected the job config as a mapping, got {type(cfg).__name__}")


def _chunks(items: list, size: int) -> Iterator[list]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def _client(uri: str):
    from mlflow import MlflowClient

    return MlflowClient(tracking_uri=uri)


def _experiment_id(client, uri: str, name: str) -> str:
    """Id of experiment ``name``, created (artifacts beside a local SQLite store) if missing."""
    from mlflow.entities import LifecycleStage
    from mlflow.exceptions import MlflowException

    experiment = client.get_experiment_by_name(name)
    if experiment is None:
        db = sqlite_path(uri)
        location = None
        if db is not None:
            location = (db.resolve().parent / "mlartifacts" / sanitize_key(name).replace("/", "_")).as_uri()
        try:
            return client.create_experiment(name, artifact_location=location)
        except MlflowException:  # created meanwhile by a parallel job
            experiment = client.get_experiment_by_name(name)
            if experiment is None:
                raise
    if experiment.lifecycle_stage == LifecycleStage.DELETED:
        raise ConfigError(
            f"tracking.experiment: experiment {name!r} is deleted in {uri}; restore it "
            "(`mlflow experiments restore`) or choose another name"
        )
    return experiment.experiment_id


def _log_tags(client, run_id: str, tags: Mapping[str, Any]) -> None:
    from mlflow.entities import RunTag

    items = [RunTag(sanitize_key(k), _truncate(v, MAX_TAG_VALUE_LENGTH)) for k, v in tags.items()]
    for chunk in _chunks(items, MAX_PARAMS_TAGS_PER_BATCH):
        client.log_batch(run_id, tags=chunk)


def _log_params(client, run_id: str, params: Mapping[str, Any]) -> None:
    from mlflow.entities import Param

    items = [Param(sanitize_key(k), _truncate(v, MAX_PARAM_VALUE_LENGTH)) for k, v in params.items()]
    for chunk in _chunks(items, MAX_PARAMS_TAGS_PER_BATCH):
        client.log_batch(run_id, params=chunk)
