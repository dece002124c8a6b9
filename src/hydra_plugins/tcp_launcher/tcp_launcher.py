"""tcp's submitit launchers: hydra-submitit-launcher's, waiting for every job and closing what killed jobs left open.

hydra-submitit-launcher's ``launch`` returns at the first job that raised or was killed, while the other jobs of
the array may still run, and a job that SLURM kills (a time limit, ``scancel``) runs no cleanup: its MLflow
child run would stay RUNNING for ever. These launchers submit the same job array through submitit (each job
runs the plugin's own ``__call__``), then

1. wait until every job has ended, polling the scheduler (``sacct``) every few seconds;
2. hand each job's final state to :func:`tcp.reporting.tracking.sweep.reconcile_sweep`, which ends FAILED every child
   run still RUNNING (tag ``tcp.slurm_state``), lists on the parent the jobs that ended before starting a run
   (cancelled while pending) and ends the parent FAILED if either happened;
3. return one ``JobReturn`` per job, a killed job's as FAILED with the scheduler's state in its error, so the
   sweep fails with a message that names the job.

Jobs size their threads from their allocation: SLURM exports ``SLURM_CPUS_PER_TASK``; the local executor
enforces nothing, so its jobs are told ``cpus_per_task`` through ``TCP_JOB_CPUS``
(:func:`tcp.core.parallel.allocated_cpus`).
"""

from __future__ import annotations

import logging
import os
import time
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
JOB_CPUS_ENV = "TCP_JOB_CPUS"


class _WaitingLauncher(BaseSubmititLauncher):
    """The shared part: build the executor, submit the array, wait for all, reconcile, collect."""

    def _executor(self):
        import submitit

        params = dict(self.params)
        folder = params.pop("submitit_folder")
        init = {}
        if "max_num_timeout" in params:
            init[f"{self._EXECUTOR}_max_num_timeout"] = params.pop("max_num_timeout")
        executor = submitit.AutoExecutor(folder=folder, cluster=self._EXECUTOR, **init)
        shared = set(OmegaConf.structured(BaseQueueConf).keys())  # the keys submitit knows without a prefix
        executor.update_parameters(**{k if k in shared else f"{self._EXECUTOR}_{k}": v for k, v in params.items()})
        return executor

    def _job_environment(self) -> dict[str, str]:
        """Variables the jobs inherit from this process while they are submitted."""
        return {}

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and len(job_overrides) > 0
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

        executor = self._executor()
        env = self._job_environment()
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            jobs = executor.map_array(self, *zip(*params))
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        log.info("submitted %d jobs: %s", len(jobs), " ".join(j.job_id for j in jobs))

        wait_for_all(jobs)
        states = [(num, job.job_id, job.state) for num, job in zip(nums, jobs)]
        self._reconcile(states)
        return [
            self._job_return(job, overrides, state)
            for job, overrides, (_, _, state) in zip(jobs, job_overrides, states)
        ]

    def _reconcile(self, states) -> None:
        from tcp.core.uri import resolve_uri, tracking_settings
        from tcp.reporting.tracking.store import _tracking_section
        from tcp.reporting.tracking.sweep import PARENT_RUN_ID_ENV, reconcile_sweep

        section = _tracking_section(self.config)
        parent = os.environ.get(PARENT_RUN_ID_ENV)
        if parent is None or not tracking_settings(section).enabled:
            return
        try:
            reconcile_sweep(resolve_uri(section), parent, states)
        except Exception:  # the jobs' own results still decide the sweep's outcome
            log.exception("could not reconcile the sweep's MLflow runs with its jobs' states")

    @staticmethod
    def _job_return(job, overrides, state) -> JobReturn:
        try:
            return job.results()[0]
        except Exception as err:  # killed, cancelled or crashed before Hydra could record a result
            return JobReturn(
                overrides=list(overrides),
                status=JobStatus.FAILED,
                _return_value=RuntimeError(f"job {job.job_id} ended {state} without a result: {err}"),
            )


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


class TcpLocalLauncher(_WaitingLauncher):
    _EXECUTOR = "local"

    def _job_environment(self) -> dict[str, str]:
        cpus = self.params.get("cpus_per_task")
        return {JOB_CPUS_ENV: str(int(cpus))} if cpus else {}
