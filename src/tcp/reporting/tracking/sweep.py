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
from tcp.reporting.sweepjobs import JobState, state_name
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
SLURM_EXIT_TAG = "tcp.slurm_exit"
"""Beside ``tcp.slurm_state``: the job's ``<exit code>:<signal>`` as ``sacct`` reports it."""
SLURM_CANCELLED_PENDING_TAG = "tcp.slurm_cancelled_pending"
"""Set on a parent run: the jobs (``<job num>:<SLURM job>``) that ended before they started a run."""
PARENT_RUN_ID_TAG = "mlflow.parentRunId"
LEFT_RUNNING_ENV = "TCP_SWEEP_LEFT_RUNNING"
"""Set by a launcher to the parent run id when its submitter leaves the jobs running (``on_interrupt=leave``):
the parent stays RUNNING for ``tcp sweep collect`` instead of being closed FAILED at exit."""


def _read_parent_run_id(sweep_dir: Path) -> str | None:
    path = sweep_dir / PARENT_RUN_ID_FILE
    try:
        run_id = path.read_text(encoding="utf-8").strip()
    except OSError:
        run_id = ""
    return run_id or os.environ.get(PARENT_RUN_ID_ENV) or None


# --------------------------------------------------------------------------------------------------
# jobs that a scheduler ended


def _as_state(job_id: str, state: str | JobState) -> JobState:
    return state if isinstance(state, JobState) else JobState(job_id, state_name(state))


def _runs_by_num(client, parent) -> dict[str, list]:
    """The parent's child runs by their ``tcp.job.num``, each list oldest first (a requeued job has one run per
    attempt)."""
    children = client.search_runs(
        [parent.info.experiment_id],
        filter_string=f"tags.`{PARENT_RUN_ID_TAG}` = '{parent.info.run_id}'",
        max_results=50000,
    )
    by_num: dict[str, list] = {}
    for run in sorted(children, key=lambda r: (r.info.start_time or 0, r.info.run_id)):
        by_num.setdefault(run.data.tags.get(JOB_NUM_TAG), []).append(run)
    return by_num


def _close_run(client, run, state: JobState, status: str) -> None:
    client.set_tag(run.info.run_id, SLURM_STATE_TAG, state.state)
    if state.exit_code or state.signal:
        client.set_tag(run.info.run_id, SLURM_EXIT_TAG, f"{state.exit_code or 0}:{state.signal or 0}")
    client.set_terminated(run.info.run_id, status)


def _mend_job(client, runs, num, state: JobState, cancelled_status: str) -> tuple[list[str], bool, bool]:
    """Mend one job's runs; (the runs closed or retagged here, whether the job has a run at all, whether its
    newest run was closed here as a failure)."""
    mended = []
    for old in runs[:-1]:  # an earlier attempt of a requeued job that nothing closed
        if old.info.status == "RUNNING":
            _close_run(client, old, JobState(state.job_id, "REQUEUED"), "KILLED")
            mended.append(old.info.run_id)
    if not runs:
        return mended, False, False
    run = runs[-1]
    status = cancelled_status if state.state == "CANCELLED" else "FAILED"
    tagged = run.data.tags.get(SLURM_STATE_TAG)
    closed = False
    if run.info.status == "RUNNING" or (not state.ended_well and run.info.status == "FINISHED"):
        # killed without cleanup, or it wrote its result inside the scheduler's grace period after its limit
        _close_run(client, run, state, status if not state.ended_well else "FAILED")
        mended.append(run.info.run_id)
        closed = True
        log.warning(
            "job %s (%s) ended %s; its run %s marked %s", num, state.job_id, state.how(), run.info.run_id, status
        )
    elif not state.ended_well and tagged != state.state:  # it failed on its own, then its scheduler ended it
        _close_run(client, run, state, run.info.status)
        mended.append(run.info.run_id)
    return mended, True, closed


def reconcile_sweep(
    uri: str,
    parent_run_id: str,
    outcomes: Iterable[tuple[int, str, str | JobState]],
    *,
    cancelled_by_operator: bool = False,
    close_parent: bool = False,
) -> dict[str, list]:
    """Close what the jobs of a sweep could not close themselves; safe to run again (a second call changes
    nothing).

    A job killed by its scheduler (a time limit, ``scancel``, a node failure) runs no cleanup of its own: its
    child run stays RUNNING. A job that reached its time limit may still write its result in the scheduler's
    grace period and end its run FINISHED. Each such child (found by its ``tcp.job.num`` tag under the parent;
    the newest when a requeued job has several) is tagged ``tcp.slurm_state`` with the job's final state (and
    ``tcp.slurm_exit`` with its ``exit:signal`` when it is not ``0:0``) and ended FAILED (KILLED when the operator
    cancelled the sweep). Earlier attempts of a requeued job still RUNNING end KILLED, state REQUEUED. A job that
    ended without a child run (cancelled while pending) and not COMPLETED (FINISHED for submitit's local
    executor) is listed on the parent in ``tcp.slurm_cancelled_pending`` (``<job num>:<job id>:<state>``,
    comma-separated). If any job did not end well, the parent ends FAILED (KILLED when cancelled by the
    operator). Jobs that have not ended are left alone.

    Parameters
    ----------
    uri : str
        The tracking URI of the sweep.
    parent_run_id : str
        The sweep's parent run.
    outcomes : iterable of (int, str, str or JobState)
        ``(Hydra job num, scheduler job id, state)`` of every job of the sweep.
    cancelled_by_operator : bool
        The sweep's submitter cancelled the jobs (SIGINT, SIGTERM, ``tcp sweep cancel``).
    close_parent : bool
        When every job has ended and all ended well, end a parent still RUNNING FINISHED (``tcp sweep collect``;
        in a live sweep Hydra's ``on_multirun_end`` does that).

    Returns
    -------
    dict
        ``failed_children`` (run ids closed or retagged here), ``never_started`` (the ``<num>:<id>:<state>``
        entries) and ``parent`` (the parent's new status, or empty when it was left as it was).
    """
    client = _client(uri)
    parent = client.get_run(parent_run_id)
    by_num = _runs_by_num(client, parent)
    cancelled_status = "KILLED" if cancelled_by_operator else "FAILED"
    failed: list[str] = []
    never_started: list[str] = []
    all_ended, any_bad = True, False
    for num, job_id, raw in outcomes:
        state = _as_state(job_id, raw)
        if not state.ended:
            all_ended = False
            continue
        any_bad |= not state.ended_well
        mended, has_run, closed = _mend_job(client, by_num.get(str(num), []), num, state, cancelled_status)
        failed += mended
        any_bad |= closed
        if not has_run and not state.ended_well:
            never_started.append(f"{num}:{job_id}:{state.state}")
    if never_started:
        value = _truncate(",".join(never_started), MAX_TAG_VALUE_LENGTH)
        if parent.data.tags.get(SLURM_CANCELLED_PENDING_TAG) != value:
            client.set_tag(parent_run_id, SLURM_CANCELLED_PENDING_TAG, value)
        log.warning("jobs that ended before starting their run: %s", ", ".join(never_started))
    target = ""
    if never_started or any_bad:
        target = cancelled_status if cancelled_by_operator else "FAILED"
    elif close_parent and all_ended:
        target = "FINISHED" if parent.info.status == "RUNNING" else ""
    if target and parent.info.status != target and not (target == "FAILED" and parent.info.status == "KILLED"):
        client.set_terminated(parent_run_id, target)
    else:
        target = ""
    return {"failed_children": failed, "never_started": never_started, "parent": [target] if target else []}


def run_statuses(uri: str, parent_run_id: str) -> dict[int, str]:
    """Each job number's newest child run status under the parent (for ``tcp sweep status``)."""
    client = _client(uri)
    by_num = _runs_by_num(client, client.get_run(parent_run_id))
    return {int(num): runs[-1].info.status for num, runs in by_num.items() if num is not None and num.isdigit()}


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
        if os.environ.get(LEFT_RUNNING_ENV) == self.parent_run_id:  # its jobs run on: tcp sweep collect ends it
            self._release()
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
