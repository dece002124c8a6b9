"""Worker processes that start wherever tcp runs: at top level, inside a joblib (loky) job, in a daemon.

A sweep under ``hydra/launcher=joblib`` runs each job in a loky worker process. A pool started there with
the ``spawn`` context cannot start (its children are told to use the parent's start method, ``loky``,
which a fresh interpreter does not know: "cannot find context for 'loky'"), and a daemonic process may
not have children at all. These helpers pick a context that works and size the pool from the share of
the machine the process was given: joblib gives each of ``n_jobs`` workers ``cores // n_jobs`` threads
(``OMP_NUM_THREADS`` and the other thread limits), so a sweep with one job per core builds each job's
frames in-process, and a sweep with fewer jobs than cores gives each job a pool of its share.
"""

from __future__ import annotations

import multiprocessing as mp
import os

# the thread limits joblib's loky backend sets in its workers (cores // n_jobs unless set by the user)
THREAD_LIMIT_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def allocated_cpus() -> int | None:
    """The CPUs a batch scheduler allocated to this job, or None outside one.

    Inside a SLURM job, ``SLURM_CPUS_PER_TASK`` (set when the job asked for ``--cpus-per-task``): a node
    whose ``TaskPlugin`` is ``task/none`` enforces nothing, its affinity spans the whole node, so the request
    is the only thing that says what the job may use. Elsewhere ``TCP_JOB_CPUS``, which tcp's
    ``submitit_local`` launcher passes to its jobs.
    """
    names = (["SLURM_CPUS_PER_TASK"] if os.environ.get("SLURM_JOB_ID") else []) + ["TCP_JOB_CPUS"]
    for name in names:
        try:
            n = int(os.environ.get(name, ""))
        except ValueError:
            continue
        if n > 0:
            return n
    return None


def available_cores() -> int:
    """The cores this process may run on: its CPU affinity, capped by a scheduler's allocation
    (:func:`allocated_cpus`)."""
    try:
        cores = max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        cores = max(1, os.cpu_count() or 1)
    allocated = allocated_cpus()
    return min(cores, allocated) if allocated is not None else cores


def size_threads_to_allocation() -> int | None:
    """Inside a scheduler's job, limit this process's compute threads to its allocation; returns the limit.

    Sets the thread-limit variables (for the processes this one starts), torch's intra-op threads and, through
    threadpoolctl, the BLAS and OpenMP pools already loaded (numpy was imported before the job's code ran,
    so the variables alone come too late). Outside a job (None from :func:`allocated_cpus`) nothing changes.
    A smaller limit the user set is kept.
    """
    allocated = allocated_cpus()
    if allocated is None:
        return None
    limit = min(allocated, _thread_limit() or allocated)
    for var in THREAD_LIMIT_VARS:
        os.environ[var] = str(limit)
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(limit)
    threadpool_limits(limits=limit)
    return limit


def thread_counts() -> dict[str, int]:
    """The compute threads this process would use now: ``torch`` (intra-op) and ``blas`` (the largest
    BLAS pool threadpoolctl finds; 0 when none is loaded)."""
    import torch
    from threadpoolctl import threadpool_info

    blas = [int(p.get("num_threads", 0)) for p in threadpool_info() if p.get("user_api") == "blas"]
    return {"torch": int(torch.get_num_threads()), "blas": max(blas, default=0)}


def in_loky_worker() -> bool:
    """True inside a process started by joblib's loky backend (e.g. a job of ``hydra/launcher=joblib``)."""
    proc = type(mp.current_process())
    return mp.get_start_method(allow_none=True) == "loky" or proc.__name__ == "LokyProcess"


def can_start_processes() -> bool:
    """False in a daemonic process (e.g. a ``multiprocessing.Pool`` worker): it may not have children."""
    return not mp.current_process().daemon


def _thread_limit() -> int | None:
    """The smallest positive integer among the thread-limit variables, or None when none is set."""
    limits = []
    for var in THREAD_LIMIT_VARS:
        try:
            n = int(os.environ.get(var, ""))
        except ValueError:
            continue
        if n > 0:
            limits.append(n)
    return min(limits) if limits else None


def worker_allowance() -> int:
    """How many worker processes this process should use.

    All available cores at top level; 1 in a daemonic process; inside a loky worker, the thread limit
    joblib gave it (its share of the cores), so that ``n_jobs`` jobs with a pool each do not oversubscribe
    the machine.
    """
    cores = available_cores()
    if not can_start_processes():
        return 1
    if in_loky_worker():
        share = _thread_limit()
        return max(1, min(cores, share if share is not None else cores))
    return cores


def pool_context():
    """The multiprocessing context for a worker pool started from this process.

    ``spawn`` (no inherited state, the same on every platform), except inside a loky worker, where the
    children must be started with loky's own context to find their way back to their parent.
    """
    if in_loky_worker():
        from joblib.externals.loky.backend import get_context

        return get_context("loky")
    return mp.get_context("spawn")


def pool_size(requested: int | None, n_tasks: int) -> int:
    """Worker processes for ``n_tasks`` tasks: ``requested`` (None: :func:`worker_allowance`), at most one
    per task, and 1 (in-process) where this process cannot have children."""
    n = worker_allowance() if requested is None else int(requested)
    if not can_start_processes():
        return 1
    return max(1, min(n, int(n_tasks)))
