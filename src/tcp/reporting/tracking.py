"""MLflow tracking: one parent run per Hydra sweep, one child run per job, provenance on every run.

Configuration lives under the job config's ``tracking`` key::

    tracking:
      enabled: true          # false turns every JobRun method into a no-op
      uri: null              # null -> sqlite:///<absolute CWD>/outputs/mlflow.db
      experiment: tcp
      run_name: null         # null -> MLflow's generated name (single run) or <parent>/<job num>

How a sweep is linked (MLflow 3, hydra-core 1.3.8):

* :class:`MlflowSweepCallback`
  (``hydra.callbacks.mlflow._target_: tcp.reporting.tracking.MlflowSweepCallback``) creates the parent run
  in the sweep's controller process through ``MlflowClient.create_run`` -- so the parent is never
  on the fluent API's active-run stack -- writes its id to
  ``<hydra.sweep.dir>/mlflow_parent_run_id`` (temp file, then ``os.replace``) and exports
  ``TCP_MLFLOW_PARENT_RUN_ID`` in the controller.
* :class:`JobRun`, told it is a sweep job (``place``: :class:`tcp.core.jobplace.JobPlace`, which the Hydra
  app reads from Hydra: :func:`tcp.cli.hydra_place.hydra_place`), reads the id from that file
  (falling back to the environment variable) and starts its run with ``parent_run_id=``, which sets
  the ``mlflow.parentRunId`` tag. ``MLFLOW_RUN_ID`` is never set: MLflow would *resume* that run.
* hydra-core 1.3.8 skips ``on_multirun_end`` when a job fails, so a failing JobRun marks the parent
  FAILED itself, and the callback registers an ``atexit`` safety net that marks a still-RUNNING
  parent FAILED when the controller exits.

Runs of a local SQLite store keep their artifacts beside the database (``<db dir>/mlartifacts/``)
rather than in MLflow's default ``./mlruns`` of whatever the working directory happens to be.
"""

from __future__ import annotations

import atexit
import logging
import math
import os
import platform
import re
import subprocess
import time
from collections.abc import Iterable, Iterator, Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, ListConfig, OmegaConf

import tcp
from tcp.core.errors import ConfigError
from tcp.core.parallel import allocated_cpus, available_cores, thread_counts
from tcp.core.jobplace import JobPlace
from tcp.core.uri import resolve_uri, sqlite_path, tracking_settings

log = logging.getLogger(__name__)

PARENT_RUN_ID_FILE = "mlflow_parent_run_id"
"""Name of the file, in the sweep directory, that carries the parent run id to the jobs."""

PARENT_RUN_ID_ENV = "TCP_MLFLOW_PARENT_RUN_ID"
"""Environment variable carrying the parent run id inside the sweep's controller process."""

# MLflow's limits (mlflow.utils.validation, MLflow 3.18).
MAX_PARAM_VALUE_LENGTH = 6000
MAX_TAG_VALUE_LENGTH = 8000
MAX_KEY_LENGTH = 250
MAX_PARAMS_TAGS_PER_BATCH = 100
MAX_METRICS_PER_BATCH = 1000

NONFINITE_TAG = "metrics.nonfinite"
SWEEP_TAG = "tcp.sweep"
JOB_NUM_TAG = "tcp.job.num"
SLURM_JOB_TAG = "tcp.slurm.job_id"
SLURM_STATE_TAG = "tcp.slurm_state"
"""Set on a child run that the launching process closed FAILED after its SLURM job ended without closing it."""
SLURM_CANCELLED_PENDING_TAG = "tcp.slurm_cancelled_pending"
"""Set on a parent run: the jobs (``<job num>:<SLURM job>``) that ended before they started a run."""
PARENT_RUN_ID_TAG = "mlflow.parentRunId"

_INVALID_KEY_CHARS = re.compile(r"[^/\w.\- :]")
_GIT_TIMEOUT_S = 5.0
_VERSION_PACKAGES = {
    "version.tcp": ("tcp",),
    "version.torch": ("torch",),
    "version.gpytorch": ("gpytorch",),
    "version.numpy": ("numpy",),
    "version.opencv": (
        "opencv-python-headless",
        "opencv-python",
        "opencv-contrib-python-headless",
        "opencv-contrib-python",
    ),
    "version.mlflow": ("mlflow",),
}


# --------------------------------------------------------------------------------------------------
# configuration


def _tracking_section(cfg: Mapping | None) -> Mapping | None:
    if cfg is None:
        return None
    if isinstance(cfg, DictConfig):
        return cfg.get("tracking", None)
    if isinstance(cfg, Mapping):
        return cfg.get("tracking")
    raise ConfigError(f"expected the job config as a mapping, got {type(cfg).__name__}")





# --------------------------------------------------------------------------------------------------
# params and provenance


def sanitize_key(key: str) -> str:
    """A param/metric/tag key MLflow accepts: characters outside ``[/\\w.\\- :]`` become ``_``;
    at most 250 characters."""
    key = _INVALID_KEY_CHARS.sub("_", str(key))
    return key[:MAX_KEY_LENGTH] or "_"


def _truncate(value: Any, limit: int) -> str:
    text = str(value)
    return text if len(text) <= limit else text[:limit]


def _flatten(node: Any, prefix: str, out: dict[str, str]) -> None:
    if isinstance(node, Mapping) and node:
        for key, value in node.items():
            _flatten(value, f"{prefix}.{key}" if prefix else str(key), out)
        return
    key = sanitize_key(prefix)
    if key in out:
        log.warning("config keys %r and an earlier one both become param %r; keeping the first",
                    prefix, key)
        return
    out[key] = _truncate(node, MAX_PARAM_VALUE_LENGTH)


def flatten_config(cfg: Mapping | DictConfig) -> dict[str, str]:
    """Flatten a (resolved) config into MLflow params with dotted keys.

    Parameters
    ----------
    cfg : Mapping or DictConfig
        The config. Interpolations are resolved; a top-level ``hydra`` node is left out.

    Returns
    -------
    dict of str to str
        ``{"a.b.c": "value"}``. Lists (and empty mappings) keep their string form, values are cut
        to MLflow's 6000-character limit and keys are made valid for MLflow (see
        :func:`sanitize_key`).

    Examples
    --------
    >>> flatten_config({"a": {"b": 1, "c": [1, 2]}, "hydra": {"run": 1}})
    {'a.b': '1', 'a.c': '[1, 2]'}
    """
    if isinstance(cfg, DictConfig):
        container = {}
        for key in cfg.keys():
            if key == "hydra":
                continue
            if OmegaConf.is_missing(cfg, key):
                container[key] = "???"
                continue
            value = cfg[key]
            if isinstance(value, (DictConfig, ListConfig)):
                value = OmegaConf.to_container(value, resolve=True, enum_to_str=True)
            container[key] = value
    elif isinstance(cfg, Mapping):
        container = {key: value for key, value in cfg.items() if key != "hydra"}
    else:
        raise ConfigError(
            f"flatten_config: expected a mapping or DictConfig, got {type(cfg).__name__}"
        )
    out: dict[str, str] = {}
    _flatten(container, "", out)
    return out


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", "--no-optional-locks", *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=_GIT_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None


def _source_dirs() -> list[Path]:
    """Where to look for the repository: the tcp package's folder first, then the CWD."""
    dirs = []
    if getattr(tcp, "__file__", None):
        dirs.append(Path(tcp.__file__).resolve().parent)
    dirs.append(Path.cwd())
    return dirs


def _git_state() -> tuple[str, str]:
    for start in _source_dirs():
        if not start.is_dir():
            continue
        commit = _git(["rev-parse", "HEAD"], start)
        if commit is None or not commit.strip():
            continue
        status = _git(["status", "--porcelain"], start)
        dirty = "unknown" if status is None else ("true" if status.strip() else "false")
        return commit.strip(), dirty
    return "unknown", "unknown"


def _package_version(names: Iterable[str]) -> str:
    for name in names:
        try:
            return version(name)
        except PackageNotFoundError:
            continue
    return "not installed"


def provenance(data_fingerprint: str | None) -> dict[str, str]:
    """Provenance tags for a run: code version, data fingerprint, library versions.

    Parameters
    ----------
    data_fingerprint : str or None
        Fingerprint of the input data; None is recorded as ``"unknown"``.

    Returns
    -------
    dict of str to str
        ``git.commit`` (of the repository holding the tcp source, else of the CWD; ``"unknown"``
        outside a git checkout), ``git.dirty`` (``"true"``/``"false"``, ``"unknown"`` without a
        checkout), ``data.fingerprint``, ``version.tcp``, ``version.torch``, ``version.gpytorch``,
        ``version.numpy``, ``version.opencv``, ``version.mlflow`` (``"not installed"`` when absent)
        and ``version.python``. Never raises.
    """
    commit, dirty = _git_state()
    tags = {
        "git.commit": commit,
        "git.dirty": dirty,
        "data.fingerprint": "unknown" if data_fingerprint is None else str(data_fingerprint),
    }
    for tag, names in _VERSION_PACKAGES.items():
        tags[tag] = _package_version(names)
    tags["version.python"] = platform.python_version()
    return tags


# --------------------------------------------------------------------------------------------------
# MLflow helpers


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
            location = (db.resolve().parent / "mlartifacts" / sanitize_key(name).replace("/", "_"))
            location = location.as_uri()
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

    items = [
        Param(sanitize_key(k), _truncate(v, MAX_PARAM_VALUE_LENGTH)) for k, v in params.items()
    ]
    for chunk in _chunks(items, MAX_PARAMS_TAGS_PER_BATCH):
        client.log_batch(run_id, params=chunk)


def _to_plain(obj: Any) -> Any:
    if isinstance(obj, (DictConfig, ListConfig)):
        return OmegaConf.to_container(obj, resolve=True, enum_to_str=True)
    return obj


# --------------------------------------------------------------------------------------------------
# the job's run


def slurm_job_id() -> str | None:
    """This process's SLURM job as ``squeue``/``sacct`` name it (``<array job>_<task>`` for an array task),
    or None outside SLURM."""
    array_job, task = os.environ.get("SLURM_ARRAY_JOB_ID"), os.environ.get("SLURM_ARRAY_TASK_ID")
    if array_job and task:
        return f"{array_job}_{task}"
    return os.environ.get("SLURM_JOB_ID") or None


def execution_tags() -> dict[str, str]:
    """Where and with how many threads a job ran: ``tcp.cpus`` (:func:`tcp.core.parallel.available_cores`, capped
    by a scheduler's allocation), ``tcp.threads.torch`` and ``tcp.threads.blas``, and inside SLURM
    ``tcp.slurm.job_id`` and ``tcp.slurm.cpus_per_task``."""
    threads = thread_counts()
    tags = {"tcp.cpus": str(available_cores()), "tcp.threads.torch": str(threads["torch"]),
            "tcp.threads.blas": str(threads["blas"])}
    job = slurm_job_id()
    if job is not None:
        tags[SLURM_JOB_TAG] = job
        tags["tcp.slurm.cpus_per_task"] = str(allocated_cpus() or "")
    return tags


def _read_parent_run_id(sweep_dir: Path) -> str | None:
    path = sweep_dir / PARENT_RUN_ID_FILE
    try:
        run_id = path.read_text(encoding="utf-8").strip()
    except OSError:
        run_id = ""
    return run_id or os.environ.get(PARENT_RUN_ID_ENV) or None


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
        self._client = None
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
                    "hydra.callbacks.mlflow._target_=tcp.reporting.tracking.MlflowSweepCallback to group "
                    "the jobs' runs", PARENT_RUN_ID_FILE, sweep_dir,
                )
            else:
                parent = self._get_parent(sweep_dir)
                run_name = f"{parent.info.run_name}/{job_num}" if job_num else (
                    override_dirname or None
                )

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

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._run_id is None:
            return False
        import mlflow

        if exc_type is None:
            status = "FINISHED"
        elif issubclass(exc_type, KeyboardInterrupt):
            status = "KILLED"
        else:
            status = "FAILED"
        try:
            active = mlflow.active_run()
            if active is not None and active.info.run_id == self._run_id:
                mlflow.end_run(status=status)
            else:
                self._client.set_terminated(self._run_id, status)
        finally:
            if status != "FINISHED" and self._parent_run_id is not None:
                try:
                    self._client.set_terminated(self._parent_run_id, "FAILED")
                except Exception:  # never hide the job's own exception
                    log.exception("could not mark parent run %s FAILED", self._parent_run_id)
        return False

    def _get_parent(self, sweep_dir: Path):
        from mlflow.exceptions import MlflowException

        try:
            return self._client.get_run(self._parent_run_id)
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
        if self.active:
            _log_params(self._client, self._run_id, params)

    def log_config(self, cfg: Mapping | DictConfig) -> None:
        """Log a config as flattened params (:func:`flatten_config`) and as ``config.yaml``."""
        if not self.active:
            return
        self.log_params(flatten_config(cfg))
        plain = _to_plain(cfg)
        if isinstance(plain, Mapping):
            plain = {key: value for key, value in plain.items() if key != "hydra"}
        self.log_dict(plain, "config.yaml")

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Set tags (values as strings, cut to 8000 characters), in batches of 100."""
        if self.active:
            _log_tags(self._client, self._run_id, tags)

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log metrics; NaN and infinite values are skipped and their names listed in the tag
        ``metrics.nonfinite``."""
        if not self.active:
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
            self._client.log_batch(self._run_id, metrics=chunk)
        if self._nonfinite:
            self.set_tags({NONFINITE_TAG: ",".join(sorted(self._nonfinite))})

    def log_dict(self, obj: Any, artifact_file: str) -> None:
        """Log a mapping or list as YAML (``.yaml``/``.yml``) or JSON (otherwise)."""
        if self.active:
            self._client.log_dict(self._run_id, _to_plain(obj), artifact_file)

    def log_text(self, text: str, artifact_file: str) -> None:
        if self.active:
            self._client.log_text(self._run_id, text, artifact_file)

    def log_artifact(self, path: str | os.PathLike, artifact_path: str | None = None) -> None:
        """Log a local file or folder under ``artifact_path`` (the run's artifact root if None)."""
        if self.active:
            self._client.log_artifact(self._run_id, os.fspath(path), artifact_path)

    def log_pyfunc_model(self, model_npz: str | os.PathLike, name: str = "model"):
        """Log a ``model.npz`` as the MLflow pyfunc model ``runs:/<run id>/<name>``, which
        ``mlflow models serve`` serves and ``mlflow.pyfunc.load_model`` loads (see
        :mod:`tcp.online.serving`). Returns its ``ModelInfo``; None, logging nothing, when tracking is
        disabled."""
        if not self.active:
            return None
        from tcp.online.serving import log_pyfunc_model  # deferred: it imports MLflow's pyfunc flavour and pandas

        return log_pyfunc_model(model_npz, run_id=self._run_id, name=name)

    def log_table(self, table: Any, artifact_file: str) -> None:
        """Log a table, a pandas DataFrame or a mapping of equal-length columns, as CSV."""
        if not self.active:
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
        self._client.log_text(self._run_id, frame.to_csv(index=False), artifact_file)


# --------------------------------------------------------------------------------------------------
# jobs that a scheduler ended


ENDED_WELL = ("COMPLETED", "FINISHED")
"""Final states of a job that ran to its end: SLURM's, and submitit's local executor's."""


def scheduler_state(state: str) -> str:
    """A scheduler's job state reduced to its name: ``"CANCELLED by 0"`` -> ``"CANCELLED"``."""
    words = str(state).split()
    return words[0].upper() if words else "UNKNOWN"


def reconcile_sweep(uri: str, parent_run_id: str, outcomes: Iterable[tuple[int, str, str]]) -> dict[str, list]:
    """Close what the jobs of a sweep could not close themselves, once every job has ended.

    A job killed by its scheduler (a time limit, ``scancel``, a node failure) runs no cleanup of its own:
    its child run stays RUNNING. Each such child (found by its ``tcp.job.num`` tag under the parent) is
    tagged ``tcp.slurm_state`` with the job's final state and ended FAILED. A job that ended without a
    child run (cancelled while pending) and not COMPLETED (FINISHED for submitit's local executor) is listed on the parent in
    ``tcp.slurm_cancelled_pending`` (``<job num>:<job id>:<state>``, comma-separated). If either happened,
    the parent ends FAILED, so it never stays RUNNING.

    Parameters
    ----------
    uri : str
        The tracking URI of the sweep.
    parent_run_id : str
        The sweep's parent run.
    outcomes : iterable of (int, str, str)
        ``(Hydra job num, scheduler job id, final state)`` of every job of the sweep.

    Returns
    -------
    dict
        ``failed_children`` (run ids closed here) and ``never_started`` (the ``<num>:<id>:<state>`` entries).
    """
    client = _client(uri)
    parent = client.get_run(parent_run_id)
    children = client.search_runs([parent.info.experiment_id],
                                  filter_string=f"tags.`{PARENT_RUN_ID_TAG}` = '{parent_run_id}'", max_results=50000)
    by_num = {run.data.tags.get(JOB_NUM_TAG): run for run in children}
    failed, never_started = [], []
    for num, job_id, state in outcomes:
        state = scheduler_state(state)
        run = by_num.get(str(num))
        if run is None:
            if state not in ENDED_WELL:
                never_started.append(f"{num}:{job_id}:{state}")
            continue
        if run.info.status == "RUNNING":
            client.set_tag(run.info.run_id, SLURM_STATE_TAG, state)
            client.set_terminated(run.info.run_id, "FAILED")
            failed.append(run.info.run_id)
            log.warning("job %s (%s) ended %s without closing its run %s: marked FAILED", num, job_id, state,
                        run.info.run_id)
    if never_started:
        client.set_tag(parent_run_id, SLURM_CANCELLED_PENDING_TAG, _truncate(",".join(never_started), MAX_TAG_VALUE_LENGTH))
        log.warning("jobs that ended before starting their run: %s", ", ".join(never_started))
    if failed or never_started:
        client.set_terminated(parent_run_id, "FAILED")
    return {"failed_children": failed, "never_started": never_started}


# --------------------------------------------------------------------------------------------------
# the sweep's parent run


class MlflowSweepCallback(Callback):
    """Hydra callback: one MLflow parent run per multirun, created in the controller process.

    Add to the primary config::

        hydra:
          callbacks:
            mlflow:
              _target_: tcp.reporting.tracking.MlflowSweepCallback

    ``on_multirun_start`` creates the parent (tag ``tcp.sweep=true``; params
    ``hydra.overrides.task`` and ``hydra.sweeper.params.*``; provenance tags) with ``MlflowClient``
    -- never on the fluent run stack -- and publishes its id in ``<sweep dir>/mlflow_parent_run_id``
    and in ``TCP_MLFLOW_PARENT_RUN_ID``. ``on_multirun_end`` ends it FINISHED unless a job already
    marked it FAILED. An ``atexit`` handler marks a parent still RUNNING at exit FAILED, because
    hydra-core 1.3.8 skips ``on_multirun_end`` when a job fails.
    """

    def __init__(self) -> None:
        self.parent_run_id: str | None = None
        self._uri: str | None = None
        self._atexit = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        settings = tracking_settings(_tracking_section(config))
        if not settings.enabled or self.parent_run_id is not None:
            return
        self._uri = resolve_uri(_tracking_section(config))
        client = _client(self._uri)
        experiment_id = _experiment_id(client, self._uri, settings.experiment)

        sweep_dir = Path(str(config.hydra.sweep.dir))
        try:
            shown = sweep_dir.resolve().relative_to(Path.cwd().resolve())
        except ValueError:
            shown = sweep_dir
        run_name = settings.run_name or str(shown)
        sweep_dir = sweep_dir.resolve()

        tags = {SWEEP_TAG: "true", "tcp.sweep.dir": str(sweep_dir), **provenance(None)}
        run = client.create_run(experiment_id, tags=tags, run_name=run_name)
        run_id = run.info.run_id
        self.parent_run_id = run_id

        params = {"hydra.overrides.task": " ".join(map(str, config.hydra.overrides.task))}
        sweeper_params = config.hydra.sweeper.get("params", None)
        if sweeper_params:
            for key, value in _to_plain(sweeper_params).items():
                params[f"hydra.sweeper.params.{key}"] = value
        params["hydra.sweeper._target_"] = config.hydra.sweeper.get("_target_", "")
        params["hydra.launcher._target_"] = config.hydra.launcher.get("_target_", "")
        _log_params(client, run_id, params)

        sweep_dir.mkdir(parents=True, exist_ok=True)
        tmp = sweep_dir / f".{PARENT_RUN_ID_FILE}.{os.getpid()}.tmp"
        tmp.write_text(run_id + "\n", encoding="utf-8")
        os.replace(tmp, sweep_dir / PARENT_RUN_ID_FILE)
        os.environ[PARENT_RUN_ID_ENV] = run_id

        self._atexit = self._fail_if_running
        atexit.register(self._atexit)
        log.info("MLflow parent run %s (%s) in %s", run_id, run_name, self._uri)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        if self.parent_run_id is None:
            return
        client = _client(self._uri)
        if client.get_run(self.parent_run_id).info.status != "FAILED":
            client.set_terminated(self.parent_run_id, "FINISHED")
        self._release()

    def _fail_if_running(self) -> None:
        """atexit safety net: the sweep ended without ``on_multirun_end``."""
        if self.parent_run_id is None:
            return
        try:
            client = _client(self._uri)
            if client.get_run(self.parent_run_id).info.status == "RUNNING":
                client.set_terminated(self.parent_run_id, "FAILED")
        except Exception:  # at interpreter exit: report, never raise
            log.exception("could not close MLflow parent run %s", self.parent_run_id)
        self._release()

    def _release(self) -> None:
        if self._atexit is not None:
            atexit.unregister(self._atexit)
            self._atexit = None
        if os.environ.get(PARENT_RUN_ID_ENV) == self.parent_run_id:
            del os.environ[PARENT_RUN_ID_ENV]
        self.parent_run_id = None
