"""One MLflow run per Hydra job (:class:`JobRun`): started with the job's tags and, in a tracked multirun, as a
child of the sweep's parent run; params, metrics (non-finite ones listed, not logged), tags, artifacts, tables
and the pyfunc model logged through it; ended FINISHED, FAILED or KILLED with the job. The job config's
``tracking`` section, and how a sweep's runs are linked: :mod:`tcp.reporting.tracking`."""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from omegaconf import DictConfig

from tcp.core.errors import ConfigError, JobRequeued
from tcp.core.jobplace import JobPlace
from tcp.core.uri import resolve_uri, tracking_settings
from tcp.reporting.tracking.params import (
    MAX_METRICS_PER_BATCH,
    MAX_TAG_VALUE_LENGTH,
    _to_plain,
    _truncate,
    flatten_config,
    sanitize_key,
)
from tcp.reporting.tracking.provenance import execution_tags
from tcp.reporting.tracking.store import _chunks, _client, _experiment_id, _log_params, _log_tags, _tracking_section
from tcp.reporting.tracking.sweep import JOB_NUM_TAG, PARENT_RUN_ID_FILE, SLURM_STATE_TAG, _read_parent_run_id

if TYPE_CHECKING:
    from mlflow import MlflowClient

log = logging.getLogger(__name__)

NONFINITE_TAG = "metrics.nonfinite"


class JobRun:
    """One MLflow run for one Hydra job; a context manager.

    Parameters
    ----------
    cfg : Mapping or DictConfig
        The job config; its ``tracking`` section (see the module docstring) says where to log.
    tags : dict, optional
        Tags set when the run starts.
    place : JobPlace, optional
        Where the job runs (default :meth:`JobPlace.here`): the default store lives under its launch folder,
        and a sweep job (``place.sweep``) becomes a child of its sweep's parent run.

    Notes
    -----
    In a Hydra multirun whose config has :class:`MlflowSweepCallback`, the run is a child of the
    sweep's parent run, named ``<parent name>/<job num>``. On leaving the ``with`` block the run
    ends FINISHED, or FAILED when an exception propagates (KILLED for ``KeyboardInterrupt``); a
    failing child also marks its parent FAILED, since hydra-core 1.3.8 then skips
    ``on_multirun_end``. With ``tracking.enabled: false`` every method does nothing.

    Examples
    --------
    >>> with JobRun(cfg) as run:                                    # doctest: +SKIP
    ...     run.log_params(flatten_config(cfg))
    ...     run.set_tags(provenance(fingerprint))
    ...     run.log_metrics({"rmse": 0.12})
    """

    def __init__(self, cfg: Mapping | DictConfig, tags: Mapping[str, Any] | None = None, place: JobPlace | None = None):
        self._cfg = cfg
        self._place = place or JobPlace.here()
        self.settings = tracking_settings(_tracking_section(cfg))
        self._start_tags = dict(tags or {})
        self._uri: str | None = None
        self._client: MlflowClient | None = None
        self._run_id: str | None = None
        self._parent_run_id: str | None = None
        self._experiment_id: str | None = None
        self._nonfinite: set[str] = set()

    # -- lifecycle ---------------------------------------------------------------------------------

    def __enter__(self) -> JobRun:
        if not self.settings.enabled:
            return self
        import mlflow

        self._uri = resolve_uri(_tracking_section(self._cfg), self._place.launch_dir)
        mlflow.set_tracking_uri(self._uri)
        self._client = _client(self._uri)

        tags = {**execution_tags(), **{key: str(value) for key, value in self._start_tags.items()}}
        run_name = self.settings.run_name
        sweep_job = self._place.sweep
        parent = None
        if sweep_job is not None:
            sweep_dir, job_num, override_dirname = sweep_job
            self._parent_run_id = _read_parent_run_id(sweep_dir)
            tags.setdefault(JOB_NUM_TAG, job_num)
            if override_dirname:
                tags.setdefault("tcp.job.overrides", override_dirname)
            if self._parent_run_id is None:
                log.warning(
                    "Hydra multirun without a parent run (no %s in %s): add "
                    "hydra.callbacks.mlflow._target_=tcp.reporting.tracking.sweep.MlflowSweepCallback to group "
                    "the jobs' runs",
                    PARENT_RUN_ID_FILE,
                    sweep_dir,
                )
            else:
                parent = self._get_parent(sweep_dir, self._parent_run_id)
                run_name = f"{parent.info.run_name}/{job_num}" if job_num else (override_dirname or None)

        if parent is not None:  # a child lives in its parent's experiment
            self._experiment_id = parent.info.experiment_id
        else:
            self._experiment_id = _experiment_id(self._client, self._uri, self.settings.experiment)
        mlflow.set_experiment(experiment_id=self._experiment_id)

        active = mlflow.active_run()
        run = mlflow.start_run(
            experiment_id=self._experiment_id,
            run_name=run_name,
            parent_run_id=self._parent_run_id,
            nested=active is not None,
            tags={sanitize_key(k): _truncate(v, MAX_TAG_VALUE_LENGTH) for k, v in tags.items()},
        )
        self._run_id = run.info.run_id
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if self._run_id is None:
            return False
        import mlflow

        requeued = exc_type is not None and issubclass(exc_type, JobRequeued)
        if exc_type is None:
            status = "FINISHED"
        elif requeued or issubclass(exc_type, KeyboardInterrupt):
            status = "KILLED"
        else:
            status = "FAILED"
        if requeued:  # this attempt ends; the scheduler runs the job again, which logs a run of its own
            try:
                self._mlflow().set_tag(self._run_id, SLURM_STATE_TAG, "REQUEUED")
            except Exception:
                log.exception("could not tag run %s REQUEUED", self._run_id)
        try:
            active = mlflow.active_run()
            if active is not None and active.info.run_id == self._run_id:
                mlflow.end_run(status=status)
            else:
                self._mlflow().set_terminated(self._run_id, status)
        finally:
            if status != "FINISHED" and not requeued and self._parent_run_id is not None:
                try:
                    self._mlflow().set_terminated(self._parent_run_id, "FAILED")
                except Exception:  # never hide the job's own exception
                    log.exception("could not mark parent run %s FAILED", self._parent_run_id)
        return False

    def _mlflow(self) -> MlflowClient:
        """The tracking server's client: set when the job's run starts (:meth:`__enter__`)."""
        assert self._client is not None, "the tracking client is made when the job's run starts"
        return self._client

    def _get_parent(self, sweep_dir: Path, parent_run_id: str):
        from mlflow.exceptions import MlflowException

        try:
            return self._mlflow().get_run(parent_run_id)
        except MlflowException as err:
            raise ConfigError(
                f"{sweep_dir / PARENT_RUN_ID_FILE}: parent run {self._parent_run_id} is not in "
                f"{self._uri}; the sweep and its jobs must share tracking.uri ({err.message})"
            ) from err

    # -- properties --------------------------------------------------------------------------------

    @property
    def run_id(self) -> str | None:
        """The run's id; None before ``__enter__`` or when tracking is disabled."""
        return self._run_id

    @property
    def parent_run_id(self) -> str | None:
        """The sweep's parent run id, or None outside a tracked multirun."""
        return self._parent_run_id

    @property
    def experiment_id(self) -> str | None:
        return self._experiment_id

    @property
    def active(self) -> bool:
        """True while there is a run to log to."""
        return self._run_id is not None

    # -- logging -----------------------------------------------------------------------------------

    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log params (values as strings, cut to 6000 characters), in batches of 100."""
        if self._run_id is not None:  # active
            _log_params(self._mlflow(), self._run_id, params)

    def log_config(self, cfg: Mapping | DictConfig) -> None:
        """Log a config as flattened params (:func:`flatten_config`) and as ``config.yaml``."""
        if self._run_id is None:  # not active
            return
        self.log_params(flatten_config(cfg))
        plain = _to_plain(cfg)
        if isinstance(plain, Mapping):
            plain = {key: value for key, value in plain.items() if key != "hydra"}
        self.log_dict(plain, "config.yaml")

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Set tags (values as strings, cut to 8000 characters), in batches of 100."""
        if self._run_id is not None:  # active
            _log_tags(self._mlflow(), self._run_id, tags)

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log metrics; NaN and infinite values are skipped and their names listed in the tag
        ``metrics.nonfinite``."""
        if self._run_id is None:  # not active
            return
        from mlflow.entities import Metric

        timestamp = int(time.time() * 1000)
        items = []
        for key, value in metrics.items():
            key = sanitize_key(key)
            value = float(value)
            if not math.isfinite(value):
                self._nonfinite.add(key)
                continue
            items.append(Metric(key, value, timestamp, step or 0))
        for chunk in _chunks(items, MAX_METRICS_PER_BATCH):
            self._mlflow().log_batch(self._run_id, metrics=chunk)
        if self._nonfinite:
            self.set_tags({NONFINITE_TAG: ",".join(sorted(self._nonfinite))})

    def log_dict(self, obj: Any, artifact_file: str) -> None:
        """Log a mapping or list as YAML (``.yaml``/``.yml``) or JSON (otherwise)."""
        if self._run_id is not None:  # active
            self._mlflow().log_dict(self._run_id, _to_plain(obj), artifact_file)

    def log_text(self, text: str, artifact_file: str) -> None:
        if self._run_id is not None:  # active
            self._mlflow().log_text(self._run_id, text, artifact_file)

    def log_artifact(self, path: str | os.PathLike, artifact_path: str | None = None) -> None:
        """Log a local file or folder under ``artifact_path`` (the run's artifact root if None)."""
        if self._run_id is not None:  # active
            self._mlflow().log_artifact(self._run_id, os.fspath(path), artifact_path)

    def log_pyfunc_model(self, model_npz: str | os.PathLike, name: str = "model"):
        """Log a ``model.npz`` as the MLflow pyfunc model ``runs:/<run id>/<name>``, which
        ``mlflow models serve`` serves and ``mlflow.pyfunc.load_model`` loads (see
        :mod:`tcp.online.serving`). Returns its ``ModelInfo``; None, logging nothing, when tracking is
        disabled."""
        if self._run_id is None:  # not active
            return None
        from tcp.online.serving import log_pyfunc_model  # deferred: it imports MLflow's pyfunc flavour and pandas

        return log_pyfunc_model(model_npz, run_id=self._run_id, name=name)

    def log_table(self, table: Any, artifact_file: str) -> None:
        """Log a table, a pandas DataFrame or a mapping of equal-length columns, as CSV."""
        if self._run_id is None:  # not active
            return
        import pandas as pd

        if isinstance(table, pd.DataFrame):
            frame = table
        elif isinstance(table, Mapping):
            frame = pd.DataFrame(dict(table))
        else:
            raise TypeError(
                f"log_table({artifact_file!r}): expected a pandas DataFrame or a mapping of "
                f"columns, got {type(table).__name__}"
            )
        self._mlflow().log_text(self._run_id, frame.to_csv(index=False), artifact_file)
