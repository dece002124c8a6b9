"""The sweep's parent run: :class:`MlflowSweepCallback` creates it in the sweep's controller and hands its id to
the jobs (``<sweep dir>/mlflow_parent_run_id``, ``TCP_MLFLOW_PARENT_RUN_ID``: :func:`_read_parent_run_id`);
:func:`reconcile_sweep` closes, once every job has ended, what jobs killed by their scheduler left open.
How a sweep is linked: :mod:`tcp.reporting.tracking`.
"""

from __future__ import annotations

import atexit
import logging
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from tcp.core.uri import resolve_uri, tracking_settings
from tcp.reporting.tracking.params import MAX_TAG_VALUE_LENGTH, _to_plain, _truncate
from tcp.reporting.tracking.provenance import provenance
from tcp.reporting.tracking.store import _client, _experiment_id, _log_params, _tracking_section

log = logging.getLogger(__name__)

PARENT_RUN_ID_FILE = "mlflow_parent_run_id"
"""Name of the file, in the sweep directory, that carries the parent run id to the jobs."""

PARENT_RUN_ID_ENV = "TCP_MLFLOW_PARENT_RUN_ID"
"""Environment variable carrying the parent run id inside the sweep's controller process."""

SWEEP_TAG = "tcp.sweep"
JOB_NUM_TAG = "tcp.job.num"
SLURM_STATE_TAG = "tcp.slurm_state"
"""Set on a child run that the launching process closed FAILED after its SLURM job ended without closing it."""
SLURM_CANCELLED_PENDING_TAG = "tcp.slurm_cancelled_pending"
"""Set on a parent run: the jobs (``<job num>:<SLURM job>``) that ended before they started a run."""
PARENT_RUN_ID_TAG = "mlflow.parentRunId"


def _read_parent_run_id(sweep_dir: Path) -> str | None:
    path = sweep_dir / PARENT_RUN_ID_FILE
    try:
        run_id = path.read_text(encoding="utf-8").strip()
    except OSError:
        run_id = ""
    return run_id or os.environ.get(PARENT_RUN_ID_ENV) or None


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
    children = client.search_runs(
        [parent.info.experiment_id], filter_string=f"tags.`{PARENT_RUN_ID_TAG}` = '{parent_run_id}'", max_results=50000
    )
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
            log.warning(
                "job %s (%s) ended %s without closing its run %s: marked FAILED", num, job_id, state, run.info.run_id
            )
    if never_started:
        client.set_tag(
            parent_run_id, SLURM_CANCELLED_PENDING_TAG, _truncate(",".join(never_started), MAX_TAG_VALUE_LENGTH)
        )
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
              _target_: tcp.reporting.tracking.sweep.MlflowSweepCallback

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
        self._atexit: Callable[[], None] | None = None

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
        if self.parent_run_id is None or self._uri is None:  # no parent run (it is made with the uri)
            return
        client = _client(self._uri)
        if client.get_run(self.parent_run_id).info.status != "FAILED":
            client.set_terminated(self.parent_run_id, "FINISHED")
        self._release()

    def _fail_if_running(self) -> None:
        """atexit safety net: the sweep ended without ``on_multirun_end``."""
        if self.parent_run_id is None or self._uri is None:  # no parent run (it is made with the uri)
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
