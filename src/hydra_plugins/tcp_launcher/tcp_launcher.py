"""tcp's submitit launchers: hydra-submitit-launcher's, waiting for every job, closing what killed jobs left open,
and surviving their operator.

hydra-submitit-launcher's ``launch`` returns at the first job that raised or was killed, while the other jobs of
the array may still run, and a job that SLURM kills (a time limit, ``scancel``) runs no cleanup: its MLflow
child run would stay RUNNING for ever. These launchers submit the same job array through submitit (each job
runs the plugin's own ``__call__``), then

1. write the sweep's manifest (``<sweep dir>/tcp_sweep.json``: :mod:`tcp.reporting.sweepjobs`), with which
   ``tcp sweep status|collect|cancel`` finds the jobs and runs after this process has gone;
2. wait until every job has ended, polling the scheduler (``sacct``) every few seconds. SIGINT (Ctrl-C) and
   SIGTERM cancel the jobs that have not ended (``hydra.launcher.on_interrupt=cancel``, the default), close
   their runs KILLED, print the summary and exit 130 or 143; with ``on_interrupt=leave`` the jobs run on and
   the command says how to collect them;
3. hand each job's final state (with its exit code and signal) to
   :func:`tcp.reporting.tracking.sweep.reconcile_sweep`, which ends FAILED every child run still RUNNING, or
   FINISHED by a job its scheduler ended TIMEOUT or CANCELLED (tag ``tcp.slurm_state``), lists on the parent
   the jobs that ended before starting a run and ends the parent FAILED if any of that happened;
4. read the results only of the jobs that left one (submitit waits up to 15 s for each missing file), and if
   any job did not end well print one summary of every failed job (state, exit code or signal, the last lines
   of its log) and fail with a one-line :class:`~tcp.reporting.sweepjobs.SweepError` instead of Hydra's
   traceback of the first.

Time limits (SLURM): submitit asks SLURM for its signal ``signal_delay_s`` seconds before the limit. tcp sets
that delay from the limit (:func:`timeout_signal_delay`: a tenth of it, 10 s to 120 s) unless it is given, and
refuses one that is not below the limit. In the job, the signal is a warning: the job runs on and SLURM ends it
at its limit, so it ends TIMEOUT in ``sacct`` and in MLflow, whether or not it wrote a result in the grace
period. With ``hydra.launcher.max_num_timeout=N`` (N > 0) the signal requeues the job instead (submitit's
checkpoint: the job starts again from its config), at most N times for timeouts; the attempt it leaves ends
KILLED with ``tcp.slurm_state=REQUEUED``.

Jobs size their threads from their allocation: SLURM exports ``SLURM_CPUS_PER_TASK``; the local executor
enforces nothing, so its jobs are told ``cpus_per_task`` through ``TCP_JOB_CPUS``
(:func:`tcp.core.parallel.allocated_cpus`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import socket
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Sequence

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import BaseSubmititLauncher
from omegaconf import OmegaConf

log = logging.getLogger(__name__)

POLL_S = 2.0
"""Seconds between two looks at the jobs' result files."""
SCHEDULER_POLL_S = 5.0
"""Seconds between two questions to the scheduler (one ``sacct`` call covers every job of the sweep)."""
CANCEL_WAIT_S = 60.0
"""After an interrupt, how long to wait for the cancelled jobs to end before closing their runs anyway."""
FINAL_STATE_WAIT_S = 30.0
"""How long to wait for ``sacct`` to call a job that has left its result ended (it may be past its limit, in
SLURM's grace period, and end TIMEOUT)."""
JOB_CPUS_ENV = "TCP_JOB_CPUS"
TCP_ONLY = ("on_interrupt",)
"""Launcher fields that are tcp's, not submitit's: never handed to the executor."""


def timeout_signal_delay(timeout_min: int) -> int:
    """Seconds before a job's time limit at which SLURM signals it: a tenth of the limit, 10 s to 120 s."""
    return int(min(120, max(10, timeout_min * 60 // 10)))


def checked_signal_delay(timeout_min: int, signal_delay_s: int | None) -> int:
    """``signal_delay_s`` (or :func:`timeout_signal_delay` of the limit when None), refused unless it is below the
    limit: SLURM would signal the job the moment it starts."""
    from tcp.core.errors import ConfigError

    limit_s = int(timeout_min) * 60
    if limit_s <= 0:
        raise ConfigError(f"hydra.launcher.timeout_min={timeout_min}: expected a time limit of at least 1 minute")
    delay = timeout_signal_delay(timeout_min) if signal_delay_s is None else int(signal_delay_s)
    if not 0 <= delay < limit_s:
        raise ConfigError(
            f"hydra.launcher.signal_delay_s={delay}: the time-limit signal must come before the limit "
            f"(hydra.launcher.timeout_min={timeout_min}, {limit_s} s): expected 0 <= signal_delay_s < {limit_s}, "
            f"or leave it unset ({timeout_signal_delay(timeout_min)} s for this limit)"
        )
    return delay


class _Interrupted(BaseException):
    """SIGINT or SIGTERM reached the submitter while it waited."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextmanager
def _on_stop_signals(handler):
    """SIGINT and SIGTERM go to ``handler`` while the block runs (in the main thread; elsewhere the caller's own
    handlers stay), then back to what they were."""
    try:
        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread
        old = {}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _stop_cleaning_up(manifest):
    """The handler of a second SIGINT/SIGTERM while the interrupted submitter cleans up: stop there, saying how to
    finish later, and exit 128 + signum."""

    def handler(signum, frame):
        print(
            f"tcp: {signal.Signals(signum).name} again: clean-up stopped; `tcp sweep cancel {manifest.sweep_dir}` "
            f"cancels what is left and closes the runs",
            file=sys.stderr,
            flush=True,
        )
        raise SystemExit(128 + signum)

    return handler


def _raise_interrupted(signum, frame):
    """SIGINT or SIGTERM while the submitter waits: :class:`_Interrupted` in the waiting thread."""
    raise _Interrupted(signum)


class _WaitingLauncher(BaseSubmititLauncher):
    """The shared part: build the executor, submit the array, wait for all, reconcile, collect."""

    def _executor(self):
        import submitit

        params = {k: v for k, v in self.params.items() if k not in TCP_ONLY}
        folder = params.pop("submitit_folder")
        init = {}
        if "max_num_timeout" in params:
            init[f"{self._EXECUTOR}_max_num_timeout"] = params.pop("max_num_timeout")
        executor = submitit.AutoExecutor(folder=folder, cluster=self._EXECUTOR, **init)
        shared = set(OmegaConf.structured(BaseQueueConf).keys())  # the keys submitit knows without a prefix
        executor.update_parameters(**{k if k in shared else f"{self._EXECUTOR}_{k}": v for k, v in params.items()})
        return executor

    def _prepare_params(self) -> None:
        """Check tcp's own fields before anything is submitted (the jobs see the same ``self.params``)."""
        from tcp.core.errors import ConfigError

        mode = self.params.get("on_interrupt", "cancel")
        mode = str(getattr(mode, "name", mode))
        if mode not in ("cancel", "leave"):
            raise ConfigError(f"hydra.launcher.on_interrupt={mode}: expected cancel or leave")
        self.params["on_interrupt"] = mode

    def _job_environment(self) -> dict[str, str]:
        """Variables the jobs inherit from this process while they are submitted."""
        return {}

    def _submit(self, params) -> list:
        executor = self._executor()
        env = self._job_environment()
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            return list(executor.map_array(self, *zip(*params)))
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and len(job_overrides) > 0
        self._prepare_params()
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:
            os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))
        log.info(f"Submitit '{self._EXECUTOR}' sweep output dir : {sweep_dir}")

        nums, params = [], []
        for k, overrides in enumerate(job_overrides):
            num = initial_job_idx + k
            log.info(f"\t#{num} : {' '.join(filter_overrides(overrides))}")
            nums.append(num)
            params.append((list(overrides), "hydra.sweep.dir", num, f"job_id_for_{num}", Singleton.get_state()))

        received: list[int] = []  # a stop signal during the submission waits until the manifest says what to stop
        with _on_stop_signals(lambda signum, frame: received.append(signum)):
            jobs = self._submit(params)
            log.info("submitted %d jobs: %s", len(jobs), " ".join(j.job_id for j in jobs))
            manifest = self._write_manifest(sweep_dir, nums, jobs, job_overrides)

        try:
            with _on_stop_signals(_raise_interrupted):
                if received:
                    raise _Interrupted(received[0])
                self._wait(jobs, manifest)
        except _Interrupted as stop:
            with _on_stop_signals(_stop_cleaning_up(manifest)):  # a second signal ends the clean-up
                self._interrupted(manifest, jobs, stop.signum)
        states = self._final_states(manifest, jobs)
        self._reconcile(manifest, states)
        returns = [self._job_return(job, overrides, states[job.job_id]) for job, overrides in zip(jobs, job_overrides)]
        self._report(manifest, states, returns)
        return returns

    def _wait(self, jobs, manifest) -> None:
        """Until every job has ended: on SLURM by its states in ``sacct`` (and ``squeue``'s COMPLETING), the
        states that decide the runs afterwards; locally by submitit's own watch of its processes."""
        from tcp.reporting.sweepjobs import SweepError, slurm_states

        if self._EXECUTOR != "slurm":
            wait_for_all(jobs)
            return
        ids = [j.job_id for j in jobs]
        while True:
            try:
                if all(state.ended for state in slurm_states(ids).values()):
                    return
            except SweepError as e:  # a controller restarting: say so, ask again
                log.warning("%s; asking again in %.0f s", e, SCHEDULER_POLL_S)
            time.sleep(SCHEDULER_POLL_S)

    # -- the manifest, the states, the runs --------------------------------------------------------------------

    def _tracking(self) -> tuple[str | None, str | None]:
        """The sweep's tracking URI and parent run, or (None, None) without tracking."""
        from tcp.core.uri import resolve_uri, tracking_settings
        from tcp.reporting.tracking.store import _tracking_section
        from tcp.reporting.tracking.sweep import PARENT_RUN_ID_ENV

        section = _tracking_section(self.config)
        parent = os.environ.get(PARENT_RUN_ID_ENV)
        if parent is None or not tracking_settings(section).enabled:
            return None, None
        return resolve_uri(section), parent

    def _write_manifest(self, sweep_dir: Path, nums, jobs, job_overrides):
        from tcp.reporting.sweepjobs import SweepJob, SweepManifest, write_manifest

        uri, parent = self._tracking()
        manifest = SweepManifest(
            executor=self._EXECUTOR,
            sweep_dir=str(sweep_dir.resolve()),
            submitit_folder=str(Path(str(self.params["submitit_folder"])).resolve()),
            jobs=tuple(
                SweepJob(num, job.job_id, tuple(filter_overrides(o))) for num, job, o in zip(nums, jobs, job_overrides)
            ),
            tracking_uri=uri,
            parent_run_id=parent,
            submitter_pid=os.getpid(),
            submitter_host=socket.gethostname(),
            submitted_at=time.time(),
            timeout_min=self.params.get("timeout_min"),
            signal_delay_s=self.params.get("signal_delay_s"),
        )
        try:
            write_manifest(manifest)
        except OSError:  # the sweep still runs; only a later `tcp sweep` cannot find it
            log.exception("could not write the sweep's manifest in %s", sweep_dir)
        return manifest

    def _final_states(self, manifest, jobs) -> dict:
        from tcp.reporting.sweepjobs import JobState, SweepError, state_name, wait_until_ended

        if self._EXECUTOR == "slurm":  # a job that wrote its result may still be RUNNING (or past its limit)
            try:
                return wait_until_ended(manifest, FINAL_STATE_WAIT_S, poll_s=0.5)
            except (SweepError, OSError) as e:
                log.warning("sacct did not answer (%s): the jobs' states as submitit last saw them", e)
        return {j.job_id: JobState(j.job_id, state_name(j.state)) for j in jobs}

    def _reconcile(self, manifest, states, cancelled_by_operator: bool = False) -> None:
        from tcp.reporting.tracking.sweep import reconcile_sweep

        if manifest.tracking_uri is None or manifest.parent_run_id is None:
            return
        outcomes = [(job.num, job.job_id, states[job.job_id]) for job in manifest.jobs]
        try:
            reconcile_sweep(
                manifest.tracking_uri, manifest.parent_run_id, outcomes, cancelled_by_operator=cancelled_by_operator
            )
        except Exception:  # the jobs' own results still decide the sweep's outcome
            log.exception("could not reconcile the sweep's MLflow runs with its jobs' states")

    @staticmethod
    def _job_return(job, overrides, state) -> JobReturn:
        """The job's own result when it left one and ended well; else a FAILED return naming its end."""

        def failed(message: str) -> JobReturn:
            return JobReturn(overrides=list(overrides), status=JobStatus.FAILED, _return_value=RuntimeError(message))

        if not Path(job.paths.result_pickle).exists():  # killed, cancelled, or crashed before submitit could write
            return failed(f"job {job.job_id} ended {state.how()} without a result")
        if not state.ended_well:  # e.g. TIMEOUT: it wrote its result in the grace period after its limit
            return failed(f"job {job.job_id} ended {state.how()}")
        try:
            return job.results()[0]
        except Exception as err:
            last = str(err).strip().splitlines()[-1:] or [type(err).__name__]
            return failed(f"job {job.job_id} ended {state.how()}: {last[0]}")

    def _report(self, manifest, states, returns) -> None:
        """Print the summary and fail in one line when any job did not end well."""
        from tcp.reporting.sweepjobs import SweepError, counts_line, failure_summary, rows_of

        status = {job.num: "FAILED" for job, r in zip(manifest.jobs, returns) if r.status == JobStatus.FAILED}
        rows = rows_of(manifest, states, status)
        for k, (row, r) in enumerate(zip(rows, returns)):  # a job that raised: its error first (its log may not say)
            error = r._return_value if r.status == JobStatus.FAILED else None
            if isinstance(error, BaseException) and not str(error).startswith(f"job {row.job.job_id} ended"):
                message = " ".join(str(error).split())[:300] or type(error).__name__
                rows[k] = dataclasses.replace(row, tail=[f"{type(error).__name__}: {message}", *row.tail])
        bad = [r for r in rows if r.failed]
        if not bad:
            return
        print(failure_summary(manifest.sweep_dir, rows), file=sys.stderr, flush=True)
        raise SweepError(
            f"{len(bad)} of {len(rows)} jobs of the sweep did not end well ({counts_line(rows)}); the summary above "
            f"lists each, `tcp sweep status {manifest.sweep_dir}` shows them again"
        )

    def _interrupted(self, manifest, jobs, signum: int) -> None:
        """SIGINT/SIGTERM while waiting: cancel (or leave) the jobs, close the runs, summarise, exit 128 + signum."""
        from tcp.reporting.sweepjobs import cancel_jobs, failure_summary, rows_of, wait_until_ended
        from tcp.reporting.tracking.sweep import LEFT_RUNNING_ENV

        name = signal.Signals(signum).name
        if self.params.get("on_interrupt") == "leave":
            if manifest.parent_run_id is not None:
                os.environ[LEFT_RUNNING_ENV] = manifest.parent_run_id
            print(
                f"tcp: {name}: the sweep's {len(jobs)} jobs were left running (hydra.launcher.on_interrupt=leave).\n"
                f"  follow them:                    tcp sweep status {manifest.sweep_dir}\n"
                f"  once they end, close their runs: tcp sweep collect {manifest.sweep_dir}\n"
                f"  or cancel them:                 tcp sweep cancel {manifest.sweep_dir}",
                file=sys.stderr,
                flush=True,
            )
            raise SystemExit(128 + signum)
        failure = ""
        try:
            cancelled = cancel_jobs(manifest)
            states = wait_until_ended(manifest, CANCEL_WAIT_S)
        except Exception as e:  # the scheduler did not answer: close what can be closed with what is known
            failure = f"; could not cancel them ({e}): they may still run, `tcp sweep cancel {manifest.sweep_dir}`"
            cancelled, states = [], self._final_states(manifest, jobs)
        self._reconcile(manifest, states, cancelled_by_operator=True)
        heading = (
            f"tcp: {name}: cancelled {len(cancelled)} of the sweep's {len(jobs)} jobs ({manifest.sweep_dir}){failure}"
        )
        print(failure_summary(manifest.sweep_dir, rows_of(manifest, states), heading), file=sys.stderr, flush=True)
        raise SystemExit(128 + signum)

    # -- inside the job ---------------------------------------------------------------------------------------

    def __call__(self, *args: Any, **kwargs: Any) -> JobReturn:
        if self._EXECUTOR == "slurm":
            _handle_time_limit_signal(self.params)
        return super().__call__(*args, **kwargs)


def _handle_time_limit_signal(params: dict) -> None:
    """In a SLURM job: replace submitit's handler of its time-limit signal. With requeues allowed
    (``max_num_timeout > 0``) submitit's handler checkpoints and requeues the job, and its exit becomes
    :class:`tcp.core.errors.JobRequeued`, which ends this attempt's run KILLED; otherwise the signal is a warning
    and the job runs on until SLURM ends it at its limit (TIMEOUT)."""
    import submitit
    from submitit.core.utils import UncompletedJobError

    from tcp.core.errors import JobRequeued

    sig = submitit.JobEnvironment._usr_sig()
    original = signal.getsignal(sig)
    delay = params.get("signal_delay_s")
    requeues = int(params.get("max_num_timeout") or 0)

    def on_signal(signum, frame):
        if requeues > 0 and callable(original):
            try:
                original(signum, frame)
            except SystemExit:
                raise JobRequeued("SLURM requeued this job (hydra.launcher.max_num_timeout)") from None
            except UncompletedJobError as e:  # no requeue left: SLURM ends it at its limit
                log.warning("%s; this job ends at its time limit", e)
            return
        log.warning(
            "SLURM's time-limit signal: this job ends at its limit in about %s s (TIMEOUT) unless it finishes first "
            "(requeue is off: hydra.launcher.max_num_timeout=0)",
            delay,
        )

    signal.signal(sig, on_signal)


def wait_for_all(jobs: Sequence[Any], poll_s: float = POLL_S, scheduler_poll_s: float = SCHEDULER_POLL_S) -> None:
    """Block until every submitit job has ended: its result file exists or the scheduler says it is over.

    submitit's own wait asks the scheduler ever less often (up to every 10 minutes); a killed job leaves no
    result file, so here the scheduler is asked every ``scheduler_poll_s`` (one ``sacct`` for all the jobs).
    """
    last_ask = 0.0
    while True:
        ask = time.monotonic() - last_ask >= scheduler_poll_s
        pending = [j for j in jobs if not j.done(force_check=False)]
        if not pending:
            return
        if ask:
            pending[0].done(force_check=True)  # refreshes the watcher's states of every registered job
            last_ask = time.monotonic()
            if not [j for j in pending if not j.done(force_check=False)]:
                return
        time.sleep(poll_s)


class TcpSlurmLauncher(_WaitingLauncher):
    _EXECUTOR = "slurm"

    def _prepare_params(self) -> None:
        super()._prepare_params()
        self.params["signal_delay_s"] = checked_signal_delay(
            self.params.get("timeout_min", 60), self.params.get("signal_delay_s")
        )
        if int(self.params.get("max_num_timeout") or 0) < 0:
            from tcp.core.errors import ConfigError

            raise ConfigError(f"hydra.launcher.max_num_timeout={self.params['max_num_timeout']}: expected >= 0")


class TcpLocalLauncher(_WaitingLauncher):
    _EXECUTOR = "local"

    def _job_environment(self) -> dict[str, str]:
        cpus = self.params.get("cpus_per_task")
        return {JOB_CPUS_ENV: str(int(cpus))} if cpus else {}
